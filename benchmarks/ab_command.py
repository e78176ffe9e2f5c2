"""One navjax command for two (or more) source trees, alternated, as fresh processes: A/B of what a
user waits for.

    git worktree add /tmp/old <commit>
    python benchmarks/ab_command.py --trees /tmp/old . --rounds 3 --cache /tmp/ab_cache -- \\
        budget --params paper --profile campus --outage-length 20 --placement random \\
        --configs gnss_ins,gnss_ins_odo,gnss_ins_baro,full --placements 100

Each tree's navjax runs as ``python -m navjax.cli ARGS --report R`` with ``PYTHONPATH=TREE`` (so
its own sources, whatever the virtual environment has installed) and
``NAVJAX_COMPILATION_CACHE=CACHE`` (one folder for all trees: the entries of different sources do
not collide).  One run per tree first fills the cache (``--no-warmup``: timed too); then
``--rounds`` rounds, each tree once per round in turn.  ``--envs`` gives each tree, in order,
environment variables of its own (``NAME=VALUE[,NAME=VALUE]``, ``-`` for none), so one tree
named twice is an A/B of a setting (here the export cache, navjax/exportcache.py):

    python benchmarks/ab_command.py --trees . . --envs - NAVJAX_EXPORT_CACHE=off \
        --rounds 4 --cache /tmp/ab_cache -- run DRIVE --config full

Prints one JSON line per run: the tree, its environment, the round, the wall time seen from here
and the report's ``timings_s``; ``--out FILE`` writes them all as one JSON report.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(tree: Path, argv: list, cache: Path, workdir: Path, tag: str, extra: dict | None = None) -> dict:
    report = workdir / f"{tag}.json"
    env = {**os.environ, "PYTHONPATH": str(tree), "NAVJAX_COMPILATION_CACHE": str(cache), **(extra or {})}
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "navjax.cli", *argv, "--report", str(report)], env=env,
                          cwd=workdir, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: navjax {' '.join(argv)} exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
    return {"tree": str(tree), "env": extra or {}, "wall_s": wall,
            "timings_s": json.loads(report.read_text()).get("timings_s")}


def parse_env(text: str) -> dict:
    """``NAME=VALUE[,NAME=VALUE]`` or ``-`` (none)."""
    if text == "-":
        return {}
    pairs = [kv.split("=", 1) for kv in text.split(",")]
    if any(len(kv) != 2 or not kv[0] for kv in pairs):
        raise SystemExit(f"--envs: {text!r} is not NAME=VALUE[,NAME=VALUE] or -")
    return dict(pairs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", nargs="+", type=Path, required=True, help="source trees (folders with navjax/)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cache", type=Path, required=True, help="the compilation cache folder of every run")
    ap.add_argument("--no-warmup", action="store_true", help="no untimed first run per tree")
    ap.add_argument("--out", type=Path, help="all runs as one JSON report")
    ap.add_argument("--envs", nargs="+", help="per tree, in order: NAME=VALUE[,NAME=VALUE] or - (none)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then the navjax command and its options")
    a = ap.parse_args(argv)
    command = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not command:
        ap.error("give the navjax command after --")
    trees = [t.resolve() for t in a.trees]
    for t in trees:
        if not (t / "navjax" / "__init__.py").is_file():
            ap.error(f"{t}: no navjax/ in it")
    envs = [parse_env(e) for e in (a.envs or ["-"] * len(trees))]
    if len(envs) != len(trees):
        ap.error(f"--envs: {len(envs)} entries for {len(trees)} trees")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not a.no_warmup:
            for i, t in enumerate(trees):
                run_once(t, command, a.cache, work, f"warm{i}", envs[i])
        for r in range(a.rounds):
            for i, t in enumerate(trees):
                row = {"round": r + 1, **run_once(t, command, a.cache, work, f"r{r}_{i}", envs[i])}
                print(json.dumps(row), flush=True)
                runs.append(row)
    if a.out:
        from navjax.report import write_report

        write_report(a.out, {"command": ["navjax", *command], "trees": [str(t) for t in trees], "envs": envs,
                             "runs": runs})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
