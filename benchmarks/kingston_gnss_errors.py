"""How the Kingston GPS-only fixes err, against the SPAN reference (docs/kingston.md).

    python benchmarks/kingston_gnss_errors.py WORK/drive [--split 1500] [--report errors.json]

For the fit span (before ``--split`` s from the drive's start) and the test span (after it):
the position error's standard deviation per NED axis beside the median reported sigma, the error
normalized by the reported sigma, the correlation of |error| with the reported sigma, the 1-s
increments of the error (standard deviation, 99th percentile, kurtosis; 3 for a Gaussian) and the
number of 1-s horizontal jumps above 1 m and 3 m; and for the velocity the error's standard
deviation moving and at rest, its lag-1 autocorrelation and the lag that a regression on the
reference acceleration finds.  These are the facts the Gauss-Markov GNSS error and its jumps model.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def analyse(drive_dir: Path, split_s: float = 1500.0) -> dict:
    from navjax import earth
    from navjax.io import read_drive

    f = read_drive(drive_dir)
    d, tr = f.drive, f.truth
    g = np.flatnonzero(d.gnss_mask)
    t = d.t[g] - d.gnss_dt[g]
    ref = np.column_stack([np.interp(t, tr.t, tr.lla[:, k]) for k in range(3)])
    e = np.asarray(earth.dlla_to_ned(d.gnss_lla[g] - ref, ref))
    sig = d.gnss_pos_sigma[g]
    gv = np.flatnonzero(d.gnss_mask & d.gnss_vel_mask)
    tv = d.t[gv] - d.gnss_dt[gv]
    vref = np.column_stack([np.interp(tv, tr.t, tr.v_n[:, k]) for k in range(3)])
    acc = np.column_stack([np.interp(tv, tr.t, np.gradient(tr.v_n[:, k], tr.t)) for k in range(3)])
    ev = d.gnss_vel[gv] - vref
    t0 = d.t[0]
    out = {"drive": str(drive_dir), "split_s": split_s, "spans": {}}
    r = lambda x: np.round(np.asarray(x, dtype=float), 3).tolist()  # noqa: E731
    for name, m, mv in (("fit", t - t0 < split_s, tv - t0 < split_s), ("test", t - t0 >= split_s, tv - t0 >= split_s)):
        em, sm = e[m], sig[m]
        de, dt = np.diff(em, axis=0), np.diff(t[m])
        de = de[dt < 1.5]
        dh = np.hypot(de[:, 0], de[:, 1])
        c = de - de.mean(0)
        evm = ev[mv]
        moving = np.hypot(vref[mv, 0], vref[mv, 1]) > 1.0
        A = acc[mv]
        out["spans"][name] = {
            "fixes": int(m.sum()),
            "position_error_std_m": r(em.std(0)),
            "median_reported_sigma_m": r(np.median(sm, 0)),
            "normalized_error_std": r((em / sm).std(0)),
            "corr_abs_error_with_reported_sigma": r([np.corrcoef(np.abs(em[:, k]), sm[:, k])[0, 1] for k in range(3)]),
            "increment_1s_std_m": r(de.std(0)),
            "increment_1s_p99_m": r(np.percentile(np.abs(de), 99, axis=0)),
            "increment_1s_kurtosis": r((c**4).mean(0) / c.var(0) ** 2),
            "horizontal_jumps_over_1m": int((dh > 1).sum()),
            "horizontal_jumps_over_3m": int((dh > 3).sum()),
            "increments": int(len(dh)),
            "velocity_error_std_moving_m_per_s": r(evm[moving].std(0)),
            "velocity_error_std_at_rest_m_per_s": r(evm[~moving].std(0)),
            "velocity_error_lag1_autocorrelation": r([np.corrcoef(evm[:-1, k], evm[1:, k])[0, 1] for k in range(3)]),
            "velocity_lag_from_acceleration_s": r([-np.sum(A[:, k] * evm[:, k]) / np.sum(A[:, k] ** 2) for k in range(2)]),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drive", type=Path, help="the converted Kingston drive (navjax convert kingston)")
    ap.add_argument("--split", type=float, default=1500.0)
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    from navjax.report import strict_json, write_report

    rep = analyse(a.drive, a.split)
    if a.report:
        write_report(a.report, rep)
    print(strict_json(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
