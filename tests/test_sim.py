"""The simulator: ideal IMU physics, sensor error statistics, vmap over keys, the campus profile.

Compiles are the cost here, so the tests share a few compiled programs (one per profile and
duration): a single static drive, a vmapped batch of four campus drives, the ideal campus IMU.
Parameters are arrays, so their variants reuse the compiled programs.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import earth, params
from navjax import rotations as rot
from navjax import sim
from navjax.sim import barometer, profiles, sensors

DT = 0.02
STATIC_S = 1200.0
CAMPUS_S = 600.0
NOISE_ONLY = dict(  # white noise only: no biases, drifts, scale factors or quantization
    imu__gyro_bias_deg_per_h=0.0, imu__accel_bias_mg=0.0, imu__gyro_bias_rw_deg_per_h_per_sqrt_h=0.0,
    imu__accel_bias_rw_mg_per_sqrt_h=0.0, imu__gyro_quantization_mdps=0.0, imu__accel_quantization_mg=0.0,
)


def _paper(**changes):
    """``paper`` with changes, every value a float64 array (a Python float would recompile)."""
    p = params.paper().replace(**changes)
    return params.Params({k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.values.items()})


@pytest.fixture(scope="module")
def static_prof():
    return profiles.get("static", lat_deg=36.63, yaw_deg=30.0, pitch_deg=2.0, roll_deg=-1.0)


@pytest.fixture(scope="module")
def static_drive(static_prof):
    p = _paper(**NOISE_ONLY)
    return sim.simulate(static_prof, p, jax.random.PRNGKey(11), duration_s=STATIC_S)


@pytest.fixture(scope="module")
def campus():
    return profiles.get("campus")


@pytest.fixture(scope="module")
def campus_ideal(campus):
    return sim.ideal_imu(campus, duration_s=CAMPUS_S)


KEYS = jax.random.split(jax.random.PRNGKey(0), 4)


@pytest.fixture(scope="module")
def campus_batch(campus):
    """``run(p, keys)``: a vmapped batch of campus drives (compiled once for every ``p``)."""
    return jax.jit(jax.vmap(lambda p, k: sim.simulate(campus, p, k, duration_s=CAMPUS_S), in_axes=(None, 0)))


def _first(batch):
    return jax.tree_util.tree_map(lambda x: x[0], batch)


@pytest.fixture(scope="module")
def campus_drive(campus_batch):
    return _first(campus_batch(params.paper(), KEYS))


def _allan_1s(rate, m):
    """Non-overlapping Allan deviation at tau = m samples, per column."""
    n = rate.shape[0] // m
    avg = rate[: n * m].reshape(n, m, -1).mean(axis=1)
    return np.sqrt(0.5 * np.mean(np.diff(avg, axis=0) ** 2, axis=0))


# ------------------------------------------------------------------------------------------ IMU


def test_allan_deviation_matches_noise_density(static_drive):
    p = params.paper()
    m = int(round(1.0 / DT))
    adev_g = _allan_1s(np.asarray(static_drive.imu.dtheta) / DT, m)
    adev_a = _allan_1s(np.asarray(static_drive.imu.dvel) / DT, m)
    np.testing.assert_allclose(adev_g, float(p["imu__gyro_arw_deg_per_sqrt_h"]), rtol=0.10)
    np.testing.assert_allclose(adev_a, float(p["imu__accel_vrw_m_per_s_per_sqrt_h"]), rtol=0.10)


def test_saturation_clips_at_range_times_dt():
    p = params.paper()
    c = sensors.draw_constants(jax.random.PRNGKey(1), p)
    n = 200
    rate = np.deg2rad(np.array([300.0, -400.0, 10.0]))  # the last axis is within range
    force = 9.80665 * np.array([-3.0, 0.5, 2.5])
    dth = jnp.tile(jnp.asarray(rate * DT), (n, 1))
    dv = jnp.tile(jnp.asarray(force * DT), (n, 1))
    meas = jax.jit(lambda k, t, a, b, p, c: sensors.imu_measurements(k, t, a, b, p, c, DT))
    out = meas(jax.random.PRNGKey(2), jnp.arange(n) * DT, dth, dv, p, c)
    gr = float(p["imu__gyro_range_deg_per_s"]) * DT
    ar = float(p["imu__accel_range_g"]) * DT
    assert np.all(np.asarray(out.dtheta[:, 0]) == gr) and np.all(np.asarray(out.dtheta[:, 1]) == -gr)
    assert np.all(np.asarray(out.dvel[:, 0]) == -ar) and np.all(np.asarray(out.dvel[:, 2]) == ar)
    assert np.all(np.abs(np.asarray(out.dtheta[:, 2])) < gr) and np.all(np.abs(np.asarray(out.dvel[:, 1])) < ar)
    # the unsaturated axis keeps its mean (bias included)
    assert abs(float(out.dtheta[:, 2].mean()) / DT - (rate[2] + float(c.gyro_bias[2]))) < 0.01


def test_quantization_is_on_the_lsb_grid_and_unbiased():
    x = 1e-3 * jax.random.normal(jax.random.PRNGKey(3), (5000, 3)) + 2.3e-4
    step = 1.7e-4
    q = np.asarray(sensors.quantize(x, step))
    k = q / step
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    # the residual is carried: the running sums never differ by more than half a step
    drift = np.abs(np.cumsum(q, 0) - np.cumsum(np.asarray(x), 0))
    assert drift.max() <= 0.5 * step * (1 + 1e-9)
    # rounding each sample on its own (no carry) lets the sum wander by many steps
    naive = np.round(np.asarray(x) / step) * step
    assert np.abs(np.cumsum(naive, 0) - np.cumsum(np.asarray(x), 0)).max() > 2 * step
    assert np.array_equal(np.asarray(sensors.quantize(x, 0.0)), np.asarray(x))  # step 0: off


def test_ideal_increments_at_rest(static_prof, static_drive):
    aligned = _paper(odometer__yaw_misalignment_deg=0.0, odometer__pitch_misalignment_deg=0.0)
    unmounted = sim.simulate(static_prof, aligned, jax.random.PRNGKey(1), duration_s=STATIC_S).truth
    for traj in (unmounted, static_drive.truth):
        C_bn = np.swapaxes(np.asarray(jax.vmap(rot.dcm_from_quat)(traj.q_nb)), 1, 2)
        lat, h = float(traj.lla0[0]), float(traj.lla0[2])
        w_ie = np.asarray(earth.omega_ie_n(lat))
        g_n = np.array([0.0, 0.0, float(earth.gravity(lat, h))])
        np.testing.assert_allclose(np.asarray(traj.dtheta), C_bn @ w_ie * DT, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(traj.dvel), -(C_bn @ g_n) * DT, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(traj.lla), np.broadcast_to(np.asarray(traj.lla0), traj.lla.shape))
    # the static profile's attitude, and the mounted truth differs from it by the misalignment
    np.testing.assert_allclose(np.rad2deg(np.asarray(unmounted.rpy0)), [-1.0, 2.0, 30.0], atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(np.asarray(unmounted.rpy)), [[-1.0, 2.0, 30.0]] * len(unmounted.t),
                               atol=1e-12)
    assert 0 < np.abs(np.asarray(static_drive.truth.rpy0) - np.deg2rad([-1.0, 2.0, 30.0])).max() < 0.05


def _windows(r, n=500):
    return np.abs(np.add.reduceat(r, np.arange(0, len(r), n), axis=0)).max()


def test_ideal_increments_consistent_with_truth(campus_ideal):
    """Mechanization-free checks, per 10-s window, of the increments against the truth."""
    tj = campus_ideal
    # 1. the first acceleration (straight north, level): sum of forward dv = speed gained
    i0, i1 = 60 * 50, int(66.8 * 50)
    assert float(tj.speed[i1]) > 7.9
    np.testing.assert_allclose(float(tj.dvel[i0:i1 + 1, 0].sum()), float(tj.speed[i1] - tj.speed[i0 - 1]),
                               atol=1e-9)
    # 2. velocity: v_k - v_{k-1} = C_nb(mid) dv + (g - (2 w_ie + w_en) x v) dt, to second order
    q = np.concatenate([np.asarray(tj.q0)[None], np.asarray(tj.q_nb)])
    lla = np.concatenate([np.asarray(tj.lla0)[None], np.asarray(tj.lla)])
    v = np.concatenate([np.asarray(tj.v0)[None], np.asarray(tj.v_n)])
    qm = q[:-1] + q[1:]
    qm /= np.linalg.norm(qm, axis=1, keepdims=True)
    C = np.asarray(jax.vmap(rot.dcm_from_quat)(jnp.asarray(qm)))
    llam, vm = jnp.asarray(0.5 * (lla[:-1] + lla[1:])), jnp.asarray(0.5 * (v[:-1] + v[1:]))
    w_ie = np.asarray(jax.vmap(earth.omega_ie_n)(llam[:, 0]))
    w_en = np.asarray(jax.vmap(earth.omega_en_n)(llam, vm))
    g = np.asarray(jax.vmap(earth.gravity_n)(llam))
    dv_f = np.einsum("kij,kj->ki", C, np.asarray(tj.dvel))
    dv_true = np.diff(v, axis=0)
    cor = np.cross(2 * w_ie + w_en, np.asarray(vm)) * DT
    assert _windows(dv_f + g * DT - cor - dv_true) < 1e-3
    assert _windows(dv_f + g * DT - dv_true) > 5e-3  # without Coriolis it would fail
    # 3. attitude: dtheta = rotvec(q_{k-1}^* q_k) + C_bn(mid) w_in dt, to second order
    dq = jax.vmap(lambda a, b: rot.quat_mul(rot.quat_conj(a), b))(jnp.asarray(q[:-1]), jnp.asarray(q[1:]))
    body = np.asarray(jax.vmap(rot.rotvec_from_quat)(dq))
    nav = np.einsum("kji,kj->ki", C, w_ie + w_en) * DT
    assert _windows(body + nav - np.asarray(tj.dtheta)) < 2e-5
    assert _windows(body + np.einsum("kji,kj->ki", C, w_en) * DT - np.asarray(tj.dtheta)) > 1e-4


def test_mechanizing_ideal_increments_follows_truth(campus_ideal, campus_drive):
    ins = pytest.importorskip("navjax.ins")
    if not hasattr(ins, "mechanize") or not hasattr(ins, "NavState"):
        pytest.skip("navjax.ins.mechanize not available yet")
    mech = jax.jit(ins.mechanize)
    for tj in (campus_ideal, campus_drive.truth):  # vehicle-aligned, and with the IMU misalignment
        navs = mech(ins.NavState(tj.lla0, tj.v0, tj.q0), tj.dtheta, tj.dvel, DT)
        err = np.asarray(earth.lla_to_ned(navs.lla, tj.lla0) - earth.lla_to_ned(tj.lla, tj.lla0))
        assert np.hypot(err[:, 0], err[:, 1]).max() < 0.5
        assert np.abs(err[:, 2]).max() < 0.5


# ------------------------------------------------------------------------------ keys and vmap


def test_same_key_same_drive_vmap_gives_different_noise(campus_batch, static_prof, static_drive):
    again = sim.simulate(static_prof, _paper(**NOISE_ONLY), jax.random.PRNGKey(11),
                         duration_s=STATIC_S)
    for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(static_drive)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    batch = campus_batch(params.paper(), KEYS)
    assert batch.imu.dtheta.shape == (4, 30000, 3) and batch.gnss.lla.shape == (4, 600, 3)
    noise = np.asarray(batch.imu.dtheta - batch.truth.dtheta)
    for i in range(4):
        for j in range(i):
            assert np.abs(noise[i] - noise[j]).max() > 1e-4
    assert len(set(np.asarray(batch.constants.K_xo).tolist())) == 4
    # the slip-free car's trajectory is the same for every key up to the mounting: positions identical
    still = campus_batch(_paper(odometer__nhc_sigma_m_per_s=0.0), KEYS)
    np.testing.assert_array_equal(np.asarray(still.truth.lla[0]), np.asarray(still.truth.lla[3]))
    # the slipping car's differ by each key's slip (a random walk of 0.3 m RMS over these 600 s)
    d = np.asarray(earth.lla_to_ned(batch.truth.lla[0], batch.truth.lla0[0])
                   - earth.lla_to_ned(batch.truth.lla[3], batch.truth.lla0[0]))
    assert 1e-3 < np.abs(d).max() < 2.0
    # each member depends on its own key only: permuting the keys permutes the drives
    perm = campus_batch(params.paper(), KEYS[np.array([2, 0, 3, 1])])
    for a, b in zip(jax.tree_util.tree_leaves(perm), jax.tree_util.tree_leaves(batch)):
        np.testing.assert_allclose(np.asarray(a)[1], np.asarray(b)[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(a)[0], np.asarray(b)[2], rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- aiding sensors


def test_odometer_scale_factor_and_pulse_quantization(campus_batch):
    # the slip-free car (nhc sigma 0): the body velocity is along the odometer axis exactly
    p = _paper(odometer__speed_sigma_m_per_s=0.0, odometer__scale_factor_error=0.05, odometer__nhc_sigma_m_per_s=0.0)
    d = _first(campus_batch(p, KEYS))
    K = float(d.constants.K_xo)
    assert abs(K) > 0.005
    idx = np.arange(1, 601) * 50 - 1
    dist = np.concatenate([[0.0], np.asarray(d.truth.dist)[idx]])
    true_mean = np.diff(dist) / 1.0  # mean true speed over each 1-s interval
    pulse = float(p["odometer__pulse_factor"] / p["odometer__pulses_per_count"])
    speed = np.asarray(d.odo.speed)
    assert np.all(np.abs(speed - true_mean / (1 + K)) < pulse * (1 + 1e-9))  # at most one pulse per second
    assert np.abs(np.cumsum(speed) - dist[1:] / (1 + K)).max() < pulse  # the fraction is carried
    moving = true_mean > 1.0
    np.testing.assert_allclose(np.median(true_mean[moving] / speed[moving]) - 1.0, K, atol=2e-3)
    assert np.all(speed[:60] == 0.0)
    # the vehicle moves along the odometer axis: in the IMU body frame v_b = C_bo [s,0,0] = s [1, dpsi, -dtheta]
    C_nb = np.asarray(jax.vmap(rot.dcm_from_quat)(d.truth.q_nb[idx]))
    v_b = np.einsum("kji,kj->ki", C_nb, np.asarray(d.truth.v_n)[idx])
    fast = np.asarray(d.truth.speed)[idx] > 5.0
    np.testing.assert_allclose(v_b[fast, 1] / v_b[fast, 0], float(d.constants.dpsi), atol=1e-5)
    np.testing.assert_allclose(v_b[fast, 2] / v_b[fast, 0], -float(d.constants.dtheta), atol=1e-5)
    # the white noise, isolated with the same key: its std is speed_sigma
    sigma = 0.1
    dn = _first(campus_batch(_paper(odometer__speed_sigma_m_per_s=sigma, odometer__scale_factor_error=0.05,
                                    odometer__nhc_sigma_m_per_s=0.0), KEYS))
    noise = (np.asarray(dn.odo.speed) - speed)[np.asarray(d.odo.pulses) > 100]
    assert len(noise) > 300
    np.testing.assert_allclose(noise.std(), sigma, rtol=0.15)


def test_the_car_slips_by_the_nhc_sigma(campus_batch):
    """The simulated car's odometer point moves sideways and vertically by a Gauss-Markov velocity
    of sigma odometer.nhc_sigma_m_per_s (navjax.sim.trajectory.slip), what the filter's NHC rows
    assume: in the vehicle frame its lateral and vertical velocity has that sigma when moving,
    decorrelates within a second (the 1-s odometer epochs see white noise), and is 0 standing;
    a slip of 0 is the slip-free car, the same values."""
    from navjax.sim import mount, odometer_mounting, slip

    sigma = 0.05
    d = _first(campus_batch(_paper(odometer__nhc_sigma_m_per_s=sigma), KEYS))
    C_bo = np.asarray(odometer_mounting(d.constants.dpsi, d.constants.dtheta))
    C_nb = np.asarray(jax.vmap(rot.dcm_from_quat)(d.truth.q_nb))
    v_o = np.einsum("ij,kj->ki", C_bo.T, np.einsum("kji,kj->ki", C_nb, np.asarray(d.truth.v_n)))  # vehicle frame
    speed = np.asarray(d.truth.speed)
    fast, standing = speed > 2.0, speed == 0.0
    np.testing.assert_allclose(v_o[fast, 1:].std(axis=0), sigma, rtol=0.1)
    assert np.abs(v_o[standing, 1:]).max() < 1e-9 and standing.sum() > 1000
    lag = v_o[fast][::50, 1:]  # 1 s apart
    r = np.mean(lag[1:] * lag[:-1], axis=0) / np.mean(lag**2, axis=0)
    assert np.all(np.abs(r) < 0.1), r
    # u = 0: the same trajectory, bit for bit
    tj = mount(sim.ideal_imu(profiles.get("campus"), duration_s=60.0), C_bo)
    same = slip(tj, C_bo, jnp.zeros((tj.t.shape[0] + 1, 2)))
    for a, b in zip(same, tj):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_barometer_inverse_and_isa():
    h = jnp.linspace(-200.0, 3000.0, 101)
    P = barometer.pressure_from_height(h)
    np.testing.assert_allclose(np.asarray(barometer.relative_height(P, barometer.ISA_P0, barometer.ISA_T0)),
                               np.asarray(h), rtol=0, atol=1e-6)
    np.testing.assert_allclose(float(barometer.pressure_from_height(1000.0)), 89874.6, atol=0.5)  # ISA table
    # relative to a reference at h0 with the temperature there (seed eq. 8 as the filter uses it)
    h0, T = 60.0, 293.15
    t_sea = barometer.sea_level_temperature(T, h0)
    P0 = barometer.pressure_from_height(h0, 101325.0, t_sea)
    Ph = barometer.pressure_from_height(h, 101325.0, t_sea)
    np.testing.assert_allclose(np.asarray(barometer.relative_height(Ph, P0, T)), np.asarray(h - h0), atol=1e-6)


def test_barometer_scale_factor_and_noise(static_drive, campus_batch):
    b = static_drive.baro
    dh = np.asarray(barometer.relative_height(b.pressure, b.p_ref, b.t_ref))
    np.testing.assert_allclose(dh.std(), float(params.paper()["barometer__height_sigma_m"]), rtol=0.10)
    assert abs(dh.mean()) < 0.1
    np.testing.assert_array_equal(np.asarray(b.temperature), 293.15)
    p = _paper(barometer__height_sigma_m=0.0, barometer__scale_factor_error=0.1)
    d = _first(campus_batch(p, KEYS))
    K = float(d.constants.K_zb)
    assert abs(K) > 0.01
    dh = np.asarray(barometer.relative_height(d.baro.pressure, d.baro.p_ref, d.baro.t_ref))
    true_dh = np.asarray(d.truth.lla[49::50, 2] - d.truth.lla0[2])
    assert np.ptp(true_dh) > 5.0
    np.testing.assert_allclose((1 + K) * dh, true_dh, rtol=0, atol=1e-6)  # seed eq. 9


def test_gnss_noise_and_lever_arm(static_prof, campus_drive):
    g, tj = campus_drive.gnss, campus_drive.truth
    err = np.asarray(earth.lla_to_ned(g.lla, tj.lla0) - earth.lla_to_ned(tj.lla[49::50], tj.lla0))
    z = err / np.asarray(g.sigma_pos)
    np.testing.assert_allclose(z.std(axis=0), 1.0, rtol=0.15)
    np.testing.assert_allclose(np.asarray(g.sigma_pos[0]), [1.5, 1.5, 3.0])
    zv = np.asarray(g.vel - tj.v_n[49::50]) / np.asarray(g.sigma_vel)
    np.testing.assert_allclose(zv.std(axis=0), 1.0, rtol=0.15)
    # lever arm: noise-free GNSS at rest is the antenna, r + C_nb l
    quiet = _paper(gnss__pos_sigma_h_m=0.0, gnss__pos_sigma_v_m=0.0, gnss__vel_sigma_m_per_s=0.0)
    l_b = np.array([1.0, 0.5, -1.5])
    d = sim.simulate(static_prof, quiet, jax.random.PRNGKey(4), duration_s=STATIC_S, lever_arm=l_b)
    C_nb = np.asarray(rot.dcm_from_quat(d.truth.q_nb[0]))
    ned = np.asarray(earth.lla_to_ned(d.gnss.lla[0], d.truth.lla0))
    np.testing.assert_allclose(ned, C_nb @ l_b, atol=1e-4)
    np.testing.assert_allclose(np.asarray(d.gnss.vel), 0.0, atol=1e-12)


# -------------------------------------------------------------------------------- the profile


def test_campus_profile(campus, campus_ideal):
    tj = campus_ideal
    s = np.asarray(tj.speed)
    assert s.min() >= 0.0 and 14.0 < s.max() <= 15.0 + 1e-9
    assert np.abs(s[: 60 * 50]).max() < 1e-12 and s[61 * 50] > 0.0
    assert campus.static_s(CAMPUS_S) == 60.0
    pitch = np.rad2deg(np.asarray(tj.rpy[:, 1]))
    grade = np.tan(np.asarray(tj.rpy[:, 1])) * 100
    up, down = grade >= 4.0, grade <= -4.0
    assert up.sum() > 5 * 50 and down.sum() > 5 * 50  # hills, at least 5 s each way
    h = np.asarray(tj.lla[:, 2])
    assert np.ptp(h) > 5.0
    # speed bumps: short pitch doublets raising the car 5-10 cm
    segs = campus.segments(CAMPUS_S)
    starts = np.cumsum([0.0] + [sg.duration_s for sg in segs])
    bumps = [(starts[i], sg.duration_s) for i, sg in enumerate(segs) if sg.kind == "bump" and starts[i] < CAMPUS_S - 2]
    assert len(bumps) >= 3
    for t0, T in bumps:
        assert 0.5 <= T <= 1.0
        i0, i1 = int(t0 * 50), int((t0 + T) * 50) + 1
        rise = h[i0:i1].max() - h[i0]
        assert 0.05 <= rise <= 0.10, rise
        assert abs(h[i1] - h[i0]) < 1e-3 and np.abs(pitch[i0:i1]).max() > 3.0
    # turns: 90-degree corners at up to 15-20 deg/s, one full revolution per loop
    yaw_rate = np.rad2deg(np.asarray(tj.w_nb_b[:, 2]))
    assert 14.0 < np.abs(yaw_rate).max() <= 20.0
    loop = sum(sg.duration_s for sg in campus.loop)
    one_loop = slice(60 * 50, int((60 + loop) * 50))
    yaw = np.unwrap(np.asarray(tj.rpy[:, 2]))
    np.testing.assert_allclose(np.rad2deg(yaw[one_loop.stop] - yaw[one_loop.start]), 360.0, atol=1e-6)
    # no sensor saturation on the paper's IMU
    assert np.abs(np.asarray(tj.dtheta)).max() / DT < np.deg2rad(250.0)
    assert np.abs(np.asarray(tj.dvel)).max() / DT < 2 * 9.80665


def test_to_folder_arrays_round_trip(campus_drive, tmp_path):
    io = pytest.importorskip("navjax.io.drive")
    a = sim.to_folder_arrays(campus_drive, profile="campus", seed=0)
    assert a["imu"].shape == (30000, 7) and a["gnss"].shape == (600, 13)
    assert a["odo"].shape == (600, 2) and a["baro"].shape == (600, 3) and a["truth"].shape == (30000, 11)
    cfg = a["config"]
    assert cfg["imu"]["rate_hz"] == 50.0 and cfg["alignment"]["static_s"] == 60.0
    tc = cfg["source"]["true_constants"]
    np.testing.assert_allclose(tc["odometer_scale_factor_error"], float(campus_drive.constants.K_xo))
    np.testing.assert_allclose(a["gnss"][:, 1], np.rad2deg(np.asarray(campus_drive.gnss.lla[:, 0])))
    io.write_drive(tmp_path / "d", **a)
    folder = io.read_drive(tmp_path / "d")
    g = folder.drive
    assert g.gnss_mask.sum() == 600 and g.gnss_vel_mask.sum() == 600
    # the velocity and both sigmas come back from the columns KF-GINS reads them from
    np.testing.assert_array_equal(g.gnss_vel[g.gnss_mask], np.asarray(campus_drive.gnss.vel))
    np.testing.assert_array_equal(g.gnss_pos_sigma[g.gnss_mask], np.asarray(campus_drive.gnss.sigma_pos))
    np.testing.assert_array_equal(g.gnss_vel_sigma[g.gnss_mask], np.asarray(campus_drive.gnss.sigma_vel))
    assert (tmp_path / "d" / "imu.txt").is_file() and (tmp_path / "d" / "drive.toml").is_file()


def test_bad_arguments_raise():
    p = params.paper()
    with pytest.raises(ValueError, match="gnss_rate_hz"):
        sim.simulate(profiles.get("static"), p, jax.random.PRNGKey(0), duration_s=10.0, gnss_rate_hz=3.0)
    with pytest.raises(ValueError, match="duration_s"):
        sim.simulate(profiles.get("static"), p, jax.random.PRNGKey(0), duration_s=10.001)
    with pytest.raises(ValueError, match="unknown trajectory profile"):
        profiles.get("moon")
    with pytest.raises(ValueError):
        profiles.Route().accelerate(5.0).standstill(3.0)


def test_the_staged_simulator_draws_what_one_program_draws(same_to_rounding):
    """navjax.sim.simulate runs its stages as separate programs (a 10-h drive's peak memory): the
    same keys and draws as the whole drive in one program (sensors.imu_measurements, the order
    the Monte Carlo's windows use), so every table a drive folder holds is the same numbers: the
    draws the same bits, what is computed from them the same to rounding (two programs fuse
    differently: conftest._same_to_rounding)."""
    from functools import partial

    from navjax.sim import mount, odometer_mounting, offset, slip

    prof, p = profiles.get("campus"), params.paper()
    lever = jnp.array([0.3, -0.2, -1.0])

    @partial(jax.jit, static_argnums=0)
    def one_program(prof, key):
        k_c, k_i, k_g, k_o, k_b = jax.random.split(key, 5)
        c = sensors.draw_constants(k_c, p)
        vehicle = sim.ideal_imu(prof, duration_s=120.0)
        C_bo = odometer_mounting(c.dpsi, c.dtheta)
        u = sensors.slip_velocity(jax.random.fold_in(key, 5), vehicle.speed, p, 0.02)
        truth = offset(slip(mount(vehicle, C_bo), C_bo, u), -params.odometer_lever(p))
        imu = sensors.imu_measurements(k_i, truth.t, truth.dtheta, truth.dvel, p, c, 0.02)
        g = sensors.gnss_measurements(k_g, truth, p, stride=50, dt=1.0, lever_arm=lever, dop=None)
        o = sensors.odometer_measurements(k_o, truth, p, c, stride=50, dt=1.0)
        b = sensors.barometer_measurements(k_b, truth, p, c, stride=50, dt=1.0)
        return truth, imu, g, o, b

    key = jax.random.PRNGKey(11)
    d = sim.simulate(prof, p, key, duration_s=120.0, lever_arm=lever)
    ref = one_program(prof, key)
    for name, a, b in zip(("truth", "imu", "gnss", "odo", "baro"), (d.truth, d.imu, d.gnss, d.odo, d.baro), ref):
        for field, x, y in zip(a._fields, a, b):
            same_to_rounding(x, y, err_msg=f"{name}.{field}")
