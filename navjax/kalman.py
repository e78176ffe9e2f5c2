"""The generic Kalman update: one Cholesky of S gives the gain, the whitened innovation and the
log-likelihood together (navjax.linalg: plain XLA operations, no LAPACK call).

    S = H P H^T + R = L L^T
    K = P H^T S^-1                       (two triangular solves with L)
    dx = K z
    P+ = (I - K H) P (I - K H)^T + K R K^T            (Joseph form)
    log p(z) = -1/2 (w^T w + 2 sum log diag L + m log 2 pi),   w = L^-1 z

Rows of a stacked measurement may be switched off with a mask: an inactive row gets H = 0,
z = 0 and R = 1, so it decouples exactly (S block = 1, zero gain, zero residual) and is not
counted in m.  A factor that is not positive definite or not finite is reported as a fault and
the update is skipped (the prior is kept), never a crash.  Its log-likelihood is -inf, not 0: a
skipped update must not look like a likely one (a fit's loss is then +inf, so an optimizer step
onto such parameters is rejected, and a run's total says that something failed).
"""

from typing import NamedTuple

import jax.numpy as jnp

from navjax import linalg

LOG_2PI = 1.8378770664093453


class Update(NamedTuple):
    dx: jnp.ndarray  # (n,) state correction
    P: jnp.ndarray  # (n, n) posterior covariance
    loglik: jnp.ndarray  # () log-likelihood of z
    fault: jnp.ndarray  # () bool: S not positive definite or non-finite
    z: jnp.ndarray  # (m,) the masked innovation
    S: jnp.ndarray  # (m, m) its masked covariance


def mask_rows(z, H, R, active):
    """Switch rows off (module docstring): returns z, H, R with inactive rows decoupled."""
    a = active.astype(z.dtype)
    z = z * a
    H = H * a[:, None]
    R = R * jnp.outer(a, a) + jnp.diag(1.0 - a)
    return z, H, R


def update(P, z, H, R, active=None):
    """Kalman update of the error state (prior mean zero) with the masked rows of (z, H, R)."""
    if active is None:
        active = jnp.ones(z.shape[0], dtype=bool)
    z, H, R = mask_rows(z, H, R, active)
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    L = linalg.cholesky(S)
    fault = ~jnp.all(jnp.isfinite(L)) | ~jnp.all(jnp.isfinite(z))
    L = jnp.where(fault, jnp.eye(S.shape[0]), L)
    z = jnp.where(fault, 0.0, z)
    w = linalg.solve_lower(L, z)
    # K^T = S^-1 H P  (S symmetric): two triangular solves
    K = linalg.cho_solve(L, PHt.T).T
    dx = K @ z
    I_KH = jnp.eye(P.shape[0]) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    m = jnp.sum(active)
    loglik = -0.5 * (w @ w + 2.0 * jnp.sum(jnp.log(jnp.diagonal(L))) + m * LOG_2PI)
    ok = ~fault
    return Update(
        dx=jnp.where(ok, dx, 0.0),
        P=jnp.where(ok, P_new, P),
        loglik=jnp.where(ok, loglik, -jnp.inf),
        fault=fault,
        z=z,
        S=jnp.where(ok, S, jnp.eye(S.shape[0])),
    )


def gain(P, H, R):
    """The gain ``K = P H^T S^-1``, ``S = H P H^T + R``, of :func:`update` (rows already masked with
    :func:`mask_rows`): a covariance analysis without data (navjax.budget) needs the gains themselves."""
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    return linalg.solve_spd(S, H @ P).T


def density(P, z, H, R, m):
    """NIS ``z^T S^-1 z``, log-density ``log N(z; 0, S)`` and S = H P H^T + R of one block with
    ``m`` active rows (masked rows, :func:`mask_rows`, add nothing); a factor that is not finite
    gives NaN for the first two."""
    S = H @ P @ H.T + R
    S = 0.5 * (S + S.T)
    L = linalg.cholesky(S)
    w = linalg.solve_lower(L, z)
    q = w @ w
    return q, -0.5 * (q + 2.0 * jnp.sum(jnp.log(jnp.diagonal(L))) + m * LOG_2PI), S


def log_mixture(ll_0, ll_1, p):
    """``log((1 - p) exp(ll_0) + p exp(ll_1))``: a two-hypothesis density, weight p on the second;
    exactly ``ll_0`` at p = 0 (and a zero derivative in p there is not needed: p = 0 is a switch)."""
    p_safe = jnp.where(p > 0, p, 0.5)
    mix = jnp.logaddexp(jnp.log1p(-p_safe) + ll_0, jnp.log(p_safe) + ll_1)
    return jnp.where(p > 0, mix, ll_0)
