"""Long drives (issue 15 item 6): peak memory and stage times of `navjax simulate` and `navjax run`
on one long simulated drive, written as JSON.

    python benchmarks/long_drive.py --duration 36000 --work /tmp/long --out long_drive.json

Each command runs as its own process; its peak resident memory is the kernel's ``ru_maxrss`` of
that process (``os.wait4``), its stage times those of its JSON report (``timings_s``).  `run`
goes three times:

- ``cold``: a new compilation cache and no parse cache (the first run on a new machine);
- ``new_drive``: the compilation cache warm, the drive's text parsed (a new drive of a size
  run before);
- ``cached``: both warm (the drive read before: navjax.io.tablecache).

Figures depend on the machine (the JSON names it); compare them within one file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

NAVJAX = [sys.executable, "-c", "import sys; from navjax.cli import main; sys.exit(main())"]


def measure(args: list[str], env: dict) -> dict:
    """Run one navjax command; its wall time and peak RSS [GiB]."""
    t = time.perf_counter()
    proc = subprocess.Popen(NAVJAX + args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = proc.stdout.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"navjax {' '.join(args)} failed ({proc.returncode}):\n{out}")
    # ru_maxrss is in KiB on Linux
    return {"wall_s": time.perf_counter() - t, "peak_rss_gib": usage.ru_maxrss / 2**20, "output": out.strip()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=36000.0, help="drive length [s] (default 10 h)")
    ap.add_argument("--imu-rate", type=float, default=50.0)
    ap.add_argument("--work", type=Path, required=True, help="scratch folder (replaced)")
    ap.add_argument("--out", type=Path, required=True, help="JSON results")
    a = ap.parse_args(argv)
    shutil.rmtree(a.work, ignore_errors=True)
    a.work.mkdir(parents=True)
    drive = a.work / "drive"
    env = {**os.environ, "NAVJAX_COMPILATION_CACHE": str(a.work / "jax-cache")}
    env.pop("NAVJAX_NO_CACHE", None)
    res = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()},
           "duration_s": a.duration, "imu_rate_hz": a.imu_rate}
    sim = measure(["simulate", "--duration", f"{a.duration:g}", "--imu-rate", f"{a.imu_rate:g}", "--out", str(drive),
                   "--report", str(a.work / "simulate.json")], env)
    sim["timings_s"] = json.loads((a.work / "simulate.json").read_text())["timings_s"]
    sim["files_mb"] = {p.name: p.stat().st_size / 1e6 for p in sorted(drive.iterdir()) if p.is_file()}
    res["simulate"] = sim
    time.sleep(2.5)  # the files settle (navjax.io.tablecache.SETTLE_S) so the first read may cache them
    runs = {}
    for name, extra in (("cold", {"NAVJAX_NO_CACHE": "1"}), ("new_drive", {"NAVJAX_NO_CACHE": "1"}),
                        ("cached_first", {}), ("cached", {})):
        report = a.work / f"run_{name}.json"
        r = measure(["run", str(drive), "--config", "full", "--report", str(report)], {**env, **extra})
        rep = json.loads(report.read_text())
        r["timings_s"] = rep["timings_s"]
        r["read_plus_prepare_s"] = rep["timings_s"]["read"] + rep["timings_s"]["prepare"]
        r["drive_cached_files"] = rep.get("drive_cached_files")  # absent before the parse cache
        runs[name] = r
    runs.pop("cached_first")  # writes the parse cache (as new_drive, plus the write)
    res["run"] = runs
    tmp = a.out.with_name(a.out.name + ".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, a.out)
    for name, r in [("simulate", sim), *runs.items()]:
        print(f"{name:10s} peak RSS {r['peak_rss_gib']:.2f} GiB, wall {r['wall_s']:.1f} s"
              + (f", read+prepare {r['read_plus_prepare_s']:.1f} s" if "read_plus_prepare_s" in r else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
