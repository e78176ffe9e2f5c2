"""Vehicle trajectory and ideal strapdown IMU increments from a profile.

Kinematics of the vehicle frame (FRD, x along the velocity; the car's slip, :func:`slip`, on top)::

    v_n = s [cos(theta) cos(psi), cos(theta) sin(psi), -sin(theta)]
    C_nb = Rz(psi) Ry(theta) Rx(phi)                     (ZYX, rotations.dcm_from_euler)

The channels ``s, psi, theta, phi`` and their rates are analytic functions of time (the profile,
:mod:`navjax.sim.profiles`); ``dv_n/dt`` follows analytically from ``ds/dt, dpsi/dt, dtheta/dt``.
The position and the ideal sensor outputs are the ODE (docs/facts.md; Groves 2013 ch. 5)::

    d lla / dt = earth.lla_rate(lla, v_n)
    d dtheta/dt = omega_ib^b = omega_nb^b + C_bn (omega_ie^n + omega_en^n)
    d dvel/dt   = f^b        = C_bn (dv_n/dt + (2 omega_ie^n + omega_en^n) x v_n - g_n)
    omega_nb^b  = [phi' - psi' sin(theta), theta' cos(phi) + psi' sin(phi) cos(theta),
                   -theta' sin(phi) + psi' cos(phi) cos(theta)]

with ``dtheta`` and ``dvel`` reset at each sample: they are the physical strapdown outputs (the
integrals of the body rate and specific force), independent of any mechanization algorithm.
It is integrated by RK4 with ``substeps`` steps per IMU sample.  The sequential part, a
``lax.scan`` over samples (in chunks of ``CHUNK``), carries only the position; since the
increments do not feed back, their RK4 sums ``h/6 (k1 + 2 k2 + 2 k3 + k4)`` are formed from the
RK4 stage positions vectorised over each chunk -- the same numbers as integrating them as extra
states, at a fraction of the cost.  The profile is C1 in the rates (C3 at the ends of speed bumps), so RK4
with 2 substeps at 50 Hz reproduces the increments to about 1e-8 rad and 2e-7 m/s accumulated
over a 10-minute drive.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import earth
from navjax import rotations as rot
from navjax.errors import NavjaxError
from navjax.sim.profiles import DEG, Profile

CHUNK = 50  # samples per outer scan step


class Trajectory(NamedTuple):
    """True motion on the IMU grid ``t[i] = t0 + (i+1) dt``, N samples; increments over (t[i-1], t[i]]."""

    t: jnp.ndarray  # (N,) GPS s
    lla: jnp.ndarray  # (N, 3) rad, rad, m
    v_n: jnp.ndarray  # (N, 3) m/s, NED
    q_nb: jnp.ndarray  # (N, 4) body to NED, scalar first
    rpy: jnp.ndarray  # (N, 3) rad, ZYX Euler angles of q_nb, yaw wrapped to (-pi, pi]
    dtheta: jnp.ndarray  # (N, 3) rad, ideal angle increments, body axes
    dvel: jnp.ndarray  # (N, 3) m/s, ideal velocity increments, body axes
    speed: jnp.ndarray  # (N,) m/s, along the vehicle (odometer) x axis
    dist: jnp.ndarray  # (N,) m, distance travelled since t0
    w_nb_b: jnp.ndarray  # (N, 3) rad/s, body rate w.r.t. NED at t[i]
    lla0: jnp.ndarray  # (3,) at t0
    v0: jnp.ndarray  # (3,)
    q0: jnp.ndarray  # (4,)
    rpy0: jnp.ndarray  # (3,)


def n_samples(duration_s: float, rate_hz: float) -> int:
    """Number of samples of a duration at a rate (the product must be a whole number)."""
    n = duration_s * rate_hz
    if not (n >= 1 and abs(n - round(n)) < 1e-6 * max(1.0, n)):
        raise NavjaxError(f"duration_s * rate_hz must be a positive whole number, got {n}", field="duration_s")
    return int(round(n))


# ------------------------------------------------------------------------------- profile arrays


def compile_profile(profile: Profile, duration_s: float) -> dict:
    """Per-segment parameter arrays (numpy) covering ``duration_s``: start time, duration, the
    channel value at the segment start, its change and ramp length, bump and bank amplitudes."""
    segs = profile.segments(duration_s)
    T = np.array([s.duration_s for s in segs])
    out = {"t_start": np.concatenate([[0.0], np.cumsum(T)[:-1]]), "T": T}
    base = {"speed": 0.0, "yaw": profile.yaw_deg * DEG, "pitch": profile.pitch_deg * DEG}
    for ch in ("speed", "yaw", "pitch"):
        d = np.array([getattr(s, f"d_{ch}") for s in segs])
        r = np.array([getattr(s, f"{ch}_ramp_s") for s in segs])
        r = np.where((d == 0.0) | (r <= 0.0), 0.5 * T, np.minimum(r, 0.5 * T))
        out[ch + "0"] = base[ch] + np.concatenate([[0.0], np.cumsum(d)[:-1]])
        out["d_" + ch], out["r_" + ch] = d, r
    out["bump"] = np.array([s.bump for s in segs])
    out["bank"] = np.array([s.bank for s in segs])
    if np.any(out["speed0"] + out["d_speed"] < -1e-9) and not any(sg.kind == "reverse" for sg in segs):
        raise NavjaxError(f"profile {profile.name} reaches a negative speed (only a reverse segment backs up)")
    return out


def step_shape(tau, T, r):
    """Smooth step S(tau) from 0 to 1 over [0, T] and its derivatives S', S''.

    S' is a trapezoid with raised-cosine ramps of length r (plateau 1/(T - r)); r = T/2 gives a
    single raised-cosine pulse.  S' and S'' are continuous; S' = 0 at both ends.
    """
    R = 1.0 / (T - r)
    a = jnp.pi / r
    sig = T - tau
    up, down = tau < r, tau > T - r
    S = jnp.where(up, 0.5 * R * (tau - jnp.sin(a * tau) / a),
                  jnp.where(down, 1.0 - 0.5 * R * (sig - jnp.sin(a * sig) / a), R * (tau - 0.5 * r)))
    dS = jnp.where(up, 0.5 * R * (1.0 - jnp.cos(a * tau)), jnp.where(down, 0.5 * R * (1.0 - jnp.cos(a * sig)), R))
    d2S = jnp.where(up, 0.5 * R * a * jnp.sin(a * tau), jnp.where(down, -0.5 * R * a * jnp.sin(a * sig), 0.0))
    return S, dS, d2S


def channels(prof: dict, tau, roll0: float = 0.0):
    """Commanded channels at profile time ``tau`` (any shape): (s, ds, psi, dpsi, th, dth, ph, dph)."""
    k = jnp.clip(jnp.searchsorted(prof["t_start"], tau, side="right") - 1, 0, len(prof["T"]) - 1)
    g = {name: jnp.asarray(v)[k] for name, v in prof.items()}
    T = g["T"]
    u = jnp.clip(tau - g["t_start"], 0.0, T)
    out = []
    for ch in ("speed", "yaw", "pitch"):
        S, dS, d2S = step_shape(u, T, g["r_" + ch])
        out.append((g[ch + "0"] + g["d_" + ch] * S, g["d_" + ch] * dS, d2S))
    (s, ds, _), (psi, dpsi, d2_yaw), (th, dth, _) = out
    x = 2.0 * jnp.pi * u / T
    cx, sx = jnp.cos(x), jnp.sin(x)
    th = th + g["bump"] * sx * (1.0 - cx) ** 2  # speed bump (profiles.Route.bump)
    dth = dth + g["bump"] * (2.0 * jnp.pi / T) * (1.0 - cx) * (2.0 + cx - 3.0 * cx**2)
    # roll hump of a turn: bank sin^4(pi u), smooth (C3) at the segment ends
    sy, cy = jnp.sin(0.5 * x), jnp.cos(0.5 * x)
    ph = roll0 + g["bank"] * sy**4
    dph = g["bank"] * 4.0 * sy**3 * cy * (jnp.pi / T)
    s = jnp.where(s > -1e-9, jnp.maximum(s, 0.0), s)  # rounding below 0 is 0; reversing (Route.reverse) is negative
    return s, ds, psi, dpsi, th, dth, ph, dph


def kinematics(ch):
    """Vehicle kinematics from the channels: v_n, dv_n/dt, C_nb (..., 3, 3), omega_nb^b, s."""
    s, ds, psi, dpsi, th, dth, ph, dph = ch
    cth, sth, cps, sps, cph, sph = jnp.cos(th), jnp.sin(th), jnp.cos(psi), jnp.sin(psi), jnp.cos(ph), jnp.sin(ph)
    u = jnp.stack([cth * cps, cth * sps, -sth], -1)
    du_dth = jnp.stack([-sth * cps, -sth * sps, -cth], -1)
    du_dps = jnp.stack([-cth * sps, cth * cps, 0.0 * cth], -1)
    v_n = s[..., None] * u
    vdot = ds[..., None] * u + s[..., None] * (dth[..., None] * du_dth + dpsi[..., None] * du_dps)
    C_nb = jnp.stack([
        jnp.stack([cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps], -1),
        jnp.stack([cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps], -1),
        jnp.stack([-sth, sph * cth, cph * cth], -1),
    ], -2)
    w_nb = jnp.stack([dph - dpsi * sth, dth * cph + dpsi * sph * cth, -dth * sph + dpsi * cph * cth], -1)
    return v_n, vdot, C_nb, w_nb, s


# ------------------------------------------------------------------------------- integration


def _lla_rate(lla, v_n):
    """d lla/dt (earth.lla_rate, inlined for the sequential loop)."""
    R_N, R_E = earth.radii(lla[0])
    return jnp.stack([v_n[0] / (R_N + lla[2]), v_n[1] / ((R_E + lla[2]) * jnp.cos(lla[0])), -v_n[2]])


def _stages(lla, v_nodes, h, substeps):
    """RK4 for the position over one IMU interval.

    ``v_nodes`` (2*substeps+1, 3) holds v_n at spacing h/2.  Returns the new position and the
    position at every RK4 stage, (substeps, 4, 3), at which the sensor integrands are evaluated.
    """
    stages = []
    for j in range(substeps):
        v0, v1, v2 = v_nodes[2 * j], v_nodes[2 * j + 1], v_nodes[2 * j + 2]
        y1 = lla
        k1 = _lla_rate(y1, v0)
        y2 = lla + 0.5 * h * k1
        k2 = _lla_rate(y2, v1)
        y3 = lla + 0.5 * h * k2
        k3 = _lla_rate(y3, v1)
        y4 = lla + h * k3
        k4 = _lla_rate(y4, v2)
        lla = lla + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        stages.append(jnp.stack([y1, y2, y3, y4]))
    return lla, jnp.stack(stages)


def _sensor_rates(lla, v_n, vdot, C_nb, w_nb):
    """Integrands omega_ib^b and f^b at positions ``lla`` (..., 3) (module docstring)."""
    lat, h = lla[..., 0], lla[..., 2]
    R_N, R_E = earth.radii(lat)
    w_ie = earth.OMEGA_IE * jnp.stack([jnp.cos(lat), 0.0 * lat, -jnp.sin(lat)], -1)
    w_en = jnp.stack([v_n[..., 1] / (R_E + h), -v_n[..., 0] / (R_N + h),
                      -v_n[..., 1] * jnp.tan(lat) / (R_E + h)], -1)
    g_n = jnp.stack([0.0 * lat, 0.0 * lat, earth.gravity(lat, h)], -1)
    C_bn = jnp.swapaxes(C_nb, -1, -2)
    w_ib = w_nb + jnp.einsum("...ij,...j->...i", C_bn, w_ie + w_en)
    f_b = jnp.einsum("...ij,...j->...i", C_bn, vdot + jnp.cross(2.0 * w_ie + w_en, v_n) - g_n)
    return w_ib, f_b


def _stage_nodes(x, substeps):
    """Node values (..., 2*substeps+1, ...) -> per RK4 stage (..., substeps, 4, ...): nodes 2j, 2j+1, 2j+1, 2j+2."""
    idx = np.array([[2 * j, 2 * j + 1, 2 * j + 1, 2 * j + 2] for j in range(substeps)])
    return x[:, idx]


@partial(jax.jit, static_argnames=("profile", "duration_s", "imu_rate_hz", "t0", "substeps"))
def ideal_imu(profile: Profile, *, duration_s: float, imu_rate_hz: float = 50.0, t0: float = 0.0,
              substeps: int = 2) -> Trajectory:
    """The true trajectory of a profile and its ideal IMU increments (vehicle-aligned body frame).

    Args:
        profile: a :class:`~navjax.sim.profiles.Profile` (static: one compile per profile/duration).
        duration_s: length of the drive [s]; ``duration_s * imu_rate_hz`` samples.
        imu_rate_hz: IMU sample rate [Hz].
        t0: GPS time of the start [s]; ``t[i] = t0 + (i+1)/imu_rate_hz``.
        substeps: RK4 steps per IMU interval.
    Returns:
        a :class:`Trajectory`.
    """
    N = n_samples(duration_s, imu_rate_hz)
    dt = 1.0 / imu_rate_hz
    h = dt / substeps
    prof = compile_profile(profile, duration_s)
    roll0 = profile.roll_deg * DEG
    n_chunks = -(-N // CHUNK)
    # profile time of every RK4 node: chunk c, sample i, node j at (c CHUNK + i + j / (2 substeps)) dt
    node_offsets = (jnp.arange(CHUNK, dtype=jnp.float64)[:, None]
                    + jnp.arange(2 * substeps + 1, dtype=jnp.float64) / (2 * substeps)) * dt
    lla0 = jnp.array([profile.lat_deg * DEG, profile.lon_deg * DEG, profile.h_m])

    w_rk4 = jnp.array([1.0, 2.0, 2.0, 1.0]) * (h / 6.0)

    def chunk(carry, c):
        lla, dist = carry
        tau = c * (CHUNK * dt) + node_offsets
        v_n, vdot, C_nb, w_nb, s = kinematics(channels(prof, tau, roll0))  # (CHUNK, nodes, ...)

        def one(lla, v_nodes):
            return _stages(lla, v_nodes, h, substeps)

        lla_end, stage_lla = jax.lax.scan(one, lla, v_n)  # (CHUNK, substeps, 4, 3)
        node = [_stage_nodes(x, substeps) for x in (v_n, vdot, C_nb, w_nb)]
        w_ib, f_b = _sensor_rates(stage_lla, *node)
        dth = jnp.einsum("k,isk...->i...", w_rk4, w_ib)
        dvl = jnp.einsum("k,isk...->i...", w_rk4, f_b)
        ds = jnp.einsum("k,isk->i", w_rk4, _stage_nodes(s, substeps))
        d = dist + jnp.cumsum(ds)
        lla_i = jnp.concatenate([stage_lla[1:, 0, 0], lla_end[None]], 0)
        return (lla_end, d[-1]), (lla_i, dth, dvl, d)

    _, (lla, dth, dvl, dist) = jax.lax.scan(chunk, (lla0, jnp.asarray(0.0)),
                                            jnp.arange(n_chunks, dtype=jnp.float64))
    flat = lambda x: x.reshape((-1,) + x.shape[2:])[:N]  # noqa: E731
    lla, dth, dvl, dist = map(flat, (lla, dth, dvl, dist))
    tau = (jnp.arange(N, dtype=jnp.float64) + 1.0) * dt
    v_n, _, C_nb, w_nb, s = kinematics(channels(prof, jnp.asarray(tau), roll0))
    v0, _, C0, _, _ = kinematics(channels(prof, jnp.asarray(0.0), roll0))
    q = jax.vmap(rot.quat_from_dcm)(C_nb)
    q0 = rot.quat_from_dcm(C0)
    return Trajectory(
        t=t0 + tau, lla=lla, v_n=v_n, q_nb=q, rpy=jax.vmap(rot.euler_from_dcm)(C_nb),
        dtheta=dth, dvel=dvl, speed=s, dist=dist, w_nb_b=w_nb,
        lla0=lla0, v0=v0, q0=q0, rpy0=rot.euler_from_dcm(C0),
    )


def mount(traj: Trajectory, C_bo) -> Trajectory:
    """The trajectory of an IMU body frame b rotated by the constant ``C_bo`` from the vehicle
    (odometer) frame o: ``C_nb = C_no C_bo^T``, increments and body rates rotated by ``C_bo``.
    Position and velocity are unchanged (same reference point)."""
    C_bo = jnp.asarray(C_bo)
    q_ob = rot.quat_conj(rot.quat_from_dcm(C_bo))
    qmul = jax.vmap(rot.quat_mul, in_axes=(0, None))
    q = jax.vmap(rot.quat_normalize)(qmul(traj.q_nb, q_ob))
    q0 = rot.quat_normalize(rot.quat_mul(traj.q0, q_ob))
    rotate = lambda x: x @ C_bo.T  # noqa: E731  (row vectors: C_bo @ x for each row)
    return traj._replace(
        q_nb=q, rpy=jax.vmap(rot.euler_from_quat)(q), dtheta=rotate(traj.dtheta), dvel=rotate(traj.dvel),
        w_nb_b=rotate(traj.w_nb_b), q0=q0, rpy0=rot.euler_from_quat(q0),
    )


def offset(traj: Trajectory, r_b) -> Trajectory:
    """The trajectory of the point at ``r_b`` (body axes, [m]) from the trajectory's point on the
    same rigid body: the IMU of a car whose odometer point (the rear axle's centre, whose only
    constraint violation is :func:`slip`) is ``traj``'s, with ``r_b = -l_o``
    (``odometer.lever_*_m``).  Rigid-body kinematics:

    - position ``p + C_nb r``; velocity ``v_n + C_nb (w_eb x r)`` (w_eb the rate over the Earth);
    - specific force ``f + dw/dt x r + w x (w x r)`` (w the inertial rate ``w_ib``), so each
      velocity increment gains ``(w_i - w_(i-1)) x r + w x (w x r) dt`` (w at the interval's
      middle; the gravity gradient over ``r``, 3e-6 s^-2 per metre, is left out);
    - attitude, angle increments and rates unchanged; ``speed`` and ``dist`` stay the odometer
      point's (what the odometer measures).
    ``r_b = 0`` returns the same values."""
    r = jnp.asarray(r_b, dtype=jnp.float64)
    C_nb = jax.vmap(rot.dcm_from_quat)(traj.q_nb)
    w_en = jax.vmap(earth.omega_en_n)(traj.lla, traj.v_n)
    w_ie = jax.vmap(earth.omega_ie_n)(traj.lla[:, 0])
    w_eb = traj.w_nb_b + jnp.einsum("kji,kj->ki", C_nb, w_en)
    w_ib = w_eb + jnp.einsum("kji,kj->ki", C_nb, w_ie)
    w_prev = jnp.concatenate([w_ib[:1], w_ib[:-1]])  # the first interval: no change of rate
    dt = jnp.diff(traj.t, prepend=2.0 * traj.t[0] - traj.t[1])
    w_mid = 0.5 * (w_ib + w_prev)
    dvel = traj.dvel + jnp.cross(w_ib - w_prev, r) + jnp.cross(w_mid, jnp.cross(w_mid, r)) * dt[:, None]
    lla = traj.lla + jax.vmap(earth.ned_to_dlla)(C_nb @ r, traj.lla)
    v_n = traj.v_n + jnp.einsum("kij,kj->ki", C_nb, jnp.cross(w_eb, r))
    C0 = rot.dcm_from_quat(traj.q0)
    lla0 = traj.lla0 + earth.ned_to_dlla(C0 @ r, traj.lla0)
    v0 = traj.v0 + C0 @ jnp.cross(w_eb[0], r)
    return traj._replace(lla=lla, v_n=v_n, dvel=dvel, lla0=lla0, v0=v0)


def slip(traj: Trajectory, C_bo, u) -> Trajectory:
    """The trajectory of a car whose odometer point also moves sideways and up and down: the
    constraint noise that the filter's non-holonomic rows model (``odometer.nhc_sigma_m_per_s``;
    the draw is :func:`navjax.sim.sensors.slip_velocity`).  ``u`` (N + 1, 2) [m/s] is the lateral
    and vertical velocity in the vehicle frame o, row 0 at t0 and then at each sample, linear
    between them.  Kinematics (N, E, D; ``w = 2 w_ie + w_en``)::

        dv_b = C_bo [0, u_y, u_z],   dv_n = C_nb dv_b
        v_n += dv_n,   position += the trapezoid integral of dv_n
        dvel_i += C_bn(mid) (dv_n(t_i) - dv_n(t_(i-1)) + w x mean(dv_n) dt)

    (the specific force gains the rate of change of dv_n and its Coriolis term; the change of
    ``w_en`` and of gravity with it, below 1e-6 m/s^2, are left out).  Attitude, angle increments,
    ``speed`` (the wheels', along the vehicle axis) and ``dist`` are unchanged; ``u = 0`` returns
    the same values."""
    uo = jnp.concatenate([jnp.zeros_like(u[:, :1]), u], axis=1)  # (N + 1, 3) in the vehicle frame
    q = jnp.concatenate([traj.q0[None], traj.q_nb])  # t0, then each sample
    rotate = jax.vmap(rot.quat_rotate)  # quaternions, not (N, 3, 3) matrices: a 10-h drive's memory
    dv_n = rotate(q, uo @ jnp.asarray(C_bo).T)
    dt = jnp.diff(traj.t, prepend=2.0 * traj.t[0] - traj.t[1])
    mean = 0.5 * (dv_n[1:] + dv_n[:-1])
    lla = traj.lla + jax.vmap(earth.ned_to_dlla)(jnp.cumsum(mean * dt[:, None], axis=0), traj.lla)
    w = 2.0 * jax.vmap(earth.omega_ie_n)(traj.lla[:, 0]) + jax.vmap(earth.omega_en_n)(traj.lla, traj.v_n)
    x = dv_n[1:] - dv_n[:-1] + jnp.cross(w, mean) * dt[:, None]
    q_bn = jax.vmap(rot.quat_conj)(q)
    dvel = traj.dvel + 0.5 * (rotate(q_bn[1:], x) + rotate(q_bn[:-1], x))  # C_bn at the interval's middle
    return traj._replace(lla=lla, v_n=traj.v_n + dv_n[1:], dvel=dvel, v0=traj.v0 + dv_n[0])


def odometer_mounting(dpsi, dtheta):
    """``C_bo = Ry(dtheta) Rz(dpsi)`` (seed eq. 4): vehicle (odometer) frame o to IMU body b.

    Small-angle form (eq. 5): ``[[1, -dpsi, dtheta], [dpsi, 1, 0], [-dtheta, 0, 1]]``; the
    vehicle velocity in the body frame is ``C_bo [s, 0, 0] ~ s [1, dpsi, -dtheta]``.
    """
    c, s = jnp.cos(dtheta), jnp.sin(dtheta)
    Ry = jnp.array([[c, 0.0 * c, s], [0.0 * c, 1.0 + 0.0 * c, 0.0 * c], [-s, 0.0 * c, c]])
    c2, s2 = jnp.cos(dpsi), jnp.sin(dpsi)
    Rz = jnp.array([[c2, -s2, 0.0 * c2], [s2, c2, 0.0 * c2], [0.0 * c2, 0.0 * c2, 1.0 + 0.0 * c2]])
    return Ry @ Rz


def week_sow(t):
    """GPS week and seconds of week of GPS seconds ``t`` (numpy)."""
    t = np.asarray(t, dtype=np.float64)
    week = np.floor(t / 604800.0)
    return week, t - week * 604800.0


__all__ = ["Trajectory", "ideal_imu", "mount", "slip", "odometer_mounting", "compile_profile", "channels",
           "kinematics", "step_shape", "n_samples", "week_sow"]
