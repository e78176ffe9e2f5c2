"""The optional state blocks (navjax.states.Layout): IMU scale factors and the Gauss-Markov GNSS
position error.  Switched off they leave the 19 + 1-state filter exactly as it is; switched on
with zero variance they decouple; their Jacobians and feedback are checked directly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import measurements as meas
from navjax import params as prm
from navjax import runner
from navjax import states as S
from navjax.earth import omega_ie_n
from navjax.ins import Mech, NavState
from navjax.rotations import dcm_from_quat, quat_from_euler

LAYOUTS = [S.Layout(imu_scale=True), S.Layout(gnss_gm=True), S.Layout(True, True)]


@pytest.fixture(scope="module")
def prep3min(simulated_folder):
    return runner.prepare(simulated_folder(180.0, seed=1))


def _run(prep, p, layout, config="full"):
    noise = noisemap.noise_from_params(p, layout)
    return jax.jit(flt.run)(prep.epochs, prep.start, noise, inputs.aiding(config, layout),
                            runner.outage_array([(prep.epochs.t_end[100], prep.epochs.t_end[120])]),
                            runner.gate_thresholds())


def test_layout_follows_the_parameters():
    p = prm.paper()
    assert noisemap.layout_for(p) == S.BASE
    assert noisemap.layout_for(p.replace(gnss__pos_corr_sigma_m=jnp.asarray(2.0))) == S.Layout(gnss_gm=True)
    assert noisemap.layout_for(p.replace(imu__gyro_scale_factor_ppm=jnp.asarray(1e-3))) == S.Layout(imu_scale=True)
    for lay in LAYOUTS + [S.BASE]:
        assert S.layout_of_size(lay.n) == lay and len(lay.names) == lay.n
        assert noisemap.noise_from_params(p, lay).P0_diag.shape == (lay.n,)
        assert inputs.aiding("gnss_ins", lay).states.shape == (lay.n,)


@pytest.mark.parametrize("layout", LAYOUTS, ids=["imu_scale", "gnss_gm", "both"])
def test_zero_variance_blocks_decouple(prep3min, layout):
    """A layout switched on with zero prior and zero noise gives the 20-state numbers (1e-9)."""
    p = prm.paper()
    assert float(p["gnss__pos_corr_sigma_m"]) == 0.0 and float(p["imu__gyro_scale_factor_ppm"]) == 0.0
    base = _run(prep3min, p, S.BASE)
    ext = _run(prep3min, p, layout)
    b, e = base.epochs, ext.epochs
    assert np.max(np.abs(np.asarray(e.lla - b.lla)[:, :2])) * 6.4e6 < 1e-9
    assert np.max(np.abs(np.asarray(e.lla - b.lla)[:, 2])) < 1e-9
    assert abs(float(ext.loglik) - float(base.loglik)) < 1e-9
    np.testing.assert_allclose(np.asarray(e.sigma)[:, : S.N], np.asarray(b.sigma), rtol=0, atol=1e-9)
    assert np.all(np.asarray(e.sigma)[:, S.N:] == 0.0)
    assert np.array_equal(np.asarray(e.gated), np.asarray(b.gated))


@pytest.mark.parametrize("layout", LAYOUTS, ids=["imu_scale", "gnss_gm", "both"])
def test_blocks_switched_on_estimate(prep3min, layout):
    """With nonzero priors the new states are estimated (their sigma shrinks below the prior or
    stays at the Gauss-Markov level), and the run stays finite and fault-free."""
    p = prm.paper().replace(
        gnss__pos_corr_sigma_m=jnp.asarray(1.0 if layout.gnss_gm else 0.0),
        gnss__pos_corr_tau_s=jnp.asarray(30.0),
        imu__gyro_scale_factor_ppm=jnp.asarray(3e-3 if layout.imu_scale else 0.0),
        imu__accel_scale_factor_ppm=jnp.asarray(3e-3 if layout.imu_scale else 0.0),
    )
    assert noisemap.layout_for(p) == layout
    r = runner.run(prep3min, p, "full")
    sig = np.asarray(r.epochs.sigma)
    assert sig.shape[1] == layout.n and np.all(np.asarray(r.epochs.fault) == 0)
    assert np.isfinite(float(r.loglik))
    assert r.epochs.sensor_est.shape[1] == 11 + (6 if layout.imu_scale else 0) + (3 if layout.gnss_gm else 0)
    if layout.imu_scale:  # the yaw gyro's scale is seen in the turns of the campus loops
        assert sig[-1, layout.SG.start + 2] < 0.9 * 3e-3
    if layout.gnss_gm:  # never above its stationary sigma (the DOP factor is 1 at the median fix)
        scale = float(np.max(np.asarray(prep3min.epochs.gnss_scale)))
        assert np.all(sig[:, layout.GM] <= 1.0 * scale + 1e-12)
        assert np.all(sig[-1, layout.GM] < 1.0)


def test_gnss_velocity_gyro_scale_column_matches_jacfwd():
    """H of the GNSS velocity with respect to s_g (through the lever-arm velocity) is the
    derivative of the innovation with the compensated rate w (1 + s_g)."""
    lay = S.Layout(imu_scale=True)
    q = quat_from_euler(jnp.deg2rad(jnp.array([2.0, -3.0, 130.0])))
    lla = jnp.array([0.77, -1.3, 80.0])
    v = jnp.array([10.0, -4.0, 0.2])
    w_ib = jnp.array([0.1, -0.2, 0.6])
    lever = jnp.array([0.8, -0.4, -1.5])

    def z_of(ds):
        w = w_ib * (1.0 + ds)
        w_eb = w - dcm_from_quat(q).T @ omega_ie_n(lla[0])
        return meas.gnss_velocity(v, q, w_eb, jnp.zeros(3), lever, jnp.ones(3))[0]

    J = jax.jacfwd(z_of)(jnp.zeros(3))
    latch = flt.Latch(lla, v, q, w_ib)
    K = 4
    blk = inputs.Epochs(
        dtheta=jnp.zeros((K, 3)), dvel=jnp.zeros((K, 3)), dt=jnp.full(K, 0.25), t_end=jnp.asarray(1.0),
        gnss_idx=jnp.asarray(K - 1), gnss_t=jnp.asarray(1.0), gnss_age=jnp.asarray(0.0),
        gnss_lla=lla, gnss_scale=jnp.ones(3), gnss_vel_ok=jnp.asarray(True), gnss_vel=jnp.zeros(3),
        gnss_vel_scale=jnp.ones(3), odo_idx=jnp.asarray(1), odo_speed=jnp.asarray(10.0),
        baro_idx=jnp.asarray(K - 1), baro_dh=jnp.asarray(0.0))
    start = inputs.Start(NavState(lla, v, q), jnp.asarray(80.0), lever)
    c = flt.initial_carry(start, noisemap.noise_from_params(prm.paper(), lay), inputs.aiding("full", lay))
    _, H, _ = flt._stack(c, (latch, latch, latch), blk, start, noisemap.noise_from_params(prm.paper(), lay), lay, c.e_gnss, jnp.zeros(3))
    # the error state is truth minus estimate: a true scale s_g makes the compensated rate w (1 + s_g)
    np.testing.assert_allclose(np.asarray(H[inputs.ROWS["gnss_vel"], lay.SG]), np.asarray(J), rtol=1e-10, atol=1e-14)
    assert float(jnp.max(jnp.abs(J))) > 1e-2  # the check can fail: the column is not zero


def test_feedback_of_the_optional_estimates():
    lay = S.Layout(True, True)
    nav = NavState(jnp.array([0.7, 0.1, 10.0]), jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]))
    mech = Mech(nav, jnp.zeros(3), jnp.zeros(3))
    z3 = jnp.zeros(3)
    c = inputs.Carry(mech, z3, z3, z3, jnp.zeros(()), jnp.eye(lay.n), jnp.zeros(()), jnp.zeros(()), jnp.zeros(()),
                  jnp.zeros(4, dtype=jnp.int32), jnp.array([1e-3, 0, 0]), jnp.array([0, 2e-3, 0]), z3)
    dx = jnp.arange(lay.n, dtype=float) * 1e-4
    e_prior = jnp.array([0.5, -0.2, 0.1])
    *_, extra = flt._feedback(mech, c, dx, lay, e_prior)
    np.testing.assert_allclose(extra["s_a"], c.s_a + dx[lay.SA])
    np.testing.assert_allclose(extra["s_g"], c.s_g + dx[lay.SG])
    np.testing.assert_allclose(extra["e_gnss"], e_prior + dx[lay.GM])


def test_gated_fix_inflates_the_gnss_error_variance(prep3min):
    """With pos_jump_sigma_m, a gated fix (here a 40-m outlier) raises the variance of the
    Gauss-Markov GNSS error by jump^2 (at a median fix); without a gated fix nothing changes."""
    k = 90
    lla = np.asarray(prep3min.epochs.gnss_lla).copy()
    lla[k, 0] += 40.0 / 6.4e6  # 40 m north
    prep = prep3min._replace(epochs=prep3min.epochs._replace(gnss_lla=jnp.asarray(lla)))
    lay = S.Layout(gnss_gm=True)
    p = prm.paper().replace(gnss__pos_corr_sigma_m=jnp.asarray(1.0), gnss__pos_corr_tau_s=jnp.asarray(30.0))
    quiet = runner.run(prep, p, "full")
    jump = runner.run(prep, p.replace(gnss__pos_jump_sigma_m=jnp.asarray(5.0)), "full")
    assert bool(quiet.epochs.gated[k, 0]) and bool(jump.epochs.gated[k, 0])
    # identical up to the gated epoch, then the GNSS error is less certain in the jump run
    np.testing.assert_array_equal(np.asarray(quiet.epochs.sigma[:k + 1]), np.asarray(jump.epochs.sigma[:k + 1]))
    s_q, s_j = np.asarray(quiet.epochs.sigma[k + 1, lay.GM]), np.asarray(jump.epochs.sigma[k + 1, lay.GM])
    assert np.all(s_j > s_q)
    # and with no gated fix the jump sigma is never used
    clean_q = runner.run(prep3min, p, "full")
    clean_j = runner.run(prep3min, p.replace(gnss__pos_jump_sigma_m=jnp.asarray(5.0)), "full")
    assert not np.any(np.asarray(clean_q.epochs.gated[:, 0]))
    np.testing.assert_array_equal(np.asarray(clean_q.epochs.sigma), np.asarray(clean_j.epochs.sigma))
