"""An independent plain-NumPy, per-sample reference of the navjax closed-loop 19(+1)-state filter,
with the optional state blocks of :class:`navjax.states.Layout`.

This file re-implements :func:`navjax.filter.run` from the equations written in the module
docstrings of navjax (``ins``, ``error_model``, ``measurements``, ``kalman``, ``filter``,
``earth``, ``states``), with no JAX inside: Python loops over epochs and IMU samples, NumPy for
the small vectors and matrices, :mod:`math` for the scalars.  It is the yardstick the jit-compiled
``lax.scan`` is checked against (``tests/test_numpy_reference.py``) and the baseline of the
speed benchmark (:func:`time_numpy_reference`).  navjax is imported only for the WGS84
constants and, in the timing helper, for the input preparation.

States (``navjax/states.py``): the 20 base states ``dr, dv, phi, b_a, b_g, K_xo, dpsi, dtheta,
K_zb, b_h``, then optionally the IMU scale-factor errors ``s_a, s_g`` (states 20-25, the
``imu_scale`` block) and the Gauss-Markov GNSS position error ``e`` (NED, the last 3, the
``gnss_gm`` block).  The layout is the one of the arrays' size (20, 23, 26 or 29 states, as
``navjax.states.layout_of_size``) or given as ``layout``; the first 20 or 26 ("core") states
are discretized together, the Gauss-Markov block exactly on its own.

Per epoch of K IMU samples, cut at the odometer's sample ``s`` (the last sample if none) into
the segments ``[0, s]`` and ``(s, K)``:

1. per sample with ``dt > 0`` (padding samples, ``dt == 0``, leave the state untouched): the
   increments compensated by the current bias estimates ``dth_c = dth - b_g dt``,
   ``dv_c = dv - b_a dt`` (with ``imu_scale`` then divided elementwise by ``1 + s_g``,
   ``1 + s_a``), one strapdown step (predictor-corrector midpoint; sculling and coning
   with the previous compensated increments); per segment the sums ``sum C_nb(k-1) dv_c``,
   ``sum C_nb(k-1) dt`` and ``sum v_k dt`` (with ``imu_scale`` also ``sum C_nb(k-1) diag(dv_c)``
   and ``sum C_nb(k-1) diag(dth_c)``); the navigation state (and ``w_ib = dth_c / dt``)
   latched at each sensor's sample; the IMU faults of navjax/filter.py: a raw increment x with
   ``|x| >= IMU_RANGE_FRACTION range dt`` on an axis (or flagged ``1``, a clip run, in
   ``epochs.imu_flag``) is saturated: the n-th of a run (n = its length in seconds over dt)
   keeps x with the error variance ``(2n - 1) x^2`` while the run is at most ``IMU_HOLD_S``
   long, later ones are replaced by the last unsaturated rate times dt with ``x^2``; a replaced
   spike (flag ``2``) has ``(IMU_SPIKE dt)^2``; per segment ``Q_x = diag(sum C_nb(k-1) diag(var_a) C_nb(k-1)^T,
   sum C_nb(k-1) diag(var_g) C_nb(k-1)^T)`` over the velocity and attitude errors;
2. per segment F at its means (``lla`` the segment-end position), masked to the configuration's
   states, with the normal-gravity gradient taken analytically from the Somigliana formula;
   with ``imu_scale`` the columns ``F[dv, s_a] = mean C_nb diag(f_b)`` and
   ``F[phi, s_g] = -mean C_nb diag(w_b)`` (navjax/error_model.py); the core ``Phi, Qd`` by the
   third-order series over ``T / 16`` and four doublings; with ``gnss_gm`` the block
   ``Phi = exp(-T / tau) I``, ``Qd = sigma^2 (1 - exp(-2 T / tau)) diag(gnss_scale^2)`` (the
   epoch's DOP factors N, E, D) beside it, block-diagonal; a segment with flagged IMU samples
   then adds ``Phi[:, v:phi] Q_x Phi[:, v:phi]^T`` to its Qd (the errors put at its start);
3. the stacked measurement (GNSS position 3, GNSS velocity 3, odometer + NHC 3, barometer 1
   rows; with ``imu_scale`` the GNSS velocity rows see the gyro scale error through the lever
   arm, ``H[vel, s_g] = -C_nb [l_b x] diag(w_ib)``; with ``gnss_gm`` the GNSS position rows get
   ``z + e_prior`` and ``H[pos, e] = -I``, where ``e_prior = e_hat exp(-T_epoch / tau)`` is the
   carried estimate decayed over the epoch, ``T_epoch = sum dt``; the odometer's scale-factor
   columns at the reading the INS predicts, ``(C_bn v + w x l)_x / (1 + K_xo)``, the barometer's at
   the last reading carried to this one by the mechanized height change over ``1 + K_zb`` (the
   reading itself before the first); their raw noise times ``1 + K``) and row masks (sensor present,
   used by the configuration, GNSS outside the outage windows ``[a, b)``); then two stages:
   A propagates P to the odometer sample and applies the odometer rows, B carries the
   correction ``dx`` and P to the epoch end (``dx <- Phi dx``) and applies the GNSS and
   barometer rows with the innovation ``z - H dx``; in each stage a chi-square gate per sensor
   on the prior NIS and one masked Joseph update through a single Cholesky factor that also
   gives the log-likelihood;
4. closed-loop feedback of the summed correction into the navigation state and the sensor
   estimates (``s_a += dx[s_a]``, ``s_g += dx[s_g]``, ``e_hat = e_prior + dx[e]``); with
   ``gnss_gm``, an epoch whose GNSS position was gated adds ``jump^2 gnss_scale^2`` to the
   variance of e (after the epoch's outputs are recorded).  A block's log-density counts where
   it is gated; the GNSS position (with ``gnss_gm``) and the GNSS velocity (with a nonzero
   outlier sigma) count by their two-hypothesis mixture instead of the Gaussian.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from navjax.earth import (  # WGS84 constants only
    A as _A,
    E2 as _E2,
    F as _FLAT,
    GAMMA_E as _GAMMA_E,
    K_SOMIGLIANA as _K_SOM,
    M_GRAV as _M_GRAV,
    OMEGA_IE as _OMEGA_IE,
)

LOG_2PI = math.log(2.0 * math.pi)
N_STATES = 20  # the base states; the optional blocks follow them
N_ROWS = 10
SA, SG = slice(20, 23), slice(23, 26)  # IMU scale-factor errors (imu_scale), after the base states
# rows of the stacked measurement, per sensor (navjax.inputs.ROWS)
SENSOR_ROWS = ((0, 3), (3, 6), (6, 9), (9, 10))  # gnss_pos, gnss_vel, odo (+NHC), baro
I3 = np.eye(3)


class Layout(NamedTuple):
    """Which optional blocks the filter carries (the fields of navjax.states.Layout)."""

    imu_scale: bool = False
    gnss_gm: bool = False

    @property
    def n_core(self) -> int:
        return N_STATES + (6 if self.imu_scale else 0)

    @property
    def n(self) -> int:
        return self.n_core + (3 if self.gnss_gm else 0)

    @property
    def GM(self) -> slice:
        return slice(self.n_core, self.n_core + 3)


def layout_of_size(n: int) -> Layout:
    """The layout of ``n`` states (20, 23, 26, 29 are distinct)."""
    for lay in (Layout(False, False), Layout(False, True), Layout(True, False), Layout(True, True)):
        if lay.n == n:
            return lay
    raise ValueError(f"no state layout has {n} states")


# ------------------------------------------------------------------------------------ helpers


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _dcm(q):
    """C_nb of a scalar-first unit quaternion q_nb."""
    w, x, y, z = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def _qmul(p, q):
    """Hamilton product p * q, scalar first."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + qw * px + py * qz - pz * qy,
            pw * qy + qw * py + pz * qx - px * qz,
            pw * qz + qw * pz + px * qy - py * qx,
        ]
    )


def _q_rotvec(phi):
    """Quaternion of a rotation vector; the series below theta^2 = 1e-12 as in navjax.rotations."""
    t2 = float(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if t2 < 1e-12:
        s, c = 0.5 - t2 / 48.0, 1.0 - t2 / 8.0
    else:
        t = math.sqrt(t2)
        s, c = math.sin(0.5 * t) / t, math.cos(0.5 * t)
    return np.array([c, s * phi[0], s * phi[1], s * phi[2]])


def _radii(lat):
    """Meridian R_M and prime-vertical R_N radii [m]."""
    s2 = math.sin(lat) ** 2
    w = 1.0 - _E2 * s2
    return _A * (1.0 - _E2) / w**1.5, _A / math.sqrt(w)


def _gamma(lat, h):
    """Somigliana normal gravity with the height series."""
    s2 = math.sin(lat) ** 2
    g0 = _GAMMA_E * (1.0 + _K_SOM * s2) / math.sqrt(1.0 - _E2 * s2)
    return g0 * (1.0 - 2.0 / _A * (1.0 + _FLAT + _M_GRAV - 2.0 * _FLAT * s2) * h + 3.0 * h * h / _A**2)


def _gamma_gradient(lat, h):
    """d gamma / d lat and d gamma / d h of :func:`_gamma`, analytically.

    With s2 = sin^2 lat, w = 1 - e^2 s2, g0 = gamma_e (1 + k s2) / sqrt(w),
    B = 1 - 2/a (1 + f + m - 2 f s2) h + 3 h^2 / a^2, gamma = g0 B:
        d g0 / d s2 = gamma_e [k / sqrt(w) + (1 + k s2) e^2 / (2 w^1.5)],  d B / d s2 = 4 f h / a,
        d gamma / d lat = sin(2 lat) (g0' B + g0 4 f h / a),
        d gamma / d h   = g0 (-2/a (1 + f + m - 2 f s2) + 6 h / a^2).
    """
    s2 = math.sin(lat) ** 2
    w = 1.0 - _E2 * s2
    g0 = _GAMMA_E * (1.0 + _K_SOM * s2) / math.sqrt(w)
    dg0 = _GAMMA_E * (_K_SOM / math.sqrt(w) + (1.0 + _K_SOM * s2) * 0.5 * _E2 / w**1.5)
    c1 = 1.0 + _FLAT + _M_GRAV - 2.0 * _FLAT * s2
    B = 1.0 - 2.0 / _A * c1 * h + 3.0 * h * h / _A**2
    dB = 4.0 * _FLAT * h / _A
    dlat = math.sin(2.0 * lat) * (dg0 * B + g0 * dB)
    dh = g0 * (-2.0 / _A * c1 + 6.0 * h / _A**2)
    return dlat, dh


def _w_ie(lat):
    return np.array([_OMEGA_IE * math.cos(lat), 0.0, -_OMEGA_IE * math.sin(lat)])


def _w_en(lla, v):
    lat, h = lla[0], lla[2]
    R_M, R_N = _radii(lat)
    return np.array([v[1] / (R_N + h), -v[0] / (R_M + h), -v[1] * math.tan(lat) / (R_N + h)])


def _lla_rate(lla, v):
    lat, h = lla[0], lla[2]
    R_M, R_N = _radii(lat)
    return np.array([v[0] / (R_M + h), v[1] / ((R_N + h) * math.cos(lat)), -v[2]])


def _dlla_to_ned(dlla, lla):
    R_M, R_N = _radii(lla[0])
    h = lla[2]
    return np.array([dlla[0] * (R_M + h), dlla[1] * (R_N + h) * math.cos(lla[0]), -dlla[2]])


def _ned_to_dlla(dr, lla):
    R_M, R_N = _radii(lla[0])
    h = lla[2]
    return np.array([dr[0] / (R_M + h), dr[1] / ((R_N + h) * math.cos(lla[0])), -dr[2]])


def _euler(C):
    """[roll, pitch, yaw] of C_nb (ZYX), the gimbal-lock-safe roll of navjax.rotations."""
    pitch = math.atan2(-C[2, 0], math.hypot(C[2, 1], C[2, 2]))
    yaw = math.atan2(C[1, 0], C[0, 0])
    cy, sy = math.cos(yaw), math.sin(yaw)
    roll = math.atan2(sy * C[0, 2] - cy * C[1, 2], cy * C[1, 1] - sy * C[0, 1])
    return np.array([roll, pitch, yaw])


def _forward(L, b):
    """Solve L x = b (L lower triangular), b a vector or a matrix of columns."""
    x = np.array(b, dtype=np.float64, copy=True)
    for i in range(L.shape[0]):
        x[i] = (x[i] - L[i, :i] @ x[:i]) / L[i, i]
    return x


def _backward(U, b):
    """Solve U x = b (U upper triangular)."""
    x = np.array(b, dtype=np.float64, copy=True)
    n = U.shape[0]
    for i in range(n - 1, -1, -1):
        x[i] = (x[i] - U[i, i + 1 :] @ x[i + 1 :]) / U[i, i]
    return x


# ---------------------------------------------------------------------------- mechanization


def mech_step(lla, v, q, dth_prev, dv_prev, dth, dv, dt):
    """One strapdown step t[k-1] -> t[k] (navjax.ins docstring); returns (lla, v, q)."""
    C = _dcm(q)
    # sculling-corrected specific-force increment in body axes, then in n at t[k-1]
    dv_b = dv + 0.5 * _cross(dth, dv) + (_cross(dth_prev, dv) + _cross(dv_prev, dth)) / 12.0
    Cdv = C @ dv_b

    def increment(lla_mid, v_mid):
        w_ie = _w_ie(lla_mid[0])
        w_en = _w_en(lla_mid, v_mid)
        zeta = (w_ie + w_en) * dt
        dv_f = Cdv - 0.5 * _cross(zeta, Cdv)  # (I - 1/2 [zeta x]) C dv_b
        g = np.array([0.0, 0.0, _gamma(lla_mid[0], lla_mid[2])])
        return dv_f + (g - _cross(2.0 * w_ie + w_en, v_mid)) * dt

    # predictor: midpoint from the old velocity
    lla_half = lla + 0.5 * _lla_rate(lla, v) * dt
    v_pred = v + increment(lla_half, v)
    # corrector: midpoint from the predicted velocity
    v_mid = 0.5 * (v + v_pred)
    lla_mid = lla + 0.5 * _lla_rate(lla, v_mid) * dt
    v_new = v + increment(lla_mid, v_mid)
    # position with the corrected midpoint velocity
    v_mid = 0.5 * (v + v_new)
    lla_mid = lla + 0.5 * _lla_rate(lla, v_mid) * dt
    lla_new = lla + _lla_rate(lla_mid, v_mid) * dt
    # attitude: n-frame rotation at the midpoint, body rotation with coning
    lla_mid = 0.5 * (lla + lla_new)
    zeta = (_w_ie(lla_mid[0]) + _w_en(lla_mid, v_mid)) * dt
    phi_b = dth + _cross(dth_prev, dth) / 12.0
    q_new = _qmul(_qmul(_q_rotvec(-zeta), q), _q_rotvec(phi_b))
    q_new = q_new / math.sqrt(float(q_new @ q_new))
    return lla_new, v_new, q_new


# ----------------------------------------------------------------------------- error model


def system_matrix(lla, v, C_nb, f_n, C_fb=None, C_wb=None):
    """Continuous-time F of navjax.error_model, every block written out: 20 x 20, or 26 x 26
    with the scale-factor columns ``F[dv, s_a] = C_fb``, ``F[phi, s_g] = -C_wb`` (the means of
    C_nb diag(f_b) and C_nb diag(w_b)) when those are given."""
    lat, h = lla[0], lla[2]
    R_M, R_N = _radii(lat)
    rmh, rnh = R_M + h, R_N + h
    s, c, t = math.sin(lat), math.cos(lat), math.tan(lat)
    w = _OMEGA_IE
    dg_dlat, dg_dh = _gamma_gradient(lat, h)
    vN, vE, vD = v
    n = N_STATES if C_fb is None else N_STATES + 6
    F = np.zeros((n, n))
    F[0:3, 0:3] = [
        [-vD / rmh, 0.0, vN / rmh],
        [vE * t / rnh, -(vD + vN * t) / rnh, vE / rnh],
        [0.0, 0.0, 0.0],
    ]
    F[0:3, 3:6] = I3
    F[3:6, 0:3] = [
        [-2 * vE * w * c / rmh - vE**2 / (rmh * rnh * c**2), 0.0, vN * vD / rmh**2 - vE**2 * t / rnh**2],
        [2 * w * (vN * c - vD * s) / rmh + vN * vE / (rmh * rnh * c**2), 0.0, (vE * vD + vN * vE * t) / rnh**2],
        [2 * w * vE * s / rmh + dg_dlat / rmh, 0.0, -(vE**2) / rnh**2 - vN**2 / rmh**2 - dg_dh],
    ]
    F[3:6, 3:6] = [
        [vD / rmh, -2 * (w * s + vE * t / rnh), vN / rmh],
        [2 * w * s + vE * t / rnh, (vD + vN * t) / rnh, 2 * w * c + vE / rnh],
        [-2 * vN / rmh, -2 * (w * c + vE / rnh), 0.0],
    ]
    F[3:6, 6:9] = _skew(f_n)
    F[3:6, 9:12] = C_nb
    F[6:9, 0:3] = [
        [-w * s / rmh, 0.0, vE / rnh**2],
        [0.0, 0.0, -vN / rmh**2],
        [-w * c / rmh - vE / (rmh * rnh * c**2), 0.0, -vE * t / rnh**2],
    ]
    F[6:9, 3:6] = [[0.0, 1.0 / rnh, 0.0], [-1.0 / rmh, 0.0, 0.0], [0.0, -t / rnh, 0.0]]
    w_in = _w_ie(lat) + _w_en(lla, v)
    F[6:9, 6:9] = -_skew(w_in)
    F[6:9, 12:15] = -C_nb
    if C_fb is not None:
        F[3:6, SA] = C_fb
        F[6:9, SG] = -C_wb
    return F


def noise_psd(proc):
    """Diagonal of Q (20,): zeros for position, then vrw^2, arw^2, bias and sensor random walks."""
    f = lambda name: float(np.asarray(getattr(proc, name)))  # noqa: E731
    return np.array(
        [0.0] * 3 + [f("vrw") ** 2] * 3 + [f("arw") ** 2] * 3 + [f("ba_rw") ** 2] * 3 + [f("bg_rw") ** 2] * 3
        + [f("kxo_rw") ** 2, f("mis_rw") ** 2, f("mis_rw") ** 2, f("kzb_rw") ** 2, f("bh_rw") ** 2]
    )


def discretize(F, q_diag, T, squarings=4):
    """Phi, Qd: third-order series over T / 2^s, then s doublings (scaling and squaring)."""
    t = T / 2**squarings
    Q = np.diag(q_diag)
    FT = F * t
    FT2 = FT @ FT
    Phi = np.eye(F.shape[0]) + FT + FT2 / 2 + FT2 @ FT / 6
    FQ = F @ Q
    F2Q = F @ FQ
    Qd = Q * t + (FQ + FQ.T) * (t**2 / 2) + (F2Q + F2Q.T + 2.0 * FQ @ F.T) * (t**3 / 6)
    for _ in range(squarings):
        Qd = Phi @ Qd @ Phi.T + Qd
        Phi = Phi @ Phi
    return Phi, Qd


# ----------------------------------------------------------------------------- measurements


def _stack(lat_g, lat_o, lat_b, ep, k, start_h0, lever_b, odo_est, k_zb, b_h, noise, layout=Layout(), e_prior=None,
           a_odo=np.zeros(3), dh_lin=None):
    """Stacked (z, H, R) of the epoch (10 rows, ``layout.n`` columns), from the latched states;
    ``e_prior`` is the GNSS error estimate at the fix (``layout.gnss_gm``), ``a_odo`` the body
    acceleration over the epoch's first segment (the odometer rows' dynamic noise)."""
    z = np.zeros(N_ROWS)
    H = np.zeros((N_ROWS, layout.n))
    Rd = np.zeros(N_ROWS)
    # GNSS position, compensated for the fix age and the lever arm
    lla, v, q, w_ib = lat_g
    C = _dcm(q)
    lever_n = C @ lever_b
    z[0:3] = _dlla_to_ned(lla - ep["gnss_lla"][k], lla) - v * ep["gnss_age"][k] + lever_n
    H[0:3, 0:3] = I3
    H[0:3, 3:6] = -ep["gnss_age"][k] * I3
    H[0:3, 6:9] = _skew(lever_n)
    sig = np.array([noise["gnss_pos_h"], noise["gnss_pos_h"], noise["gnss_pos_v"]]) * ep["gnss_scale"][k]
    Rd[0:3] = sig**2
    # GNSS velocity: antenna velocity from the body rate relative to the Earth
    w_eb = w_ib - C.T @ _w_ie(lla[0])
    v_lever_n = C @ _cross(w_eb, lever_b)
    z[3:6] = v + v_lever_n - ep["gnss_vel"][k]
    H[3:6, 3:6] = I3
    H[3:6, 6:9] = _skew(v_lever_n)
    H[3:6, 12:15] = -C @ _skew(lever_b)
    if layout.imu_scale:  # w_ib_hat - w_ib = diag(w_ib) ds_g
        H[3:6, SG] = -C @ _skew(lever_b) @ np.diag(w_ib)
    if layout.gnss_gm:  # y = truth + e + white, so z + e_hat = dr - (e - e_hat) - white
        z[0:3] += e_prior
        H[0:3, layout.GM] = -I3
    s_vel = noise["gnss_vel"]  # N, E; the vertical its own where given
    s_vel_d = noise["gnss_vel_v"] if noise["gnss_vel_v"] > 0 else s_vel
    Rd[3:6] = (np.array([s_vel, s_vel, s_vel_d]) * ep["gnss_vel_scale"][k]) ** 2
    # odometer speed and the two non-holonomic rows, body axes
    lla_o, v, q, w_o = lat_o
    C_bn = _dcm(q).T
    v_xo = ep["odo_speed"][k]
    k_xo, dpsi, dtheta = odo_est
    # the odometer point sits at the lever arm l_o from the IMU: it moves with C_bn v + w_eb x l_o
    l_o = noise["odo_lever_b"]
    w_eb_o = w_o - C_bn @ _w_ie(lla_o[0])
    z[6:9] = C_bn @ v + _cross(w_eb_o, l_o) - (1.0 + k_xo) * v_xo * np.array([1.0, dpsi, -dtheta])
    H[6:9, 3:6] = C_bn
    H[6:9, 6:9] = -C_bn @ _skew(v)
    H[6:9, 12:15] = -_skew(l_o)
    if layout.imu_scale:
        H[6:9, SG] = -_skew(l_o) @ np.diag(w_o)
    # the scale-factor columns at the reading the state predicts, not at the noisy reading
    v_xo_pred = (C_bn @ v + _cross(w_eb_o, l_o))[0] / (1.0 + k_xo)
    H[6:9, 15:18] = v_xo_pred * np.array([[1.0, 0.0, 0.0], [dpsi, 1.0 + k_xo, 0.0], [-dtheta, 0.0, -(1.0 + k_xo)]])
    Rd[6:9] = [((1.0 + k_xo) * noise["odo_speed"]) ** 2, noise["odo_nhc"] ** 2, noise["odo_nhc"] ** 2]
    # barometer height with its scale-factor estimate (the column at dh_lin, the last reading carried)
    lla = lat_b[0]
    dh = ep["baro_dh"][k]
    z[9] = lla[2] - start_h0 - b_h - (1.0 + k_zb) * dh
    H[9, 2] = -1.0
    H[9, 18] = dh if dh_lin is None else dh_lin
    H[9, 19] = 1.0
    Rd[9] = ((1.0 + k_zb) * noise["baro_h"]) ** 2
    R = np.diag(Rd)
    # the odometer rows' noise that grows with the dynamics: an unknown lever arm (its velocity
    # w x l), side slip (lateral acceleration), the speed's time error (longitudinal acceleration)
    R[6:9, 6:9] += noise["odo_lever"] ** 2 * (float(w_o @ w_o) * np.eye(3) - np.outer(w_o, w_o))
    R[6, 6] += (noise["odo_speed_accel"] * a_odo[0]) ** 2
    R[7, 7] += (noise["odo_slip"] * a_odo[1]) ** 2
    return z, H, R


def _mask(z, H, R, active):
    """Inactive rows: z = 0, H = 0, R row/column 0 and diagonal 1 (navjax.kalman.mask_rows)."""
    a = active.astype(np.float64)
    return z * a, H * a[:, None], R * np.outer(a, a) + np.diag(1.0 - a)


def _chol(S):
    """Cholesky factor or None if S is not positive definite / not finite."""
    if not np.all(np.isfinite(S)):
        return None
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    return L if np.all(np.isfinite(L)) else None


def _density(P, z, H, R, m):
    """(NIS, log N(z; 0, S)) of one masked block with m active rows; NaN, NaN if S is not PD."""
    S = H @ P @ H.T + R
    L = _chol(0.5 * (S + S.T))
    if L is None:
        return math.nan, math.nan
    w = _forward(L, z)
    q = float(w @ w)
    return q, -0.5 * (q + 2.0 * float(np.sum(np.log(np.diagonal(L)))) + m * LOG_2PI)


def _log_mixture(ll_0, ll_1, p):
    """log((1 - p) e^ll_0 + p e^ll_1); ll_0 at p = 0 (navjax.kalman.log_mixture)."""
    if p <= 0:
        return ll_0
    return float(np.logaddexp(math.log1p(-p) + ll_0, math.log(p) + ll_1))


def kalman_update(P, z, H, R, active):
    """Masked Joseph update with one Cholesky: (dx, P+, loglik, fault)."""
    z, H, R = _mask(z, H, R, active)
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    L = _chol(S)
    if L is None or not np.all(np.isfinite(z)):
        return np.zeros(P.shape[0]), P, 0.0, True
    w = _forward(L, z)
    K = _backward(L.T, _forward(L, PHt.T)).T  # K^T = S^-1 H P
    dx = K @ z
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    m = int(np.sum(active))
    loglik = -0.5 * (float(w @ w) + 2.0 * float(np.sum(np.log(np.diagonal(L)))) + m * LOG_2PI)
    return dx, P_new, loglik, False


# ---------------------------------------------------------------------------------- the filter


class Reference(NamedTuple):
    """Per-epoch outputs (leading axis nb) and totals, all NumPy."""

    t: np.ndarray  # (nb,)
    lla_prior: np.ndarray  # (nb, 3) before the update
    lla: np.ndarray  # (nb, 3) after the feedback
    v_n: np.ndarray  # (nb, 3)
    q_nb: np.ndarray  # (nb, 4)
    rpy: np.ndarray  # (nb, 3)
    sigma: np.ndarray  # (nb, n) posterior standard deviations (n = layout.n)
    sensor_est: np.ndarray  # (nb, 11 [+6] [+3]) b_a, b_g, K_xo, dpsi, dtheta, K_zb, b_h [, s_a, s_g] [, e_gnss]
    nis: np.ndarray  # (nb, 4) prior NIS per sensor (0 where absent)
    used: np.ndarray  # (nb, 4) bool
    gated: np.ndarray  # (nb, 4) bool
    loglik: np.ndarray  # (nb,)
    fault: np.ndarray  # (nb,) bool, the update was skipped
    loglik_total: float
    n_rows: int


_EPOCH_FIELDS = (
    "dtheta", "dvel", "dt", "t_end", "gnss_idx", "gnss_t", "gnss_age", "gnss_lla", "gnss_scale",
    "gnss_vel_ok", "gnss_vel", "gnss_vel_scale", "odo_idx", "odo_speed", "baro_idx", "baro_dh",
)
_NOISE_FIELDS = ("gnss_pos_h", "gnss_pos_v", "gnss_vel", "odo_speed", "odo_nhc", "baro_h", "odo_lever", "odo_slip",
                 "odo_speed_accel",
                 "gnss_vel_v")
# navjax/filter.py's IMU-fault constants, restated: a sample within this fraction of the range is
# saturated; a replaced spike's sigma is (500 deg/s, 10 g) times dt
IMU_RANGE_FRACTION = 0.95
IMU_HOLD_S = 0.1
IMU_SPIKE = (math.radians(500.0), 10.0 * 9.80665)


def run(epochs, start, noise, aiding, outages, gate_chi2, layout=None) -> Reference:
    """The filter of navjax.filter.run, sample by sample in NumPy (same inputs).

    Args:
      epochs: a navjax.inputs.Epochs (any array type; converted with np.asarray).
      start: navjax.inputs.Start (``nav.lla, nav.v_n, nav.q_nb, h0, lever_b``).
      noise: navjax.inputs.Noise (``process`` a ProcessNoise, the measurement sigmas, ``P0_diag``,
        with ``gnss_gm`` also ``gnss_gm_sigma`` and ``gnss_gm_tau``).
      aiding: navjax.inputs.Aiding (``gnss_pos, gnss_vel, odo, nhc, baro`` flags, ``states`` 0/1).
      outages: (n, 2) GNSS outage windows [start, end); +inf rows unused.
      gate_chi2: (4,) thresholds by degrees of freedom 0..3 (inf: off).
      layout: anything with the booleans ``imu_scale`` and ``gnss_gm`` (a navjax.states.Layout);
        default: the layout of the size of ``aiding.states``, which ``noise.P0_diag`` must match.
    """
    P0_diag = np.asarray(noise.P0_diag, dtype=np.float64).copy()
    st = np.asarray(aiding.states, dtype=np.float64)
    if P0_diag.shape != st.shape:
        raise ValueError(f"noise has {P0_diag.shape[-1]} states, the aiding flags {st.shape[-1]}")
    lay = layout_of_size(st.shape[-1]) if layout is None else Layout(bool(layout.imu_scale), bool(layout.gnss_gm))
    if lay.n != st.shape[-1]:
        raise ValueError(f"layout {lay} has {lay.n} states, the arrays {st.shape[-1]}")
    ep = {name: np.asarray(getattr(epochs, name)) for name in _EPOCH_FIELDS}
    flag_ep = getattr(epochs, "imu_flag", None)
    flag_ep = np.zeros(ep["dvel"].shape[:2] + (6,), dtype=int) if flag_ep is None else np.asarray(flag_ep)
    imu_range = np.array([float(np.asarray(getattr(noise, "gyro_range", np.inf)))] * 3
                         + [float(np.asarray(getattr(noise, "accel_range", np.inf)))] * 3)
    spike_lim = np.array([IMU_SPIKE[0]] * 3 + [IMU_SPIKE[1]] * 3)
    hold_rate, run_t = np.zeros(6), np.zeros(6)  # last unsaturated rate per axis, length of the saturated run [s]
    lla = np.asarray(start.nav.lla, dtype=np.float64).copy()
    v = np.asarray(start.nav.v_n, dtype=np.float64).copy()
    q = np.asarray(start.nav.q_nb, dtype=np.float64).copy()
    h0 = float(np.asarray(start.h0))
    # the drive's antenna lever arm plus its fitted correction (navjax.params gnss.lever_corr_*)
    lever_b = np.asarray(start.lever_b, dtype=np.float64) + np.asarray(getattr(noise, "gnss_lever_db", np.zeros(3)), dtype=np.float64)
    nz = {name: float(np.asarray(getattr(noise, name))) for name in _NOISE_FIELDS}
    nz["odo_lever_b"] = np.asarray(noise.odo_lever_b, dtype=np.float64)
    n_x, n_c = lay.n, lay.n_core
    q_psd = np.concatenate([noise_psd(noise.process), np.zeros(n_c - N_STATES)])
    gm_sigma = float(np.asarray(noise.gnss_gm_sigma)) if lay.gnss_gm else 0.0
    gm_tau = float(np.asarray(noise.gnss_gm_tau)) if lay.gnss_gm else 1.0
    gm_jump = float(np.asarray(getattr(noise, "gnss_jump", 0.0))) if lay.gnss_gm else 0.0
    p_jump = float(np.asarray(getattr(noise, "gnss_jump_prob", 0.0))) if lay.gnss_gm else 0.0
    # the GNSS velocity's outlier hypothesis (on with a nonzero outlier sigma)
    vel_out = float(np.asarray(getattr(noise, "gnss_vel_out", 0.0)))
    p_vel_out = float(np.asarray(getattr(noise, "gnss_vel_out_prob", 0.0))) if vel_out > 0 else 0.0
    P0_diag[19] += float(np.asarray(start.h0_sigma)) ** 2
    P0_diag[6:8] += float(np.asarray(getattr(start, "att_sigma", 0.0))) ** 2  # roll, pitch of a start in motion
    flags = {name: bool(np.asarray(getattr(aiding, name))) for name in ("gnss_pos", "gnss_vel", "odo", "nhc", "baro")}
    st_outer = np.outer(st, st)
    outages = np.asarray(outages, dtype=np.float64).reshape(-1, 2)
    gate = np.asarray(gate_chi2, dtype=np.float64)

    b_a, b_g, odo_est, k_zb, b_h = np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.0
    s_a, s_g, e_gnss = np.zeros(3), np.zeros(3), np.zeros(3)  # optional blocks' estimates
    streak = np.zeros(4, dtype=int)  # consecutive gated epochs per sensor (5 in a row: accept)
    dh_carried, have_dh = 0.0, False  # the last barometer reading, carried by the INS's height change
    dth_prev, dv_prev = np.zeros(3), np.zeros(3)
    P = np.diag(P0_diag * st)
    q_eff = q_psd * st[:n_c]

    nb, K = ep["dt"].shape
    out = {name: [] for name in Reference._fields[:-2]}
    total, n_rows = 0.0, 0
    for k in range(nb):
        dth_blk, dv_blk, dt_blk = ep["dtheta"][k], ep["dvel"][k], ep["dt"][k]
        gi, oi, bi = int(ep["gnss_idx"][k]), int(ep["odo_idx"][k]), int(ep["baro_idx"][k])
        # 1. mechanize the epoch's samples; the epoch is cut at the odometer sample
        split = oi if oi >= 0 else K - 1
        latch0 = (lla, v, q, np.zeros(3))
        v_start, h_start = v.copy(), float(lla[2])
        lat_g = lat_o = lat_b = latch0
        # per segment: sum C dv, sum C dt, sum v dt, T, end lla, sum C diag(dv), sum C diag(dth)
        seg = [[np.zeros(3), np.zeros((3, 3)), np.zeros(3), 0.0, None, np.zeros((3, 3)), np.zeros((3, 3)),
                np.zeros((6, 6)), False] for _ in range(2)]  # ... and Q_x of the flagged IMU samples
        for j in range(K):
            dt = float(dt_blk[j])
            C_prev = _dcm(q)
            x_raw = np.concatenate([dth_blk[j], dv_blk[j]])
            sat = (dt > 0 and np.abs(x_raw) >= IMU_RANGE_FRACTION * imu_range * dt) | (flag_ep[k][j] == 1)
            spike = (flag_ep[k][j] == 2) & ~sat
            x_used = x_raw.copy()
            if sat.any() or spike.any():
                var = np.zeros(6)
                for a in range(6):
                    if sat[a]:  # the n-th sample of a run: (2n - 1) x^2, a hold after IMU_HOLD_S
                        run_t[a] += dt
                        if run_t[a] > IMU_HOLD_S + 0.5 * dt:
                            x_used[a], var[a] = hold_rate[a] * dt, x_raw[a] ** 2
                        else:
                            var[a] = (2.0 * run_t[a] / dt - 1.0) * x_raw[a] ** 2
                    elif spike[a]:
                        var[a] = (spike_lim[a] * dt) ** 2
                acc_x = seg[0 if j <= split else 1]
                acc_x[7][0:3, 0:3] += C_prev @ np.diag(var[3:]) @ C_prev.T  # velocity: the accelerometer
                acc_x[7][3:6, 3:6] += C_prev @ np.diag(var[:3]) @ C_prev.T  # attitude: the gyro
                acc_x[8] = True
            if dt > 0:
                good = ~sat
                hold_rate[good] = x_raw[good] / dt
                run_t[good] = 0.0
            dth_c = x_used[:3] - b_g * dt
            dv_c = x_used[3:] - b_a * dt
            if lay.imu_scale:
                dth_c = dth_c / (1.0 + s_g)
                dv_c = dv_c / (1.0 + s_a)
            if dt > 0:
                lla, v, q = mech_step(lla, v, q, dth_prev, dv_prev, dth_c, dv_c, dt)
                dth_prev, dv_prev = dth_c, dv_c
            acc = seg[0 if j <= split else 1]
            acc[0] = acc[0] + C_prev @ dv_c
            acc[1] = acc[1] + C_prev * dt
            acc[2] = acc[2] + v * dt
            acc[3] += dt
            acc[4] = lla
            if lay.imu_scale:
                for i in range(3):  # C diag(x): column i of C times x_i
                    acc[5][:, i] += C_prev[:, i] * dv_c[i]
                    acc[6][:, i] += C_prev[:, i] * dth_c[i]
            if j == oi + 1 and oi >= 0 and dt > 0:  # the odometer's rate: centred on its sample
                lat_o = lat_o[:3] + (0.5 * (lat_o[3] + dth_c / dt),)
            if j in (gi, oi, bi):
                latch = (lla, v, q, dth_c / (dt if dt > 0 else 1.0))
                if j == gi:
                    lat_g = latch
                if j == oi:
                    lat_o = latch
                if j == bi:
                    lat_b = latch
        # 2. Phi, Qd of each segment, F at its mean
        trans = []
        T_epoch = 0.0
        for fdt, Cdt, vdt, T, lla_end, Cfdt, Cwdt, Qx, flagged in seg:
            Ts = T if T > 0 else 1.0
            T_epoch += T
            sf = (Cfdt / Ts, Cwdt / Ts) if lay.imu_scale else (None, None)
            F = system_matrix(lla if lla_end is None else lla_end, vdt / Ts, Cdt / Ts, fdt / Ts, *sf)
            Phi_c, Qd_c = discretize(F * st_outer[:n_c, :n_c], q_eff, T)
            Phi, Qd = np.zeros((n_x, n_x)), np.zeros((n_x, n_x))
            Phi[:n_c, :n_c], Qd[:n_c, :n_c] = Phi_c, Qd_c
            if lay.gnss_gm:  # exact first-order Gauss-Markov, driving noise scaled by the DOP
                a = math.exp(-T / gm_tau)
                for i in range(3):
                    Phi[n_c + i, n_c + i] = a
                    scale = float(ep["gnss_scale"][k][i])
                    Qd[n_c + i, n_c + i] = gm_sigma**2 * (1.0 - math.exp(-2.0 * T / gm_tau)) * scale**2
                Qd = Qd * st_outer
            if flagged:  # the flagged samples' increment errors, put at the segment's start
                G = Phi[:, 3:9]
                Qd = Qd + G @ Qx @ G.T
            trans.append((Phi, Qd))
        # the GNSS error estimate decayed over the epoch (the fix ends the epoch)
        e_prior = e_gnss * math.exp(-T_epoch / gm_tau) if lay.gnss_gm else e_gnss
        # 3. stacked measurement, availability
        T_a = seg[0][3]  # the odometer rows' acceleration: the mean over the first segment, body axes
        a_odo = _dcm(lat_o[2]).T @ (lat_o[1] - v_start) / T_a if T_a > 0 else np.zeros(3)
        # the K_zb column's linearization point: the last reading carried to this one by the INS
        h_b, h_end = float(lat_b[0][2]), float(lla[2])
        dh_lin = dh_carried + (h_b - h_start) / (1.0 + k_zb) if have_dh else float(ep["baro_dh"][k])
        if bi >= 0:
            dh_carried, have_dh = float(ep["baro_dh"][k]) + (h_end - h_b) / (1.0 + k_zb), True
        else:
            dh_carried += (h_end - h_start) / (1.0 + k_zb)
        z, H, R = _stack(lat_g, lat_o, lat_b, ep, k, h0, lever_b, odo_est, k_zb, b_h, nz, lay, e_prior, a_odo,
                         dh_lin)
        H = H * st[None, :]
        gnss = gi >= 0 and not bool(np.any((ep["gnss_t"][k] >= outages[:, 0]) & (ep["gnss_t"][k] < outages[:, 1])))
        pos = gnss and flags["gnss_pos"]
        vel = gnss and bool(ep["gnss_vel_ok"][k]) and flags["gnss_vel"]
        odo = oi >= 0 and flags["odo"]
        nhc = oi >= 0 and flags["nhc"]
        baro = bi >= 0 and flags["baro"]
        rows = np.array([pos] * 3 + [vel] * 3 + [odo, nhc, nhc, baro])
        nis, use, present = np.zeros(4), np.zeros(4, bool), np.zeros(4, bool)
        dens, dens_jump, dof = np.zeros(4), np.zeros(4), np.zeros(4, int)
        # stage A (odometer, at its sample) then stage B (GNSS and barometer, at the epoch end):
        # propagate, gate on the prior NIS of the innovation z - H dx, update
        dx_prior = np.zeros(n_x)
        ll, fault = 0.0, False
        for stage, sensors in ((0, (2,)), (1, (0, 1, 3))):
            Phi, Qd = trans[stage]
            dx_prior = Phi @ dx_prior
            P = Phi @ P @ Phi.T + Qd
            P = 0.5 * (P + P.T)
            if stage == 1:
                lla_prior = lla - _ned_to_dlla(dx_prior[0:3], lla)
            innov = z - H @ dx_prior
            stage_rows = np.zeros(N_ROWS, bool)
            for s in sensors:
                a, b = SENSOR_ROWS[s]
                n = int(np.sum(rows[a:b]))
                if n == 0:
                    continue
                present[s] = True
                zs, Hs, Rs = _mask(innov[a:b], H[a:b], R[a:b, a:b], rows[a:b])
                nis[s], dens[s] = _density(P, zs, Hs, Rs, n)
                dof[s] = n
                if s == 0 and lay.gnss_gm:  # the jump hypothesis: J added to the fix's covariance
                    J = np.diag(gm_jump**2 * np.asarray(ep["gnss_scale"][k]) ** 2)
                    dens_jump[s] = _density(P, zs, Hs, Rs + J, n)[1]
                elif s == 1 and vel_out > 0:  # the outlier hypothesis: J_v added to the velocity's
                    J = np.diag(vel_out**2 * np.asarray(ep["gnss_vel_scale"][k]) ** 2)
                    dens_jump[s] = _density(P, zs, Hs, Rs + J, n)[1]
                else:
                    dens_jump[s] = dens[s]
                use[s] = nis[s] <= gate[n]  # nan (S not PD) is rejected
                streak[s] = 0 if use[s] else streak[s] + 1
                stage_rows[a:b] = rows[a:b] & use[s]
            d, P, ll_s, fault_s = kalman_update(P, innov, H, R, stage_rows)
            dx_prior = dx_prior + d
            ll += ll_s
            fault = fault or fault_s
            n_rows += 0 if fault_s else int(np.sum(stage_rows))
        # a gated block still scores its density; the fix's is the jump mixture (navjax.filter)
        gated = present & ~use
        ll += float(np.sum(dens[gated]))
        n_rows += int(np.sum(dof[gated]))
        if present[0]:
            ll += _log_mixture(dens[0], dens_jump[0], p_jump) - dens[0]
        if present[1]:
            ll += _log_mixture(dens[1], dens_jump[1], p_vel_out) - dens[1]
        if math.isnan(ll):
            ll = -math.inf
        dx = dx_prior * st
        # 4. closed-loop feedback
        lla = lla - _ned_to_dlla(dx[0:3], lla)
        v = v - dx[3:6]
        q = _qmul(_q_rotvec(dx[6:9]), q)
        q = q / math.sqrt(float(q @ q))
        b_a, b_g, odo_est = b_a + dx[9:12], b_g + dx[12:15], odo_est + dx[15:18]
        k_zb, b_h = k_zb + dx[18], b_h + dx[19]
        extra = []
        if lay.imu_scale:
            s_a, s_g = s_a + dx[SA], s_g + dx[SG]
            extra += [s_a, s_g]
        if lay.gnss_gm:
            e_gnss = e_prior + dx[lay.GM]
            extra += [e_gnss]
        total += ll
        out["t"].append(float(ep["t_end"][k]))
        out["lla_prior"].append(lla_prior)
        out["lla"].append(lla.copy())
        out["v_n"].append(v.copy())
        out["q_nb"].append(q.copy())
        out["rpy"].append(_euler(_dcm(q)))
        out["sigma"].append(np.sqrt(np.maximum(np.diagonal(P), 0.0)))
        out["sensor_est"].append(np.concatenate([b_a, b_g, odo_est, [k_zb, b_h]] + extra))
        out["nis"].append(nis)
        out["used"].append(use & present)
        out["gated"].append(present & ~use)
        out["loglik"].append(ll)
        out["fault"].append(fault)
        if lay.gnss_gm and present[0] and not use[0]:  # a gated fix: the GNSS error may have jumped
            P[lay.GM, lay.GM] += np.diag(gm_jump**2 * np.asarray(ep["gnss_scale"][k]) ** 2)
        # five or more rejections in a row: the sigma of what the sensor measures doubles
        # (navjax.filter.INFLATED_STATES: GNSS position -> position and velocity, GNSS velocity -> velocity,
        # and attitude too where the constraints are on, barometer -> its height offset; the odometer
        # inflates nothing)
        d = np.ones(n_x)
        for s, states in ((0, slice(0, 6)), (1, slice(3, 9) if flags["nhc"] else slice(3, 6)), (3, slice(19, 20))):
            if present[s] and not use[s] and streak[s] >= 5:
                d[states] *= 2.0
        P = d[:, None] * P * d[None, :]
    arrays = {name: np.asarray(vals) for name, vals in out.items()}
    return Reference(**arrays, loglik_total=float(total), n_rows=int(n_rows))


# ------------------------------------------------------------------------------------- timing


def time_numpy_reference(prep, params=None, config: str = "full", outages=(), gating=0.9999, repeat: int = 1) -> dict:
    """Time the reference on a prepared drive (``navjax.runner.prepare``).

    The inputs are built exactly as ``navjax.runner.run`` builds them (the state layout of
    ``navjax.noisemap.layout_for(params)``).  Returns a dict with the
    best wall time ``seconds`` of ``repeat`` runs, the simulated duration ``simulated_s`` (sum of
    the IMU intervals), ``s_per_sim_minute`` and ``samples_per_s``, and the ``result`` of the
    last run.
    """
    from navjax import inputs, noisemap
    from navjax import params as prm
    from navjax import runner

    p = prm.paper() if params is None else params
    layout = noisemap.layout_for(p)
    args = (prep.epochs, prep.start, noisemap.noise_from_params(p, layout), inputs.aiding(config, layout),
            runner.outage_array(outages), runner.gate_thresholds(gating))
    args = tuple(_to_numpy(a) for a in args)
    best, res = math.inf, None
    for _ in range(max(1, int(repeat))):
        t0 = time.perf_counter()
        res = run(*args)
        best = min(best, time.perf_counter() - t0)
    dt = np.asarray(prep.epochs.dt)
    sim_s = float(np.sum(dt))
    return {
        "seconds": best,
        "simulated_s": sim_s,
        "s_per_sim_minute": best / (sim_s / 60.0) if sim_s > 0 else math.nan,
        "samples_per_s": int(np.count_nonzero(dt > 0)) / best,
        "result": res,
    }


def _to_numpy(tree):
    """NamedTuples of arrays (nested) to the same NamedTuples of NumPy arrays."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        return type(tree)(*(_to_numpy(x) for x in tree))
    if isinstance(tree, (tuple, list)):
        return type(tree)(_to_numpy(x) for x in tree)
    return np.asarray(tree)


__all__ = ["Layout", "layout_of_size", "Reference", "run", "mech_step", "system_matrix", "discretize", "noise_psd",
           "kalman_update", "time_numpy_reference"]
