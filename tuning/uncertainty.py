"""Standard errors at the optimum and the parameters the data cannot identify.

The covariance of the fitted log-parameters is the inverse of the information matrix at the
optimum: by default the expected Fisher information of the innovations (tuning.loss, one
forward-mode pass), optionally the Hessian of the negative log-posterior (observed information,
n reverse passes).
A parameter is flagged *unidentifiable* when
  - its standard error exceeds ``max_std`` (default 0.5: the data cannot pin it to within a
    factor e^0.5 = 1.65), or
  - its correlation with another fitted parameter exceeds ``max_corr`` in magnitude (0.95), or
  - the information matrix is not positive definite along it (a flat or saddle direction).
Such parameters are reported as flagged, never as if known.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Uncertainty(NamedTuple):
    std: np.ndarray  # (n,) standard error of ln(parameter); inf where undefined
    corr: np.ndarray  # (n, n)
    unidentifiable: list  # indices
    reasons: dict  # index -> reason
    hessian_pd: bool


def from_information(H, *, max_std: float = 0.5, max_corr: float = 0.95, signed=None) -> Uncertainty:
    """``signed`` (n,) bool: the coordinates that are SI values (a lever arm, tuning.parameters),
    whose standard error ``max_std`` is in their unit (m), not in ln."""
    H = np.asarray(H, dtype=np.float64)
    H = 0.5 * (H + H.T)
    n = H.shape[0]
    w, V = np.linalg.eigh(H)
    pd = bool(np.all(w > 0) and np.all(np.isfinite(w)))
    # pseudo-inverse over the positive directions; a non-positive direction gives inf variance
    tol = max(np.max(np.abs(w)), 1e-300) * 1e-12
    inv_w = np.where(w > tol, 1.0 / np.where(w > tol, w, 1.0), 0.0)
    C = (V * inv_w) @ V.T
    var = np.diag(C).copy()
    flat = np.abs(V[:, w <= tol]).max(axis=1) > 1e-3 if np.any(w <= tol) else np.zeros(n, bool)
    var[flat] = np.inf
    std = np.sqrt(np.maximum(var, 0.0))
    d = np.sqrt(np.where(np.isfinite(var) & (var > 0), var, np.nan))
    corr = C / np.outer(d, d)
    reasons = {}
    for i in range(n):
        if not np.isfinite(std[i]):
            reasons[i] = "flat or saddle direction of the likelihood"
        elif std[i] > max_std:
            unit = "of the value (m)" if signed is not None and signed[i] else "of ln(value)"
            reasons[i] = f"standard error {std[i]:.2f} {unit} > {max_std}"
        else:
            others = [j for j in range(n) if j != i and np.isfinite(corr[i, j]) and abs(corr[i, j]) > max_corr]
            if others:
                reasons[i] = "correlated with " + ", ".join(str(j) for j in others)
    return Uncertainty(std, corr, sorted(reasons), reasons, pd)
