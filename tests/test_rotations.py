"""Tests of :mod:`navjax.rotations`: quaternions, DCMs, ZYX Euler angles and rotation vectors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from navjax import rotations as R

TOL = 1e-12
EYE = np.eye(3)

# --- jitted entry points, compiled once for all hypothesis examples ----------------------------
quat_mul = jax.jit(R.quat_mul)
quat_conj = jax.jit(R.quat_conj)
quat_normalize = jax.jit(R.quat_normalize)
quat_rotate = jax.jit(R.quat_rotate)
quat_from_rotvec = jax.jit(R.quat_from_rotvec)
rotvec_from_quat = jax.jit(R.rotvec_from_quat)
dcm_from_quat = jax.jit(R.dcm_from_quat)
quat_from_dcm = jax.jit(R.quat_from_dcm)
dcm_from_euler = jax.jit(R.dcm_from_euler)
euler_from_dcm = jax.jit(R.euler_from_dcm)
quat_from_euler = jax.jit(R.quat_from_euler)
euler_from_quat = jax.jit(R.euler_from_quat)
dcm_from_rotvec = jax.jit(R.dcm_from_rotvec)
wrap_angle = jax.jit(R.wrap_angle)
skew = jax.jit(R.skew)


# --- strategies --------------------------------------------------------------------------------
unit = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)  # XLA flushes subnormals

# exact special rotations: identity, half turns about the axes and diagonals, quarter turns
_s = math.sqrt(0.5)
SPECIAL_QUATS = [
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 0.0, 0.0),
    (0.0, 0.0, 1.0, 0.0),
    (0.0, 0.0, 0.0, 1.0),
    (0.0, _s, _s, 0.0),
    (0.0, 0.5, 0.5, math.sqrt(0.5)),
    (_s, _s, 0.0, 0.0),
    (_s, 0.0, _s, 0.0),
    (_s, 0.0, -_s, 0.0),
    (_s, 0.0, 0.0, _s),
    (0.5, 0.5, 0.5, 0.5),
    (-0.5, 0.5, -0.5, 0.5),
]


@st.composite
def _random_quat(draw):
    q = np.array([draw(unit) for _ in range(4)])
    q[np.abs(q) < 1e-200] = 0.0  # keep clear of subnormals, which XLA flushes to zero
    n = np.linalg.norm(q)
    assume(n > 0.1)
    return q / n


quats = st.one_of(st.sampled_from([np.array(q) / np.linalg.norm(q) for q in SPECIAL_QUATS]),
                  _random_quat())
vectors = st.tuples(*[st.floats(-100.0, 100.0, allow_nan=False)] * 3).map(np.array)


@st.composite
def rotvecs(draw, max_angle=math.pi - 1e-6):
    """Rotation vectors with angle in [0, max_angle], with many tiny ones."""
    axis = np.array([draw(unit) for _ in range(3)])
    axis[np.abs(axis) < 1e-200] = 0.0
    n = np.linalg.norm(axis)
    assume(n > 0.1)
    angle = draw(
        st.one_of(
            st.floats(0.0, max_angle),
            st.floats(0.0, 1e-5),  # around the series switch at |phi| = 1e-6
            st.sampled_from([0.0, 1e-12, 1e-9, 1e-6 * (1 - 1e-9), 1e-6 * (1 + 1e-9)]),
        )
    )
    return axis / n * angle


# Euler angles away from gimbal lock, where they are unique
roll_yaw = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_ok = st.floats(-89.0 * math.pi / 180, 89.0 * math.pi / 180, allow_nan=False)
eulers = st.tuples(roll_yaw, pitch_ok, roll_yaw).map(np.array)


def _quat_close(q1, q2, tol=TOL):
    """Equal as rotations: q and -q are the same rotation."""
    q1, q2 = np.asarray(q1), np.asarray(q2)
    return min(np.max(np.abs(q1 - q2)), np.max(np.abs(q1 + q2))) < tol


def _assert_orthonormal(C, tol=TOL):
    C = np.asarray(C)
    assert C.shape == (3, 3)
    np.testing.assert_allclose(C.T @ C, EYE, rtol=0, atol=tol)
    np.testing.assert_allclose(C @ C.T, EYE, rtol=0, atol=tol)
    assert abs(np.linalg.det(C) - 1.0) < tol


def _angle_diff(a, b):
    return np.abs(np.remainder(np.asarray(a) - np.asarray(b) + math.pi, 2 * math.pi) - math.pi)


# hand-built elementary rotations (frame b -> frame a, active rotation of vectors)
def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rodrigues(phi):
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi)
    if theta == 0.0:
        return EYE.copy()
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]) / theta
    return EYE + math.sin(theta) * K + (1.0 - math.cos(theta)) * K @ K


# ================================================================================================
# Basic algebra
# ================================================================================================


@given(a=vectors, b=vectors)
def test_skew_is_cross_product(a, b):
    np.testing.assert_allclose(np.asarray(skew(jnp.array(a)) @ b), np.cross(a, b), rtol=0,
                               atol=1e-10)
    S = np.asarray(skew(jnp.array(a)))
    np.testing.assert_array_equal(S, -S.T)


@given(q=quats)
def test_dcm_from_quat_orthonormal(q):
    _assert_orthonormal(dcm_from_quat(jnp.array(q)))


@given(e=st.tuples(roll_yaw, st.floats(-math.pi / 2, math.pi / 2), roll_yaw).map(np.array))
def test_dcm_from_euler_orthonormal(e):
    _assert_orthonormal(dcm_from_euler(jnp.array(e)))


@given(phi=rotvecs(max_angle=2 * math.pi))
def test_dcm_from_rotvec_orthonormal_and_rodrigues(phi):
    C = np.asarray(dcm_from_rotvec(jnp.array(phi)))
    _assert_orthonormal(C)
    np.testing.assert_allclose(C, _rodrigues(phi), rtol=0, atol=TOL)


@given(p=quats, q=quats)
def test_quat_mul_is_dcm_product(p, q):
    pq = quat_mul(jnp.array(p), jnp.array(q))
    assert abs(float(jnp.linalg.norm(pq)) - 1.0) < TOL
    np.testing.assert_allclose(
        np.asarray(dcm_from_quat(pq)),
        np.asarray(dcm_from_quat(jnp.array(p))) @ np.asarray(dcm_from_quat(jnp.array(q))),
        rtol=0,
        atol=TOL,
    )


@given(p=quats, q=quats, r=quats)
def test_quat_mul_associative(p, q, r):
    p, q, r = jnp.array(p), jnp.array(q), jnp.array(r)
    np.testing.assert_allclose(
        np.asarray(quat_mul(quat_mul(p, q), r)), np.asarray(quat_mul(p, quat_mul(q, r))), atol=TOL
    )


def test_quat_mul_hamilton_units():
    i, j, k = jnp.eye(4)[1], jnp.eye(4)[2], jnp.eye(4)[3]
    np.testing.assert_array_equal(np.asarray(quat_mul(i, j)), np.asarray(k))  # ij = k
    np.testing.assert_array_equal(np.asarray(quat_mul(j, k)), np.asarray(i))
    np.testing.assert_array_equal(np.asarray(quat_mul(k, i)), np.asarray(j))
    np.testing.assert_array_equal(np.asarray(quat_mul(i, i)), [-1.0, 0, 0, 0])


@given(q=quats, v=vectors)
def test_quat_rotate_is_dcm_times_vector(q, v):
    q = jnp.array(q)
    rv = np.asarray(quat_rotate(q, jnp.array(v)))
    np.testing.assert_allclose(rv, np.asarray(dcm_from_quat(q)) @ v, rtol=0, atol=1e-10)
    # and the sandwich product q [0, v] q*
    sandwich = quat_mul(quat_mul(q, jnp.concatenate([jnp.zeros(1), jnp.array(v)])), quat_conj(q))
    np.testing.assert_allclose(rv, np.asarray(sandwich[1:]), rtol=0, atol=1e-10)
    assert abs(float(sandwich[0])) < 1e-10
    assert abs(np.linalg.norm(rv) - np.linalg.norm(v)) < 1e-10


@given(q=quats)
def test_quat_conj_is_inverse(q):
    q = jnp.array(q)
    qc = quat_conj(q)
    np.testing.assert_allclose(np.asarray(quat_mul(q, qc)), [1.0, 0, 0, 0], atol=TOL)
    np.testing.assert_allclose(np.asarray(quat_mul(qc, q)), [1.0, 0, 0, 0], atol=TOL)
    np.testing.assert_allclose(np.asarray(dcm_from_quat(qc)), np.asarray(dcm_from_quat(q)).T,
                               atol=TOL)
    np.testing.assert_array_equal(np.asarray(qc), np.asarray(q) * np.array([1, -1, -1, -1]))


@given(q=quats, scale=st.floats(0.01, 100.0), flip=st.booleans())
def test_quat_normalize(q, scale, flip):
    raw = jnp.array(q) * scale * (-1.0 if flip else 1.0)
    qn = np.asarray(quat_normalize(raw))
    assert abs(np.linalg.norm(qn) - 1.0) < TOL
    assert qn[0] >= 0.0
    assert _quat_close(qn, q)


# ================================================================================================
# Round trips
# ================================================================================================


@given(q=quats)
def test_quat_dcm_round_trip(q):
    q2 = quat_from_dcm(dcm_from_quat(jnp.array(q)))
    assert _quat_close(q2, q)
    assert float(q2[0]) >= 0.0
    assert abs(float(jnp.linalg.norm(q2)) - 1.0) < TOL


@given(q=quats)
def test_dcm_quat_round_trip(q):
    C = dcm_from_quat(jnp.array(q))
    np.testing.assert_allclose(np.asarray(dcm_from_quat(quat_from_dcm(C))), np.asarray(C),
                               rtol=0, atol=TOL)


@given(e=eulers)
@example(e=np.array([math.pi, 0.3, math.pi]))
@example(e=np.array([0.0, 0.0, 0.0]))
def test_euler_dcm_round_trip(e):
    C = dcm_from_euler(jnp.array(e))
    e2 = np.asarray(euler_from_dcm(C))
    assert np.all(_angle_diff(e2, e) < TOL)
    assert -math.pi <= e2[0] <= math.pi and -math.pi <= e2[2] <= math.pi
    assert -math.pi / 2 <= e2[1] <= math.pi / 2


@given(e=eulers)
def test_euler_quat_round_trip(e):
    q = quat_from_euler(jnp.array(e))
    assert abs(float(jnp.linalg.norm(q)) - 1.0) < TOL
    np.testing.assert_allclose(np.asarray(dcm_from_quat(q)), np.asarray(dcm_from_euler(jnp.array(e))),
                               rtol=0, atol=TOL)
    assert np.all(_angle_diff(euler_from_quat(q), e) < TOL)


@given(q=quats)
def test_quat_euler_round_trip(q):
    """Every rotation, gimbal lock included: q -> Euler -> q is the same rotation."""
    q = jnp.array(q)
    e = euler_from_quat(q)
    assert bool(jnp.all(jnp.isfinite(e)))
    assert _quat_close(quat_from_euler(e), q)
    np.testing.assert_allclose(np.asarray(dcm_from_euler(e)), np.asarray(dcm_from_quat(q)), atol=TOL)


@given(q=quats)
def test_dcm_euler_round_trip(q):
    C = dcm_from_quat(jnp.array(q))
    np.testing.assert_allclose(np.asarray(dcm_from_euler(euler_from_dcm(C))), np.asarray(C),
                               rtol=0, atol=TOL)


@given(phi=rotvecs())
def test_rotvec_quat_round_trip(phi):
    q = quat_from_rotvec(jnp.array(phi))
    assert abs(float(jnp.linalg.norm(q)) - 1.0) < TOL
    np.testing.assert_allclose(np.asarray(rotvec_from_quat(q)), phi, rtol=0, atol=TOL)


@given(q=quats)
def test_quat_rotvec_round_trip(q):
    phi = rotvec_from_quat(jnp.array(q))
    assert float(jnp.linalg.norm(phi)) <= math.pi + TOL
    assert _quat_close(quat_from_rotvec(phi), q)
    np.testing.assert_allclose(np.asarray(dcm_from_rotvec(phi)), np.asarray(dcm_from_quat(jnp.array(q))),
                               rtol=0, atol=TOL)


@given(phi=rotvecs(), v=vectors)
def test_rotvec_rotates_about_its_axis(phi, v):
    C = np.asarray(dcm_from_rotvec(jnp.array(phi)))
    np.testing.assert_allclose(C @ phi, phi, atol=TOL)  # the axis is fixed
    theta = np.linalg.norm(phi)
    assert abs((np.trace(C) - 1.0) / 2.0 - math.cos(theta)) < TOL  # and the angle is |phi|


# ================================================================================================
# Small angles
# ================================================================================================

SMALL = [0.0, 1e-300, 1e-15, 1e-12, 1e-9, 1e-7, 1e-6 * (1 - 1e-12), 1e-6 * (1 + 1e-12), 1e-5, 1e-3]


@pytest.mark.parametrize("angle", SMALL)
def test_small_angle_values(angle):
    axis = np.array([0.48, -0.6, 0.64])  # unit
    phi = jnp.array(axis * angle)
    q = np.asarray(quat_from_rotvec(phi))
    assert np.all(np.isfinite(q))
    expected = np.concatenate([[math.cos(angle / 2)], axis * math.sin(angle / 2)])
    np.testing.assert_allclose(q, expected, rtol=1e-15, atol=1e-300)
    back = np.asarray(rotvec_from_quat(jnp.array(q)))
    np.testing.assert_allclose(back, axis * angle, rtol=1e-14, atol=1e-300)
    C = np.asarray(dcm_from_rotvec(phi))
    np.testing.assert_allclose(C, _rodrigues(axis * angle), atol=1e-16)


@pytest.mark.parametrize("angle", SMALL)
def test_small_angle_gradients_finite(angle):
    axis = jnp.array([0.48, -0.6, 0.64])
    phi = axis * angle
    w = jnp.array([0.3, -1.1, 0.7])
    lin = 1e-9 + 2.0 * angle  # error of the first-order (small-angle) expectations below

    J = jax.jacfwd(R.quat_from_rotvec)(phi)
    assert bool(jnp.all(jnp.isfinite(J)))
    # d q / d phi -> [0; I/2] as phi -> 0
    np.testing.assert_allclose(np.asarray(J[1:]), 0.5 * EYE, rtol=0, atol=lin)
    Jr = jax.jacrev(R.quat_from_rotvec)(phi)
    np.testing.assert_allclose(np.asarray(Jr), np.asarray(J), atol=1e-14)

    g = jax.grad(lambda p: jnp.dot(w, R.dcm_from_rotvec(p) @ w))(phi)
    assert bool(jnp.all(jnp.isfinite(g)))
    g2 = jax.grad(lambda p: jnp.sum(R.dcm_from_rotvec(p) @ w))(phi)
    assert bool(jnp.all(jnp.isfinite(g2)))
    # C ~ I + [phi x]: d/dphi sum(C w) = sum over rows of d(phi x w)/dphi = -(skew(w)^T 1)
    np.testing.assert_allclose(np.asarray(g2), np.asarray(jnp.ones(3) @ -R.skew(w)), rtol=0,
                               atol=lin)

    q = R.quat_from_rotvec(phi)
    Jq = jax.jacfwd(R.rotvec_from_quat)(q)
    assert bool(jnp.all(jnp.isfinite(Jq)))
    # d phi / d q_vec -> 2 I near the identity
    np.testing.assert_allclose(np.asarray(Jq[:, 1:]), 2.0 * EYE, rtol=0, atol=lin)
    gr = jax.grad(lambda p: jnp.sum(R.rotvec_from_quat(R.quat_from_rotvec(p))))(phi)
    np.testing.assert_allclose(np.asarray(gr), np.ones(3), atol=1e-10)


def test_small_angle_branch_is_continuous():
    axis = jnp.array([0.0, 0.6, 0.8])
    below = quat_from_rotvec(axis * 1e-6 * (1 - 1e-10))
    above = quat_from_rotvec(axis * 1e-6 * (1 + 1e-10))
    np.testing.assert_allclose(np.asarray(below), np.asarray(above), rtol=0, atol=1e-15)
    qb = jnp.array([1.0, 0.0, 0.6e-12 * (1 - 1e-10), 0.8e-12 * (1 - 1e-10)])
    qa = jnp.array([1.0, 0.0, 0.6e-12 * (1 + 1e-10), 0.8e-12 * (1 + 1e-10)])
    np.testing.assert_allclose(np.asarray(rotvec_from_quat(qb)), np.asarray(rotvec_from_quat(qa)),
                               rtol=1e-9, atol=0)


# ================================================================================================
# Euler convention and gimbal lock
# ================================================================================================


@given(e=st.tuples(roll_yaw, st.floats(-math.pi / 2, math.pi / 2), roll_yaw))
@example(e=(0.1, 0.2, 0.3))
def test_euler_convention_zyx(e):
    r, p, y = e
    expected = Rz(y) @ Ry(p) @ Rx(r)
    np.testing.assert_allclose(np.asarray(dcm_from_euler(jnp.array(e))), expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(dcm_from_quat(quat_from_euler(jnp.array(e)))), expected,
                               rtol=0, atol=TOL)


def test_euler_physical_meaning():
    """NED navigation frame, FRD body: positive yaw turns right, pitch noses up, roll right-wing down."""
    fwd, right, down = EYE
    yaw90 = np.asarray(dcm_from_euler(jnp.array([0.0, 0.0, math.pi / 2])))
    np.testing.assert_allclose(yaw90 @ fwd, [0.0, 1.0, 0.0], atol=1e-15)  # nose points east
    pitch90 = np.asarray(dcm_from_euler(jnp.array([0.0, math.pi / 2, 0.0])))
    np.testing.assert_allclose(pitch90 @ fwd, [0.0, 0.0, -1.0], atol=1e-15)  # nose points up
    roll90 = np.asarray(dcm_from_euler(jnp.array([math.pi / 2, 0.0, 0.0])))
    np.testing.assert_allclose(roll90 @ right, [0.0, 0.0, 1.0], atol=1e-15)  # right wing down
    np.testing.assert_allclose(roll90 @ down, [0.0, -1.0, 0.0], atol=1e-15)
    # and the quaternion of yaw 90 deg is a rotation about +z (down)
    np.testing.assert_allclose(np.asarray(quat_from_euler(jnp.array([0.0, 0.0, math.pi / 2]))),
                               [_s, 0.0, 0.0, _s], atol=1e-15)


GIMBAL = [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-12, -math.pi / 2 + 1e-12,
          math.pi / 2 - 1e-9, -math.pi / 2 + 1e-8, math.pi / 2 - 1e-6, math.pi / 2 - 1e-4]


@pytest.mark.parametrize("pitch", GIMBAL)
@given(roll=roll_yaw, yaw=roll_yaw)
@settings(max_examples=25)
def test_gimbal_lock(pitch, roll, yaw):
    e = jnp.array([roll, pitch, yaw])
    C = np.asarray(dcm_from_euler(e))
    _assert_orthonormal(C)
    q = quat_from_euler(e)
    np.testing.assert_allclose(np.asarray(dcm_from_quat(q)), C, rtol=0, atol=TOL)
    # Euler angles out of a DCM or quaternion near lock are not unique, but they must describe
    # the same rotation, and the pitch must be right
    for e2 in (euler_from_dcm(jnp.array(C)), euler_from_quat(q)):
        assert bool(jnp.all(jnp.isfinite(e2)))
        assert abs(float(e2[1]) - pitch) < 1e-7
        np.testing.assert_allclose(np.asarray(dcm_from_euler(e2)), C, rtol=0, atol=TOL)
        assert _quat_close(quat_from_euler(e2), q)
        _assert_orthonormal(dcm_from_quat(quat_from_euler(e2)))


def test_exact_gimbal_lock_combinations():
    """At pitch = +90 deg only roll - yaw is defined, at -90 deg only roll + yaw."""
    for r, y in [(0.7, -2.1), (0.3, 0.3), (-1.0, 2.5)]:
        for pitch, combo in [(math.pi / 2, r - y), (-math.pi / 2, r + y)]:
            e2 = np.asarray(euler_from_quat(quat_from_euler(jnp.array([r, pitch, y]))))
            c2 = e2[0] - e2[2] if pitch > 0 else e2[0] + e2[2]
            assert _angle_diff(c2, combo) < 1e-7


# ================================================================================================
# wrap_angle
# ================================================================================================


@given(a=st.floats(-1e3, 1e3), k=st.integers(-5, 5))
def test_wrap_angle(a, k):
    w = float(wrap_angle(a))
    assert -math.pi < w <= math.pi
    assert _angle_diff(w, a) < 1e-12
    assert _angle_diff(float(wrap_angle(a + 2 * math.pi * k)), w) < 1e-11


def test_wrap_angle_edges():
    assert float(wrap_angle(math.pi)) == pytest.approx(math.pi, abs=1e-15)
    assert float(wrap_angle(-math.pi)) == pytest.approx(math.pi, abs=1e-15)  # (-pi, pi]
    assert float(wrap_angle(3 * math.pi)) == pytest.approx(math.pi, abs=1e-14)
    assert float(wrap_angle(0.0)) == 0.0
    assert float(jax.grad(R.wrap_angle)(0.3)) == 1.0


# ================================================================================================
# jit and vmap
# ================================================================================================

N = 6
_rng = np.random.default_rng(1)
_Q = _rng.normal(size=(N, 4))
Q_B = jnp.array(_Q / np.linalg.norm(_Q, axis=1, keepdims=True))
Q2_B = jnp.roll(Q_B, 1, axis=0)
V_B = jnp.array(_rng.normal(size=(N, 3)))
PHI_B = jnp.array(_rng.normal(size=(N, 3))).at[0].set(0.0)
E_B = jnp.array(np.column_stack([_rng.uniform(-3, 3, N), _rng.uniform(-1.5, 1.5, N),
                                 _rng.uniform(-3, 3, N)]))
C_B = jax.vmap(R.dcm_from_quat)(Q_B)

CASES = {
    "skew": (R.skew, (V_B,)),
    "quat_mul": (R.quat_mul, (Q_B, Q2_B)),
    "quat_conj": (R.quat_conj, (Q_B,)),
    "quat_normalize": (R.quat_normalize, (3.0 * Q_B,)),
    "quat_rotate": (R.quat_rotate, (Q_B, V_B)),
    "quat_from_rotvec": (R.quat_from_rotvec, (PHI_B,)),
    "rotvec_from_quat": (R.rotvec_from_quat, (Q_B,)),
    "dcm_from_quat": (R.dcm_from_quat, (Q_B,)),
    "quat_from_dcm": (R.quat_from_dcm, (C_B,)),
    "dcm_from_euler": (R.dcm_from_euler, (E_B,)),
    "euler_from_dcm": (R.euler_from_dcm, (C_B,)),
    "quat_from_euler": (R.quat_from_euler, (E_B,)),
    "euler_from_quat": (R.euler_from_quat, (Q_B,)),
    "dcm_from_rotvec": (R.dcm_from_rotvec, (PHI_B,)),
    "wrap_angle": (R.wrap_angle, (E_B[:, 0] * 5.0,)),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_jit_and_vmap(name):
    f, args = CASES[name]
    batched = jax.vmap(f)(*args)
    jitted_batched = jax.jit(jax.vmap(f))(*args)
    assert batched.shape[0] == N
    assert batched.dtype == jnp.float64
    for i in range(N):
        single = [a[i] for a in args]
        ref = np.asarray(f(*single))
        np.testing.assert_allclose(np.asarray(jax.jit(f)(*single)), ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(batched[i]), ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(jitted_batched[i]), ref, rtol=0, atol=1e-14)


@given(phi=rotvecs())
def test_the_series_quaternion_is_the_rotvec_quaternion_up_to_a_turn(phi):
    """quat_from_rotvec_series (the strapdown's, without sin and cos) equals quat_from_rotvec to
    rounding for every angle up to 2 pi, and departs from it beyond (the check can fail)."""
    phi = np.asarray(phi)
    for scale in (1e-9, 1e-3, 1.0, 2.0):  # up to 2 pi (rotvecs draws angles up to pi)
        p = jnp.asarray(phi * scale)
        np.testing.assert_allclose(np.asarray(R.quat_from_rotvec_series(p)), np.asarray(quat_from_rotvec(p)),
                                   rtol=0, atol=1e-15)


def test_the_series_quaternion_is_not_a_rotation_beyond_its_range():
    p = jnp.array([0.0, 0.0, 30.0])
    assert float(jnp.max(jnp.abs(R.quat_from_rotvec_series(p) - R.quat_from_rotvec(p)))) > 1e-3
