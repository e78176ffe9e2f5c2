"""The error-state index table: one place that says where each error state lives.

x = [dr_n (3), dv_n (3), phi (3), b_a (3), b_g (3), K_xo, dpsi, dtheta, K_zb]   (19 states)

dr_n   position error in NED metres (INS minus true)
dv_n   velocity error in NED [m/s] (INS minus true)
phi    attitude error, phi-angle in the n frame: C_nb_ins = (I - [phi x]) C_nb_true
b_a    accelerometer bias [m/s^2], body axes
b_g    gyro bias [rad/s], body axes
K_xo   odometer scale-factor error (seed eq. 2)
dpsi   odometer-to-body yaw misalignment [rad] (seed eq. 4-5)
dtheta odometer-to-body pitch misalignment [rad]
K_zb   barometer scale-factor error (seed eq. 9)
"""

POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
BA = slice(9, 12)
BG = slice(12, 15)
ODO = slice(15, 18)
K_XO, DPSI, DTHETA = 15, 16, 17
BARO = slice(18, 19)
K_ZB = 18
N_INS = 15
N = 19

NAMES = (
    "dr_N", "dr_E", "dr_D", "dv_N", "dv_E", "dv_D", "phi_N", "phi_E", "phi_D",
    "ba_x", "ba_y", "ba_z", "bg_x", "bg_y", "bg_z", "K_xo", "dpsi", "dtheta", "K_zb",
)
