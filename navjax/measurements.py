"""Aiding measurements as ``(z, H, R)`` with ``z = h(x_ins) - y ~ H dx + v``, ``v ~ N(0, R)``.

Error-state conventions are those of :mod:`navjax.states`: navigation errors are INS minus truth
(``dr``, ``dv``, ``phi`` with ``C_nb_ins = (I - [phi x]) C_nb_true``), sensor-error states are the
error remaining after the current estimate (truth minus estimate), fed back additively.

GNSS position (antenna lever arm l_b in body axes, fix taken ``dt`` seconds before the INS sample)
    z = D (lla_ins - lla_gnss) - v_n dt + C_nb l_b,   H_r = I,  H_v = -dt I,  H_phi = [(C_nb l_b) x]
GNSS velocity (antenna velocity from the body rate)
    z = v_n + C_nb (w_nb_b x l_b) - v_gnss,          H_v = I,  H_phi = [(C_nb (w x l)) x],
                                                     H_bg = -C_nb [l_b x]
Odometer with the non-holonomic constraint (seed eq. 2-7 in body axes; with a lever arm l_o from
the IMU to the rear axle, C_bn v_n below becomes C_bn v_n + w x l_o, H_bg = -[l_o x]): the odometer reads
v_xo along its own axis, and the vehicle velocity is V = (1 + K_xo) v_xo along that axis,
which is misaligned from the body x axis by dpsi (yaw) and dtheta (pitch) (seed eq. 5):
    v_odo_b = (1 + K_xo) v_xo [1, dpsi, -dtheta]
    z = C_bn v_n - v_odo_b,    H_v = C_bn,  H_phi = -C_bn [v_n x],
                               H_(K_xo, dpsi, dtheta) = d v_odo_b / d(K_xo, dpsi, dtheta)
                                 = v^_xo [[1, 0, 0], [dpsi, 1 + K_xo, 0], [-dtheta, 0, -(1 + K_xo)]]
    at the current estimates (v^_xo diag(1, 1, -1) only when they are zero), with
    v^_xo = (C_bn v_n [+ w x l_o])_x / (1 + K_xo) the reading the INS predicts (below)
    R = diag((1 + K_xo)^2 sigma_speed^2, sigma_nhc^2, sigma_nhc^2)  (speed row, then the two NHC rows)
Barometer (seed eq. 8-9): the barometric relative height dh_b (eq. 8) with the scale-factor
error K_zb of eq. 9 gives the height h0 + b_h + (1 + K_zb) dh_b (b_h: the offset of the initial
height h0, navjax.states):
    z = h_ins - h0 - b_h - (1 + K_zb) dh_b,   H_rD = -1,  H_Kzb = dh~_b,  H_bh = 1,
    R = (1 + K_zb)^2 sigma_h^2

The scale-factor columns are not evaluated at the noisy reading itself.  Both sensors measure
y = h(x) + n with h(x) = (height or body speed) / (1 + K); the rows above are that, times
-(1 + K) (so n enters z as -(1 + K) n).  A Jacobian taken at the reading holds the same noise n
that z holds, and a filter whose H and z share noise estimates the scale factor biased (errors in
variables: about -sigma^2 / var(reading) over the span that observes K; for the barometer at
0.5 m on a 10-m hill -0.03, larger than the K_zb sigma it reported; docs/smoother.md, "Session 17").
The odometer's columns are at the speed the INS predicts, v^_xo, whose error (a few cm/s, aided)
is below the reading's.  The barometer's cannot be at the height the state predicts,
(h_ins - h0 - b_h) / (1 + K_zb): the offset b_h is known only to the spread of a GNSS height at
the start (metres), and a column that moves with its estimate from one epoch to the next reads
as information on K_zb that the data do not hold.  It is at dh~_b, the last reading carried to
this one's sample by the INS's height change (navjax.filter.baro_linearization): as good as one
reading, and free of this one's noise and of b_h.
"""

import jax.numpy as jnp

from navjax import earth
from navjax import states as S
from navjax.rotations import dcm_from_quat, skew


def gnss_position(lla, v_n, q_nb, lla_gnss, dt, lever_b, sigma_ned):
    """GNSS antenna position in NED metres, compensated for the fix's age ``dt`` [s]."""
    C_nb = dcm_from_quat(q_nb)
    lever_n = C_nb @ lever_b
    z = earth.dlla_to_ned(lla - lla_gnss, lla) - v_n * dt + lever_n
    H = jnp.zeros((3, S.N))
    H = H.at[:, S.POS].set(jnp.eye(3))
    H = H.at[:, S.VEL].set(-dt * jnp.eye(3))  # z contains -v_n dt with the INS velocity
    H = H.at[:, S.ATT].set(skew(lever_n))
    return z, H, jnp.diag(sigma_ned**2)


def gnss_velocity(v_n, q_nb, w_nb_b, v_gnss, lever_b, sigma_ned):
    """GNSS antenna velocity in NED [m/s]; ``w_nb_b`` is the body rate over the ground (the gyro
    rate less the Earth rate; the transport rate is negligible at the lever arm)."""
    C_nb = dcm_from_quat(q_nb)
    v_lever_n = C_nb @ jnp.cross(w_nb_b, lever_b)
    z = v_n + v_lever_n - v_gnss
    H = jnp.zeros((3, S.N))
    H = H.at[:, S.VEL].set(jnp.eye(3))
    H = H.at[:, S.ATT].set(skew(v_lever_n))
    H = H.at[:, S.BG].set(-C_nb @ skew(lever_b))
    return z, H, jnp.diag(sigma_ned**2)


def odometer_body_velocity(v_xo, odo_est):
    """Vehicle velocity in body axes from the odometer reading (seed eq. 2, 5), first order."""
    k_xo, dpsi, dtheta = odo_est[0], odo_est[1], odo_est[2]
    return (1.0 + k_xo) * v_xo * jnp.stack([1.0 + 0.0 * dpsi, dpsi, -dtheta])


def odometer(v_n, q_nb, v_xo, odo_est, sigma_speed, sigma_nhc, w_b=None, a_b=None, sigma_lever=0.0,
             slip=0.0, speed_accel=0.0, lever_o=None, w_eb=None):
    """Odometer speed plus the two non-holonomic constraints, in body axes (3 rows).  The speed
    ``v_xo`` is signed: negative is reverse gear (navjax.filter docstring, "Reversing").

    ``lever_o`` (3,) [m]: the known lever arm from the IMU to the point the rows describe (the
    rear axle's centre), ``w_eb`` (3,) [rad/s] the body rate over the Earth: that point moves with
    ``C_bn v_n + w_eb x l``, so ``z`` gains ``w_eb x l`` and ``H_bg = -[l x]`` (the gyro bias error
    moves the rate: ``w_ins - w_true = db_g``).  None (or 0): the IMU is on the axle (the seed).

    The rows' noise grows with the dynamics (:func:`odometer_dynamics_cov`) when the body rate
    ``w_b`` [rad/s] and acceleration ``a_b`` [m/s^2] are given and any of ``sigma_lever`` [m],
    ``slip`` [s], ``speed_accel`` [s] is nonzero; with all three 0 it is the seed's diagonal R."""
    C_nb = dcm_from_quat(q_nb)
    C_bn = C_nb.T
    z = C_bn @ v_n - odometer_body_velocity(v_xo, odo_est)
    H = jnp.zeros((3, S.N))
    H = H.at[:, S.VEL].set(C_bn)
    H = H.at[:, S.ATT].set(-C_bn @ skew(v_n))
    k_xo, dpsi, dtheta = odo_est[0], odo_est[1], odo_est[2]
    z0, s = 0.0 * k_xo, 1.0 + k_xo
    H_odo = jnp.stack([jnp.stack([1.0 + z0, z0, z0]), jnp.stack([dpsi, s, z0]), jnp.stack([-dtheta, z0, -s])])
    v_b = C_bn @ v_n
    if lever_o is not None:
        v_lever = jnp.cross(w_eb, lever_o)
        z, v_b = z + v_lever, v_b + v_lever
        H = H.at[:, S.BG].set(-skew(lever_o))
    v_xo_pred = v_b[0] / s  # the reading the state predicts (module docstring: not the noisy one)
    H = H.at[:, S.ODO].set(v_xo_pred * H_odo)  # the Jacobian of v_odo_b at the estimates
    R = jnp.diag(jnp.stack([(s * sigma_speed) ** 2, sigma_nhc**2, sigma_nhc**2]))
    if w_b is not None:
        R = R + odometer_dynamics_cov(w_b, a_b, sigma_lever, slip, speed_accel)
    return z, H, R


def odometer_dynamics_cov(w_b, a_b, sigma_lever, slip, speed_accel):
    """The part of the odometer/NHC rows' covariance that grows with the dynamics (body axes):

    ``R_dyn = sigma_l^2 [w x][w x]^T + diag((k_a a_x)^2, (k_s a_y)^2, 0)``

    - an unknown lever arm ``l ~ N(0, sigma_l^2 I)`` from the IMU to the point whose velocity the
      odometer and the constraints describe (the rear axle's centre): its velocity ``w x l`` has
      covariance ``sigma_l^2 (|w|^2 I - w w^T)``, zero on straight roads, large in turns;
    - side slip: the lateral velocity of the tyres grows with the lateral acceleration ``a_y``
      (``k_s`` in m/s per m/s^2, i.e. seconds);
    - the speed's sampling and time-tag error grows with the longitudinal acceleration ``a_x``
      (``k_a`` in seconds: a speed that is ``k_a`` seconds off in time).
    Each term is white from one sample to the next (a first model: the lever arm is constant in
    truth)."""
    W = skew(w_b)
    return sigma_lever**2 * (W @ W.T) + jnp.diag(jnp.stack([(speed_accel * a_b[0]) ** 2,
                                                            (slip * a_b[1]) ** 2, 0.0 * a_b[2]]))


def barometer(h_ins, h0, dh_baro, k_zb_est, sigma_h, b_h_est=0.0, dh_lin=None):
    """Barometric height (1 row).  ``dh_lin``: the K_zb column's linearization point, an estimate of
    the noise-free reading that does not hold this reading's noise (module docstring; the filter
    passes the last reading carried by the INS, navjax.filter.baro_linearization); None: the
    reading itself, exact for a noise-free one."""
    s = 1.0 + k_zb_est
    z = jnp.reshape(h_ins - h0 - b_h_est - s * dh_baro, (1,))
    H = jnp.zeros((1, S.N))
    H = H.at[0, S.POS.start + 2].set(-1.0)
    H = H.at[0, S.K_ZB].set(dh_baro if dh_lin is None else dh_lin)
    H = H.at[0, S.B_H].set(1.0)
    return z, H, jnp.reshape((s * sigma_h) ** 2, (1, 1))
