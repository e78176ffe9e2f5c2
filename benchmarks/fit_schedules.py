"""How many steps does each optimizer setting need?  The fit of ``navjax bench``'s fit section
(a 10-minute campus drive simulated with the 3x-off sensors of benchmarks/fit_recovery.py, fitted
from the datasheet values, ``full``) with Fisher scoring and with Adam settings, and how far each
stops from the Fisher-scoring optimum in nats of log-posterior.

    python benchmarks/fit_schedules.py --report schedules.json \
        'default={}' 'fast={"learning_rate": 0.2, "steps": 60, "decay": 0.05}' \
        'mid={"learning_rate": 0.1, "steps": 100, "decay": 0.05}'

Each NAME=JSON is a set of ``tuning.optimize.Options`` fields over the defaults (Adam unless
``optimizer`` is given); Fisher scoring runs first as the reference.  Reported per setting: steps,
stop reason, wall time (the first setting's includes the compile unless the persistent cache has
it), final loss, and the gap to the reference after every 10 steps, in nats (loss x measurement
rows).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("settings", nargs="*", metavar="NAME=JSON")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated drive [s]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/navjax_fit_schedules"))
    ap.add_argument("--report", type=Path, required=True)
    a = ap.parse_args(argv)
    try:
        settings = {"fisher": {"optimizer": "fisher"}} | {
            name: json.loads(spec) for name, spec in (s.split("=", 1) for s in a.settings)}
    except ValueError as exc:
        ap.error(f"settings are NAME=JSON: {exc}")

    from navjax.bench import suite as bench

    from navjax import params as prm
    from navjax.report import write_report
    from navjax import compilecache
    from tuning import optimize
    from tuning.fitting import fit_drives

    compilecache.enable()
    a.workdir.mkdir(parents=True, exist_ok=True)
    d = bench.fit_drive(a.duration, a.workdir, seed=a.seed)
    rows, ref = {}, None
    for name, fields in settings.items():
        t = time.perf_counter()
        _, rep, hist = fit_drives([d.folder], prm.load(bench.SENSORS), bench.CONFIG, options=optimize.Options(**fields))
        wall = time.perf_counter() - t
        rows[name] = {"options": fields, "steps": rep["iterations"], "stop_reason": rep["stop_reason"],
                      "wall_s": wall, "final_loss": rep["final_loss"], "loss": list(hist.loss),
                      "rows": rep["measurement_rows"]}
        if ref is None:
            ref = rep["final_loss"]
        print(f"{name}: {rep['iterations']} steps ({rep['stop_reason']}), {wall:.1f} s, final loss "
              f"{rep['final_loss']:.6f}", flush=True)
    for name, r in rows.items():
        r["gap_nats_every_10_steps"] = [(x - ref) * r["rows"] for x in r["loss"][::10]]
        r["gap_nats"] = (r["final_loss"] - ref) * r["rows"]
        print(f"{name}: {r['gap_nats']:.3g} nats from the Fisher optimum", flush=True)
    write_report(a.report, {"drive_s": a.duration, "seed": a.seed, "settings": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
