"""The filter as a whole: outputs, no recompiling, gradients, propagation rate, faults."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import states as S
from navjax import metrics, runner
from navjax import params as prm


@pytest.fixture(scope="module")
def drive3min(simulated_folder):
    return simulated_folder(180.0, seed=1)


@pytest.fixture(scope="module")
def prep3min(drive3min):
    return runner.prepare(drive3min)


def test_run_outputs_and_accuracy(drive3min, prep3min):
    res = runner.run(prep3min, prm.paper(), "full")
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    n = len(out.t)
    assert out.lla.shape == (n, 3) and out.sigma.shape == (n, S.N) and out.nis.shape == (n, 4)
    assert np.all(out.fault == 0) and np.isfinite(float(res.loglik))
    rms = metrics.position_rms(out.t, out.lla, drive3min.truth)
    # GNSS sigma 1.5 m per axis: the filtered solution must be better than the raw fixes
    assert rms["horizontal"] < 1.5 and rms["vertical"] < 2.0
    # every configuration estimates only its states: gnss_ins keeps the odometer/baro sigma at 0
    res15 = runner.run(prep3min, prm.paper(), "gnss_ins")
    sig = np.asarray(res15.epochs.sigma)
    assert np.all(sig[:, S.N_INS:] == 0.0) and np.all(sig[:, : S.N_INS] > 0.0)
    assert float(res.n_rows) > float(res15.n_rows)


def test_outage_windows_do_not_recompile(prep3min):
    p = prm.paper()
    runner.run(prep3min, p, "full", outages=[(prep3min.epochs.t_end[80], prep3min.epochs.t_end[100])])
    size = runner._run_jit._cache_size()
    for a in (60, 90, 110):
        for cfg in ("gnss_ins", "full", "gnss_ins_odo"):
            t = prep3min.epochs.t_end
            r = runner.run(prep3min, p, cfg, outages=[(float(t[a]), float(t[a + 20])), (float(t[5]), float(t[8]))])
    assert runner._run_jit._cache_size() == size
    # and the outage does change the answer
    base = runner.run(prep3min, p, "full")
    assert abs(float(base.loglik) - float(r.loglik)) > 1.0


def _loglik_fn(prep, names):
    """Total log-likelihood as a function of the log of the named SI parameters (no gating)."""
    base = prm.paper()
    gate = runner.gate_thresholds(None)
    outages = runner.outage_array()
    aid = inputs.aiding("full")

    def ll(u):
        p = base.replace(**{k: jnp.exp(v) for k, v in zip(names, u)})
        return flt.run(prep.epochs, prep.start, noisemap.noise_from_params(p), aid, outages, gate).loglik

    u0 = jnp.array([jnp.log(base[k]) for k in names])
    return ll, u0


NOISE_KEYS = [
    "imu__gyro_arw_deg_per_sqrt_h", "imu__accel_vrw_m_per_s_per_sqrt_h", "imu__gyro_bias_rw_deg_per_h_per_sqrt_h",
    "imu__accel_bias_rw_mg_per_sqrt_h", "gnss__pos_sigma_h_m", "gnss__pos_sigma_v_m", "gnss__vel_sigma_m_per_s",
    "odometer__speed_sigma_m_per_s", "odometer__nhc_sigma_m_per_s", "odometer__scale_factor_error",
    "odometer__yaw_misalignment_deg", "odometer__pitch_misalignment_deg", "imu__gyro_bias_deg_per_h",
    "imu__accel_bias_mg", "priors__yaw_sigma_deg", "barometer__height_sigma_m", "barometer__scale_factor_error",
]


def test_gradient_matches_finite_differences_and_forward_mode(prep3min):
    ll, u0 = _loglik_fn(prep3min, NOISE_KEYS)
    g_rev = jax.jit(jax.grad(ll))(u0)
    g_fwd = jax.jit(jax.jacfwd(ll))(u0)
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-8, atol=1e-8)
    f = jax.jit(ll)

    # The log-likelihood is smooth only to ~1e-7 absolute (float64 round-off through ~10^4
    # operations per epoch), so tiny steps are useless; the finite-difference derivative is the
    # slope of a least-squares quartic through 9 points over +-0.04 in ln(parameter).
    steps = np.linspace(-0.04, 0.04, 9)
    for i, name in enumerate(NOISE_KEYS):
        vals = [float(f(u0.at[i].add(s))) for s in steps]
        fd = float(np.polyfit(steps, vals, 4)[-2])
        g = float(g_rev[i])
        if "barometer" in name:  # this drive folder has a barometer: its terms must matter too
            assert abs(g) > 1e-3, name
        # relative 1e-4, plus the floor that the round-off leaves in the fitted slope (~1e-6)
        assert abs(fd - g) <= 1e-4 * max(abs(g), abs(fd)) + 3e-6, (name, fd, g)


@pytest.mark.parametrize("config", ["gnss_ins", "full"])
def test_covariance_propagation_rate(drive3min, config):
    """The epoch filter (two propagation segments per 1-s epoch, the odometer applied at its own
    sample) against the per-sample filter (K = 1).  Measured: 1.0 mm, sigma within 0.6 %, 0.01
    nats (full); with one segment and the odometer moved to the epoch end it was 5.8 cm, 14 %
    and 21 nats, the delayed odometer being the cost."""
    p = prm.paper()
    slow = runner.run(runner.prepare(drive3min, K=1), p, config, gating=None)
    fast = runner.run(runner.prepare(drive3min, K=50), p, config, gating=None)
    a = jax.tree_util.tree_map(np.asarray, slow.epochs)
    b = jax.tree_util.tree_map(np.asarray, fast.epochs)
    # compare at the 1-s epoch ends: every 50th sample of the per-sample run
    idx = np.searchsorted(a.t, b.t)
    assert np.allclose(a.t[idx], b.t)
    d = metrics.ned_error(a.lla[idx], b.lla)
    assert np.max(np.abs(d)) < 0.01  # m
    rel = np.abs(a.sigma[idx, :9] / b.sigma[:, :9] - 1.0)
    assert np.max(rel[5:]) < 0.02
    assert abs(float(slow.loglik) - float(fast.loglik)) < 1.0  # nats, of ~150 (full)


def test_numerical_faults_are_flags_not_crashes(prep3min):
    ep = prep3min.epochs
    bad = ep._replace(dvel=ep.dvel.at[50, 10, 0].set(jnp.nan))
    res = jax.jit(flt.run)(bad, prep3min.start, noisemap.noise_from_params(prm.paper()), inputs.aiding("full"),
                          runner.outage_array(), runner.gate_thresholds())
    fault = np.asarray(res.epochs.fault)
    assert fault[:50].max() == 0 and fault[50:].max() > 0


@pytest.mark.parametrize("layout", [S.BASE, S.Layout(imu_scale=True, gnss_gm=True)])
def test_the_vectorized_program_is_the_filter_to_rounding(prep3min, layout):
    """``run(..., vectorized=True)`` (the Monte Carlo's: the strapdown's Earth terms expanded
    about each epoch's start, Phi and Qd discretized block by block) gives the plain run's
    trajectory, covariance and likelihood to rounding; over 3 min of the campus drive, every
    configuration and both layouts.  The check can fail: a reference latitude that is not the
    epoch's own moves the answer."""
    p = prm.paper().replace(imu__gyro_scale_factor_ppm=300.0, imu__accel_scale_factor_ppm=300.0,
                            gnss__pos_corr_sigma_m=0.5, gnss__pos_corr_tau_s=60.0) if layout.n > S.N else prm.paper()
    noise = noisemap.noise_from_params(p, layout)
    gate = runner.gate_thresholds(runner.GATE_PROB)
    go = jax.jit(lambda aid, v, nz: flt.run(prep3min.epochs, prep3min.start, nz, aid, runner.outage_array(), gate,
                                            layout=layout, vectorized=v), static_argnums=1)
    # the plain run's own rounding sensitivity: P0 moved by 1e-14 relative.  A weakly observable
    # state's sigma (an IMU scale factor with GNSS alone) moves by 1e-8..1e-7 relative under it
    # (and under LAPACK's Cholesky against navjax.linalg's), so that much is rounding, not form.
    probe = noise._replace(P0_diag=noise.P0_diag * (1.0 + 1e-14))
    for cfg in ("gnss_ins", "full"):
        aid = inputs.aiding(cfg, layout)
        a, b, r = go(aid, False, noise), go(aid, True, noise), go(aid, False, probe)
        d = jax.vmap(lambda x, y: jnp.linalg.norm(jax.numpy.asarray(navjax.earth.dlla_to_ned(x - y, y))))(
            a.epochs.lla, b.epochs.lla)
        assert float(jnp.max(d)) < 1e-6
        sa, sb, sr = (np.asarray(x.epochs.sigma) for x in (a, b, r))
        bound = 1e-7 * np.abs(sa) + 20.0 * np.abs(sr - sa) + 1e-12
        worst = np.max(np.abs(sb - sa) / bound)
        assert worst <= 1.0, (cfg, worst, np.unravel_index(np.argmax(np.abs(sb - sa) / bound), sa.shape))
        assert abs(float(a.loglik - b.loglik)) < 1e-6 * abs(float(a.loglik))
    # a reference latitude 1 rad off is far outside the series' range: the check sees it
    orig = navjax.earth.lat_ref
    try:
        navjax.earth.lat_ref = lambda lat: orig(lat + 1.0)
        c = jax.jit(lambda aid: flt.run(prep3min.epochs, prep3min.start, noise, aid, runner.outage_array(), gate,
                                        layout=layout, vectorized=True))(inputs.aiding("full", layout))
    finally:
        navjax.earth.lat_ref = orig
    d = jax.vmap(lambda x, y: jnp.linalg.norm(navjax.earth.dlla_to_ned(x - y, y)))(c.epochs.lla, a.epochs.lla)
    assert float(jnp.max(d)) > 1e-4
