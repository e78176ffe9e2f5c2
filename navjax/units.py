"""Datasheet units <-> SI, converted once at the edges (docs/facts.md, "Noise units")."""

import math

from navjax.earth import G0

DEG = math.pi / 180.0
SQRT_H = 60.0  # sqrt(3600 s)

# angular random walk: deg/sqrt(h) -> rad/sqrt(s)
def deg_per_sqrt_h(x):
    return x * DEG / SQRT_H


def to_deg_per_sqrt_h(x):
    return x / DEG * SQRT_H


# gyro noise density: deg/s/sqrt(Hz) -> rad/sqrt(s)   (1 deg/s/sqrt(Hz) = 60 deg/sqrt(h))
def deg_per_s_per_sqrt_hz(x):
    return x * DEG


# velocity random walk: m/s/sqrt(h) -> m/s/sqrt(s)
def m_per_s_per_sqrt_h(x):
    return x / SQRT_H


def to_m_per_s_per_sqrt_h(x):
    return x * SQRT_H


# accelerometer noise density: ug/sqrt(Hz) -> m/s^2/sqrt(Hz) = m/s/sqrt(s)
def ug_per_sqrt_hz(x):
    return x * 1e-6 * G0


def to_ug_per_sqrt_hz(x):
    return x / (1e-6 * G0)


def deg_per_h(x):
    """Gyro bias: deg/h -> rad/s."""
    return x * DEG / 3600.0


def to_deg_per_h(x):
    return x / DEG * 3600.0


def mg(x):
    """Accelerometer bias: mg -> m/s^2."""
    return x * 1e-3 * G0


def to_mg(x):
    return x / (1e-3 * G0)


def ppm(x):
    return x * 1e-6


def mbar(x):
    """Pressure: mbar (= hPa) -> Pa."""
    return x * 100.0
