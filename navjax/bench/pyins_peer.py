"""The pyins peer: the same drive through ``pyins.filters.run_feedback_filter`` (PyPI ``python-ins``).

pyins (N. Mayorov, https://github.com/nmayorov/pyins) is a NumPy/pandas/numba INS library.  Its
closest configuration to navjax's ``gnss_ins`` (15 states: position, velocity, attitude, gyro and
accelerometer biases, GNSS position + NED velocity) is the feedback (closed-loop, "EKF") filter
``pyins.filters.run_feedback_filter`` with a bias(+random walk) ``EstimationModel`` for each
sensor triad and the ``Position`` and ``NedVelocity`` measurements.

Conversions from a navjax drive folder (the conventions of both packages were checked in the
pyins 1.0 sources):

- time: both index everything by the same clock in seconds; pyins' ``initial_pva.name`` is the
  time of the start state, which for navjax is the IMU sample before ``start_index`` (the first
  sample the filter integrates), and the increments start right after it.
- IMU: navjax stores raw angle and velocity increments [rad, m/s] in body FRD axes; pyins wants
  "Increments" (rotation vector with coning, velocity increment with sculling and rotation
  compensation) and builds them from raw increment-type readings with
  ``pyins.strapdown.compute_increments_from_imu(imu, "increment")``, which needs one "before"
  sample (so the readings are passed from the start-state sample on).  Both use body FRD.
- attitude: pyins' roll/pitch/heading [deg] are ``Rotation.from_euler("xyz", ...)`` (extrinsic),
  i.e. ``C_nb = Rz(heading) Ry(pitch) Rx(roll)``, the same ZYX convention as navjax's rpy [rad].
- position: pyins' lat/lon in degrees, ``alt`` [m]; navjax radians.  Velocity NED [m/s] in both.
- noise: both use root PSDs in SI (rad/sqrt(s), m/s/sqrt(s), rad/s/sqrt(s), m/s^2/sqrt(s)), and
  turn-on biases as 1-sigma random constants [rad/s, m/s^2].  navjax's parameters are already SI.
- GNSS position noise: pyins' ``Position`` takes one sigma for all three axes; its ``R`` attribute
  is replaced by ``diag(sigma_h^2, sigma_h^2, sigma_v^2)`` to match navjax.
- lever arm: navjax's ``start.lever_b`` (IMU to antenna, body axes) is pyins' ``imu_to_antenna_b``.
- covariance propagation: ``time_step=1.0`` s, navjax's epoch (one Phi, Qd per second).

pyins has no chi-square gate, no odometer scale/misalignment states and no barometer, so the
comparison is against navjax's ``gnss_ins`` configuration, gating left on (it does not trigger on
a clean simulated drive).  Accuracy is the horizontal RMS against the drive's truth at the same
times for both: navjax's epoch ends (the GNSS fix times, after the update).
"""

from __future__ import annotations

import math
import time

import numpy as np


def available() -> str | None:
    """None if pyins can be imported, else the reason."""
    try:
        import pyins  # noqa: F401
    except Exception as e:  # noqa: BLE001
        return f"pyins is not importable ({type(e).__name__}: {e}); pip install python-ins"
    return None


def version() -> str | None:
    try:
        from importlib.metadata import version as v

        return v("python-ins")
    except Exception:  # noqa: BLE001
        return None


def inputs(folder, prep, params, *, t_end: float | None = None):
    """pyins inputs from a navjax drive folder and its ``navjax.runner.prepare`` result.

    Returns a dict: ``initial_pva`` (Series named by its time), ``increments`` (DataFrame),
    ``measurements`` (list), ``gyro_model``, ``accel_model``, and the initial sigmas.
    """
    import pandas as pd
    from pyins import inertial_sensor, measurements, strapdown
    from pyins.util import ACCEL_COLS, GYRO_COLS, LLA_COLS, RPH_COLS, VEL_COLS

    from navjax.rotations import euler_from_quat

    d = folder.drive
    g = params.values
    f = lambda k: float(g[k])  # noqa: E731
    i0 = int(prep.info.start_index)
    if i0 < 1:
        raise ValueError("the start state needs one IMU sample before the first integrated one")
    n = len(d.t) if t_end is None else int(np.searchsorted(d.t, t_end, side="right"))
    nav = prep.start.nav
    lla0 = np.asarray(nav.lla)
    rpy0 = np.degrees(np.asarray(euler_from_quat(nav.q_nb)))
    t0 = float(d.t[i0 - 1])
    initial = pd.Series(
        np.concatenate([[math.degrees(lla0[0]), math.degrees(lla0[1]), lla0[2]], np.asarray(nav.v_n), rpy0]),
        index=LLA_COLS + VEL_COLS + RPH_COLS, name=t0)

    sl = slice(i0 - 1, n)
    imu = pd.DataFrame(np.hstack([d.dtheta[sl], d.dvel[sl]]), index=pd.Index(d.t[sl], name="time"),
                       columns=GYRO_COLS + ACCEL_COLS)
    increments = strapdown.compute_increments_from_imu(imu, "increment")

    m = d.gnss_mask.copy()
    m[: i0] = False
    m[n:] = False
    t_fix = d.t[m] - d.gnss_dt[m]
    lla = d.gnss_lla[m]
    pos = pd.DataFrame({"lat": np.degrees(lla[:, 0]), "lon": np.degrees(lla[:, 1]), "alt": lla[:, 2]},
                       index=pd.Index(t_fix, name="time"))
    lever = np.asarray(prep.start.lever_b, dtype=float)
    lever = lever if np.any(lever != 0) else None
    pos_obs = measurements.Position(pos, f("gnss__pos_sigma_h_m"), imu_to_antenna_b=lever)
    pos_obs.R = np.diag([f("gnss__pos_sigma_h_m") ** 2, f("gnss__pos_sigma_h_m") ** 2,
                         f("gnss__pos_sigma_v_m") ** 2])
    obs = [pos_obs]
    mv = m & d.gnss_vel_mask
    if mv.any():
        vel = pd.DataFrame(d.gnss_vel[mv], columns=VEL_COLS, index=pd.Index(d.t[mv] - d.gnss_dt[mv], name="time"))
        obs.append(measurements.NedVelocity(vel, f("gnss__vel_sigma_m_per_s"), imu_to_antenna_b=lever))

    gyro_model = inertial_sensor.EstimationModel(
        bias_sd=f("imu__gyro_bias_deg_per_h"), noise=f("imu__gyro_arw_deg_per_sqrt_h"),
        bias_walk=f("imu__gyro_bias_rw_deg_per_h_per_sqrt_h"))
    accel_model = inertial_sensor.EstimationModel(
        bias_sd=f("imu__accel_bias_mg"), noise=f("imu__accel_vrw_m_per_s_per_sqrt_h"),
        bias_walk=f("imu__accel_bias_rw_mg_per_sqrt_h"))
    return {
        "initial_pva": initial,
        "increments": increments,
        "measurements": obs,
        "gyro_model": gyro_model,
        "accel_model": accel_model,
        "position_sd": f("priors__pos_sigma_m"),
        "velocity_sd": f("priors__vel_sigma_m_per_s"),
        "level_sd": math.degrees(f("priors__roll_pitch_sigma_deg")),
        "azimuth_sd": math.degrees(f("priors__yaw_sigma_deg")),
    }


def run(folder, prep, params, *, time_step: float = 1.0, t_end: float | None = None):
    """Run pyins' feedback filter; returns (result Bunch, wall seconds of the filter call)."""
    import warnings

    from pyins import filters

    with warnings.catch_warnings():
        # pyins 1.0 passes pandas' deprecated ``copy=`` keyword (Pandas4Warning, a DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        x = inputs(folder, prep, params, t_end=t_end)
        t = time.perf_counter()
        res = filters.run_feedback_filter(
            x["initial_pva"], x["position_sd"], x["velocity_sd"], x["level_sd"], x["azimuth_sd"],
            x["increments"], x["gyro_model"], x["accel_model"], measurements=x["measurements"],
            time_step=time_step, with_altitude=True)
        wall = time.perf_counter() - t
    return res, wall


def trajectory_at(res, times, tol: float = 1e-6):
    """pyins' trajectory at ``times`` as navjax lla [rad, rad, m] (rows at those IMU times)."""
    traj = res.trajectory
    traj = traj[~traj.index.duplicated(keep="last")]
    idx = np.asarray(traj.index, dtype=float)
    j = np.clip(np.searchsorted(idx, times), 0, len(idx) - 1)
    jm = np.clip(j - 1, 0, len(idx) - 1)
    j = np.where(np.abs(idx[jm] - times) < np.abs(idx[j] - times), jm, j)
    ok = np.abs(idx[j] - times) <= tol
    lla = np.column_stack([np.radians(traj["lat"].to_numpy()[j]), np.radians(traj["lon"].to_numpy()[j]),
                           traj["alt"].to_numpy()[j]])
    return lla, ok


def compare(folder, prep, params, navjax_out, navjax_wall_s: float, *, time_step: float = 1.0) -> dict:
    """pyins on the drive next to navjax's ``gnss_ins`` result (``navjax_out``: EpochOut, NumPy)."""
    from navjax import metrics

    why = available()
    if why:
        return {"error": why}
    if folder.truth is None:
        return {"error": "the drive has no truth to compare against"}
    # numba compiles pyins' strapdown integrator on its first call: warm it on a few seconds
    t_warm = float(folder.drive.t[prep.info.start_index]) + 5.0
    t = time.perf_counter()
    run(folder, prep, params, time_step=time_step, t_end=t_warm)
    warm = time.perf_counter() - t
    res, wall = run(folder, prep, params, time_step=time_step)
    times = np.asarray(navjax_out.t)
    lla, ok = trajectory_at(res, times)
    ours = metrics.position_rms(times[ok], np.asarray(navjax_out.lla)[ok], folder.truth)
    theirs = metrics.position_rms(times[ok], lla[ok], folder.truth)
    span = float(res.trajectory.index[-1] - res.trajectory.index[0])
    return {
        "package": "python-ins",
        "version": version(),
        "function": "pyins.filters.run_feedback_filter",
        "configuration": ("15 states (9 navigation + 3 gyro bias + 3 accel bias, each bias a random constant "
                          "plus random walk), GNSS Position (diag R) + NedVelocity, time_step=%g s, "
                          "with_altitude=True; same start state, noise and priors as navjax" % time_step),
        "compared_to": "navjax gnss_ins",
        "wall_s": wall,
        "warmup_s": warm,
        "s_per_hour": wall / span * 3600.0 if span > 0 else None,
        "horizontal_rms_m": theirs["horizontal"],
        "vertical_rms_m": theirs["vertical"],
        "navjax_wall_s": navjax_wall_s,
        "navjax_horizontal_rms_m": ours["horizontal"],
        "navjax_vertical_rms_m": ours["vertical"],
        "epochs_compared": int(ok.sum()),
        "speedup_navjax_vs_pyins": wall / navjax_wall_s if navjax_wall_s > 0 else None,
    }
