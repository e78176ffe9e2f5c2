"""The run report's keys from a filter result: accuracy against the truth, consistency (NIS),
the gate's and the IMU's events, the start-up, the optional states and the outage metrics.

``navjax run``, ``navjax smooth``, :func:`navjax.api.run` and the notebooks all read a run this way.
"""

from __future__ import annotations

import numpy as np


def summarize(res, prep, folder, windows):
    """The report's accuracy and consistency keys of a filter Result (navjax.runner.run) on the
    prepared drive ``prep`` of ``folder`` with the outage ``windows``; and the per-epoch outputs as
    NumPy arrays (``(report, out)``)."""
    from navjax import inputs, metrics

    out = numpy_tree(res.epochs)
    used = out.used
    nis = {}
    for j, name in enumerate(inputs.SENSORS):
        m = used[:, j]
        nis[name] = {
            "mean": float(out.nis[m, j].mean()) if m.any() else None,
            "dof": int(out.nis_dof[m, j].max()) if m.any() else 0,
            "updates": int(m.sum()),
        }
    norm = out.nis[used] / np.maximum(out.nis_dof[used], 1)
    gated = {name: int(out.gated[:, j].sum()) for j, name in enumerate(inputs.SENSORS)}
    from navjax.report import fault_summary

    faults = fault_summary(out.fault, out.t)
    report = {
        "log_likelihood": float(res.loglik),
        **faults,
        "measurement_rows": int(res.n_rows),
        "nis_mean": float(norm.mean()) if norm.size else None,
        "nis_by_sensor": nis,
        "updates_gated": sum(gated.values()),
        "updates_gated_by_sensor": gated,
        "sensor_events": sensor_events(out),
        "epochs": int(len(out.t)),
        "epoch_samples": prep.K,
        "start": {
            "t": float(out.t[0] - prep.K * float(np.median(np.diff(folder.drive.t)))),
            "static_s": prep.info.static_s,
            "moving_start": prep.info.moving_start,
            "standstill_from": (prep.info.standstill or {}).get("source"),
            "standstill": prep.info.standstill,
            "rpy_deg": np.rad2deg(prep.info.rpy0).tolist(),
            "leveling_in_motion": prep.info.leveling,
            "heading": prep.info.heading,
        },
    }
    report["states"] = optional_states(out)
    if folder.truth is not None:
        report["position_rms_m"] = metrics.position_rms(out.t, out.lla, folder.truth)
    else:
        report["position_rms_m"] = None
    g = folder.drive
    fixes = (g.t[g.gnss_mask] - g.gnss_dt[g.gnss_mask], g.gnss_lla[g.gnss_mask])
    report["outages"] = metrics.outage_metrics(out, windows, folder.truth, fixes)
    if faults["faults"]:
        report["log_likelihood_note"] = (
            f"{faults['faults']} epochs had a numerical fault (S not positive definite or a non-finite state or "
            "covariance); a faulted update is skipped and makes the log-likelihood -inf (null in this JSON), "
            "so the total is not a likelihood of these parameters")
    return report, out


MAX_EVENTS = 20  # listed per sensor in a report (all are counted)


def sensor_events(out) -> dict:
    """Per sensor, the runs of rejected updates that reached navjax.filter.GATE_MAX_STREAK (a fault
    of the sensor or a filter that had drifted away): how many, how many epochs inflated the
    sigma of what the sensor measures, and the first MAX_EVENTS runs as [first, last] rejected
    epoch times; under ``imu`` the flagged IMU samples by kind (:func:`imu_events`).  Detected
    and handled, so not failures (``faults`` counts those)."""
    from navjax import filter as flt
    from navjax import inputs

    rep = {}
    for j, name in enumerate(inputs.SENSORS):
        g = out.gated[:, j].astype(int)
        edges = np.diff(np.r_[0, g, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        long = [(a, b) for a, b in zip(starts, ends) if b - a + 1 >= flt.GATE_MAX_STREAK]
        rep[name] = {"long_rejection_runs": len(long),
                     "inflated_epochs": int(out.inflated[:, j].sum()),
                     "runs": [[float(out.t[a]), float(out.t[b])] for a, b in long[:MAX_EVENTS]]}
    rep["imu"] = imu_events(out)
    return rep


def imu_events(out) -> dict:
    """Per kind of IMU fault (navjax.inputs.IMU_EVENTS: saturated or spiking gyro or accelerometer
    samples, whose increments got their error's variance in Qd): how many samples, in how many
    epochs, and the first MAX_EVENTS runs of consecutive epochs with such samples as [first, last]
    epoch times."""
    from navjax import inputs

    flagged = getattr(out, "imu_flagged", None)
    n = len(out.t)
    flagged = np.zeros((n, len(inputs.IMU_EVENTS)), dtype=int) if flagged is None else np.asarray(flagged)
    rep = {}
    for j, kind in enumerate(inputs.IMU_EVENTS):
        g = (flagged[:, j] > 0).astype(int)
        edges = np.diff(np.r_[0, g, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        rep[kind] = {"samples": int(flagged[:, j].sum()), "epochs": int(g.sum()),
                     "runs": [[float(out.t[a]), float(out.t[b])] for a, b in list(zip(starts, ends))[:MAX_EVENTS]]}
    return rep


def optional_states(out) -> dict:
    """The state count and, for the optional blocks (navjax.states.Layout), their estimates at the
    last epoch with sigma (scale factors in ppm) or, for the GNSS error, its RMS over the run."""
    from navjax import states as S

    lay = S.layout_of_size(out.sigma.shape[1])
    rep = {"count": lay.n, "names": list(lay.names[S.N:])}
    # sensor_est holds the estimates of the states from b_a on, in the state order
    est = lambda sl: out.sensor_est[:, sl.start - S.BA.start : sl.stop - S.BA.start]  # noqa: E731
    sig = out.sigma[-1]
    if lay.imu_scale:
        for name, sl in (("accel", lay.SA), ("gyro", lay.SG)):
            rep[f"{name}_scale_factor_ppm"] = {"estimate": (est(sl)[-1] * 1e6).tolist(), "sigma": (sig[sl] * 1e6).tolist()}
    if lay.gnss_gm:
        rep["gnss_error_estimate_rms_m"] = np.sqrt(np.mean(est(lay.GM) ** 2, axis=0)).tolist()
    return rep


def numpy_tree(tree):
    """Every leaf as a NumPy array (a filter output off the device)."""
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)
