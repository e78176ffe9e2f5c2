"""The four aiding models of navjax.measurements: each H against its own nonlinear model.

Every model returns ``z = h(x_ins) - y ~ H dx``.  The test writes the *true* state as a function of
the INS state and the error state exactly as the filter's feedback (``navjax.filter._feedback``)
applies a correction::

    lla_true = lla - ned_to_dlla(dr, lla),   v_true = v - dv,
    q_true = quat_from_rotvec(phi) * q_ins,  sensor errors: truth = estimate + dx,

generates the ideal, noise-free measurement ``y`` of that truth, and forms the innovation the model
would produce, ``g(dx) = z(x_ins, y(x_true(dx)))`` (the INS state and the current estimates held
fixed).  Then, for random states (latitude within +-70 deg, speeds 0-20 m/s, any attitude, lever
arms up to 2 m, nonzero fix age, nonzero odometer/barometer estimates):

1. ``jax.jacfwd(g)(0) == H`` in all 19 columns, to 1e-9 relative;
2. ``g(dx) - H dx`` is second order for a small random ``dx`` (0.1 m, 0.01 m/s, 1e-4 rad, 1e-4
   for biases and scale factors): below 1e-3 of ``|H dx|``, and doubling ``dx`` quadruples it;
3. ``g(0) == 0`` (the ideal measurement of the state itself gives a zero innovation);

and a deliberately wrong H (an attitude block with the wrong sign; the pre-fix H of the GNSS
position and of the odometer) fails the same comparisons.  R is checked to be symmetric positive
definite with the right diagonal, and every model to work under jit and vmap.

Physical variants, with the tolerance of what the model neglects by design: a GNSS fix converted
with the metric at the true position (as navjax.sim does) or exactly through ECEF gives H only to
O(|lever| / R_earth) ~ 1e-6 (the model evaluates the NED metric at the INS position); the
antenna velocity with the Earth rate resolved in the true body frame gives H only to
O(omega_ie |lever|) ~ 1e-4 m/s/rad (the model treats the body rate as known up to the gyro bias).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import earth
from navjax import filter as flt
from navjax import inputs
from navjax import measurements as meas
from navjax import states as S
from navjax.ins import Mech, NavState
from navjax.rotations import dcm_from_quat, quat_from_euler, quat_from_rotvec, quat_mul

LAT_MAX = np.radians(70.0)
SEEDS = list(range(1, 7))
STANDSTILL = 0  # seed 0: vehicle at rest (v = 0, w = 0, v_xo = 0), lever arm still nonzero
ALL_CASES = [STANDSTILL] + SEEDS

# the size of a "small" error state, per state
SCALE = np.concatenate([
    np.full(3, 0.1),  # dr [m]
    np.full(3, 0.01),  # dv [m/s]
    np.full(3, 1e-4),  # phi [rad]
    np.full(3, 1e-4),  # b_a [m/s^2]
    np.full(3, 1e-4),  # b_g [rad/s]
    np.full(4, 1e-4),  # K_xo, dpsi [rad], dtheta [rad], K_zb
    np.full(1, 0.1),  # b_h [m]
])
assert SCALE.shape == (S.N,)

JAC_RTOL = 1e-9
LIN_RTOL = 1e-3  # |g(dx) - H dx| < LIN_RTOL |H dx| at dx ~ SCALE
RATIO_BAND = (3.5, 4.5)  # residual(2 a) / residual(a) of a second-order remainder
RATIO_AMPS = (8.0, 4.0)  # large enough that the remainder is far above the rounding of z


# --- random INS states and the truth of the feedback ------------------------------------------------


def _unit(rng):
    u = rng.standard_normal(3)
    return u / np.linalg.norm(u)


def _case(seed):
    """An INS state, the current sensor-error estimates and the sensor settings (a dict pytree)."""
    rng = np.random.default_rng(1000 + seed)
    rest = seed == STANDSTILL
    lla = np.array([rng.uniform(-LAT_MAX, LAT_MAX), rng.uniform(-np.pi, np.pi), rng.uniform(-100.0, 3000.0)])
    rpy = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4), rng.uniform(-np.pi, np.pi)])
    q_nb = np.asarray(quat_from_euler(jnp.asarray(rpy)))
    C_nb = np.asarray(dcm_from_quat(jnp.asarray(q_nb)))
    odo = np.array([rng.uniform(-0.05, 0.05), np.radians(rng.uniform(-3, 3)), np.radians(rng.uniform(-3, 3))])
    v_xo = 0.0 if rest else rng.uniform(0.0, 20.0)
    # a vehicle that obeys the seed's odometer model and the NHC: v_b = (1 + K_xo) v_xo [1, dpsi, -dtheta]
    v_odo_b = (1.0 + odo[0]) * v_xo * np.array([1.0, odo[1], -odo[2]])
    c = dict(
        lla=lla,
        q_nb=q_nb,
        v_n=0.0 * _unit(rng) if rest else rng.uniform(0.0, 20.0) * _unit(rng),  # a general velocity
        v_odo_n=C_nb @ v_odo_b,  # the velocity of the odometer cases
        v_xo=np.float64(v_xo),
        w_nb_b=np.zeros(3) if rest else rng.uniform(-1.0, 1.0, 3),
        lever_b=rng.uniform(0.5, 2.0) * _unit(rng),
        age=np.float64(rng.uniform(0.005, 0.5)),
        b_a=0.05 * rng.standard_normal(3),
        b_g=1e-3 * rng.standard_normal(3),
        odo=odo,
        k_zb=np.float64(rng.uniform(-0.05, 0.05)),
        b_h=np.float64(rng.uniform(-2.0, 2.0)),
        h0=np.float64(lla[2] - rng.uniform(-300.0, 300.0)),
        sigma_pos=rng.uniform(0.5, 5.0, 3),
        sigma_vel=rng.uniform(0.02, 0.5, 3),
        sigma_speed=np.float64(rng.uniform(0.05, 0.3)),
        sigma_nhc=np.float64(rng.uniform(0.5, 1.0)),  # deliberately unlike sigma_speed
        sigma_h=np.float64(rng.uniform(0.2, 3.0)),
    )
    return jax.tree_util.tree_map(jnp.asarray, c)


def _direction(seed):
    """A random error-state direction of size SCALE."""
    return jnp.asarray(SCALE * np.random.default_rng(2000 + seed).standard_normal(S.N))


def _truth(c, v_key, dx):
    """The true state of INS state ``c`` with error state ``dx`` (the feedback's definition)."""
    lla = c["lla"] - earth.ned_to_dlla(dx[S.POS], c["lla"])
    v_n = c[v_key] - dx[S.VEL]
    q = quat_mul(quat_from_rotvec(dx[S.ATT]), c["q_nb"])
    q = q / jnp.linalg.norm(q)
    return dict(
        lla=lla, v_n=v_n, q_nb=q, C_nb=dcm_from_quat(q),
        b_a=c["b_a"] + dx[S.BA], b_g=c["b_g"] + dx[S.BG], odo=c["odo"] + dx[S.ODO], k_zb=c["k_zb"] + dx[S.K_ZB],
        b_h=c["b_h"] + dx[S.B_H],
    )


# --- the innovation of each model as a function of dx: g(dx) -> (z, (H, R)) --------------------------


def _g_gnss_pos(dx, c, metric="ins"):
    """GNSS position.  The fix is the true antenna ``dt = age`` seconds earlier, on the straight
    line of the true IMU velocity (the model's own kinematics): NED offset from the true IMU
    ``a = C_true l_b - v_true dt``.  ``metric`` says how that offset becomes geodetic:
    ``ins``  with the metric at the INS position, a fixed reference point (exactly the model's);
    ``true`` with the metric at the true position (as navjax.sim does);
    ``ecef`` exactly, through ECEF (earth.ned_to_lla)."""
    t = _truth(c, "v_n", dx)
    a = t["C_nb"] @ c["lever_b"] - t["v_n"] * c["age"]
    if metric == "ins":
        lla_gnss = t["lla"] + earth.ned_to_dlla(a, c["lla"])
    elif metric == "true":
        lla_gnss = t["lla"] + earth.ned_to_dlla(a, t["lla"])
    else:
        lla_gnss = earth.ned_to_lla(a, t["lla"])
    z, H, R = meas.gnss_position(c["lla"], c["v_n"], c["q_nb"], lla_gnss, c["age"], c["lever_b"], c["sigma_pos"])
    return z, (H, R)


def _g_gnss_vel(dx, c, earth_rate=False):
    """GNSS antenna velocity ``v_true + C_true (w_true x l_b)``.  The filter's body rate is the
    gyro rate less the bias estimate (less the Earth rate resolved with the INS attitude), so the
    true rate is ``w - db_g`` (``earth_rate``: also with the Earth rate of the true attitude and
    latitude, which the model neglects)."""
    t = _truth(c, "v_n", dx)
    w_ins = c["w_nb_b"]
    if earth_rate:
        C_ins = dcm_from_quat(c["q_nb"])
        w_ib = w_ins + c["b_g"] + C_ins.T @ earth.omega_ie_n(c["lla"][0])  # what the gyro measured
        w_true = w_ib - t["b_g"] - t["C_nb"].T @ earth.omega_ie_n(t["lla"][0])
    else:
        w_true = w_ins - dx[S.BG]
    v_gnss = t["v_n"] + t["C_nb"] @ jnp.cross(w_true, c["lever_b"])
    z, H, R = meas.gnss_velocity(c["v_n"], c["q_nb"], w_ins, v_gnss, c["lever_b"], c["sigma_vel"])
    return z, (H, R)


def _g_odometer(dx, c):
    """Odometer + NHC, the seed's model (eq. 2, 5) inverted for the truth: the true body velocity
    ``v_b = C_true^T v_true`` makes the odometer read ``v_xo = v_b,x / (1 + K_xo_true)`` (along its
    axis, yawed by dpsi and pitched by dtheta), and leaves across that axis the sideways and
    vertical speeds ``n = [v_b,y - v_b,x dpsi, v_b,z + v_b,x dtheta]`` (true dpsi, dtheta), which
    the two NHC rows measure (their reading is 0, exact for a vehicle that obeys the constraint, as
    this INS state does at dx = 0)."""
    t = _truth(c, "v_odo_n", dx)
    v_b = t["C_nb"].T @ t["v_n"]
    k_xo, dpsi, dtheta = t["odo"][0], t["odo"][1], t["odo"][2]
    v_xo = v_b[0] / (1.0 + k_xo)
    nhc = jnp.stack([0.0 * v_b[0], v_b[1] - v_b[0] * dpsi, v_b[2] + v_b[0] * dtheta])
    z, H, R = meas.odometer(c["v_odo_n"], c["q_nb"], v_xo, c["odo"], c["sigma_speed"], c["sigma_nhc"])
    return z - nhc, (H, R)


def _g_barometer(dx, c):
    """Barometer, seed eq. 9 inverted for the truth: ``h_true = h0 + b_h + (1 + K_zb_true) dh_b``,
    so the ideal relative height is ``dh_b = (h_true - h0 - b_h_true) / (1 + K_zb_true)``."""
    t = _truth(c, "v_n", dx)
    dh_b = (t["lla"][2] - c["h0"] - t["b_h"]) / (1.0 + t["k_zb"])
    z, H, R = meas.barometer(c["lla"][2], c["h0"], dh_b, c["k_zb"], c["sigma_h"], c["b_h"])
    return z, (H, R)


MODELS = {
    "gnss_pos": _g_gnss_pos,
    "gnss_vel": _g_gnss_vel,
    "odometer": _g_odometer,
    "barometer": _g_barometer,
}


@functools.lru_cache(maxsize=None)
def _compiled(name, **variant):
    g = functools.partial(MODELS[name], **variant)
    return jax.jit(g), jax.jit(jax.jacfwd(g, has_aux=True))


def _at_zero(name, c, **variant):
    """(g(0), jacfwd(g)(0), H, R)."""
    g, jac = _compiled(name, **variant)
    dx0 = jnp.zeros(S.N)
    z0, _ = g(dx0, c)
    J, (H, R) = jac(dx0, c)
    return np.asarray(z0), np.asarray(J), np.asarray(H), np.asarray(R)


def _assert_jacobian(J, H, atol=None):
    """``J == H`` to JAC_RTOL relative (entries near zero: relative to the largest entry)."""
    atol = JAC_RTOL * np.max(np.abs(H)) if atol is None else atol
    np.testing.assert_allclose(J, H, rtol=JAC_RTOL, atol=atol)


def _linearization(name, c, H, u, **variant):
    """Relative remainder |g(u) - H u| / |H u| at dx = u, and the ratio of the remainders at
    RATIO_AMPS (about 4 for a second-order remainder, 2 for a wrong first-order term)."""
    g, _ = _compiled(name, **variant)
    H = jnp.asarray(H)

    def remainder(dx):
        return float(jnp.linalg.norm(g(dx, c)[0] - H @ dx)), float(jnp.linalg.norm(H @ dx))

    r1, lin = remainder(u)
    ra, _ = remainder(RATIO_AMPS[0] * u)
    rb, _ = remainder(RATIO_AMPS[1] * u)
    return r1 / lin, ra / rb


def _linear_ok(rel, ratio):
    return rel < LIN_RTOL and RATIO_BAND[0] < ratio < RATIO_BAND[1]


# the strict variants: the test's truth uses exactly the model's approximations
STRICT = [("gnss_pos", {}), ("gnss_vel", {}), ("odometer", {}), ("barometer", {})]
STRICT_IDS = [name for name, _ in STRICT]


# --- the truth function is the filter's feedback ---------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_truth_is_the_filter_feedback(seed):
    """``_truth`` applies dx exactly as ``navjax.filter._feedback`` corrects the state."""
    c = _case(seed)
    dx = 50.0 * _direction(seed)
    mech = Mech(NavState(c["lla"], c["v_n"], c["q_nb"]), jnp.zeros(3), jnp.zeros(3))
    carry = inputs.Carry(mech, c["b_a"], c["b_g"], c["odo"], c["k_zb"], jnp.eye(S.N), jnp.zeros(()), jnp.zeros(()),
                      c["b_h"])
    m, b_a, b_g, odo, k_zb, b_h, extra = flt._feedback(mech, carry, dx, S.BASE, carry.e_gnss)
    assert extra == {}  # the 20-state layout has no optional estimates
    t = _truth(c, "v_n", dx)
    for got, want in ((m.nav.lla, t["lla"]), (m.nav.v_n, t["v_n"]), (m.nav.q_nb, t["q_nb"]), (b_a, t["b_a"]),
                      (b_g, t["b_g"]), (odo, t["odo"]), (k_zb, t["k_zb"]), (b_h, t["b_h"])):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-15, atol=1e-15)
    # and the attitude error is the phi-angle of states.py: C_ins = (I - [phi x]) C_true to first order
    C_ins = dcm_from_quat(c["q_nb"])
    E = C_ins @ t["C_nb"].T - jnp.eye(3)  # = -[phi x] + O(phi^2)
    phi = dx[S.ATT]
    np.testing.assert_allclose(np.asarray([E[2, 1], E[0, 2], E[1, 0]]), -np.asarray(phi), atol=float(phi @ phi))


def test_the_barometer_column_is_the_last_reading_carried_by_the_ins():
    """navjax.filter's K_zb linearization point: before any reading, the reading itself; then the
    last reading moved by the INS's mechanized height change over 1 + K_zb (an epoch without a
    reading carries it on, the feedback is not a motion and is left out)."""
    c = _case(1)
    lla = jnp.asarray(c["lla"])
    mech = Mech(NavState(lla, c["v_n"], c["q_nb"]), jnp.zeros(3), jnp.zeros(3))
    carry = inputs.Carry(mech, c["b_a"], c["b_g"], c["odo"], c["k_zb"], jnp.eye(S.N), jnp.zeros(()), jnp.zeros(()),
                         c["b_h"])
    s = 1.0 + c["k_zb"]
    h = float(lla[2])
    assert float(flt.baro_linearization(carry, h + 2.0, 7.5)) == 7.5  # no reading yet
    carry = carry._replace(dh_carried=jnp.array([3.0, 1.0]))
    np.testing.assert_allclose(float(flt.baro_linearization(carry, h + 2.0, 7.5)), 3.0 + 2.0 / s, rtol=1e-15)

    class Blk:  # the two fields the carry reads
        def __init__(self, idx, dh):
            self.baro_idx, self.baro_dh = jnp.asarray(idx), jnp.asarray(dh)

    got = flt._carry_baro_reading(carry, Blk(4, 7.5), h + 2.0, h + 2.5)  # a reading 0.5 m below the end
    np.testing.assert_allclose(np.asarray(got), [7.5 + 0.5 / s, 1.0], rtol=1e-15)
    got = flt._carry_baro_reading(carry, Blk(-1, 0.0), h + 2.0, h - 1.0)  # no reading: 1 m down since the start
    np.testing.assert_allclose(np.asarray(got), [3.0 - 1.0 / s, 1.0], rtol=1e-15)


# --- 1. H == jacfwd of the nonlinear innovation ----------------------------------------------------


@pytest.mark.parametrize("seed", ALL_CASES)
@pytest.mark.parametrize("name,variant", STRICT, ids=STRICT_IDS)
def test_H_matches_jacfwd(name, variant, seed):
    z0, J, H, _ = _at_zero(name, _case(seed), **variant)
    assert H.shape == (z0.shape[0], S.N)
    _assert_jacobian(J, H)
    np.testing.assert_allclose(z0, 0.0, atol=1e-8)  # the truth's own measurement: zero innovation


@pytest.mark.parametrize("seed", SEEDS)
def test_gnss_position_physical_metric(seed):
    """A fix converted with the metric at the true position, or exactly through ECEF: H holds to the
    metric terms the model neglects, O(|a| / R) with a = C l - v dt (about 1e-6); g(0) is then
    zero only to the curvature term O(|a|^2 / R) of the exact conversion."""
    c = _case(seed)
    a = float(np.linalg.norm(np.asarray(dcm_from_quat(c["q_nb"]) @ c["lever_b"] - c["v_n"] * c["age"])))
    bound = 4.0 * a / earth.A * (1.0 + abs(np.tan(float(c["lla"][0]))))
    for metric in ("true", "ecef"):
        z0, J, H, _ = _at_zero("gnss_pos", c, metric=metric)
        np.testing.assert_allclose(z0, 0.0, atol=2.0 * a**2 / earth.A + 1e-8)  # the ellipsoid's curvature
        _assert_jacobian(J, H, atol=bound)
        rel, _ = _linearization("gnss_pos", c, H, _direction(seed), metric=metric)
        assert rel < LIN_RTOL


@pytest.mark.parametrize("seed", SEEDS)
def test_gnss_velocity_with_earth_rate(seed):
    """With the Earth rate resolved in the true body frame, H holds to O(omega_ie |l|)."""
    c = _case(seed)
    z0, J, H, _ = _at_zero("gnss_vel", c, earth_rate=True)
    np.testing.assert_allclose(z0, 0.0, atol=1e-12)
    _assert_jacobian(J, H, atol=2.0 * earth.OMEGA_IE * float(np.linalg.norm(np.asarray(c["lever_b"]))))
    rel, _ = _linearization("gnss_vel", c, H, _direction(seed), earth_rate=True)
    assert rel < LIN_RTOL


# --- 2. H against a finite perturbation ----------------------------------------------------------


@pytest.mark.parametrize("seed", ALL_CASES)
@pytest.mark.parametrize("name,variant", STRICT, ids=STRICT_IDS)
def test_H_matches_finite_perturbation(name, variant, seed):
    c = _case(seed)
    _, _, H, _ = _at_zero(name, c, **variant)
    rel, ratio = _linearization(name, c, H, _direction(seed), **variant)
    assert rel < LIN_RTOL, f"remainder {rel:.2e} of |H dx|"
    assert RATIO_BAND[0] < ratio < RATIO_BAND[1], f"remainder ratio {ratio:.3f} on doubling dx (want ~4)"


# --- a wrong H fails both comparisons ------------------------------------------------------------


def _flip_att(H):
    H = H.copy()
    H[:, S.ATT] *= -1.0
    return H


def _flip_kzb(H):
    H = H.copy()
    H[:, S.K_ZB] *= -1.0
    return H


def _old_gnss_pos(H):
    """The GNSS-position H before the fix: no velocity block (the fix-age term -v dt ignored)."""
    H = H.copy()
    H[:, S.VEL] = 0.0
    return H


def _old_odometer(H, c):
    """The odometer H before the fix: v_xo diag(1, 1, -1), the Jacobian at zero estimates."""
    H = H.copy()
    H[:, S.ODO] = float(c["v_xo"]) * np.diag([1.0, 1.0, -1.0])
    return H


WRONG = [
    ("gnss_pos", "attitude sign", lambda H, c: _flip_att(H)),
    ("gnss_pos", "no fix-age velocity block", lambda H, c: _old_gnss_pos(H)),
    ("gnss_vel", "attitude sign", lambda H, c: _flip_att(H)),
    ("odometer", "attitude sign", lambda H, c: _flip_att(H)),
    ("odometer", "H_odo at zero estimates", _old_odometer),
    ("barometer", "K_zb sign", lambda H, c: _flip_kzb(H)),
]


@pytest.mark.parametrize("seed", SEEDS[:3])
@pytest.mark.parametrize("name,what,corrupt", WRONG, ids=[f"{n}-{w}" for n, w, _ in WRONG])
def test_wrong_H_is_detected(name, what, corrupt, seed):
    c = _case(seed)
    _, J, H, _ = _at_zero(name, c)
    bad = corrupt(H, c)
    assert np.max(np.abs(bad - H)) > 0.0
    with pytest.raises(AssertionError):
        _assert_jacobian(J, bad)
    rel, ratio = _linearization(name, c, bad, _direction(seed))
    assert not _linear_ok(rel, ratio), f"{what}: remainder {rel:.2e}, ratio {ratio:.3f}"
    assert ratio < RATIO_BAND[0]  # a first-order error: the remainder only doubles with dx


# --- structure of H and R ------------------------------------------------------------------------


def test_gnss_position_without_lever_arm_is_identity_on_position():
    c = _case(1)
    lla_gnss = c["lla"] + jnp.array([1e-6, -2e-6, 3.0])
    _, H, _ = meas.gnss_position(c["lla"], c["v_n"], c["q_nb"], lla_gnss, 0.0, jnp.zeros(3), c["sigma_pos"])
    want = np.zeros((3, S.N))
    want[:, S.POS] = np.eye(3)
    np.testing.assert_array_equal(np.asarray(H), want)
    # with a fix age the only other block is the velocity's, -age I
    _, H, _ = meas.gnss_position(c["lla"], c["v_n"], c["q_nb"], lla_gnss, c["age"], jnp.zeros(3), c["sigma_pos"])
    want[:, S.VEL] = -float(c["age"]) * np.eye(3)
    np.testing.assert_allclose(np.asarray(H), want, rtol=1e-15, atol=0.0)


def test_gnss_velocity_without_lever_arm_is_identity_on_velocity():
    c = _case(2)
    _, H, _ = meas.gnss_velocity(c["v_n"], c["q_nb"], c["w_nb_b"], c["v_n"], jnp.zeros(3), c["sigma_vel"])
    want = np.zeros((3, S.N))
    want[:, S.VEL] = np.eye(3)
    np.testing.assert_array_equal(np.asarray(H), want)


def _assert_spd(R, diag):
    R = np.asarray(R)
    assert R.shape == (len(diag), len(diag))
    np.testing.assert_array_equal(R, R.T)
    assert np.all(np.linalg.eigvalsh(R) > 0.0)
    np.linalg.cholesky(R)
    np.testing.assert_allclose(np.diag(R), diag, rtol=1e-15)
    np.testing.assert_array_equal(R - np.diag(np.diag(R)), 0.0)


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_R_is_spd_with_the_right_diagonal(seed):
    c = _case(seed)
    f = lambda x: np.asarray(x) ** 2  # noqa: E731
    _assert_spd(_at_zero("gnss_pos", c)[3], f(c["sigma_pos"]))
    _assert_spd(_at_zero("gnss_vel", c)[3], f(c["sigma_vel"]))
    # the speed row has the reading's noise times 1 + K_xo (the row is the reading times
    # -(1 + K_xo)), the two NHC rows the NHC noise; the barometer's the same with 1 + K_zb
    s_o, s_b = 1.0 + c["odo"][0], 1.0 + c["k_zb"]
    _assert_spd(_at_zero("odometer", c)[3], f([s_o * c["sigma_speed"], c["sigma_nhc"], c["sigma_nhc"]]))
    _assert_spd(_at_zero("barometer", c)[3], f([s_b * c["sigma_h"]]))
    _, _, R = meas.odometer(c["v_odo_n"], c["q_nb"], c["v_xo"], c["odo"], 0.1, 0.7)
    np.testing.assert_allclose(np.diag(np.asarray(R)), [0.01 * s_o**2, 0.49, 0.49], rtol=1e-15)


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_the_scale_factor_columns_do_not_hold_the_reading_noise(seed):
    """The odometer's and the barometer's scale-factor columns are the Jacobian at a point that
    does not hold the reading's noise (the odometer's: the speed the INS predicts; the
    barometer's: the linearization point the filter passes, the last reading carried by the INS):
    a noisy reading moves z by its noise and leaves H as it is for the ideal one.  (A column at
    the noisy reading shares its noise with z, and the filter then estimated K_zb biased by about
    -sigma^2 / var(dh): -0.03 on a 10-m hill, docs/smoother.md "Session 17".)"""
    c = _case(seed)
    dh = (c["lla"][2] - c["h0"] - c["b_h"]) / (1.0 + c["k_zb"])  # the ideal reading of the INS state
    z0, H0, R0 = meas.barometer(c["lla"][2], c["h0"], dh, c["k_zb"], c["sigma_h"], c["b_h"])
    z1, H1, R1 = meas.barometer(c["lla"][2], c["h0"], dh + 0.7, c["k_zb"], c["sigma_h"], c["b_h"], dh_lin=dh)
    np.testing.assert_array_equal(np.asarray(H1), np.asarray(H0))
    np.testing.assert_array_equal(np.asarray(R1), np.asarray(R0))
    np.testing.assert_allclose(float(z1[0] - z0[0]), -(1.0 + c["k_zb"]) * 0.7, rtol=1e-12)
    args = (c["v_odo_n"], c["q_nb"])
    z0, H0, R0 = meas.odometer(*args, c["v_xo"], c["odo"], c["sigma_speed"], c["sigma_nhc"])
    z1, H1, R1 = meas.odometer(*args, c["v_xo"] + 0.3, c["odo"], c["sigma_speed"], c["sigma_nhc"])
    np.testing.assert_allclose(np.asarray(H1), np.asarray(H0), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(np.asarray(R1), np.asarray(R0))
    assert abs(float(z1[0] - z0[0])) == pytest.approx((1.0 + float(c["odo"][0])) * 0.3, rel=1e-12)


# --- jit and vmap ------------------------------------------------------------------------------


def _model_args(c):
    """The arguments of each measurement function for case ``c`` (a fix 3 m off, etc.)."""
    lla_gnss = c["lla"] + earth.ned_to_dlla(jnp.array([1.0, -2.0, 0.5]), c["lla"])
    return {
        meas.gnss_position: (c["lla"], c["v_n"], c["q_nb"], lla_gnss, c["age"], c["lever_b"], c["sigma_pos"]),
        meas.gnss_velocity: (c["v_n"], c["q_nb"], c["w_nb_b"], c["v_n"] + 0.1, c["lever_b"], c["sigma_vel"]),
        meas.odometer: (c["v_odo_n"], c["q_nb"], c["v_xo"] + 0.05, c["odo"], c["sigma_speed"], c["sigma_nhc"]),
        meas.barometer: (c["lla"][2], c["h0"], c["lla"][2] - c["h0"] + 0.3, c["k_zb"], c["sigma_h"]),
    }


@pytest.mark.parametrize("fn", [meas.gnss_position, meas.gnss_velocity, meas.odometer, meas.barometer],
                         ids=lambda f: f.__name__)
def test_jit_and_vmap(fn):
    cases = [_case(s) for s in ALL_CASES]
    args = [_model_args(c)[fn] for c in cases]
    eager = [fn(*a) for a in args]
    jitted = jax.jit(fn)
    for a, e in zip(args, eager):
        for got, want in zip(jitted(*a), e):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=1e-13)
    batched = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *args)
    out = jax.jit(jax.vmap(fn))(*batched)
    for k, e in enumerate(eager):
        for got, want in zip(out, e):
            np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want), rtol=1e-13, atol=1e-13)
    assert out[0].shape[0] == len(cases) and out[1].shape[1:] == (out[0].shape[1], S.N)
