"""The odometer rows' noise that grows with the dynamics (``--states odo_dynamics``;
navjax.measurements.odometer_dynamics_cov): an unknown lever arm, side slip and the speed's time
error.  Off (the three keys 0) it is the seed's diagonal R; on, it is fitted like any sigma.  The
NumPy reference mirrors it (tests/test_numpy_reference.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import measurements as meas
from navjax import params as prm
from navjax import runner
from navjax.rotations import quat_from_euler
from tuning.loss import Problem, make_loss
from tuning.parameters import make_spec, to_unconstrained

KEYS = ("odometer__lever_sigma_m", "odometer__slip_sigma_s", "odometer__speed_accel_sigma_s")
SPEED_ACCEL_S = 0.4  # s, the simulated speed's acceleration-dependent error


def _args():
    v_n = jnp.array([8.0, 3.0, -0.2])
    q = quat_from_euler(jnp.array([0.02, -0.03, 0.4]))
    return v_n, q, jnp.asarray(8.4), jnp.array([0.01, 0.005, -0.004])


def test_off_is_the_seed_diagonal():
    v_n, q, v_xo, odo = _args()
    w, a = jnp.array([0.05, -0.1, 0.3]), jnp.array([1.2, -2.0, 0.3])
    z0, H0, R0 = meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02)
    z1, H1, R1 = meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02, w, a, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(np.asarray(R1), np.asarray(R0))
    np.testing.assert_allclose(np.asarray(R0), np.diag([(1.0 + odo[0]) ** 2 * 0.1**2, 0.02**2, 0.02**2]), rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(z1), np.asarray(z0))
    np.testing.assert_array_equal(np.asarray(H1), np.asarray(H0))


def test_the_lever_arm_term_is_the_covariance_of_w_cross_l():
    """``sigma_l^2 (|w|^2 I - w w^T)`` is the covariance of ``w x l`` for ``l ~ N(0, sigma_l^2 I)``
    (checked by sampling), zero for a straight drive, PSD with the rate's own direction null."""
    w, sl = np.array([0.05, -0.1, 0.3]), 0.7
    R = np.asarray(meas.odometer_dynamics_cov(jnp.asarray(w), jnp.zeros(3), sl, 0.0, 0.0))
    lv = sl * np.random.default_rng(0).standard_normal((200_000, 3))
    emp = np.cov(np.cross(w, lv), rowvar=False)
    np.testing.assert_allclose(R, emp, atol=1.5e-2 * sl**2 * w @ w)  # sampling error ~ sqrt(2 / n)
    np.testing.assert_allclose(R @ w, 0.0, atol=1e-15)
    assert np.linalg.eigvalsh(R)[0] > -1e-15 and np.linalg.eigvalsh(R)[-1] == pytest.approx(sl**2 * w @ w)
    assert not np.any(np.asarray(meas.odometer_dynamics_cov(jnp.zeros(3), jnp.zeros(3), sl, 0.0, 0.0)))
    # slip and the speed's time error: the lateral and the speed row, by their accelerations
    Ra = np.asarray(meas.odometer_dynamics_cov(jnp.zeros(3), jnp.array([1.5, -2.0, 0.7]), 0.0, 0.05, 0.3))
    np.testing.assert_allclose(Ra, np.diag([(0.3 * 1.5) ** 2, (0.05 * 2.0) ** 2, 0.0]), rtol=1e-15)


@pytest.fixture(scope="module")
def lagged(simulated_folder):
    """A 180-s campus drive whose odometer speed has an extra error N(0, (SPEED_ACCEL_S a)^2),
    with ``a`` the along-track acceleration (central differences of the true speed)."""
    folder = simulated_folder(180.0, seed=2)
    prep = runner.prepare(folder)
    ep = prep.epochs
    v = np.asarray(ep.odo_speed).copy()
    has = np.asarray(ep.odo_idx) >= 0
    a = np.gradient(v, np.asarray(ep.t_end))
    rng = np.random.default_rng(5)
    v[has] += SPEED_ACCEL_S * a[has] * rng.standard_normal(int(has.sum()))
    assert np.percentile(np.abs(a[has]), 90) > 0.5  # the drive accelerates and brakes
    return prep._replace(epochs=ep._replace(odo_speed=jnp.asarray(v)))


def _on(**kw):
    p = prm.paper()
    return p.replace(**{k: jnp.asarray(kw.get(k.split("__")[1], 0.0)) for k in KEYS})


def test_the_noise_grows_only_where_the_car_turns_or_accelerates(lagged):
    """Run on the drive: the odometer rows' innovation sigma is the seed's where the car drives
    straight at a constant speed, and larger in the turns and speed changes; the trajectory
    changes (the gain follows R), and it stays finite."""
    r0 = runner.run(lagged, prm.paper(), "gnss_ins_odo", likelihood_terms=True)
    r1 = runner.run(lagged, _on(lever_sigma_m=0.5, slip_sigma_s=0.05, speed_accel_sigma_s=SPEED_ACCEL_S), "gnss_ins_odo",
                    likelihood_terms=True)
    e0, e1, ep = r0.epochs, r1.epochs, lagged.epochs
    used = np.asarray(e0.used[:, 2] & e1.used[:, 2])
    k = np.clip(np.asarray(ep.odo_idx), 0, None)
    nb = np.arange(k.size)
    w_z = np.abs(np.asarray(ep.dtheta)[nb, k, 2] / np.asarray(ep.dt)[nb, k])
    a = np.abs(np.gradient(np.asarray(ep.odo_speed), np.asarray(ep.t_end)))
    quiet, turn, accel = used & (w_z < 0.005) & (a < 0.05), used & (w_z > 0.05), used & (a > 0.5)
    assert quiet.sum() >= 10 and turn.sum() >= 10 and accel.sum() >= 10
    ratio = np.sqrt(np.asarray(e1.S_used)[:, [6, 7], [6, 7]] / np.asarray(e0.S_used)[:, [6, 7], [6, 7]])
    np.testing.assert_allclose(np.median(ratio[quiet], axis=0), 1.0, atol=0.1)
    assert np.median(ratio[turn, 1]) > 1.5 and np.median(ratio[accel, 0]) > 1.5
    assert np.all(np.isfinite(np.asarray(e1.lla))) and float(np.max(np.abs(np.asarray(e1.v_n - e0.v_n)))) > 1e-4


def test_score_is_the_gradient_and_the_information_is_psd(lagged, check_score_and_information):
    init = _on(lever_sigma_m=0.3, slip_sigma_s=0.02, speed_accel_sigma_s=0.1)
    spec = make_spec("gnss_ins_odo", init, keys=KEYS)
    assert spec.keys == KEYS
    check_score_and_information(lagged, init, spec, "gnss_ins_odo")


def test_a_fit_finds_the_speed_time_error(lagged):
    """Fitted on the lagged drive: without the term the white speed sigma rises above the
    simulated 0.1 m/s; with it the fit finds the clean sigma and the time error (180 s of data:
    within what they can tell)."""
    from tuning import optimize as fm
    from tuning.parameters import bounds, from_unconstrained

    def fit(init, keys):
        spec = make_spec("gnss_ins_odo", init, keys=keys)
        u0 = to_unconstrained(init, spec)
        loss = make_loss(Problem((lagged,), init, spec, "gnss_ins_odo", 0.9999), u0)
        out = fm.minimize_fisher(loss.value, loss.score_and_fisher, u0, fm.Options(optimizer="fisher", steps=40),
                                 bounds=bounds(spec))
        return from_unconstrained(jnp.asarray(out.u), init, spec)

    keys = ("odometer__speed_sigma_m_per_s", "odometer__speed_accel_sigma_s")
    white = fit(prm.paper(), keys[:1])
    lag = fit(_on(speed_accel_sigma_s=0.1), keys)
    true_sigma = float(prm.paper()["odometer__speed_sigma_m_per_s"])
    assert float(white["odometer__speed_sigma_m_per_s"]) > 1.3 * true_sigma
    assert abs(float(lag["odometer__speed_sigma_m_per_s"]) / true_sigma - 1.0) < 0.25
    assert 0.6 * SPEED_ACCEL_S < float(lag["odometer__speed_accel_sigma_s"]) < 1.5 * SPEED_ACCEL_S


def test_the_simulator_draws_the_speed_time_error():
    """``navjax simulate`` draws the same noise the filter models: the odometer's speed error
    grows with the acceleration by ``speed_accel_sigma_s``; at 0 the reading is the seed's."""
    from navjax import sim

    prof = sim.profiles.get("campus")
    p0 = prm.paper().replace(odometer__scale_factor_error=jnp.asarray(1e-6))
    p1 = p0.replace(odometer__speed_accel_sigma_s=jnp.asarray(0.5))
    key = jax.random.PRNGKey(4)
    d0, d1 = (sim.simulate(prof, p, key, duration_s=600.0) for p in (p0, p1))
    o0, o1 = d0.odo, d1.odo
    moving = np.asarray(o0.pulses) > 0
    err = np.asarray(o1.speed - o0.speed)[moving]  # the same draws: only the new term differs
    v = np.interp(np.asarray(o0.t), np.asarray(d0.truth.t), np.asarray(d0.truth.speed))
    a = np.abs(np.gradient(v, np.asarray(o0.t)))[moving]
    calm, lively = a < 0.05, a > 0.5
    assert calm.sum() > 20 and lively.sum() > 20
    assert np.max(np.abs(err[calm])) < 0.05 and np.std(err[lively]) > 0.1
    np.testing.assert_array_equal(np.asarray(sim.simulate(prof, p0, key, duration_s=600.0).odo.speed), np.asarray(o0.speed))


def test_the_vertical_velocity_sigma_falls_back_to_the_horizontal():
    """``gnss.vel_sigma_v_m_per_s`` 0 (the default) is the seed's one velocity sigma, exactly;
    nonzero, it is the vertical's (navjax.filter.gnss_velocity_sigma)."""
    from navjax import filter as flt
    from navjax import noisemap

    n0 = noisemap.noise_from_params(prm.paper())
    np.testing.assert_array_equal(np.asarray(flt.gnss_velocity_sigma(n0)), np.full(3, float(n0.gnss_vel)))
    n1 = noisemap.noise_from_params(prm.paper().replace(gnss__vel_sigma_v_m_per_s=jnp.asarray(0.25)))
    np.testing.assert_array_equal(np.asarray(flt.gnss_velocity_sigma(n1)), [float(n0.gnss_vel)] * 2 + [0.25])
