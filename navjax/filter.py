"""The closed-loop 19(+1)-state error-state Kalman filter as one jit-compiled ``lax.scan``.

Data flow per epoch (a block of K IMU samples, see :mod:`navjax.epochs`):

1. an inner scan mechanizes the K samples (:func:`navjax.ins.mech_step`) with the increments
   compensated by the current bias estimates, accumulates the mean specific force and attitude
   for F, and *latches* the navigation state at the sample where each aiding sensor has a
   measurement (the measurement is formed there; its error state is taken equal to the one at
   the epoch end, the usual delayed-state approximation, exact when the measurement falls on the
   epoch end as GNSS does);
2. the covariance is propagated once over the epoch: Phi, Qd of :mod:`navjax.error_model` with F
   at its epoch mean (the choice the filter tests measure against per-sample propagation);
3. all measurements of the epoch are stacked (GNSS position 3, GNSS velocity 3, odometer+NHC 3,
   barometer 1 rows), gated per sensor by a chi-square test on the prior NIS, and applied in one
   Joseph-form update (:mod:`navjax.kalman`), whose Cholesky also gives the log-likelihood;
4. the correction is fed back into the navigation state and the sensor-error estimates, and the
   error state is reset to zero (closed loop).

Which sensors a configuration uses and the outage windows are arrays, so one compiled program
serves every configuration and every outage placement (and they can be batched with vmap).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from navjax import earth, error_model, kalman
from navjax import measurements as meas
from navjax import states as S
from navjax.ins import Mech, NavState, mech_step
from navjax.rotations import dcm_from_quat, euler_from_quat, quat_from_rotvec, quat_mul

N_ROWS = 10
ROWS = {"gnss_pos": slice(0, 3), "gnss_vel": slice(3, 6), "odo": slice(6, 9), "baro": slice(9, 10)}
SENSORS = ("gnss_pos", "gnss_vel", "odo", "baro")

# A sensor rejected by the gate this many epochs in a row is accepted again: a filter that has
# drifted away (a bad start, a long outage) would otherwise gate every later fix and never recover.
GATE_MAX_STREAK = 5

FAULT_S_NOT_PD = 1
FAULT_NONFINITE_P = 2
FAULT_NONFINITE_STATE = 4


class Aiding(NamedTuple):
    """Which measurements and states a configuration uses (arrays: batchable, no recompiling)."""

    gnss_pos: jnp.ndarray  # () bool
    gnss_vel: jnp.ndarray  # () bool
    odo: jnp.ndarray  # () bool, odometer speed row
    nhc: jnp.ndarray  # () bool, the two non-holonomic rows
    baro: jnp.ndarray  # () bool
    states: jnp.ndarray  # (20,) float 0/1, the estimated states


def aiding(name: str) -> Aiding:
    """The named configurations: ``gnss_ins`` (the seed's 15-state baseline), ``gnss_ins_odo``
    (18), ``gnss_ins_baro`` (15 + K_zb + b_h), ``full`` (the seed's 19 + b_h)."""
    use_odo = name in ("gnss_ins_odo", "full")
    use_baro = name in ("gnss_ins_baro", "full")
    if name not in CONFIGS:
        raise ValueError(f"unknown configuration {name!r}; choose one of {', '.join(CONFIGS)}")
    st = jnp.concatenate(
        [jnp.ones(S.N_INS), jnp.full(3, float(use_odo)), jnp.full(2, float(use_baro))]
    )
    t = jnp.asarray(True)
    return Aiding(t, t, jnp.asarray(use_odo), jnp.asarray(use_odo), jnp.asarray(use_baro), st)


CONFIGS = ("gnss_ins", "gnss_ins_odo", "gnss_ins_baro", "full")


class Noise(NamedTuple):
    """Everything the filter needs from the parameters, in SI (a PyTree of scalars)."""

    process: error_model.ProcessNoise
    gnss_pos_h: jnp.ndarray  # m
    gnss_pos_v: jnp.ndarray  # m
    gnss_vel: jnp.ndarray  # m/s
    odo_speed: jnp.ndarray  # m/s
    odo_nhc: jnp.ndarray  # m/s
    baro_h: jnp.ndarray  # m
    P0_diag: jnp.ndarray  # (20,) initial variances (b_h: its floor; start.h0_sigma adds to it)


class Epochs(NamedTuple):
    """Per-epoch inputs, leading axis ``nb`` epochs of ``K`` IMU samples (see navjax.epochs)."""

    dtheta: jnp.ndarray  # (nb, K, 3)
    dvel: jnp.ndarray  # (nb, K, 3)
    dt: jnp.ndarray  # (nb, K), 0 for padding samples
    t_end: jnp.ndarray  # (nb,) time of the last sample
    gnss_idx: jnp.ndarray  # (nb,) int, sample of the fix within the epoch, -1 none
    gnss_t: jnp.ndarray  # (nb,) time of the fix
    gnss_age: jnp.ndarray  # (nb,) fix age at its sample [s]
    gnss_lla: jnp.ndarray  # (nb, 3)
    gnss_scale: jnp.ndarray  # (nb, 3) DOP factor of the N, E, D sigma (reported / median)
    gnss_vel_ok: jnp.ndarray  # (nb,) bool
    gnss_vel: jnp.ndarray  # (nb, 3)
    gnss_vel_scale: jnp.ndarray  # (nb, 3)
    odo_idx: jnp.ndarray  # (nb,) int
    odo_speed: jnp.ndarray  # (nb,)
    baro_idx: jnp.ndarray  # (nb,) int
    baro_dh: jnp.ndarray  # (nb,) relative barometric height, seed eq. 8 [m]


class Start(NamedTuple):
    """Initial condition from the start-up (navjax.startup)."""

    nav: NavState
    h0: jnp.ndarray  # () reference height of the barometer [m]
    lever_b: jnp.ndarray  # (3,) GNSS antenna lever arm, body axes [m]
    h0_sigma: jnp.ndarray = 0.0  # () standard error of h0 (the prior of b_h) [m]


class Carry(NamedTuple):
    mech: Mech
    b_a: jnp.ndarray  # (3,) accelerometer bias estimate
    b_g: jnp.ndarray  # (3,) gyro bias estimate
    odo: jnp.ndarray  # (3,) K_xo, dpsi, dtheta estimates
    k_zb: jnp.ndarray  # () barometer scale-factor estimate
    P: jnp.ndarray  # (20, 20)
    loglik: jnp.ndarray  # ()
    n_rows: jnp.ndarray  # () measurement rows used
    b_h: jnp.ndarray = 0.0  # () barometer height-offset estimate
    gate_streak: jnp.ndarray = jnp.zeros(4, dtype=jnp.int32)  # (4,) consecutive gated epochs per sensor


class EpochOut(NamedTuple):
    """What the filter reports at every epoch end (after the update)."""

    t: jnp.ndarray  # ()
    lla_prior: jnp.ndarray  # (3,) before the update (the outage-end drift is read here)
    sigma_pos_prior: jnp.ndarray  # (3,) N, E, D position sigma before the update
    P_pos_prior: jnp.ndarray  # (3, 3) position covariance before the update
    lla: jnp.ndarray  # (3,)
    v_n: jnp.ndarray  # (3,)
    rpy: jnp.ndarray  # (3,)
    sigma: jnp.ndarray  # (20,) state standard deviations
    P_nav: jnp.ndarray  # (9, 9) covariance of position, velocity, attitude (after the update)
    sensor_est: jnp.ndarray  # (11,) b_a, b_g, K_xo, dpsi, dtheta, K_zb, b_h
    innovation: jnp.ndarray  # (10,) stacked z (0 where absent)
    z_used: jnp.ndarray  # (10,) the innovation rows applied (0 elsewhere)
    S_used: jnp.ndarray  # (10, 10) their covariance H P H^T + R (identity on rows not applied):
    #                      with z_used, what the Fisher information of the parameters needs
    nis: jnp.ndarray  # (4,) prior NIS of each sensor block (0 where absent)
    nis_dof: jnp.ndarray  # (4,) its degrees of freedom (0 where absent)
    used: jnp.ndarray  # (4,) bool, applied
    gated: jnp.ndarray  # (4,) bool, rejected by the chi-square gate
    loglik: jnp.ndarray  # ()
    fault: jnp.ndarray  # () int bit flags


class Result(NamedTuple):
    epochs: EpochOut  # stacked over epochs
    loglik: jnp.ndarray  # () total
    n_rows: jnp.ndarray  # () measurement rows used
    final: Carry


def noise_from_params(p) -> Noise:
    """Map the SI parameter set (navjax.params.Params) onto the filter's noise and priors."""
    g = p.values
    proc = error_model.ProcessNoise(
        vrw=g["imu__accel_vrw_m_per_s_per_sqrt_h"],
        arw=g["imu__gyro_arw_deg_per_sqrt_h"],
        ba_rw=g["imu__accel_bias_rw_mg_per_sqrt_h"],
        bg_rw=g["imu__gyro_bias_rw_deg_per_h_per_sqrt_h"],
        kxo_rw=g["odometer__scale_factor_rw_per_sqrt_h"],
        mis_rw=g["odometer__misalignment_rw_deg_per_sqrt_h"],
        kzb_rw=g["barometer__scale_factor_rw_per_sqrt_h"],
        bh_rw=g["barometer__bias_rw_m_per_sqrt_h"],
    )
    o3 = jnp.ones(3)
    rp, yaw = g["priors__roll_pitch_sigma_deg"], g["priors__yaw_sigma_deg"]
    P0 = jnp.concatenate(
        [
            g["priors__pos_sigma_m"] ** 2 * o3,
            g["priors__vel_sigma_m_per_s"] ** 2 * o3,
            jnp.stack([rp**2, rp**2, yaw**2]),
            g["imu__accel_bias_mg"] ** 2 * o3,
            g["imu__gyro_bias_deg_per_h"] ** 2 * o3,
            jnp.stack(
                [
                    g["odometer__scale_factor_error"] ** 2,
                    g["odometer__yaw_misalignment_deg"] ** 2,
                    g["odometer__pitch_misalignment_deg"] ** 2,
                    g["barometer__scale_factor_error"] ** 2,
                    g["barometer__bias_sigma_m"] ** 2,
                ]
            ),
        ]
    )
    return Noise(
        process=proc,
        gnss_pos_h=g["gnss__pos_sigma_h_m"],
        gnss_pos_v=g["gnss__pos_sigma_v_m"],
        gnss_vel=g["gnss__vel_sigma_m_per_s"],
        odo_speed=g["odometer__speed_sigma_m_per_s"],
        odo_nhc=g["odometer__nhc_sigma_m_per_s"],
        baro_h=g["barometer__height_sigma_m"],
        P0_diag=P0,
    )


class Latch(NamedTuple):
    """Navigation state held at the sample of a measurement."""

    lla: jnp.ndarray
    v_n: jnp.ndarray
    q_nb: jnp.ndarray
    w_ib: jnp.ndarray


def _latch(l: Latch, hit, nav: NavState, w_ib) -> Latch:
    sel = lambda new, old: jnp.where(hit, new, old)  # noqa: E731
    return Latch(sel(nav.lla, l.lla), sel(nav.v_n, l.v_n), sel(nav.q_nb, l.q_nb), sel(w_ib, l.w_ib))


def _mechanize_epoch(c: Carry, blk: Epochs):
    """Inner scan: K strapdown steps, means for F, and the latched states of each sensor."""
    nav0 = c.mech.nav
    l0 = Latch(nav0.lla, nav0.v_n, nav0.q_nb, jnp.zeros(3))
    acc0 = (jnp.zeros(3), jnp.zeros((3, 3)), jnp.zeros(3))

    def step(state, x):
        m, (fdt, Cdt, vdt), lg, lo, lb = state
        k, dth, dv, dt = x
        dth_c = dth - c.b_g * dt
        dv_c = dv - c.b_a * dt
        C_prev = dcm_from_quat(m.nav.q_nb)
        m_new = mech_step(m, dth_c, dv_c, dt)
        m = jax.tree_util.tree_map(lambda a, b: jnp.where(dt > 0, a, b), m_new, m)
        acc = (fdt + C_prev @ dv_c, Cdt + C_prev * dt, vdt + m.nav.v_n * dt)
        w_ib = dth_c / jnp.where(dt > 0, dt, 1.0)
        lg = _latch(lg, k == blk.gnss_idx, m.nav, w_ib)
        lo = _latch(lo, k == blk.odo_idx, m.nav, w_ib)
        lb = _latch(lb, k == blk.baro_idx, m.nav, w_ib)
        return (m, acc, lg, lo, lb), None

    K = blk.dt.shape[0]
    xs = (jnp.arange(K), blk.dtheta, blk.dvel, blk.dt)
    (m, acc, lg, lo, lb), _ = jax.lax.scan(step, (c.mech, acc0, l0, l0, l0), xs)
    return m, acc, (lg, lo, lb)


def _propagate(c: Carry, m: Mech, acc, T, noise: Noise, active):
    """P over the epoch with F at its mean (error_model.discretize)."""
    fdt, Cdt, vdt = acc
    Ts = jnp.where(T > 0, T, 1.0)
    lin = error_model.Linearization(m.nav.lla, vdt / Ts, Cdt / Ts, fdt / Ts)
    F = error_model.system_matrix(lin) * jnp.outer(active, active)
    q = error_model.noise_psd(noise.process) * active
    Phi, Qd = error_model.discretize(F, q, T)
    P = Phi @ c.P @ Phi.T + Qd
    return 0.5 * (P + P.T)


def _stack(c: Carry, latches, blk: Epochs, start: Start, noise: Noise):
    """The epoch's measurements as stacked (z, H, R) and the availability of each row."""
    lg, lo, lb = latches
    sig_pos = jnp.stack([noise.gnss_pos_h, noise.gnss_pos_h, noise.gnss_pos_v]) * blk.gnss_scale
    zp, Hp, Rp = meas.gnss_position(lg.lla, lg.v_n, lg.q_nb, blk.gnss_lla, blk.gnss_age, start.lever_b, sig_pos)
    w_eb = lg.w_ib - dcm_from_quat(lg.q_nb).T @ earth.omega_ie_n(lg.lla[0])  # body rate over the Earth
    zv, Hv, Rv = meas.gnss_velocity(lg.v_n, lg.q_nb, w_eb, blk.gnss_vel, start.lever_b, noise.gnss_vel * blk.gnss_vel_scale)
    zo, Ho, Ro = meas.odometer(lo.v_n, lo.q_nb, blk.odo_speed, c.odo, noise.odo_speed, noise.odo_nhc)
    zb, Hb, Rb = meas.barometer(lb.lla[2], start.h0, blk.baro_dh, c.k_zb, noise.baro_h, c.b_h)
    z = jnp.concatenate([zp, zv, zo, zb])
    H = jnp.concatenate([Hp, Hv, Ho, Hb])
    R = jax.scipy.linalg.block_diag(Rp, Rv, Ro, Rb)
    return z, H, R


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


def _gate(P, z, H, R, rows, gate_chi2, streak):
    """Prior NIS of each sensor block and the chi-square gate (threshold by dof; inf = off); a
    sensor gated GATE_MAX_STREAK epochs in a row passes."""
    nis, dof, ok = [], [], []
    for name in SENSORS:
        s = ROWS[name]
        zs, Hs, Rs = kalman.mask_rows(z[s], H[s], R[s][:, s], rows[s])
        n = jnp.sum(rows[s])
        v = jnp.where(n > 0, kalman.nis(P, zs, Hs, Rs), 0.0)
        nis.append(v)
        dof.append(n)
        ok.append(v <= gate_chi2[n])
    ok = jnp.stack(ok) | (streak >= GATE_MAX_STREAK)
    return jnp.stack(nis), jnp.stack(dof), ok


def _feedback(m: Mech, c: Carry, dx):
    """Closed-loop correction of the navigation state and the sensor-error estimates."""
    nav = m.nav
    lla = nav.lla - earth.ned_to_dlla(dx[S.POS], nav.lla)
    v_n = nav.v_n - dx[S.VEL]
    q = quat_mul(quat_from_rotvec(dx[S.ATT]), nav.q_nb)  # C_true = exp([phi x]) C_ins
    q = q / jnp.linalg.norm(q)
    mech = Mech(NavState(lla, v_n, q), m.dtheta_prev, m.dvel_prev)
    return (mech, c.b_a + dx[S.BA], c.b_g + dx[S.BG], c.odo + dx[S.ODO], c.k_zb + dx[S.K_ZB],
            c.b_h + dx[S.B_H])


def _epoch(c: Carry, blk: Epochs, *, start, noise, aid, outages, gate_chi2):
    m, acc, latches = _mechanize_epoch(c, blk)
    T = jnp.sum(blk.dt)
    P = _propagate(c, m, acc, T, noise, aid.states)
    z, H, R = _stack(c, latches, blk, start, noise)
    H = H * aid.states[None, :]
    rows = _rows_available(blk, aid, outages)
    nis, dof, ok = _gate(P, z, H, R, rows, gate_chi2, c.gate_streak)
    present = dof > 0
    streak = jnp.where(present, jnp.where(ok, 0, c.gate_streak + 1), c.gate_streak)
    use = present & ok
    rows_used = rows & jnp.concatenate([jnp.full(3, use[0]), jnp.full(3, use[1]), jnp.full(3, use[2]), use[3:4]])
    up = kalman.update(P, z, H, R, rows_used)
    mech, b_a, b_g, odo, k_zb, b_h = _feedback(m, c, up.dx * aid.states)
    fault = jnp.where(up.fault, FAULT_S_NOT_PD, 0)
    fault = fault | jnp.where(jnp.all(jnp.isfinite(up.P)), 0, FAULT_NONFINITE_P)
    fault = fault | jnp.where(jnp.all(jnp.isfinite(mech.nav.lla)) & jnp.all(jnp.isfinite(mech.nav.v_n)), 0, FAULT_NONFINITE_STATE)
    n_used = jnp.sum(rows_used) * (~up.fault)
    c_new = Carry(mech, b_a, b_g, odo, k_zb, up.P, c.loglik + up.loglik, c.n_rows + n_used, b_h, streak)
    out = EpochOut(
        t=blk.t_end,
        lla_prior=m.nav.lla,
        sigma_pos_prior=jnp.sqrt(jnp.maximum(jnp.diagonal(P)[S.POS], 0.0)),
        P_pos_prior=P[S.POS, S.POS],
        lla=mech.nav.lla,
        v_n=mech.nav.v_n,
        rpy=euler_from_quat(mech.nav.q_nb),
        sigma=jnp.sqrt(jnp.maximum(jnp.diagonal(up.P), 0.0)),
        P_nav=up.P[:9, :9],
        sensor_est=jnp.concatenate([b_a, b_g, odo, k_zb[None], b_h[None]]),
        innovation=z * rows,
        z_used=up.z,
        S_used=up.S,
        nis=nis,
        nis_dof=dof,
        used=use & present,
        gated=present & ~ok,
        loglik=up.loglik,
        fault=fault,
    )
    return c_new, out


def initial_carry(start: Start, noise: Noise, aid: Aiding) -> Carry:
    z3 = jnp.zeros(3)
    P0_diag = noise.P0_diag.at[S.B_H].add(jnp.asarray(start.h0_sigma) ** 2)
    P0 = jnp.diag(P0_diag * aid.states)
    z = jnp.zeros(())
    return Carry(Mech(start.nav, z3, z3), z3, z3, z3, z, P0, z, z, z, jnp.zeros(4, dtype=jnp.int32))


def run(epochs: Epochs, start: Start, noise: Noise, aid: Aiding, outages, gate_chi2, *, checkpoint=True) -> Result:
    """Run the filter over all epochs (pure; jit it, vmap it, differentiate it).

    Args:
      epochs: per-epoch inputs (navjax.epochs.make_epochs).
      start: initial state from the start-up.
      noise: SI noise and priors (noise_from_params).
      aid: configuration flags (aiding(name)).
      outages: (n, 2) GNSS outage windows [start, end) in drive time; +inf rows are unused.
      gate_chi2: (4,) chi-square thresholds by degrees of freedom 0..3 (inf: no gating).
      checkpoint: rematerialize each epoch's inner scan in reverse mode, so the gradient stores
        one carry per epoch instead of one per IMU sample.
    """
    body = lambda c, blk: _epoch(c, blk, start=start, noise=noise, aid=aid, outages=outages, gate_chi2=gate_chi2)  # noqa: E731
    if checkpoint:
        body = jax.checkpoint(body)
    final, outs = jax.lax.scan(body, initial_carry(start, noise, aid), epochs)
    return Result(outs, final.loglik, final.n_rows, final)
