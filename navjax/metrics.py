"""Accuracy metrics against a reference: trajectory RMS and the outage drift of seed Table 4.

Errors are filter minus reference in local NED metres.  At an outage end the error is read from
the filter *before* the first GNSS update after re-acquisition, which is also the seed's
definition without truth: the jump to the first fix after the outage.
"""

from __future__ import annotations

import numpy as np

from navjax import eager


def interp_truth(truth, t):
    """Reference lla at times t (linear; longitude unwrapped); NaN outside the reference span."""
    lla = np.empty((len(t), 3))
    for k in range(3):
        col = np.unwrap(truth.lla[:, k]) if k == 1 else truth.lla[:, k]
        lla[:, k] = np.interp(t, truth.t, col, left=np.nan, right=np.nan)
    return lla


def ned_error(lla, lla_ref):
    """Filter minus reference position in NED metres, (n, 3).  In NumPy (navjax.eager's twin of
    navjax.earth.dlla_to_ned): eager ``jax.numpy`` here compiled a dozen small programs for every
    new epoch count, so a drive of another length recompiled them although the filter's program
    was found in the cache (navjax.epochs, "Buckets")."""
    return eager.dlla_to_ned(np.asarray(lla) - lla_ref, lla_ref)


def position_rms(t, lla, truth):
    """Horizontal and vertical RMS over the epochs covered by the reference."""
    ref = interp_truth(truth, t)
    ok = np.all(np.isfinite(ref), axis=1)
    e = ned_error(lla[ok], ref[ok])
    return {
        "horizontal": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        "vertical": float(np.sqrt(np.mean(e[:, 2] ** 2))),
        "epochs": int(ok.sum()),
    }


def path_length(lla):
    """Horizontal distance along a sequence of positions [m]."""
    if len(lla) < 2:
        return 0.0
    d = ned_error(lla[1:], lla[:-1])
    return float(np.sum(np.hypot(d[:, 0], d[:, 1])))


def outage_metrics(out, windows, truth=None, gnss=None):
    """Seed Table-4 metrics of each outage window [start, end).

    Args:
      out: filter EpochOut as NumPy arrays.
      windows: iterable of (start, end) in drive time.
      truth: navjax.io.Truth or None; without it the error is the jump to the first GNSS fix
        after the outage (``gnss``: (t_fix, lla_fix) arrays of the drive's fixes).
    """
    t = np.asarray(out.t)
    rows = []
    for a, b in windows:
        inside = (t > a) & (t <= b + 1e-9)
        end = np.flatnonzero(t >= b - 1e-9)
        if not inside.any() or not end.size:
            why = ("the drive ends before the window does" if not end.size
                   else "no filter epoch inside the window")
            rows.append({"start_s": a, "end_s": b, "valid": False, "why": why})
            continue
        k = int(end[0])
        lla_end = np.asarray(out.lla_prior[k])
        sig = np.asarray(out.sigma_pos_prior[k])
        idx = np.flatnonzero(inside)
        if truth is not None:
            ref_end = interp_truth(truth, t[k : k + 1])[0]
            e_end = ned_error(lla_end[None], ref_end[None])[0]
            ref_in = interp_truth(truth, t[idx])
            e_in = ned_error(np.asarray(out.lla_prior)[idx], ref_in)
            dist = path_length(interp_truth(truth, np.concatenate([[a], t[idx]])))
            source = "truth"
        else:
            t_fix, lla_fix = gnss
            j = np.flatnonzero(t_fix >= b - 1e-9)
            if not j.size:
                rows.append({"start_s": a, "end_s": b, "valid": False,
                             "why": "no reference and no GNSS fix after the window to measure the error against"})
                continue
            e_end = ned_error(lla_end[None], lla_fix[j[0]][None])[0]
            e_in = e_end[None]
            dist = path_length(np.asarray(out.lla)[idx])
            source = "reacquisition_jump"
        h_in = np.hypot(e_in[:, 0], e_in[:, 1])
        h_end = float(np.hypot(e_end[0], e_end[1]))
        rows.append(
            {
                "start_s": float(a),
                "end_s": float(b),
                "valid": True,
                "reference": source,
                "distance_m": dist,
                "horizontal_error_m": h_end,
                "vertical_error_m": float(abs(e_end[2])),
                "max_horizontal_error_m": float(np.nanmax(np.append(h_in, h_end))),
                "error_percent_of_distance": float(100.0 * h_end / dist) if dist > 0 else None,
                "predicted_horizontal_sigma_m": float(np.hypot(sig[0], sig[1])),
                "predicted_vertical_sigma_m": float(sig[2]),
            }
        )
    return rows
