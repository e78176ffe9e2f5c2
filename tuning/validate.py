"""Held-out validation of a fit: the filter's likelihood and outage errors on data it was not fitted on.

``navjax fit DRIVE --span :1500 --validate 1500:`` (or ``--validate-drives DIR ...``) runs the filter
with fixed parameters, once with the start values and once with the fitted ones, on each
validation drive, and reports for each parameter set

- the innovation log-likelihood of the whole run (the filter's own, :attr:`navjax.inputs.Result.loglik`)
  and per row used;
- per sensor (gnss_pos, gnss_vel, odo, baro) the log-likelihood of that sensor's innovations
  alone: the marginal of its block of each epoch's applied innovations ``z_used ~ N(0, S_used)``
  (:class:`navjax.inputs.EpochOut`) plus its terms outside them (``loglik_rest``: the density of
  each block the gate rejected, the GNSS jump mixture), with the rows it scored and the updates
  the gate rejected.  A
  sensor's marginal is not a part of the total: the rows of one update stage are correlated
  through the state (GNSS position, velocity and barometer share stage B), so the marginals do
  not add up to it;
- where the drive has a reference (``truth.nav``), the KF-GINS outage errors
  (:func:`navjax.protocols.evaluate_kfgins`, the figures of ``navjax run --outage-protocol kfgins``).

The filter scores every row it saw, applied or gated, so two parameter sets score the same rows
of a drive; the per-row figures are the totals over those rows.  The update writes an applied row's innovation and covariance and a
switched-off row as ``z = 0`` with a unit row and column of ``S`` (navjax/kalman.py,
``mask_rows``); that is how :func:`applied_rows` tells them apart.
"""

from __future__ import annotations

import jax
import numpy as np

from navjax.kalman import LOG_2PI


def applied_rows(z, S) -> np.ndarray:
    """(n, m) bool: the rows of each epoch's ``z_used`` (n, m), ``S_used`` (n, m, m) that were applied."""
    z, S = np.asarray(z), np.asarray(S)
    eye = np.eye(S.shape[-1])
    unit = np.all(S == eye[None], axis=2) & np.all(S == eye[None], axis=1)
    return ~(unit & (z == 0.0))


def block_loglik(z, S, idx):
    """Log-likelihood of the rows ``idx`` of every epoch's innovation alone (the marginal of
    ``N(0, S)`` over those rows), summed over the epochs, and the number of rows applied."""
    idx = np.asarray(idx)
    z, S = np.asarray(z), np.asarray(S)
    zb, Sb = z[:, idx], S[:, idx][:, :, idx]
    m = applied_rows(z, S)[:, idx].sum(axis=1)
    _, logdet = np.linalg.slogdet(Sb)  # a row not applied is a unit row: log 1 = 0, z = 0
    q = np.einsum("ka,ka->k", zb, np.linalg.solve(Sb, zb[..., None])[..., 0])
    return float(np.sum(-0.5 * (q + logdet + m * LOG_2PI))), int(m.sum())


def evaluate(folder, params, config: str, *, gating, settle: float = 180.0, prep=None) -> dict:
    """One parameter set on one validation drive (module docstring)."""
    from navjax import inputs
    from navjax import protocols, runner

    prep = prep or runner.prepare(folder)
    res = runner.run(prep, params, config, (), gating=gating, likelihood_terms=True)
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    by = {}
    for j, name in enumerate(inputs.SENSORS):
        r = inputs.ROWS[name]
        ll, m = block_loglik(out.z_used, out.S_used, np.arange(r.start, r.stop))
        gated = out.gated[:, j]
        ll += float(np.sum(out.loglik_rest[:, j]))  # its gated blocks, the GNSS jump mixture
        m += int(np.sum(out.nis_dof[gated, j]))
        by[name] = {"log_likelihood": ll if m else None, "rows": m,
                    "per_row": ll / m if m else None, "gated": int(out.gated[:, j].sum())}
    rows = int(res.n_rows)
    rep = {"log_likelihood": float(res.loglik), "rows": rows,
           "per_row": float(res.loglik) / rows if rows else None, "by_sensor": by, "outage_protocol": None}
    if folder.truth is not None:
        rep["outage_protocol"] = protocols.evaluate_kfgins(prep, params, config, folder, gating=gating, settle=settle)
    return rep


def _pool(per_drive: list) -> dict:
    """Totals over the validation drives (outages pooled over the drives with a reference)."""
    tot = {"log_likelihood": sum(d["log_likelihood"] for d in per_drive), "rows": sum(d["rows"] for d in per_drive)}
    tot["per_row"] = tot["log_likelihood"] / tot["rows"] if tot["rows"] else None
    by = {}
    for name in per_drive[0]["by_sensor"]:
        parts = [d["by_sensor"][name] for d in per_drive]
        m = sum(p["rows"] for p in parts)
        ll = sum(p["log_likelihood"] or 0.0 for p in parts)
        by[name] = {"log_likelihood": ll if m else None, "rows": m, "per_row": ll / m if m else None,
                    "gated": sum(p["gated"] for p in parts)}
    tot["by_sensor"] = by
    windows = [w for d in per_drive if d["outage_protocol"] for w in d["outage_protocol"]["windows"]]
    if windows:
        mh = np.array([w["max_horizontal_error_m"] for w in windows])
        dist = np.array([w["distance_m"] for w in windows])
        tot["outage_protocol"] = {
            "outages": len(windows),
            "rms_max_horizontal_error_m": float(np.sqrt(np.mean(mh**2))),
            "mean_max_horizontal_error_percent_of_distance": float(np.mean(100 * mh / np.maximum(dist, 1e-9))),
            "worst_max_horizontal_error_m": float(np.max(mh)),
        }
    else:
        tot["outage_protocol"] = None
    tot["per_drive"] = per_drive
    return tot


def held_out(folders, sets: dict, config: str, *, gating, settle: float = 180.0, preps=None) -> dict:
    """The ``validation`` section of the fit report: each parameter set of ``sets`` (name ->
    navjax.params.Params; ``start`` and ``fitted``) on every validation drive, and the verdict
    (``preps``: the drives' navjax.runner.Prepared, if already made)."""
    from navjax import runner

    preps = preps or [runner.prepare(f) for f in folders]
    rep = {
        "drives": [{"path": str(f.path), "t_first": float(f.drive.t[0]), "t_last": float(f.drive.t[-1]),
                    "reference": f.truth is not None} for f in folders],
        "settle_s": settle,
    }
    for name, p in sets.items():
        rep[name] = _pool([evaluate(f, p, config, gating=gating, settle=settle, prep=pr)
                           for f, pr in zip(folders, preps)])
    if "start" in sets and "fitted" in sets:
        a, b = rep["start"]["per_row"], rep["fitted"]["per_row"]
        d = None if a is None or b is None else b - a
        rep["fitted_minus_start_nats_per_row"] = d
        rep["fitted_worse"] = bool(d is not None and d < 0)
    return rep
