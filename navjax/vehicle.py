"""A recorded drive's true motion, for the covariance analysis of outages along it (navjax budget --drive).

:func:`from_drive` turns a drive folder with a reference (``truth.nav``) into the
:class:`navjax.sim.trajectory.Trajectory` that :mod:`navjax.budget` walks along, in place of a
simulator profile's:

- the IMU grid and increments are the drive's own (``imu.txt``): the analysis linearizes about the
  specific force and the rates the car really had;
- position, velocity and attitude are the reference's, interpolated to the IMU times (linearly; the
  yaw unwrapped first), so a 1-Hz reference serves as well as one at the IMU rate;
- the body rate over the navigation frame is the gyro's minus the Earth and transport rates,
  ``w_nb = w_ib - C_bn (w_ie + w_en)`` (navjax.earth; docs/facts.md), the curve placement's yaw rate;
- the speed is the reference velocity along the body x axis, the distance its integral (the
  odometer's view of it).

Times are seconds from the first IMU sample the reference covers (the drive's first, where the
reference starts with it), on the profile's convention ``t[i] = (i + 1) dt``, so an outage
placement is "seconds from the drive start".  The IMU rate must be uniform (within 5 %); the part
of the drive outside the reference's span is left out.
"""

from __future__ import annotations

import numpy as np

from navjax import earth
from navjax.errors import NavjaxError

RATE_TOLERANCE = 0.05  # the largest IMU interval may differ from the nominal by this fraction


def _interp(t, tr):
    """lla, v_n, rpy of the reference ``tr`` at the times ``t`` (yaw unwrapped, then wrapped back)."""
    lla = np.column_stack([np.interp(t, tr.t, tr.lla[:, i]) for i in range(3)])
    v_n = np.column_stack([np.interp(t, tr.t, tr.v_n[:, i]) for i in range(3)])
    ang = np.column_stack([tr.rpy[:, 0], tr.rpy[:, 1], np.unwrap(tr.rpy[:, 2])])
    rpy = np.column_stack([np.interp(t, tr.t, ang[:, i]) for i in range(3)])
    rpy[:, 2] = np.angle(np.exp(1j * rpy[:, 2]))
    return lla, v_n, rpy


def imu_rate(folder) -> float:
    """The drive's nominal IMU rate [Hz] (the median interval's, rounded to a whole Hz), checked
    uniform to RATE_TOLERANCE."""
    dt = np.diff(np.asarray(folder.drive.t))
    if dt.size < 2:
        raise NavjaxError("too few IMU samples for a budget along the drive", path=folder.path)
    rate = float(round(1.0 / float(np.median(dt))))
    if rate < 1.0 or np.max(np.abs(dt * rate - 1.0)) > RATE_TOLERANCE:
        raise NavjaxError(f"the budget needs a uniform IMU rate: the intervals run from {dt.min():.4g} to "
                          f"{dt.max():.4g} s (nominal {1.0 / max(rate, 1.0):.4g} s)", path=folder.path)
    return rate


def from_drive(folder):
    """The :class:`navjax.sim.trajectory.Trajectory` of a drive folder with a reference (module
    docstring); a NavjaxError names ``truth.nav`` when there is none, or too little overlap."""
    import jax
    import jax.numpy as jnp

    from navjax import rotations as rot
    from navjax.sim.trajectory import Trajectory

    tr = folder.truth
    if tr is None:
        raise NavjaxError("a budget along a drive needs its reference trajectory", path=folder.path / "truth.nav")
    rate = imu_rate(folder)
    dt = 1.0 / rate
    d = folder.drive
    t_imu = np.asarray(d.t, dtype=np.float64)
    keep = np.flatnonzero((t_imu >= tr.t[0]) & (t_imu <= tr.t[-1]))
    if keep.size < 2 * rate:
        raise NavjaxError("the reference covers less than 2 s of the IMU's span", path=folder.path / "truth.nav")
    keep = np.arange(keep[0], keep[-1] + 1)
    t = t_imu[keep]
    lla, v_n, rpy = _interp(t, tr)
    C_nb = np.asarray(jax.vmap(rot.dcm_from_euler)(rpy))
    w_ie = np.asarray(jax.vmap(earth.omega_ie_n)(lla[:, 0]))
    w_en = np.asarray(jax.vmap(earth.omega_en_n)(lla, v_n))
    dtheta, dvel = np.asarray(d.dtheta)[keep], np.asarray(d.dvel)[keep]
    w_nb = dtheta / np.diff(t_imu, prepend=t_imu[0] - dt)[keep, None] - np.einsum("nji,nj->ni", C_nb, w_ie + w_en)
    speed = np.einsum("nji,nj->ni", C_nb, v_n)[:, 0]  # along the body x axis
    dist = np.cumsum(0.5 * (speed + np.concatenate([speed[:1], speed[:-1]])) * dt)
    # one sample before the first: the reference's first row where it starts with that sample
    lla0, v0, rpy0 = (x[0] for x in _interp(np.array([t[0] - dt]), tr))
    f = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    return Trajectory(
        t=f((np.arange(t.size) + 1.0) * dt), lla=f(lla), v_n=f(v_n), q_nb=jax.vmap(rot.quat_from_euler)(f(rpy)),
        rpy=f(rpy), dtheta=f(dtheta), dvel=f(dvel), speed=f(speed), dist=f(dist), w_nb_b=f(w_nb),
        lla0=f(lla0), v0=f(v0), q0=rot.quat_from_euler(f(rpy0)), rpy0=f(rpy0),
    )


def first_moving_s(vehicle, speed_m_s: float = 0.3) -> float:
    """The first time [s from the drive start] the car moves faster than ``speed_m_s``."""
    s = np.abs(np.asarray(vehicle.speed))
    moving = np.flatnonzero(s > speed_m_s)
    if not moving.size:
        raise NavjaxError(f"the reference never moves faster than {speed_m_s:g} m/s: no outage to study")
    return float(np.asarray(vehicle.t)[moving[0]])
