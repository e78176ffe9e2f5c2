"""The closed-loop 19(+1)-state error-state Kalman filter as one jit-compiled ``lax.scan``.

Data flow per epoch (a block of K IMU samples, see :mod:`navjax.epochs`):

1. an inner scan mechanizes the K samples (:func:`navjax.ins.mech_step`) with the increments
   compensated by the current bias estimates; the navigation state at every sample is kept, and
   each aiding sensor's measurement is formed at its own sample (*latched*);
2. the epoch is cut at the odometer's sample into two segments; each has its Phi, Qd
   (:mod:`navjax.error_model`) with F at the segment's mean specific force, attitude and
   velocity;
3. stage A: P is propagated to the odometer sample and the odometer + NHC rows are applied
   there (the error state at the odometer's own time: its velocity error moves by about
   g x attitude error within an epoch, comparable with the 0.02 m/s NHC noise);
4. stage B: the stage-A correction and P are carried to the epoch end with the second Phi, and
   the GNSS position (3 rows), GNSS velocity (3) and barometer (1) rows are applied there with
   the innovation z - H dx.  GNSS fixes end the epochs by construction (navjax.epochs); a
   barometer sample inside the epoch uses the epoch-end error state (its height error moves by
   dv_D dt, far below its noise);
5. each stage gates its sensors by a chi-square test on their prior NIS and applies them in one
   Joseph-form update (:mod:`navjax.kalman`), whose Cholesky also gives the log-likelihood (the
   two stages' innovations are independent, so their log-likelihoods add).  A block the gate
   rejects still scores its density ``log N(z; 0, S)`` at the stage's prior: the likelihood is of
   every measurement the filter saw, so a fit cannot make data likelier by rejecting it.  With
   the Gauss-Markov GNSS block and a jump sigma J, a fix is scored by the two hypotheses "no jump"
   and "the correlated error jumped": ``(1 - p) N(z; 0, S) + p N(z; 0, S + J)``, p =
   ``gnss.pos_jump_prob`` (0: the Gaussian alone); a gated fix is taken as a jump (P_e += J).
   With ``gnss.vel_outlier_sigma_m_per_s`` (Layout.gnss_vel_outliers), each GNSS velocity is
   scored the same way by "clean" and "outlier" (multipath on the Doppler, a real receiver's
   heavy tail): ``(1 - q) N(z; 0, S) + q N(z; 0, S + J_v)``, ``J_v = sigma_o^2 diag(vel_scale^2)``,
   q = ``gnss.vel_outlier_prob``.  The outlier is white: it changes no state, only which values
   of the velocity sigma the data make likely (a fit can then keep a small sigma for the clean
   velocities and let the gate reject the outliers, instead of one white sigma for both);
6. the summed correction is fed back into the navigation state and the sensor-error estimates,
   and the error state is reset to zero (closed loop).

Which sensors a configuration uses and the outage windows are arrays, so one compiled program
serves every configuration and every outage placement (and they can be batched with vmap).

Optional states (:class:`navjax.states.Layout`, a static choice: one program per layout): IMU
scale-factor errors, compensated in the increments like the biases, and a Gauss-Markov GNSS
position error, which the GNSS position rows see beside their white noise
(``z = ... + e_hat``, ``H_e = -I``) and whose estimate decays as ``exp(-T / tau)`` between fixes.
The layout is derived from the parameters (:func:`navjax.noisemap.layout_for`): a nonzero
``gnss.pos_corr_sigma_m`` switches the Gauss-Markov block on, a nonzero
``imu.gyro_scale_factor_ppm`` or ``imu.accel_scale_factor_ppm`` the scale factors (their prior
sigma).  Without them the program is the 19 + 1-state filter, unchanged.

IMU faults.  A sample the IMU could not measure is not trusted as if it were exact: its
increment's error enters the process noise of its segment, so sigma grows by what the filter
does not know, and the aiding sensors take the state back (tests/test_sensor_faults.py).

- saturated: a raw increment x (gyro dtheta or accelerometer dvel, per axis) with
  ``|x| >= IMU_RANGE_FRACTION * range * dt`` (``imu.gyro_range_deg_per_s``,
  ``imu.accel_range_g`` of the parameters, :class:`Noise`), or in a clip run of
  :func:`navjax.epochs.imu_flags` (``IMU_CLIP_RUN`` or more equal samples at the drive's extreme
  value, beyond ``IMU_CLIP_FLOOR``: a sensor clipped at a range the parameters do not know).
  The truth is taken to lie within twice the range, and the excesses of one run of saturated
  samples to add up (one sign): the n-th sample of a run keeps its value x with the variance
  ``(2n - 1) x^2``, so that a run of n samples has ``sigma = n |x|`` (the variances add to
  ``n^2 x^2``).  A run longer than ``IMU_HOLD_S`` (0.1 s) is not a car beyond its IMU's range
  (bumps, potholes and kerbs are shorter: the 25-cm bumps of tests/test_sensor_faults.py
  saturate for 3-5 samples at 50 Hz) but a sensor on its rail: its later samples are replaced
  by the last unsaturated rate of the axis times dt (a hold, carried across epochs), each with
  the variance ``x^2`` of the recorded x (white: the hold tracks the signal of before);
- spike: a sample that departs from the mean of its two neighbours by more than ``IMU_SPIKE``
  (500 deg/s, 10 g: a one-sample jump no car body makes, e.g. one 50-g accelerometer sample) is
  replaced in the start-up by the interpolation of its neighbours; the replacement's error is
  bounded by that jump: variance ``(IMU_SPIKE dt)^2``.

Per segment j of the epoch (samples k, attitude C_k = C_nb before sample k, body-axis variances
``var_g,k`` and ``var_a,k`` of the flagged axes, 0 elsewhere)::

    Q_x,j = blockdiag(Q_v, Q_phi),  Q_v = sum_k C_k diag(var_a,k) C_k^T,  Q_phi = sum_k C_k diag(var_g,k) C_k^T
    Qd_j <- Qd_j + Phi_j[:, v:phi] Q_x,j Phi_j[:, v:phi]^T

(the errors put at the segment's start and carried over the whole segment, which reaches the
position and, through the specific force, the velocity: conservative by at most one segment).  A
segment without a flagged sample keeps its Qd exactly (``jnp.where``), so a drive without
flags gives the same numbers bit for bit.  ``EpochOut.imu_flagged`` counts the flagged samples
per epoch (IMU_EVENTS), the run report's ``sensor_events.imu`` lists them.

Reversing.  The odometer speed is signed: a negative speed is reverse gear, and the odometer
row ``z = C_bn v_n - (1 + K_xo) v_odo [1, dpsi, -dtheta]`` models it as it models driving
forward.  A speed whose sign is wrong (negative while the car drives forward, or an unsigned
OBD-II speed while it backs up) disagrees with the INS by twice the speed and is rejected by the
chi-square gate like any other (the odometer inflates nothing: GATE_MAX_STREAK).

Scale factors.  The K_zb column of the barometer row is taken at the last barometer reading
carried to this one's sample by the INS's mechanized height change (over ``1 + K_zb``), not at
this reading, whose noise z also holds (errors in variables), nor at the height the state
predicts, whose offset b_h is poorly known at the start (navjax.measurements, module docstring).
``Carry.dh_carried`` holds it: each epoch moves it by the mechanized height change, and a
reading replaces it (the feedback is a correction, not a motion, and is left out); before the
first reading the column is the reading itself.  The odometer's columns are at the speed the
INS predicts.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import earth, error_model, kalman
from navjax import measurements as meas
from navjax import states as S
from navjax.inputs import (FAULT_NONFINITE_P, FAULT_NONFINITE_STATE, FAULT_S_NOT_PD, IMU_FLAG_CLIP, IMU_FLAG_SPIKE,
                           IMU_HOLD_S, IMU_RANGE_FRACTION, IMU_SPIKE,
                           LIKELIHOOD_TERMS, N_ROWS, ROWS, SENSORS, Aiding, Carry, EpochOut, Epochs, Noise, Result,
                           Start, Tape)
from navjax.ins import TRAJECTORY, Mech, NavState, strapdown, strapdown_scan
from navjax.rotations import dcm_from_quat, euler_from_quat, quat_from_rotvec, quat_mul, skew

# A sensor rejected by the gate this many epochs in a row is not forced in (that took a 300-m GNSS
# jump, a dead odometer or a barometer step into the navigation state); instead each further
# rejection multiplies the sigma of the states it measures (INFLATED_STATES: the GNSS position
# inflates position and velocity, since a filter that drifted that far has a velocity error too;
# with the non-holonomic constraints on, the GNSS velocity inflates velocity and attitude
# (INFLATED_WITH_NHC), since the constraints hold the velocity in the body frame, so a velocity
# wrong in the navigation frame is a wrong heading: a start drawn from a 5-deg yaw prior with a
# tight NHC sigma otherwise rejected the GNSS velocity for good) by INFLATE_SIGMA, so:
# - a filter that has drifted away (a bad start, a long outage) takes the sensor back after about
#   log2(discrepancy / sigma) more epochs, with a sigma that has grown honestly to cover the error;
# - a short fault of the sensor itself stays rejected (a 300-m GNSS jump for 10 s: sigma 1 m grows
#   to 32 m by its last fix, NIS ~ 90);
# - a sensor that another one contradicts stays rejected: the GNSS velocity update shrinks the
#   velocity sigma back every epoch against a dead odometer;
# - a barometer step is taken up by the height offset b_h, whose sigma grows while the height is
#   held by the GNSS.
# The odometer inflates nothing: in an outage, an odometer that disagrees with the INS for five
# epochs (stuck, dead, slipping) is not let in; the GNSS brings the INS back when it returns.
GATE_MAX_STREAK = 5
INFLATE_SIGMA = 2.0
INFLATED_STATES = {"gnss_pos": slice(S.POS.start, S.VEL.stop), "gnss_vel": S.VEL, "odo": None,
                   "baro": slice(S.B_H, S.B_H + 1)}
# ... and where the configuration applies the odometer's constraints (Aiding.nhc), these too
INFLATED_WITH_NHC = {"gnss_vel": S.ATT}


class Latch(NamedTuple):
    """Navigation state held at the sample of a measurement."""

    lla: jnp.ndarray
    v_n: jnp.ndarray
    q_nb: jnp.ndarray
    w_ib: jnp.ndarray


def _mechanize_epoch(c: Carry, blk: Epochs, layout: S.Layout, vectorized: bool = False, jacobians: bool = True):
    """The epoch's strapdown (:func:`_strapdown`) on its compensated increments (biases, and with
    the IMU scale-factor layout ``(x - b dt) / (1 + s)``); ``vectorized`` (:func:`run`): with the
    Earth terms expanded about the epoch's starting latitude (navjax.ins.mech_step).  Returns the
    epoch-end Mech, the navigation state at every sample (stacked) and the compensated increments."""
    dth_c = blk.dtheta - c.b_g * blk.dt[:, None]
    dv_c = blk.dvel - c.b_a * blk.dt[:, None]
    if layout.imu_scale:
        dth_c = dth_c / (1.0 + c.s_g)
        dv_c = dv_c / (1.0 + c.s_a)
    ref = earth.lat_ref(c.mech.nav.lla[0]) if vectorized else None
    m, navs = _strapdown(c.mech, dth_c, dv_c, blk.dt, ref, jacobians)
    return m, navs, dth_c, dv_c


def _strapdown(m: Mech, dtheta, dvel, dt, ref=None, jacobians=True):
    """Inner scan: one navjax.ins.mech_step per sample (a sample with dt = 0 changes nothing).
    ``jacobians``: differentiated as navjax.ins.strapdown (the recursion of the steps' Jacobians,
    for reverse mode), else as navjax.ins.strapdown_scan (JAX's own derivative of every step, for
    forward mode); the same numbers.  Returns the end Mech and the NavState at every sample."""
    return (strapdown if jacobians else strapdown_scan)(m, dtheta, dvel, dt, ref)


def _latches(navs: NavState, dth_c, dt, blk: Epochs):
    """The navigation state at the sample of each sensor's measurement (GNSS, odometer, baro);
    an absent measurement (index -1) latches sample 0, which its masked rows never use."""
    w_ib = dth_c / jnp.where(dt > 0, dt, 1.0)[:, None]

    def at(idx):
        k = jnp.clip(idx, 0, dt.shape[0] - 1)
        return Latch(navs.lla[k], navs.v_n[k], navs.q_nb[k], w_ib[k])

    # the odometer point's velocity (w x l_o) and the rows' dynamic noise take the rate *at* the
    # sample, the mean of the intervals before and after it (w_ib[k] alone lags by half a sample:
    # 0.16 m/s of vertical velocity 1.1 m from the axle on a speed bump at 50 Hz)
    lo = at(blk.odo_idx)
    k = jnp.clip(blk.odo_idx, 0, dt.shape[0] - 1)
    k1 = jnp.minimum(k + 1, dt.shape[0] - 1)
    after = (k1 > k) & (dt[k1] > 0)
    lo = lo._replace(w_ib=jnp.where(after, 0.5 * (w_ib[k] + w_ib[k1]), w_ib[k]))
    return at(blk.gnss_idx), lo, at(blk.baro_idx)


def _segments(nav0: NavState, navs: NavState, dv_c, dth_c, dt, split, layout: S.Layout):
    """F's operating points on the two segments of the epoch, samples ``[0, split]`` and
    ``(split, K)``: the means of C_nb(k-1) dv_k / T, C_nb(k-1) and v_k over each segment's
    samples, the position at its end, and its length T (padding samples have dt = 0); with the
    IMU scale-factor layout also the means of C_nb diag(f_b) and C_nb diag(w_b)."""
    K = dt.shape[0]
    k = jnp.arange(K)
    seg = jnp.stack([k <= split, k > split]).astype(dt.dtype)  # (2, K)
    w = seg * dt
    q_prev = jnp.concatenate([nav0.q_nb[None], navs.q_nb[:-1]])
    C_prev = jax.vmap(dcm_from_quat)(q_prev)
    T = jnp.sum(w, axis=1)
    Ts = jnp.where(T > 0, T, 1.0)
    f_n = jnp.einsum("kab,kb,jk->ja", C_prev, dv_c, seg) / Ts[:, None]
    C_nb = jnp.einsum("kab,jk->jab", C_prev, w) / Ts[:, None, None]
    v_n = (w @ navs.v_n) / Ts[:, None]
    lla = jnp.stack([navs.lla[split], navs.lla[-1]])
    if not layout.imu_scale:
        return error_model.Linearization(lla, v_n, C_nb, f_n), T
    C_fb = jnp.einsum("kab,kb,jk->jab", C_prev, dv_c, seg) / Ts[:, None, None]
    C_wb = jnp.einsum("kab,kb,jk->jab", C_prev, dth_c, seg) / Ts[:, None, None]
    return error_model.Linearization(lla, v_n, C_nb, f_n, C_fb, C_wb), T


def _imu_flags(blk: Epochs, noise: Noise):
    """Which samples and axes (K, 6: gyro xyz, accel xyz) are saturated (within IMU_RANGE_FRACTION
    of the range, or a clip run that navjax.epochs found) and which are replaced spikes (module
    docstring, "IMU faults")."""
    dt = blk.dt[:, None]
    x = jnp.concatenate([blk.dtheta, blk.dvel], axis=1)
    rng = jnp.concatenate([jnp.full(3, noise.gyro_range), jnp.full(3, noise.accel_range)])
    sat = (dt > 0) & (jnp.abs(x) >= IMU_RANGE_FRACTION * rng * dt)
    spike = jnp.zeros_like(sat)
    if blk.imu_flag is not None:
        sat = sat | (blk.imu_flag == IMU_FLAG_CLIP)
        spike = blk.imu_flag == IMU_FLAG_SPIKE
    return sat, spike & ~sat


def _imu_errors(blk: Epochs, sat, spike, hold0, run0):
    """The epoch's increments as the filter uses them and the variance (K, 6) of their errors
    (module docstring, "IMU faults"): the n-th saturated sample x of a run keeps its value with
    the variance ``(2n - 1) x^2`` while the run is at most IMU_HOLD_S long, later ones take the
    last unsaturated rate of the axis times dt with ``x^2``; a spike ``(IMU_SPIKE dt)^2``.
    ``hold0``, ``run0``: that rate and the run's length [s] at the end of the earlier epochs;
    returns them at this epoch's end."""
    dt = blk.dt[:, None]
    dts = jnp.where(dt > 0, dt, 1.0)
    x = jnp.concatenate([blk.dtheta, blk.dvel], axis=1)
    k = jnp.arange(x.shape[0])[:, None]
    last = jax.lax.cummax(jnp.where(~sat & (dt > 0), k, -1), axis=0)  # the last unsaturated sample
    at = jnp.maximum(last, 0)
    held = jnp.where(last >= 0, jnp.take_along_axis(x / dts, at, axis=0), hold0[None, :])
    cum = jnp.broadcast_to(jnp.cumsum(blk.dt)[:, None], x.shape)
    run = jnp.where(last >= 0, cum - jnp.take_along_axis(cum, at, axis=0), run0[None, :] + cum)
    hold = sat & (run > IMU_HOLD_S + 0.5 * dt)
    n = run / dts
    var = jnp.where(sat, jnp.where(hold, 1.0, 2.0 * n - 1.0) * x**2, 0.0)
    var = var + jnp.where(spike, (jnp.repeat(jnp.asarray(IMU_SPIKE), 3) * dt) ** 2, 0.0)
    x = jnp.where(hold, held * dt, x)
    return blk._replace(dtheta=x[:, :3], dvel=x[:, 3:]), var, held[-1], run[-1]


def _imu_clean(blk: Epochs, hold0, run0):
    """What :func:`_imu_errors` gives for an epoch without a flagged sample, without its work: the
    increments as they are, no variance, the hold rate of the last sample and a run of 0 (the
    earlier ones if the epoch has no sample), bit for bit."""
    dt = blk.dt[:, None]
    x = jnp.concatenate([blk.dtheta, blk.dvel], axis=1)
    k = jnp.arange(x.shape[0])
    last = jnp.max(jnp.where(blk.dt > 0, k, -1))
    at = jnp.maximum(last, 0)
    held = jnp.where(last >= 0, x[at] / jnp.where(dt[at] > 0, dt[at], 1.0), hold0)
    return blk, jnp.zeros_like(x), held, jnp.where(last >= 0, 0.0 * run0, run0)


def _imu_noise(Phi, Qd, nav0: NavState, navs: NavState, seg, var, flagged):
    """Qd of each segment with the flagged samples' increment errors: the body-axis variances
    ``var`` (K, 6) rotated to n at each sample, summed over the segment's samples ``seg`` (2, K)
    and put at the segment's start, ``Qd + Phi Q_x Phi^T`` with ``Q_x[v, v] = sum C_k diag(var_a)
    C_k^T``, ``Q_x[phi, phi] = sum C_k diag(var_g) C_k^T`` (conservative: each error is carried over
    the whole segment).  A segment without flagged samples keeps its Qd exactly."""
    q_prev = jnp.concatenate([nav0.q_nb[None], navs.q_nb[:-1]])
    C = jax.vmap(dcm_from_quat)(q_prev)
    Qg = jnp.einsum("kab,kb,kcb,jk->jac", C, var[:, :3], C, seg)
    Qa = jnp.einsum("kab,kb,kcb,jk->jac", C, var[:, 3:], C, seg)
    Qx = jnp.zeros((2, 6, 6)).at[:, :3, :3].set(Qa).at[:, 3:, 3:].set(Qg)
    # Phi's columns of v and phi are zero below the navigation rows (the other states are random
    # constants, walks or the Gauss-Markov block: Phi is the identity or diagonal there)
    nav = S.NAV.stop
    G = Phi[:, :nav, S.VEL.start:S.ATT.stop]
    Qd_x = Qd.at[:, :nav, :nav].add(jnp.einsum("jab,jbc,jdc->jad", G, Qx, G))
    any_j = jnp.any(flagged[None, :] & (seg > 0), axis=1)
    return jnp.where(any_j[:, None, None], Qd_x, Qd)


def _imu_noise_if_flagged(Phi, Qd, nav0, navs, seg, var, flagged, imu_faults=None):
    """:func:`_imu_noise` where a sample of the epoch is flagged; else Qd as it is, without the
    work (:func:`_if_flagged`)."""
    return _if_flagged(jnp.any(flagged), imu_faults, lambda: _imu_noise(Phi, Qd, nav0, navs, seg, var, flagged),
                       lambda: Qd)


def _if_flagged(flagged, imu_faults, yes, no):
    """``yes()`` for an epoch with a flagged IMU sample (``flagged``), else ``no()``: most epochs
    have none, and ``lax.cond`` runs one branch, but under vmap a per-lane predicate runs both for
    every lane, as a select.  ``imu_faults`` (:func:`run`), the same for all lanes, False: no
    lane has a flagged sample anywhere, so ``no()`` alone, one branch; the same answer either way
    (to rounding, about 1e-13 relative: XLA fuses the epoch differently around the extra branch)."""
    per_epoch = lambda: jax.lax.cond(flagged, yes, no)  # noqa: E731
    return per_epoch() if imu_faults is None else jax.lax.cond(imu_faults, per_epoch, no)


def any_imu_flag(epochs: Epochs, noise: Noise):
    """Whether any sample of ``epochs`` is flagged (saturated, a clip run or a spike: the
    module docstring, "IMU faults"): what :func:`run`'s ``imu_faults`` may be."""
    sat, spike = jax.vmap(lambda blk: _imu_flags(blk, noise))(epochs)
    return jnp.any(sat | spike)


def _transitions(lin: error_model.Linearization, T, noise: Noise, active, layout: S.Layout, gnss_scale,
                 vectorized: bool = False):
    """Phi and Qd of each segment: the core states with F at the segment's mean
    (error_model.discretize; ``vectorized``, :func:`run`: block by block), masked to the
    configuration's states, and the Gauss-Markov GNSS block exactly (error_model.gauss_markov;
    its driving noise scaled by the epoch's DOP factor, as the white GNSS noise is)."""
    nc = layout.n_core
    act = active[:nc]
    mask = jnp.outer(act, act)
    q = jnp.concatenate([error_model.noise_psd(noise.process), jnp.zeros(nc - S.N)]) * act

    def phi_qd(lin_j, T_j):
        return error_model.discretize(error_model.system_matrix_core(lin_j, layout) * mask, q, T_j,
                                      coupled=layout.coupled, driven=layout.driven if vectorized else None)

    Phi, Qd = jax.vmap(phi_qd)(lin, T)
    if not layout.gnss_gm:
        return Phi, Qd
    phi, qd = error_model.gauss_markov(noise.gnss_gm_sigma, noise.gnss_gm_tau, T)  # (2,)
    pad = ((0, 0), (0, 3), (0, 3))
    gm = layout.GM
    Phi = jnp.pad(Phi, pad).at[:, gm, gm].set(phi[:, None, None] * jnp.eye(3))
    Qd = jnp.pad(Qd, pad).at[:, gm, gm].set(jax.vmap(jnp.diag)(qd[:, None] * gnss_scale**2))
    return Phi, Qd


def _propagate(P, Phi, Qd):
    P = Phi @ P @ Phi.T + Qd
    return 0.5 * (P + P.T)


def _stack(c: Carry, latches, blk: Epochs, start: Start, noise: Noise, layout: S.Layout, e_gnss, a_odo, dh_lin=None):
    """The epoch's measurements as stacked (z, H, R) over the layout's states; ``e_gnss`` is the
    GNSS position-error estimate at the fix (Layout.gnss_gm), ``a_odo`` the body acceleration at
    the odometer sample (:func:`_odometer_acceleration`), ``dh_lin`` the K_zb column's
    linearization point (:func:`baro_linearization`; None: the reading)."""
    lg, lo, lb = latches
    lever_b = start.lever_b + noise.gnss_lever_db  # the drive's antenna lever arm and its fitted correction
    sig_pos = jnp.stack([noise.gnss_pos_h, noise.gnss_pos_h, noise.gnss_pos_v]) * blk.gnss_scale
    zp, Hp, Rp = meas.gnss_position(lg.lla, lg.v_n, lg.q_nb, blk.gnss_lla, blk.gnss_age, lever_b, sig_pos)
    w_eb = lg.w_ib - dcm_from_quat(lg.q_nb).T @ earth.omega_ie_n(lg.lla[0])  # body rate over the Earth
    zv, Hv, Rv = meas.gnss_velocity(lg.v_n, lg.q_nb, w_eb, blk.gnss_vel, lever_b, gnss_velocity_sigma(noise) * blk.gnss_vel_scale)
    w_eb_o = lo.w_ib - dcm_from_quat(lo.q_nb).T @ earth.omega_ie_n(lo.lla[0])
    zo, Ho, Ro = meas.odometer(lo.v_n, lo.q_nb, blk.odo_speed, c.odo, noise.odo_speed, noise.odo_nhc,
                               lo.w_ib, a_odo, noise.odo_lever, noise.odo_slip, noise.odo_speed_accel,
                               noise.odo_lever_b, w_eb_o)
    zb, Hb, Rb = meas.barometer(lb.lla[2], start.h0, blk.baro_dh, c.k_zb, noise.baro_h, c.b_h, dh_lin)
    z = jnp.concatenate([zp, zv, zo, zb])
    H = jnp.concatenate([Hp, Hv, Ho, Hb])
    R = jax.scipy.linalg.block_diag(Rp, Rv, Ro, Rb)
    if layout.n == S.N:
        return z, H, R
    H = jnp.pad(H, ((0, 0), (0, layout.n - S.N)))
    if layout.imu_scale:  # the lever-arm velocity sees the gyro scale error through w_ib
        H = H.at[ROWS["gnss_vel"], layout.SG].set(-dcm_from_quat(lg.q_nb) @ skew(lever_b) * lg.w_ib[None, :])
        H = H.at[ROWS["odo"], layout.SG].set(-skew(noise.odo_lever_b) * lo.w_ib[None, :])
    if layout.gnss_gm:  # y = truth + e + white: z = h(x_ins) - y + e_hat = dr - (e - e_hat) + ...
        z = z.at[ROWS["gnss_pos"]].add(e_gnss)
        H = H.at[ROWS["gnss_pos"], layout.GM].set(-jnp.eye(3))
    return z, H, R


def gnss_velocity_sigma(noise: Noise):
    """(3,) N, E, D sigma of the GNSS velocity at a median fix: ``gnss_vel`` on each axis, the
    vertical ``gnss_vel_v`` where it is given (nonzero)."""
    s = noise.gnss_vel
    return jnp.stack([s, s, jnp.where(noise.gnss_vel_v > 0, noise.gnss_vel_v, s)])


def _odometer_acceleration(v0_n, lo: Latch, T_a):
    """The vehicle's mean acceleration in body axes over the epoch's first segment (its start to
    the odometer sample, ``T_a`` seconds): ``C_bn (v_n(odo) - v_n(start)) / T_a`` from the
    mechanized velocities (gravity compensated, so 0 at rest; 0 where the segment is empty)."""
    a_n = (lo.v_n - v0_n) / jnp.where(T_a > 0, T_a, 1.0) * (T_a > 0)
    return dcm_from_quat(lo.q_nb).T @ a_n


def _rows_available(blk: Epochs, aid: Aiding, outages):
    """Row masks before gating: sensor present in the epoch, used by the configuration, and GNSS
    not inside an outage window ``[start, end)`` (rows of +inf are unused)."""
    has_gnss = blk.gnss_idx >= 0
    in_outage = jnp.any((blk.gnss_t >= outages[:, 0]) & (blk.gnss_t < outages[:, 1]))
    gnss = has_gnss & ~in_outage
    pos = gnss & aid.gnss_pos
    vel = gnss & blk.gnss_vel_ok & aid.gnss_vel
    has_odo = blk.odo_idx >= 0
    odo = has_odo & aid.odo
    nhc = has_odo & aid.nhc
    baro = (blk.baro_idx >= 0) & aid.baro
    return jnp.concatenate(
        [jnp.full(3, pos), jnp.full(3, vel), jnp.stack([odo, nhc, nhc]), baro[None]]
    )


class Stage(NamedTuple):
    """The sensors one update stage applies: their rows of the stacked measurement, in order, and
    each sensor's slice of those rows."""

    idx: jnp.ndarray  # (m,) int rows of the 10-row stack
    blocks: dict  # name -> slice into the stage's m rows


def stage(names) -> Stage:
    """The Stage of the sensors ``names`` (in the order of SENSORS, rows as in ROWS)."""
    idx, blocks = [], {}
    for name in SENSORS:
        if name in names:
            r = ROWS[name]
            blocks[name] = slice(len(idx), len(idx) + r.stop - r.start)
            idx.extend(range(r.start, r.stop))
    return Stage(np.array(idx), blocks)


class Gate(NamedTuple):
    """What the gate found for one stage: (4,) arrays over SENSORS (0, 0, True, 0, 0 for the
    sensors not in the stage) and each sensor's own block of the stage's rows."""

    nis: jnp.ndarray  # (4,) prior NIS
    dof: jnp.ndarray  # (4,) rows present
    ok: jnp.ndarray  # (4,) bool, passed
    ll: jnp.ndarray  # (4,) log N(z; 0, S) of the block at the stage's prior
    ll_jump: jnp.ndarray  # (4,) the same under the sensor's second hypothesis, S + J (the GNSS
    #                       position jump, the GNSS velocity outlier; = ll for the others)
    z: jnp.ndarray  # (m,) the stage's innovation, masked
    S: jnp.ndarray  # (m, m) block-diagonal: each sensor's own (marginal) S, identity on masked rows


def _gate(P, z, H, R, rows, gate_chi2, st: Stage, J=None):
    """Prior NIS and log-density of each sensor of the stage (``z, H, R, rows``: the stage's
    rows) and the chi-square gate (threshold by dof; inf = off).  ``J``: {sensor: the extra
    covariance of its block under its second hypothesis} (the GNSS position jump, the GNSS
    velocity outlier).  Returns the :class:`Gate` and the stage's row flags after the gate."""
    J = J or {}
    nis, dof, ok, ll, ll_jump, zb, Sb = [], [], [], [], [], [], []
    keep = rows
    zero = jnp.zeros(())
    for i, name in enumerate(SENSORS):
        if name not in st.blocks:
            nis.append(zero)
            dof.append(jnp.zeros((), dtype=int))
            ok.append(jnp.asarray(True))
            ll.append(zero)
            ll_jump.append(zero)
            continue
        s = st.blocks[name]
        zs, Hs, Rs = kalman.mask_rows(z[s], H[s], R[s][:, s], rows[s])
        n = jnp.sum(rows[s])
        q, l, Ss = kalman.density(P, zs, Hs, Rs, n)
        v = jnp.where(n > 0, q, 0.0)
        pas = v <= gate_chi2[n]  # NaN (S not PD) is rejected
        keep = keep.at[s].set(rows[s] & pas)
        nis.append(v)
        dof.append(n)
        ok.append(pas)
        ll.append(l)
        zb.append(zs)
        Sb.append(Ss)
        if name in J:
            a = rows[s].astype(z.dtype)
            ll_jump.append(kalman.density(P, zs, Hs, Rs + J[name] * jnp.outer(a, a), n)[1])
        else:
            ll_jump.append(l)
    g = Gate(jnp.stack(nis), jnp.stack(dof), jnp.stack(ok), jnp.stack(ll), jnp.stack(ll_jump),
             jnp.concatenate(zb), jax.scipy.linalg.block_diag(*Sb))
    return g, keep


def _feedback(m: Mech, c: Carry, dx, layout: S.Layout, e_gnss):
    """Closed-loop correction of the navigation state and the sensor-error estimates (the
    layout's optional estimates too: ``e_gnss`` is the GNSS error estimate carried to the epoch
    end)."""
    nav = m.nav
    lla = nav.lla - earth.ned_to_dlla(dx[S.POS], nav.lla)
    v_n = nav.v_n - dx[S.VEL]
    q = quat_mul(quat_from_rotvec(dx[S.ATT]), nav.q_nb)  # C_true = exp([phi x]) C_ins
    q = q / jnp.linalg.norm(q)
    mech = Mech(NavState(lla, v_n, q), m.dtheta_prev, m.dvel_prev)
    extra = {}
    if layout.imu_scale:
        extra.update(s_a=c.s_a + dx[layout.SA], s_g=c.s_g + dx[layout.SG])
    if layout.gnss_gm:
        extra.update(e_gnss=e_gnss + dx[layout.GM])
    return (mech, c.b_a + dx[S.BA], c.b_g + dx[S.BG], c.odo + dx[S.ODO], c.k_zb + dx[S.K_ZB],
            c.b_h + dx[S.B_H], extra)


# Stage A of an epoch updates the odometer rows at the odometer's own sample, stage B the GNSS and
# barometer rows at the epoch end (module docstring).
STAGE_A = stage(("odo",))
STAGE_B = stage(("gnss_pos", "gnss_vel", "baro"))


def _apply(P, z, H, R, rows, gate_chi2, st: Stage, J=None):
    """One update stage: the stage's rows of the stack, gated, in one Kalman update.  Returns the
    update, the rows applied and the :class:`Gate`."""
    i = st.idx
    z, H, R, rows = z[i], H[i], R[i][:, i], rows[i]
    g, keep = _gate(P, z, H, R, rows, gate_chi2, st, J)
    return kalman.update(P, z, H, R, keep), keep, g


def second_probs(noise: Noise, layout: S.Layout):
    """(4,) the probability of each sensor's second hypothesis (the GNSS position jump with
    Layout.gnss_gm, the GNSS velocity outlier with Layout.gnss_vel_outliers; 0 elsewhere)."""
    zero = jnp.zeros(())
    return jnp.stack([noise.gnss_jump_prob if layout.gnss_gm else zero,
                      noise.gnss_vel_out_prob if layout.gnss_vel_outliers else zero, zero, zero])


def _loglik_rest(present, ok, ll, ll_jump, p):
    """(4,) the epoch's log-likelihood terms that the applied innovations do not hold, and (4,)
    the responsibility of each sensor's second hypothesis: a gated sensor still scores its
    density ``log N(z; 0, S)`` (rejecting a fix must not look likely), and a sensor with a second
    hypothesis of probability ``p`` (4,) (the GNSS position jump, the GNSS velocity outlier) is
    scored by the mixture ``(1 - p) N(z; 0, S) + p N(z; 0, S + J)`` (module docstring): its
    correction to the Gaussian term, applied or gated (exactly 0 where p = 0)."""
    mix = kalman.log_mixture(ll, ll_jump, p)
    p_safe = jnp.where(p > 0, p, 1.0)
    resp = jnp.where(present & (p > 0), jnp.exp(jnp.log(p_safe) + ll_jump - mix), 0.0)
    return jnp.where(present & ~ok, ll, 0.0) + jnp.where(present, mix - ll, 0.0), resp


def _masked(S, drop):
    """S with the rows and columns ``drop`` replaced by unit ones (how an absent row is written)."""
    a = (~drop).astype(S.dtype)
    return S * jnp.outer(a, a) + jnp.diag(1.0 - a)


def _inflate(P, inflate, n, nhc=False):
    """P with the sigma of the states each sensor in ``inflate`` (4,) measures multiplied by
    INFLATE_SIGMA (D P D: the correlations are kept, P stays positive definite); ``nhc``: the
    configuration applies the constraints, which adds INFLATED_WITH_NHC."""
    d = jnp.ones(n)
    for i, name in enumerate(SENSORS):
        for sl, on in ((INFLATED_STATES[name], inflate[i]), (INFLATED_WITH_NHC.get(name), inflate[i] & nhc)):
            if sl is not None:
                d = d.at[sl].set(jnp.where(on, INFLATE_SIGMA, 1.0) * d[sl])
    return d[:, None] * P * d[None, :]


def _blocks(S_a, S_b):
    """The two stages' innovation covariances in the 10-row layout (zero across stages)."""
    S = jnp.zeros((N_ROWS, N_ROWS))
    S = S.at[STAGE_A.idx[:, None], STAGE_A.idx[None, :]].set(S_a)
    return S.at[STAGE_B.idx[:, None], STAGE_B.idx[None, :]].set(S_b)


class EpochModel(NamedTuple):
    """The linear model of one epoch (:func:`epoch_model`): what the filter's covariance recursion
    and a covariance analysis without data (navjax.budget) both need."""

    Phi: jnp.ndarray  # (2, n, n) segment A (epoch start -> odometer sample), segment B (-> epoch end)
    Qd: jnp.ndarray  # (2, n, n) their discrete process noise
    z: jnp.ndarray  # (10,) the stacked innovation (ROWS)
    H: jnp.ndarray  # (10, n) masked to the configuration's states
    R: jnp.ndarray  # (10, 10)
    rows: jnp.ndarray  # (10,) bool, rows available before the gate (sensor present, used, not in an outage)
    e_gnss: jnp.ndarray  # (3,) the GNSS error estimate carried to the epoch end (Layout.gnss_gm)
    lin: error_model.Linearization  # F's operating points of the two segments
    T: jnp.ndarray  # (2,) segment lengths [s]
    a_odo: jnp.ndarray  # (3,) body acceleration over the first segment (the odometer rows' dynamic noise)
    latches: tuple  # (Latch,) x 3: the navigation state at the GNSS, odometer and barometer samples


def epoch_model(c: Carry, blk: Epochs, navs: NavState, dth_c, dv_c, *, start, noise, aid, outages, layout,
                imu_var=None, imu_flagged=None, imu_faults=None, vectorized: bool = False) -> EpochModel:
    """Phi and Qd of the epoch's two segments (cut at the odometer sample) and the stacked
    measurement (z, H, R) with the rows available, from the navigation state at every sample of
    the epoch (``navs``, after the sample; ``c.mech.nav`` before the first) and the compensated
    increments.  Pure: the filter calls it on its mechanized states; navjax.budget on the true
    trajectory.  ``imu_var`` (K, 6), ``imu_flagged`` (K,): the flagged IMU samples' variances
    (module docstring, "IMU faults"); None: no flagged samples.  ``imu_faults``, ``vectorized``:
    :func:`run`."""
    K = blk.dt.shape[0]
    latches = _latches(navs, dth_c, blk.dt, blk)
    split = jnp.where(blk.odo_idx >= 0, blk.odo_idx, K - 1)
    lin, T = _segments(c.mech.nav, navs, dv_c, dth_c, blk.dt, split, layout)
    Phi, Qd = _transitions(lin, T, noise, aid.states, layout, blk.gnss_scale, vectorized)
    if imu_var is not None:
        seg = jnp.stack([jnp.arange(K) <= split, jnp.arange(K) > split]).astype(blk.dt.dtype)
        Qd = _imu_noise_if_flagged(Phi, Qd, c.mech.nav, navs, seg, imu_var, imu_flagged, imu_faults)
    # the GNSS error estimate decays to the epoch end, where the fix is (navjax.epochs)
    e_gnss = c.e_gnss * jnp.exp(-jnp.sum(T) / noise.gnss_gm_tau) if layout.gnss_gm else c.e_gnss
    a_odo = _odometer_acceleration(c.mech.nav.v_n, latches[1], T[0])
    z, H, R = _stack(c, latches, blk, start, noise, layout, e_gnss, a_odo,
                     baro_linearization(c, latches[2].lla[2], blk.baro_dh))
    H = H * aid.states[None, :]
    rows = _rows_available(blk, aid, outages)
    return EpochModel(Phi, Qd, z, H, R, rows, e_gnss, lin, T, a_odo, latches)


def baro_linearization(c: Carry, h_baro, dh):
    """The K_zb column's linearization point (module docstring, "Scale factors"): the last
    barometer reading carried by the INS's height change to this one's sample, ``h_baro`` the
    INS height there; the reading ``dh`` itself before the first."""
    carried, have = c.dh_carried[0], c.dh_carried[1] > 0
    return jnp.where(have, carried + (h_baro - c.mech.nav.lla[2]) / (1.0 + c.k_zb), dh)


def _carry_baro_reading(c: Carry, blk: Epochs, h_baro, h_end):
    """:attr:`Carry.dh_carried` at the epoch's end, before the feedback (the reading of this epoch,
    or the one carried in, moved by the mechanized height change; the feedback is a correction of
    the INS, not a motion, so it is left out)."""
    have = blk.baro_idx >= 0
    carried = jnp.where(have, blk.baro_dh + (h_end - h_baro) / (1.0 + c.k_zb),
                        c.dh_carried[0] + (h_end - c.mech.nav.lla[2]) / (1.0 + c.k_zb))
    return jnp.stack([carried, jnp.where(have, 1.0, c.dh_carried[1])])


def _epoch(c: Carry, blk: Epochs, *, start, noise, aid, outages, gate_chi2, layout, tape=False,
           likelihood_terms=True, vectorized=False, jacobians=True, imu_faults=None):
    sat, spike = _imu_flags(blk, noise)
    blk, imu_var, imu_hold, imu_run = _if_flagged(
        jnp.any(sat | spike), imu_faults, lambda: _imu_errors(blk, sat, spike, c.imu_hold, c.imu_run),
        lambda: _imu_clean(blk, c.imu_hold, c.imu_run))
    m, navs, dth_c, dv_c = _mechanize_epoch(c, blk, layout, vectorized, jacobians)
    mdl = epoch_model(c, blk, navs, dth_c, dv_c, start=start, noise=noise, aid=aid, outages=outages, layout=layout,
                      imu_var=imu_var, imu_flagged=jnp.any(sat | spike, axis=1), imu_faults=imu_faults,
                      vectorized=vectorized)
    Phi, Qd, z, H, R, rows, e_gnss = mdl.Phi, mdl.Qd, mdl.z, mdl.H, mdl.R, mdl.rows, mdl.e_gnss
    h_baro = mdl.latches[2].lla[2]  # the INS height at the barometer sample
    # stage A: to the odometer sample, odometer + NHC update (the error state there, prior zero)
    P_a = _propagate(c.P, Phi[0], Qd[0])
    up_a, rows_a, ga = _apply(P_a, z, H, R, rows, gate_chi2, STAGE_A)
    # stage B: the correction carried to the epoch end, GNSS + barometer update there
    dx_b = Phi[1] @ up_a.dx
    P = _propagate(up_a.P, Phi[1], Qd[1])
    # the second hypotheses: a jump of the receiver's correlated error (Layout.gnss_gm) adds J to
    # the fix's covariance, a velocity outlier (Layout.gnss_vel_outliers) J_v to the velocity's
    J = {}
    if layout.gnss_gm:
        J["gnss_pos"] = jnp.diag(noise.gnss_jump**2 * blk.gnss_scale**2)
    if layout.gnss_vel_outliers:
        J["gnss_vel"] = jnp.diag(noise.gnss_vel_out**2 * blk.gnss_vel_scale**2)
    up, rows_b, gb = _apply(P, z - H @ dx_b, H, R, rows, gate_chi2, STAGE_B, J)
    nis, dof, ll_s, ll_jump = ga.nis + gb.nis, ga.dof + gb.dof, ga.ll + gb.ll, ga.ll_jump + gb.ll_jump
    ok = ga.ok & gb.ok
    present = dof > 0
    streak = jnp.where(present, jnp.where(ok, 0, c.gate_streak + 1), c.gate_streak)
    use = present & ok
    mech, b_a, b_g, odo, k_zb, b_h, extra = _feedback(m, c, (dx_b + up.dx) * aid.states, layout, e_gnss)
    any_fault = up_a.fault | up.fault
    fault = jnp.where(any_fault, FAULT_S_NOT_PD, 0)
    fault = fault | jnp.where(jnp.all(jnp.isfinite(up.P)), 0, FAULT_NONFINITE_P)
    fault = fault | jnp.where(jnp.all(jnp.isfinite(mech.nav.lla)) & jnp.all(jnp.isfinite(mech.nav.v_n)), 0, FAULT_NONFINITE_STATE)
    # scored rows: applied (unless the update faulted) and gated
    n_used = jnp.sum(rows_a) * (~up_a.fault) + jnp.sum(rows_b) * (~up.fault) + jnp.sum(jnp.where(present & ~ok, dof, 0))
    rest, resp = _loglik_rest(present, ok, ll_s, ll_jump, second_probs(noise, layout))
    loglik = up_a.loglik + up.loglik + jnp.sum(rest)
    loglik = jnp.where(jnp.isnan(loglik), -jnp.inf, loglik)  # a block whose S is not PD: nothing likely
    P_new = up.P
    if layout.gnss_gm:  # a gated fix: the receiver's correlated error may have jumped
        jump = jnp.where(present[0] & ~ok[0], noise.gnss_jump**2, 0.0) * blk.gnss_scale**2
        P_new = P_new.at[layout.GM, layout.GM].add(jnp.diag(jump))
    inflates = jnp.array([INFLATED_STATES[name] is not None for name in SENSORS])
    inflate = present & ~ok & (streak >= GATE_MAX_STREAK) & inflates  # (4,) a long run of rejections
    P_new = _inflate(P_new, inflate, layout.n, aid.nhc)
    c_new = Carry(mech, b_a, b_g, odo, k_zb, P_new, c.loglik + loglik, c.n_rows + n_used, b_h, streak,
                  c.s_a, c.s_g, c.e_gnss, imu_hold, imu_run, _carry_baro_reading(c, blk, h_baro, m.nav.lla[2])
                  )._replace(**extra)
    out = EpochOut(
        t=blk.t_end,
        lla_prior=m.nav.lla - earth.ned_to_dlla(dx_b[S.POS], m.nav.lla),
        sigma_pos_prior=jnp.sqrt(jnp.maximum(jnp.diagonal(P)[S.POS], 0.0)),
        P_pos_prior=P[S.POS, S.POS],
        lla=mech.nav.lla,
        v_n=mech.nav.v_n,
        rpy=euler_from_quat(mech.nav.q_nb),
        sigma=jnp.sqrt(jnp.maximum(jnp.diagonal(up.P), 0.0)),
        P_nav=up.P[S.NAV, S.NAV],
        sensor_est=jnp.concatenate([b_a, b_g, odo, k_zb[None], b_h[None]]
                                   + ([c_new.s_a, c_new.s_g] if layout.imu_scale else [])
                                   + ([c_new.e_gnss] if layout.gnss_gm else [])),
        innovation=z * rows,
        z_used=jnp.zeros(N_ROWS).at[STAGE_A.idx].set(up_a.z).at[STAGE_B.idx].set(up.z),
        S_used=_blocks(up_a.S, up.S),
        nis=nis,
        nis_dof=dof,
        used=use & present,
        gated=present & ~ok,
        inflated=inflate,
        loglik=loglik,
        loglik_rest=rest,
        z_gated=jnp.zeros(N_ROWS).at[STAGE_A.idx].set(ga.z * ~rows_a).at[STAGE_B.idx].set(gb.z * ~rows_b),
        S_gated=_blocks(_masked(ga.S, rows_a), _masked(gb.S, rows_b)),
        jump_resp=resp[:2],
        jump_J=jnp.stack([J.get("gnss_pos", jnp.zeros((3, 3))), J.get("gnss_vel", jnp.zeros((3, 3)))]),
        fault=fault,
        imu_flagged=jnp.stack([jnp.sum(jnp.any(sat[:, :3], 1)), jnp.sum(jnp.any(sat[:, 3:], 1)),
                               jnp.sum(jnp.any(spike[:, :3], 1)), jnp.sum(jnp.any(spike[:, 3:], 1))]).astype(jnp.int32),
    )
    if not likelihood_terms:  # not produced at all (run's likelihood_terms)
        out = out._replace(**dict.fromkeys(LIKELIHOOD_TERMS))
    if tape:
        st = aid.states
        return c_new, (out, Tape(Phi, jnp.stack([P_a, P]), jnp.stack([up_a.P, P_new]),
                                 jnp.stack([up_a.dx * st, up.dx * st])))
    return c_new, out


def initial_carry(start: Start, noise: Noise, aid: Aiding) -> Carry:
    z3 = jnp.zeros(3)
    P0_diag = jnp.asarray(noise.P0_diag).at[S.B_H].add(jnp.asarray(start.h0_sigma) ** 2)
    P0_diag = P0_diag.at[S.ATT.start:S.ATT.start + 2].add(jnp.asarray(start.att_sigma) ** 2)
    P0 = jnp.diag(P0_diag * aid.states)
    z = jnp.zeros(())
    return Carry(Mech(start.nav, z3, z3), z3, z3, z3, z, P0, z, z, z, jnp.zeros(4, dtype=jnp.int32), z3, z3, z3,
                 dh_carried=jnp.zeros(2))


def seeded(c: Carry, zero, layout: S.Layout) -> Carry:
    """The carry with ``zero`` (a traced 0 that depends on what is differentiated, or vmapped
    over) added to what the updates correct or the estimates compensate (the navigation state
    and the previous compensated IMU increments, the sensor-error estimates of ``layout``, P,
    the log-likelihood, the carried barometer reading): the same values, and from the first
    epoch these carries have the tangent (are batched) that the epochs give them anyway.

    JAX finds a scan's carries with nonzero tangents, and under vmap its batched carries, by a
    fixpoint: one trace of the epoch's derivative (its batched form) a round.  Starting from the
    prior's derivative alone (P0), the fit's Fisher pass took three rounds (11, 20, 23 of the
    epoch's 130 inputs), and under jacfwd's vmap three more to find the batched ones; the
    gradient three; the Monte Carlo's vmaps three and two.  Seeded, the fit's searches end after
    their first round with the same epoch program (tests/test_carry_seed.py), the Monte
    Carlo's after two (the IMU's fault state and the row count are batched over its runs too).
    A 10-min drive (benchmarks/ab_trace.py, session 25): the trace of the Fisher pass 10.7-14.3
    -> 5.1-6.6 s, of the gradient 7.1-7.7 -> 4.6-5.2 s, and of a 64-run Monte Carlo chunk
    4.2-4.6 -> 3.5-3.6 s; the compiled programs as fast, their numbers the same to 3e-16
    relative.  The other carries (the IMU's fault state, the row count, the estimates the layout
    does not have) are the data's alone: seeding them would give a derivative tangents that
    stay zero."""
    extra = {k: getattr(c, k) + zero for k, on in (("s_a", layout.imu_scale), ("s_g", layout.imu_scale),
                                                   ("e_gnss", layout.gnss_gm)) if on}
    mech = Mech(NavState(*(x + zero for x in c.mech.nav)), c.mech.dtheta_prev + zero, c.mech.dvel_prev + zero)
    return c._replace(mech=mech, b_a=c.b_a + zero, b_g=c.b_g + zero, odo=c.odo + zero,
                      k_zb=c.k_zb + zero, P=c.P + zero, loglik=c.loglik + zero, b_h=c.b_h + zero,
                      dh_carried=c.dh_carried + zero, **extra)


def _empty_out(out_shape, n_rows: int):
    """What an epoch that is not run writes (:func:`run`'s ``n_valid``): zeros, and unit
    innovation covariances, as an epoch without a measurement writes (``_masked``)."""
    out = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), out_shape)
    if out.S_used is None:  # run without its likelihood terms
        return out
    return out._replace(S_used=jnp.eye(n_rows), S_gated=jnp.eye(n_rows))


def _scan_real(body, c0, epochs: Epochs, n_valid, empty):
    """The scan over all epochs, each after the first ``n_valid`` passing the carry through and
    writing ``empty`` (``lax.cond``): reverse mode differentiates it."""
    real = lambda c, xs: jax.lax.cond(xs[1] < n_valid, body, lambda c, blk: (c, empty), c, xs[0])  # noqa: E731
    return jax.lax.scan(real, c0, (epochs, jnp.arange(epochs.t_end.shape[0])))


def _loop_real(body, c0, epochs: Epochs, n_valid, empty):
    """The same as :func:`_scan_real` as a loop over the first ``n_valid`` epochs alone, into
    outputs that start as ``empty`` (no per-epoch branch; not reverse-differentiable)."""
    nb = epochs.t_end.shape[0]
    outs0 = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (nb,) + x.shape), empty)

    def step(k, state):
        c, outs = state
        c, out = body(c, jax.tree_util.tree_map(lambda x: x[k], epochs))
        return c, jax.tree_util.tree_map(lambda a, x: a.at[k].set(x), outs, out)

    return jax.lax.fori_loop(0, n_valid, step, (c0, outs0))


def run(epochs: Epochs, start: Start, noise: Noise, aid: Aiding, outages, gate_chi2, *, checkpoint=True,
        layout: S.Layout | None = None, tape: bool = False, n_valid=None, likelihood_terms: bool = True,
        differentiable: bool = True, vectorized: bool = False, imu_faults=None, carry_seed=None) -> Result:
    """Run the filter over all epochs (pure; jit it, vmap it, differentiate it).

    Args:
      epochs: per-epoch inputs (navjax.epochs.make_epochs).
      start: initial state from the start-up.
      noise: SI noise and priors (noise_from_params).
      aid: configuration flags (aiding(name)).
      outages: (n, 2) GNSS outage windows [start, end) in drive time; +inf rows are unused.
      gate_chi2: (4,) chi-square thresholds by degrees of freedom 0..3 (inf: no gating).
      checkpoint: the program is for reverse mode (a gradient): each epoch is rematerialized, so
        the gradient stores one carry and the strapdown's samples (navjax.ins.TRAJECTORY, 16
        numbers a sample) per epoch instead of every intermediate, and the strapdown's derivative
        is the recursion of its steps' Jacobians (navjax.ins.strapdown).  False: for a run or a
        forward-mode pass (the Fisher information over many directions, which runs and
        compiles faster with JAX's own derivative of the strapdown, navjax.ins.strapdown_scan);
        the same numbers either way.
      layout: the state layout (navjax.states.Layout); default: the one of the arrays' size
        (``aid.states``), which must match ``noise.P0_diag``.  The size cannot tell
        ``gnss_vel_outliers`` (no states): name the layout (:func:`navjax.noisemap.layout_for`) for a likelihood
        with the velocity's outlier hypothesis; the trajectory is the same either way.
      tape: also return each epoch's :class:`Tape` (``Result.tape``), what the RTS smoother
        needs (navjax.smoother.smooth); static.
      n_valid: the number of real epochs (an integer scalar, traced) when the epochs after them
        are padding (navjax.epochs.pad_epochs): those are not run (a ``lax.cond`` per epoch, or
        not visited with ``differentiable=False``), the carry passes through them and their
        outputs are zeros (unit innovation covariances), so the padding of a bucket costs no
        filter time.  Without a tape only.
      likelihood_terms: produce the EpochOut fields that only the likelihood's analysis reads
        (navjax.inputs.LIKELIHOOD_TERMS: the applied and gated innovation blocks with their
        covariances, the jump covariances, ``loglik_rest``); False: they are None and not
        computed, which a plain run does not need (the trajectory, ``loglik`` and ``nis`` are the
        same bit for bit); static.
      differentiable: with ``n_valid``, False runs a loop over the real epochs alone
        (``lax.fori_loop``: the padding is not visited, where the scan's per-epoch ``lax.cond``
        costs about 2 % of a forward run); the same bits, and forward mode and vmap still work,
        but reverse mode cannot differentiate it; static.
      vectorized: the program runs under vmap over many lanes (navjax.mc's runs and
        configurations): the strapdown expands its Earth terms about each epoch's starting
        latitude (navjax.earth.LatRef) and Phi, Qd are discretized block by block
        (navjax.states.Layout.driven).  The same arithmetic to rounding, with fewer costly
        operations per lane (XLA's CPU backend evaluates f64 sin and cos one element at a time,
        in every fusion that reads them) but more operations in all: faster across many lanes
        (+28 % Monte Carlo runs per minute), no faster on one lane, where the cost of each
        operation dominates; static.
      imu_faults: a bool scalar shared by every lane of a vmapped run (navjax.mc: any lane's
        :func:`any_imu_flag`), or None.  False: no sample is flagged, and the epochs skip the IMU
        faults' handling instead of computing it for every lane as a select (:func:`_if_flagged`);
        the same answer to rounding (benchmarks/ab_imu_faults.py: +9-16 % Monte Carlo runs a minute).
      carry_seed: a zero scalar that depends on what the run is differentiated in (tuning.loss:
        ``0 * sum(u)``) or vmapped over (navjax.mc), added to the initial carry's differentiated
        leaves (:func:`seeded`): the same numbers, and a shorter trace.
    """
    n = aid.states.shape[-1]
    if noise.P0_diag.shape[-1] != n:
        raise ValueError(f"noise has {noise.P0_diag.shape[-1]} states, the aiding flags {n}: "
                         "build both for one layout (noise_from_params, aiding)")
    layout = S.layout_of_size(n) if layout is None else layout
    if layout.n != n:
        raise ValueError(f"layout {layout} has {layout.n} states, the aiding flags {n}")
    body = lambda c, blk: _epoch(c, blk, start=start, noise=noise, aid=aid, outages=outages, gate_chi2=gate_chi2,  # noqa: E731
                                 layout=layout, tape=tape, likelihood_terms=likelihood_terms, vectorized=vectorized,
                                 jacobians=checkpoint, imu_faults=imu_faults)
    if checkpoint:  # the epoch's strapdown samples are kept: its derivative needs them, not a second scan
        body = jax.checkpoint(body, policy=jax.checkpoint_policies.save_only_these_names(TRAJECTORY))
    c0 = initial_carry(start, noise, aid)
    if carry_seed is not None:
        c0 = seeded(c0, carry_seed, layout)
    if n_valid is None or tape:
        final, outs = jax.lax.scan(body, c0, epochs)
    else:  # the padding after the real epochs is not run
        empty = _empty_out(jax.eval_shape(body, c0, jax.tree_util.tree_map(lambda x: x[0], epochs))[1], N_ROWS)
        final, outs = (_scan_real(body, c0, epochs, n_valid, empty) if differentiable
                       else _loop_real(body, c0, epochs, n_valid, empty))
    if tape:
        outs, tp = outs
        return Result(outs, final.loglik, final.n_rows, final, tp)
    return Result(outs, final.loglik, final.n_rows, final)
