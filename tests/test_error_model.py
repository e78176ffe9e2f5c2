"""F of the 19-state model against jacfwd of the nonlinear error dynamics; discretization."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import earth, error_model
from navjax import states as S
from navjax.rotations import dcm_from_quat, quat_conj, quat_from_euler, quat_from_rotvec, quat_mul, rotvec_from_quat


def _ins_rates(lla, v, q, f_b, w_b):
    """Continuous-time strapdown kinematics (FACTS.md): d/dt of (lla, v_n, q_nb)."""
    C = dcm_from_quat(q)
    w_ie = earth.omega_ie_n(lla[0])
    w_en = earth.omega_en_n(lla, v)
    v_dot = C @ f_b - jnp.cross(2 * w_ie + w_en, v) + earth.gravity_n(lla)
    w_nb_b = w_b - C.T @ (w_ie + w_en)
    q_dot = 0.5 * quat_mul(q, jnp.concatenate([jnp.zeros(1), w_nb_b]))
    return earth.lla_rate(lla, v), v_dot, q_dot


def _error(xh, x):
    """Error-state map e(x_ins, x_true) of navjax.states (first order is what matters)."""
    (llah, vh, qh), (lla, v, q) = xh, x
    dr = earth.dlla_to_ned(llah - lla, llah)
    phi = rotvec_from_quat(quat_mul(q, quat_conj(qh)))  # C_true C_ins^T = exp([phi x])
    return jnp.concatenate([dr, vh - v, phi])


def _numeric_F(lla, v, q, f_b, w_b):
    """d(error)/dt linearized in the error state, by jacfwd of the nonlinear dynamics."""

    def err_rate(dx):
        dr, dv, phi, dba, dbg = dx[0:3], dx[3:6], dx[6:9], dx[9:12], dx[12:15]
        lla_t = lla - earth.ned_to_dlla(dr, lla)
        v_t = v - dv
        q_t = quat_mul(quat_from_rotvec(phi), q)
        xh, x = (lla, v, q), (lla_t, v_t, q_t)
        xh_dot = _ins_rates(lla, v, q, f_b, w_b)
        # the INS sees f_true + remaining bias, so the truth is driven by f_b - b_a
        x_dot = _ins_rates(lla_t, v_t, q_t, f_b - dba, w_b - dbg)
        _, e_dot = jax.jvp(_error, (xh, x), (xh_dot, x_dot))
        return e_dot

    return jax.jacfwd(err_rate)(jnp.zeros(15))


@pytest.mark.parametrize(
    "lat_deg,vel,rpy_deg",
    [
        (36.6, [8.0, -5.0, 0.3], [2.0, -4.0, 140.0]),
        (-62.0, [-14.0, 3.0, -1.0], [-5.0, 8.0, -60.0]),
        (10.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ],
)
def test_F_matches_jacfwd_of_nonlinear_error_dynamics(lat_deg, vel, rpy_deg):
    lla = jnp.array([np.deg2rad(lat_deg), 0.4, 350.0])
    v = jnp.array(vel)
    q = quat_from_euler(jnp.deg2rad(jnp.array(rpy_deg)))
    f_b = jnp.array([0.7, -1.2, -9.7])
    w_b = jnp.array([0.02, -0.01, 0.3])
    C = dcm_from_quat(q)
    lin = error_model.Linearization(lla, v, C, C @ f_b)
    F = error_model.system_matrix(lin)
    Fn = _numeric_F(lla, v, q, f_b, w_b)
    # every entry of the position, velocity and attitude rows (9 x 15)
    np.testing.assert_allclose(F[:9, :15], Fn, rtol=1e-6, atol=1e-12)
    # biases, odometer and barometer states are random walks / random constants
    assert float(jnp.max(jnp.abs(F[9:, :]))) == 0.0
    assert float(jnp.max(jnp.abs(F[:, 15:]))) == 0.0


def test_F_check_can_fail():
    """Flipping the Coriolis sign in F is caught by the same comparison."""
    lla = jnp.array([np.deg2rad(45.0), 0.0, 0.0])
    v = jnp.array([10.0, 5.0, 0.0])
    q = quat_from_euler(jnp.zeros(3))
    f_b = jnp.array([0.0, 0.0, -9.8])
    Fn = _numeric_F(lla, v, q, f_b, jnp.zeros(3))
    F = error_model.system_matrix(error_model.Linearization(lla, v, jnp.eye(3), f_b))
    F_bad = F.at[S.VEL, S.VEL].multiply(-1.0)
    assert not np.allclose(F_bad[:9, :15], Fn, rtol=1e-6, atol=1e-12)


def test_discretization_matches_matrix_exponential_and_van_loan():
    lla = jnp.array([np.deg2rad(36.6), 2.2, 60.0])
    v = jnp.array([12.0, 4.0, -0.2])
    q = quat_from_euler(jnp.deg2rad(jnp.array([1.0, 3.0, 20.0])))
    C = dcm_from_quat(q)
    F = error_model.system_matrix(error_model.Linearization(lla, v, C, C @ jnp.array([0.5, 0.2, -9.8])))
    qd = error_model.noise_psd(
        error_model.ProcessNoise(*(jnp.asarray(x) for x in (2e-3, 1e-3, 1e-5, 5e-6, 1e-4, 1e-4, 1e-4, 1e-3)))
    )
    for T in (0.02, 0.2, 1.0):
        Phi, Qd = error_model.discretize(F, qd, T)
        Phi_exact = jax.scipy.linalg.expm(F * T)
        # Van Loan: expm([[-F, Q], [0, F^T]] T)
        n = F.shape[0]
        M = jnp.block([[-F, jnp.diag(qd)], [jnp.zeros((n, n)), F.T]]) * T
        EM = jax.scipy.linalg.expm(M)
        Qd_exact = EM[n:, n:].T @ EM[:n, n:]
        assert float(jnp.max(jnp.abs(Phi - Phi_exact))) < 1e-6
        rel = jnp.abs(Qd - Qd_exact) / (jnp.sqrt(jnp.outer(jnp.diag(Qd_exact), jnp.diag(Qd_exact))) + 1e-30)
        assert float(jnp.max(rel)) < 1e-3
    # the plain series over the whole second would not do (the check can fail)
    Phi1, Qd1 = error_model.discretize(F, qd, 1.0, squarings=0)
    rel1 = jnp.abs(Qd1 - Qd_exact) / jnp.sqrt(jnp.outer(jnp.diag(Qd_exact), jnp.diag(Qd_exact)))
    assert float(jnp.max(rel1)) > 1e-2


@pytest.mark.parametrize("imu_scale", [False, True])
def test_discretizing_the_coupled_block_is_the_whole_matrix(imu_scale):
    """``discretize(..., coupled=layout.coupled)``: the block of the states F couples, and Phi = I,
    Qd = q T for the random walks, is what the whole-matrix recursion gives (to rounding), and F's
    real sparsity is what makes it so: a coupling outside the block is lost, and the check sees it."""
    from navjax import states as S

    lay = S.Layout(imu_scale=imu_scale)
    lla = jnp.array([np.deg2rad(36.6), 2.2, 60.0])
    C = dcm_from_quat(quat_from_euler(jnp.deg2rad(jnp.array([1.0, 3.0, 20.0]))))
    f_b = jnp.array([0.5, 0.2, -9.8])
    lin = error_model.Linearization(lla, jnp.array([12.0, 4.0, -0.2]), C, C @ f_b, C * f_b, C * 0.1)
    F = error_model.system_matrix_core(lin, lay)
    q = jnp.asarray(np.random.default_rng(1).uniform(1e-8, 1e-3, F.shape[0]))
    for T in (0.02, 1.0):
        whole = error_model.discretize(F, q, T)
        block = error_model.discretize(F, q, T, coupled=lay.coupled)
        for a, b in zip(whole, block):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15 * float(jnp.max(jnp.abs(a))))
    F_bad = F.at[S.VEL.start, S.K_XO].set(1.0)  # a coupling to the odometer scale factor
    Phi_w, _ = error_model.discretize(F_bad, q, 1.0)
    Phi_b, _ = error_model.discretize(F_bad, q, 1.0, coupled=lay.coupled)
    assert abs(float(Phi_w[S.VEL.start, S.K_XO] - Phi_b[S.VEL.start, S.K_XO])) > 0.5


def _numeric_F_scale(lla, v, q, f_b, w_b):
    """d(error)/dt with respect to the IMU scale-factor errors s_a, s_g, by jacfwd: the
    compensated force and rate are f_b and w_b, so the truth is driven by f_b - s_a f_b, w_b -
    s_g w_b (to first order, f_c = f + s_a f with s_a = truth minus estimate)."""

    def err_rate(ds):
        sa, sg = ds[0:3], ds[3:6]
        xh = (lla, v, q)
        xh_dot = _ins_rates(lla, v, q, f_b, w_b)
        x_dot = _ins_rates(lla, v, q, f_b - sa * f_b, w_b - sg * w_b)
        _, e_dot = jax.jvp(_error, (xh, xh), (xh_dot, x_dot))
        return e_dot

    return jax.jacfwd(err_rate)(jnp.zeros(6))


def test_F_scale_factor_columns_match_jacfwd():
    lla = jnp.array([np.deg2rad(44.2), -1.3, 90.0])
    v = jnp.array([9.0, -3.0, 0.1])
    q = quat_from_euler(jnp.deg2rad(jnp.array([3.0, -2.0, 75.0])))
    f_b = jnp.array([1.1, -0.6, -9.6])
    w_b = jnp.array([0.05, -0.02, 0.35])
    C = dcm_from_quat(q)
    lay = S.Layout(imu_scale=True)
    lin = error_model.Linearization(lla, v, C, C @ f_b, C * f_b[None, :], C * w_b[None, :])
    F = error_model.system_matrix_core(lin, lay)
    assert F.shape == (26, 26)
    np.testing.assert_allclose(F[:9, 20:26], _numeric_F_scale(lla, v, q, f_b, w_b), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(F[:20, :20], error_model.system_matrix(lin))
    assert float(jnp.max(jnp.abs(F[20:, :]))) == 0.0  # random constants
    # without the layout the core is the 20-state F itself
    np.testing.assert_array_equal(error_model.system_matrix_core(lin), error_model.system_matrix(lin))


@pytest.mark.parametrize("T", [0.02, 0.5, 1.0, 30.0])
def test_gauss_markov_block_is_exact(T):
    """Phi = exp(-T/tau), Qd = sigma^2 (1 - exp(-2T/tau)) against expm and Van Loan of
    F = -1/tau, Q = 2 sigma^2 / tau, and against the stationary variance over many steps."""
    sigma, tau = 2.0, 20.0
    phi, qd = error_model.gauss_markov(sigma, tau, T)
    F = jnp.array([[-1.0 / tau]])
    Q = jnp.array([[2 * sigma**2 / tau]])
    M = jnp.block([[-F, Q], [jnp.zeros((1, 1)), F.T]]) * T
    EM = jax.scipy.linalg.expm(M)
    np.testing.assert_allclose(phi, jax.scipy.linalg.expm(F * T)[0, 0], rtol=1e-13)
    np.testing.assert_allclose(qd, (EM[1:, 1:].T @ EM[:1, 1:])[0, 0], rtol=1e-10)
    P = sigma**2  # stationary: P = phi P phi + qd holds exactly
    np.testing.assert_allclose(phi * P * phi + qd, sigma**2, rtol=1e-13)
    # a first-order guess (Qd = Q T) is not exact: the check can fail
    assert abs(float(Q[0, 0] * T - qd)) > 1e-4 * float(qd)
