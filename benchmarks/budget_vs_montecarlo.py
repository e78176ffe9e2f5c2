"""Wall time of ``navjax budget`` against the 1000-run ``navjax montecarlo`` it replaces for the
question "how far do I drift, and from what" (issue 16), each as a fresh process, and their answers.

    python benchmarks/budget_vs_montecarlo.py --report budget_vs_mc.json --plot budget_vs_mc.png \\
        [--runs 1000] [--placement curve|random] [--placements 100] [--repeat 2] [--mc-repeat 1]

``navjax budget`` runs ``--repeat`` times (the first fills JAX's persistent compilation cache, so the
later ones are "warm"), ``navjax montecarlo`` ``--mc-repeat`` times (warm: the fastest after the first,
or the only one); the figure shows each run's wall time split by its report's ``timings_s``
and, beside it, the outage-end sigma of both (budget: true sigma, RMS over the placements; Monte
Carlo: RMS of the errors).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = "gnss_ins,gnss_ins_odo,gnss_ins_baro,full"


def _run(argv, report: Path) -> dict:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "navjax.cli", *argv, "--report", str(report)], check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    r = json.loads(report.read_text())
    return {"wall_s": wall, "timings_s": r["timings_s"], "report": r}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--placement", choices=("curve", "random"), default="curve")
    ap.add_argument("--placements", type=int, default=100, help="random placement: how many (budget)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of navjax budget")
    ap.add_argument("--mc-repeat", type=int, default=1, help="runs of navjax montecarlo (after the budget's: its "
                    "programs may be in the cache already, from earlier studies)")
    ap.add_argument("--report", type=Path, required=True)
    ap.add_argument("--replot", action="store_true", help="only redraw --plot from an existing --report")
    ap.add_argument("--plot", type=Path)
    a = ap.parse_args(argv)
    if a.replot:
        _plot(json.loads(a.report.read_text()), a.plot)
        return 0
    common = ["--params", "paper", "--profile", "campus", "--outage-length", "20", "--placement", a.placement,
              "--configs", CONFIGS]
    out = {"command_budget": None, "command_montecarlo": None, "budget": [], "montecarlo": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        b_argv = ["budget", *common] + (["--placements", str(a.placements)] if a.placement == "random" else [])
        m_argv = ["montecarlo", *common, "--runs", str(a.runs)]
        out["command_budget"] = "navjax " + " ".join(b_argv)
        out["command_montecarlo"] = "navjax " + " ".join(m_argv)
        for i in range(a.repeat):
            out["budget"].append(_run(b_argv, tmp / f"b{i}.json"))
            print(f"budget {i}: {out['budget'][-1]['wall_s']:.1f} s", file=sys.stderr)
        for i in range(a.mc_repeat):
            out["montecarlo"].append(_run(m_argv, tmp / f"m{i}.json"))
            print(f"montecarlo {i}: {out['montecarlo'][-1]['wall_s']:.1f} s", file=sys.stderr)
    bw = min(r["wall_s"] for r in out["budget"][1:] or out["budget"])
    mw = min(r["wall_s"] for r in out["montecarlo"][1:] or out["montecarlo"])
    b, m = out["budget"][-1]["report"], out["montecarlo"][-1]["report"]
    out["summary"] = {
        "budget_warm_s": bw, "montecarlo_warm_s": mw, "speedup": mw / bw,
        "configs": {c: {"budget_horizontal_sigma_m": b["configs"][c]["horizontal_sigma_m"],
                        "mc_horizontal_rms_m": m["configs"][c]["horizontal_error_m"]["rms"],
                        "budget_vertical_sigma_m": b["configs"][c]["vertical_sigma_m"],
                        "mc_vertical_rms_m": m["configs"][c]["vertical_error_m"]["rms"]} for c in CONFIGS.split(",")},
        "machine": b["machine"],
    }
    for r in out["budget"] + out["montecarlo"]:
        r["report"] = {k: r["report"][k] for k in ("command_line", "placement", "wall_s")}
    from navjax.io.atomic import atomic_write_text

    atomic_write_text(a.report, json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["summary"], indent=2))
    if a.plot:
        _plot(out, a.plot)
    return 0


def _plot(out, path):
    import numpy as np

    from navjax import plots

    fig, ax = plots.figure(1, 2, size=(12.0, 4.5))
    a0, a1 = ax[0, 0], ax[0, 1]
    runs = [(f"budget #{i + 1}", r) for i, r in enumerate(out["budget"])] + \
           [(f"montecarlo #{i + 1}", r) for i, r in enumerate(out["montecarlo"])]
    stages = []
    for _, r in runs:
        stages += [k for k in r["timings_s"] if k != "total" and k not in stages]
    left = np.zeros(len(runs))
    for j, k in enumerate(stages):
        v = np.array([r["timings_s"].get(k, 0.0) for _, r in runs])
        a0.barh(range(len(runs)), v, left=left, label=k, color=plots.COLORS[j % len(plots.COLORS)],
                hatch="" if j < len(plots.COLORS) else "//")
        left += v
    for i, (_, r) in enumerate(runs):
        a0.text(left[i], i, f" {r['timings_s']['total']:.1f} s", va="center", fontsize=8)
    a0.set_yticks(range(len(runs)), [n for n, _ in runs])
    a0.set_xlim(0, max(left) * 1.15)
    a0.set_xlabel("wall time of the process, split by its timings_s [s]")
    a0.legend(fontsize=7, ncol=2, loc="lower right")
    s = out["summary"]
    a0.set_title(f"warm: budget {s['budget_warm_s']:.1f} s, montecarlo {s['montecarlo_warm_s']:.1f} s "
                 f"({s['speedup']:.0f}x)", fontsize=10)
    cfg = s["configs"]
    x = np.arange(len(cfg))
    a1.bar(x - 0.2, [c["budget_horizontal_sigma_m"] for c in cfg.values()], 0.4, label="budget σ_H")
    a1.bar(x + 0.2, [c["mc_horizontal_rms_m"] for c in cfg.values()], 0.4, label="Monte Carlo RMS")
    a1.set_xticks(x, [plots.CONFIG_LABELS.get(k, k) for k in cfg], fontsize=8)
    a1.set_yscale("log")
    a1.set_ylabel("horizontal error at the outage end [m]")
    a1.legend(fontsize=8)
    a1.set_title("outage-end horizontal error: budget (gate off) and navjax montecarlo (its gate)", fontsize=9)
    plots.save(fig, path)


if __name__ == "__main__":
    sys.exit(main())
