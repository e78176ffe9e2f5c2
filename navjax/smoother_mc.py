"""Monte Carlo of the smoother on simulated windows (navjax.mc's runs, smoothed): the
smoothed NEES of position, velocity and attitude and the errors inside an outage, per run.

A run is navjax.mc's window (``pre`` s aided, a GNSS outage of ``length`` s, ``post`` s
aided after it), filtered with its tape and smoothed (navjax.smoother).  The filter runs are one
vmapped program, the smoother another (one batched LAPACK call per backward step).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import earth
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import mc
from navjax import smoother as sm
from navjax import states as S
from navjax.rotations import quat_conj, quat_from_euler, quat_mul, rotvec_from_quat


class SmoothRun(NamedTuple):
    """Per run: errors at every epoch end (filtered and smoothed) and the smoothed NEES."""

    e_filt: jnp.ndarray  # (nb, 3) filtered position error after the update, NED [m]
    e_prior: jnp.ndarray  # (nb, 3) filtered position error before the update (the outage-end drift)
    e_smooth: jnp.ndarray  # (nb, 3) smoothed position error
    nees: jnp.ndarray  # (nb, 3) smoothed NEES of position, velocity, attitude (3 dof each)
    nees_filt: jnp.ndarray  # (nb, 3) the filtered NEES, the same way
    scale_err: jnp.ndarray  # (nb, 2) smoothed estimate minus truth of K_xo and K_zb (seed eq. 2, 9)
    scale_sigma: jnp.ndarray  # (nb, 2) their smoothed sigma
    faults: jnp.ndarray  # ()


def _errors(lla, v, rpy, P_nav, traj, K):
    truth_lla, truth_v, truth_q = traj.lla[K - 1 :: K], traj.v_n[K - 1 :: K], traj.q_nb[K - 1 :: K]
    e = jax.vmap(earth.dlla_to_ned)(lla - truth_lla, truth_lla)
    dv = v - truth_v
    # C_true C_ins^T = exp([phi x]) (navjax.states: C_ins = (I - [phi x]) C_true)
    phi = jax.vmap(lambda qt, r: rotvec_from_quat(quat_mul(qt, quat_conj(quat_from_euler(r)))))(truth_q, rpy)
    nees = jax.vmap(lambda a, b, c, P: jnp.stack([mc.nees(x, P[3 * i:3 * i + 3, 3 * i:3 * i + 3])
                                                  for i, x in enumerate((a, b, c))]))(e, dv, phi, P_nav)
    return e, nees


@partial(jax.jit, static_argnames=("win", "lever_arm"))
def _filter_runs(vehicle, p, noise, aid, gate, keys, i0s, *, win, lever_arm=(0.0, 0.0, 0.0)):
    def one(key, i0):
        k_sim, k_start = jax.random.split(key)
        traj, imu, g, o, b = mc.simulate_window(vehicle, p, k_sim, i0, win, lever_arm)
        ep, h0, h0_sigma = mc.window_epochs(traj, imu, g, o, b, win, h0_epochs=win.pre - 1)
        nav0 = mc._perturbed_start(k_start, traj.lla0, traj.v0, traj.q0, noise.P0_diag)
        start = inputs.Start(nav0, h0, jnp.asarray(lever_arm, dtype=jnp.float64), h0_sigma)
        t_out = traj.t[0] - 1.0 / win.imu_rate_hz + win.pre
        outages = jnp.full((4, 2), jnp.inf).at[0].set(jnp.stack([t_out, t_out + win.length]))
        res = flt.run(ep, start, noise, aid, outages, gate, checkpoint=False, tape=True)
        return res, traj, jnp.stack([o.K_xo, b.K_zb], axis=1)

    return jax.vmap(one)(keys, i0s)


# the scale factors K_xo and K_zb: their columns of sigma and of the sensor estimates
_SCALE_STATES = jnp.array([S.ODO.start, S.K_ZB])


@partial(jax.jit, static_argnames=("K",))
def _smooth_runs(res, traj, scale_true, *, K):
    def one(r, tr, k_true):
        s = sm.smooth(r)
        out = r.epochs
        e_s, nees = _errors(s.lla, s.v_n, s.rpy, s.P_nav, tr, K)
        e_f, nees_f = _errors(out.lla, out.v_n, out.rpy, out.P_nav, tr, K)
        tl = tr.lla[K - 1 :: K]
        e_p = jax.vmap(earth.dlla_to_ned)(out.lla_prior - tl, tl)
        k_err = s.sensor_est[:, _SCALE_STATES - S.BA.start] - k_true
        return SmoothRun(e_f, e_p, e_s, nees, nees_f, k_err, s.sigma[:, _SCALE_STATES], jnp.sum(out.fault != 0))

    return jax.vmap(one)(res, traj, scale_true)


def run_smoothed(vehicle, p_true, p_filter, keys, outage_starts_s, config: str, win: mc.Window, *, gate,
                 chunk: int = 20) -> SmoothRun:
    """``len(keys)`` smoothed Monte Carlo runs (NumPy, leading axis runs), in chunks; the outage of
    run i starts at ``outage_starts_s[i]`` (profile time, whole seconds) and lasts ``win.length``."""
    layout = noisemap.layout_for(p_filter)
    noise = noisemap.noise_from_params(p_filter, layout)
    aid = inputs.aiding(config, layout)
    starts = np.asarray(outage_starts_s, dtype=np.float64)
    i0 = np.round((starts - win.pre) * win.imu_rate_hz).astype(np.int32)
    if np.any(i0 < 1) or np.any(i0 + win.samples > vehicle.t.shape[0]):
        raise ValueError("an outage window does not fit inside the simulated profile")
    keys = np.asarray(keys)
    outs = []
    for a in range(0, len(keys), chunk):
        sel = np.arange(a, min(len(keys), a + chunk))
        sel = np.concatenate([sel, np.full(chunk - len(sel), sel[-1])])
        res, traj, k_true = _filter_runs(vehicle, p_true, noise, aid, gate, jnp.asarray(keys[sel]), jnp.asarray(i0[sel]),
                                         win=win)
        jax.block_until_ready(res)
        m = _smooth_runs(res, traj, k_true, K=win.K)
        outs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: min(chunk, len(keys) - a)], m))
        del res, traj
    return jax.tree_util.tree_map(lambda *x: np.concatenate(x), *outs)
