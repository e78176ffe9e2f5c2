"""What the filter takes and gives (navjax.filter): the PyTrees of its inputs and outputs, the
measurement rows, the codes of its fault and IMU flags, and the configurations.

The start-up, the epochs, the Monte Carlo and the reports build and read these; only
:mod:`navjax.filter` runs them.  The parameters become a :class:`Noise` in :mod:`navjax.noisemap`.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from navjax import error_model
from navjax import states as S
from navjax.ins import Mech, NavState

N_ROWS = 10
ROWS = {"gnss_pos": slice(0, 3), "gnss_vel": slice(3, 6), "odo": slice(6, 9), "baro": slice(9, 10)}
SENSORS = ("gnss_pos", "gnss_vel", "odo", "baro")

FAULT_S_NOT_PD = 1
FAULT_NONFINITE_P = 2
FAULT_NONFINITE_STATE = 4

# IMU samples the filter does not trust (navjax.filter's docstring, "IMU faults"): a sample within
# IMU_RANGE_FRACTION of the sensor's range (imu.gyro_range_deg_per_s, imu.accel_range_g) is
# saturated; navjax.epochs also flags runs of IMU_CLIP_RUN equal samples at the drive's extreme
# value (clipping at a range the parameters do not know) and replaces isolated spikes, a sample
# that departs from the mean of its two neighbours by more than IMU_SPIKE (gyro rad/s, accel
# m/s^2: a one-sample jump no car body makes; the 20-cm bumps of tests/test_sensor_faults.py depart
# by 1 g and 56 deg/s).  IMU_FLAG_* are the codes of Epochs.imu_flag.
IMU_RANGE_FRACTION = 0.95
IMU_HOLD_S = 0.1  # a saturated run longer than this is a sensor on its rail: hold (navjax.filter)
IMU_CLIP_RUN = 3
IMU_CLIP_FLOOR = (1.7453292519943295, 1.5 * 9.80665)  # (100 deg/s, 1.5 g): below it equal samples are not a clip
IMU_SPIKE = (8.726646259971648, 10.0 * 9.80665)  # (500 deg/s, 10 g)
IMU_FLAG_CLIP, IMU_FLAG_SPIKE = 1, 2
IMU_EVENTS = ("gyro_saturated", "accel_saturated", "gyro_spike", "accel_spike")  # EpochOut.imu_flagged


class Aiding(NamedTuple):
    """Which measurements and states a configuration uses (arrays: batchable, no recompiling)."""

    gnss_pos: jnp.ndarray  # () bool
    gnss_vel: jnp.ndarray  # () bool
    odo: jnp.ndarray  # () bool, odometer speed row
    nhc: jnp.ndarray  # () bool, the two non-holonomic rows
    baro: jnp.ndarray  # () bool
    states: jnp.ndarray  # (n,) float 0/1, the estimated states of the layout


class Configuration(NamedTuple):
    """A named configuration: the sensors it fuses and the parameter sections it can see."""

    name: str
    label: str  # for plots and tables
    odometer: bool  # the odometer speed and the two NHC rows, and the states K_xo, dpsi, dtheta
    barometer: bool  # the barometer row, and the states K_zb, b_h

    @property
    def sections(self) -> tuple:
        """The parameter sections (navjax.params) the configuration uses."""
        return ("imu", "gnss", "priors") + ("odometer",) * self.odometer + ("barometer",) * self.barometer


# The one table of configurations: the filter (aiding), the fit (tuning.parameters), the Monte
# Carlo, the plots and every command read it.  GNSS position and velocity aid all of them; the
# layout's optional states (IMU and GNSS errors) are estimated in every configuration.
CONFIGURATIONS = {c.name: c for c in (
    Configuration("gnss_ins", "GNSS/INS", False, False),  # the seed's 15-state baseline
    Configuration("gnss_ins_odo", "GNSS/INS/odometer", True, False),  # 18 states
    Configuration("gnss_ins_baro", "GNSS/INS/barometer", False, True),  # 15 + K_zb + b_h
    Configuration("full", "full (19+1 states)", True, True),  # the seed's 19 + b_h
)}
CONFIGS = tuple(CONFIGURATIONS)


def configuration(name: str, field: str = "config") -> Configuration:
    """The configuration named ``name``; a NavjaxError naming ``field`` for an unknown one."""
    try:
        return CONFIGURATIONS[name]
    except (KeyError, TypeError):
        from navjax.errors import NavjaxError

        raise NavjaxError(f"unknown configuration {name!r} (choose from {', '.join(CONFIGS)})", field=field) from None


def aiding(name: str, layout: S.Layout = S.BASE) -> Aiding:
    """The rows and states of configuration ``name`` (:data:`CONFIGURATIONS`) as NumPy arrays (host
    constants: nothing to compile until the filter's program takes them)."""
    c = configuration(name)
    use_odo, use_baro = c.odometer, c.barometer
    st = np.concatenate(
        [np.ones(S.N_INS), np.full(3, float(use_odo)), np.full(2, float(use_baro)), np.ones(layout.n - S.N)]
    )
    t = np.bool_(True)
    return Aiding(t, t, np.bool_(use_odo), np.bool_(use_odo), np.bool_(use_baro), st)


class Noise(NamedTuple):
    """Everything the filter needs from the parameters, in SI (a PyTree of scalars)."""

    process: error_model.ProcessNoise
    gnss_pos_h: jnp.ndarray  # m
    gnss_pos_v: jnp.ndarray  # m
    gnss_vel: jnp.ndarray  # m/s, per axis (N, E, and D unless gnss_vel_v > 0)
    odo_speed: jnp.ndarray  # m/s
    odo_nhc: jnp.ndarray  # m/s
    baro_h: jnp.ndarray  # m
    P0_diag: jnp.ndarray  # (n,) initial variances (b_h: its floor; start.h0_sigma adds to it)
    gnss_gm_sigma: jnp.ndarray = 0.0  # m, Gauss-Markov GNSS position error (per axis, at a median fix)
    gnss_gm_tau: jnp.ndarray = 1.0  # s, its correlation time
    gnss_jump: jnp.ndarray = 0.0  # m, jump sigma of that error after a gated fix (at a median fix)
    gnss_jump_prob: jnp.ndarray = 0.0  # probability of a jump at a fix (the likelihood's mixture weight)
    gnss_vel_out: jnp.ndarray = 0.0  # m/s, sigma of a GNSS velocity outlier (at a median fix)
    gnss_vel_out_prob: jnp.ndarray = 0.0  # probability that a GNSS velocity is an outlier
    gyro_range: jnp.ndarray = np.inf  # rad/s, the gyro's full scale (samples near it are saturated)
    accel_range: jnp.ndarray = np.inf  # m/s^2, the accelerometer's full scale
    gnss_vel_v: jnp.ndarray = 0.0  # m/s, the vertical GNSS velocity sigma (0: gnss_vel)
    odo_lever: jnp.ndarray = 0.0  # m, sigma of the odometer point's lever arm (navjax.measurements.odometer_dynamics_cov)
    odo_lever_b: jnp.ndarray = np.zeros(3)  # m, lever arm IMU -> odometer point, body axes (navjax.measurements.odometer)
    gnss_lever_db: jnp.ndarray = np.zeros(3)  # m, correction to Start.lever_b (the drive's antenna lever arm)
    odo_slip: jnp.ndarray = 0.0  # s, lateral velocity sigma per m/s^2 of lateral acceleration (side slip)
    odo_speed_accel: jnp.ndarray = 0.0  # s, speed sigma per m/s^2 of longitudinal acceleration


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
    imu_flag: jnp.ndarray = None  # (nb, K, 6) int8, gyro xyz then accel xyz: IMU_FLAG_CLIP, IMU_FLAG_SPIKE or 0


class Start(NamedTuple):
    """Initial condition from the start-up (navjax.startup)."""

    nav: NavState
    h0: jnp.ndarray  # () reference height of the barometer [m]
    lever_b: jnp.ndarray  # (3,) GNSS antenna lever arm, body axes [m]
    h0_sigma: jnp.ndarray = 0.0  # () standard error of h0 (the prior of b_h) [m]
    att_sigma: jnp.ndarray = 0.0  # () standard error of the start-up's roll and pitch [rad] (a start
    #                               in motion: what the acceleration compensation leaves), added to the prior


class Carry(NamedTuple):
    mech: Mech
    b_a: jnp.ndarray  # (3,) accelerometer bias estimate
    b_g: jnp.ndarray  # (3,) gyro bias estimate
    odo: jnp.ndarray  # (3,) K_xo, dpsi, dtheta estimates
    k_zb: jnp.ndarray  # () barometer scale-factor estimate
    P: jnp.ndarray  # (20, 20)
    loglik: jnp.ndarray  # ()
    n_rows: jnp.ndarray  # () measurement rows scored by the likelihood (applied or gated)
    b_h: jnp.ndarray = 0.0  # () barometer height-offset estimate
    gate_streak: jnp.ndarray = np.zeros(4, dtype=np.int32)  # (4,) consecutive gated epochs per sensor
    s_a: jnp.ndarray = np.zeros(3)  # (3,) accelerometer scale-factor estimate (Layout.imu_scale)
    s_g: jnp.ndarray = np.zeros(3)  # (3,) gyro scale-factor estimate (Layout.imu_scale)
    e_gnss: jnp.ndarray = np.zeros(3)  # (3,) GNSS position-error estimate, NED [m] (Layout.gnss_gm)
    imu_hold: jnp.ndarray = np.zeros(6)  # (6,) last unsaturated raw rate, gyro then accel (IMU faults)
    imu_run: jnp.ndarray = np.zeros(6)  # (6,) length of the current run of saturated samples [s]
    # (2,) the last barometer reading carried by the INS's height change to the epoch's start [m],
    # and 1 once there is one: the linearization point of the K_zb column (navjax.filter, "Scale factors")
    dh_carried: jnp.ndarray = np.zeros(2)


class EpochOut(NamedTuple):
    """What the filter reports at every epoch end (after the update)."""

    t: jnp.ndarray  # ()
    lla_prior: jnp.ndarray  # (3,) before the update (the outage-end drift is read here)
    sigma_pos_prior: jnp.ndarray  # (3,) N, E, D position sigma before the update
    P_pos_prior: jnp.ndarray  # (3, 3) position covariance before the update
    lla: jnp.ndarray  # (3,)
    v_n: jnp.ndarray  # (3,)
    rpy: jnp.ndarray  # (3,)
    sigma: jnp.ndarray  # (n,) state standard deviations
    P_nav: jnp.ndarray  # (9, 9) covariance of position, velocity, attitude (after the update)
    sensor_est: jnp.ndarray  # (11 [+6] [+3],) b_a, b_g, K_xo, dpsi, dtheta, K_zb, b_h [, s_a, s_g] [, e_gnss]
    innovation: jnp.ndarray  # (10,) stacked z (0 where absent)
    z_used: jnp.ndarray  # (10,) the innovation rows applied (0 elsewhere)
    S_used: jnp.ndarray  # (10, 10) their covariance H P H^T + R (identity on rows not applied):
    #                      with z_used, what the Fisher information of the parameters needs
    nis: jnp.ndarray  # (4,) prior NIS of each sensor block (0 where absent)
    nis_dof: jnp.ndarray  # (4,) its degrees of freedom (0 where absent)
    used: jnp.ndarray  # (4,) bool, applied
    gated: jnp.ndarray  # (4,) bool, rejected by the chi-square gate
    inflated: jnp.ndarray  # (4,) bool, a long run of rejections inflated the states it measures
    loglik: jnp.ndarray  # ()
    loglik_rest: jnp.ndarray  # (4,) the part of loglik outside the applied innovations, per sensor:
    #                           a gated block's log N(z; 0, S), the jump mixture's correction
    z_gated: jnp.ndarray  # (10,) the innovation rows the gate rejected (0 elsewhere)
    S_gated: jnp.ndarray  # (10, 10) each rejected block's own S (identity elsewhere)
    jump_resp: jnp.ndarray  # (2,) posterior probability of the GNSS position jump and of the GNSS
    #                          velocity outlier hypothesis (0: none or off)
    jump_J: jnp.ndarray  # (2, 3, 3) the covariance each adds to its block's S
    fault: jnp.ndarray  # () int bit flags
    imu_flagged: jnp.ndarray = None  # (4,) int samples of the epoch flagged, by IMU_EVENTS


# the EpochOut fields only the likelihood's analysis reads (the score and Fisher information of
# tuning.loss, the per-sensor held-out likelihood of tuning.validate): navjax.filter.run makes them
# only when asked (``likelihood_terms``), a plain run leaves them None
LIKELIHOOD_TERMS = ("z_used", "S_used", "z_gated", "S_gated", "jump_J", "loglik_rest")


class Tape(NamedTuple):
    """What the backward (RTS) pass needs of each epoch (``run(..., tape=True)``,
    navjax.smoother; docs/smoother.md): the epoch's two nodes, a = the odometer sample after stage
    A, b = the epoch end after stage B and feedback."""

    Phi: jnp.ndarray  # (2, n, n) Phi of segment A (epoch start -> a) and of segment B (a -> b)
    P_prior: jnp.ndarray  # (2, n, n) P before stage A's update (at a), before stage B's (at b)
    P_post: jnp.ndarray  # (2, n, n) P after stage A (at a); after stage B, as the next epoch starts from it (at b)
    dx: jnp.ndarray  # (2, n) the updates' increments: stage A's dx at a, stage B's (fed back with Phi_B dx_a) at b


class Result(NamedTuple):
    epochs: EpochOut  # stacked over epochs
    loglik: jnp.ndarray  # () total
    n_rows: jnp.ndarray  # () measurement rows scored by the likelihood (applied or gated)
    final: Carry
    tape: Tape | None = None  # stacked over epochs, with run(..., tape=True) (navjax.smoother)
