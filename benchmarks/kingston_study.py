"""The Kingston 2008 study (issue 6): fit on the first 25 minutes, outage protocol on the rest.

    python benchmarks/kingston_study.py --data ../shared/data/kingston2008 --work /tmp/kingston_study \
        --report kingston.json --markdown kingston.md

Every step is a `navjax` command run in this process (so the compiled filter is shared), with the
same arguments a user would type (they are printed):

1. `navjax convert kingston DATA --out WORK/drive` and, with `--synthetic-baro`, `WORK/drive_baro`
   (the barometer of the `full` rows is synthesized from the reference height; labelled so);
2. `navjax fit WORK/drive --span :FIT --config C --optimizer fisher [--states ...]` for each model
   variant (VARIANTS: the seed's white GNSS noise, `fitted`; with the Gauss-Markov GNSS error,
   `fitted-gm`; with the IMU scale factors too, `fitted-gm-scale`; the Gauss-Markov model fitted
   with the outage objective, `fitted-gm-outage`, or both objectives, `fitted-gm-both`; with the
   GNSS velocity's outlier hypothesis, `fitted-vout`, and with the Gauss-Markov error too,
   `fitted-gm-vout`) and each
   fitted configuration (`gnss_ins_odo`, whose file also serves the `full` rows, and `gnss_ins`);
3. `navjax run ... --span FIT: --outage-protocol kfgins` for each parameter set (the fits, hand-set
   `examples/kingston_handset.toml`, `paper`) and configuration (`gnss_ins`, `gnss_ins_odo` on the
   drive, `full` on the synthesized-barometer drive);
4. for `gnss_ins_odo`, how the chi-square gate treated the GNSS fixes, by their true error
   against the reference (the urban GPS-only fix has outliers up to about 79 m).

The report holds each run's protocol metrics, NIS and gating counts, the fitted parameters and the
targets (each fitted `gnss_ins_odo` and `gnss_ins` >= 20 % better than hand-set in RMS maximum
horizontal error, and within 2 % of the distance travelled during the outages).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
HANDSET = REPO / "examples" / "kingston_handset.toml"
# fitted model variants: label -> (extra `navjax fit` arguments, fitted configurations)
BOTH = ("gnss_ins_odo", "gnss_ins")
VARIANTS = {
    "fitted": ((), BOTH),  # the seed's model: white GNSS noise
    "fitted-gm": (("--states", "gnss_gm"), BOTH),  # + Gauss-Markov GNSS error with jumps
    "fitted-gm-scale": (("--states", "gnss_gm,imu_scale"), ("gnss_ins_odo",)),  # + IMU scale factors
    # the objective (issue 12 item 5): the Gauss-Markov model fitted on the KF-GINS outage copies of
    # the fit span alone, or on the drive and the copies summed
    "fitted-gm-outage": (("--states", "gnss_gm", "--objective", "outage"), ("gnss_ins_odo",)),
    "fitted-gm-both": (("--states", "gnss_gm", "--objective", "both"), ("gnss_ins_odo",)),
    # the GNSS velocity's outlier hypothesis (its heavy tail: docs/kingston.md), without and with
    # the Gauss-Markov position error
    "fitted-vout": (("--states", "gnss_vel_outliers"), BOTH),
    "fitted-gm-vout": (("--states", "gnss_gm,gnss_vel_outliers"), BOTH),
    # the odometer/NHC noise that grows with the dynamics (lever arm, side slip, the speed's lag):
    # the odometer rows only, so only the odometer configuration is fitted
    "fitted-vout-odyn": (("--states", "gnss_vel_outliers,odo_dynamics"), ("gnss_ins_odo",)),
    "fitted-gm-vout-odyn": (("--states", "gnss_gm,gnss_vel_outliers,odo_dynamics"), ("gnss_ins_odo",)),
    # ... and a vertical GNSS velocity sigma of its own (Kingston's Doppler: D 0.43 m/s moving, N/E 0.22/0.13)
    "fitted-vout-vv-odyn": (("--states", "gnss_vel_outliers,gnss_vel_vertical,odo_dynamics"), ("gnss_ins_odo",)),
    "fitted-vout-vv": (("--states", "gnss_vel_outliers,gnss_vel_vertical"), ("gnss_ins",)),
    # ... and the odometer point's lever arm, a fitted constant (the IMU is not on the rear axle: the
    # hand-set filter's lateral innovation grows as 0.83 m x w_z), with and without the dynamic noise
    "fitted-vout-vv-odyn-lever": (("--states", "gnss_vel_outliers,gnss_vel_vertical,odo_dynamics,odo_lever"),
                                  ("gnss_ins_odo",)),
    "fitted-vout-vv-lever": (("--states", "gnss_vel_outliers,gnss_vel_vertical,odo_lever"), ("gnss_ins_odo",)),
    # the lever arm with the correlated GNSS error, and with the summed objective (drive + outage copies)
    "fitted-gm-vout-vv-lever": (("--states", "gnss_gm,gnss_vel_outliers,gnss_vel_vertical,odo_lever"), ("gnss_ins_odo",)),
    "fitted-vout-vv-lever-both": (("--states", "gnss_vel_outliers,gnss_vel_vertical,odo_lever", "--objective", "both"),
                                  ("gnss_ins_odo",)),
    # ... and a fitted correction to the GNSS antenna's lever arm (the drive's is unknown: written 0)
    "fitted-vout-vv-lever-glever": (("--states", "gnss_vel_outliers,gnss_vel_vertical,odo_lever,gnss_lever"),
                                    ("gnss_ins_odo",)),
    "fitted-vout-vv-glever": (("--states", "gnss_vel_outliers,gnss_vel_vertical,gnss_lever"), ("gnss_ins",)),
    # the Gauss-Markov error with its correlation time held at the start's innovations' (--gm-tau auto:
    # the free tau runs off to minutes on this drive, docs/whiteness.md)
    "fitted-gm-vout-vv-lever-tauauto": (("--states", "gnss_gm,gnss_vel_outliers,gnss_vel_vertical,odo_lever",
                                         "--gm-tau", "auto"), ("gnss_ins_odo",)),
    "fitted-gm-vout-vv-tauauto": (("--states", "gnss_gm,gnss_vel_outliers,gnss_vel_vertical", "--gm-tau", "auto"),
                                  ("gnss_ins",)),
}
FIXED_SETS = ("hand-set", "paper")
RUNS = (("gnss_ins", "drive"), ("gnss_ins_odo", "drive"), ("full", "drive_baro"))
FIT_CONFIG = {"gnss_ins": "gnss_ins", "gnss_ins_odo": "gnss_ins_odo", "full": "gnss_ins_odo"}  # which fit a row uses


def _navjax(*args) -> None:
    from navjax.cli import main

    print("navjax " + " ".join(str(a) for a in args), file=sys.stderr, flush=True)
    rc = main([str(a) for a in args])
    if rc != 0:
        raise SystemExit(f"navjax {args[0]} failed (exit {rc})")


def _gate_by_true_error(drive_dir: Path, params_file: str, fit_s: float) -> dict:
    """GNSS fixes of the test span by their true horizontal error, and how many the gate rejected."""
    from navjax import earth, runner
    from navjax import params as prm
    from navjax.io import read_drive
    from navjax.io.crop import crop

    f = crop(read_drive(drive_dir), fit_s, None)
    d, tr = f.drive, f.truth
    g = np.flatnonzero(d.gnss_mask)
    t_fix = d.t[g] - d.gnss_dt[g]
    ref = np.column_stack([np.interp(t_fix, tr.t, tr.lla[:, k]) for k in range(3)])
    err = np.linalg.norm(np.asarray(earth.dlla_to_ned(d.gnss_lla[g] - ref, ref))[:, :2], axis=1)
    prep = runner.prepare(f)
    out = runner.run(prep, prm.load(params_file), "gnss_ins_odo").epochs
    t_out, gated_pos = np.asarray(out.t), np.asarray(out.gated)[:, 0]
    k = np.searchsorted(t_out, d.t[g] - 1e-9)
    inside = k < len(t_out)
    gated = np.zeros(len(g), bool)
    gated[inside] = gated_pos[k[inside]]
    rows = {"fixes": int(len(g)), "true_error_median_m": float(np.median(err)),
            "true_error_p95_m": float(np.percentile(err, 95)), "true_error_max_m": float(err.max()),
            "worst_fix_gated": bool(gated[np.argmax(err)])}
    for lo, hi in ((0, 2), (2, 5), (5, 20), (20, np.inf)):
        m = (err >= lo) & (err < hi)
        rows[f"error_{lo}_{hi:g}_m"] = {"fixes": int(m.sum()), "gated": int(gated[m].sum())}
    return rows


def _row(rep: dict) -> dict:
    p = rep["protocol"]
    worst = max((w["max_horizontal_error_m"] for w in p["windows"]), default=float("nan"))
    return {
        "rms_max_horizontal_m": p["rms_max_horizontal_error_m"],
        "mean_percent_of_distance": p["mean_max_horizontal_error_percent_of_distance"],
        "worst_m": worst,
        "outages": p["outages"],
        "nis_mean": rep["nis_mean"],
        "nis_by_sensor": {k: v["mean"] for k, v in rep["nis_by_sensor"].items()},
        "gated_by_sensor": rep["updates_gated_by_sensor"],
        "updates_by_sensor": {k: v["updates"] for k, v in rep["nis_by_sensor"].items()},
        "wall_s": rep["wall_s"],
    }


def _fit_file(work: Path, variant: str, config: str) -> Path:
    # the white gnss_ins_odo fit keeps the file name of the first study (fitted.toml)
    stem = variant if config == "gnss_ins_odo" else f"{variant}_{config}"
    return work / f"{stem}.toml"


def run_study(data: Path, work: Path, fit_s: float = 1500.0, reuse: bool = False, variants=tuple(VARIANTS)) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for name, extra in (("drive", ()), ("drive_baro", ("--synthetic-baro",))):
        if not (reuse and (work / name).is_dir()):
            _navjax("convert", "kingston", data, "--out", work / name, *extra)
    fits = {}
    for variant in variants:
        args, configs = VARIANTS[variant]
        for config in configs:
            path = _fit_file(work, variant, config)
            report = path.with_suffix(".json")
            if not (reuse and path.is_file() and report.is_file()):
                _navjax("fit", work / "drive", "--span", f":{fit_s:g}", "--config", config, "--optimizer", "fisher",
                        *args, "--out", path, "--report", report)
            fit = json.loads(report.read_text())
            fits[f"{variant}/{config}"] = {k: fit.get(k) for k in ("params", "std_errors", "iterations", "converged",
                                                                    "unidentifiable", "log_likelihood", "wall_s")}
    results = {}
    for pname in (*variants, *FIXED_SETS):
        for config, folder in RUNS:
            if pname in VARIANTS and FIT_CONFIG[config] not in VARIANTS[pname][1]:
                continue
            params = (_fit_file(work, pname, FIT_CONFIG[config]) if pname in VARIANTS
                      else {"hand-set": HANDSET, "paper": "paper"}[pname])
            out = work / f"run_{config}_{pname}.json"
            _navjax("run", work / folder, "--span", f"{fit_s:g}:", "--config", config, "--params", params,
                    "--outage-protocol", "kfgins", "--report", out)
            results[f"{config}/{pname}"] = _row(json.loads(out.read_text()))
    gate_files = {v: str(_fit_file(work, v, "gnss_ins_odo")) for v in variants if "gnss_ins_odo" in VARIANTS[v][1]}
    gate_files.update({"hand-set": str(HANDSET), "paper": "paper"})
    gates = {pname: _gate_by_true_error(work / "drive", f, fit_s) for pname, f in gate_files.items()}
    targets = {}
    for variant in variants:
        for config in VARIANTS[variant][1]:
            f, h = results[f"{config}/{variant}"], results[f"{config}/hand-set"]
            gain = 1.0 - f["rms_max_horizontal_m"] / h["rms_max_horizontal_m"]
            targets[f"{variant}/{config}_vs_handset_rms_gain"] = {"value": gain, "target": 0.20, "pass": bool(gain >= 0.20)}
        if f"gnss_ins_odo/{variant}" in results:
            pct = results[f"gnss_ins_odo/{variant}"]["mean_percent_of_distance"]
            targets[f"{variant}/gnss_ins_odo_percent_of_distance"] = {"value": pct, "target": 2.0, "pass": bool(pct <= 2.0)}
    return {
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "python": platform.python_version()},
        "fit_span_s": [0.0, fit_s],
        "fits": fits,
        "runs": results,
        "gate_by_true_error": gates,
        "targets": targets,
        "wall_s": time.perf_counter() - t0,
    }


def markdown(rep: dict) -> str:
    lines = ["| config | params | RMS max horiz. [m] | mean % dist | worst [m] | nis_mean | NIS pos / vel / odo / baro "
             "| gated pos / vel / odo / baro |", "|---|---|---:|---:|---:|---:|---|---|"]
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    for key, r in rep["runs"].items():
        config, pname = key.split("/")
        label = "full (synth. baro)" if config == "full" else config
        nis = " / ".join(fmt(r["nis_by_sensor"][s]) for s in ("gnss_pos", "gnss_vel", "odo", "baro"))
        gated = " / ".join(str(r["gated_by_sensor"][s]) for s in ("gnss_pos", "gnss_vel", "odo", "baro"))
        lines.append(f"| {label} | {pname} | {r['rms_max_horizontal_m']:.2f} | {r['mean_percent_of_distance']:.2f} | "
                     f"{r['worst_m']:.1f} | {r['nis_mean']:.2f} | {nis} | {gated} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="the kingston2008 folder (../shared/data/kingston2008)")
    ap.add_argument("--work", type=Path, required=True, help="folder for the converted drives, fit and run reports")
    ap.add_argument("--fit-s", type=float, default=1500.0, help="fit on [0, FIT_S], test on [FIT_S, end] (s)")
    ap.add_argument("--reuse", action="store_true", help="keep converted drives and the fits already in --work")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"fitted model variants ({', '.join(VARIANTS)})")
    ap.add_argument("--report", type=Path)
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args(argv)
    variants = tuple(v for v in a.variants.split(",") if v)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {', '.join(unknown)}")
    rep = run_study(a.data, a.work, a.fit_s, a.reuse, variants)
    from navjax.io.atomic import atomic_write_text

    if a.report:
        atomic_write_text(a.report, json.dumps(rep, indent=2))
    table = markdown(rep)
    if a.markdown:
        atomic_write_text(a.markdown, table)
    print(table)
    print(json.dumps({"targets": rep["targets"], "gate_by_true_error": rep["gate_by_true_error"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
