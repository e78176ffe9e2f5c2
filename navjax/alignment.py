"""Coarse alignment: leveling, gyrocompassing, heading from GNSS velocity, initial height.

At standstill the accelerometers measure the reaction to gravity, f^b = C_bn [0, 0, -g], so
    roll  = atan2(-f_y, -f_z),   pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))      (Groves eq. 5.101)
and the gyros measure the Earth rate, w^b = C_bn w_ie^n; after removing roll and pitch the
horizontal components give the heading, yaw = atan2(-w_y^h, w_x^h)          (Groves eq. 5.103).
MEMS gyros (noise ~0.03 deg/s/sqrt(Hz), bias ~0.1 deg/s) cannot see the 0.004 deg/s Earth rate,
so for them the heading comes from GNSS velocity once the vehicle moves: yaw = atan2(v_E, v_N).
"""

import jax.numpy as jnp

from navjax.arrays import array_module
from navjax.rotations import dcm_from_euler


def level(f_b_mean):
    """Roll and pitch [rad] from the mean specific force [m/s^2] (or mean dvel / dt) at rest."""
    xp = array_module(f_b_mean)
    fx, fy, fz = f_b_mean[0], f_b_mean[1], f_b_mean[2]
    roll = xp.arctan2(-fy, -fz)
    pitch = xp.arctan2(fx, xp.hypot(fy, fz))
    return roll, pitch


def gyrocompass(w_b_mean, roll, pitch):
    """Yaw [rad] from the mean angular rate at rest (needs gyros well below the Earth rate)."""
    C_hb = dcm_from_euler(jnp.stack([roll, pitch, 0.0 * roll]))  # body -> level frame
    w_h = C_hb @ w_b_mean
    return jnp.arctan2(-w_h[1], w_h[0])


def heading_from_velocity(v_n):
    """Yaw [rad] of the horizontal GNSS velocity (course over ground), valid when moving forward.

    ``v_n`` is one velocity (3,) or a window of epochs (k, 3) on a straight stretch, whose mean is
    used: the heading noise is sigma_v / (speed sqrt(k)).
    """
    xp = array_module(v_n)
    v = xp.mean(xp.atleast_2d(v_n), axis=0)
    return xp.arctan2(v[1], v[0])


def static_mean(dtheta, dvel, dt_total):
    """Mean angular rate and specific force over a window of increments (N,3) spanning dt_total s."""
    xp = array_module(dtheta)
    return xp.sum(dtheta, axis=0) / dt_total, xp.sum(dvel, axis=0) / dt_total
