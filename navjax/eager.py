"""NumPy/float64 twins of the few jax functions the start-up (navjax.startup, navjax.runner.prepare)
evaluates once per drive, outside any compiled program.

Called eagerly, each ``jax.numpy`` operation compiles (and the first time in a process, for
every new shape, really compiles) a tiny XLA program: the start-up used to compile about 50 of
them, 2-3 s of a 1-hour drive's ``prepare``.  These functions compute the same equations in
plain NumPy and Python floats, so the start-up compiles nothing.  Each is the twin of the
function named in its docstring, equation for equation; tests/test_startup_numpy.py checks that
they agree with those to rounding (a few 1e-16 relative; XLA may fuse or reorder a sum).

The strapdown recursion (:func:`mechanize`) is sequential, so it runs as a Python loop on
floats, with the parts that do not depend on the state (the coning and sculling terms) computed
for all samples at once.  The start-up mechanizes a few hundred samples (the carry-back of the
heading from the first 5 m/s to the end of the standstill, and less than one epoch up to the
aligned start), a few milliseconds.
"""

from __future__ import annotations

import math

import numpy as np

from navjax import earth

_A, _E2, _F, _M, _GE, _K, _W = (earth.A, earth.E2, earth.F, earth.M_GRAV, earth.GAMMA_E, earth.K_SOMIGLIANA,
                                earth.OMEGA_IE)


def _radii(lat: float):
    """navjax.earth.radii: (R_N meridian, R_E prime vertical) [m]."""
    s2 = math.sin(lat) ** 2
    w = 1.0 - _E2 * s2
    return _A * (1.0 - _E2) / w**1.5, _A / math.sqrt(w)


def _gravity(lat: float, h: float) -> float:
    """navjax.earth.gravity: Somigliana normal gravity with the height series."""
    s2 = math.sin(lat) ** 2
    g0 = _GE * (1.0 + _K * s2) / math.sqrt(1.0 - _E2 * s2)
    return g0 * (1.0 - 2.0 / _A * (1.0 + _F + _M - 2.0 * _F * s2) * h + 3.0 * h**2 / _A**2)


def dlla_to_ned(dlla, lla) -> np.ndarray:
    """navjax.earth.dlla_to_ned, vectorized over leading axes."""
    dlla, lla = np.asarray(dlla, dtype=np.float64), np.asarray(lla, dtype=np.float64)
    s2 = np.sin(lla[..., 0]) ** 2
    w = 1.0 - _E2 * s2
    R_N, R_E = _A * (1.0 - _E2) / w**1.5, _A / np.sqrt(w)
    h = lla[..., 2]
    return np.stack([dlla[..., 0] * (R_N + h), dlla[..., 1] * (R_E + h) * np.cos(lla[..., 0]), -dlla[..., 2]],
                    axis=-1)


def quat_from_euler(rpy) -> np.ndarray:
    """navjax.rotations.quat_from_euler: q_nb of ZYX Euler angles, unit norm, scalar part >= 0."""
    hr, hp, hy = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
    q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                  cr * cp * sy - sr * sp * cy])
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def dcm_from_euler(rpy) -> np.ndarray:
    """navjax.rotations.dcm_from_euler in NumPy: ``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


def yaw_from_quat(q) -> float:
    """The yaw of navjax.rotations.euler_from_quat: atan2(C[1, 0], C[0, 0]) of C_nb(q)."""
    w, x, y, z = (float(a) for a in q)
    return math.atan2(2 * (x * y + w * z), w * w + x * x - y * y - z * z)


def _cross(a, b):
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _q_rotvec(x: float, y: float, z: float):
    """navjax.rotations.quat_from_rotvec (the series below theta^2 = 1e-12)."""
    t2 = x * x + y * y + z * z
    if t2 < 1e-12:
        s, c = 0.5 - t2 / 48.0, 1.0 - t2 / 8.0
    else:
        t = math.sqrt(t2)
        s, c = math.sin(0.5 * t) / t, math.cos(0.5 * t)
    return c, s * x, s * y, s * z


def _qmul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - (px * qx + py * qy + pz * qz),
            pw * qx + qw * px + (py * qz - pz * qy),
            pw * qy + qw * py + (pz * qx - px * qz),
            pw * qz + qw * pz + (px * qy - py * qx))


def mechanize(lla, v_n, q_nb, dtheta, dvel, dt):
    """navjax.ins.mechanize from zero previous increments, returning only the last state:
    (lla (3,), v_n (3,), q_nb (4,)) as NumPy arrays.  ``dt`` is a scalar or (N,)."""
    dtheta = np.asarray(dtheta, dtype=np.float64).reshape(-1, 3)
    dvel = np.asarray(dvel, dtype=np.float64).reshape(-1, 3)
    n = len(dtheta)
    dts = np.broadcast_to(np.asarray(dt, dtype=np.float64), (n,))
    # the state-free terms for every sample at once: sculling and coning with the previous increments
    dth_prev = np.vstack([np.zeros((1, 3)), dtheta[:-1]])
    dv_prev = np.vstack([np.zeros((1, 3)), dvel[:-1]])
    dv_b = dvel + 0.5 * _cross(dtheta, dvel) + (_cross(dth_prev, dvel) + _cross(dv_prev, dtheta)) / 12.0
    phi_b = dtheta + _cross(dth_prev, dtheta) / 12.0
    lat, lon, h = (float(a) for a in lla)
    vn, ve, vd = (float(a) for a in v_n)
    q = tuple(float(a) for a in q_nb)
    for k in range(n):
        dt = float(dts[k])
        w, x, y, z = q
        bx, by, bz = (float(a) for a in dv_b[k])
        # C_nb(q) @ dv_b
        cx = (w * w + x * x - y * y - z * z) * bx + 2 * (x * y - w * z) * by + 2 * (x * z + w * y) * bz
        cy = 2 * (x * y + w * z) * bx + (w * w - x * x + y * y - z * z) * by + 2 * (y * z - w * x) * bz
        cz = 2 * (x * z - w * y) * bx + 2 * (y * z + w * x) * by + (w * w - x * x - y * y + z * z) * bz

        def rates(la, hh, un, ue, ud):  # earth.lla_rate
            R_N, R_E = _radii(la)
            return un / (R_N + hh), ue / ((R_E + hh) * math.cos(la)), -ud

        def increment(la, hh, un, ue, ud):  # ins._velocity_increment at the midpoint (la, hh), (un, ue, ud)
            R_N, R_E = _radii(la)
            ie_n, ie_d = _W * math.cos(la), -_W * math.sin(la)
            en_n, en_e, en_d = ue / (R_E + hh), -un / (R_N + hh), -ue * math.tan(la) / (R_E + hh)
            zn, ze, zd = (ie_n + en_n) * dt, en_e * dt, (ie_d + en_d) * dt
            # (I - 1/2 [zeta x]) C dv_b
            fn = cx - 0.5 * (ze * cz - zd * cy)
            fe = cy - 0.5 * (zd * cx - zn * cz)
            fd = cz - 0.5 * (zn * cy - ze * cx)
            an, ae, ad = 2.0 * ie_n + en_n, en_e, 2.0 * ie_d + en_d  # 2 w_ie + w_en
            g = _gravity(la, hh)
            return (fn - (ae * ud - ad * ue) * dt, fe - (ad * un - an * ud) * dt,
                    fd + (g - (an * ue - ae * un)) * dt)

        r0 = rates(lat, h, vn, ve, vd)
        la_h, h_h = lat + 0.5 * r0[0] * dt, h + 0.5 * r0[2] * dt
        d = increment(la_h, h_h, vn, ve, vd)
        pn, pe, pd = vn + d[0], ve + d[1], vd + d[2]  # predicted velocity
        mn, me, md = 0.5 * (vn + pn), 0.5 * (ve + pe), 0.5 * (vd + pd)
        r1 = rates(lat, h, mn, me, md)
        d = increment(lat + 0.5 * r1[0] * dt, h + 0.5 * r1[2] * dt, mn, me, md)
        vn1, ve1, vd1 = vn + d[0], ve + d[1], vd + d[2]
        mn, me, md = 0.5 * (vn + vn1), 0.5 * (ve + ve1), 0.5 * (vd + vd1)
        r2 = rates(lat, h, mn, me, md)
        la_m, lo_m, h_m = lat + 0.5 * r2[0] * dt, lon + 0.5 * r2[1] * dt, h + 0.5 * r2[2] * dt
        r3 = rates(la_m, h_m, mn, me, md)
        lat1, lon1, h1 = lat + r3[0] * dt, lon + r3[1] * dt, h + r3[2] * dt
        # attitude: navigation-frame rotation at the midpoint, body rotation with coning
        la_m, h_m = 0.5 * (lat + lat1), 0.5 * (h + h1)
        R_N, R_E = _radii(la_m)
        zn = (_W * math.cos(la_m) + me / (R_E + h_m)) * dt
        ze = (-mn / (R_N + h_m)) * dt
        zd = (-_W * math.sin(la_m) - me * math.tan(la_m) / (R_E + h_m)) * dt
        px, py, pz = (float(a) for a in phi_b[k])
        q = _qmul(_qmul(_q_rotvec(-zn, -ze, -zd), q), _q_rotvec(px, py, pz))
        nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        q = (q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq)
        lat, lon, h, vn, ve, vd = lat1, lon1, h1, vn1, ve1, vd1
    return np.array([lat, lon, h]), np.array([vn, ve, vd]), np.array(q)
