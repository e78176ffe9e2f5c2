"""The 19-state error model: F and G of seed eq. 10, and their discretization to Phi and Qd.

Error states (:mod:`navjax.states`): NED position error [m], velocity error, phi-angle attitude
error with ``C_nb_ins = (I - [phi x]) C_nb_true``, accelerometer and gyro biases (random constant
plus random walk), odometer K_xo, dpsi, dtheta and barometer K_zb (random constants with an
optional random walk).  The INS blocks are the psi/phi-angle perturbation model of Shin (2005)
eq. 2.43-2.57 in the form used by KF-GINS (NED metres for the position error):

    d(dr)/dt   = F_rr dr + dv
    d(dv)/dt   = F_vr dr + F_vv dv + [f^n x] phi + C_nb b_a
    d(phi)/dt  = F_phir dr + F_phiv dv - [omega_in^n x] phi - C_nb b_g
    d(b)/dt    = w_b   (random walk),   d(x_odo)/dt = w_odo,   d(K_zb, b_h)/dt = w_baro

Discretization (Phi, Qd) over an interval T with F held at its interval mean: on a sub-interval
t = T / 2^s the third-order series
    Phi = I + F t + (F t)^2 / 2 + (F t)^3 / 6
    Qd  = Q t + (F Q + Q F^T) t^2/2 + (F^2 Q + 2 F Q F^T + Q F^2T) t^3/6
then s doublings (scaling and squaring); tested against expm and Van Loan.

Optional states (:class:`navjax.states.Layout`):

- IMU scale-factor errors s_a, s_g (random constants): with the compensated specific force f_b
  and rate w_b, ``d(dv)/dt += C_nb diag(f_b) s_a`` and ``d(phi)/dt += -C_nb diag(w_b) s_g``
  (the bias blocks with f_b, w_b as the regressors; KF-GINS's 21-state model);
- Gauss-Markov GNSS position error e (per axis): ``de/dt = -e / tau + w``, PSD ``2 sigma^2 / tau``.
  It couples to nothing in F, so its block is discretized exactly on its own:
  ``Phi = exp(-T / tau)``, ``Qd = sigma^2 (1 - exp(-2 T / tau))``.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import earth
from navjax import states as S
from navjax.rotations import skew


class Linearization(NamedTuple):
    """What F depends on, averaged over the propagation interval."""

    lla: jnp.ndarray  # (3,)
    v_n: jnp.ndarray  # (3,)
    C_nb: jnp.ndarray  # (3, 3)
    f_n: jnp.ndarray  # (3,) specific force in n [m/s^2]
    C_fb: jnp.ndarray = None  # (3, 3) mean of C_nb diag(f_b) (IMU scale-factor layout only)
    C_wb: jnp.ndarray = None  # (3, 3) mean of C_nb diag(w_ib_b) (IMU scale-factor layout only)


# Local names follow KF-GINS: R_M is the meridian radius, R_N the prime-vertical radius
# (earth.radii returns them in that order).


def _F_rr(lla, v, R_M, R_N):
    lat, h = lla[0], lla[2]
    rmh, rnh = R_M + h, R_N + h
    t = jnp.tan(lat)
    return jnp.array(
        [
            [-v[2] / rmh, 0.0, v[0] / rmh],
            [v[1] * t / rnh, -(v[2] + v[0] * t) / rnh, v[1] / rnh],
            [0.0, 0.0, 0.0],
        ]
    )


def _F_vr(lla, v, R_M, R_N):
    lat, h = lla[0], lla[2]
    rmh, rnh = R_M + h, R_N + h
    s, c, t = jnp.sin(lat), jnp.cos(lat), jnp.tan(lat)
    w = earth.OMEGA_IE
    # normal-gravity gradient of the model itself (KF-GINS uses -2g/(R+h) and drops d/dlat)
    dg_dlat, dg_dh = jax.grad(earth.gravity, argnums=(0, 1))(lat, h)
    return jnp.array(
        [
            [
                -2 * v[1] * w * c / rmh - v[1] ** 2 / (rmh * rnh * c**2),
                0.0,
                v[0] * v[2] / rmh**2 - v[1] ** 2 * t / rnh**2,
            ],
            [
                2 * w * (v[0] * c - v[2] * s) / rmh + v[0] * v[1] / (rmh * rnh * c**2),
                0.0,
                (v[1] * v[2] + v[0] * v[1] * t) / rnh**2,
            ],
            [
                2 * w * v[1] * s / rmh + dg_dlat / rmh,
                0.0,
                -(v[1] ** 2) / rnh**2 - v[0] ** 2 / rmh**2 - dg_dh,
            ],
        ]
    )


def _F_vv(lla, v, R_M, R_N):
    lat, h = lla[0], lla[2]
    rmh, rnh = R_M + h, R_N + h
    s, c, t = jnp.sin(lat), jnp.cos(lat), jnp.tan(lat)
    w = earth.OMEGA_IE
    return jnp.array(
        [
            [v[2] / rmh, -2 * (w * s + v[1] * t / rnh), v[0] / rmh],
            [2 * w * s + v[1] * t / rnh, (v[2] + v[0] * t) / rnh, 2 * w * c + v[1] / rnh],
            [-2 * v[0] / rmh, -2 * (w * c + v[1] / rnh), 0.0],
        ]
    )


def _F_phir(lla, v, R_M, R_N):
    lat, h = lla[0], lla[2]
    rmh, rnh = R_M + h, R_N + h
    s, c, t = jnp.sin(lat), jnp.cos(lat), jnp.tan(lat)
    w = earth.OMEGA_IE
    return jnp.array(
        [
            [-w * s / rmh, 0.0, v[1] / rnh**2],
            [0.0, 0.0, -v[0] / rmh**2],
            [-w * c / rmh - v[1] / (rmh * rnh * c**2), 0.0, -v[1] * t / rnh**2],
        ]
    )


def _F_phiv(lla, R_M, R_N):
    lat, h = lla[0], lla[2]
    rmh, rnh = R_M + h, R_N + h
    return jnp.array(
        [[0.0, 1.0 / rnh, 0.0], [-1.0 / rmh, 0.0, 0.0], [0.0, -jnp.tan(lat) / rnh, 0.0]]
    )


def system_matrix(lin: Linearization):
    """Continuous-time F (20 x 20) of the module docstring."""
    R_M, R_N = earth.radii(lin.lla[0])
    v = lin.v_n
    w_in = earth.omega_ie_n(lin.lla[0]) + earth.omega_en_n(lin.lla, v)
    F = jnp.zeros((S.N, S.N))
    F = F.at[S.POS, S.POS].set(_F_rr(lin.lla, v, R_M, R_N))
    F = F.at[S.POS, S.VEL].set(jnp.eye(3))
    F = F.at[S.VEL, S.POS].set(_F_vr(lin.lla, v, R_M, R_N))
    F = F.at[S.VEL, S.VEL].set(_F_vv(lin.lla, v, R_M, R_N))
    F = F.at[S.VEL, S.ATT].set(skew(lin.f_n))
    F = F.at[S.VEL, S.BA].set(lin.C_nb)
    F = F.at[S.ATT, S.POS].set(_F_phir(lin.lla, v, R_M, R_N))
    F = F.at[S.ATT, S.VEL].set(_F_phiv(lin.lla, R_M, R_N))
    F = F.at[S.ATT, S.ATT].set(-skew(w_in))
    F = F.at[S.ATT, S.BG].set(-lin.C_nb)
    return F


def system_matrix_core(lin: Linearization, layout=S.BASE):
    """F of the layout's core states (``layout.n_core``): the 20 states of :func:`system_matrix`
    plus, with ``layout.imu_scale``, the scale-factor columns of the module docstring."""
    F = system_matrix(lin)
    if not layout.imu_scale:
        return F
    F = jnp.pad(F, ((0, 6), (0, 6)))
    F = F.at[S.VEL, layout.SA].set(lin.C_fb)
    return F.at[S.ATT, layout.SG].set(-lin.C_wb)


def gauss_markov(sigma, tau, T):
    """Exact Phi and Qd of a first-order Gauss-Markov state over T (module docstring)."""
    phi = jnp.exp(-T / tau)
    return phi, sigma**2 * (1.0 - phi**2)


class ProcessNoise(NamedTuple):
    """Continuous white-noise PSDs of the error states (SI, per axis)."""

    vrw: jnp.ndarray  # accelerometer white noise density [m/s/sqrt(s)]
    arw: jnp.ndarray  # gyro white noise density [rad/sqrt(s)]
    ba_rw: jnp.ndarray  # accel bias random walk [m/s^2/sqrt(s)]
    bg_rw: jnp.ndarray  # gyro bias random walk [rad/s/sqrt(s)]
    kxo_rw: jnp.ndarray  # odometer scale random walk [1/sqrt(s)]
    mis_rw: jnp.ndarray  # odometer misalignment random walk [rad/sqrt(s)]
    kzb_rw: jnp.ndarray  # barometer scale random walk [1/sqrt(s)]
    bh_rw: jnp.ndarray = 0.0  # barometer height-offset random walk (weather drift) [m/sqrt(s)]


def noise_psd(q: ProcessNoise):
    """Q = G Qc G^T as a diagonal (20,).  The white IMU noise is isotropic, so C_nb drops out."""
    return (jnp.zeros(S.N)
            .at[S.VEL].set(q.vrw**2).at[S.ATT].set(q.arw**2)
            .at[S.BA].set(q.ba_rw**2).at[S.BG].set(q.bg_rw**2)
            .at[S.K_XO].set(q.kxo_rw**2).at[S.DPSI].set(q.mis_rw**2).at[S.DTHETA].set(q.mis_rw**2)
            .at[S.K_ZB].set(q.kzb_rw**2).at[S.B_H].set(jnp.asarray(q.bh_rw) ** 2))


def _series(F, q_diag, T):
    """Third-order Taylor series of Phi and Qd over a short interval T; Q = diag(q_diag), so
    F Q is F's columns scaled (exactly the product)."""
    I = jnp.eye(F.shape[0])
    Q = jnp.diag(q_diag)
    FT = F * T
    FT2 = FT @ FT
    Phi = I + FT + FT2 / 2 + FT2 @ FT / 6
    FQ = F * q_diag[None, :]
    F2Q = F @ FQ
    Qd = Q * T + (FQ + FQ.T) * (T**2 / 2) + (F2Q + F2Q.T + 2.0 * FQ @ F.T) * (T**3 / 6)
    return Phi, Qd


def _series_driven(A, B, qa, qb, t):
    """:func:`_series` for ``F = [[A, B], [0, 0]]`` (the rows below A's are zero) and
    ``Q = diag(qa, qb)``, as the blocks ``Phi = [[Phi_a, Gamma], [0, I]]`` and
    ``Qd = [[X, Y], [Y^T, Z]]``: with ``M = I + A t / 2 + (A t)^2 / 6``,

        Phi_a = I + A t M,   Gamma = t M B,
        X = Qa t + (A Qa + Qa A^T) t^2/2 + (A^2 Qa + Qa A^2T + 2 A Qa A^T + 2 B Qb B^T) t^3/6,
        Y = (B t^2/2 + A B t^3/6) Qb,   Z = Qb t   (Z kept as its diagonal),

    the same terms as the whole matrix's series, without the products of its zero rows."""
    nd = A.shape[0]
    I = jnp.eye(nd)
    At = A * t
    At2 = At @ At
    M = I + At / 2 + At2 / 6
    Phi_a = I + At @ M
    Gamma = t * (M @ B)
    AQ = A * qa[None, :]
    A2Q = A @ AQ
    BQB = (B * qb[None, :]) @ B.T
    X = jnp.diag(qa * t) + (AQ + AQ.T) * (t**2 / 2) + (A2Q + A2Q.T + 2.0 * (AQ @ A.T + BQB)) * (t**3 / 6)
    Y = (B * (t**2 / 2) + (A @ B) * (t**3 / 6)) * qb[None, :]
    return Phi_a, Gamma, X, Y, qb * t


def _discretize_driven(F, q_diag, T, squarings: int, nd: int):
    """:func:`discretize` of a matrix whose rows after the first ``nd`` are zero (the sensor
    errors are random constants and walks: they drive the navigation errors and nothing drives
    them).  The series of :func:`_series_driven`, then the doublings in blocks:

        Phi_a <- Phi_a^2,   Gamma <- Phi_a Gamma + Gamma,   W = Phi_a Y + Gamma Z,
        X <- (Phi_a X + Gamma Y^T) Phi_a^T + W Gamma^T + X,   Y <- W + Y,   Z <- 2 Z,

    which is ``Phi Qd Phi^T + Qd`` and ``Phi^2`` of the whole matrices, block by block (a 2.5x
    smaller count of multiplications for 9 navigation and 6 bias states)."""
    n = F.shape[0]
    A, B = F[:nd, :nd], F[:nd, nd:]
    Phi_a, Gamma, X, Y, z = _series_driven(A, B, q_diag[:nd], q_diag[nd:], T / 2**squarings)
    for _ in range(squarings):
        W = Phi_a @ Y + Gamma * z[None, :]
        X = (Phi_a @ X + Gamma @ Y.T) @ Phi_a.T + W @ Gamma.T + X
        Y = W + Y
        z = 2.0 * z
        Gamma = Phi_a @ Gamma + Gamma
        Phi_a = Phi_a @ Phi_a
    Phi = jnp.eye(n, dtype=F.dtype).at[:nd, :nd].set(Phi_a).at[:nd, nd:].set(Gamma)
    Qd = jnp.block([[X, Y], [Y.T, jnp.diag(z)]])
    return Phi, Qd


def discretize(F, q_diag, T, squarings: int = 4, coupled=None, driven=None):
    """Phi = expm(F T) and Qd = int Phi Q Phi^T over T, with F constant over the interval.

    The series of the module docstring is taken over T / 2^squarings and doubled back up with
    Phi(2t) = Phi(t)^2, Qd(2t) = Phi(t) Qd(t) Phi(t)^T + Qd(t), so long intervals (1 s at
    50 Hz) keep the couplings that only appear at high order (gyro bias -> position ~ g T^3/6,
    attitude noise -> position ~ g^2 T^5/20).

    ``coupled`` (static indices, navjax.states.Layout.coupled): F's nonzero rows and columns
    are among these states, so only their block is discretized; every other state is a random
    walk, with Phi = I and Qd = q T, which is what the whole-matrix recursion gives for it
    (the 15 x 15 block of the 20 states costs 42 % of the multiplications).

    ``driven`` (static, with ``coupled``; navjax.states.Layout.driven): of the coupled states, only
    the first ``driven`` have nonzero rows of F (the navigation errors; the biases and scale
    factors after them are random constants and walks), so the block is discretized in the
    blocks of :func:`_discretize_driven`.  Both are exact rewritings of the whole-matrix
    recursion (the same terms, to rounding), valid while F's sparsity is what they say.
    """
    n = F.shape[0]
    if coupled is not None and len(coupled) < n:
        c = tuple(coupled)
        # a leading block is sliced; scattered states are gathered
        block = (slice(0, len(c)), slice(0, len(c))) if c == tuple(range(len(c))) else np.ix_(c, c)
        Phi_c, Qd_c = discretize(F[block], q_diag[np.asarray(c)], T, squarings, driven=driven)
        return jnp.eye(n, dtype=F.dtype).at[block].set(Phi_c), jnp.diag(q_diag * T).at[block].set(Qd_c)
    if driven is not None and driven < n:
        return _discretize_driven(F, q_diag, T, squarings, driven)
    Phi, Qd = _series(F, q_diag, T / 2**squarings)
    for _ in range(squarings):
        Qd = Phi @ Qd @ Phi.T + Qd
        Phi = Phi @ Phi
    return Phi, Qd
