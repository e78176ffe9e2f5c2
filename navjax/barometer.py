"""Barometric height (seed eq. 8) and its inverse through the standard-atmosphere troposphere.

Forward (the simulator)::

    P(h) = P0 (1 - L h / T0) ** (g / (R L))          T0, P0: temperature and pressure at h = 0

Inverse, relative to a reference (seed eq. 8, used by the filter)::

    dh = (T0 / L) (1 - (P / P0) ** (R L / g))       T0, P0: temperature and pressure at the reference

with ``L = 0.0065 K/m``, ``R = 287.052 J/(kg K)``, ``g = 9.80665 m/s^2`` (docs/facts.md).  The two are
exact inverses: in this atmosphere ``T(h) = T0 - L h``, so with the reference at height ``h0``
(temperature ``T0 - L h0``, pressure ``P(h0)``) ``relative_height(P(h), P(h0), T0 - L h0) == h - h0``.
"""

L = 0.0065  # temperature lapse rate T_gradient [K/m]
R = 287.052  # gas constant of dry air G_c [J/(kg K)]
G = 9.80665  # standard gravity [m/s^2]
EXPONENT = R * L / G  # 0.190263...
ISA_T0 = 288.15  # K
ISA_P0 = 101325.0  # Pa


def pressure_from_height(h, p0=ISA_P0, t0=ISA_T0):
    """Pressure [Pa] at height ``h`` [m] above the level where it is ``p0`` [Pa] and ``t0`` [K]."""
    return p0 * (1.0 - L * h / t0) ** (1.0 / EXPONENT)


def relative_height(P, P0, T0):
    """Seed eq. 8: height [m] of pressure ``P`` above the reference with ``P0`` [Pa], ``T0`` [K]."""
    return (T0 / L) * (1.0 - (P / P0) ** EXPONENT)


def sea_level_temperature(t_at_h, h):
    """The atmosphere's ``T0`` at ``h = 0`` for a temperature ``t_at_h`` [K] at height ``h`` [m]."""
    return t_at_h + L * h


def dp_dh(P, T):
    """Hydrostatic pressure gradient [Pa/m] at pressure ``P`` and temperature ``T``: ``-P g / (R T)``."""
    return -P * G / (R * T)


__all__ = ["L", "R", "G", "EXPONENT", "pressure_from_height", "relative_height",
           "sea_level_temperature", "dp_dh"]
