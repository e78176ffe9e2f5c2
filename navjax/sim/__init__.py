"""The simulator: a drive from a trajectory profile and a sensor profile, pure JAX.

    drive = simulate(profiles.get("campus"), params.paper(), jax.random.PRNGKey(0), duration_s=600.0)
    batch = jax.vmap(lambda k: simulate(prof, p, k, duration_s=600.0))(jax.random.split(key, 4))
    arrays = to_folder_arrays(drive, profile="campus", seed=0)   # -> navjax.io.write_drive(path, **arrays)

Frames.  The profile moves the *vehicle* frame o (x along the velocity: the odometer axis).  The
car slips: its odometer point also moves sideways and vertically in o, a Gauss-Markov velocity of
sigma ``odometer.nhc_sigma_m_per_s`` (what the filter's non-holonomic rows assume;
:func:`trajectory.slip`, :func:`sensors.slip_velocity`; 0 gives the slip-free car).  The IMU
body frame b is mounted with the drive's random misalignment
``C_bo = Ry(dtheta) Rz(dpsi)`` (seed eq. 4), so the true body velocity is
``C_bo [s, 0, 0] ~ s [1, dpsi, -dtheta]`` and the truth (``SimDrive.truth``) is that of b.
The profile's point is the odometer point (the rear axle's centre); the IMU sits at the lever
arm ``-l_o`` from it (``odometer.lever_*_m``, default 0: on it), :func:`trajectory.offset`.
Error conventions follow the seed: eq. 2 ``v_true = (1 + K_xo) v_odo``, eq. 9
``dh_true = (1 + K_zb) dh_baro``.

Shapes are static (profile, duration, rates and t0 are static Python values; one compile per
combination); the sensor parameters, lever arm and DOP are arrays (changing them does not
recompile).  The PRNG key is the only random input, and ``simulate`` is ``jax.vmap``-able
over it.  The trajectory does not depend on the key, so a vmap over keys computes it once.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import params as _params
from navjax import units
from navjax.errors import NavjaxError
from navjax.io.drive import gnss_table
from navjax import barometer  # eq. 8 lives beside the other physical models; re-exported here
from navjax.sim import profiles, sensors, trajectory
from navjax.sim.profiles import Profile, Route, Segment
from navjax.sim.sensors import BaroData, GnssData, ImuData, OdoData, TrueConstants
from navjax.sim.trajectory import Trajectory, ideal_imu, mount, odometer_mounting, offset, slip

SIMULATOR = "navjax.sim"


class SimDrive(NamedTuple):
    """One simulated drive (every leaf an array; under vmap each gets a leading batch axis)."""

    truth: Trajectory  # of the IMU body frame (mounting misalignment applied), ideal increments
    imu: ImuData  # measured increments (N, 3), and the true bias histories
    gnss: GnssData
    odo: OdoData
    baro: BaroData
    constants: TrueConstants
    lever_arm: jnp.ndarray  # (3,) GNSS antenna in body FRD [m]
    static_s: jnp.ndarray  # () standstill at the start [s]


def _stride(imu_rate_hz: float, rate_hz: float, name: str) -> int:
    m = imu_rate_hz / rate_hz
    if not (rate_hz > 0 and m >= 1 and abs(m - round(m)) < 1e-9):
        raise NavjaxError(f"imu_rate_hz / {name} must be a whole number, got {m}", field=name)
    return int(round(m))


def simulate(profile: Profile, sensor_params, key, *, duration_s: float, imu_rate_hz: float = 50.0,
             gnss_rate_hz: float = 1.0, odo_rate_hz: float = 1.0, baro_rate_hz: float = 1.0,
             t0: float = 0.0, lever_arm=(0.0, 0.0, 0.0), dop=None) -> SimDrive:
    """Simulate a drive.

    Args:
        profile: a :class:`~navjax.sim.profiles.Profile` (``profiles.get("campus")``).
        sensor_params: :class:`navjax.params.Params` (SI), e.g. ``params.paper()``.
        key: a ``jax.random`` key; the only source of randomness.
        duration_s: drive length [s] (static).
        imu_rate_hz, gnss_rate_hz, odo_rate_hz, baro_rate_hz: rates [Hz] (static); each aiding
            rate must divide the IMU rate.
        t0: GPS time of the start [s] (static); IMU samples end at ``t0 + (i+1)/imu_rate_hz``.
        lever_arm: GNSS antenna position in body FRD [m], (3,) (an array: no recompile).
        dop: optional per-epoch GNSS DOP factor (K,) (default 1); e.g. ``sensors.slow_dop``.
    Returns:
        a :class:`SimDrive`.
    """
    if not isinstance(profile, Profile):
        raise NavjaxError(f"profile must be a navjax.sim.profiles.Profile, got {type(profile).__name__}",
                          field="profile")
    if not isinstance(sensor_params, _params.Params):
        raise NavjaxError("sensor_params must be a navjax.params.Params", field="sensor_params")
    lever = jnp.asarray(lever_arm, dtype=jnp.float64)
    if lever.shape != (3,):
        raise NavjaxError(f"lever_arm must have shape (3,), got {lever.shape}", field="lever_arm")
    for name, r in (("gnss_rate_hz", gnss_rate_hz), ("odo_rate_hz", odo_rate_hz), ("baro_rate_hz", baro_rate_hz)):
        _stride(imu_rate_hz, r, name)
    trajectory.n_samples(float(duration_s), float(imu_rate_hz))
    # float64 arrays, so that a parameter given as a Python float does not change the signature
    p = _params.Params({k: jnp.asarray(v, dtype=jnp.float64) for k, v in sensor_params.values.items()})
    dop = None if dop is None else jnp.asarray(dop, dtype=jnp.float64)
    return _simulate(profile, p, key, duration_s=float(duration_s), imu_rate_hz=float(imu_rate_hz),
                     gnss_rate_hz=float(gnss_rate_hz), odo_rate_hz=float(odo_rate_hz),
                     baro_rate_hz=float(baro_rate_hz), t0=float(t0), lever_arm=lever, dop=dop)


def _simulate(profile, p, key, *, duration_s, imu_rate_hz, gnss_rate_hz, odo_rate_hz, baro_rate_hz, t0,
              lever_arm, dop):
    """Programs in turn -- the truth, the IMU's draw, the IMU, the aiding sensors -- so that none holds
    the temporaries of another: a 10-h drive peaks at what one stage needs beside its inputs
    (docs/formats.md "Long drives"), not at all of them at once.  Same keys, same draws, same bits
    as one program."""
    dt = 1.0 / imu_rate_hz
    k_const, k_imu, k_gnss, k_odo, k_baro = jax.random.split(key, 5)
    truth, c = _truth(profile, p, k_const, key, duration_s=duration_s, imu_rate_hz=imu_rate_hz, t0=t0)
    w = _normals(k_imu, (truth.t.shape[0], 12))  # the draw of sensors.imu_measurements, on its own
    imu = _imu(w, truth.t, truth.dtheta, truth.dvel, p, c, dt=dt)
    del w
    gs, os_, bs = (_stride(imu_rate_hz, r, "rate") for r in (gnss_rate_hz, odo_rate_hz, baro_rate_hz))
    gnss, odo, bar = _aiding(k_gnss, k_odo, k_baro, truth, p, c, lever_arm, dop, dt=dt, strides=(gs, os_, bs))
    return SimDrive(truth, imu, gnss, odo, bar, c, lever_arm, jnp.asarray(profile.static_s(duration_s)))


@partial(jax.jit, static_argnums=(0,), static_argnames=("duration_s", "imu_rate_hz", "t0"))
def _truth(profile, p, k_const, key, *, duration_s, imu_rate_hz, t0):
    """The drive's random constants and the true motion of the IMU body frame (``key``: the
    drive's, for the slip's stream)."""
    c = sensors.draw_constants(k_const, p)
    vehicle = ideal_imu(profile, duration_s=duration_s, imu_rate_hz=imu_rate_hz, t0=t0)
    axle = sensors.true_motion(vehicle, p, c, key, 1.0 / imu_rate_hz)
    # the IMU sits at -l_o from the odometer point (odometer.lever_*_m; 0: on it, the same values)
    return offset(axle, -_params.odometer_lever(p)), c


_normals = jax.jit(sensors._normal, static_argnums=(1,))
_imu = jax.jit(sensors.imu_from_normals, static_argnames=("dt",))


@partial(jax.jit, static_argnames=("dt", "strides"))
def _aiding(k_gnss, k_odo, k_baro, truth, p, c, lever_arm, dop, *, dt, strides):
    gs, os_, bs = strides
    gnss = sensors.gnss_measurements(k_gnss, truth, p, stride=gs, dt=gs * dt, lever_arm=lever_arm, dop=dop)
    odo = sensors.odometer_measurements(k_odo, truth, p, c, stride=os_, dt=os_ * dt)
    bar = sensors.barometer_measurements(k_baro, truth, p, c, stride=bs, dt=bs * dt)
    return gnss, odo, bar


def true_constants_datasheet(c: TrueConstants) -> dict:
    """The drawn constants in the units of the parameter file keys (plain floats/lists)."""
    f = lambda x: np.asarray(x, dtype=np.float64).tolist()  # noqa: E731
    return {
        "gyro_bias_deg_per_h": f(units.to_deg_per_h(np.asarray(c.gyro_bias))),
        "accel_bias_mg": f(units.to_mg(np.asarray(c.accel_bias))),
        "gyro_scale_factor_ppm": f(np.asarray(c.gyro_scale_factor) / 1e-6),
        "accel_scale_factor_ppm": f(np.asarray(c.accel_scale_factor) / 1e-6),
        "odometer_scale_factor_error": f(c.K_xo),
        "odometer_yaw_misalignment_deg": f(np.degrees(np.asarray(c.dpsi))),
        "odometer_pitch_misalignment_deg": f(np.degrees(np.asarray(c.dtheta))),
        "barometer_scale_factor_error": f(c.K_zb),
        "conventions": ("C_bo = Ry(dtheta) Rz(dpsi) (seed eq. 4), true body velocity C_bo [s,0,0]; "
                        "v_true = (1 + K_xo) v_odo (eq. 2); dh_true = (1 + K_zb) dh_baro (eq. 9); "
                        "biases are turn-on values (the bias random walk comes on top)"),
    }


def to_folder_arrays(sim_drive: SimDrive, *, profile: str | None = None, seed=None,
                     sensors_name: str = "paper") -> dict:
    """The keyword arrays of :func:`navjax.io.write_drive` (file units, numpy) and the drive.toml dict.

    Args:
        sim_drive: one (not batched) :class:`SimDrive`.
        profile, seed: recorded under ``[source]`` when given (a SimDrive holds arrays only).
        sensors_name: the ``[drive] sensors`` entry (the parameter profile name or file).
    Returns:
        ``{"imu": (N,7), "gnss": (K,13) in KF-GINS's column order, "odo": (K,2), "baro": (K,3), "truth": (N,11), "config": {...}}``;
        ``navjax.io.write_drive(path, **arrays)`` writes the folder.
    """
    d = jax.tree_util.tree_map(np.asarray, sim_drive)
    if d.imu.t.ndim != 1:
        raise NavjaxError("to_folder_arrays takes one drive; index a batch first", field="sim_drive")
    deg = np.degrees
    imu = np.column_stack([d.imu.t, d.imu.dtheta, d.imu.dvel])
    g = d.gnss
    gnss = gnss_table(g.t, deg(g.lla[:, 0]), deg(g.lla[:, 1]), g.lla[:, 2], g.sigma_pos, g.vel, g.sigma_vel)
    odo = np.column_stack([d.odo.t, d.odo.speed])
    baro = np.column_stack([d.baro.t, d.baro.pressure, d.baro.temperature])
    tr = d.truth
    week, sow = trajectory.week_sow(tr.t)
    truth = np.column_stack([week, sow, deg(tr.lla[:, 0]), deg(tr.lla[:, 1]), tr.lla[:, 2], tr.v_n, deg(tr.rpy)])
    rate = (len(tr.t) - 1) / float(tr.t[-1] - tr.t[0]) if len(tr.t) > 1 else None
    source = {"simulator": SIMULATOR, "profile": profile, "true_constants": true_constants_datasheet(d.constants),
              "barometer_p0_pa": float(d.baro.p_ref), "barometer_t0_k": float(d.baro.t_ref),
              "initial_lla_deg_m": [float(deg(tr.lla0[0])), float(deg(tr.lla0[1])), float(tr.lla0[2])],
              "initial_rpy_deg": deg(tr.rpy0).tolist()}
    if seed is not None:
        source["seed"] = int(seed)
    config = {
        "imu": {"rate_hz": None if rate is None else round(rate, 6)},
        "gnss": {"lever_arm_m": d.lever_arm.tolist()},
        "alignment": {"static_s": float(d.static_s)},
        "drive": {"sensors": sensors_name},
        "source": source,
    }
    return {"imu": imu, "gnss": gnss, "odo": odo, "baro": baro, "truth": truth, "config": config}


__all__ = [
    "simulate", "SimDrive", "to_folder_arrays", "true_constants_datasheet", "ideal_imu", "mount",
    "odometer_mounting", "slip", "Trajectory", "TrueConstants", "ImuData", "GnssData", "OdoData", "BaroData",
    "Profile", "Route", "Segment", "profiles", "sensors", "trajectory", "barometer",
]
