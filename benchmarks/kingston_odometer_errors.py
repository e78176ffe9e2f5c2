"""How the odometer and the non-holonomic constraints err on a real drive, by the dynamics.

    python benchmarks/kingston_odometer_errors.py DRIVE [--params examples/kingston_handset.toml] \
        [--config gnss_ins_odo] [--report odo.json]

Runs the filter with full GNSS over the whole drive and bins the odometer rows' innovations
(speed, lateral, vertical: ``C_bn v_n - v_odo_b``; navjax.measurements.odometer) of the moving
epochs (odometer speed > 1 m/s) by the lateral acceleration ``|w_z v|``, the along-track
acceleration (central differences of the odometer speed), the speed and the yaw rate, and fits
``lateral = c0 + l w_z + k w_z v`` (a lever arm ``l`` from the IMU to the rear axle, side slip
``k``) and ``speed = c0 + tau a + s v`` (a time error ``tau``, a scale ``s``).  This is the
evidence for ``--states odo_dynamics`` (README, "the model"; docs/kingston.md): a white sigma per
row cannot describe innovations whose RMS grows 2-3x in turns and speed changes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EDGES_ACC = (0.0, 0.1, 0.3, 0.6, 1.0, 1.5, 2.5, 5.0)
EDGES_SPEED = (1.0, 3.0, 6.0, 9.0, 12.0, 16.0, 40.0)
EDGES_RATE = (0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 1.0)


def _bins(x, z, ok, edges):
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = ok & (x >= lo) & (x < hi)
        if m.sum() < 10:
            continue
        rms = np.sqrt(np.mean(z[m] ** 2, axis=0))
        rows.append({"bin": [lo, hi], "n": int(m.sum()), "rms_speed": float(rms[0]), "rms_lateral": float(rms[1]),
                     "rms_vertical": float(rms[2])})
    return rows


def analyse(drive: Path, params: str, config: str) -> dict:
    import jax

    from navjax import params as prm
    from navjax import runner
    from navjax.io import read_drive

    prep = runner.prepare(read_drive(drive))
    res = runner.run(prep, prm.load(params), config)
    e, ep = jax.device_get(res.epochs), jax.device_get(prep.epochs)
    z = np.asarray(e.innovation)[:, 6:9]
    k = np.clip(np.asarray(ep.odo_idx), 0, ep.dt.shape[1] - 1)
    nb = np.arange(k.size)
    dt = np.where(ep.dt[nb, k] > 0, ep.dt[nb, k], 1.0)
    w_z = ep.dtheta[nb, k, 2] / dt
    v = np.asarray(ep.odo_speed)
    a = np.gradient(v, np.asarray(ep.t_end))
    ok = (np.asarray(ep.odo_idx) >= 0) & np.asarray(e.used)[:, 2] & (np.abs(v) > 1.0)
    A = np.stack([np.ones(ok.sum()), w_z[ok], w_z[ok] * v[ok]], 1)
    c_lat, *_ = np.linalg.lstsq(A, z[ok, 1], rcond=None)
    B = np.stack([np.ones(ok.sum()), a[ok], v[ok]], 1)
    c_spd, *_ = np.linalg.lstsq(B, z[ok, 0], rcond=None)
    return {
        "drive": str(drive), "params": params, "config": config, "moving_epochs": int(ok.sum()),
        "by_lateral_acceleration_m_per_s2": _bins(np.abs(w_z * v), z, ok, EDGES_ACC),
        "by_along_track_acceleration_m_per_s2": _bins(np.abs(a), z, ok, EDGES_ACC),
        "by_speed_m_per_s": _bins(np.abs(v), z, ok, EDGES_SPEED),
        "by_yaw_rate_rad_per_s": _bins(np.abs(w_z), z, ok, EDGES_RATE),
        "lateral_fit": {"c0_m_per_s": float(c_lat[0]), "lever_m": float(c_lat[1]), "slip_s": float(c_lat[2]),
                        "rms_before": float(np.sqrt(np.mean(z[ok, 1] ** 2))),
                        "rms_after": float(np.sqrt(np.mean((z[ok, 1] - A @ c_lat) ** 2)))},
        "speed_fit": {"c0_m_per_s": float(c_spd[0]), "time_error_s": float(c_spd[1]), "scale": float(c_spd[2]),
                      "rms_before": float(np.sqrt(np.mean(z[ok, 0] ** 2))),
                      "rms_after": float(np.sqrt(np.mean((z[ok, 0] - B @ c_spd) ** 2)))},
    }


def _print(rep: dict) -> None:
    print(f"{rep['drive']}: {rep['moving_epochs']} moving odometer epochs, {rep['config']}, {rep['params']}")
    for key, name in (("by_lateral_acceleration_m_per_s2", "|a_lat| = |w_z v| [m/s^2]"),
                      ("by_along_track_acceleration_m_per_s2", "|a_x| [m/s^2]"),
                      ("by_speed_m_per_s", "speed [m/s]"), ("by_yaw_rate_rad_per_s", "|w_z| [rad/s]")):
        print(f"\n{name:28s}     n   RMS speed / lateral / vertical innovation [m/s]")
        for r in rep[key]:
            lo, hi = r["bin"]
            print(f"  [{lo:5.2f}, {hi:5.2f}) {r['n']:12d}   {r['rms_speed']:.3f} / {r['rms_lateral']:.3f} / {r['rms_vertical']:.3f}")
    lf, sf = rep["lateral_fit"], rep["speed_fit"]
    print(f"\nlateral = {lf['c0_m_per_s']:+.3f} + {lf['lever_m']:+.3f} m w_z + {lf['slip_s']:+.3f} s w_z v"
          f"  (RMS {lf['rms_before']:.3f} -> {lf['rms_after']:.3f} m/s)")
    print(f"speed   = {sf['c0_m_per_s']:+.3f} + {sf['time_error_s']:+.3f} s a + {sf['scale']:+.4f} v"
          f"  (RMS {sf['rms_before']:.3f} -> {sf['rms_after']:.3f} m/s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("drive", type=Path)
    ap.add_argument("--params", default=str(REPO / "examples" / "kingston_handset.toml"))
    ap.add_argument("--config", default="gnss_ins_odo")
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    import navjax  # noqa: F401  (x64)

    rep = analyse(a.drive, a.params, a.config)
    _print(rep)
    if a.report:
        from navjax.io.atomic import atomic_write_text

        atomic_write_text(a.report, json.dumps(rep, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
