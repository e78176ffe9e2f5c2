"""Rotations: quaternions (scalar first), DCMs, ZYX Euler angles and rotation vectors.

A quaternion ``q_ab`` and the DCM ``C_ab`` both map vectors from frame b to frame a.
Composition: ``q_ac = quat_mul(q_ab, q_bc)``.  Euler angles are ZYX (yaw, then pitch, then roll):
``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``.  Every function works on a single rotation; use
``jax.vmap`` for batches.  Small-angle branches use Taylor series so that gradients stay finite
at zero rotation.
"""

import math

import jax.numpy as jnp


def skew(v):
    """Cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    z = 0.0 * v[0]
    return jnp.array([[z, -v[2], v[1]], [v[2], z, -v[0]], [-v[1], v[0], z]])


def quat_mul(p, q):
    """Hamilton product ``p * q`` (scalar first)."""
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    w = pw * qw - jnp.dot(pv, qv)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w[None], v])


def quat_conj(q):
    """Conjugate (the inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q):
    """Scale to unit norm and choose the sign with a non-negative scalar part."""
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0.0, -q, q)


def quat_rotate(q, v):
    """Rotate vector ``v`` by unit quaternion ``q`` (= ``dcm_from_quat(q) @ v``)."""
    qv = q[1:]
    t = 2.0 * jnp.cross(qv, v)
    return v + q[0] * t + jnp.cross(qv, t)


def _sinc_half(theta2):
    """sin(theta/2)/theta and cos(theta/2) from theta^2, with a series near zero."""
    theta = jnp.sqrt(jnp.where(theta2 < 1e-12, 1.0, theta2))
    small = theta2 < 1e-12
    s = jnp.where(small, 0.5 - theta2 / 48.0, jnp.sin(0.5 * theta) / theta)
    c = jnp.where(small, 1.0 - theta2 / 8.0, jnp.cos(0.5 * theta))
    return s, c


def quat_from_rotvec(phi):
    """Quaternion of the rotation vector ``phi`` (axis times angle) [rad]."""
    s, c = _sinc_half(jnp.dot(phi, phi))
    return jnp.concatenate([c[None], s * phi])


_SIN_SERIES = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(15))  # sin(x)/x in x^2
_COS_SERIES = tuple((-1) ** k / math.factorial(2 * k) for k in range(15))  # cos(x) in x^2


def _horner(x, coef):
    r = coef[-1]
    for a in coef[-2::-1]:
        r = r * x + a
    return r


def quat_from_rotvec_series(phi):
    """:func:`quat_from_rotvec` by the series of sin(x)/x and cos(x) in x^2 = theta^2/4, to
    x^28: the same to rounding for angles up to 2 pi (the last term is 3e-18 there), without a
    sin or cos (XLA's CPU backend computes f64 sin one element at a time).  For the strapdown's
    per-sample rotations, which are far smaller; beyond 2 pi it is still a rotation after
    normalizing, but not this one."""
    x2 = 0.25 * jnp.dot(phi, phi)
    return jnp.concatenate([_horner(x2, _COS_SERIES)[None], 0.5 * _horner(x2, _SIN_SERIES) * phi])


def rotvec_from_quat(q):
    """Rotation vector of a unit quaternion, angle in [0, pi]."""
    q = jnp.where(q[0] < 0.0, -q, q)
    n2 = jnp.dot(q[1:], q[1:])
    n = jnp.sqrt(jnp.where(n2 < 1e-24, 1.0, n2))
    angle = 2.0 * jnp.arctan2(n, q[0])
    scale = jnp.where(n2 < 1e-24, 2.0 / q[0] * (1.0 - n2 / (3.0 * q[0] ** 2)), angle / n)
    return scale * q[1:]


def dcm_from_quat(q):
    """DCM ``C_ab`` of the unit quaternion ``q_ab``."""
    w, x, y, z = q
    return jnp.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def quat_from_dcm(C):
    """Unit quaternion of an orthonormal DCM (Shepperd's method, branch-free selection)."""
    tr = jnp.trace(C)
    cands = jnp.array(
        [
            [1.0 + tr, C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]],
            [C[2, 1] - C[1, 2], 1.0 + 2 * C[0, 0] - tr, C[0, 1] + C[1, 0], C[0, 2] + C[2, 0]],
            [C[0, 2] - C[2, 0], C[0, 1] + C[1, 0], 1.0 + 2 * C[1, 1] - tr, C[1, 2] + C[2, 1]],
            [C[1, 0] - C[0, 1], C[0, 2] + C[2, 0], C[1, 2] + C[2, 1], 1.0 + 2 * C[2, 2] - tr],
        ]
    )
    i = jnp.argmax(jnp.array([tr, C[0, 0], C[1, 1], C[2, 2]]))
    q = cands[i]
    return quat_normalize(q)


def dcm_from_euler(rpy):
    """``C_nb = Rz(yaw) Ry(pitch) Rx(roll)`` from ``rpy = [roll, pitch, yaw]`` [rad]."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p), jnp.cos(y), jnp.sin(y)
    return jnp.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def euler_from_dcm(C):
    """``[roll, pitch, yaw]`` of ``C_nb``; yaw in (-pi, pi], pitch in [-pi/2, pi/2]."""
    pitch = jnp.arctan2(-C[2, 0], jnp.hypot(C[2, 1], C[2, 2]))
    yaw = jnp.arctan2(C[1, 0], C[0, 0])
    # Roll from the second row of Rz(yaw)^T C = Ry(pitch) Rx(roll), i.e. [0, cos roll, -sin roll].
    # Away from gimbal lock this equals atan2(C[2, 1], C[2, 2]); near pitch = +-pi/2, where that
    # pair and the yaw pair both shrink to rounding noise, it picks the roll that goes with the
    # yaw actually found, so that dcm_from_euler(euler_from_dcm(C)) == C stays exact.
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    roll = jnp.arctan2(sy * C[0, 2] - cy * C[1, 2], cy * C[1, 1] - sy * C[0, 1])
    return jnp.stack([roll, pitch, yaw])


def quat_from_euler(rpy):
    """Quaternion ``q_nb`` of ZYX Euler angles ``[roll, pitch, yaw]``."""
    hr, hp, hy = 0.5 * rpy[0], 0.5 * rpy[1], 0.5 * rpy[2]
    cr, sr, cp, sp, cy, sy = jnp.cos(hr), jnp.sin(hr), jnp.cos(hp), jnp.sin(hp), jnp.cos(hy), jnp.sin(hy)
    q = jnp.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return quat_normalize(q)


def euler_from_quat(q):
    """ZYX Euler angles ``[roll, pitch, yaw]`` of ``q_nb``."""
    return euler_from_dcm(dcm_from_quat(q))


def dcm_from_rotvec(phi):
    """DCM of a rotation vector (Rodrigues)."""
    return dcm_from_quat(quat_from_rotvec(phi))


def wrap_angle(a):
    """Wrap an angle to (-pi, pi]."""
    w = jnp.arctan2(jnp.sin(a), jnp.cos(a))
    # atan2 returns -pi for sin(a) == -0.0 or a tiny negative sin (e.g. a = -pi); map it to +pi.
    return jnp.where(w <= -jnp.pi, w + 2.0 * jnp.pi, w)
