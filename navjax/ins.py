"""Strapdown mechanization on IMU increments in NED (Shin 2005 ch. 2; Savage 1998).

One step maps the navigation state at t[k-1] to t[k] from the increments (dtheta_k, dvel_k) and
the previous ones (for the two-sample coning and sculling corrections).  Order as in KF-GINS:
velocity, then position, then attitude; Earth rate, transport rate, Coriolis and normal gravity
with height are evaluated at the interval midpoint.

    dv_f^b = dvel + 1/2 dtheta x dvel + 1/12 (dtheta_prev x dvel + dvel_prev x dtheta)  (sculling)
    dv_f^n = (I - 1/2 [zeta x]) C_nb(k-1) dv_f^b,  zeta = omega_in^n dt
    v_k    = v_{k-1} + dv_f^n + (g^n - (2 omega_ie^n + omega_en^n) x v_mid) dt
    lla_k  = lla_{k-1} + lla_rate(lla_mid, v_mid) dt
    phi_b  = dtheta + 1/12 dtheta_prev x dtheta                                       (coning)
    q_k    = q(-zeta) * q_{k-1} * q(phi_b)

The Earth terms at the step's points (start, half step, midpoints) are :class:`navjax.earth.Local`,
and the rotation vectors' quaternions come from their series
(:func:`navjax.rotations.quat_from_rotvec_series`).  Given a nearby latitude
(:class:`navjax.earth.LatRef`; the filter's vectorized programs take the epoch's start), the
Earth terms are expanded about it and a step evaluates no sin or cos at all; the answer is the
same to rounding either way.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from navjax import earth
from navjax.rotations import dcm_from_quat, quat_from_rotvec_series, quat_mul


class NavState(NamedTuple):
    """Navigation solution: geodetic position (rad, rad, m), NED velocity, attitude q_nb."""

    lla: jnp.ndarray  # (3,)
    v_n: jnp.ndarray  # (3,)
    q_nb: jnp.ndarray  # (4,)


class Mech(NamedTuple):
    """Mechanization carry: the state and the previous increments (coning/sculling memory)."""

    nav: NavState
    dtheta_prev: jnp.ndarray  # (3,)
    dvel_prev: jnp.ndarray  # (3,)


def init_mech(nav: NavState, dtheta_prev=None, dvel_prev=None) -> Mech:
    """Start a mechanization; without previous increments the corrections start from zero."""
    z = jnp.zeros(3)
    return Mech(
        nav,
        z if dtheta_prev is None else jnp.asarray(dtheta_prev),
        z if dvel_prev is None else jnp.asarray(dvel_prev),
    )


def _velocity_increment(nav, dtheta, dvel, dtheta_prev, dvel_prev, lla_mid, v_mid, dt, ref):
    """Specific-force and gravity/Coriolis velocity increments over one interval [m/s]."""
    e = earth.local(lla_mid, ref)
    w_ie = earth.omega_ie_at(e)
    w_en = earth.omega_en_at(e, v_mid)
    zeta = (w_ie + w_en) * dt
    u = dcm_from_quat(nav.q_nb) @ body_velocity_increment(dtheta, dvel, dtheta_prev, dvel_prev)
    dv_f = u - 0.5 * jnp.cross(zeta, u)  # (I - 1/2 [zeta x]) C_nb dv_b
    dv_g = (earth.gravity_n_at(e) - jnp.cross(2.0 * w_ie + w_en, v_mid)) * dt
    return dv_f + dv_g


def velocity_update(nav: NavState, dtheta, dvel, dtheta_prev, dvel_prev, dt, ref: earth.LatRef):
    """v_k of one step (module docstring): a predictor from the old velocity at the half-step
    position, then the corrector at the midpoint with the predicted velocity."""
    e0 = earth.local(nav.lla, ref)
    lla_half = nav.lla + 0.5 * earth.lla_rate_at(e0, nav.v_n) * dt
    v_pred = nav.v_n + _velocity_increment(nav, dtheta, dvel, dtheta_prev, dvel_prev, lla_half, nav.v_n, dt, ref)
    v_mid = 0.5 * (nav.v_n + v_pred)
    lla_mid = nav.lla + 0.5 * earth.lla_rate_at(e0, v_mid) * dt
    return nav.v_n + _velocity_increment(nav, dtheta, dvel, dtheta_prev, dvel_prev, lla_mid, v_mid, dt, ref)


def position_update(lla, v_n, v_new, dt, ref: earth.LatRef):
    """``(lla_k, zeta)`` of one step from its start ``lla, v_n`` and its new velocity: the
    position by the midpoint velocity, and the navigation frame's rotation over the step,
    zeta = omega_in^n dt at the midpoint."""
    e0 = earth.local(lla, ref)
    v_mid = 0.5 * (v_n + v_new)
    lla_mid = lla + 0.5 * earth.lla_rate_at(e0, v_mid) * dt
    lla_new = lla + earth.lla_rate_at(earth.local(lla_mid, ref), v_mid) * dt
    e_mid = earth.local(0.5 * (lla + lla_new), ref)
    return lla_new, (earth.omega_ie_at(e_mid) + earth.omega_en_at(e_mid, v_mid)) * dt


def body_velocity_increment(dtheta, dvel, dtheta_prev, dvel_prev):
    """dv_f^b = dvel + 1/2 dtheta x dvel + 1/12 (dtheta_prev x dvel + dvel_prev x dtheta)
    (rotation and two-sample sculling)."""
    return dvel + 0.5 * jnp.cross(dtheta, dvel) + (jnp.cross(dtheta_prev, dvel) + jnp.cross(dvel_prev, dtheta)) / 12.0


def body_rotation(dtheta, dtheta_prev):
    """phi_b = dtheta + 1/12 dtheta_prev x dtheta (two-sample coning)."""
    return dtheta + jnp.cross(dtheta_prev, dtheta) / 12.0


def mech_step(m: Mech, dtheta, dvel, dt, ref: earth.LatRef | None = None) -> Mech:
    """One strapdown step from t[k-1] to t[k] (module docstring for the equations).  ``ref``: a
    latitude near the step's (earth.lat_ref; the filter's vectorized programs pass the epoch's
    start) about which the Earth terms are expanded; None: the step's own starting latitude."""
    nav = m.nav
    if ref is None:
        ref = earth.lat_ref(nav.lla[0])
    v_new = velocity_update(nav, dtheta, dvel, m.dtheta_prev, m.dvel_prev, dt, ref)
    lla_new, zeta = position_update(nav.lla, nav.v_n, v_new, dt, ref)
    # attitude: body rotation with coning, navigation-frame rotation at the midpoint
    phi_b = body_rotation(dtheta, m.dtheta_prev)
    q = quat_mul(quat_mul(quat_from_rotvec_series(-zeta), nav.q_nb), quat_from_rotvec_series(phi_b))
    q = q / jnp.linalg.norm(q)
    return Mech(NavState(lla_new, v_new, q), dtheta, dvel)


def mechanize(nav0: NavState, dtheta, dvel, dt, dtheta_prev=None, dvel_prev=None):
    """Mechanize a sequence of increments (N,3) from ``nav0``; ``dt`` is a scalar or (N,).

    Returns the NavState at every sample, stacked (leaves of shape (N, ...)).
    """
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype=jnp.float64), dtheta.shape[:1])

    def step(m, inc):
        m = mech_step(m, *inc)  # (a long run drifts from any one reference latitude)
        return m, m.nav

    _, navs = jax.lax.scan(step, init_mech(nav0, dtheta_prev, dvel_prev), (dtheta, dvel, dt))
    return navs
