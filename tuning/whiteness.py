"""Whiteness of the innovations, and the GNSS error's correlation time read from them.

A filter whose model is right has white innovations (Mehra 1970, "On the identification of
variances and adaptive Kalman filtering"): each one is independent of the ones before.  GNSS
position errors that wander (multipath, the receiver's own smoothing) and that the model takes as
white leave the GNSS position innovations correlated over about the errors' correlation time;
docs/whiteness.md shows it on the real Kingston drive (lag-1 autocorrelation 0.82, falling to
1/e in 8-9 s).

The Gauss-Markov block (``--states gnss_gm``) models that error, but its correlation time and
the INS error states explain one slow drift of the fixes together: on a real drive the maximum
likelihood can slide along that ridge to a correlation time of minutes, where the block soaks up
the INS velocity error (docs/kingston.md).  :func:`correlation_time` is a moment estimate that
does not share the ridge: the e-folding time of the normalized GNSS position innovations of a
run with the block off, ``navjax fit --gm-tau auto`` sets ``gnss.pos_corr_tau_s`` to it and holds it.
It reads short of a long correlation time (the filter follows part of a slow error into its INS
states; 20 s reads 8-11 s in simulation, docs/whiteness.md), so on a drive whose error is one
Gauss-Markov process the maximum-likelihood tau (``--gm-tau fit``, the default) is the better one.

The innovations are the applied ones, each row divided by its own predicted sigma
(``z_used / sqrt(diag S_used)``, navjax.inputs.EpochOut), on the epoch grid: an epoch without the
row (no fix, an outage, a gated fix) is a gap, and the autocorrelation at lag L averages the
products of the pairs L epochs apart that both have it.
"""

from __future__ import annotations

import numpy as np

from navjax.inputs import ROWS

MAX_LAG_S = 60.0  # the longest lag looked at [s]


def autocorrelation(x, present, max_lag: int) -> np.ndarray:
    """(max_lag + 1,) sample autocorrelation of the series ``x`` (n,) at lags 0..max_lag, over the
    pairs that both have a value (``present`` (n,) bool), about the mean of the present values."""
    x, present = np.asarray(x, dtype=float), np.asarray(present, dtype=bool)
    if present.sum() < 2:
        return np.full(max_lag + 1, np.nan)
    d = np.where(present, x - x[present].mean(), 0.0)
    var = np.sum(d * d) / present.sum()
    acf = np.full(max_lag + 1, np.nan)
    for lag in range(max_lag + 1):
        both = present[: x.size - lag] & present[lag:]
        if both.any() and var > 0:
            acf[lag] = np.sum(d[: x.size - lag] * d[lag:] * both) / both.sum() / var
    return acf


def innovation_acf(out, sensor: str = "gnss_pos", max_lag: int = 60) -> np.ndarray:
    """(max_lag + 1,) autocorrelation of a sensor's normalized applied innovations (module
    docstring), averaged over its rows (N, E, D for the GNSS position).  ``out``: the EpochOut of
    a run with its likelihood terms (``runner.run(..., likelihood_terms=True)``)."""
    from tuning.validate import applied_rows

    z, S = np.asarray(out.z_used), np.asarray(out.S_used)
    applied = applied_rows(z, S)
    acfs = []
    for r in range(ROWS[sensor].start, ROWS[sensor].stop):
        on = applied[:, r]
        x = np.where(on, z[:, r] / np.sqrt(np.where(on, S[:, r, r], 1.0)), 0.0)
        acfs.append(autocorrelation(x, on, max_lag))
    return np.nanmean(np.stack(acfs), axis=0) if acfs else np.full(max_lag + 1, np.nan)


def correlation_time(acf, dt: float) -> float | None:
    """The e-folding time of an autocorrelation ``acf`` at lags 0, dt, 2 dt, ... [s]: where it
    first falls below 1/e, interpolated in log between the two lags around it (the correlation
    time of a first-order Gauss-Markov process, whose autocorrelation is exp(-lag / tau)).  Below
    the first lag it is ``-dt / ln(acf[1])``; None where the autocorrelation does not fall below
    1/e within the lags given, or is not positive at lag 1 (white: no time to give)."""
    acf = np.asarray(acf, dtype=float)
    target = np.exp(-1.0)
    if acf.size < 2 or not np.isfinite(acf[1]) or acf[1] <= 0.0:
        return None
    if acf[1] < target:
        return float(-dt / np.log(acf[1]))
    for lag in range(2, acf.size):
        a0, a1 = acf[lag - 1], acf[lag]
        if np.isfinite(a1) and a1 < target:
            if a1 <= 0.0:
                return float(dt * lag)  # crossed zero within one lag: take the lag
            frac = (np.log(a0) - np.log(target)) / (np.log(a0) - np.log(a1))
            return float(dt * (lag - 1 + frac))
    return None


def gnss_correlation(preps, params, config: str, gating) -> dict:
    """The GNSS position innovations' autocorrelation and correlation time of ``params`` with the
    Gauss-Markov block off (module docstring), pooled over the prepared drives ``preps`` (each
    drive's autocorrelation weighted by its applied fixes).  Returns ``{"tau_s", "epoch_s",
    "lags_s", "acf", "fixes"}``; ``tau_s`` is None where the innovations are white."""
    import jax.numpy as jnp

    from navjax import runner

    white = params.replace(gnss__pos_corr_sigma_m=jnp.asarray(0.0))
    acfs, weights, dts = [], [], []
    for prep in preps:
        res = runner.run(prep, white, config, (), gating=gating, likelihood_terms=True)
        t = np.asarray(res.epochs.t)
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        max_lag = max(1, int(round(MAX_LAG_S / dt)))
        acf = innovation_acf(res.epochs, "gnss_pos", max_lag)
        n = int(np.asarray(res.epochs.used)[:, 0].sum())
        acfs.append(acf)
        weights.append(n)
        dts.append(dt)
    dt = float(np.median(dts))
    size = min(a.size for a in acfs)
    w = np.asarray(weights, dtype=float)
    acf = np.nansum(np.stack([a[:size] for a in acfs]) * w[:, None], axis=0) / max(w.sum(), 1.0)
    return {"tau_s": correlation_time(acf, dt), "epoch_s": dt, "lags_s": (np.arange(size) * dt).tolist(),
            "acf": acf.tolist(), "fixes": int(w.sum())}
