"""The odometer point's lever arm (``odometer.lever_{x,y,z}_m``, ``--states odo_lever``): the IMU is
not on the rear axle, so the point whose velocity the odometer and the constraints describe moves
with ``C_bn v_n + w x l_o``.  Zero is the seed's model exactly; the simulator puts its IMU at
``-l_o`` from the axle (navjax.sim.trajectory.offset); the fit finds the lever arm (a signed key,
fitted in metres, tuning.parameters); the NumPy reference mirrors it (tests/test_numpy_reference.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import earth, ins, metrics
from navjax import measurements as meas
from navjax import params as prm
from navjax import runner
from navjax import states as S
from navjax import sim
from navjax.rotations import dcm_from_quat, quat_from_euler, skew
from tuning import parameters as tp

LEVER = (-1.1, 0.25, 0.3)  # m, IMU -> rear axle: the IMU 1.1 m ahead of the axle, 0.25 m left, 0.3 m high
KEYS = ("odometer__lever_x_m", "odometer__lever_y_m", "odometer__lever_z_m")


def _with_lever(p, lever):
    return p.replace(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in zip(KEYS, lever)})


def test_the_rows_see_the_lever_arm_velocity_and_its_bias_jacobian():
    """``z`` gains ``w x l``; ``H_bg`` is the Jacobian of ``z`` in the rate (the gyro bias error
    moves the rate one for one); the odometer columns are taken at the reading predicted at the
    lever's point, ``(C_bn v_n + w x l)_x / (1 + K_xo)``; a zero lever is the seed's rows bit for bit."""
    v_n, q = jnp.array([8.0, 3.0, -0.2]), quat_from_euler(jnp.array([0.02, -0.03, 0.4]))
    v_xo, odo, w = jnp.asarray(8.4), jnp.array([0.01, 0.005, -0.004]), jnp.array([0.05, -0.1, 0.3])
    lever = jnp.asarray(LEVER)
    z0, H0, R0 = meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02)
    zz, Hz, Rz = meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02, lever_o=jnp.zeros(3), w_eb=w)
    for a, b in ((z0, zz), (H0, Hz), (R0, Rz)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    z, H, _ = meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02, lever_o=lever, w_eb=w)
    np.testing.assert_allclose(np.asarray(z - z0), np.cross(np.asarray(w), LEVER), rtol=1e-14)
    # a turn at 0.3 rad/s with the IMU 1.1 m ahead: 0.33 m/s of lateral velocity at the axle point
    assert abs(float(z[1] - z0[1])) == pytest.approx(0.3 * 1.1 + 0.05 * 0.3, rel=1e-12)
    jac = jax.jacfwd(lambda r: meas.odometer(v_n, q, v_xo, odo, 0.1, 0.02, lever_o=lever, w_eb=r)[0])(w)
    np.testing.assert_allclose(np.asarray(H[:, S.BG]), np.asarray(jac), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(H[:, S.BG]), -np.asarray(skew(lever)), rtol=0)
    np.testing.assert_array_equal(np.asarray(H.at[:, S.BG].set(0.0).at[:, S.ODO].set(0.0)),
                                  np.asarray(H0.at[:, S.ODO].set(0.0)))
    v_b = np.asarray(dcm_from_quat(q)).T @ np.asarray(v_n)
    ratio = (v_b[0] + np.cross(np.asarray(w), LEVER)[0]) / v_b[0]
    np.testing.assert_allclose(np.asarray(H[:, S.ODO]), ratio * np.asarray(H0[:, S.ODO]), rtol=1e-13)


def _offset_drive(rate_hz, r):
    axle = sim.ideal_imu(sim.profiles.get("campus"), duration_s=150.0, imu_rate_hz=rate_hz)
    return axle, sim.offset(axle, jnp.asarray(r, dtype=jnp.float64))


def _mechanized_drift(tj, dvel, dt):
    """Max NED error [m] of the increments mechanized from the trajectory's start, no aiding."""
    navs = jax.jit(ins.mechanize)(ins.NavState(tj.lla0, tj.v0, tj.q0), tj.dtheta, dvel, dt)
    return float(np.abs(np.asarray(earth.lla_to_ned(navs.lla, tj.lla0) - earth.lla_to_ned(tj.lla, tj.lla0))).max())


def test_the_simulated_imu_off_the_axle_is_a_rigid_body_point():
    """The offset IMU's velocity is ``v + C_nb (w x r)``: in body axes it slips sideways by
    ``w_z r_x`` in the turns, where the axle point has none.  Its increments are those of its own
    trajectory: mechanized without aiding they follow it with an error that falls 4x when the
    rate doubles from 100 to 200 Hz (the mechanization's second order: the speed bumps pitch at
    1.6 rad/s, a 2.7-g spike 1.1 m ahead of the axle; at 50 Hz that error is 0.5 m in 150 s);
    without the lever arm's specific force it drifts 10x more.
    ``r = 0`` is the same trajectory bit for bit."""
    axle, imu = _offset_drive(50.0, [-v for v in LEVER])
    same = sim.offset(axle, jnp.zeros(3))
    for a, b in zip(jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(axle)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    C_bn = np.transpose(np.asarray(jax.vmap(dcm_from_quat)(axle.q_nb)), (0, 2, 1))
    v_axle_b = np.einsum("kij,kj->ki", C_bn, np.asarray(axle.v_n))
    v_imu_b = np.einsum("kij,kj->ki", C_bn, np.asarray(imu.v_n))
    assert np.abs(v_axle_b[:, 1]).max() < 1e-6  # the axle point does not slip
    w = np.asarray(axle.w_nb_b)
    np.testing.assert_allclose(v_imu_b[:, 1], -w[:, 2] * LEVER[0] + w[:, 0] * LEVER[2], atol=1e-4)  # (w x r)_y, r = -l
    assert np.abs(v_imu_b[:, 1]).max() > 0.1  # the first turns, 6 deg/s: 0.115 m/s
    _, imu100 = _offset_drive(100.0, [-v for v in LEVER])
    axle200, imu200 = _offset_drive(200.0, [-v for v in LEVER])
    d100, d200 = _mechanized_drift(imu100, imu100.dvel, 0.01), _mechanized_drift(imu200, imu200.dvel, 0.005)
    assert 3.0 < d100 / d200 < 5.0 and d200 < 0.05, (d100, d200)
    assert _mechanized_drift(imu200, axle200.dvel, 0.005) > 10.0 * d200  # the lever arm's specific force matters


@pytest.fixture(scope="module")
def lever_folder(simulated_folder, tmp_path_factory):
    """A 300-s campus drive, paper sensors with an 8-g accelerometer (1.1 m ahead of the axle, the
    speed bumps reach 2.7 g), the IMU at ``-LEVER`` from the axle."""
    path = tmp_path_factory.mktemp("lever") / "lever.toml"
    path.write_text("[imu]\naccel_range_g = 8.0\n[odometer]\n"
                    + "".join(f"{k.split('__')[1]} = {v}\n" for k, v in zip(KEYS, LEVER)))
    return simulated_folder(300.0, seed=4, sensors=str(path))


def test_the_filter_with_the_true_lever_arm_explains_the_constraints(lever_folder):
    """On the drive whose IMU is off the axle, the seed's model (lever 0) sees lateral
    innovations of ``w_z l_x`` in every turn, gates odometer epochs and drifts more in the outage;
    with the true lever the lateral NIS is that of a consistent filter (about 1: the simulated car
    slips by the NHC sigma it assumes; 0.90 against 4.72 without the lever on this drive)."""
    prep = runner.prepare(lever_folder)
    outage = [(150.0, 210.0)]
    p0 = prm.paper().replace(imu__accel_range_g=jnp.asarray(8.0 * 9.80665))
    e0, e1 = (runner.run(prep, p, "gnss_ins_odo", outages=outage, likelihood_terms=True).epochs
              for p in (p0, _with_lever(p0, LEVER)))

    tr = lever_folder.truth
    yaw_rate = np.gradient(np.unwrap(tr.rpy[:, 2]), tr.t)
    turning = np.abs(np.interp(np.asarray(e0.t), tr.t, yaw_rate)) > 0.1  # 6 deg/s and more

    def lateral_nis(e):  # in the turns, where w_z l_x is 0.1-0.35 m/s against the NHC's 0.02
        a = np.asarray(e.used)[:, 2] & turning
        return float(np.mean(np.asarray(e.z_used)[a, 7] ** 2 / np.asarray(e.S_used)[a, 7, 7]))

    assert turning.sum() > 15
    assert 0.5 < lateral_nis(e1) < 2.0 and lateral_nis(e0) > 4.0 * lateral_nis(e1), (lateral_nis(e0), lateral_nis(e1))
    assert np.asarray(e0.gated)[:, 2].sum() > np.asarray(e1.gated)[:, 2].sum()
    m0, m1 = (metrics.outage_metrics(e, outage, truth=lever_folder.truth)[0] for e in (e0, e1))
    assert m1["horizontal_error_m"] < m0["horizontal_error_m"], (m0, m1)
    assert m1["horizontal_error_m"] < 3.0 * m1["predicted_horizontal_sigma_m"]


def test_signed_keys_are_fitted_in_metres():
    """A signed key's coordinate is its value (bounds and prior in metres, no 30x flag); the
    positive keys stay in ln, and only ``--states odo_lever`` adds the lever to the fitted keys."""
    init = prm.with_states(prm.paper(), ["odo_lever"])
    assert all(float(init[k]) == 0.0 for k in KEYS)
    assert not set(KEYS) & set(tp.DEFAULT)
    keys = tp.keys_for_states(["odo_lever"])
    spec = tp.make_spec("gnss_ins_odo", init, keys=keys)
    assert set(KEYS) <= set(spec.keys) and "gnss__pos_sigma_h_m" in spec.keys
    assert not set(KEYS) & set(tp.make_spec("gnss_ins", init, keys=keys).keys)  # no odometer, no lever
    i = spec.keys.index("odometer__lever_x_m")
    u = np.asarray(tp.to_unconstrained(_with_lever(init, (-0.7, 0.0, 0.0)), spec))
    assert u[i] == -0.7 and tp.values(u, spec)[i] == -0.7
    lo, hi = tp.bounds(spec)
    assert (lo[i], hi[i]) == (-5.0, 5.0)
    j = spec.keys.index("gnss__pos_sigma_h_m")
    assert u[j] == pytest.approx(np.log(1.5)) and tp.values(u, spec)[j] == pytest.approx(1.5)
    back = tp.from_unconstrained(jnp.asarray(u), init, spec)
    assert float(back["odometer__lever_x_m"]) == -0.7
    flags = tp.bound_flags(u, np.asarray(tp.to_unconstrained(init, spec)), spec)
    assert flags["odometer.lever_x_m"]["moved_over_30x"] is False and flags["odometer.lever_x_m"]["factor"] is None
    # a prior on a signed key is Gaussian in its value
    ps = tp.make_spec("gnss_ins_odo", init, keys=("odometer__lever_x_m",), prior_sigma=0.5)
    lp = float(tp.log_prior(jnp.array([-0.7]), ps))
    assert lp == pytest.approx(-0.5 * (0.7 / 0.5) ** 2 - np.log(0.5 * np.sqrt(2 * np.pi)), rel=1e-12)


def test_a_lever_arm_outside_its_range_is_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[odometer]\nlever_x_m = -7.0\n")
    with pytest.raises(Exception, match=r"odometer.lever_x_m"):
        prm.load(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text("[odometer]\nlever_x_m = -1.2\n")
    assert float(prm.load(ok)["odometer__lever_x_m"]) == -1.2
    neg = tmp_path / "neg.toml"
    neg.write_text("[odometer]\nnhc_sigma_m_per_s = -0.1\n")
    with pytest.raises(Exception, match=r"non-negative"):
        prm.load(neg)


def test_the_fit_finds_the_lever_arm(lever_folder):
    """``navjax fit --states odo_lever`` in the library: from 0, Fisher scoring on the 300-s drive
    finds the lever arm within 3 cm in x (the turns' lateral velocity and the bumps' vertical)
    and 10 cm in z (the bumps' pitch rate in the speed row); y reaches the speed row only through
    the yaw rate against its 0.1 m/s noise (standard error 0.1 m).  Each within 3 standard
    errors, and a better likelihood.  (With the rate of the interval before the sample instead
    of the rate at it, x came out at -0.97 +- 0.016: the half-sample lag on the bumps.)"""
    from tuning.fitting import fit_drives

    init = prm.paper().replace(imu__accel_range_g=jnp.asarray(8.0 * 9.80665))
    fitted, report, _ = fit_drives([lever_folder], prm.with_states(init, ["odo_lever"]), "gnss_ins_odo",
                                   keys=KEYS, gating=0.9999)
    got = np.array([float(fitted[k]) for k in KEYS])
    err = got - np.array(LEVER)
    se = np.array([report["std_errors"]["odometer"][k.split("__")[1]] for k in KEYS])
    assert np.all(np.abs(err) < [0.03, 0.3, 0.1]), (got, se)
    assert np.all(np.abs(err) < 3.0 * se) and se[0] < 0.03 and np.all(se < 0.15), (err, se)
    assert report["final_loss"] < report["initial_loss"]
