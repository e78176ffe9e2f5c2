"""The error-state index table: one place that says where each error state lives.

x = [dr_n (3), dv_n (3), phi (3), b_a (3), b_g (3), K_xo, dpsi, dtheta, K_zb, b_h]   (19 + 1)
    [+ s_a (3), s_g (3)]   optional: IMU scale-factor errors          (Layout.imu_scale)
    [+ e_gnss (3)]         optional: Gauss-Markov GNSS position error (Layout.gnss_gm)

The first 19 are the seed's model (eq. 10).  The 20th, b_h, is navjax's addition: the barometer
height offset.  The seed's initial height (the mean GNSS height over a minute at standstill)
carries the error of that mean, a constant that the 19-state model cannot represent, so its
predicted height sigma is too small once the barometer is used (seen in the Monte Carlo: 0.24 m
predicted against 0.49 m true); b_h takes that error and, with a random walk, the weather drift
of the pressure.  With its prior and noise at zero the filter is exactly the
seed's 19-state filter.

dr_n   position error in NED metres (INS minus true)
dv_n   velocity error in NED [m/s] (INS minus true)
phi    attitude error, phi-angle in the n frame: C_nb_ins = (I - [phi x]) C_nb_true
b_a    accelerometer bias [m/s^2], body axes
b_g    gyro bias [rad/s], body axes
K_xo   odometer scale-factor error (seed eq. 2)
dpsi   odometer-to-body yaw misalignment [rad] (seed eq. 4-5)
dtheta odometer-to-body pitch misalignment [rad]
K_zb   barometer scale-factor error (seed eq. 9)
b_h    barometer height offset [m] (truth minus estimate, like the other sensor errors)
s_a    accelerometer scale-factor error [-], body axes: f_meas = (1 + s_a) f + b_a + noise
s_g    gyro scale-factor error [-], body axes: w_meas = (1 + s_g) w + b_g + noise
e_gnss time-correlated GNSS position error, NED [m] (a first-order Gauss-Markov process: the
       slowly wandering part of the receiver's error, which white measurement noise cannot
       describe; docs/kingston.md), truth minus estimate like the sensor errors

The optional blocks are switched on by a :class:`Layout`, a static choice: a layout without them
is exactly the 19 + 1-state filter (same program, same numbers).
"""

from typing import NamedTuple

POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
BA = slice(9, 12)
BG = slice(12, 15)
NAV = slice(0, 9)  # position, velocity, attitude: the navigation states (EpochOut.P_nav)
ODO = slice(15, 18)
K_XO, DPSI, DTHETA = 15, 16, 17
BARO = slice(18, 20)
K_ZB = 18
B_H = 19
N_INS = 15
N_PAPER = 19
N = 20

NAMES = (
    "dr_N", "dr_E", "dr_D", "dv_N", "dv_E", "dv_D", "phi_N", "phi_E", "phi_D",
    "ba_x", "ba_y", "ba_z", "bg_x", "bg_y", "bg_z", "K_xo", "dpsi", "dtheta", "K_zb", "b_h",
)


class Layout(NamedTuple):
    """Which optional state blocks the filter carries (hashable: a static argument of jit).

    The blocks follow the 20 states above in this order: s_a, s_g (if ``imu_scale``), then
    e_gnss (if ``gnss_gm``).  The first ``n_core`` states are discretized together (the scale
    factors couple into the INS errors); the Gauss-Markov block couples to nothing in F and is
    discretized exactly on its own (navjax.error_model.gauss_markov).  ``gnss_vel_outliers``
    adds no state: it switches the GNSS velocity's outlier hypothesis on in the likelihood
    (navjax.filter), so the state count cannot tell it (:func:`layout_of_size` leaves it off).
    """

    imu_scale: bool = False
    gnss_gm: bool = False
    # not a state block: the GNSS velocity's outlier hypothesis in the likelihood (navjax.filter)
    gnss_vel_outliers: bool = False

    @property
    def n_core(self) -> int:
        return N + (6 if self.imu_scale else 0)

    @property
    def n(self) -> int:
        return self.n_core + (3 if self.gnss_gm else 0)

    @property
    def coupled(self) -> tuple:
        """The core states that F couples: its nonzero rows and columns are among them (the INS
        states and the scale factors).  The others (odometer, barometer) are random walks, whose
        Phi is I and Qd is q T exactly (navjax.error_model.discretize)."""
        return tuple(range(N_INS)) + (tuple(range(N, N + 6)) if self.imu_scale else ())

    @property
    def driven(self) -> int:
        """Of :attr:`Layout.coupled`, the leading states whose rows of F are nonzero: the navigation
        errors (position, velocity, attitude).  The biases and scale factors after them drive
        them and are random constants or walks themselves (navjax.error_model.discretize)."""
        return NAV.stop

    @property
    def SA(self) -> slice:
        return slice(N, N + 3)

    @property
    def SG(self) -> slice:
        return slice(N + 3, N + 6)

    @property
    def GM(self) -> slice:
        return slice(self.n_core, self.n_core + 3)

    @property
    def names(self) -> tuple:
        extra = ("sa_x", "sa_y", "sa_z", "sg_x", "sg_y", "sg_z") if self.imu_scale else ()
        gm = ("egnss_N", "egnss_E", "egnss_D") if self.gnss_gm else ()
        return NAMES + extra + gm


BASE = Layout()


def layout_of_size(n: int) -> Layout:
    """The layout whose state count is ``n`` (the counts 20, 23, 26, 29 are distinct)."""
    for lay in (Layout(False, False), Layout(False, True), Layout(True, False), Layout(True, True)):
        if lay.n == n:
            return lay
    raise ValueError(f"no state layout has {n} states")
