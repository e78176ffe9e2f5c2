"""The closed-loop error-state RTS smoother (navjax.smoother, issue 17, docs/smoother.md)."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

import navjax  # noqa: F401
from navjax import filter as flt
from navjax import smoother as sm


# --- linear-Gaussian models against the dense batch least-squares solution -----------------------


def _random_model(rng, n, inactive=()):
    """A stable random Phi, Q, R, H generator; ``inactive`` states: zero variance, no coupling."""
    act = np.ones(n)
    act[list(inactive)] = 0.0
    M = np.outer(act, act)

    def phi():
        return np.where(M > 0, np.eye(n) + 0.1 * rng.standard_normal((n, n)), np.eye(n))

    def q():
        A = 0.3 * rng.standard_normal((n, n))
        return (A @ A.T + 0.05 * np.eye(n)) * M

    def meas(m):
        H = rng.standard_normal((m, n)) * act[None, :]
        A = 0.5 * rng.standard_normal((m, m))
        return H, A @ A.T + 0.2 * np.eye(m)

    return act, phi, q, meas


def _batch(m0, P0, steps, act):
    """Dense least squares over all node states: the prior of node 0, each transition
    ``x_j = Phi_j x_{j-1} + w`` and each measurement ``y = H x_j + v``, weighted by the inverse
    covariances; the solution's mean and covariance (the inverse normal matrix) over the active
    states of every node.  ``steps``: list of (Phi, Q, [(H, R, y), ...]) per node j >= 1."""
    a = np.flatnonzero(act)
    na, N = len(a), len(steps) + 1
    rows, rhs = [], []

    def add(block_rows, W, r):
        L = np.linalg.cholesky(np.linalg.inv(W))
        rows.append(L.T @ block_rows)
        rhs.append(L.T @ r)

    def sel(j, A):
        Z = np.zeros((A.shape[0], N * na))
        Z[:, j * na:(j + 1) * na] = A
        return Z

    add(sel(0, np.eye(na)), P0[np.ix_(a, a)], m0[a])
    for j, (Phi, Q, ms) in enumerate(steps, start=1):
        add(sel(j, np.eye(na)) - sel(j - 1, Phi[np.ix_(a, a)]), Q[np.ix_(a, a)], np.zeros(na))
        for H, R, y in ms:
            add(sel(j, H[:, a]), R, y)
    A, b = np.vstack(rows), np.concatenate(rhs)
    N_mat = A.T @ A
    x = np.linalg.solve(N_mat, A.T @ b)
    cov = np.linalg.inv(N_mat)
    return x.reshape(N, na), np.stack([cov[j * na:(j + 1) * na, j * na:(j + 1) * na] for j in range(N)])


def _kf_update(x, P, H, R, y):
    S_ = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_)
    I_KH = np.eye(len(x)) - K @ H
    return K @ (y - H @ x), I_KH @ P @ I_KH.T + K @ R @ K.T


def test_rts_matches_batch_least_squares():
    """Open-loop KF + navjax.smoother.rts on a random linear-Gaussian chain (10 states, 40 nodes,
    a state switched off) equals the dense batch least squares to 1e-8."""
    rng = np.random.default_rng(3)
    n, N = 10, 40
    act, phi, q, meas = _random_model(rng, n, inactive=(4,))
    m0 = rng.standard_normal(n) * act
    P0 = np.diag(rng.uniform(0.5, 2.0, n)) * np.outer(act, act)
    x_true = m0 + np.sqrt(np.diag(P0)) * rng.standard_normal(n)
    x, P = m0.copy(), P0.copy()
    Pp, Phis, Pm, us, xs, steps = [P0], [np.eye(n)], [P0], [np.zeros(n)], [m0], []
    for j in range(1, N):
        F, Q = phi(), q()
        x_true = F @ x_true + np.linalg.cholesky(Q + 1e-300 * np.eye(n) + np.diag(1 - act)) @ rng.standard_normal(n) * act
        H, R = meas(1 + j % 3)
        y = H @ x_true + np.linalg.cholesky(R) @ rng.standard_normal(len(R))
        x_pred, P_pred = F @ x, F @ P @ F.T + Q
        dx, P = _kf_update(x_pred, P_pred, H, R, y)
        x = x_pred + dx
        Phis.append(F), Pm.append(P_pred), Pp.append(P), us.append(dx), xs.append(x)
        steps.append((F, Q, [(H, R, y)]))
    d, Ps = sm.rts(*(jnp.asarray(np.stack(v)) for v in (Pp, Phis, Pm, us)))
    xs_s = np.stack(xs) + np.asarray(d)
    xb, Pb = _batch(m0, P0, steps, act)
    a = np.flatnonzero(act)
    np.testing.assert_allclose(xs_s[:, a], xb, atol=1e-8, rtol=0)
    np.testing.assert_allclose(np.asarray(Ps)[:, a][:, :, a], Pb, atol=1e-8, rtol=0)
    assert np.all(np.asarray(d)[:, 4] == 0.0) and np.all(np.asarray(Ps)[:, 4, :] == 0.0)
    # the filtered solution is not the smoothed one (the check can fail)
    assert np.max(np.abs(np.stack(xs)[:, a] - xb)) > 1e-3


def _closed_loop_tape(rng, n, nb, inactive=()):
    """A closed-loop two-stage filter on a linear model, as navjax.filter runs an epoch: the
    nominal x is propagated (x_a = Phi_A x, x_b = Phi_B x_a), stage A's correction dx_a is
    carried, not fed back, stage B updates with the innovation ``y - H (x_b + Phi_B dx_a)``, the
    sum is fed back and the error reset.  Returns the Tape, the corrected nominal at every epoch
    end, the batch model and the prior."""
    act, phi, q, meas = _random_model(rng, n, inactive)
    m0 = rng.standard_normal(n) * act
    P0 = np.diag(rng.uniform(0.5, 2.0, n)) * np.outer(act, act)
    x_true = m0 + np.sqrt(np.diag(P0)) * rng.standard_normal(n)
    x, P = m0.copy(), P0.copy()
    tape = {"Phi": [], "P_prior": [], "P_post": [], "dx": []}
    nominal, steps = [], []

    def noise(Q):
        return np.linalg.cholesky(Q + np.diag(1 - act)) @ rng.standard_normal(n) * act

    for k in range(nb):
        FA, QA, FB, QB = phi(), q(), phi(), q()
        xa_true = FA @ x_true + noise(QA)
        x_true = FB @ xa_true + noise(QB)
        ms_a = []
        if k % 4 != 1:  # some epochs have no stage-A measurement
            Ha, Ra = meas(2)
            ya = Ha @ xa_true + np.linalg.cholesky(Ra) @ rng.standard_normal(2)
            ms_a.append((Ha, Ra, ya))
        Hb, Rb = meas(3)
        yb = Hb @ x_true + np.linalg.cholesky(Rb) @ rng.standard_normal(3)
        xa = FA @ x
        Pa_m = FA @ P @ FA.T + QA
        dxa, Pa = (_kf_update(np.zeros(n), Pa_m, *ms_a[0][:2], ms_a[0][2] - ms_a[0][0] @ xa) if ms_a
                   else (np.zeros(n), Pa_m))
        xb = FB @ xa
        Pb_m = FB @ Pa @ FB.T + QB
        carried = FB @ dxa
        dxb, P = _kf_update(carried, Pb_m, Hb, Rb, yb - Hb @ xb)
        dxb = dxb  # the increment on top of the carried stage-A correction
        x = xb + carried + dxb  # feedback; the error state is reset to zero
        tape["Phi"].append([FA, FB]), tape["P_prior"].append([Pa_m, Pb_m])
        tape["P_post"].append([Pa, P]), tape["dx"].append([dxa, dxb])
        nominal.append(x)
        steps += [(FA, QA, ms_a), (FB, QB, [(Hb, Rb, yb)])]
    T = flt.Tape(**{k: jnp.asarray(np.array(v)) for k, v in tape.items()})
    return T, np.stack(nominal), steps, m0, P0, act


@pytest.mark.parametrize("inactive", [(), (9, 10)])
def test_closed_loop_smoother_matches_batch(inactive):
    """navjax.smoother.smooth_tape (the filter's two nodes per epoch, the closed-loop bookkeeping)
    on a linear model: nominal + d at every epoch end equals the batch least squares over all
    nodes to 1e-8, covariance too; switched-off states get d = 0, sigma = 0."""
    rng = np.random.default_rng(7)
    n, nb = 12, 30
    T, nominal, steps, m0, P0, act = _closed_loop_tape(rng, n, nb, inactive)
    d, sigma, P_nav = (np.asarray(v) for v in sm.smooth_tape(T))
    xb, Pb = _batch(m0, P0, steps, act)
    a = np.flatnonzero(act)
    b_nodes = np.arange(2, 2 * nb + 1, 2)  # node 0 is the prior; a_k = 2k+1, b_k = 2k+2
    np.testing.assert_allclose((nominal + d)[:, a], xb[b_nodes], atol=1e-8, rtol=0)
    sig_b = np.sqrt(np.diagonal(Pb[b_nodes], axis1=1, axis2=2))
    np.testing.assert_allclose(sigma[:, a], sig_b, atol=1e-8, rtol=0)
    nav = [i for i in range(9) if act[i]]
    pos = [list(a).index(i) for i in nav]
    np.testing.assert_allclose(P_nav[:, nav][:, :, nav], Pb[b_nodes][:, pos][:, :, pos], atol=1e-8, rtol=0)
    for i in inactive:
        assert np.all(d[:, i] == 0.0) and np.all(sigma[:, i] == 0.0)
    assert np.max(np.abs(nominal[:, a] - xb[b_nodes])) > 1e-3  # smoothing changes the solution


def test_smoother_is_differentiable():
    """jax.grad through the backward scan matches a central difference."""
    rng = np.random.default_rng(11)
    T, *_ = _closed_loop_tape(rng, 10, 12)

    def f(s):
        t = T._replace(P_post=T.P_post * s, dx=T.dx * s)
        d, sig, _ = sm.smooth_tape(t)
        return jnp.sum(d**2) + jnp.sum(sig)

    g = jax.grad(f)(1.0)
    h = 1e-5
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-5 * max(1.0, abs(fd)), (g, fd)
