"""navjax.linalg: the small Cholesky and triangular solves as plain XLA operations, against NumPy's
LAPACK, their failure on a matrix that is not positive definite, their gradients against
jnp.linalg's, and the Monte Carlo's program holding no LAPACK call (the deadlock of two devices,
navjax/linalg.py)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navjax import linalg


def _spd(rng, batch, n, cond=1e3):
    """SPD matrices of condition about ``cond``."""
    Q, _ = np.linalg.qr(rng.normal(size=(batch, n, n)))
    d = np.geomspace(1.0, cond, n)
    return np.einsum("bij,j,bkj->bik", Q, d, Q)


@pytest.mark.parametrize("n", [1, 3, 10, 20])
def test_factor_and_solves_match_lapack(n):
    rng = np.random.default_rng(n)
    A = _spd(rng, 7, n)
    B = rng.normal(size=(7, n, 4))
    b = rng.normal(size=(7, n))
    L = np.asarray(linalg.cholesky(jnp.asarray(A)))
    L_np = np.linalg.cholesky(A)
    np.testing.assert_allclose(L, L_np, rtol=0, atol=1e-13 * np.abs(L_np).max())
    assert np.all(np.triu(L, 1) == 0.0)
    U = np.swapaxes(L_np, -1, -2)
    np.testing.assert_allclose(linalg.solve_lower(L_np, B), np.linalg.solve(L_np, B), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(linalg.solve_upper(U, B), np.linalg.solve(U, B), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(linalg.solve_lower(L_np, b), np.linalg.solve(L_np, b[..., None])[..., 0],
                               rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(linalg.solve_spd(A, B), np.linalg.solve(A, B), rtol=1e-9, atol=1e-12)


def test_a_matrix_that_is_not_positive_definite_gives_a_factor_that_is_not_finite():
    rng = np.random.default_rng(0)
    A = _spd(rng, 1, 6)[0]
    for bad in (-A, A - 2e3 * np.eye(6), np.diag([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])):
        assert not np.all(np.isfinite(np.asarray(linalg.cholesky(jnp.asarray(bad)))))
    assert np.all(np.isfinite(np.asarray(linalg.cholesky(jnp.asarray(A)))))


def test_gradients_match_jax_linalg():
    """d/dA of sum(w), w = L^-1 b, and of log det: the unrolled algorithm against jnp.linalg's rules."""
    rng = np.random.default_rng(1)
    A = jnp.asarray(_spd(rng, 1, 5, cond=30.0)[0])
    b = jnp.asarray(rng.normal(size=5))

    def ours(A):
        L = linalg.cholesky(A)
        return jnp.sum(linalg.solve_lower(L, b) ** 2) + jnp.sum(jnp.log(jnp.diagonal(L)))

    def ref(A):
        A = 0.5 * (A + A.T)  # jnp.linalg.cholesky's rule symmetrizes its cotangent; ours reads the lower part
        L = jnp.linalg.cholesky(A)
        return jnp.sum(jax.scipy.linalg.solve_triangular(L, b, lower=True) ** 2) + jnp.sum(jnp.log(jnp.diagonal(L)))

    g, g_ref = jax.grad(ours)(A), jax.grad(ref)(A)
    g_sym = 0.5 * (np.asarray(g) + np.asarray(g).T)  # ours puts the whole derivative on the lower triangle
    np.testing.assert_allclose(g_sym, g_ref, rtol=1e-10, atol=1e-12)


def test_the_monte_carlo_program_has_no_lapack_call():
    """No custom call in the sharded program: two devices running batched LAPACK kernels at once
    deadlocked (navjax/linalg.py)."""
    from navjax import mc, noisemap, runner, sim
    from navjax import params as prm
    from navjax.inputs import CONFIGS

    p = prm.load("paper")
    win = mc.Window(pre=4, length=2)
    vehicle = sim.ideal_imu(sim.profiles.get("campus"), duration_s=20.0, imu_rate_hz=win.imu_rate_hz)
    layout = noisemap.layout_for(p)
    B = 2
    text = mc.run_chunk.lower(vehicle, p, noisemap.noise_from_params(p, layout), mc.stack_aiding(CONFIGS, layout),
                              runner.gate_thresholds(runner.GATE_PROB), jax.random.split(jax.random.PRNGKey(0), B),
                              jnp.full(B, 100, jnp.int32), jnp.full(B, 2, jnp.int32), win=win).as_text()
    calls = re.findall(r"custom_call @(\w+)", text) + re.findall(r'call_target_name = "([^"]+)"', text)
    assert "stablehlo.while" in text or "scan" in text  # the filter is in it
    assert calls == []
