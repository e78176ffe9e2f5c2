"""Faults of real sensors (issue 13 item 1, navjax/filter.py GATE_MAX_STREAK and "IMU faults"): a
run of rejected measurements inflates the sigma of what the sensor measures instead of forcing one
in; saturated or spiking IMU samples add their increment error to Qd.  Each case is a 300-s
simulated drive (the campus drive, or a route with a rough road or a reversing manoeuvre) with one
fault; each asserts that the filter comes back (horizontal error below 2 m within 30 s of the
fault's end) and that its sigma covered its error (error <= 3 sigma at >= 95 % of the epochs, over
the run and, for the IMU and odometer cases, over the fault and the 30 s after it)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import epochs as ep
from navjax import filter as flt
from navjax import inputs
from navjax import metrics
from navjax import params as prm
from navjax import runner, sim
from navjax.summary import sensor_events
from navjax.io import read_drive, write_drive
from navjax.sim.profiles import Route

T0, T1 = 150.0, 160.0  # the fault's window (drive time)


@pytest.fixture(scope="module")
def case(simulated_folder):
    folder = simulated_folder(300.0, seed=3)
    return folder, runner.prepare(folder)


def _errors(res, folder):
    out = res.epochs
    t = np.asarray(out.t)
    e = metrics.ned_error(np.asarray(out.lla), metrics.interp_truth(folder.truth, t))
    s = np.asarray(out.sigma)[:, :3]
    return t, e, s


def _assert_recovers(res, folder, t_end=T1, *, vertical=False, t_start=None):
    """Back below 2 m from ``t_end + 30 s`` on; error <= 3 sigma at >= 95 % of the epochs, and (with
    ``t_start``) also of the epochs from the fault's start to 30 s after its end."""
    t, e, s = _errors(res, folder)
    ok = np.all(np.isfinite(e), axis=1)
    h = np.hypot(e[:, 0], e[:, 1])
    back = ok & (t >= t_end + 30.0)
    assert back.any() and np.max(h[back]) < 2.0, float(np.max(h[back]))
    s_h = np.hypot(s[:, 0], s[:, 1])
    covered = h <= 3.0 * s_h
    assert covered[ok].mean() >= 0.95, covered[ok].mean()
    if t_start is not None:
        w = ok & (t >= t_start) & (t < t_end + 30.0)
        assert w.sum() >= 30 and covered[w].mean() >= 0.95, covered[w].mean()
    if vertical:
        assert np.max(np.abs(e[back, 2])) < 2.0, float(np.max(np.abs(e[back, 2])))
        assert (np.abs(e[ok, 2]) <= 3.0 * s[ok, 2]).mean() >= 0.95
    assert not np.any(np.asarray(res.epochs.fault))


def _edit(prep, **arrays):
    return prep._replace(epochs=prep.epochs._replace(**{k: jnp.asarray(v) for k, v in arrays.items()}))


def _window(prep, t0=T0, t1=T1):
    t = np.asarray(prep.epochs.t_end)
    return (t >= t0) & (t < t1)


def test_a_300_m_gnss_jump_for_10_s_is_rejected_for_its_whole_length(case):
    folder, prep = case
    w = _window(prep) & (np.asarray(prep.epochs.gnss_idx) >= 0)
    lla = np.array(prep.epochs.gnss_lla)
    lla[w, 0] += 300.0 / 6.4e6
    res = runner.run(_edit(prep, gnss_lla=lla), prm.paper(), "full")
    gated = np.asarray(res.epochs.gated)[:, 0]
    assert w.sum() == 10 and gated[w].all()  # every jumped fix, none forced in
    assert not gated[np.asarray(prep.epochs.t_end) >= T1 + 5.0].any()
    assert np.asarray(res.epochs.inflated)[w, 0].sum() == 6  # the 5th rejection on
    _assert_recovers(res, folder)
    ev = sensor_events(jax.tree_util.tree_map(np.asarray, res.epochs))  # the run report's
    t_w = np.asarray(prep.epochs.t_end)[w]
    assert ev["gnss_pos"] == {"long_rejection_runs": 1, "inflated_epochs": 6, "runs": [[t_w[0], t_w[-1]]]}
    assert ev["gnss_vel"]["long_rejection_runs"] == 0 and ev["odo"]["long_rejection_runs"] == 0


def test_a_bad_start_takes_the_gnss_back(case):
    """The start-up put the car 100 m north of where it is, with the prior's few-metre sigma: the
    first fixes are rejected, the position and velocity sigma double per rejection from the fifth
    on until a fix passes (about log2(100 m / sigma) more epochs), and the filter is back."""
    folder, prep = case
    nav = prep.start.nav
    lla = np.array(nav.lla)
    lla[0] += 100.0 / 6.4e6
    bad = prep._replace(start=prep.start._replace(nav=nav._replace(lla=jnp.asarray(lla))))
    res = runner.run(bad, prm.paper(), "full")
    out = res.epochs
    gated = np.asarray(out.gated)[:, 0]
    first = int(np.argmax(np.asarray(out.used)[:, 0]))
    assert 5 <= first <= 15 and gated[:first].sum() >= 5
    assert np.asarray(out.inflated)[:first, 0].sum() >= 1
    assert not gated[first + 5:].any()
    _assert_recovers(res, folder, float(np.asarray(out.t)[first]))


def test_a_dead_odometer_is_rejected_and_the_gnss_keeps_the_filter(case):
    folder, prep = case
    w = _window(prep, T0, T0 + 30.0)
    odo = np.array(prep.epochs.odo_speed)
    moving = w & (np.abs(odo) > 2.0)
    assert moving.sum() > 10
    odo[w] = 0.0
    res = runner.run(_edit(prep, odo_speed=odo), prm.paper(), "full")
    out = res.epochs
    assert np.asarray(out.gated)[moving, 2].all()  # never forced in
    assert not np.asarray(out.gated)[w, 0].any()  # the GNSS is not the one rejected
    assert not np.asarray(out.inflated)[:, 2].any()  # the odometer inflates nothing
    _assert_recovers(res, folder, T0 + 30.0)


def test_a_barometer_step_is_taken_up_by_its_height_offset(case):
    """A 5-hPa weather step (about 40 m of barometric height) at T0 that stays: b_h takes it up."""
    folder, prep = case
    dh = np.array(prep.epochs.baro_dh)
    step = np.asarray(prep.epochs.t_end) >= T0
    dh[step & (np.asarray(prep.epochs.baro_idx) >= 0)] += 40.0
    res = runner.run(_edit(prep, baro_dh=dh), prm.paper(), "full")
    out = res.epochs
    b_h = np.asarray(out.sensor_est)[:, 10]
    t = np.asarray(out.t)
    assert np.asarray(out.inflated)[:, 3].any()
    assert abs(b_h[t >= T0 + 60.0].mean() - b_h[t < T0].mean()) == pytest.approx(40.0, abs=2.0)
    _assert_recovers(res, folder, T0 + 30.0, vertical=True)


def test_inflation_keeps_p_symmetric_positive_definite():
    P = np.diag(np.arange(1.0, 21.0)) + 0.1
    out = np.asarray(flt._inflate(jnp.asarray(P), jnp.array([True, False, False, True]), 20))
    d = np.ones(20)
    d[0:6] = 2.0  # GNSS position: position and velocity
    d[19] = 2.0  # barometer: its height offset
    np.testing.assert_allclose(out, d[:, None] * P * d[None, :], rtol=1e-15)
    assert np.all(np.linalg.eigvalsh(out) > 0)


# ------------------------------------------------------------------------------------------ IMU

G0 = 9.80665


def _route_folder(root, name, build):
    """A 300-s drive of the paper sensors (seed 3) along ``build(Route)``, written and read back;
    ``build`` returns the (start, end) time of its fault."""
    r = Route().standstill(60.0)
    window = build(r)
    d = sim.simulate(r.profile(name, loop_from=len(r.segs)), prm.paper(), jax.random.PRNGKey(3), duration_s=300.0)
    arrays = sim.to_folder_arrays(d)
    config = arrays.pop("config")
    write_drive(root / name, config=config, **arrays)
    folder = read_drive(root / name)
    t0 = float(folder.drive.t[0]) - float(np.median(np.diff(folder.drive.t)))  # profile time 0
    return folder, (t0 + window[0], t0 + window[1])


def _now(r: Route) -> float:
    return sum(s.duration_s for s in r.segs)


@pytest.fixture(scope="module")
def rough(tmp_path_factory):
    """At 10 m/s over four 25-cm bumps of 5 m (2 s of rough road): up to 4.9 g vertical and
    330 deg/s of pitch rate, which the paper's 2-g, 250-deg/s IMU clips (the simulator saturates
    at the parameters' range); the clipped pitch rate alone leaves a 13-deg pitch error."""
    def build(r):
        r.accelerate(10.0).cruise(distance_m=300.0).turn(90.0, rate_deg_s=18.0).cruise(distance_m=300.0)
        t0 = _now(r)
        for _ in range(4):
            r.bump(0.25, 5.0)
        t1 = _now(r)
        r.cruise(distance_m=200.0).turn(-90.0, rate_deg_s=15.0).cruise(distance_m=2000.0)
        return t0, t1

    folder, window = _route_folder(tmp_path_factory.mktemp("rough"), "rough_road", build)
    return folder, runner.prepare(folder), window


def _saturated(folder, prep, p):
    """(n, 2) bool: the filtered samples whose gyro / accelerometer increment reaches the range."""
    d = folder.drive
    dt = ep.sample_dt(d.t)[:, None]
    rg, ra = (float(p.values[k]) for k in ("imu__gyro_range_deg_per_s", "imu__accel_range_g"))
    sat = np.stack([np.any(np.abs(d.dtheta) >= inputs.IMU_RANGE_FRACTION * rg * dt, axis=1),
                    np.any(np.abs(d.dvel) >= inputs.IMU_RANGE_FRACTION * ra * dt, axis=1)], axis=1)
    sat[: prep.info.start_index] = False
    return sat


def _unflagged(prep):
    """The prepared drive with the start-up's IMU flags removed (spikes stay replaced)."""
    return prep._replace(epochs=prep.epochs._replace(imu_flag=jnp.zeros_like(prep.epochs.imu_flag)))


def _fails_criterion(res, folder, t_start, t_end):
    try:
        _assert_recovers(res, folder, t_end, t_start=t_start)
    except AssertionError:
        return True
    return False


def test_imu_saturation_on_a_rough_road_grows_sigma_and_the_filter_comes_back(rough):
    folder, prep, (t0, t1) = rough
    p = prm.paper()
    sat = _saturated(folder, prep, p)
    t_sat = folder.drive.t[sat.any(axis=1)]
    assert sat[:, 0].sum() >= 5 and sat[:, 1].sum() >= 20  # the manoeuvre exceeds both ranges
    assert t0 - 0.1 <= t_sat.min() and t_sat.max() <= t1 + 0.1 and t_sat.max() - t_sat.min() > 1.5
    res = runner.run(prep, p, "full")
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    # every saturated sample is flagged, none outside the rough road
    np.testing.assert_array_equal(out.imu_flagged[:, :2].sum(axis=0), sat.sum(axis=0))
    assert not out.imu_flagged[(out.t < t0) | (out.t > t1 + 1.0)].any() and not out.imu_flagged[:, 2:].any()
    assert not out.gated[:, :2].any()  # the GNSS is never rejected
    _assert_recovers(res, folder, t1, t_start=t0)
    ev = sensor_events(out)["imu"]
    assert ev["gyro_saturated"]["samples"] == sat[:, 0].sum() and ev["accel_saturated"]["samples"] == sat[:, 1].sum()
    for kind in ("gyro_saturated", "accel_saturated"):
        (a, b), = ev[kind]["runs"]
        assert t0 <= a <= b <= t1 + 1.0
    assert ev["gyro_spike"] == {"samples": 0, "epochs": 0, "runs": []}
    # the start-up's clip runs alone (a parameter file that does not know the range) do as well
    wide = prm.Params({**p.values, "imu__gyro_range_deg_per_s": np.deg2rad(10000.0), "imu__accel_range_g": 100.0 * G0})
    res_w = runner.run(prep, wide, "full")
    assert np.asarray(res_w.epochs.imu_flagged)[:, :2].sum() >= 0.9 * sat.sum()
    _assert_recovers(res_w, folder, t1, t_start=t0)
    # and without the flags the clipped samples are trusted: the failure (tens of metres)
    assert _fails_criterion(runner.run(_unflagged(prep), wide, "full"), folder, t0, t1)


@pytest.mark.parametrize("axes", ["accel_x", "gyro_z", "all"])
def test_an_imu_on_its_rail_for_2_s_is_held_and_covered(case, axes):
    """The sensor jumps to its range for 2 s while the car drives on (a fault, not a manoeuvre):
    after IMU_HOLD_S the samples take the last unsaturated rate, so the error stays small and
    inside the sigma that the flagged samples added; trusted, 2 s at +2 g is 39 m/s of velocity
    error and 2 s at 250 deg/s a 500-deg heading error."""
    folder, _ = case
    d = folder.drive
    m = (d.t >= d.t[0] + T0) & (d.t < d.t[0] + T0 + 2.0)
    dv, dth = d.dvel.copy(), d.dtheta.copy()
    dt = ep.sample_dt(d.t)[m]
    p = prm.paper()
    ar, gr = float(p.values["imu__accel_range_g"]), float(p.values["imu__gyro_range_deg_per_s"])
    acc, gyr = {"accel_x": ([0], []), "gyro_z": ([], [2]), "all": ([0, 1, 2], [0, 1, 2])}[axes]
    for a in acc:
        dv[m, a] = ar * dt
    for a in gyr:
        dth[m, a] = gr * dt
    bad = dataclasses.replace(folder, drive=d._replace(dvel=dv, dtheta=dth))
    prep = runner.prepare(bad)
    t_end = float(d.t[m][-1])
    res = runner.run(prep, p, "full")
    flagged = np.asarray(res.epochs.imu_flagged).sum(axis=0)
    assert flagged[0] == m.sum() * bool(gyr) and flagged[1] == m.sum() * bool(acc)
    assert not np.asarray(res.epochs.gated)[:, 0].any()
    _assert_recovers(res, folder, t_end, t_start=T0)
    # the recorded samples trusted (a parameter file with no range): the criterion fails
    wide = prm.Params({**p.values, "imu__gyro_range_deg_per_s": np.deg2rad(10000.0), "imu__accel_range_g": 100.0 * G0})
    assert _fails_criterion(runner.run(_unflagged(prep), wide, "full"), folder, T0, t_end)


def _spiked(folder, t, axis=3, g=50.0):
    """The folder with one sample at ``t`` [drive time] ``g`` g off on ``axis`` (3..5: accelerometer)."""
    d = folder.drive
    k = int(np.searchsorted(d.t, float(d.t[0]) + t))
    dv, dth = d.dvel.copy(), d.dtheta.copy()
    x = dv if axis >= 3 else dth
    x[k, axis % 3] += g * G0 * float(d.t[k] - d.t[k - 1])
    return dataclasses.replace(folder, drive=d._replace(dvel=dv, dtheta=dth)), k


def test_a_50_g_accelerometer_spike_is_replaced_and_its_sigma_covers_it(case):
    folder, _ = case
    bad, k = _spiked(folder, T0)
    prep = runner.prepare(bad)
    i0, K = prep.info.start_index, prep.K
    b, j = divmod(k - i0, K)
    flag = np.asarray(prep.epochs.imu_flag)
    assert np.argwhere(flag).tolist() == [[b, j, 3]] and flag[b, j, 3] == inputs.IMU_FLAG_SPIKE
    dt = float(folder.drive.t[k] - folder.drive.t[k - 1])
    # replaced by the interpolation of its neighbours: within 0.05 g of the true sample
    assert abs(float(prep.epochs.dvel[b, j, 0]) - folder.drive.dvel[k, 0]) < 0.05 * G0 * dt
    t_k = float(folder.drive.t[k])
    for p in (prm.paper(), prm.Params({**prm.paper().values, "imu__accel_range_g": 100.0 * G0})):
        res = runner.run(prep, p, "full")  # a 2-g range (the sample is beyond it) or a 100-g one
        out = jax.tree_util.tree_map(np.asarray, res.epochs)
        assert out.imu_flagged.sum(axis=0).tolist() == [0, 0, 0, 1]
        _assert_recovers(res, folder, t_k, t_start=t_k - 1.0)
        ev = sensor_events(out)["imu"]["accel_spike"]
        assert ev["samples"] == 1 and ev["runs"][0][0] == pytest.approx(t_k, abs=1.0)
    # the spike as recorded, unflagged (a 100-g sensor): 9.6 m/s of velocity error, not covered
    raw = np.array(prep.epochs.dvel)
    raw[b, j] = bad.drive.dvel[k]
    off = _unflagged(prep)._replace(epochs=_unflagged(prep).epochs._replace(dvel=jnp.asarray(raw)))
    assert _fails_criterion(runner.run(off, p, "full"), folder, t_k - 1.0, t_k)


def test_imu_flags_of_clip_runs_and_spikes():
    n, dt = 400, 0.01
    rng = np.random.default_rng(0)
    dth = rng.normal(0.0, 1e-4, (n, 3))
    dv = np.tile([0.0, 0.0, -G0 * dt], (n, 1)) + rng.normal(0.0, 1e-4, (n, 3))
    flag, a, b = ep.imu_flags(dth, dv, np.full(n, dt))
    assert not flag.any() and a is dth and b is dv  # a healthy drive: nothing flagged, nothing copied
    clip = dv.copy()
    clip[100:110, 2] = -2.0 * G0 * dt  # a 2-g sensor at its range for 10 samples
    clip[200:202, 2] = -2.0 * G0 * dt  # 2 samples: not a run (the range test in the filter sees them)
    clip[300:306, 0] = 1.2 * G0 * dt  # equal samples below IMU_CLIP_FLOOR: not a clip
    clip[[50, 250], 1] += 50.0 * G0 * dt  # two isolated 50-g spikes; their neighbours are not flagged
    gyr = dth.copy()
    gyr[150, 2] += np.deg2rad(2000.0) * dt
    flag, a, b = ep.imu_flags(gyr, clip, np.full(n, dt))
    assert np.argwhere(flag == inputs.IMU_FLAG_CLIP).tolist() == [[k, 5] for k in range(100, 110)]
    assert np.argwhere(flag == inputs.IMU_FLAG_SPIKE).tolist() == [[50, 4], [150, 2], [250, 4]]
    np.testing.assert_allclose(b[[50, 250], 1], 0.5 * (clip[[49, 249], 1] + clip[[51, 251], 1]), rtol=1e-12)
    keep = np.ones(n, bool)
    keep[[50, 250]] = False
    assert np.array_equal(b[keep], clip[keep]) and np.array_equal(a[np.arange(n) != 150], gyr[np.arange(n) != 150])


def test_a_healthy_drive_flags_no_imu_sample(case):
    """The campus drive (bumps of 6-8 cm, 90-deg corners): no flag, so Qd is the unflagged one
    (navjax.filter._imu_noise keeps it bit for bit)."""
    folder, prep = case
    assert not np.asarray(prep.epochs.imu_flag).any()
    i0 = prep.info.start_index
    dvel = np.asarray(prep.epochs.dvel).reshape(-1, 3)[: len(folder.drive.t) - i0]
    np.testing.assert_array_equal(dvel, folder.drive.dvel[i0:])  # nothing replaced
    res = runner.run(prep, prm.paper(), "full")
    assert not np.asarray(res.epochs.imu_flagged).any()


def test_the_flagged_increments_noise_is_the_whole_product():
    """_imu_noise adds G Q_x G^T on the navigation rows alone (Phi's v and phi columns are zero
    below them, in every layout): the same as the whole (n, n) product, and Qd elsewhere as it was."""
    from navjax import error_model, noisemap, states as S
    from navjax import filter as flt
    from navjax.ins import NavState
    from navjax.rotations import quat_from_euler

    rng = np.random.default_rng(5)
    for layout in (S.BASE, S.Layout(imu_scale=True, gnss_gm=True)):
        p = prm.paper().replace(imu__gyro_scale_factor_ppm=300.0, gnss__pos_corr_sigma_m=0.5,
                                gnss__pos_corr_tau_s=60.0)
        noise = noisemap.noise_from_params(p, layout)
        C = flt.dcm_from_quat(quat_from_euler(jnp.array([0.02, -0.01, 0.7])))
        two = lambda x: jnp.stack([jnp.asarray(x)] * 2)  # noqa: E731  (the epoch's two segments)
        lin = error_model.Linearization(two([0.77, -1.3, 90.0]), two([12.0, 5.0, 0.1]), two(C),
                                        two([0.3, 0.1, -9.8]), two(C * 0.1), two(C * 0.01))
        Phi, Qd = flt._transitions(lin, jnp.array([0.5, 0.5]), noise, jnp.ones(layout.n), layout, jnp.ones(3))
        K = 50
        q = jax.vmap(quat_from_euler)(jnp.asarray(rng.normal(0, 0.3, (K, 3))))
        navs = NavState(jnp.zeros((K, 3)), jnp.zeros((K, 3)), q)
        nav0 = NavState(jnp.zeros(3), jnp.zeros(3), q[0])
        seg = jnp.stack([jnp.arange(K) <= 24, jnp.arange(K) > 24]).astype(float)
        var = jnp.asarray(rng.uniform(0, 1e-6, (K, 6)))
        got = flt._imu_noise(Phi, Qd, nav0, navs, seg, var, jnp.ones(K, bool))
        Cs = jax.vmap(flt.dcm_from_quat)(jnp.concatenate([nav0.q_nb[None], q[:-1]]))
        Qg = jnp.einsum("kab,kb,kcb,jk->jac", Cs, var[:, :3], Cs, seg)
        Qa = jnp.einsum("kab,kb,kcb,jk->jac", Cs, var[:, 3:], Cs, seg)
        Qx = jnp.zeros((2, 6, 6)).at[:, :3, :3].set(Qa).at[:, 3:, 3:].set(Qg)
        G = Phi[:, :, S.VEL.start:S.ATT.stop]
        want = Qd + jnp.einsum("jab,jbc,jdc->jad", G, Qx, G)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=1e-22)
        assert float(jnp.max(jnp.abs(want - Qd))) > 1e-8  # the flagged samples do add noise


# ------------------------------------------------------------------------------------ reversing


@pytest.fixture(scope="module")
def reversing(tmp_path_factory):
    """The car stops, backs up at 3 m/s (20 s of negative speed with the ramps) and drives on."""
    def build(r):
        r.accelerate(8.0).cruise(distance_m=200.0).turn(90.0, rate_deg_s=15.0).cruise(distance_m=250.0)
        r.decelerate(0.0).standstill(3.0)
        t0 = _now(r)
        r.reverse(3.0).cruise(duration_s=12.0).decelerate(0.0)
        t1 = _now(r)
        r.standstill(3.0).accelerate(8.0).cruise(distance_m=200.0).turn(-90.0, rate_deg_s=15.0)
        r.cruise(distance_m=2000.0)
        return t0, t1

    folder, window = _route_folder(tmp_path_factory.mktemp("reverse"), "reversing", build)
    return folder, runner.prepare(folder), window


def test_reversing_with_a_signed_odometer_is_modelled(reversing):
    """A negative speed is reverse gear (navjax.measurements.odometer is signed): every reversing
    odometer reading is applied, also through a GNSS outage over the whole manoeuvre, and an
    odometer that reports the speed unsigned (|v|, as OBD-II does) is rejected instead."""
    folder, prep, (t0, t1) = reversing
    t = np.asarray(prep.epochs.t_end)
    odo = np.asarray(prep.epochs.odo_speed)
    back = (t >= t0) & (t <= t1 + 1.0) & (odo < -0.5)
    assert back.sum() >= 15 and np.all(odo[(t < t0) | (t > t1 + 1.0)] >= 0.0)
    outage = [(t0 - 5.0, t1 + 1.0)]
    unsigned = prep._replace(epochs=prep.epochs._replace(odo_speed=jnp.asarray(np.abs(odo))))
    worst = {}
    for name, pr in (("signed", prep), ("unsigned", unsigned)):
        for windows in ((), outage):
            res = runner.run(pr, prm.paper(), "full", outages=windows)
            out = jax.tree_util.tree_map(np.asarray, res.epochs)
            gated = out.gated[back, 2]
            assert gated.all() if name == "unsigned" else not gated.any(), (name, gated.sum())
            assert not out.gated[:, :2].any()
            _assert_recovers(res, folder, t1, t_start=t0)
            if windows:
                _, e, _ = _errors(res, folder)
                inside = (out.t >= outage[0][0]) & (out.t <= outage[0][1])
                worst[name] = float(np.max(np.hypot(e[inside, 0], e[inside, 1])))
    assert worst["signed"] < 2.0 < worst["unsigned"], worst  # the modelled reverse keeps the odometer's help


def test_a_negative_odometer_while_driving_forward_is_rejected(case):
    """20 s of a wrong sign (the odometer reports -v at 3-10 m/s while the car drives forward):
    rejected by the gate for the whole 20 s (and never forced in: the odometer inflates nothing),
    the GNSS is not rejected, and the filter never leaves the truth."""
    folder, prep = case
    w = _window(prep, T0, T0 + 20.0)
    odo = np.array(prep.epochs.odo_speed)
    moving = w & (odo > 2.0)
    assert moving.sum() >= 15
    odo[w] = -odo[w]
    res = runner.run(_edit(prep, odo_speed=odo), prm.paper(), "full")
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    assert out.gated[moving, 2].all() and not out.gated[:, :2].any() and not out.inflated[:, 2].any()
    _assert_recovers(res, folder, T0 + 20.0, t_start=T0)
    ev = sensor_events(out)["odo"]
    assert ev["long_rejection_runs"] == 1 and T0 <= ev["runs"][0][0] <= ev["runs"][0][1] <= T0 + 20.0
    # without the gate the wrong sign is taken in: tens of metres
    assert _fails_criterion(runner.run(_edit(prep, odo_speed=odo), prm.paper(), "full", gating=None),
                            folder, T0, T0 + 20.0)


def test_the_run_plot_marks_every_sensor_event(rough, tmp_path):
    """The rough road's flagged IMU epochs and a wrong-signed odometer's rejection run are ticked
    on the run plot's time axes and named in its legend."""
    from navjax import plots

    folder, prep, (t0, t1) = rough
    w = _window(prep, 200.0, 220.0)
    odo = np.array(prep.epochs.odo_speed)
    odo[w] = -odo[w]
    res = runner.run(_edit(prep, odo_speed=odo), prm.paper(), "full")
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    marks = plots.sensor_event_times(out)
    np.testing.assert_array_equal(marks["imu"], out.t[out.imu_flagged.sum(axis=1) > 0])
    assert len(marks["imu"]) >= 2 and np.all((marks["imu"] >= t0) & (marks["imu"] <= t1 + 1.0))
    assert len(marks["odo"]) >= 15 and np.all((marks["odo"] >= 200.0) & (marks["odo"] < 220.0))
    assert not len(marks["gnss_pos"]) and not len(marks["baro"])
    fig = plots.run_overview(out, folder.truth, plots.gnss_fixes(folder.drive), plots.baro_height(prep, out))
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert any(lab.startswith("IMU saturated / spike") for lab in labels), labels
    assert any(lab.startswith("odometer rejected") for lab in labels), labels
    path = plots.save(fig, tmp_path / "run.png")
    assert path.stat().st_size > 10_000


def test_an_epoch_without_flags_skips_the_fault_terms_bit_for_bit():
    """The filter runs the IMU-fault terms only in an epoch with a flagged sample (``lax.cond``):
    for an epoch without one, the short path gives what the full one does, bit for bit, also
    with padded samples at its end, an epoch of padding only, and a run carried in."""
    from collections import namedtuple

    Blk = namedtuple("Blk", "dt dtheta dvel")
    rng = np.random.default_rng(4)
    hold0, run0 = rng.normal(size=6), np.array([0.0, 0.02, 0.0, 0.3, 0.0, 0.04])
    for n_real in (50, 37, 0):
        dt = np.where(np.arange(50) < n_real, 0.02, 0.0)
        blk = Blk(jnp.asarray(dt), jnp.asarray(rng.normal(size=(50, 3)) * 1e-3 * (dt[:, None] > 0)),
                  jnp.asarray(rng.normal(size=(50, 3)) * 1e-2 * (dt[:, None] > 0)))
        none = jnp.zeros((50, 6), dtype=bool)
        full = flt._imu_errors(blk, none, none, jnp.asarray(hold0), jnp.asarray(run0))
        short = flt._imu_clean(blk, jnp.asarray(hold0), jnp.asarray(run0))
        for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(short)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"{n_real} real samples")


def test_a_long_gnss_velocity_rejection_inflates_the_attitude_too():
    """With the constraints on (gnss_ins_odo), a long run of GNSS velocity rejections inflates the
    attitude too (navjax.filter.INFLATED_WITH_NHC).  A start drawn from the filter's own prior (yaw
    sigma 5 deg) on the campus curve at 633 s,
    with a tight NHC sigma (1.4 mm/s, what a fit on the simulator's slip-free car gives): where the
    constraints hold a wrong heading, the GNSS velocity was rejected for good while it inflated only
    the velocity (4 of these 64 runs ended 30-140 m off after a 20-s outage, at a predicted sigma of
    2 m). Inflating the attitude with it lets the GNSS velocity back in: one run of 64 stays
    beyond 10 m (31 m)."""
    from navjax import mc, sim

    win = mc.Window(pre=60, length=20, imu_rate_hz=50.0)
    vehicle = sim.ideal_imu(sim.profiles.get("campus"), duration_s=900.0, imu_rate_hz=50.0)
    p_filter = prm.paper().replace(odometer__nhc_sigma_m_per_s=jnp.asarray(0.0014))
    p_true = prm.paper().replace(odometer__nhc_sigma_m_per_s=jnp.asarray(0.0))  # the slip-free car
    n = 64
    keys = jax.random.split(jax.random.PRNGKey(5), n)
    s = mc.run_study(vehicle, p_true, p_filter, keys, np.full(n, 633.0), np.full(n, 20), ("gnss_ins_odo",),
                     win, gate=runner.gate_thresholds(runner.GATE_PROB), chunk=64)
    h = np.asarray(s.metrics.horizontal_error_m)[:, 0]
    assert (h > 10.0).sum() <= 1 and h.max() < 50.0, np.sort(h)[-5:]
    assert np.median(h) < 2.0


def test_a_shared_imu_faults_flag_gives_every_lane_its_own_answer(case, rough):
    """navjax.mc's ``imu_faults`` (navjax.filter.run; one value for the chunk's lanes): lanes of a
    clean drive with it False skip the IMU-fault terms, and a chunk with a lane of the rough road
    (clipped samples) takes the per-epoch branch for both lanes; each lane gets what its own run
    gives (to rounding: XLA fuses the epoch differently around the extra branch)."""
    from navjax import noisemap

    p = prm.paper()
    layout = noisemap.layout_for(p)
    noise, aid = noisemap.noise_from_params(p, layout), inputs.aiding("full", layout)
    clean, bumpy = case[1], rough[1]
    assert not bool(flt.any_imu_flag(clean.epochs, noise)) and bool(flt.any_imu_flag(bumpy.epochs, noise))
    n = min(clean.epochs.dt.shape[0], bumpy.epochs.dt.shape[0])
    cut = lambda prep: (jax.tree_util.tree_map(lambda x: x[:n], prep.epochs), prep.start)  # noqa: E731
    rest = (noise, aid, runner.outage_array(()), runner.gate_thresholds())
    kw = dict(checkpoint=False, likelihood_terms=False, vectorized=True)
    own = jax.jit(lambda e, s: flt.run(e, s, *rest, **kw).epochs)
    lanes = jax.jit(jax.vmap(lambda e, s, f: flt.run(e, s, *rest, **kw, imu_faults=f).epochs, in_axes=(0, 0, None)))
    for pair in ((clean, clean), (clean, bumpy)):
        e, s = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[cut(q) for q in pair])
        got = lanes(e, s, jnp.any(jax.vmap(flt.any_imu_flag, in_axes=(0, None))(e, noise)))
        for i, q in enumerate(pair):
            want = own(*cut(q))
            for name in ("lla", "v_n", "sigma", "nis", "imu_flagged"):
                a, b = np.asarray(getattr(got, name))[i], np.asarray(getattr(want, name))
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=f"{name}, lane {i}")
