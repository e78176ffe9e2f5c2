"""Fit recovery on simulated drives where the truth is known (issue 4, item 5).

    python benchmarks/fit_recovery.py --duration 1800 --seeds 1 --report recovery.json

The "true" sensors differ from the datasheet (paper) values by a factor of 3 in each fitted noise
term, some up and some down (TRUE_FACTORS).  Each seed simulates a campus drive with the true
sensors, fits from the datasheet values (Fisher scoring by default, `full` configuration) and
records the fitted value, its standard error and whether the truth lies within 2 standard errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TRUE_FACTORS = {
    ("imu", "gyro_arw_deg_per_sqrt_h"): 3.0,
    ("imu", "accel_vrw_m_per_s_per_sqrt_h"): 3.0,
    ("gnss", "pos_sigma_h_m"): 1 / 3,
    ("gnss", "pos_sigma_v_m"): 1 / 3,
    ("gnss", "vel_sigma_m_per_s"): 1 / 3,
    ("odometer", "speed_sigma_m_per_s"): 3.0,
    ("barometer", "height_sigma_m"): 1 / 3,
}
CHECKED = [k for k in TRUE_FACTORS if k != ("gnss", "pos_sigma_v_m")]


def _sections(pairs):
    out = {}
    for (sec, key), v in pairs.items():
        out.setdefault(sec, {})[key] = v
    return out


def run(duration, seeds, steps=30, optimizer="fisher", keys=None):
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import read_drive, write_drive
    from tuning import fit as fm
    from tuning.cli import fit_drives

    ds = prm.to_datasheet(prm.paper())
    truth = prm.from_datasheet(_sections({k: ds[k[0]][k[1]] * f for k, f in TRUE_FACTORS.items()}))
    truth_ds = prm.to_datasheet(truth)
    rows = []
    tmp = Path(tempfile.mkdtemp())
    for seed in range(seeds):
        d = sim.simulate(sim.profiles.get("campus"), truth, jax.random.PRNGKey(100 + seed), duration_s=duration)
        a = sim.to_folder_arrays(d)
        cfg = a.pop("config")
        write_drive(tmp / f"d{seed}", config=cfg, **a)
        folder = read_drive(tmp / f"d{seed}")
        t = time.perf_counter()
        _, rep, _ = fit_drives([folder], prm.paper(), "full", keys=keys,
                               options=fm.Options(optimizer=optimizer, steps=steps))
        row = {"seed": seed, "wall_s": time.perf_counter() - t, "iterations": rep["iterations"],
               "converged": rep["converged"], "unidentifiable": rep["unidentifiable"], "params": {}}
        for sec, kv in rep["std_errors"].items():
            for key, se in kv.items():
                fitted, tv = rep["params"][sec][key], truth_ds[sec][key]
                err = float(np.log(fitted / tv))
                row["params"][f"{sec}.{key}"] = {
                    "true": tv, "fitted": fitted, "start": ds[sec][key], "rel_error": fitted / tv - 1.0,
                    "std_error_ln": se, "within_2se": (se is not None and abs(err) <= 2 * se),
                    "checked": (sec, key) in CHECKED,
                }
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "params"}), file=sys.stderr)
        for name, r in row["params"].items():
            print(f"  {name}: true {r['true']:.4g} fitted {r['fitted']:.4g} ({100 * r['rel_error']:+.1f} %) "
                  f"se {r['std_error_ln']}", file=sys.stderr)
    pairs = [r for row in rows for r in row["params"].values() if r["checked"]]
    return {
        "duration_s": duration, "seeds": seeds, "optimizer": optimizer,
        "true_factors": {f"{s}.{k}": f for (s, k), f in TRUE_FACTORS.items()},
        "max_abs_rel_error_checked": max(abs(r["rel_error"]) for r in pairs),
        "fraction_within_2se": float(np.mean([r["within_2se"] for r in pairs])),
        "runs": rows,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--optimizer", default="fisher")
    ap.add_argument("--report", type=Path)
    a = ap.parse_args()
    rep = run(a.duration, a.seeds, a.steps, a.optimizer)
    if a.report:
        from navjax.io.atomic import atomic_write_text

        atomic_write_text(a.report, json.dumps(rep, indent=2))
    print(json.dumps({k: v for k, v in rep.items() if k != "runs"}, indent=2))


if __name__ == "__main__":
    main()
