"""The jit-compiled lax.scan filter against the independent per-sample NumPy reference.

navjax/bench/numpy_reference.py re-implements navjax.filter.run from the equations, sample by
sample in plain NumPy.  On a 3-minute simulated campus drive (60 s standstill, then 2 minutes of
driving with a 30 s GNSS outage; white IMU noise and constant biases, GNSS position and
velocity every second with a varying DOP and a fix age, odometer and barometer every second,
one GNSS and one odometer outlier for the chi-square gate)
both must give the same trajectory to 1e-6 m and 1e-8 m/s, and the same log-likelihood to 1e-6
relative, for the ``full`` and the ``gnss_ins`` configuration.  A perturbed noise parameter must
move the reference far beyond those tolerances (so the comparison can fail).

The optional state blocks (navjax/states.py: IMU scale factors, a Gauss-Markov GNSS position
error, and both) are checked the same way, at the same tolerances, on the same drive, with
nonzero priors (3000 ppm scale factors; 1 m, 30 s Gauss-Markov error) that switch them on
through ``navjax.noisemap.layout_for``; a perturbed parameter of each block must again move the
reference far beyond the tolerances.
"""

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import earth, params, runner
from navjax import inputs, noisemap
from navjax import states as S
from navjax.io import Drive, DriveFolder, Truth
from navjax.rotations import dcm_from_quat
from navjax.sim import barometer, profiles, trajectory

from navjax.bench import numpy_reference as ref

DURATION_S = 180.5  # not a whole number of epochs: the last one is padded with dt = 0 samples
RATE_HZ = 50.0
STRIDE = 50  # GNSS, odometer, barometer at 1 Hz
LEVER = [0.3, -0.2, -1.0]
OUTAGE = (125.0, 155.0)
FIX_AGE = 0.004  # s between the fix and the IMU sample it is aligned to
GNSS_OUTLIER = 99  # fix index (t = 100 s)
ODO_OUTLIER = 89  # odometer reading (t = 90 s)
GNSS_VEL_OUTLIER = 109  # GNSS velocity (t = 110 s)

POS_TOL_M = 1e-6
VEL_TOL = 1e-8
LL_RTOL = 1e-6
LL_EPOCH_TOL = 1e-6  # nats, the largest difference of one epoch's log-likelihood

# the optional state blocks, switched on by their priors (datasheet units)
SCALE_PPM = 3000.0
GM_SIGMA_M, GM_TAU_S = 1.0, 30.0
LAYOUTS = {"imu_scale": S.Layout(imu_scale=True), "gnss_gm": S.Layout(gnss_gm=True), "both": S.Layout(True, True)}


def _layout_params(layout):
    """The paper parameters with the priors that switch ``layout``'s blocks on."""
    sections = {}
    if layout.imu_scale:
        sections["imu"] = {"accel_scale_factor_ppm": SCALE_PPM, "gyro_scale_factor_ppm": SCALE_PPM}
    if layout.gnss_gm:
        sections["gnss"] = {"pos_corr_sigma_m": GM_SIGMA_M, "pos_corr_tau_s": GM_TAU_S, "pos_jump_sigma_m": 2.0, "pos_jump_prob": 0.05}
    return params.from_datasheet(sections)


def _drive(seed=7):
    """A campus drive as a navjax.io.DriveFolder, built in memory."""
    rng = np.random.default_rng(seed)
    tr = jax.tree_util.tree_map(np.asarray, trajectory.ideal_imu(profiles.get("campus"), duration_s=DURATION_S,
                                                                  imu_rate_hz=RATE_HZ))
    n, dt = len(tr.t), 1.0 / RATE_HZ
    p = params.paper()
    arw, vrw = float(p["imu__gyro_arw_deg_per_sqrt_h"]), float(p["imu__accel_vrw_m_per_s_per_sqrt_h"])
    b_g = np.deg2rad([0.05, -0.03, 0.04])  # rad/s
    b_a = np.array([0.02, -0.015, 0.03])  # m/s^2
    dtheta = tr.dtheta + b_g * dt + arw * np.sqrt(dt) * rng.standard_normal((n, 3))
    dvel = tr.dvel + b_a * dt + vrw * np.sqrt(dt) * rng.standard_normal((n, 3))

    idx = np.arange(STRIDE - 1, n, STRIDE)
    m = len(idx)
    lla, v_n = tr.lla[idx], tr.v_n[idx]
    C_nb = np.asarray(jax.vmap(dcm_from_quat)(tr.q_nb[idx]))
    l_b = np.asarray(LEVER)
    lever_n = C_nb @ l_b
    w_en = np.asarray(jax.vmap(earth.omega_en_n)(lla, v_n))
    w_eb = tr.w_nb_b[idx] + np.einsum("kji,kj->ki", C_nb, w_en)
    v_ant = v_n + np.einsum("kij,kj->ki", C_nb, np.cross(w_eb, l_b))
    dop = 1.0 + 0.3 * np.sin(np.arange(m) / 17.0)
    sig_pos = dop[:, None] * np.array([1.5, 1.5, 3.0])
    sig_vel = dop[:, None] * np.full(3, 0.1)
    r_fix = lever_n - v_ant * FIX_AGE + sig_pos * rng.standard_normal((m, 3))  # NED offset from the IMU
    r_fix[GNSS_OUTLIER] += [40.0, -30.0, 0.0]  # a multipath jump for the chi-square gate
    gnss_lla = lla + np.asarray(earth.ned_to_dlla(r_fix, lla))
    gnss_vel = v_ant + sig_vel * rng.standard_normal((m, 3))
    gnss_vel[GNSS_VEL_OUTLIER] += [2.0, -1.5, 0.0]  # a Doppler multipath outlier
    speed = np.maximum(tr.speed[idx] + 0.1 * rng.standard_normal(m), 0.0)
    speed = np.where(tr.speed[idx] > 0, speed, 0.0)
    speed[ODO_OUTLIER] += 3.0  # a wheel slip
    h0 = float(tr.lla0[2])
    t_ref = 293.15
    t_sea = barometer.sea_level_temperature(t_ref, h0)
    pressure = barometer.pressure_from_height(lla[:, 2] + 0.5 * rng.standard_normal(m), 101325.0, t_sea)

    def put(values, fill=0.0):
        out = np.full((n,) + np.shape(values)[1:], fill, dtype=np.float64)
        out[idx] = values
        return out

    mask = np.zeros(n, bool)
    mask[idx] = True
    drive = Drive(
        t=tr.t, dtheta=dtheta, dvel=dvel,
        gnss_mask=mask, gnss_dt=put(np.full(m, FIX_AGE)), gnss_lla=put(gnss_lla), gnss_pos_sigma=put(sig_pos),
        gnss_vel_mask=mask.copy(), gnss_vel=put(gnss_vel), gnss_vel_sigma=put(sig_vel),
        odo_mask=mask.copy(), odo_dt=np.zeros(n), odo_speed=put(speed),
        baro_mask=mask.copy(), baro_dt=np.zeros(n), baro_pressure=put(pressure), baro_temperature=put(np.full(m, t_ref)),
    )
    truth = Truth(t=tr.t, lla=tr.lla, v_n=tr.v_n, rpy=tr.rpy)
    config = {"alignment": {"static_s": 60.0}, "gnss": {"lever_arm_m": LEVER}}
    return DriveFolder(path="mem", drive=drive, truth=truth, config=config, counts={})


@pytest.fixture(scope="module")
def prep():
    return runner.prepare(_drive())


def _reference(prep, p, config, noise=None):
    """The reference with the inputs navjax.runner.run builds (the layout of ``p``)."""
    layout = noisemap.layout_for(p)
    noise = noisemap.noise_from_params(p, layout) if noise is None else noise
    return ref.run(prep.epochs, prep.start, noise, inputs.aiding(config, layout), runner.outage_array([OUTAGE]),
                   runner.gate_thresholds())


def _pos_diff_m(lla_a, lla_b):
    """Largest horizontal/vertical difference [m] of two geodetic trajectories."""
    d = np.asarray(earth.dlla_to_ned(np.asarray(lla_a) - np.asarray(lla_b), np.asarray(lla_b)))
    return float(np.max(np.abs(d)))


def _compare(prep, config, p=None):
    p = params.paper() if p is None else p
    jx = runner.run(prep, p, config, outages=[OUTAGE], likelihood_terms=True)
    t0 = time.perf_counter()
    rf = _reference(prep, p, config)
    elapsed = time.perf_counter() - t0
    e = jax.tree_util.tree_map(np.asarray, jx.epochs)
    return jx, e, rf, elapsed


@pytest.fixture(scope="module")
def full(prep):
    return _compare(prep, "full")


def test_drive_exercises_every_branch(prep, full):
    """The scenario has what the comparison is meant to cover: all four sensors, the outage,
    padding samples, DOP scales, a fix age and gated outliers."""
    _, e, rf, _ = full
    ep = jax.tree_util.tree_map(np.asarray, prep.epochs)
    assert (ep.dt == 0).any() and (ep.baro_idx >= 0).any() and (ep.gnss_age > 0).any()
    assert np.ptp(ep.gnss_scale[ep.gnss_idx >= 0]) > 0.2
    in_out = (ep.gnss_t >= OUTAGE[0]) & (ep.gnss_t < OUTAGE[1])
    assert in_out.sum() == 30 and not e.used[in_out, 0].any() and not e.gated[in_out, 0].any()
    assert e.used[~in_out & (ep.gnss_idx >= 0), 0].sum() >= 85
    assert e.used[:, 2].sum() > 100 and e.used[:, 3].sum() > 100
    t_gated = e.t[e.gated.any(axis=1)]
    assert 100.0 in t_gated and 90.0 in t_gated  # the outliers were rejected by the gate
    assert e.gated[e.t == 110.0, 1].all()
    np.testing.assert_array_equal(rf.used, e.used)
    np.testing.assert_array_equal(rf.gated, e.gated)
    assert not e.fault.any() and not rf.fault.any()


def _assert_agree(jx, e, rf, elapsed, label):
    """The JAX filter and the reference agree to the module's tolerances."""
    pos = _pos_diff_m(e.lla, rf.lla)
    pos_prior = _pos_diff_m(e.lla_prior, rf.lla_prior)
    vel = float(np.max(np.abs(e.v_n - rf.v_n)))
    ll_rel = abs(float(jx.loglik) - rf.loglik_total) / abs(rf.loglik_total)
    ll_epoch = float(np.max(np.abs(e.loglik - rf.loglik)))
    sig_rel = float(np.max(np.abs(e.sigma - rf.sigma) / np.maximum(rf.sigma, 1e-300)))
    print(f"\n[{label}] max |dpos| {pos:.3e} m (prior {pos_prior:.3e}), max |dv| {vel:.3e} m/s, "
          f"loglik {float(jx.loglik):.6f} vs {rf.loglik_total:.6f} (rel {ll_rel:.3e}, per-epoch {ll_epoch:.3e}), "
          f"sigma rel {sig_rel:.3e}, reference {elapsed:.2f} s")
    assert pos < POS_TOL_M and pos_prior < POS_TOL_M
    assert vel < VEL_TOL
    assert ll_rel < LL_RTOL and ll_epoch < LL_EPOCH_TOL
    assert int(jx.n_rows) == rf.n_rows
    assert sig_rel < 1e-6
    assert np.max(np.abs(e.sensor_est - rf.sensor_est)) < 1e-8


@pytest.mark.parametrize("config", ["full", "gnss_ins"])
def test_jax_filter_matches_numpy_reference(prep, full, config):
    jx, e, rf, elapsed = full if config == "full" else _compare(prep, config)
    assert e.sigma.shape[1] == rf.sigma.shape[1] == S.N and e.sensor_est.shape[1] == rf.sensor_est.shape[1] == 11
    _assert_agree(jx, e, rf, elapsed, config)


@pytest.fixture(scope="module")
def layout_runs(prep):
    """``get(name, config)``: the JAX filter and the reference with LAYOUTS[name] switched on."""
    cache = {}

    def get(name, config="full"):
        if (name, config) not in cache:
            cache[(name, config)] = _compare(prep, config, _layout_params(LAYOUTS[name]))
        return cache[(name, config)]

    return get


def test_layout_of_the_reference():
    """The reference derives the layout from the arrays' size as navjax does, follows an explicit
    one, and refuses inputs built for different layouts."""
    for layout in list(LAYOUTS.values()) + [S.BASE]:
        assert noisemap.layout_for(_layout_params(layout)) == layout
        assert tuple(ref.layout_of_size(layout.n)) == tuple(S.layout_of_size(layout.n))[:2]
        lay_ref = ref.Layout(layout.imu_scale, layout.gnss_gm)
        assert lay_ref.n == layout.n and lay_ref.n_core == layout.n_core
    with pytest.raises(ValueError):
        ref.layout_of_size(21)
    p = _layout_params(LAYOUTS["both"])
    args = (None, None, noisemap.noise_from_params(p, LAYOUTS["both"]), inputs.aiding("full"), [], runner.gate_thresholds())
    with pytest.raises(ValueError, match="states"):  # 29-state noise, 20-state aiding flags
        ref.run(*args)
    aid = inputs.aiding("full", LAYOUTS["both"])
    with pytest.raises(ValueError, match="layout"):
        ref.run(args[0], args[1], args[2], aid, args[4], args[5], layout=LAYOUTS["gnss_gm"])


@pytest.mark.parametrize("name, config", [("imu_scale", "full"), ("gnss_gm", "full"), ("both", "full"),
                                          ("both", "gnss_ins")])
def test_layout_matches_numpy_reference(layout_runs, name, config):
    """With the optional blocks on, the JAX filter and the reference agree as the 20-state ones
    do; the blocks are there, estimated (their sigma below the prior) and in the outputs."""
    layout = LAYOUTS[name]
    jx, e, rf, elapsed = layout_runs(name, config)
    n_extra = 6 * layout.imu_scale + 3 * layout.gnss_gm
    assert e.sigma.shape[1] == rf.sigma.shape[1] == layout.n
    assert e.sensor_est.shape[1] == rf.sensor_est.shape[1] == 11 + n_extra
    prior = np.sqrt(np.asarray(noisemap.noise_from_params(_layout_params(layout), layout).P0_diag[S.N:]))
    assert np.all(prior > 0) and np.all(rf.sigma[-1, S.N:] < prior)
    assert np.all(np.abs(rf.sensor_est[-1, 11:]) > 0)
    np.testing.assert_array_equal(rf.used, e.used)
    np.testing.assert_array_equal(rf.gated, e.gated)
    assert not e.fault.any() and not rf.fault.any()
    _assert_agree(jx, e, rf, elapsed, f"{name}, {config}")


@pytest.mark.parametrize("name", ["imu_scale", "gnss_gm"])
def test_perturbed_layout_is_detected(prep, layout_runs, name):
    """A wrong parameter of the block in the reference (the scale-factor prior sigmas doubled,
    the Gauss-Markov sigma, its prior and driving noise, 10 % larger) moves it far beyond the
    tolerances."""
    layout = LAYOUTS[name]
    jx, e, _, _ = layout_runs(name)
    p = _layout_params(layout)
    if layout.imu_scale:
        p = p.replace(imu__accel_scale_factor_ppm=2.0 * p["imu__accel_scale_factor_ppm"],
                      imu__gyro_scale_factor_ppm=2.0 * p["imu__gyro_scale_factor_ppm"])
    else:
        p = p.replace(gnss__pos_corr_sigma_m=1.1 * p["gnss__pos_corr_sigma_m"])
    bad = _reference(prep, p, "full")
    assert _pos_diff_m(e.lla, bad.lla) > 1e3 * POS_TOL_M
    assert float(np.max(np.abs(e.v_n - bad.v_n))) > 1e3 * VEL_TOL
    # per epoch: the total also holds the gated outliers' large terms, which the block barely moves
    assert float(np.max(np.abs(e.loglik - bad.loglik))) > 1e3 * LL_EPOCH_TOL


def test_timing_helper_follows_the_layout(prep, layout_runs):
    """time_numpy_reference builds its inputs as navjax.runner.run does, for the parameters'
    layout: the same numbers as the compared reference run."""
    _, _, rf, _ = layout_runs("both")
    timed = ref.time_numpy_reference(prep, _layout_params(LAYOUTS["both"]), "full", outages=[OUTAGE])
    res = timed["result"]
    assert res.sigma.shape[1] == LAYOUTS["both"].n and timed["seconds"] > 0
    assert res.loglik_total == rf.loglik_total
    np.testing.assert_array_equal(res.lla, rf.lla)


def test_perturbed_noise_is_detected(prep, full):
    """A 10 % larger horizontal GNSS sigma in the reference moves it far beyond the tolerances."""
    jx, e, _, _ = full
    noise = noisemap.noise_from_params(params.paper())
    bad = _reference(prep, params.paper(), "full", noise._replace(gnss_pos_h=noise.gnss_pos_h * 1.1))
    assert _pos_diff_m(e.lla, bad.lla) > 1e3 * POS_TOL_M
    assert float(np.max(np.abs(e.v_n - bad.v_n))) > 1e3 * VEL_TOL
    assert abs(float(jx.loglik) - bad.loglik_total) / abs(bad.loglik_total) > 1e3 * LL_RTOL
    assert float(np.max(np.abs(e.loglik - bad.loglik))) > 1e3 * LL_EPOCH_TOL


def test_gradient_of_gravity_matches_finite_difference():
    """The analytic Somigliana gradient of the reference against central differences."""
    for lat, h in ((0.3, 60.0), (-1.1, 2500.0), (0.0, 0.0)):
        dlat, dh = ref._gamma_gradient(lat, h)
        e_lat, e_h = 1e-6, 1e-2
        fd_lat = (ref._gamma(lat + e_lat, h) - ref._gamma(lat - e_lat, h)) / (2 * e_lat)
        fd_h = (ref._gamma(lat, h + e_h) - ref._gamma(lat, h - e_h)) / (2 * e_h)
        assert abs(dlat - fd_lat) < 1e-7 * max(1.0, abs(fd_lat))
        assert abs(dh - fd_h) < 1e-9


def test_velocity_outlier_mixture_matches_numpy_reference(prep, full, same_to_rounding):
    """With the GNSS velocity's outlier hypothesis on (no states added), the filter's answer is
    the same as without it and its likelihood scores each velocity by the mixture, as the
    reference does; the outlier at 110 s costs far less than under the Gaussian alone."""
    p = params.paper().replace(gnss__vel_outlier_sigma_m_per_s=jnp.asarray(2.0),
                               gnss__vel_outlier_prob=jnp.asarray(0.05))
    assert noisemap.layout_for(p) == S.Layout(gnss_vel_outliers=True)
    jx, e, rf, elapsed = _compare(prep, "full", p)
    _assert_agree(jx, e, rf, elapsed, "velocity outliers, full")
    _, e0, _, _ = full
    same_to_rounding(e.lla, e0.lla)  # the likelihood only: the same trajectory (to rounding: two programs)
    k = int(np.flatnonzero(e.t == 110.0)[0])
    assert e.gated[k, 1] and e.jump_resp[k, 1] > 0.99  # the outlier hypothesis carries it
    assert e.loglik[k] > e0.loglik[k] + 20.0
    clean = e.used[:, 1]
    assert np.median(e.jump_resp[clean, 1]) < 0.05


def test_noise_extensions_match_numpy_reference(prep, full):
    """With the odometer rows' dynamic noise on (navjax.measurements.odometer_dynamics_cov: a
    lever-arm sigma, side slip, the speed's acceleration term) and a vertical GNSS velocity
    sigma of its own (no states for either), the filter and the reference agree to the same
    tolerances; the noise moves the answer far beyond them, and the odometer's grows in the
    campus drive's turns and speed changes, not on the straights."""
    p = params.paper().replace(odometer__lever_sigma_m=jnp.asarray(0.8), odometer__slip_sigma_s=jnp.asarray(0.05),
                               odometer__speed_accel_sigma_s=jnp.asarray(0.3), gnss__vel_sigma_v_m_per_s=jnp.asarray(0.3))
    assert noisemap.layout_for(p) == S.BASE  # the likelihood and the gain only: no states
    jx, e, rf, elapsed = _compare(prep, "full", p)
    _assert_agree(jx, e, rf, elapsed, "odometer dynamics and vertical velocity sigma, full")
    _, e0, _, _ = full
    vel = e.used[:, 1] & e0.used[:, 1]  # the vertical velocity row's S grows by about 0.3^2 - 0.1^2
    assert np.median(e.S_used[vel, 5, 5] - e0.S_used[vel, 5, 5]) > 0.5 * (0.3**2 - 0.1**2)
    assert np.max(np.abs(e.lla[:, 2] - e0.lla[:, 2])) + np.max(np.abs(e.v_n - e0.v_n)) > 1e3 * VEL_TOL
    s_odo = np.sqrt(e.S_used[:, 7, 7])  # the lateral row's innovation sigma, where applied
    s0 = np.sqrt(e0.S_used[:, 7, 7])
    applied = e.used[:, 2] & e0.used[:, 2]
    grown = s_odo[applied] - s0[applied]
    assert np.min(grown) > -1e-3  # never tighter (the filter's P moves a little)
    assert np.max(grown) > 0.05 and np.median(grown) < 0.5 * np.max(grown)


def test_odometer_lever_matches_numpy_reference(prep, layout_runs):
    """With the odometer point's lever arm (``odometer.lever_*_m``: the rows gain ``w x l`` and
    the gyro bias and scale-factor columns) on the IMU-scale layout, the filter and the reference
    agree to the same tolerances, and the lever moves the answer far beyond them."""
    p = _layout_params(LAYOUTS["imu_scale"]).replace(
        odometer__lever_x_m=jnp.asarray(-1.2), odometer__lever_y_m=jnp.asarray(0.3), odometer__lever_z_m=jnp.asarray(0.5))
    jx, e, rf, elapsed = _compare(prep, "full", p)
    _assert_agree(jx, e, rf, elapsed, "odometer lever arm, imu_scale, full")
    _, e0, _, _ = layout_runs("imu_scale", "full")
    assert _pos_diff_m(e.lla, e0.lla) > 1e3 * POS_TOL_M


def test_gnss_lever_correction_matches_numpy_reference(prep, layout_runs):
    """With a correction to the antenna's lever arm (``gnss.lever_corr_*_m``, added to the drive's
    lever arm in the GNSS position and velocity rows and, on the IMU-scale layout, the velocity
    rows' gyro scale columns), the filter and the reference agree to the same tolerances, and the
    correction moves the answer far beyond them."""
    p = _layout_params(LAYOUTS["imu_scale"]).replace(
        gnss__lever_corr_x_m=jnp.asarray(0.7), gnss__lever_corr_y_m=jnp.asarray(-0.4), gnss__lever_corr_z_m=jnp.asarray(-0.9))
    jx, e, rf, elapsed = _compare(prep, "full", p)
    _assert_agree(jx, e, rf, elapsed, "GNSS lever correction, imu_scale, full")
    _, e0, _, _ = layout_runs("imu_scale", "full")
    assert _pos_diff_m(e.lla, e0.lla) > 1e3 * POS_TOL_M


def test_imu_faults_match_numpy_reference(prep, full):
    """Saturated and flagged IMU samples (navjax/filter.py "IMU faults"): the accelerometer z at
    the paper's 2 g and the gyro y at 250 deg/s in single samples over one epoch (both segments), a
    0.4-s run on the accelerometer x across an epoch boundary (held after IMU_HOLD_S), a clip run
    flagged by the start-up and a replaced spike elsewhere: the reference's increments and Qd
    term agree with the filter's to the same tolerances, and move the trajectory far beyond them."""
    ep = jax.tree_util.tree_map(np.array, prep.epochs)
    p = params.paper()
    ar, gr = float(p.values["imu__accel_range_g"]), float(p.values["imu__gyro_range_deg_per_s"])
    b = int(np.argmin(np.abs(ep.t_end - 100.5)))  # a moving epoch before the outage
    dt = ep.dt[b]
    ep.dvel[b, 5:45:4, 2] = -ar * dt[5:45:4]  # 1 g beyond the truth, on both sides of the odometer's sample
    ep.dtheta[b, 10:40:10, 1] = gr * dt[10:40:10]
    ep.dvel[b + 9, 40:, 0] = ar * ep.dt[b + 9, 40:]  # 0.2 s at the end of one epoch, 0.2 s into the next
    ep.dvel[b + 10, :10, 0] = ar * ep.dt[b + 10, :10]
    ep.imu_flag[b + 3, 20:26, 5] = inputs.IMU_FLAG_CLIP
    ep.imu_flag[b + 6, 30, 3] = inputs.IMU_FLAG_SPIKE
    bad = prep._replace(epochs=jax.tree_util.tree_map(jax.numpy.asarray, ep))
    jx, e, rf, elapsed = _compare(bad, "full")
    assert e.imu_flagged.sum(axis=0).tolist() == [3, 10 + 6 + 20, 0, 1]
    _assert_agree(jx, e, rf, elapsed, "imu faults")
    assert _pos_diff_m(e.lla, full[1].lla) > 1e3 * POS_TOL_M
    # the same inputs without the flags' Qd (the reference with unknown ranges and no flags)
    noise = noisemap.noise_from_params(p)._replace(gyro_range=np.inf, accel_range=np.inf)
    plain = ref.run(bad.epochs._replace(imu_flag=None), bad.start, noise, inputs.aiding("full"),
                    runner.outage_array([OUTAGE]), runner.gate_thresholds())
    assert float(np.max(np.abs(e.sigma[:, 3:9] - plain.sigma[:, 3:9]) / plain.sigma[:, 3:9])) > 0.1
