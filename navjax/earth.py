"""WGS84 Earth model: radii, normal gravity, Earth and transport rates, frame conversions.

Constants from NIMA TR8350.2; equations as in Groves (2013) ch. 2 and Shin (2005) ch. 2.  All
functions are pure, jit- and vmap-friendly, and take geodetic ``lla = [lat, lon, h]`` (rad, rad, m).
"""

from typing import NamedTuple

import jax.numpy as jnp

A = 6378137.0  # semi-major axis [m]
F = 1.0 / 298.257223563  # flattening
E2 = F * (2.0 - F)  # first eccentricity squared
B = A * (1.0 - F)  # semi-minor axis [m]
OMEGA_IE = 7.292115e-5  # Earth rotation rate [rad/s]
GM = 3.986004418e14  # [m^3/s^2]
GAMMA_E = 9.7803253359  # normal gravity at the equator [m/s^2]
K_SOMIGLIANA = 1.93185265241e-3
M_GRAV = OMEGA_IE**2 * A**2 * B / GM  # 3.44978650684e-3
G0 = 9.80665  # standard gravity [m/s^2], for unit conversions only


def _radii(s2):
    """R_N, R_E and sqrt(1 - e^2 sin^2 lat) from sin^2 lat."""
    w = 1.0 - E2 * s2
    rw = jnp.sqrt(w)
    return A * (1.0 - E2) / (w * rw), A / rw, rw


def radii(lat):
    """Meridian radius R_N and prime-vertical radius R_E [m] (Groves eq. 2.105-2.106)."""
    R_N, R_E, _ = _radii(jnp.sin(lat) ** 2)
    return R_N, R_E


def _gravity(s2, rw, h):
    """:func:`gravity` from sin^2 lat and sqrt(1 - e^2 sin^2 lat)."""
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / rw
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_GRAV - 2.0 * F * s2) * h + 3.0 * h**2 / A**2)


def gravity(lat, h):
    """Normal gravity magnitude gamma(lat, h) [m/s^2], Somigliana with the height series.

    gamma(lat) = gamma_e (1 + k sin^2 lat) / sqrt(1 - e^2 sin^2 lat)
    gamma(lat, h) = gamma(lat) [1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2]
    It contains the centrifugal term; in NED the gravity vector is ``[0, 0, gamma]``.
    """
    s2 = jnp.sin(lat) ** 2
    return _gravity(s2, jnp.sqrt(1.0 - E2 * s2), h)


class LatRef(NamedTuple):
    """A latitude with its sine and cosine: the point that :func:`local` expands the Earth terms
    of nearby positions about, so that a strapdown step evaluates no trigonometric function."""

    lat: jnp.ndarray
    sin: jnp.ndarray
    cos: jnp.ndarray


def lat_ref(lat) -> LatRef:
    return LatRef(lat, jnp.sin(lat), jnp.cos(lat))


def sincos_near(lat, ref: LatRef):
    """sin and cos of ``lat`` from those of a nearby ``ref.lat`` (angle sums with the series of
    the difference d to d^5: exact to rounding while |d| < 1e-3 rad, 6 km; a 1-s epoch at
    100 m/s moves 1.6e-5 rad)."""
    d = lat - ref.lat
    d2 = d * d
    cd = 1.0 - d2 * (0.5 - d2 / 24.0)
    sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 / 120.0))
    return ref.sin * cd + ref.cos * sd, ref.cos * cd - ref.sin * sd


class Local(NamedTuple):
    """The Earth terms at one position: sin and cos of the latitude, the meridian and
    prime-vertical radii of curvature plus the height, and normal gravity (:func:`gravity`)."""

    sin: jnp.ndarray
    cos: jnp.ndarray
    R_Nh: jnp.ndarray  # R_N + h
    R_Eh: jnp.ndarray  # R_E + h
    gamma: jnp.ndarray


def local(lla, ref: LatRef | None = None) -> Local:
    """:class:`Local` at ``lla``; with ``ref`` (:func:`lat_ref` of a nearby latitude) by
    :func:`sincos_near`, without a trigonometric function.  XLA's CPU backend evaluates f64 sin
    and cos one element at a time and copies them into every fusion that reads them, so a
    strapdown step spent most of its time on them."""
    s, c = (jnp.sin(lla[0]), jnp.cos(lla[0])) if ref is None else sincos_near(lla[0], ref)
    s2 = s * s
    R_N, R_E, rw = _radii(s2)
    h = lla[2]
    return Local(s, c, R_N + h, R_E + h, _gravity(s2, rw, h))


def lla_rate_at(e: Local, v_n):
    """:func:`lla_rate` from the Earth terms at the position (the formulas live in the ``*_at``
    functions; the functions of a position call them through :func:`local`)."""
    return jnp.stack([v_n[0] / e.R_Nh, v_n[1] / (e.R_Eh * e.cos), -v_n[2]])


def omega_ie_at(e: Local):
    """:func:`omega_ie_n` from the Earth terms at the position."""
    return OMEGA_IE * jnp.stack([e.cos, 0.0 * e.cos, -e.sin])


def omega_en_at(e: Local, v_n):
    """:func:`omega_en_n` from the Earth terms at the position."""
    return jnp.stack([v_n[1] / e.R_Eh, -v_n[0] / e.R_Nh, -v_n[1] * e.sin / (e.cos * e.R_Eh)])


def gravity_n_at(e: Local):
    """:func:`gravity_n` from the Earth terms at the position."""
    return jnp.stack([0.0 * e.gamma, 0.0 * e.gamma, e.gamma])


def gravity_n(lla):
    """Normal gravity vector in NED, ``[0, 0, gamma]``."""
    return gravity_n_at(local(lla))


def omega_ie_n(lat):
    """Earth rate in NED: omega_ie [cos lat, 0, -sin lat]."""
    return OMEGA_IE * jnp.stack([jnp.cos(lat), 0.0 * lat, -jnp.sin(lat)])


def omega_en_n(lla, v_n):
    """Transport rate in NED: [vE/(R_E+h), -vN/(R_N+h), -vE tan(lat)/(R_E+h)]."""
    return omega_en_at(local(lla), v_n)


def lla_rate(lla, v_n):
    """Time derivative of geodetic position: [vN/(R_N+h), vE/((R_E+h) cos lat), -vD]."""
    return lla_rate_at(local(lla), v_n)


def lla_to_ecef(lla):
    """Geodetic to ECEF [m]."""
    lat, lon, h = lla[..., 0], lla[..., 1], lla[..., 2]
    _, R_E = radii(lat)
    cl = jnp.cos(lat)
    return jnp.stack(
        [
            (R_E + h) * cl * jnp.cos(lon),
            (R_E + h) * cl * jnp.sin(lon),
            (R_E * (1.0 - E2) + h) * jnp.sin(lat),
        ],
        axis=-1,
    )


def ecef_to_lla(r_e):
    """ECEF to geodetic by Bowring's initial guess and three Newton-like refinements.

    Accurate to well below a micrometre for |h| < 1e7 m.
    """
    x, y, z = r_e[..., 0], r_e[..., 1], r_e[..., 2]
    lon = jnp.arctan2(y, x)
    p = jnp.hypot(x, y)
    ep2 = E2 / (1.0 - E2)
    theta = jnp.arctan2(z * A, p * B)
    lat = jnp.arctan2(z + ep2 * B * jnp.sin(theta) ** 3, p - E2 * A * jnp.cos(theta) ** 3)
    for _ in range(3):
        _, R_E = radii(lat)
        h = _height(p, z, lat, R_E)
        lat = jnp.arctan2(z, p * (1.0 - E2 * R_E / (R_E + h)))
    _, R_E = radii(lat)
    h = _height(p, z, lat, R_E)
    return jnp.stack([lat, lon, h], axis=-1)


def _height(p, z, lat, R_E):
    """Ellipsoidal height, well conditioned at every latitude."""
    return p * jnp.cos(lat) + z * jnp.sin(lat) - A**2 / R_E


def C_en(lla):
    """DCM from NED at (lat, lon) to ECEF (columns are the N, E, D axes in ECEF)."""
    lat, lon = lla[..., 0], lla[..., 1]
    sl, cl, so, co = jnp.sin(lat), jnp.cos(lat), jnp.sin(lon), jnp.cos(lon)
    return jnp.stack(
        [
            jnp.stack([-sl * co, -so, -cl * co], axis=-1),
            jnp.stack([-sl * so, co, -cl * so], axis=-1),
            jnp.stack([cl, 0.0 * cl, -sl], axis=-1),
        ],
        axis=-2,
    )


def lla_to_ned(lla, lla0):
    """Position of ``lla`` in the local NED frame at origin ``lla0`` [m] (exact, through ECEF)."""
    d = lla_to_ecef(lla) - lla_to_ecef(lla0)
    return jnp.einsum("...ji,...j->...i", C_en(lla0), d)


def ned_to_lla(r_n, lla0):
    """Inverse of :func:`lla_to_ned`."""
    r_e = lla_to_ecef(lla0) + jnp.einsum("...ij,...j->...i", C_en(lla0), r_n)
    return ecef_to_lla(r_e)


def dlla_to_ned(dlla, lla):
    """Small geodetic difference to NED metres: [dlat (R_N+h), dlon (R_E+h) cos lat, -dh]."""
    R_N, R_E = radii(lla[..., 0])
    h = lla[..., 2]
    return jnp.stack(
        [dlla[..., 0] * (R_N + h), dlla[..., 1] * (R_E + h) * jnp.cos(lla[..., 0]), -dlla[..., 2]],
        axis=-1,
    )


def ned_to_dlla(dr_n, lla):
    """Inverse of :func:`dlla_to_ned`: small NED offset [m] to a geodetic difference."""
    R_N, R_E = radii(lla[..., 0])
    h = lla[..., 2]
    return jnp.stack(
        [dr_n[..., 0] / (R_N + h), dr_n[..., 1] / ((R_E + h) * jnp.cos(lla[..., 0])), -dr_n[..., 2]],
        axis=-1,
    )
