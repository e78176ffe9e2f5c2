"""Sensor error models: IMU, GNSS, odometer, barometer.  Pure functions, explicit PRNG keys.

Every parameter comes from a :class:`navjax.params.Params` (SI, keys ``section__key``); every
function takes its ``key`` explicitly (never a default).  Random constants (turn-on biases,
scale factors, odometer and barometer errors) are drawn once per drive by
:func:`draw_constants` and passed in, so that they can be recorded.

IMU, per sample of ``dt`` (order of application)::

    x = (1 + k) * ideal + b * dt + N sqrt(dt) w        k ~ N(0, sf^2), b = b0 + random walk
    x = quantize(x, lsb * dt)                          error feedback, see :func:`quantize`
    x = clip(x, -range * dt, +range * dt)              saturation

GNSS: antenna position ``lla(r + C_nb l)`` and velocity ``v_n + C_nb (omega_eb^b x l)`` plus
white noise ``sigma * DOP`` per NED axis (and optional Gauss-Markov position error).
Odometer (seed eq. 1-2): whole pulses of ``pulse_factor / pulses_per_count`` metres over each
interval from the distance ``D / (1 + K_xo)``.  Barometer (seed eq. 8-9): pressure of the
height ``h0 + (h - h0) / (1 + K_zb) + drift`` in the standard atmosphere, plus pressure noise.
``K_xo`` and ``K_zb`` are random constants plus an optional random walk (its density in params,
0 in ``paper``).  The odometer misalignment ``dpsi, dtheta`` is a random constant: it is the
physical mounting of the IMU on the vehicle (:func:`navjax.sim.trajectory.mount`), so
``odometer__misalignment_rw_deg_per_sqrt_h`` is a filter-side parameter the simulator ignores.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from navjax import earth
from navjax import params as _params
from navjax import rotations as rot
from navjax import barometer as baro
from navjax.sim.trajectory import mount, odometer_mounting, slip


class TrueConstants(NamedTuple):
    """The random constants of one drive (SI)."""

    gyro_bias: jnp.ndarray  # (3,) rad/s, turn-on bias
    accel_bias: jnp.ndarray  # (3,) m/s^2
    gyro_scale_factor: jnp.ndarray  # (3,) dimensionless
    accel_scale_factor: jnp.ndarray  # (3,)
    K_xo: jnp.ndarray  # () odometer scale-factor error, seed eq. 2: v_true = (1 + K_xo) v_odo
    dpsi: jnp.ndarray  # () rad, odometer-to-body yaw misalignment, C_bo of seed eq. 4
    dtheta: jnp.ndarray  # () rad, odometer-to-body pitch misalignment
    K_zb: jnp.ndarray  # () barometer scale-factor error, seed eq. 9: dh_true = (1 + K_zb) dh_baro


class ImuData(NamedTuple):
    t: jnp.ndarray  # (N,)
    dtheta: jnp.ndarray  # (N, 3) rad
    dvel: jnp.ndarray  # (N, 3) m/s
    bias_g: jnp.ndarray  # (N, 3) rad/s, the true total gyro bias (turn-on + random walk)
    bias_a: jnp.ndarray  # (N, 3) m/s^2


class GnssData(NamedTuple):
    t: jnp.ndarray  # (K,)
    lla: jnp.ndarray  # (K, 3) rad, rad, m (antenna)
    sigma_pos: jnp.ndarray  # (K, 3) sigma N, E, D [m] used (sigma * DOP)
    vel: jnp.ndarray  # (K, 3) m/s NED
    sigma_vel: jnp.ndarray  # (K, 3) m/s


class OdoData(NamedTuple):
    t: jnp.ndarray  # (K,)
    speed: jnp.ndarray  # (K,) m/s, N * pulse / dt plus noise (0 at standstill)
    pulses: jnp.ndarray  # (K,) whole pulses counted in (t[k-1], t[k]]
    K_xo: jnp.ndarray  # (K,) the true scale-factor error over each interval


class BaroData(NamedTuple):
    t: jnp.ndarray  # (K,)
    pressure: jnp.ndarray  # (K,) Pa
    temperature: jnp.ndarray  # (K,) K
    p_ref: jnp.ndarray  # () Pa, noise-free pressure at the start height (seed eq. 8's P0)
    t_ref: jnp.ndarray  # () K, temperature at the start height (seed eq. 8's T0)
    K_zb: jnp.ndarray  # (K,) the true scale-factor error at each epoch


def _normal(key, shape):
    """Standard normals of ``shape``, drawn flat (a 1-D draw compiles much faster under vmap)."""
    size = 1
    for d in shape:
        size *= d
    return jax.random.normal(key, (size,)).reshape(shape)


def draw_constants(key, p) -> TrueConstants:
    """Draw the per-drive random constants from their 1-sigma values in ``p``."""
    w = _normal(key, (16,))
    return TrueConstants(
        gyro_bias=p["imu__gyro_bias_deg_per_h"] * w[0:3],
        accel_bias=p["imu__accel_bias_mg"] * w[3:6],
        gyro_scale_factor=p["imu__gyro_scale_factor_ppm"] * w[6:9],
        accel_scale_factor=p["imu__accel_scale_factor_ppm"] * w[9:12],
        K_xo=p["odometer__scale_factor_error"] * w[12],
        dpsi=p["odometer__yaw_misalignment_deg"] * w[13],
        dtheta=p["odometer__pitch_misalignment_deg"] * w[14],
        K_zb=p["barometer__scale_factor_error"] * w[15],
    )


def gauss_markov(key, n: int, dt: float, sigma, tau, dim: int = 1):
    """A stationary first-order Gauss-Markov sequence (n, dim), exact discretisation.

    ``x_k = phi x_{k-1} + sigma sqrt(1 - phi^2) w_k`` with ``phi = exp(-dt/tau)``, ``x_{-1} ~ N(0, sigma^2)``
    (docs/facts.md: the driving PSD is ``2 sigma^2 / tau``).
    """
    w = _normal(key, (n + 1, dim))
    return _gauss_markov(w, dt, sigma, tau)


def _gauss_markov(w, dt, sigma, tau, scale=None):
    """:func:`gauss_markov` from standard normals ``w`` (n + 1, dim); the last row draws x_{-1}.

    ``scale`` (n,): a per-step factor of the driving noise (and of the start's sigma), so the
    process's level follows a slowly varying DOP factor: ``x_k = phi x_{k-1} + sigma s_k sqrt(1 -
    phi^2) w_k`` (the filter's model of the GNSS error, navjax.filter)."""
    phi = jnp.exp(-dt / tau)
    e = sigma * jnp.sqrt(1.0 - phi**2) * w[:-1]
    x0 = sigma * w[-1]
    if scale is not None:
        e = e * scale[:, None]
        x0 = x0 * scale[0]

    def step(x, e_k):
        x = phi * x + e_k
        return x, x

    return jax.lax.scan(step, x0, e)[1]


# The car's slip (navjax.sim.trajectory.slip): a Gauss-Markov velocity of this correlation time,
# short against the 1-s odometer epochs, so that the filter's white NHC rows describe it; its
# sigma grows with the speed up to SLIP_FULL_SPEED_M_S (a standing car does not slip)
SLIP_TAU_S = 0.2
SLIP_FULL_SPEED_M_S = 1.0
# the slip's key is jax.random.fold_in(key, SLIP_STREAM) of a drive's (or a Monte Carlo window's)
# key: a sixth stream beside the five of jax.random.split(key, 5), which stay as they were
SLIP_STREAM = 5


def slip_velocity(key, speed, p, dt: float):
    """The lateral and vertical velocity of the odometer point in the vehicle frame (N + 1, 2)
    [m/s], row 0 at t0 and then at each of the N samples (``speed`` (N,), the vehicle's):
    first-order Gauss-Markov of sigma ``odometer.nhc_sigma_m_per_s`` and ``SLIP_TAU_S``, times
    ``min(1, |speed| / SLIP_FULL_SPEED_M_S)``.  Sigma 0: zeros (the seed's slip-free car)."""
    n = speed.shape[0]
    u = gauss_markov(key, n + 1, dt, p["odometer__nhc_sigma_m_per_s"], SLIP_TAU_S, dim=2)
    s = jnp.concatenate([speed[:1], speed])
    return u * jnp.minimum(1.0, jnp.abs(s) / SLIP_FULL_SPEED_M_S)[:, None]


def true_motion(vehicle, p, c: TrueConstants, key, dt: float):
    """The slip-free ``vehicle`` trajectory as the car really moves and its IMU sees it: the IMU
    mounted with the drive's misalignment ``c`` (navjax.sim.trajectory.mount), the odometer point
    slipping by :func:`slip_velocity` drawn from ``fold_in(key, SLIP_STREAM)``.  What navjax.sim
    and navjax.mc's windows both simulate."""
    C_bo = odometer_mounting(c.dpsi, c.dtheta)
    u = slip_velocity(jax.random.fold_in(key, SLIP_STREAM), vehicle.speed, p, dt)
    return slip(mount(vehicle, C_bo), C_bo, u)


def random_walk(key, n: int, dt: float, density, dim: int = 1):
    """A random walk (n, dim) starting at 0 before the first sample: ``x_k = x_{k-1} + density sqrt(dt) w_k``."""
    return _random_walk(_normal(key, (n, dim)), dt, density)


def _random_walk(w, dt, density):
    return jnp.cumsum(density * jnp.sqrt(dt) * w, axis=0)


def quantize(x, step):
    """Quantize increments ``x`` (N, ...) to multiples of ``step`` with error feedback.

    Each output is ``round((x_k + r_{k-1}) / step) * step`` and the residual ``r_k`` is carried to
    the next sample, so the sum of the outputs never differs from the sum of the inputs by more
    than ``step / 2`` (quantization does not bias the integral).  Written as the difference of the
    quantized running sum, which is the same thing.  ``step <= 0`` turns quantization off.
    """
    on = step > 0
    safe = jnp.where(on, step, 1.0)
    n = jnp.round(jnp.cumsum(x, axis=0) / safe)
    q = jnp.diff(n, axis=0, prepend=jnp.zeros_like(n[:1])) * safe
    return jnp.where(on, q, x)


def imu_measurements(key, t, dtheta, dvel, p, c: TrueConstants, dt: float) -> ImuData:
    """Noisy IMU increments from the ideal ones (module docstring for the order of errors).

    Args:
        key: PRNG key.
        t, dtheta, dvel: sample times and ideal increments (N, 3) in the IMU body frame.
        p: sensor parameters (SI).
        c: the drive's random constants.
        dt: the IMU sample interval [s].
    """
    return imu_from_normals(_normal(key, (dtheta.shape[0], 12)), t, dtheta, dvel, p, c, dt)


def imu_from_normals(w, t, dtheta, dvel, p, c: TrueConstants, dt: float) -> ImuData:
    """:func:`imu_measurements` from its standard normals ``w`` (N, 12): columns 0-2 drive the
    gyro bias walk, 3-5 the accelerometer's, 6-8 the ARW, 9-11 the VRW."""
    b_g = c.gyro_bias + _random_walk(w[:, 0:3], dt, p["imu__gyro_bias_rw_deg_per_h_per_sqrt_h"])
    b_a = c.accel_bias + _random_walk(w[:, 3:6], dt, p["imu__accel_bias_rw_mg_per_sqrt_h"])
    sq = jnp.sqrt(dt)
    gyro = ((1.0 + c.gyro_scale_factor) * dtheta + b_g * dt
            + p["imu__gyro_arw_deg_per_sqrt_h"] * sq * w[:, 6:9])
    accel = ((1.0 + c.accel_scale_factor) * dvel + b_a * dt
             + p["imu__accel_vrw_m_per_s_per_sqrt_h"] * sq * w[:, 9:12])
    gyro = quantize(gyro, p["imu__gyro_quantization_mdps"] * dt)
    accel = quantize(accel, p["imu__accel_quantization_mg"] * dt)
    gr, ar = p["imu__gyro_range_deg_per_s"] * dt, p["imu__accel_range_g"] * dt
    return ImuData(t, jnp.clip(gyro, -gr, gr), jnp.clip(accel, -ar, ar), b_g, b_a)


def epoch_index(n_imu: int, stride: int):
    """IMU sample index of each aiding epoch: every ``stride``-th sample, ending at ``t0 + k stride dt``."""
    return jnp.arange(1, n_imu // stride + 1) * stride - 1


def slow_dop(key, n: int, dt: float, mean=1.5, sigma_log=0.3, tau=300.0):
    """A slowly varying DOP factor (n,): ``mean * exp(GM)``, the log a Gauss-Markov sequence."""
    return mean * jnp.exp(gauss_markov(key, n, dt, sigma_log, tau, 1)[:, 0])


def gnss_measurements(key, traj, p, *, stride: int, dt: float, lever_arm, dop=None) -> GnssData:
    """GNSS antenna position and velocity at every ``stride``-th IMU sample.

    Args:
        key: PRNG key.
        traj: the true :class:`~navjax.sim.trajectory.Trajectory` of the IMU body frame.
        p: sensor parameters (SI).
        stride: IMU samples per GNSS epoch; dt: the GNSS interval [s].
        lever_arm: antenna position in the body frame (FRD) [m], (3,), as drive.toml writes it; the
            antenna is at ``lever_arm + gnss.lever_corr_{x,y,z}_m`` of ``p``.
        dop: per-epoch DOP factor (K,), or None for 1.
    """
    idx = epoch_index(traj.t.shape[0], stride)
    K = idx.shape[0]
    lla, v_n, w_nb = traj.lla[idx], traj.v_n[idx], traj.w_nb_b[idx]
    C_nb = jax.vmap(rot.dcm_from_quat)(traj.q_nb[idx])
    # the true antenna: the drive's lever arm plus the correction the drive.toml does not know
    l_b = jnp.asarray(lever_arm, dtype=jnp.float64) + _params.gnss_lever_correction(p)
    lla_ant = lla + earth.ned_to_dlla(C_nb @ l_b, lla)
    w_en = jax.vmap(earth.omega_en_n)(lla, v_n)
    w_eb = w_nb + jnp.einsum("kji,kj->ki", C_nb, w_en)
    v_ant = v_n + jnp.einsum("kij,kj->ki", C_nb, jnp.cross(w_eb, l_b))
    dop = jnp.ones(K) if dop is None else jnp.asarray(dop, dtype=jnp.float64)
    w = _normal(key, (K + 1, 9))
    sig_p = jnp.stack([p["gnss__pos_sigma_h_m"], p["gnss__pos_sigma_h_m"], p["gnss__pos_sigma_v_m"]])
    sigma_pos = dop[:, None] * sig_p
    s_v, s_vv = p["gnss__vel_sigma_m_per_s"], p["gnss__vel_sigma_v_m_per_s"]
    sigma_vel = dop[:, None] * jnp.stack([s_v, s_v, jnp.where(s_vv > 0, s_vv, s_v)])
    err = sigma_pos * w[:K, 0:3]
    # the time-correlated part follows the DOP factor too (the receiver's sigma says how good a
    # fix is, wandering multipath included): the same model as the filter's Gauss-Markov state
    err = err + _gauss_markov(w[:, 3:6], dt, p["gnss__pos_corr_sigma_m"], p["gnss__pos_corr_tau_s"], dop)
    lla_meas = lla_ant + earth.ned_to_dlla(err, lla_ant)
    vel = v_ant + sigma_vel * w[:K, 6:9]
    return GnssData(traj.t[idx], lla_meas, sigma_pos, vel, sigma_vel)


def odometer_measurements(key, traj, p, c: TrueConstants, *, stride: int, dt: float) -> OdoData:
    """OBD speed from whole pulses (seed eq. 1) with the scale-factor error of eq. 2.

    The odometer reads the distance along the vehicle axis ``D / (1 + K_xo)``; it counts
    ``N_k = floor(D_k / pulse) - floor(D_{k-1} / pulse)`` pulses of ``pulse = pulse_factor /
    pulses_per_count`` metres in each interval (the fraction is carried to the next one) and
    reports ``N_k pulse / dt`` plus white noise (sigma ``sqrt(speed_sigma^2 + (speed_accel_sigma
    a)^2)``, ``a`` the interval's mean acceleration), time-stamped at the middle of the interval (the
    time whose speed a mean speed is, to second order); at standstill (no pulse) it reports
    exactly 0; the speed is signed: negative while reversing (a distance that decreases,
    :meth:`navjax.sim.profiles.Route.reverse`), never negative while driving forward.
    """
    idx = epoch_index(traj.t.shape[0], stride)
    K = idx.shape[0]
    w = _normal(key, (K, 2))
    K_xo = c.K_xo + _random_walk(w[:, 0], dt, p["odometer__scale_factor_rw_per_sqrt_h"])
    pulse = p["odometer__pulse_factor"] / p["odometer__pulses_per_count"]
    dd = jnp.diff(jnp.concatenate([jnp.zeros(1), traj.dist[idx]])) / (1.0 + K_xo)
    d = jnp.concatenate([jnp.zeros(1), jnp.cumsum(dd)])
    counts = jnp.diff(jnp.floor(d / pulse))
    # the reading's noise grows with the along-track acceleration (odometer.speed_accel_sigma_s)
    accel = jnp.diff(jnp.concatenate([traj.speed[idx[:1]], traj.speed[idx]])) / dt
    s0, k_a = p["odometer__speed_sigma_m_per_s"], p["odometer__speed_accel_sigma_s"]
    sigma = jnp.where(k_a > 0, jnp.sqrt(s0**2 + (k_a * accel) ** 2), s0)
    speed = counts * pulse / dt + sigma * w[:, 1]
    speed = jnp.where(counts > 0, jnp.maximum(speed, 0.0), jnp.where(counts < 0, jnp.minimum(speed, 0.0), 0.0))
    # the mean speed of an interval is the speed at its middle (to second order): stamp it there
    return OdoData(traj.t[idx] - 0.5 * dt, speed, counts, K_xo)


def barometer_measurements(key, traj, p, c: TrueConstants, *, stride: int, dt: float) -> BaroData:
    """Pressure (seed eq. 8-9) at every ``stride``-th IMU sample.

    The atmosphere has the cabin temperature ``T_ref`` at the start height ``h0`` (so its
    sea-level temperature is ``T_ref + L h0``) and ``sea_level_pressure`` at h = 0.  The sensor
    reports the pressure of the height ``h0 + (h - h0) / (1 + K_zb) + drift`` (so the eq.-9
    corrected relative height ``(1 + K_zb) dh_baro`` is the true one) plus white pressure noise of
    ``height_sigma_m * |dP/dh|``; the temperature column is the constant cabin temperature.
    """
    idx = epoch_index(traj.t.shape[0], stride)
    K = idx.shape[0]
    w = _normal(key, (K + 1, 3))
    h0 = traj.lla0[2]
    K_zb = c.K_zb + _random_walk(w[:K, 0], dt, p["barometer__scale_factor_rw_per_sqrt_h"])
    t_ref = p["barometer__temperature_k"]
    t_sea = baro.sea_level_temperature(t_ref, h0)
    p_sea = p["barometer__sea_level_pressure_mbar"]
    drift = _gauss_markov(w[:, 1:2], dt, p["barometer__drift_sigma_m"], p["barometer__drift_tau_s"])[:, 0]
    h_b = h0 + (traj.lla[idx, 2] - h0) / (1.0 + K_zb) + drift
    P = baro.pressure_from_height(h_b, p_sea, t_sea)
    sigma_p = p["barometer__height_sigma_m"] * jnp.abs(baro.dp_dh(P, t_sea - baro.L * h_b))
    P = P + sigma_p * w[:K, 2]
    return BaroData(traj.t[idx], P, jnp.full((K,), t_ref), baro.pressure_from_height(h0, p_sea, t_sea),
                    jnp.asarray(t_ref), K_zb)
