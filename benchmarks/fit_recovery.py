"""Fit recovery on simulated drives where the truth is known (issue 4, item 5).

    python benchmarks/fit_recovery.py --duration 1800 --seeds 20 --mc-runs 200 --report recovery.json
    # interrupted? continue, keeping the seeds already in the report:
    python benchmarks/fit_recovery.py --duration 1800 --seeds 20 --mc-runs 200 --report recovery.json \
        --resume recovery.json

The "true" sensors differ from the datasheet (paper) values by a factor of 3 in each fitted noise
term, some up and some down (TRUE_FACTORS).  Each seed simulates a campus drive with the true
sensors, fits from the datasheet values (Fisher scoring by default, `full` configuration) and
records the fitted value, its standard error and whether the truth lies within 2 standard errors.

With ``--mc-runs N`` the first seed's fitted parameters then go through
``navjax montecarlo --sensors TRUE --params P --runs N --configs full`` (20-s outages on curves)
beside the oracle filter (P = the true parameters) and the datasheet filter (P = paper), all on the
same runs (same seed: paired), and the report compares their RMS horizontal and height errors at
the outage end (target: fitted within 10 % of the oracle).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from navjax.bench.truth import TRUE_FACTORS, true_params  # the bench suite's fit drive uses them too

CHECKED = [k for k in TRUE_FACTORS if k != ("gnss", "pos_sigma_v_m")]


def tuned_vs_oracle(fitted_file, truth_file, runs: int, workdir: Path) -> dict:
    """The paired Monte Carlo of the fitted, oracle and datasheet filters (module docstring)."""
    from navjax.cli import main as navjax

    out = {}
    for name, params in (("fitted", fitted_file), ("oracle", truth_file), ("datasheet", "paper")):
        rep_path = workdir / f"mc_{name}.json"
        args = ["montecarlo", "--sensors", str(truth_file), "--params", str(params), "--runs", str(runs),
                "--configs", "full", "--outage-length", "20", "--seed", "7", "--report", str(rep_path)]
        print("navjax " + " ".join(args), file=sys.stderr, flush=True)
        if navjax(args) != 0:
            raise SystemExit(f"navjax montecarlo failed for {name}")
        r = json.loads(rep_path.read_text())["configs"]["full"]
        out[name] = {"horizontal_rms_m": r["horizontal_error_m"]["rms"], "vertical_rms_m": r["vertical_error_m"]["rms"],
                     "runs": r["runs"]}
    for axis in ("horizontal_rms_m", "vertical_rms_m"):
        ratio = out["fitted"][axis] / out["oracle"][axis]
        out[f"{axis}_fitted_over_oracle"] = ratio
        out[f"{axis}_within_10_percent"] = bool(abs(ratio - 1.0) <= 0.10)
    return out


def run(duration, seeds, steps=30, optimizer="fisher", keys=None, mc_runs=0, report=None, resume=None):
    """The study (module docstring); ``resume``: an earlier report of the same study, whose seeds
    are kept and not fitted again."""
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import read_drive, write_drive
    from tuning import optimize as fm
    from tuning.fitting import fit_drives

    from navjax import compilecache

    compilecache.enable()  # one compile for all seeds
    ds = prm.to_datasheet(prm.paper())
    truth = true_params()
    truth_ds = prm.to_datasheet(truth)
    rows, mc = [], None
    if resume:
        if resume["duration_s"] != duration or resume["optimizer"] != optimizer:
            raise SystemExit("--resume: that report is of another duration or optimizer")
        rows, mc = list(resume["runs"]), resume.get("tuned_vs_oracle")
    done = {row["seed"] for row in rows}
    tmp = Path(tempfile.mkdtemp())
    for seed in range(seeds):
        if seed in done:
            continue
        d = sim.simulate(sim.profiles.get("campus"), truth, jax.random.PRNGKey(100 + seed), duration_s=duration)
        a = sim.to_folder_arrays(d)
        cfg = a.pop("config")
        write_drive(tmp / f"d{seed}", config=cfg, **a)
        folder = read_drive(tmp / f"d{seed}")
        t = time.perf_counter()
        fitted, rep, _ = fit_drives([folder], prm.paper(), "full", keys=keys,
                                    options=fm.Options(optimizer=optimizer, steps=steps))
        row = {"seed": seed, "wall_s": time.perf_counter() - t, "iterations": rep["iterations"],
               "converged": rep["converged"], "unidentifiable": rep["unidentifiable"], "params": {}}
        for sec, kv in rep["std_errors"].items():
            for key, se in kv.items():
                got, tv = rep["params"][sec][key], truth_ds[sec][key]
                err = float(np.log(got / tv))
                row["params"][f"{sec}.{key}"] = {
                    "true": tv, "fitted": got, "start": ds[sec][key], "rel_error": got / tv - 1.0,
                    "std_error_ln": se, "within_2se": (se is not None and abs(err) <= 2 * se),
                    "checked": (sec, key) in CHECKED,
                }
        rows.append(row)
        if seed == 0:
            fitted_file, truth_file = tmp / "fitted_seed0.toml", tmp / "truth.toml"
            prm.dump(fitted, fitted_file)
            prm.dump(truth, truth_file)
        print(json.dumps({k: v for k, v in row.items() if k != "params"}), file=sys.stderr)
        for name, r in row["params"].items():
            print(f"  {name}: true {r['true']:.4g} fitted {r['fitted']:.4g} ({100 * r['rel_error']:+.1f} %) "
                  f"se {r['std_error_ln']}", file=sys.stderr)
        if seed == 0 and mc_runs:
            mc = tuned_vs_oracle(fitted_file, truth_file, mc_runs, tmp)
        if report:  # after every seed, so an interrupted study leaves its seeds so far (--resume)
            _write(report, _summary(duration, len(rows), optimizer, rows, mc))
    return _summary(duration, len(rows), optimizer, rows, mc)


def _write(path, rep):
    from navjax.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(rep, indent=2))


def _summary(duration, seeds, optimizer, rows, mc):
    pairs = [r for row in rows for r in row["params"].values() if r["checked"]]
    all_pairs = [r for row in rows for r in row["params"].values()]
    return {
        "duration_s": duration, "seeds": seeds, "optimizer": optimizer,
        "true_factors": {f"{s}.{k}": f for (s, k), f in TRUE_FACTORS.items()},
        "max_abs_rel_error_checked": max(abs(r["rel_error"]) for r in pairs),
        "fraction_within_2se": float(np.mean([r["within_2se"] for r in pairs])),
        "fraction_within_2se_all_fitted": float(np.mean([r["within_2se"] for r in all_pairs])),
        "within_15_percent_checked": {name: max(abs(row["params"][name]["rel_error"]) for row in rows) <= 0.15
                                      for name in rows[0]["params"] if rows[0]["params"][name]["checked"]},
        "tuned_vs_oracle": mc,
        "runs": rows,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--optimizer", default="fisher")
    ap.add_argument("--mc-runs", type=int, default=0, help="Monte Carlo runs of the tuned-vs-oracle check (0: skip)")
    ap.add_argument("--report", type=Path)
    ap.add_argument("--resume", type=Path, help="an earlier (interrupted) report: keep its seeds, fit the others")
    a = ap.parse_args()
    resume = json.loads(a.resume.read_text()) if a.resume else None
    rep = run(a.duration, a.seeds, a.steps, a.optimizer, mc_runs=a.mc_runs, report=a.report, resume=resume)
    if a.report:
        _write(a.report, rep)
    print(json.dumps({k: v for k, v in rep.items() if k != "runs"}, indent=2))


if __name__ == "__main__":
    main()
