"""Start-up: the filter initializes itself from the drive (coarse alignment of navjax.alignment).

1. Standstill window at the start: ``[alignment] static_s`` of drive.toml, or detected as the
   first stretch where the GNSS speed stays below 0.3 m/s, or, when the fixes have no velocity
   (7-column gnss.txt), from the IMU's specific force and its variance and from the odometer
   (:mod:`navjax.standstill`, docs/standstill.md).  ``StartInfo.standstill`` says which.
2. Roll and pitch by leveling on the mean specific force of the window; the height is the mean
   GNSS height over the window (the seed's initial height), lat/lon the mean fix.
3. Heading: from the course of the GNSS velocity once the vehicle moves (>= 5 m/s, mean of the
   first 5 such epochs), carried back to the end of the standstill with the gyro-integrated yaw
   change (a short free mechanization), since MEMS gyros cannot gyrocompass.  Without GNSS
   velocity the course is the direction of the first straight track of fixes over 10-30 s
   (:func:`_course_from_track`).  ``StartInfo.heading`` says which, and when.
4. The barometer reference P0, T0 of seed eq. 8 are the mean pressure and temperature over the
   window, and the initial height h0 is the mean over its GNSS fixes of (GNSS height minus the
   barometric relative height), which is the seed's mean GNSS height at standstill and stays
   right when the vehicle moves; the spread of one fix is the prior of the barometer offset
   b_h (the filter then averages the same fixes itself).
A drive that starts moving has no standstill: then the filter starts at the first fix and takes
velocity and heading from GNSS.  It levels on the specific force less the vehicle's acceleration
(``f = a - g``: an uncompensated 1.7 m/s^2 is 10 deg of pitch), ``a_b = C_bn a_n``, both means
over the span of the first GNSS velocities (up to MOVING_LEVEL_SPAN: ``a_n = (v_last -
v_first) / T``, rotated with the GNSS course, iterated three times); without GNSS velocity the
odometer gives the forward and the centripetal acceleration, ``a_b = (dv/dt, v w_z, 0)``;
without either nothing is compensated.  The standard error of that leveling,
``Start.att_sigma`` (MOVING_LEVEL_FLOOR and what the speeds' noise leaves, or
MOVING_LEVEL_UNCOMPENSATED), adds to the prior roll and pitch sigma (:func:`level_in_motion`).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from navjax import alignment, earth, eager, ins, standstill
from navjax.epochs import sample_dt
from navjax.errors import NavjaxError
from navjax.inputs import Start

STATIC_SPEED = 0.3  # m/s
HEADING_SPEED = 5.0  # m/s
HEADING_EPOCHS = 5
TRACK_S = 10.0  # s of fixes a fitted track spans (the course from noisy positions, _course_from_track)
TRACK_YAW_SIGMA = np.deg2rad(1.0)  # the largest standard error of a fitted track's course
# clear motion, to check a given [alignment] static_s: this many GNSS velocity fixes (or odometer
# samples) in a row at >= 1 m/s, ten times the noise of a Doppler velocity
MOVING_SPEED = 1.0  # m/s
MOVING_RUN = 3
# leveling in motion (level_in_motion): what the compensation leaves besides the velocities' noise
# (the acceleration's change within the window, the lever arm, the Doppler's own lag), and the
# sigma without any compensation (a car's 0.5 m/s^2 of acceleration)
MOVING_LEVEL_FLOOR = np.deg2rad(0.5)
MOVING_LEVEL_UNCOMPENSATED = np.deg2rad(3.0)
MOVING_LEVEL_SPAN = 3.0  # s, the span of speed measurements the acceleration is taken over
GNSS_VEL_SIGMA_DEFAULT = 0.1  # m/s, when the fixes report no velocity sigma
ODO_SPEED_SIGMA_DEFAULT = 0.1  # m/s


class StartInfo(NamedTuple):
    start: Start
    start_index: int  # first IMU sample the filter integrates
    baro_ref: tuple | None  # (P0 [Pa], T0 [K])
    static_s: float  # standstill used for leveling [s] (0: moving start)
    rpy0: np.ndarray  # initial roll, pitch, yaw [rad]
    moving_start: bool
    standstill: dict | None = None  # how the standstill was found: {"source": ..., ...}
    leveling: dict | None = None  # a start in motion: the acceleration compensated and its source
    heading: dict | None = None  # where the initial heading came from: {"source": ..., "t": ...}


def first_motion(drive, t_limit: float):
    """(time, sensor) of the first clear motion starting at or before ``t_limit``: MOVING_RUN
    GNSS velocity fixes or odometer samples in a row at >= MOVING_SPEED; None if there is none."""
    found = []
    g = np.flatnonzero(drive.gnss_mask & drive.gnss_vel_mask)
    o = np.flatnonzero(drive.odo_mask)
    for idx, speed, t_meas, name in (
        (g, np.linalg.norm(drive.gnss_vel[g, :2], axis=1), drive.t[g] - drive.gnss_dt[g], "GNSS speed"),
        (o, np.abs(drive.odo_speed[o]), drive.t[o] - drive.odo_dt[o], "odometer speed"),
    ):
        fast = speed >= MOVING_SPEED
        if fast.size < MOVING_RUN:
            continue
        run = np.convolve(fast.astype(int), np.ones(MOVING_RUN, dtype=int), mode="valid") == MOVING_RUN
        k = np.flatnonzero(run & (t_meas[: run.size] <= t_limit))
        if k.size:
            found.append((float(t_meas[k[0]]), name))
    return min(found) if found else None


def _static_end(drive, config, path=None) -> int:
    """Index of the last IMU sample of the initial standstill (-1 if the drive starts moving)."""
    return static_end(drive, config, path)[0]


def static_end(drive, config, path=None) -> tuple[int, dict]:
    """:func:`_static_end` and how it was found (``{"source": ...}``, see StartInfo.standstill)."""
    t = drive.t
    static_s = (config.get("alignment") or {}).get("static_s")
    if static_s is not None:
        moving = first_motion(drive, t[0] + float(static_s)) if static_s > 0 else None
        if moving is not None:
            t_move, what = moving
            raise NavjaxError(
                f"{float(static_s):g} s is longer than the standstill at the start: the car moves at "
                f"{t_move - t[0]:.1f} s ({what} >= {MOVING_SPEED:g} m/s); give at most "
                f"{max(np.floor(t_move - t[0] - 1.0), 0.0):g} s, or leave it out and the standstill is detected",
                path=None if path is None else Path(path) / "drive.toml", field="alignment.static_s")
        return (int(np.searchsorted(t, t[0] + float(static_s), side="right")) - 1,
                {"source": "drive.toml [alignment] static_s", "static_s": float(static_s)})
    g = np.flatnonzero(drive.gnss_mask & drive.gnss_vel_mask)
    if g.size == 0:
        return standstill.detect(drive)
    speed = np.linalg.norm(drive.gnss_vel[g, :2], axis=1)
    moving = np.flatnonzero(speed > STATIC_SPEED)
    last_static = g[moving[0] - 1] if moving.size and moving[0] > 0 else (g[-1] if not moving.size else -1)
    info = {"source": f"GNSS velocity (speed <= {STATIC_SPEED:g} m/s)"}
    if last_static < 0 or t[last_static] - t[0] < 2.0:
        return -1, {**info, "source": info["source"] + ": no standstill at the start", "static_s": 0.0}
    return int(last_static), {**info, "static_s": float(t[last_static] - t[0] + (t[1] - t[0]))}


def _no_fix_overlap(folder) -> str:
    """Why a drive has no GNSS fix on its IMU time grid, from the reader's counts."""
    c, t = folder.counts, folder.drive.t
    rows, before, after = c.get("gnss_rows", 0), c.get("gnss_dropped_before_imu", 0), c.get("gnss_dropped_after_imu", 0)
    span = f"the IMU data span t = {t[0]:.3f} to {t[-1]:.3f} s"
    fixes = c.get("gnss_t_range")
    fix_span = f" (fixes at t = {fixes[0]:.3f} to {fixes[1]:.3f} s)" if fixes else ""
    if rows and after == rows:
        where = f"all {rows} GNSS fixes lie after the IMU data"
    elif rows and before == rows:
        where = f"all {rows} GNSS fixes lie before the IMU data"
    elif rows:
        where = f"none of the {rows} GNSS fixes lies within the IMU data"
    else:
        return "gnss.txt has no fix: the filter cannot start without GNSS"
    return f"{where}{fix_span}, {span}: the files do not overlap in time (check their time bases)"


def _fixes_after(drive, i_from):
    """The sample indices of the GNSS fixes from ``i_from`` on, and whether all have a velocity."""
    g = np.flatnonzero(drive.gnss_mask)
    g = g[g >= i_from]
    return g, bool(g.size) and bool(drive.gnss_vel_mask[g].all())


def _course(drive, i_from):
    """Course [rad] and the sample index it holds at: the first HEADING_EPOCHS GNSS velocities at
    >= HEADING_SPEED on a straight stretch or, without GNSS velocity, the first straight track of
    fixes (:func:`_course_from_track`; differences of successive fixes scatter too much: 1.5 m
    of noise at 1 Hz gives 20 deg at 5 m/s)."""
    g, with_velocity = _fixes_after(drive, i_from)
    if not with_velocity:
        found = _course_from_track(drive, g)
        if found is None:
            raise NavjaxError(f"no straight track of GNSS fixes at >= {HEADING_SPEED:g} m/s over {TRACK_S:g} to "
                              f"{3 * TRACK_S:g} s to take the heading from (the drive has no GNSS velocity)", path=None)
        return found
    v = drive.gnss_vel[g]
    fast = np.linalg.norm(v[:, :2], axis=1) >= HEADING_SPEED
    for k in range(len(g) - HEADING_EPOCHS + 1):
        if fast[k : k + HEADING_EPOCHS].all():
            w = v[k : k + HEADING_EPOCHS]
            yaws = np.arctan2(w[:, 1], w[:, 0])
            if np.ptp(np.unwrap(yaws)) < np.deg2rad(10.0):  # a straight stretch
                yaw = float(alignment.heading_from_velocity(w))
                return yaw, int(g[k + HEADING_EPOCHS // 2])
    raise NavjaxError("no 5 GNSS epochs at >= 5 m/s on a straight stretch to take the heading from", path=None)


def _course_from_track(drive, g):
    """Course [rad] and sample index of the first straight track of fixes ``g`` (no velocity).

    From each fix, the windows of fixes over TRACK_S, 2 TRACK_S and 3 TRACK_S are fitted by a line
    (the principal axis of the horizontal positions, oriented by the travel).  A window is taken
    where the car covered it at >= HEADING_SPEED, the along-track positions advance fix by fix
    (beyond 3 times the scatter across) and the course's standard error
    ``rms(across) / (std(along) sqrt(n))`` is at most TRACK_YAW_SIGMA; its course is assigned to
    its middle fix (on a gentle arc the chord is parallel to the tangent at the middle).  With
    1.5 m of noise per 1-Hz fix a 20-s track at 5 m/s gives 0.65 deg, a 10-s track at 10 m/s
    0.9 deg (tests/test_startup_numpy.py compares it with the truth).  None where no window passes."""
    if g.size < 3:
        return None
    t = drive.t[g] - drive.gnss_dt[g]
    ref = drive.gnss_lla[g[0]]
    ne = eager.dlla_to_ned(drive.gnss_lla[g] - ref, np.broadcast_to(ref, (g.size, 3)))[:, :2]
    for k in range(len(g)):
        if t[-1] < t[k] + TRACK_S:
            return None
        for span in (TRACK_S, 2.0 * TRACK_S, 3.0 * TRACK_S):
            j = int(np.searchsorted(t, t[k] + span))
            if j >= len(g):
                break
            c = ne[k:j + 1] - ne[k:j + 1].mean(axis=0)
            _, _, vt = np.linalg.svd(c, full_matrices=False)
            axis = vt[0] if (c[-1] - c[0]) @ vt[0] >= 0 else -vt[0]
            along, across = c @ axis, c @ vt[1]
            scatter = float(np.sqrt(np.mean(across**2)))
            if (along[-1] - along[0]) / (t[j] - t[k]) < HEADING_SPEED or np.diff(along).min() < -3.0 * scatter:
                continue
            if scatter / (float(np.std(along)) * np.sqrt(j + 1 - k)) <= TRACK_YAW_SIGMA:
                return float(np.arctan2(axis[1], axis[0])), int(g[(k + j) // 2])
    return None


def initialize(folder) -> StartInfo:
    """Initial state, start sample and barometer reference from a navjax.io.DriveFolder."""
    drive, config = folder.drive, folder.config
    t = drive.t
    dt = sample_dt(t)
    if not drive.gnss_mask.any():
        raise NavjaxError(_no_fix_overlap(folder), path=folder.path)
    i_end, how = static_end(drive, config, folder.path)
    moving = i_end < 0
    if moving:
        g0 = int(np.flatnonzero(drive.gnss_mask)[0]) if drive.gnss_mask.any() else 0
        win = slice(g0, min(len(t), g0 + max(2, int(round(1.0 / np.median(dt))))))
        i_end = g0
    else:
        win = slice(0, i_end + 1)
    w_mean, f_mean = alignment.static_mean(drive.dtheta[win], drive.dvel[win], float(np.sum(dt[win])))
    roll, pitch = (float(a) for a in alignment.level(f_mean))
    att_sigma, leveling = 0.0, None
    if moving:
        roll, pitch, att_sigma, leveling = level_in_motion(drive, i_end)

    gwin = np.flatnonzero(drive.gnss_mask[: i_end + 1]) if not moving else np.array([i_end])
    if gwin.size == 0:
        first = float(t[np.flatnonzero(drive.gnss_mask)[0]] - t[0])
        raise NavjaxError(f"no GNSS fix during the standstill (the first {t[i_end] - t[0]:.1f} s) to take the "
                          f"initial position from: the first fix is at {first:.1f} s", path=folder.path)
    lla0 = drive.gnss_lla[gwin].mean(axis=0) if not moving else drive.gnss_lla[i_end]

    yaw_gnss, i_h = _course(drive, i_end)
    heading = {"source": "gnss_velocity" if _fixes_after(drive, i_end)[1] else "gnss_track",
               "t": float(t[i_h]), "course_deg": float(np.rad2deg(yaw_gnss))}
    if moving:
        yaw0 = yaw_gnss if i_h == i_end else _carry_back(drive, roll, pitch, lla0, i_end, i_h, yaw_gnss)
        v0 = drive.gnss_vel[i_end] if drive.gnss_vel_mask[i_end] else np.zeros(3)
    else:
        yaw0 = _carry_back(drive, roll, pitch, lla0, i_end, i_h, yaw_gnss)
        v0 = np.zeros(3)
    q0 = eager.quat_from_euler([roll, pitch, yaw0])
    lever = np.asarray((config.get("gnss") or {}).get("lever_arm_m", [0.0, 0.0, 0.0]), dtype=np.float64)

    baro_ref, h0, h0_sigma = _baro_reference(drive, win, gwin, float(lla0[2]))
    start = device_start(np.asarray(lla0, dtype=np.float64), np.asarray(v0, dtype=np.float64), q0, h0, lever,
                         h0_sigma, att_sigma)
    static_s = 0.0 if moving else float(t[i_end] - t[0] + dt[0])
    return StartInfo(start, i_end + 1, baro_ref, static_s, np.array([roll, pitch, yaw0]), moving, how, leveling,
                     heading)


def _span_mean(drive, t_a: float, t_b: float):
    """Mean angular rate and specific force of the IMU samples in (t_a, t_b]."""
    sl = slice(int(np.searchsorted(drive.t, t_a, side="right")), int(np.searchsorted(drive.t, t_b, side="right")))
    dt = sample_dt(drive.t)[sl]
    return alignment.static_mean(drive.dtheta[sl], drive.dvel[sl], float(np.sum(dt)))


def _first_span(drive, idx, t_meas, i0):
    """The span of the speed measurements at samples ``idx`` (times ``t_meas``) from the first at
    or after sample i0 to the last within MOVING_LEVEL_SPAN of it: (its first and last sample,
    its length T, the mean angular rate and specific force over it), or None when fewer than two
    lie there."""
    k = np.flatnonzero(idx >= i0)
    if k.size < 2:
        return None
    k = k[t_meas[k] - t_meas[k[0]] <= MOVING_LEVEL_SPAN]
    if k.size < 2:
        return None
    a, b = int(k[0]), int(k[-1])
    w_mean, f_mean = _span_mean(drive, t_meas[a], t_meas[b])
    return int(idx[a]), int(idx[b]), float(t_meas[b] - t_meas[a]), w_mean, f_mean


def level_in_motion(drive, i0: int):
    """(roll, pitch, sigma [rad], what was compensated) of a start in motion at sample ``i0``:
    leveling on the mean specific force over the span of the first measurements of speed less
    the mean acceleration over the same span, ``f_b - a_b`` (module docstring).  Over one span
    the velocity difference is the mean acceleration exactly; its noise, ``sqrt(2) sigma_v / T``,
    is what the sigma holds besides MOVING_LEVEL_FLOOR."""
    t = drive.t
    g = np.flatnonzero(drive.gnss_mask & drive.gnss_vel_mask)
    t_fix = t[g] - drive.gnss_dt[g]
    span = _first_span(drive, g, t_fix, i0)
    if span is not None:
        ia, ib, T, _, f_mean = span
        a_n = (drive.gnss_vel[ib] - drive.gnss_vel[ia]) / T
        sv = [drive.gnss_vel_sigma[i] if np.all(drive.gnss_vel_sigma[i] > 0) else np.full(3, GNSS_VEL_SIGMA_DEFAULT)
              for i in (ia, ib)]
        sigma_a = float(np.max(np.hypot(sv[0][:2], sv[1][:2]))) / T
        v = 0.5 * (drive.gnss_vel[ia] + drive.gnss_vel[ib])
        yaw = float(np.arctan2(v[1], v[0]))
        roll, pitch = (float(x) for x in alignment.level(f_mean))
        for _ in range(3):  # a_b = C_bn a_n with the attitude of the last pass
            C_nb = eager.dcm_from_euler([roll, pitch, yaw])
            roll, pitch = (float(x) for x in alignment.level(f_mean - C_nb.T @ a_n))
        sigma = float(np.hypot(MOVING_LEVEL_FLOOR, sigma_a / earth.G0))
        return roll, pitch, sigma, {"source": "GNSS velocity", "span_s": T, "acceleration_n_m_s2": a_n.tolist(),
                                    "sigma_deg": float(np.rad2deg(sigma))}
    o = np.flatnonzero(drive.odo_mask)
    t_odo = t[o] - drive.odo_dt[o]
    span = _first_span(drive, o, t_odo, i0)
    if span is not None:
        ia, ib, T, w_mean, f_mean = span
        s0, s1 = drive.odo_speed[ia], drive.odo_speed[ib]
        a_b = np.array([(s1 - s0) / T, 0.5 * (s0 + s1) * w_mean[2], 0.0])  # forward, centripetal (FRD)
        roll, pitch = (float(x) for x in alignment.level(f_mean - a_b))
        sigma = float(np.hypot(MOVING_LEVEL_FLOOR, np.sqrt(2.0) * ODO_SPEED_SIGMA_DEFAULT / T / earth.G0))
        return roll, pitch, sigma, {"source": "odometer speed", "span_s": T, "acceleration_b_m_s2": a_b.tolist(),
                                    "sigma_deg": float(np.rad2deg(sigma))}
    _, f_mean = _span_mean(drive, t[i0] - 1e-9, t[i0] + 1.0)
    roll, pitch = (float(x) for x in alignment.level(f_mean))
    return roll, pitch, float(MOVING_LEVEL_UNCOMPENSATED), {
        "source": "none (no GNSS velocity or odometer at the start)",
        "sigma_deg": float(np.rad2deg(MOVING_LEVEL_UNCOMPENSATED))}


def device_start(lla, v_n, q_nb, h0, lever_b, h0_sigma, att_sigma=0.0) -> Start:
    """The filter's Start from NumPy values, as jax arrays (``jax.device_put`` copies; nothing is
    compiled, unlike ``jnp.asarray``)."""
    f64 = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    return jax.device_put(Start(nav=ins.NavState(f64(lla), f64(v_n), f64(q_nb)), h0=f64(h0), lever_b=f64(lever_b),
                                h0_sigma=f64(h0_sigma), att_sigma=f64(att_sigma)))


def _baro_reference(drive, win, gwin, h_gnss0):
    """(P0, T0) of seed eq. 8, the initial height h0 and its standard error (module docstring)."""
    b = np.flatnonzero(drive.baro_mask[win]) + (win.start or 0)
    if b.size == 0:
        b = np.flatnonzero(drive.baro_mask)[:1]
    if b.size == 0:
        return None, h_gnss0, 0.0
    from navjax.barometer import relative_height

    ref = (float(drive.baro_pressure[b].mean()), float(drive.baro_temperature[b].mean()))
    # barometric relative height at each GNSS fix of the window (nearest barometer sample)
    tb = drive.t[drive.baro_mask]
    pb = drive.baro_pressure[drive.baro_mask]
    j = np.clip(np.searchsorted(tb, drive.t[gwin]), 0, len(tb) - 1)
    d = drive.gnss_lla[gwin, 2] - np.asarray(relative_height(pb[j], *ref))
    n = len(d)
    # the prior of b_h is the spread of one fix, not the standard error of the mean: the filter
    # processes the same fixes again, and counting them twice would make it overconfident
    sigma = float(np.std(d, ddof=1)) if n > 1 else float(drive.gnss_pos_sigma[gwin[0], 2])
    return ref, float(np.mean(d)), sigma


def _carry_back(drive, roll, pitch, lla0, i_end, i_h, yaw_gnss):
    """Yaw at sample i_end: the GNSS course at i_h minus the gyro-integrated yaw change."""
    if i_h <= i_end:
        return yaw_gnss
    sl = slice(i_end + 1, i_h + 1)
    dt = sample_dt(drive.t)[sl]
    q0 = eager.quat_from_euler([roll, pitch, 0.0])
    _, _, q = eager.mechanize(lla0, np.zeros(3), q0, drive.dtheta[sl], drive.dvel[sl], dt)
    dyaw = eager.yaw_from_quat(q)
    return float(np.arctan2(np.sin(yaw_gnss - dyaw), np.cos(yaw_gnss - dyaw)))
