"""From a drive on the IMU grid to filter epochs: blocks of K IMU samples (NumPy, before jit).

The epoch length K is chosen so that every aiding sensor has at most one measurement per epoch
(default: the GNSS interval, 1 s), and the first epoch starts right after a GNSS fix so that the
following fixes fall on epoch ends.  The last epoch is padded with zero-length samples (dt = 0),
which the mechanization skips.  The GNSS sigma of each fix enters as a DOP factor, the reported
sigma over its median over the drive as recorded (navjax.io.drive.gnss_sigma_reference; a
cropped span keeps the whole drive's median), which scales the sigma of the parameters (the
seed's DOP-scaled measurement noise): the parameter is the sigma of a fix of median quality.

IMU samples are screened here, once per drive (:func:`imu_flags`; the rules are in
navjax.filter's docstring, "IMU faults"): a run of at least ``IMU_CLIP_RUN`` equal rates at the
drive's extreme value on an axis is flagged as clipped (``Epochs.imu_flag``), and an isolated
spike is replaced by the interpolation of its unflagged neighbours and flagged; the range test
against the parameters' full scale runs inside the filter, so these flags do not depend on the
parameters.
"""

from __future__ import annotations

import jax
import numpy as np

from navjax.barometer import relative_height
from navjax import inputs
from navjax.inputs import Epochs
from navjax.io.drive import gnss_sigma_reference


def sample_dt(t) -> np.ndarray:
    """Length of each IMU increment [s]; the first sample is taken as long as the second."""
    return np.diff(t, prepend=t[0] - (t[1] - t[0]))


def default_epoch_length(drive, start_index: int = 0) -> int:
    """Samples per epoch: the median interval of the most frequent aiding sensor, in IMU samples."""
    dt_imu = float(np.median(np.diff(drive.t)))
    intervals = []
    for mask in (drive.gnss_mask, drive.odo_mask, drive.baro_mask):
        idx = np.flatnonzero(mask[start_index:])
        if idx.size > 2:
            intervals.append(np.median(np.diff(idx)))
    if not intervals:
        return max(1, int(round(1.0 / dt_imu)))
    return max(1, int(min(intervals)))


def _first_sample(mask, lo):
    idx = np.flatnonzero(mask[lo:])
    return lo + int(idx[0]) if idx.size else lo


def aligned_start(drive, start_index: int, K: int) -> int:
    """The first sample after a GNSS fix at or after ``start_index`` (so fixes end epochs)."""
    i = _first_sample(drive.gnss_mask, start_index)
    return min(i + 1, len(drive.t) - 1) if drive.gnss_mask[i] else start_index


def _per_epoch(mask, nb, K, i0, n):
    """Index within its epoch of the last measurement of each epoch (-1 none), and its sample."""
    idx = np.full(nb, -1, dtype=np.int32)
    sample = np.zeros(nb, dtype=np.int64)
    hits = np.flatnonzero(mask[i0:n]) + i0
    b = (hits - i0) // K
    idx[b] = (hits - i0) % K  # a later hit in the same epoch overwrites: the last one is kept
    sample[b] = hits
    return idx, sample


def imu_flags(dtheta, dvel, dt):
    """Clip runs and spikes of the IMU (navjax.filter, "IMU faults"): returns the flags (n, 6) int8
    (gyro xyz, accel xyz; IMU_FLAG_CLIP, IMU_FLAG_SPIKE, 0) and the increments with each spike
    replaced by the linear interpolation of the rates of the nearest unflagged samples.

    - spike: ``|r_k - (r_{k-1} + r_{k+1}) / 2| > IMU_SPIKE`` for the rate r = x / dt on an axis,
      the largest such departure of the three samples k - 1, k, k + 1 (its neighbours depart by
      half of it);
    - clip: ``IMU_CLIP_RUN`` or more consecutive samples with the same rate (to 1e-9), at the
      axis's largest |r| over the drive (within 1e-6) and beyond IMU_CLIP_FLOOR.
    """
    x = np.concatenate([dtheta, dvel], axis=1)
    n = len(x)
    flag = np.zeros((n, 6), dtype=np.int8)
    if n < 3:
        return flag, dtheta, dvel
    d = np.where(dt > 0, dt, 1.0)[:, None]
    r = x / d
    lim = np.repeat(np.asarray(inputs.IMU_SPIKE), 3)
    dep = np.zeros_like(r)
    dep[1:-1] = np.abs(r[1:-1] - 0.5 * (r[:-2] + r[2:]))
    # a spike's neighbours depart by half of it: only the largest departure of three is the spike
    peak = (dep >= np.roll(dep, 1, axis=0)) & (dep >= np.roll(dep, -1, axis=0))
    flag[(dep > lim) & peak] = inputs.IMU_FLAG_SPIKE
    spikes = flag.any()
    if spikes:
        r, x = r.copy(), x.copy()
        k = np.arange(n)
        for a in np.flatnonzero(flag.any(axis=0)):
            bad = flag[:, a] != 0
            r[bad, a] = np.interp(k[bad], k[~bad], r[~bad, a])
            x[bad, a] = r[bad, a] * dt[bad]
    floor = np.repeat(np.asarray(inputs.IMU_CLIP_FLOOR), 3)
    for a in range(6):
        ra = np.abs(r[:, a])
        top = ra.max()
        if top < floor[a]:
            continue
        ext = ra >= top * (1.0 - 1e-6)
        # sample k continues the run of k - 1 if both are at the extreme with the same rate
        link = np.r_[False, (np.abs(np.diff(r[:, a])) <= 1e-9 * ra[1:]) & ext[1:] & ext[:-1]]
        run = np.cumsum(~link)
        clip = ext & (np.bincount(run)[run] >= inputs.IMU_CLIP_RUN)
        flag[clip & (flag[:, a] == 0), a] = inputs.IMU_FLAG_CLIP
    return (flag, x[:, :3], x[:, 3:]) if spikes else (flag, dtheta, dvel)


def make_epochs(drive, start_index: int, K: int, baro_ref=None, gnss_sigma_ref=None) -> Epochs:
    """Cut the drive from ``start_index`` into epochs of K samples (the filter's input).

    Args:
      drive: navjax.io.Drive (NumPy arrays on the IMU grid).
      start_index: first IMU sample the filter integrates (the sample after the start state).
      K: samples per epoch.
      baro_ref: (P0 [Pa], T0 [K]) of seed eq. 8, from the start-up; None if no barometer.
      gnss_sigma_ref: (position, velocity) median reported sigma, the unit of the DOP factor
        (None: the median over ``drive``).
    """
    n = len(drive.t)
    i0 = start_index
    nb = max(1, int(np.ceil((n - i0) / K)))
    pad = nb * K - (n - i0)
    dt = sample_dt(drive.t)
    imu_flag, dtheta, dvel = imu_flags(drive.dtheta, drive.dvel, dt)

    def blocks(a, fill=0.0):
        a = a[i0:n]
        a = np.concatenate([a, np.full((pad,) + a.shape[1:], fill, dtype=a.dtype)])
        return a.reshape((nb, K) + a.shape[1:])

    t_pad = np.concatenate([drive.t[i0:n], np.full(pad, drive.t[-1])])
    gi, gs = _per_epoch(drive.gnss_mask, nb, K, i0, n)
    oi, os_ = _per_epoch(drive.odo_mask, nb, K, i0, n)
    bi, bs = _per_epoch(drive.baro_mask, nb, K, i0, n)
    has_g = gi >= 0

    med, vmed = gnss_sigma_ref if gnss_sigma_ref is not None else gnss_sigma_reference(drive)
    gnss_scale = np.where(has_g[:, None], drive.gnss_pos_sigma[gs] / med, 1.0)
    vel_ok = has_g & drive.gnss_vel_mask[gs]
    gnss_vel_scale = np.where(vel_ok[:, None], drive.gnss_vel_sigma[gs] / vmed, 1.0)

    if baro_ref is not None and drive.baro_mask.any():
        P0, T0 = baro_ref
        dh = np.asarray(relative_height(drive.baro_pressure[bs], P0, T0))
        baro_dh = np.where(bi >= 0, dh, 0.0)
    else:
        bi = np.full(nb, -1, dtype=np.int32)
        baro_dh = np.zeros(nb)

    return Epochs(
        dtheta=blocks(dtheta),
        dvel=blocks(dvel),
        dt=blocks(dt),
        t_end=t_pad.reshape(nb, K)[:, -1],
        gnss_idx=gi,
        gnss_t=np.where(has_g, drive.t[gs] - drive.gnss_dt[gs], np.inf),
        gnss_age=np.where(has_g, drive.gnss_dt[gs], 0.0),
        gnss_lla=np.where(has_g[:, None], drive.gnss_lla[gs], 0.0),
        gnss_scale=gnss_scale,
        gnss_vel_ok=vel_ok,
        gnss_vel=np.where(vel_ok[:, None], drive.gnss_vel[gs], 0.0),
        gnss_vel_scale=gnss_vel_scale,
        odo_idx=oi,
        odo_speed=np.where(oi >= 0, drive.odo_speed[os_], 0.0),
        baro_idx=bi,
        baro_dh=baro_dh,
        imu_flag=blocks(imu_flag, 0),
    )


# --- buckets: the padded epoch count (module docstring, "Buckets") -------------------------------

BUCKET_MANTISSAS = (4, 5, 6, 7)  # buckets m 2^e: 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, 24, 28, 32, 40, ...


def bucket(nb: int) -> int:
    """The padded epoch count of ``nb`` epochs: the smallest ``m 2^e >= nb`` with m in
    :data:`BUCKET_MANTISSAS` (at least 4).  Neighbouring buckets differ by a factor 1.25, 1.2,
    1.17 or 1.14, so the padding costs less than 25 % of the filter's time (14 % for the 1-h and
    3-h drives at 1-s epochs: 3600 -> 4096, 10800 -> 12288), and one bucket holds every drive
    length from 1/1.25 of it up (e.g. 4097 to 5120 epochs: 68 to 85 min of 1-s epochs), so
    drives of different lengths share a compiled program.  Four buckets per octave: about 30
    programs cover 1 min to 10 h."""
    nb = int(nb)
    e = 0
    while (8 << e) < nb:  # the octave (4 2^e, 8 2^e] that holds nb
        e += 1
    for m in BUCKET_MANTISSAS + (8,):
        if (m << e) >= nb:
            return m << e
    raise AssertionError(nb)  # unreachable


def pad_epochs(epochs: Epochs, nb: int) -> Epochs:
    """``epochs`` padded to ``nb`` epochs with empty ones (NumPy): no samples (dt = 0, zero
    increments, no IMU flag), no measurement (every sensor index -1, GNSS time +inf, so no outage
    window holds it; DOP factors 1) and the last epoch's end time.  The filter's state passes
    through them unchanged: Phi = I, Qd = 0, no update, no likelihood and no rows (the smoother's
    gain there is I: P- = P+).  ``epochs`` itself if it has ``nb`` epochs already."""
    n = epochs.t_end.shape[0]
    if nb == n:
        return epochs
    if nb < n:
        raise ValueError(f"cannot pad {n} epochs to {nb}")

    def pad(name, x):
        if x is None:  # an optional input (Epochs.imu_flag of a Monte Carlo window)
            return None
        x = np.asarray(x)
        width = [(0, nb - n)] + [(0, 0)] * (x.ndim - 1)
        if name in ("gnss_idx", "odo_idx", "baro_idx"):
            return np.pad(x, width, constant_values=-1)
        if name == "t_end":
            return np.pad(x, width, mode="edge")
        if name == "gnss_t":
            return np.pad(x, width, constant_values=np.inf)
        if name in ("gnss_scale", "gnss_vel_scale"):
            return np.pad(x, width, constant_values=1.0)
        return np.pad(x, width)

    return Epochs(**{k: pad(k, v) for k, v in epochs._asdict().items()})


def trim(tree, nb: int):
    """The first ``nb`` entries of the leading axis of every array of a PyTree (the filter's
    per-epoch outputs of a padded run), as NumPy arrays: a slice of a device array would compile
    a small XLA program per length, which is what the buckets avoid (on the CPU the arrays are
    views of the device buffers, no copy)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:nb], tree)
