"""The generic Kalman update: log-likelihood against a brute-force joint Gaussian, masking, faults."""

import jax
import jax.numpy as jnp
import numpy as np

import navjax  # noqa: F401
from navjax import kalman


def _linear_model(key, n=4, m=3, steps=6):
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    Phi = jnp.eye(n) + 0.1 * jax.random.normal(k1, (n, n))
    A = jax.random.normal(k2, (n, n))
    Q = 0.05 * A @ A.T + 0.01 * jnp.eye(n)
    H = jax.random.normal(k3, (steps, m, n))
    B = jax.random.normal(k4, (m, m))
    R = 0.2 * B @ B.T + 0.1 * jnp.eye(m)
    P0 = jnp.eye(n) * 2.0
    y = jax.random.normal(k5, (steps, m)) * 3.0
    return Phi, Q, H, R, P0, y


def _filter_loglik(Phi, Q, H, R, P0, y, active):
    """Kalman filter of the linear model x_k = Phi x_{k-1} + w, y_k = H_k x_k + v, via kalman.update."""

    def step(c, inp):
        x, P, ll = c
        Hk, yk, ak = inp
        x = Phi @ x
        P = Phi @ P @ Phi.T + Q
        z = yk - Hk @ x  # the update is on the error state: residual and correction
        up = kalman.update(P, z, Hk, R, ak)
        return (x + up.dx, up.P, ll + up.loglik), None

    (_, _, ll), _ = jax.lax.scan(step, (jnp.zeros(Phi.shape[0]), P0, 0.0), (H, y, active))
    return ll


def _brute_force_loglik(Phi, Q, H, R, P0, y, active):
    """log N(y_active; 0, Sigma) of the stacked observations, from the joint Gaussian of x_1..x_T."""
    steps, m, n = H.shape
    # covariance of the states x_1..x_T (x_0 ~ N(0, P0))
    Ps, C = [], {}
    P = P0
    for k in range(steps):
        P = Phi @ P @ Phi.T + Q
        Ps.append(P)
    Sx = np.zeros((steps * n, steps * n))
    for i in range(steps):
        for j in range(i, steps):
            Pij = np.linalg.matrix_power(np.asarray(Phi), j - i) @ np.asarray(Ps[i])  # Cov(x_j, x_i)
            Sx[j * n:(j + 1) * n, i * n:(i + 1) * n] = Pij
            Sx[i * n:(i + 1) * n, j * n:(j + 1) * n] = Pij.T
    Hb = np.zeros((steps * m, steps * n))
    for k in range(steps):
        Hb[k * m:(k + 1) * m, k * n:(k + 1) * n] = np.asarray(H[k])
    Sy = Hb @ Sx @ Hb.T + np.kron(np.eye(steps), np.asarray(R))
    a = np.asarray(active).reshape(-1)
    yy = np.asarray(y).reshape(-1)[a]
    S = Sy[np.ix_(a, a)]
    sign, logdet = np.linalg.slogdet(S)
    return -0.5 * (yy @ np.linalg.solve(S, yy) + logdet + a.sum() * np.log(2 * np.pi))


def test_loglik_equals_brute_force_joint_gaussian():
    Phi, Q, H, R, P0, y = _linear_model(jax.random.PRNGKey(0))
    active = jnp.ones(y.shape, dtype=bool)
    ll = _filter_loglik(Phi, Q, H, R, P0, y, active)
    np.testing.assert_allclose(float(ll), _brute_force_loglik(Phi, Q, H, R, P0, y, active), rtol=1e-10)


def test_masked_rows_equal_dropping_them():
    Phi, Q, H, R, P0, y = _linear_model(jax.random.PRNGKey(1))
    active = jax.random.bernoulli(jax.random.PRNGKey(2), 0.6, y.shape)
    ll = _filter_loglik(Phi, Q, H, R, P0, y, active)
    np.testing.assert_allclose(float(ll), _brute_force_loglik(Phi, Q, H, R, P0, y, active), rtol=1e-10)
    # and a wrong mask gives a different answer (the test can fail)
    assert abs(float(ll) - _brute_force_loglik(Phi, Q, H, R, P0, y, ~active)) > 1e-3


def test_joseph_update_matches_textbook_posterior():
    Phi, Q, H, R, P0, y = _linear_model(jax.random.PRNGKey(3))
    P = P0 + 0.3
    P = P @ P.T
    up = kalman.update(P, y[0], H[0], R)
    S = H[0] @ P @ H[0].T + R
    K = P @ H[0].T @ jnp.linalg.inv(S)
    np.testing.assert_allclose(up.P, P - K @ S @ K.T, atol=1e-10)
    np.testing.assert_allclose(up.dx, K @ y[0], atol=1e-10)
    assert not bool(up.fault)


def test_not_positive_definite_is_a_flag_not_a_crash():
    P = -jnp.eye(3)
    up = kalman.update(P, jnp.ones(2), jnp.eye(2, 3), jnp.eye(2) * 1e-3)
    assert bool(up.fault)
    np.testing.assert_array_equal(up.P, P)
    # a skipped update is not a likely one: its log-likelihood is -inf, never 0
    assert float(up.loglik) == -np.inf and np.all(np.asarray(up.dx) == 0.0)
    up = kalman.update(jnp.eye(3), jnp.array([jnp.nan, 1.0]), jnp.eye(2, 3), jnp.eye(2))
    assert bool(up.fault) and np.all(np.isfinite(np.asarray(up.P)))
    assert float(up.loglik) == -np.inf
    # the same update with a valid R keeps its finite log-likelihood and gradient
    ll = lambda r: kalman.update(jnp.eye(3), jnp.ones(2), jnp.eye(2, 3), jnp.eye(2) * r).loglik  # noqa: E731
    assert np.isfinite(float(ll(1.0))) and np.isfinite(float(jax.grad(ll)(1.0)))
    assert float(ll(-2.0)) == -np.inf
