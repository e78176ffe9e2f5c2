"""Tests of the WGS84 Earth model (:mod:`navjax.earth`).

Reference values are typed in here from NIMA TR8350.2 / /work/shared/FACTS.md and the independent
reference implementation is pymap3d; nothing below reuses the module's own constants to build an
expected value.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pymap3d
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from navjax import earth

# --- published WGS84 values (NIMA TR8350.2), typed in independently of navjax.earth -------------
A_PUB = 6378137.0
INV_F_PUB = 298.257223563
E2_PUB = 6.69437999014e-3
B_PUB = 6356752.3142
OMEGA_PUB = 7.292115e-5
GM_PUB = 3.986004418e14
GAMMA_E_PUB = 9.7803253359
GAMMA_P_PUB = 9.8321849378
K_PUB = 1.93185265241e-3
M_PUB = 3.44978650684e-3

DEG = math.pi / 180.0

# --- jitted entry points (compiled once, reused by every hypothesis example) --------------------
lla_to_ecef = jax.jit(earth.lla_to_ecef)
ecef_to_lla = jax.jit(earth.ecef_to_lla)
lla_to_ned = jax.jit(earth.lla_to_ned)
ned_to_lla = jax.jit(earth.ned_to_lla)
dlla_to_ned = jax.jit(earth.dlla_to_ned)
ned_to_dlla = jax.jit(earth.ned_to_dlla)

# --- hypothesis strategies --------------------------------------------------------------------
lat_deg = st.floats(-90.0, 90.0, allow_nan=False)
lon_deg = st.floats(-180.0, 180.0, allow_nan=False)
height = st.floats(-500.0, 20000.0, allow_nan=False)
near = st.floats(-0.3, 0.3, allow_nan=False)  # degrees; 0.3 deg of latitude is ~33 km

GLOBE = settings(max_examples=200)


def _lla(lat_d, lon_d, h):
    return np.array([lat_d * DEG, lon_d * DEG, h])


def _ref_ecef(lla):
    """ECEF by pymap3d (radians in)."""
    return np.array(pymap3d.geodetic2ecef(lla[0], lla[1], lla[2], deg=False), dtype=float)


def _distance_m(lla1, lla2):
    """Distance [m] between two geodetic points, measured through pymap3d's ECEF.

    This is a metric in metres that needs no special cases: a longitude that differs by 2 pi, or
    any longitude at a pole, gives the same point and hence zero distance.
    """
    return float(np.linalg.norm(_ref_ecef(np.asarray(lla1)) - _ref_ecef(np.asarray(lla2))))


def _radii_ref(lat):
    w = 1.0 - E2_PUB * math.sin(lat) ** 2
    return A_PUB * (1.0 - E2_PUB) / w**1.5, A_PUB / math.sqrt(w)


def _gravity_ref(lat, h):
    s2 = math.sin(lat) ** 2
    f = 1.0 / INV_F_PUB
    g0 = GAMMA_E_PUB * (1.0 + K_PUB * s2) / math.sqrt(1.0 - E2_PUB * s2)
    return g0 * (1.0 - 2.0 / A_PUB * (1.0 + f + M_PUB - 2.0 * f * s2) * h + 3.0 * h**2 / A_PUB**2)


# ================================================================================================
# Published constants
# ================================================================================================


def test_defining_constants():
    assert earth.A == A_PUB
    assert abs(1.0 / earth.F - INV_F_PUB) < 1e-9
    assert earth.OMEGA_IE == OMEGA_PUB
    assert earth.GM == GM_PUB
    assert earth.GAMMA_E == GAMMA_E_PUB
    assert earth.K_SOMIGLIANA == K_PUB


def test_derived_constants():
    assert abs(earth.E2 - E2_PUB) < 1e-14
    assert abs(earth.B - B_PUB) < 1e-4
    assert abs(earth.M_GRAV - M_PUB) < 1e-12 * M_PUB
    # m is defined from the other constants; check that definition too
    m = OMEGA_PUB**2 * A_PUB**2 * B_PUB / GM_PUB
    assert abs(earth.M_GRAV - m) < 1e-10 * M_PUB


def test_somigliana_k_consistent_with_pole_gravity():
    # k = b gamma_p / (a gamma_e) - 1 (TR8350.2 eq. 4-3)
    k = B_PUB * GAMMA_P_PUB / (A_PUB * GAMMA_E_PUB) - 1.0
    assert abs(earth.K_SOMIGLIANA - k) < 1e-10


# ================================================================================================
# Normal gravity and radii
# ================================================================================================


def test_gravity_equator_pole_45():
    assert abs(float(earth.gravity(0.0, 0.0)) - GAMMA_E_PUB) < 1e-10
    assert abs(float(earth.gravity(math.pi / 2, 0.0)) - GAMMA_P_PUB) < 1e-9
    assert abs(float(earth.gravity(-math.pi / 2, 0.0)) - GAMMA_P_PUB) < 1e-9
    g45 = float(earth.gravity(math.pi / 4, 0.0))
    # the closed Somigliana formula at 45 deg, worked out here from the published constants
    g45_closed = GAMMA_E_PUB * (1.0 + K_PUB / 2.0) / math.sqrt(1.0 - E2_PUB / 2.0)
    assert abs(g45 - g45_closed) < 1e-10
    assert abs(g45 - 9.8061977694) < 1e-9
    # the textbook "about 9.806199" (International Gravity Formula series) agrees to ~1e-6
    assert abs(g45 - 9.806199) < 2e-6


@given(lat=st.floats(-math.pi / 2, math.pi / 2), h=height)
def test_gravity_matches_formula(lat, h):
    assert abs(float(earth.gravity(lat, h)) - _gravity_ref(lat, h)) < 1e-12
    assert float(earth.gravity(lat, h)) == pytest.approx(float(earth.gravity(-lat, h)), abs=1e-14)


@pytest.mark.parametrize("lat_d", [0.0, 30.0, 45.0, 60.0, 90.0])
def test_gravity_height_gradient(lat_d):
    lat = lat_d * DEG
    dgdh = float(jax.grad(earth.gravity, argnums=1)(lat, 0.0))
    assert abs(dgdh + 3.086e-6) < 3e-9  # free-air gradient, about -0.3086 mGal/m
    # the height series is quadratic, so a central difference is exact up to rounding
    fd = (float(earth.gravity(lat, 50.0)) - float(earth.gravity(lat, -50.0))) / 100.0
    assert abs(fd - dgdh) < 1e-13
    # the quadratic term: 3 gamma / a^2 per m^2
    g2 = float(jax.grad(jax.grad(earth.gravity, argnums=1), argnums=1)(lat, 0.0))
    assert abs(g2 - 6.0 * float(earth.gravity(lat, 0.0)) / A_PUB**2) < 1e-20
    # gravity decreases monotonically with height
    hs = jnp.linspace(-500.0, 20000.0, 50)
    g = jax.vmap(lambda h: earth.gravity(lat, h))(hs)
    assert bool(jnp.all(jnp.diff(g) < 0.0))


def test_gravity_n():
    lla = jnp.array([0.6, -1.2, 350.0])
    g = earth.gravity_n(lla)
    assert g.shape == (3,)
    np.testing.assert_allclose(np.asarray(g), [0.0, 0.0, _gravity_ref(0.6, 350.0)], rtol=0, atol=1e-12)


def test_radii_equator_and_pole():
    R_N, R_E = earth.radii(0.0)
    assert abs(float(R_N) - 6335439.327) < 1e-3
    assert abs(float(R_N) - A_PUB * (1.0 - E2_PUB)) < 1e-6
    assert abs(float(R_E) - A_PUB) < 1e-9
    for lat in (math.pi / 2, -math.pi / 2):
        R_N, R_E = earth.radii(lat)
        assert abs(float(R_N) - 6399593.626) < 1e-3
        assert abs(float(R_E) - 6399593.626) < 1e-3
        assert abs(float(R_N) - A_PUB**2 / B_PUB) < 1e-3


@given(lat=st.floats(-math.pi / 2, math.pi / 2))
def test_radii_formula(lat):
    R_N, R_E = earth.radii(lat)
    R_N_ref, R_E_ref = _radii_ref(lat)
    assert abs(float(R_N) - R_N_ref) < 1e-6
    assert abs(float(R_E) - R_E_ref) < 1e-6
    assert float(R_N) <= float(R_E) + 1e-6


# ================================================================================================
# Frame conversions against pymap3d
# ================================================================================================


@GLOBE
@given(lat=lat_deg, lon=lon_deg, h=height)
@example(lat=90.0, lon=0.0, h=0.0)
@example(lat=-90.0, lon=123.0, h=20000.0)
@example(lat=0.0, lon=180.0, h=-500.0)
@example(lat=0.0, lon=-180.0, h=0.0)
def test_lla_to_ecef_vs_pymap3d(lat, lon, h):
    r = np.asarray(lla_to_ecef(jnp.array(_lla(lat, lon, h))))
    r_ref = np.array(pymap3d.geodetic2ecef(lat, lon, h))
    assert np.linalg.norm(r - r_ref) < 1e-3


@GLOBE
@given(lat=lat_deg, lon=lon_deg, h=height)
@example(lat=90.0, lon=0.0, h=0.0)
@example(lat=-90.0, lon=0.0, h=-500.0)
@example(lat=89.9999999, lon=45.0, h=100.0)
@example(lat=0.0, lon=180.0, h=20000.0)
@example(lat=0.0, lon=-180.0, h=0.0)
@example(lat=0.0, lon=0.0, h=-500.0)
def test_ecef_to_lla_vs_pymap3d(lat, lon, h):
    truth = _lla(lat, lon, h)
    r = np.array(pymap3d.geodetic2ecef(lat, lon, h))  # ECEF built by the reference
    ours = np.asarray(ecef_to_lla(jnp.array(r)))
    ref = np.array(pymap3d.ecef2geodetic(r[0], r[1], r[2], deg=False), dtype=float)
    assert np.all(np.isfinite(ours))
    assert -math.pi / 2 <= ours[0] <= math.pi / 2
    assert -math.pi <= ours[1] <= math.pi
    assert abs(ours[2] - h) < 1e-3
    assert abs(ours[2] - ref[2]) < 1e-3
    assert _distance_m(ours, ref) < 1e-3
    assert _distance_m(ours, truth) < 1e-3
    # away from the poles the longitude itself is defined; compare it modulo 2 pi
    if abs(lat) < 89.9:
        assert abs(math.remainder(ours[1] - truth[1], 2 * math.pi)) < 1e-12


@GLOBE
@given(lat=lat_deg, lon=lon_deg, h=height)
@example(lat=90.0, lon=0.0, h=0.0)
@example(lat=-90.0, lon=-180.0, h=20000.0)
def test_ecef_round_trip(lat, lon, h):
    lla = jnp.array(_lla(lat, lon, h))
    r = lla_to_ecef(lla)
    lla2 = ecef_to_lla(r)
    r2 = lla_to_ecef(lla2)
    assert float(jnp.linalg.norm(r2 - r)) < 1e-6
    assert abs(float(lla2[2]) - h) < 1e-6
    assert _distance_m(np.asarray(lla2), np.asarray(lla)) < 1e-6


@settings(max_examples=100)
@given(lat=lat_deg, lon=lon_deg, h=st.floats(-5000.0, 1e7))
def test_ecef_round_trip_to_orbit_heights(lat, lon, h):
    """The docstring claims sub-micrometre accuracy for |h| < 1e7 m."""
    lla = jnp.array(_lla(lat, lon, h))
    r = lla_to_ecef(lla)
    lla2 = ecef_to_lla(r)
    assert float(jnp.linalg.norm(lla_to_ecef(lla2) - r)) < 1e-6
    assert abs(float(lla2[2]) - h) < 1e-6


@GLOBE
@given(lat0=lat_deg, lon0=lon_deg, h0=height, dlat=near, dlon=near, h=height)
@example(lat0=90.0, lon0=0.0, h0=0.0, dlat=-0.3, dlon=0.3, h=100.0)
@example(lat0=-89.9, lon0=179.9, h0=0.0, dlat=-0.3, dlon=0.3, h=0.0)
@example(lat0=0.0, lon0=179.9, h0=0.0, dlat=0.0, dlon=0.3, h=0.0)
def test_lla_to_ned_vs_pymap3d(lat0, lon0, h0, dlat, dlon, h):
    lat = min(max(lat0 + dlat, -90.0), 90.0)
    lon = lon0 + dlon
    r_n = np.asarray(lla_to_ned(jnp.array(_lla(lat, lon, h)), jnp.array(_lla(lat0, lon0, h0))))
    r_ref = np.array(pymap3d.geodetic2ned(lat, lon, h, lat0, lon0, h0))
    assert np.linalg.norm(r_ref) < 52e3  # the point really is near the origin
    assert np.linalg.norm(r_n - r_ref) < 1e-3


ned_offset = st.tuples(
    st.floats(-35e3, 35e3), st.floats(-35e3, 35e3), st.floats(-19e3, 400.0)
)


@GLOBE
@given(lat0=lat_deg, lon0=lon_deg, h0=st.floats(-100.0, 100.0), d=ned_offset)
@example(lat0=90.0, lon0=0.0, h0=0.0, d=(1000.0, 2000.0, -50.0))
@example(lat0=-90.0, lon0=0.0, h0=0.0, d=(-35e3, 35e3, 0.0))
def test_ned_to_lla_round_trip_and_vs_pymap3d(lat0, lon0, h0, d):
    lla0 = jnp.array(_lla(lat0, lon0, h0))
    r_n = jnp.array(d)
    lla = ned_to_lla(r_n, lla0)
    # NED -> lla -> NED
    assert float(jnp.linalg.norm(lla_to_ned(lla, lla0) - r_n)) < 1e-6
    # against pymap3d
    ref = _lla(*pymap3d.ned2geodetic(d[0], d[1], d[2], lat0, lon0, h0))
    assert _distance_m(np.asarray(lla), ref) < 1e-3
    # lla -> NED -> lla
    lla2 = ned_to_lla(lla_to_ned(lla, lla0), lla0)
    assert _distance_m(np.asarray(lla2), np.asarray(lla)) < 1e-6


# ================================================================================================
# Rates
# ================================================================================================

POINTS = [
    (0.0, 0.0, 0.0),
    (45.0 * DEG, 10.0 * DEG, 100.0),
    (-33.9 * DEG, 151.2 * DEG, 50.0),
    (78.2 * DEG, 15.6 * DEG, 2000.0),
    (-60.0 * DEG, -70.0 * DEG, 10000.0),
]
VELS = [(10.0, 0.0, 0.0), (0.0, 20.0, 0.0), (12.0, -7.0, 1.5), (-250.0, 180.0, -20.0)]


@pytest.mark.parametrize("lla", POINTS)
def test_omega_ie_n(lla):
    lat = lla[0]
    w = np.asarray(earth.omega_ie_n(lat))
    np.testing.assert_allclose(
        w, OMEGA_PUB * np.array([math.cos(lat), 0.0, -math.sin(lat)]), rtol=0, atol=1e-18
    )
    assert abs(np.linalg.norm(w) - OMEGA_PUB) < 1e-18
    # it is the Earth's spin axis [0, 0, omega] of ECEF, seen in NED
    np.testing.assert_allclose(
        np.asarray(earth.C_en(jnp.array(lla)) @ w), [0.0, 0.0, OMEGA_PUB], rtol=0, atol=1e-18
    )


@pytest.mark.parametrize("lla", POINTS)
@pytest.mark.parametrize("v", VELS)
def test_omega_en_n_and_lla_rate_formulas(lla, v):
    lat, _, h = lla
    vN, vE, vD = v
    R_N, R_E = _radii_ref(lat)
    w_ref = [vE / (R_E + h), -vN / (R_N + h), -vE * math.tan(lat) / (R_E + h)]
    rate_ref = [vN / (R_N + h), vE / ((R_E + h) * math.cos(lat)), -vD]
    w = np.asarray(earth.omega_en_n(jnp.array(lla), jnp.array(v)))
    rate = np.asarray(earth.lla_rate(jnp.array(lla), jnp.array(v)))
    np.testing.assert_allclose(w, w_ref, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(rate, rate_ref, rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("lla", POINTS)
@pytest.mark.parametrize("v", VELS)
def test_rates_are_kinematically_consistent(lla, v):
    """Independent of the formulas: differentiate the ECEF position and the NED frame.

    d(r_e)/dt = C_en v_n  and  d(C_en)/dt = C_en [omega_en_n x], when lla moves at lla_rate.
    """
    lla = jnp.array(lla)
    v = jnp.array(v)
    lla_dot = earth.lla_rate(lla, v)
    _, r_dot = jax.jvp(earth.lla_to_ecef, (lla,), (lla_dot,))
    np.testing.assert_allclose(np.asarray(r_dot), np.asarray(earth.C_en(lla) @ v), rtol=0, atol=1e-9)
    C, C_dot = jax.jvp(earth.C_en, (lla,), (lla_dot,))
    w = earth.omega_en_n(lla, v)
    W = jnp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    np.testing.assert_allclose(np.asarray(C_dot), np.asarray(C @ W), rtol=0, atol=1e-15)


@given(lat=st.floats(-89.0, 89.0), lon=lon_deg, h=height,
       d=st.tuples(*[st.floats(-1e4, 1e4)] * 3))
def test_dlla_ned_round_trip(lat, lon, h, d):
    lla = jnp.array(_lla(lat, lon, h))
    dr = jnp.array(d)
    dlla = ned_to_dlla(dr, lla)
    np.testing.assert_allclose(np.asarray(dlla_to_ned(dlla, lla)), d, rtol=1e-12, atol=1e-9)
    dlla2 = jnp.array([1e-7, -2e-7, 3.0])
    np.testing.assert_allclose(
        np.asarray(ned_to_dlla(dlla_to_ned(dlla2, lla), lla)), np.asarray(dlla2), rtol=1e-12, atol=0
    )


@pytest.mark.parametrize("lla", POINTS)
def test_dlla_to_ned_is_first_order_of_lla_to_ned(lla):
    lla = jnp.array(lla)
    dlla = jnp.array([2e-7, -3e-7, 1.5])  # about 1-2 m
    exact = lla_to_ned(lla + dlla, lla)
    approx = dlla_to_ned(dlla, lla)
    assert float(jnp.linalg.norm(exact - approx)) < 1e-5
    # and it is the Jacobian of lla_to_ned at the origin
    J = jax.jacfwd(earth.lla_to_ned)(lla, lla)
    np.testing.assert_allclose(np.asarray(J @ dlla), np.asarray(approx), rtol=1e-9, atol=1e-9)


# ================================================================================================
# C_en
# ================================================================================================


@given(lat=lat_deg, lon=lon_deg)
def test_C_en_orthonormal(lat, lon):
    C = np.asarray(earth.C_en(jnp.array(_lla(lat, lon, 0.0))))
    np.testing.assert_allclose(C.T @ C, np.eye(3), rtol=0, atol=1e-14)
    assert abs(np.linalg.det(C) - 1.0) < 1e-14


def test_C_en_at_origin():
    C = np.asarray(earth.C_en(jnp.array([0.0, 0.0, 0.0])))
    # N = +z, E = +y, D = -x of ECEF
    np.testing.assert_allclose(C, [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-16)


@given(lat=st.floats(-89.0, 89.0), lon=lon_deg, h=height)
def test_C_en_axes_are_geodetic_directions(lat, lon, h):
    """Columns of C_en are the directions of increasing lat, increasing lon, and decreasing h."""
    lla = jnp.array(_lla(lat, lon, h))
    J = np.asarray(jax.jacfwd(earth.lla_to_ecef)(lla))  # columns d r / d(lat, lon, h)
    C = np.asarray(earth.C_en(lla))
    np.testing.assert_allclose(C[:, 0], J[:, 0] / np.linalg.norm(J[:, 0]), atol=1e-12)
    np.testing.assert_allclose(C[:, 1], J[:, 1] / np.linalg.norm(J[:, 1]), atol=1e-12)
    np.testing.assert_allclose(C[:, 2], -J[:, 2], atol=1e-12)


# ================================================================================================
# jit and vmap
# ================================================================================================

N_BATCH = 7
_rng = np.random.default_rng(0)
LLA_B = jnp.array(
    np.column_stack(
        [
            _rng.uniform(-1.5, 1.5, N_BATCH),
            _rng.uniform(-math.pi, math.pi, N_BATCH),
            _rng.uniform(-500.0, 20000.0, N_BATCH),
        ]
    )
)
LLA0_B = LLA_B + jnp.array([1e-3, -2e-3, 30.0])
V_B = jnp.array(_rng.normal(0.0, 20.0, (N_BATCH, 3)))
NED_B = jnp.array(_rng.normal(0.0, 1e3, (N_BATCH, 3)))

# name -> (function, batched arguments)
CASES = {
    "radii": (earth.radii, (LLA_B[:, 0],)),
    "gravity": (earth.gravity, (LLA_B[:, 0], LLA_B[:, 2])),
    "gravity_n": (earth.gravity_n, (LLA_B,)),
    "omega_ie_n": (earth.omega_ie_n, (LLA_B[:, 0],)),
    "omega_en_n": (earth.omega_en_n, (LLA_B, V_B)),
    "lla_rate": (earth.lla_rate, (LLA_B, V_B)),
    "lla_to_ecef": (earth.lla_to_ecef, (LLA_B,)),
    "ecef_to_lla": (earth.ecef_to_lla, (jax.vmap(earth.lla_to_ecef)(LLA_B),)),
    "C_en": (earth.C_en, (LLA_B,)),
    "lla_to_ned": (earth.lla_to_ned, (LLA_B, LLA0_B)),  # a difference of ~6e6 m ECEF vectors
    "ned_to_lla": (earth.ned_to_lla, (NED_B, LLA0_B)),
    "dlla_to_ned": (earth.dlla_to_ned, (LLA_B * 1e-6, LLA0_B)),
    "ned_to_dlla": (earth.ned_to_dlla, (NED_B, LLA0_B)),
}


def _assert_tree_close(a, b, rtol=1e-12, atol=1e-12):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


# jit/XLA may fuse and reorder float operations: outputs that are differences of ECEF vectors
# (|r| ~ 6.4e6 m, ulp ~ 1e-9 m) can only be expected to agree to about a nanometre.
ATOL = {"lla_to_ned": 1e-8, "ned_to_lla": 1e-8}


@pytest.mark.parametrize("name", sorted(CASES))
def test_jit_and_vmap(name):
    f, args = CASES[name]
    atol = ATOL.get(name, 1e-12)
    batched = jax.vmap(f)(*args)
    jitted_batched = jax.jit(jax.vmap(f))(*args)
    for i in range(N_BATCH):
        single = [a[i] for a in args]
        ref = f(*single)
        _assert_tree_close(jax.jit(f)(*single), ref, atol=atol)
        _assert_tree_close(jax.tree_util.tree_map(lambda x: x[i], batched), ref, atol=atol)
        _assert_tree_close(jax.tree_util.tree_map(lambda x: x[i], jitted_batched), ref, atol=atol)
    for leaf in jax.tree_util.tree_leaves(batched):
        assert leaf.shape[0] == N_BATCH
        assert leaf.dtype == jnp.float64


@pytest.mark.parametrize(
    "name", ["lla_to_ecef", "ecef_to_lla", "C_en", "lla_to_ned", "ned_to_lla", "dlla_to_ned",
             "ned_to_dlla"]
)
def test_native_batching_matches_vmap(name):
    """Functions written with ``...`` indexing also accept a leading batch axis directly."""
    f, args = CASES[name]
    _assert_tree_close(f(*args), jax.vmap(f)(*args), atol=ATOL.get(name, 1e-12))


@given(lat=st.floats(-1.5, 1.5), d=st.floats(-1e-3, 1e-3))
def test_sin_and_cos_near_a_reference_latitude_are_exact_to_rounding(lat, d):
    """earth.sincos_near (the strapdown's Earth terms without sin and cos) over the 6 km it is
    documented for; and earth.local with a reference is the same as without one."""
    ref = earth.lat_ref(jnp.asarray(lat))
    s, c = earth.sincos_near(jnp.asarray(lat + d), ref)
    assert abs(float(s) - math.sin(lat + d)) < 4e-16 and abs(float(c) - math.cos(lat + d)) < 4e-16
    lla = jnp.array([lat + d, 0.3, 120.0])
    for a, b in zip(earth.local(lla, ref), earth.local(lla)):
        assert abs(float(a) - float(b)) <= 4e-16 * max(1.0, abs(float(b)))


def test_the_local_earth_terms_are_the_functions_of_the_position():
    """The Earth terms expanded about a reference 1.3 km away give the functions of the position
    (which compute them at the position itself; their formulas are tested above)."""
    lla = jnp.array([0.7, -1.2, 350.0])
    v = jnp.array([12.0, -3.0, 0.4])
    e = earth.local(lla, earth.lat_ref(lla[0] + 2e-4))
    for a, b in ((earth.lla_rate_at(e, v), earth.lla_rate(lla, v)), (earth.omega_ie_at(e), earth.omega_ie_n(lla[0])),
                 (earth.omega_en_at(e, v), earth.omega_en_n(lla, v)), (earth.gravity_n_at(e), earth.gravity_n(lla))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15, atol=1e-300)
    far = earth.local(lla, earth.lat_ref(lla[0] + 0.1))  # beyond the series' range, the check sees it
    assert abs(float(far.sin - e.sin)) > 1e-12
