"""Which parameter makes the difference between two Kingston parameter files: one group of keys
at a time from OTHER into BASE, each run on the test span with the KF-GINS protocol.

    python benchmarks/kingston_ablation.py --drive /tmp/ks4/drive --base examples/kingston_handset.toml \
        --other /tmp/ks4/fitted-gm-vout.toml --work /tmp/ablation [--config gnss_ins_odo] [--span 1500:]

Prints (and writes with ``--report``) the RMS of the per-outage maximum horizontal error of BASE
and of BASE with each group swapped in (a key absent from OTHER is taken out of BASE, so it falls
back to the `paper` value).  Run it both ways round to see interactions.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tomllib
from pathlib import Path

GROUPS = {
    "gyro ARW": [("imu", "gyro_arw_deg_per_sqrt_h")],
    "accel VRW": [("imu", "accel_vrw_m_per_s_per_sqrt_h")],
    "gyro bias": [("imu", "gyro_bias_deg_per_h")],
    "accel bias": [("imu", "accel_bias_mg")],
    "gyro bias RW": [("imu", "gyro_bias_rw_deg_per_h_per_sqrt_h")],
    "accel bias RW": [("imu", "accel_bias_rw_mg_per_sqrt_h")],
    "GNSS position sigma": [("gnss", "pos_sigma_h_m"), ("gnss", "pos_sigma_v_m")],
    "GNSS Gauss-Markov + jumps": [("gnss", k) for k in ("pos_corr_sigma_m", "pos_corr_tau_s", "pos_jump_sigma_m",
                                                         "pos_jump_prob")],
    "GNSS velocity sigma": [("gnss", "vel_sigma_m_per_s"), ("gnss", "vel_sigma_v_m_per_s")],
    "GNSS velocity outliers": [("gnss", "vel_outlier_sigma_m_per_s"), ("gnss", "vel_outlier_prob")],
    "odometer speed sigma": [("odometer", "speed_sigma_m_per_s")],
    "NHC sigma": [("odometer", "nhc_sigma_m_per_s")],
    "odometer dynamics": [("odometer", k) for k in ("lever_sigma_m", "slip_sigma_s", "speed_accel_sigma_s")],
    "odometer lever arm": [("odometer", k) for k in ("lever_x_m", "lever_y_m", "lever_z_m")],
    "odometer scale factor": [("odometer", "scale_factor_error")],
    "odometer misalignment": [("odometer", "yaw_misalignment_deg"), ("odometer", "pitch_misalignment_deg")],
    "priors": [("priors", k) for k in ("pos_sigma_m", "vel_sigma_m_per_s", "roll_pitch_sigma_deg", "yaw_sigma_deg")],
}


def _dump(d: dict, path: Path) -> None:
    lines = []
    for sec, kv in d.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {v!r}" for k, v in kv.items()]
    path.write_text("\n".join(lines) + "\n")


def _rms(drive, params: dict, name: str, work: Path, config: str, span: str) -> float:
    from navjax.cli import main

    pfile, rep = work / f"{name}.toml", work / f"{name}.json"
    _dump(params, pfile)
    rc = main(["run", str(drive), "--span", span, "--config", config, "--params", str(pfile),
               "--outage-protocol", "kfgins", "--report", str(rep)])
    if rc != 0:
        raise SystemExit(f"navjax run failed for {name} (exit {rc})")
    return json.loads(rep.read_text())["protocol"]["rms_max_horizontal_error_m"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", type=Path, required=True)
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--other", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--config", default="gnss_ins_odo")
    ap.add_argument("--span", default="1500:")
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    base, other = (tomllib.loads(p.read_text()) for p in (a.base, a.other))
    rows = {"base": _rms(a.drive, base, "base", a.work, a.config, a.span)}
    for i, (group, keys) in enumerate(GROUPS.items()):
        d, changed = copy.deepcopy(base), False
        for sec, key in keys:
            if key in other.get(sec, {}):
                d.setdefault(sec, {})[key], changed = other[sec][key], True
            elif key in d.get(sec, {}):
                del d[sec][key]
                changed = True
        if changed:
            rows[group] = _rms(a.drive, d, f"swap{i}", a.work, a.config, a.span)
    print(f"RMS max horizontal error [m], {a.config}, {a.base.name} with one group of {a.other.name}:", file=sys.stderr)
    for k, v in rows.items():
        print(f"  {k:28s} {v:7.3f}" + ("" if k == "base" else f"  ({v - rows['base']:+.3f})"))
    if a.report:
        from navjax.io.atomic import atomic_write_text

        atomic_write_text(a.report, json.dumps({"base": str(a.base), "other": str(a.other), "config": a.config,
                                                "span": a.span, "rms_max_horizontal_error_m": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
