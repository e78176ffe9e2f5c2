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

:func:`strapdown` runs the steps of one block of samples (the filter's epoch) with a derivative
of its own: the recursion of the steps' Jacobians, taken for all samples at once from the
trajectory, instead of JAX's linearization of every step (the same derivative to rounding, at a
fraction of its cost on XLA's CPU backend).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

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


def _velocity_increment(nav, dv_b, lla_mid, v_mid, dt, ref):
    """Specific-force and gravity/Coriolis velocity increments over one interval [m/s], from the
    body's velocity increment dv_f^b (:func:`body_velocity_increment`)."""
    e = earth.local(lla_mid, ref)
    w_ie = earth.omega_ie_at(e)
    w_en = earth.omega_en_at(e, v_mid)
    zeta = (w_ie + w_en) * dt
    u = dcm_from_quat(nav.q_nb) @ dv_b
    dv_f = u - 0.5 * jnp.cross(zeta, u)  # (I - 1/2 [zeta x]) C_nb dv_b
    dv_g = (earth.gravity_n_at(e) - jnp.cross(2.0 * w_ie + w_en, v_mid)) * dt
    return dv_f + dv_g


def velocity_update(nav: NavState, dv_b, dt, ref: earth.LatRef):
    """v_k of one step (module docstring) from the body's velocity increment dv_f^b: a predictor
    from the old velocity at the half-step position, then the corrector at the midpoint with the
    predicted velocity."""
    e0 = earth.local(nav.lla, ref)
    lla_half = nav.lla + 0.5 * earth.lla_rate_at(e0, nav.v_n) * dt
    v_pred = nav.v_n + _velocity_increment(nav, dv_b, lla_half, nav.v_n, dt, ref)
    v_mid = 0.5 * (nav.v_n + v_pred)
    lla_mid = nav.lla + 0.5 * earth.lla_rate_at(e0, v_mid) * dt
    return nav.v_n + _velocity_increment(nav, dv_b, lla_mid, v_mid, dt, ref)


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


def nav_step(nav: NavState, dv_b, phi_b, dt, ref: earth.LatRef | None = None) -> NavState:
    """The navigation state at t[k] from t[k-1], the body's velocity increment dv_f^b and rotation
    vector phi_b (:func:`body_velocity_increment`, :func:`body_rotation`): velocity, position,
    then attitude q_k = q(-zeta) q_{k-1} q(phi_b) (module docstring); ``ref`` as in
    :func:`mech_step`."""
    if ref is None:
        ref = earth.lat_ref(nav.lla[0])
    v_new = velocity_update(nav, dv_b, dt, ref)
    lla_new, zeta = position_update(nav.lla, nav.v_n, v_new, dt, ref)
    q = quat_mul(quat_mul(quat_from_rotvec_series(-zeta), nav.q_nb), quat_from_rotvec_series(phi_b))
    return NavState(lla_new, v_new, q / jnp.linalg.norm(q))


def mech_step(m: Mech, dtheta, dvel, dt, ref: earth.LatRef | None = None) -> Mech:
    """One strapdown step from t[k-1] to t[k] (module docstring for the equations).  ``ref``: a
    latitude near the step's (earth.lat_ref; the filter's vectorized programs pass the epoch's
    start) about which the Earth terms are expanded; None: the step's own starting latitude."""
    dv_b = body_velocity_increment(dtheta, dvel, m.dtheta_prev, m.dvel_prev)
    phi_b = body_rotation(dtheta, m.dtheta_prev)
    return Mech(nav_step(m.nav, dv_b, phi_b, dt, ref), dtheta, dvel)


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


TRAJECTORY = "strapdown_trajectory"  # the name of strapdown's samples in its derivative (jax.checkpoint policies)


def _held_steps(m: Mech, dtheta, dvel, dt, ref):
    """:func:`mech_step` per sample, a sample with dt = 0 changing nothing: the end Mech and the
    Mech after every sample (stacked).  Each step is rematerialized in reverse mode (where JAX
    differentiates this scan itself, :func:`strapdown_scan`), so its gradient stores one carry per
    sample."""

    @jax.checkpoint
    def step(m, x):
        m_new = mech_step(m, *x, ref)
        m = jax.tree_util.tree_map(lambda a, b: jnp.where(x[2] > 0, a, b), m_new, m)
        return m, m

    return jax.lax.scan(step, m, (dtheta, dvel, dt))


def strapdown_scan(m: Mech, dtheta, dvel, dt, ref: earth.LatRef | None = None):
    """:func:`strapdown`'s numbers as a plain scan, which JAX differentiates step by step: what a
    forward-mode pass over many directions (a Fisher information) runs and compiles faster, where
    :func:`strapdown`'s own derivative pays off in reverse mode."""
    m_end, ms = _held_steps(m, dtheta, dvel, dt, ref)
    return m_end, ms.nav


@jax.custom_jvp
def strapdown(m: Mech, dtheta, dvel, dt, ref: earth.LatRef | None = None):
    """Mechanize a block of samples (increments (K, 3), intervals (K,)) from ``m``: one
    :func:`mech_step` per sample, where a sample with dt = 0 (an epoch's padding) changes
    nothing; ``ref`` as in :func:`mech_step`.  Returns the end Mech and the NavState after every
    sample (leaves (K, ...)).

    The same numbers as a scan of :func:`mech_step`; only its derivative is built differently
    (:func:`_strapdown_jvp`): a linear recursion with each step's Jacobian, the Jacobians taken
    for all K samples at once from the trajectory.  On XLA's CPU backend differentiating the scan
    itself costs a step's whole linearization per sample (about 45 kernels forward, several
    times that transposed); the recursion costs two small matrix products per sample."""
    m_end, ms = _held_steps(m, dtheta, dvel, dt, ref)
    return m_end, ms.nav


def _flat(nav: NavState):
    return jnp.concatenate([nav.lla, nav.v_n, nav.q_nb], axis=-1)


def _unflat(x) -> NavState:
    return NavState(x[..., 0:3], x[..., 3:6], x[..., 6:10])


@strapdown.defjvp
def _strapdown_jvp(primals, tangents):
    """Tangent of :func:`strapdown`.  With x = (lla, v_n, q_nb) (10 numbers) and b = (dv_f^b, phi_b)
    of a sample (its sculling and coning terms, a closed form in the sample's and the previous
    increments), a running sample maps

        d x_k = A_k d x_{k-1} + B_k d b_k,   d b_k = G_k (d dtheta_k, d dvel_k, d dtheta_{k-1}, d dvel_{k-1})
        d dt_k enters through the column C_k = d nav_step / d dt

    (A, B, C of :func:`nav_step` and G of the body terms at the sample's own start, by forward
    mode vectorized over the K samples), and a sample with dt = 0 keeps the tangent.  Reverse
    mode transposes this recursion.  ``ref`` moves only the point about which the Earth terms are
    expanded (the answer is the same to rounding), so its tangent is not used."""
    m, dtheta, dvel, dt, ref = primals
    dm, ddtheta, ddvel, ddt = tangents[:4]
    m_end, ms = checkpoint_name(_held_steps(m, dtheta, dvel, dt, ref), TRAJECTORY)
    starts = jax.tree_util.tree_map(lambda a0, a: jnp.concatenate([a0[None], a[:-1]]), m, ms)

    def body(dth, dv, dth_p, dv_p):
        return jnp.concatenate([body_velocity_increment(dth, dv, dth_p, dv_p), body_rotation(dth, dth_p)])

    def step(x, b, t):
        return _flat(nav_step(_unflat(x), b[:3], b[3:], t, ref))

    args = (dtheta, dvel, starts.dtheta_prev, starts.dvel_prev)
    A, B, C = jax.vmap(jax.jacfwd(step, argnums=(0, 1, 2)))(_flat(starts.nav), jax.vmap(body)(*args), dt)
    G = jax.vmap(jax.jacfwd(body, argnums=(0, 1, 2, 3)))(*args)

    def tangent_step(carry, k):
        dx, dth_p, dv_p = carry
        A_k, B_k, C_k, G_k, run, dth, dv, d_dt = k
        db = G_k[0] @ dth + G_k[1] @ dv + G_k[2] @ dth_p + G_k[3] @ dv_p
        dx = jnp.where(run, A_k @ dx + B_k @ db + C_k * d_dt, dx)
        return (dx, jnp.where(run, dth, dth_p), jnp.where(run, dv, dv_p)), dx

    (dx, dth_p, dv_p), dxs = jax.lax.scan(tangent_step, (_flat(dm.nav), dm.dtheta_prev, dm.dvel_prev),
                                          (A, B, C, G, dt > 0, ddtheta, ddvel, ddt))
    return (m_end, ms.nav), (Mech(_unflat(dx), dth_p, dv_p), _unflat(dxs))
