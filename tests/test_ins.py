"""Strapdown mechanization and coarse alignment acceptance tests (issue 2, items 4-5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import alignment, earth, ins
from navjax.rotations import dcm_from_quat, euler_from_quat, quat_from_euler, quat_from_rotvec, quat_mul, rotvec_from_quat


def _static_increments(lla, q_nb, dt, n):
    """Ideal increments of a vehicle at rest: Earth rate and the reaction to gravity, in body axes."""
    C_bn = dcm_from_quat(q_nb).T
    dtheta = C_bn @ earth.omega_ie_n(lla[0]) * dt
    dvel = -C_bn @ earth.gravity_n(lla) * dt
    return jnp.tile(dtheta, (n, 1)), jnp.tile(dvel, (n, 1))


@pytest.fixture(scope="module")
def static_hour():
    lla0 = jnp.array([np.deg2rad(45.0), np.deg2rad(7.0), 250.0])
    q0 = quat_from_euler(jnp.deg2rad(jnp.array([1.5, -2.0, 123.0])))
    dt = 0.02
    n = int(3600 / dt)
    dth, dv = _static_increments(lla0, q0, dt, n)
    navs = jax.jit(ins.mechanize, static_argnums=())(ins.NavState(lla0, jnp.zeros(3), q0), dth, dv, dt)
    return lla0, q0, dt, navs


def test_static_45N_position_within_1cm_after_10_min(static_hour):
    lla0, _, dt, navs = static_hour
    k = int(600 / dt) - 1
    err = earth.lla_to_ned(navs.lla[k], lla0)
    assert float(jnp.linalg.norm(err)) < 0.01
    assert float(jnp.linalg.norm(navs.v_n[k])) < 1e-4


def test_static_quaternion_norm_over_one_hour(static_hour):
    _, q0, _, navs = static_hour
    assert float(jnp.max(jnp.abs(jnp.linalg.norm(navs.q_nb, axis=1) - 1.0))) < 1e-12
    # at rest the attitude must not drift either (Earth rate is cancelled by the frame rotation)
    dq = quat_mul(jnp.array([q0[0], -q0[1], -q0[2], -q0[3]]), navs.q_nb[-1])
    assert float(jnp.linalg.norm(rotvec_from_quat(dq))) < 1e-8


def test_static_without_earth_rate_is_detected():
    """Dropping the Earth rate from the gyro increments must show up as drift: the test can fail."""
    lla0 = jnp.array([np.deg2rad(45.0), 0.0, 0.0])
    q0 = quat_from_euler(jnp.zeros(3))
    dt, n = 0.02, int(600 / 0.02)
    _, dv = _static_increments(lla0, q0, dt, n)
    navs = ins.mechanize(ins.NavState(lla0, jnp.zeros(3), q0), jnp.zeros((n, 3)), dv, dt)
    assert float(jnp.linalg.norm(earth.lla_to_ned(navs.lla[-1], lla0))) > 1.0


def test_constant_rotation_matches_closed_form():
    """A body spinning at a constant rate (coning-free): attitude equals the analytic rotation."""
    lla0 = jnp.array([0.0, 0.0, 0.0])
    dt, n = 0.01, 1000
    w_b = jnp.array([0.3, -0.2, 0.5])  # rad/s, far above the Earth rate
    # increments: body rate plus the Earth rate seen in body axes (changes as the body turns)
    q0 = quat_from_euler(jnp.zeros(3))
    t = (jnp.arange(n) + 0.5) * dt
    # with the vehicle at the equator at rest, the n frame rotates only with omega_ie; in the body
    # frame that contributes C_bn(t) omega_ie dt, which we compute from the closed-form attitude.
    def q_at(tt):
        return quat_mul(q0, quat_from_rotvec(w_b * tt))
    w_ie = earth.omega_ie_n(0.0)
    dth = jax.vmap(lambda tt: w_b * dt + dcm_from_quat(q_at(tt)).T @ w_ie * dt)(t)
    dv = jax.vmap(lambda tt: -dcm_from_quat(q_at(tt)).T @ earth.gravity_n(lla0) * dt)(t)
    navs = ins.mechanize(ins.NavState(lla0, jnp.zeros(3), q0), dth, dv, dt)
    q_true = q_at(n * dt)
    dq = quat_mul(jnp.array([q_true[0], -q_true[1], -q_true[2], -q_true[3]]), navs.q_nb[-1])
    assert float(jnp.linalg.norm(rotvec_from_quat(dq))) < 1e-6


def test_mechanize_accepts_per_sample_dt():
    lla0 = jnp.array([np.deg2rad(30.0), 0.0, 10.0])
    q0 = quat_from_euler(jnp.zeros(3))
    dt = jnp.full(500, 0.02)
    dth, dv = _static_increments(lla0, q0, 0.02, 500)
    a = ins.mechanize(ins.NavState(lla0, jnp.zeros(3), q0), dth, dv, dt)
    b = ins.mechanize(ins.NavState(lla0, jnp.zeros(3), q0), dth, dv, 0.02)
    np.testing.assert_allclose(a.lla, b.lla, rtol=0, atol=1e-15)


# --- coarse alignment -----------------------------------------------------------------------------


def test_level_roll_pitch_within_0p05deg_after_60s_with_paper_noise():
    """60 s at rest with the worst accelerometer noise of the paper (600 ug/sqrt(Hz))."""
    lla = jnp.array([np.deg2rad(36.6), 0.0, 60.0])
    rpy = jnp.deg2rad(jnp.array([2.0, -3.0, 40.0]))
    q = quat_from_euler(rpy)
    dt, n = 0.02, 3000
    dth, dv = _static_increments(lla, q, dt, n)
    n_a = 600e-6 * earth.G0  # m/s^2/sqrt(Hz)
    errs = []
    for seed in range(20):
        noise = jax.random.normal(jax.random.PRNGKey(seed), dv.shape) * n_a * np.sqrt(dt)
        _, f_mean = alignment.static_mean(dth, dv + noise, n * dt)
        roll, pitch = alignment.level(f_mean)
        errs.append([roll - rpy[0], pitch - rpy[1]])
    assert np.max(np.abs(np.rad2deg(np.array(errs)))) < 0.05


def test_gyrocompass_with_ideal_gyros():
    lla = jnp.array([np.deg2rad(45.0), 0.0, 0.0])
    for yaw_deg in (-170.0, -45.0, 0.0, 30.0, 135.0):
        rpy = jnp.deg2rad(jnp.array([1.0, 2.0, yaw_deg]))
        q = quat_from_euler(rpy)
        dth, dv = _static_increments(lla, q, 0.02, 10)
        w_mean, f_mean = alignment.static_mean(dth, dv, 0.2)
        roll, pitch = alignment.level(f_mean)
        yaw = alignment.gyrocompass(w_mean, roll, pitch)
        assert abs(np.rad2deg(float(jnp.angle(jnp.exp(1j * (yaw - rpy[2])))))) < 1e-6


def test_heading_from_gnss_velocity_within_1deg_at_5mps():
    """Paper GNSS velocity noise (0.1 m/s per axis) at 5 m/s, course of the mean of 10 epochs.

    The heading error is then N(0, 0.36 deg): >= 99 % of 2000 draws must be within 1 deg.
    """
    key = jax.random.PRNGKey(7)
    yaws = jax.random.uniform(key, (2000,), minval=-np.pi, maxval=np.pi)
    v = 5.0 * jnp.stack([jnp.cos(yaws), jnp.sin(yaws), jnp.zeros_like(yaws)], axis=1)
    noise = 0.1 * jax.random.normal(jax.random.PRNGKey(8), (2000, 10, 3))
    est = jax.vmap(alignment.heading_from_velocity)(v[:, None, :] + noise)
    err = np.rad2deg(np.angle(np.exp(1j * (np.asarray(est) - np.asarray(yaws)))))
    assert np.mean(np.abs(err) < 1.0) >= 0.99
    # a single epoch is not enough: the same check fails for it (the test can fail)
    est1 = jax.vmap(alignment.heading_from_velocity)(v + noise[:, 0])
    err1 = np.rad2deg(np.angle(np.exp(1j * (np.asarray(est1) - np.asarray(yaws)))))
    assert np.mean(np.abs(err1) < 1.0) < 0.99


def test_a_reference_latitude_changes_the_strapdown_only_by_rounding():
    """mech_step with the Earth terms expanded about the epoch's first latitude (the filter's
    way, earth.LatRef) gives what the step's own sin and cos give, over 10 s at 30 m/s."""
    rng = np.random.default_rng(3)
    lla0 = jnp.array([np.deg2rad(44.2), np.deg2rad(-76.5), 90.0])
    q0 = quat_from_euler(jnp.deg2rad(jnp.array([2.0, -1.0, 40.0])))
    m = ins.init_mech(ins.NavState(lla0, jnp.array([25.0, 15.0, -0.3]), q0))
    dth = jnp.asarray(rng.normal(0.0, 2e-3, (500, 3)))
    dv = jnp.asarray(rng.normal(0.0, 0.05, (500, 3)) + np.array([0.0, 0.0, -9.8 * 0.02]))
    step = jax.jit(ins.mech_step)
    a = b = m
    ref = earth.lat_ref(lla0[0])
    for k in range(500):
        a = step(a, dth[k], dv[k], 0.02)
        b = step(b, dth[k], dv[k], 0.02, ref)
    assert float(jnp.max(jnp.abs(earth.dlla_to_ned(a.nav.lla - b.nav.lla, a.nav.lla)))) < 1e-9
    assert float(jnp.max(jnp.abs(a.nav.v_n - b.nav.v_n))) < 1e-11
    assert float(jnp.max(jnp.abs(a.nav.q_nb - b.nav.q_nb))) < 1e-13


@pytest.mark.parametrize("with_ref", [False, True])
def test_strapdown_derivatives_are_those_of_the_plain_scan(with_ref):
    """ins.strapdown's own derivative (the recursion of the steps' Jacobians) against JAX's
    derivative of the plain scan (ins.strapdown_scan, the same steps): reverse mode and forward
    mode, with respect to the start, the increments and the intervals, over an epoch whose last
    samples are padding (dt = 0).  A wrong Jacobian, a dropped tangent or a padding sample that
    moved the tangent fails it; and its numbers are mech_step's, sample by sample."""
    rng = np.random.default_rng(7)
    K = 50
    lla0 = jnp.array([np.deg2rad(44.2), np.deg2rad(-76.5), 90.0])
    q0 = quat_from_euler(jnp.deg2rad(jnp.array([2.0, -1.0, 40.0])))
    m = ins.init_mech(ins.NavState(lla0, jnp.array([25.0, 15.0, -0.3]), q0),
                      rng.normal(0.0, 2e-3, 3), rng.normal(0.0, 0.05, 3))
    dth = jnp.asarray(rng.normal(0.0, 2e-3, (K, 3)))
    dv = jnp.asarray(rng.normal(0.0, 0.05, (K, 3)) + np.array([0.0, 0.0, -9.8 * 0.02]))
    dt = jnp.asarray(np.where(np.arange(K) < K - 4, 0.02, 0.0))
    ref = earth.lat_ref(lla0[0]) if with_ref else None
    w = [jnp.asarray(rng.normal(size=s)) for s in ((K, 3), (K, 3), (K, 4), (3,), (3,))]

    def loss(sd, m, dth, dv, dt):
        end, navs = sd(m, dth, dv, dt, ref)
        # scaled so that every output matters (position in radians, attitude, coning memory)
        return (jnp.sum(w[0] * navs.lla * jnp.array([6.4e6, 6.4e6, 1.0])) + jnp.sum(w[1] * navs.v_n)
                + 100.0 * jnp.sum(w[2] * navs.q_nb) + jnp.sum(w[3] * end.dtheta_prev) + jnp.sum(w[4] * end.dvel_prev))

    args = (m, dth, dv, dt)
    g_new = jax.grad(lambda *a: loss(ins.strapdown, *a), argnums=(0, 1, 2, 3))(*args)
    g_ref = jax.grad(lambda *a: loss(ins.strapdown_scan, *a), argnums=(0, 1, 2, 3))(*args)
    for a, b in zip(jax.tree_util.tree_leaves(g_new), jax.tree_util.tree_leaves(g_ref)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(b))))
    # the padding samples' increments move nothing
    assert float(jnp.max(jnp.abs(g_new[1][-4:]))) == 0.0
    tangents = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=jnp.shape(x))), args)
    _, t_new = jax.jvp(lambda *a: ins.strapdown(*a, ref), args, tangents)
    _, t_ref = jax.jvp(lambda *a: ins.strapdown_scan(*a, ref), args, tangents)
    for a, b in zip(jax.tree_util.tree_leaves(t_new), jax.tree_util.tree_leaves(t_ref)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(b))))
    # and the numbers themselves are those of mech_step, sample by sample (the padding held)
    end, navs = ins.strapdown(*args, ref)
    a = m
    for k in range(K):
        a = ins.mech_step(a, dth[k], dv[k], dt[k], ref) if dt[k] > 0 else a
        np.testing.assert_allclose(navs.lla[k], a.nav.lla, rtol=1e-15)
        np.testing.assert_allclose(navs.v_n[k], a.nav.v_n, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(navs.q_nb[k], a.nav.q_nb, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(end.dtheta_prev, a.dtheta_prev)
