"""The error-state index table: one place that says where each error state lives.

x = [dr_n (3), dv_n (3), phi (3), b_a (3), b_g (3), K_xo, dpsi, dtheta, K_zb, b_h]   (19 + 1)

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
"""

POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
BA = slice(9, 12)
BG = slice(12, 15)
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
