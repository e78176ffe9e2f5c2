"""GNSS outage protocols: each gives outage windows ``[start, end)`` (drive time, seconds).

Windows are data (arrays), never a new compiled program: the filter masks the GNSS rows that
fall inside them (:func:`navjax.runner.outage_array`).

- :func:`parse_outage`: a window as the command line writes it, ``START:END`` in GPS seconds or
  ``+S:E`` from the drive's start; :func:`check_windows`: each ends inside the filtered drive.
- :func:`single`: one window (start, length).
- :func:`on_curves`: windows that start where the vehicle turns, as in the seed's experiment
  (the antenna was unplugged on a curve); chosen by the yaw rate of a reference trajectory.
- :func:`random_windows`: uniform random starts (explicit PRNG key).
- :func:`kfgins`: the KF-GINS evaluation (Niu et al. 2025): 60-s outages every 180 s, the whole
  schedule repeated with its first outage shifted by 0, 60 and 120 s, so that every part of the
  drive is inside an outage once.  :func:`evaluate_kfgins` runs the filter on that schedule and
  pools the outage errors (``navjax run --outage-protocol kfgins``, the held-out validation of
  ``navjax fit``).
"""

from __future__ import annotations

import jax
import numpy as np

from navjax.errors import NavjaxError


def parse_outage(text: str, t0: float):
    """``START:END`` in GPS seconds, or ``+S:E`` in seconds from the drive's start."""
    rel = text.startswith("+")
    body = text[1:] if rel else text
    try:
        a, b = (float(x) for x in body.split(":"))
    except ValueError:
        raise NavjaxError(f"outage must be START:END or +S:E seconds, got {text!r}", field="--outage") from None
    if rel:
        a, b = a + t0, b + t0
    if not b > a:
        raise NavjaxError(f"outage end must follow its start, got {text!r}", field="--outage")
    return a, b


def check_windows(windows, texts, prep, folder) -> None:
    """Each outage window must end inside the filtered drive, or its error cannot be measured
    (it would be reported as ``"valid": false``): one-line errors before the run.  ``texts``:
    how the user wrote each window (for the message); ``prep``: navjax.runner.Prepared."""
    t0, t_last = float(folder.drive.t[0]), float(folder.drive.t[-1])
    t_first = float(np.asarray(prep.epochs.t_end)[0])
    for (a, b), text in zip(windows, texts):
        if b > t_last + 1e-9:
            raise NavjaxError(f"outage {text!r} ends at {b - t0:.1f} s from the drive start, after the drive's "
                              f"last sample at {t_last - t0:.1f} s: the error at its end cannot be measured",
                              field="--outage")
        if b <= t_first:
            raise NavjaxError(f"outage {text!r} ends at {b - t0:.1f} s from the drive start, before the filter "
                              f"starts at {t_first - t0:.1f} s (after the start-up standstill)", field="--outage")


def single(start: float, length: float):
    return [(float(start), float(start) + float(length))]


def kfgins(t_first: float, t_last: float, length: float = 60.0, period: float = 180.0,
           shifts=(0.0, 60.0, 120.0), settle: float = 0.0):
    """KF-GINS schedule: a list of schedules (one per shift), each a list of windows.

    ``settle`` seconds at the start of the usable span are left without outages (filter
    convergence); windows must end before ``t_last``.
    """
    out = []
    for s in shifts:
        w, a = [], t_first + settle + s
        while a + length <= t_last:
            w.append((a, a + length))
            a += period
        out.append(w)
    return out


def evaluate_kfgins(prep, params, config: str, folder, *, gating, settle: float = 180.0, name: str = "kfgins"):
    """The KF-GINS schedule on one prepared drive: one filter run per shift (0, 60, 120 s; the
    same compiled program), each outage's errors (:func:`navjax.metrics.outage_metrics`, against
    ``folder.truth`` or, without one, the jump to the first fix after the outage) pooled: the RMS
    over the outages of the maximum horizontal error inside each, its mean in % of the distance
    driven, and the worst.

    Args:
      prep: navjax.runner.Prepared of ``folder``; params: navjax.params.Params; gating: the gate
        probability (None: off); settle: seconds without outages after the filter's start.
    """
    from navjax import metrics, runner

    shifts = (0, 60, 120)
    start = float(np.asarray(prep.epochs.t_end)[0])
    schedules = kfgins(start, float(folder.drive.t[-1]), shifts=shifts, settle=settle)
    g = folder.drive
    fixes = (g.t[g.gnss_mask] - g.gnss_dt[g.gnss_mask], g.gnss_lla[g.gnss_mask])
    rows, faults, first = [], 0, None
    for shift, windows in zip(shifts, schedules):
        res = runner.run(prep, params, config, windows, gating=gating)
        out = jax.tree_util.tree_map(np.asarray, res.epochs)
        bad = out.fault != 0
        faults += int(np.count_nonzero(bad))
        if bad.any():
            t_bad = float(out.t[np.argmax(bad)])
            first = t_bad if first is None else min(first, t_bad)
        for o in metrics.outage_metrics(out, windows, folder.truth, fixes):
            o["shift_s"] = shift
            if o.get("valid"):
                rows.append(o)
    mh = np.array([o["max_horizontal_error_m"] for o in rows])
    dist = np.array([o["distance_m"] for o in rows])
    return {
        "name": name,
        "outages": len(rows),
        "settle_s": settle,
        "faults": faults,  # epochs with a numerical fault, over the three shifts
        "first_fault_t": first,
        "rms_max_horizontal_error_m": float(np.sqrt(np.mean(mh**2))) if rows else None,
        "mean_max_horizontal_error_percent_of_distance": float(np.mean(100 * mh / np.maximum(dist, 1e-9))) if rows else None,
        "worst_max_horizontal_error_m": float(np.max(mh)) if rows else None,
        "windows": rows,
    }


def random_windows(key, n: int, length: float, t_min: float, t_max: float):
    """``n`` windows with starts uniform in [t_min, t_max - length], rounded to whole seconds."""
    if t_max - length <= t_min:
        raise NavjaxError(f"no room for {length:g}-s outages between {t_min:g} and {t_max:g} s", field="outage")
    u = np.asarray(jax.random.uniform(key, (n,), minval=t_min, maxval=t_max - length))
    starts = np.floor(u)
    return [(float(a), float(a) + length) for a in starts]


def on_curves(t, yaw_rate, length: float, n: int, t_min: float, min_rate_deg_s: float = 5.0,
              min_gap: float = 0.0):
    """Up to ``n`` windows that start at whole seconds where the reference yaw rate exceeds
    ``min_rate_deg_s`` (the vehicle is in a curve), spaced by at least ``min_gap`` seconds.

    Args:
      t: (N,) times of the reference; yaw_rate: (N,) [rad/s] (e.g. the true body z rate).
      t_min: earliest start (leave time for the filter to converge).
    """
    t = np.asarray(t)
    rate = np.abs(np.rad2deg(np.asarray(yaw_rate)))
    starts = []
    last = -np.inf
    for s in np.arange(np.ceil(t_min), t[-1] - length):
        i = int(np.searchsorted(t, s))
        if i < len(t) and rate[i] >= min_rate_deg_s and s - last >= max(min_gap, 1.0):
            starts.append(float(s))
            last = s
            if len(starts) == n:
                break
    if not starts:
        raise NavjaxError(f"no curve (yaw rate >= {min_rate_deg_s:g} deg/s) to place an outage on", field="placement")
    return [(a, a + length) for a in starts]
