"""The standstill at the start of a drive from the IMU and the odometer (docs/standstill.md).

Used by :mod:`navjax.startup` when the GNSS fixes have no velocity and drive.toml gives no
``[alignment] static_s``.  A car standing still shows it in three ways, and the standstill ends
at the first sign of motion of any of them, less a margin:

- **IMU**, over sliding windows of ``WINDOW_S`` (one per sample, cumulative sums, O(N)):
  the mean specific force moves away from its value over the first ``WINDOW_S`` by more than
  ``ACCEL_SHIFT`` (the car accelerates), or the standard deviation of an accelerometer or gyro axis
  exceeds its threshold (vibration of a car that drives).  The standard-deviation thresholds are
  ``max(ACCEL_STD, NOISE_FACTOR * floor)`` and ``max(GYRO_STD, NOISE_FACTOR * floor)``, the floor
  being the median over the first ``FLOOR_S`` of the windows' deviation: a noisier IMU (higher
  rate, worse grade) raises them with its own white noise.
- **odometer**, where present: the first sample with ``|v| > ODO_SPEED``; its speed is a mean
  stamped at the middle of its interval, so the motion may have begun half an interval earlier.
- **GNSS positions** (always present), a guard for a car that is already rolling at constant
  speed, which the IMU cannot see: the first fix farther than ``max(POSITION_RADIUS_M,
  POSITION_SIGMAS * sigma_h)`` from the mean of the first ``POSITION_FIXES`` fixes.

The IMU's evidence is the first sample of the first window that shows motion; the standstill then
ends ``MARGIN_S`` before the earliest evidence, the rule of ``navjax convert kingston``
(``floor(first motion - 1 s)``).  The thresholds, their derivations and what they give on the
Kingston drive and the simulated drives are in docs/standstill.md.
"""

from __future__ import annotations

import math

import numpy as np

WINDOW_S = 1.0  # s, sliding window of the IMU statistics
ACCEL_SHIFT = 0.1  # m/s^2, mean specific force away from its start value
ACCEL_STD = 0.25  # m/s^2, floor of the accelerometer-axis standard deviation threshold
GYRO_STD = math.radians(1.0)  # rad/s, floor of the gyro-axis standard deviation threshold
NOISE_FACTOR = 4.0  # times the IMU's own deviation at the start
FLOOR_S = 10.0  # s, where that deviation is measured (median of the windows)
ODO_SPEED = 0.01  # m/s
POSITION_RADIUS_M = 10.0
POSITION_SIGMAS = 4.0
POSITION_FIXES = 3
MARGIN_S = 1.0
MIN_STATIC_S = 2.0  # shorter is no standstill (as the GNSS-velocity detection)


def _window_stats(x: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(n - w + 1, 3)`` and per-axis standard deviation of ``x`` over windows of ``w``
    samples, window ``j`` covering samples ``j .. j + w - 1`` (centred sums: no cancellation)."""
    x = x - x[:w].mean(axis=0)
    c = np.cumsum(np.vstack([np.zeros((1, 3)), x]), axis=0)
    c2 = np.cumsum(np.vstack([np.zeros((1, 3)), x * x]), axis=0)
    mean = (c[w:] - c[:-w]) / w
    var = (c2[w:] - c2[:-w]) / w - mean ** 2
    return mean, np.sqrt(np.maximum(var, 0.0))


def imu_motion(t: np.ndarray, dtheta: np.ndarray, dvel: np.ndarray) -> dict:
    """The first sign of motion in the IMU: ``{"t": time or None, "index": first sample of the
    window, "test": which, "value", "threshold"}``, plus the thresholds used."""
    dt = np.diff(t)
    dt = np.concatenate([dt[:1], dt])
    med = float(np.median(dt))
    w = max(5, int(round(WINDOW_S / med)))
    out = {"window_samples": w, "t": None, "index": None, "test": None}
    if len(t) < 2 * w:
        return out
    f = dvel / dt[:, None]
    rate = dtheta / dt[:, None]
    f_mean, f_std = _window_stats(f, w)
    _, w_std = _window_stats(rate, w)
    shift = np.linalg.norm(f_mean - f_mean[0], axis=1)
    a_std, g_std = f_std.max(axis=1), w_std.max(axis=1)
    n_floor = max(1, min(len(a_std), int(round(FLOOR_S / med)) - w + 1))
    a_thr = max(ACCEL_STD, NOISE_FACTOR * float(np.median(a_std[:n_floor])))
    g_thr = max(GYRO_STD, NOISE_FACTOR * float(np.median(g_std[:n_floor])))
    out.update(accel_std_threshold_m_s2=a_thr, gyro_std_threshold_deg_s=math.degrees(g_thr),
               accel_shift_threshold_m_s2=ACCEL_SHIFT)
    first = None
    for name, value, thr, scale in (("specific-force change", shift, ACCEL_SHIFT, 1.0),
                                    ("accelerometer deviation", a_std, a_thr, 1.0),
                                    ("gyro deviation", g_std, g_thr, 180.0 / math.pi)):
        k = np.flatnonzero(value > thr)
        if k.size and (first is None or k[0] < first[0]):
            first = (int(k[0]), name, float(value[k[0]] * scale), float(thr * scale))
    if first is not None:
        j, name, value, thr = first
        # the window starting at j is the first to show it: motion may begin at its first sample
        out.update(t=float(t[j] - dt[j]), index=j, test=name, value=value, threshold=thr)
    return out


def odo_motion(drive) -> dict:
    """The first odometer sample with ``|v| > ODO_SPEED``: its interval's start (the mean speed
    is stamped at the interval's middle), or None; ``present`` False without an odometer."""
    o = np.flatnonzero(drive.odo_mask)
    if o.size < 2:
        return {"present": False, "t": None}
    tm = drive.t[o] - drive.odo_dt[o]
    k = np.flatnonzero(np.abs(drive.odo_speed[o]) > ODO_SPEED)
    if not k.size:
        return {"present": True, "t": None}
    i = int(k[0])
    half = 0.5 * float(tm[i] - tm[i - 1]) if i > 0 else 0.5 * float(tm[1] - tm[0])
    return {"present": True, "t": float(tm[i] - half), "speed_m_s": float(drive.odo_speed[o[i]]),
            "threshold_m_s": ODO_SPEED}


def gnss_position_motion(drive) -> dict:
    """The first GNSS fix away from where the drive starts (module docstring), or None."""
    g = np.flatnonzero(drive.gnss_mask)
    if g.size <= POSITION_FIXES:
        return {"t": None}
    lla = drive.gnss_lla[g]
    ref = lla[:POSITION_FIXES].mean(axis=0)
    n = (lla[:, 0] - ref[0]) * 6.371e6
    e = (lla[:, 1] - ref[1]) * 6.371e6 * math.cos(ref[0])
    dist = np.hypot(n, e)
    sigma_h = float(np.median(np.hypot(drive.gnss_pos_sigma[g, 0], drive.gnss_pos_sigma[g, 1])))
    radius = max(POSITION_RADIUS_M, POSITION_SIGMAS * sigma_h)
    k = np.flatnonzero(dist > radius)
    if not k.size:
        return {"t": None, "radius_m": radius}
    return {"t": float(drive.t[g[k[0]]] - drive.gnss_dt[g[k[0]]]), "radius_m": radius,
            "distance_m": float(dist[k[0]])}


def detect(drive) -> tuple[int, dict]:
    """Index of the last IMU sample of the initial standstill (-1: the drive starts moving) and
    what found it: ``{"source", "static_s", "ended_by", "imu", "odometer", "gnss_positions"}``."""
    t = drive.t
    imu = imu_motion(t, drive.dtheta, drive.dvel)
    odo = odo_motion(drive)
    pos = gnss_position_motion(drive)
    evidence = [(v["t"], name) for v, name in ((imu, "IMU"), (odo, "odometer"), (pos, "GNSS positions"))
                if v.get("t") is not None]
    sources = "IMU and odometer" if odo["present"] else "IMU"
    info = {"source": sources, "imu": imu, "odometer": odo, "gnss_positions": pos, "margin_s": MARGIN_S}
    if evidence:
        t_move, by = min(evidence)
        t_end = t_move - MARGIN_S
    else:
        t_move, by, t_end = None, "end of the drive", float(t[-1])
    info.update(first_motion_t=t_move, ended_by=by)
    i_end = int(np.searchsorted(t, t_end, side="right")) - 1
    if i_end < 0 or t[i_end] - t[0] < MIN_STATIC_S:
        info.update(static_s=0.0, source=f"{sources}: no standstill at the start")
        return -1, info
    info["static_s"] = float(t[i_end] - t[0] + (t[1] - t[0]))
    return i_end, info
