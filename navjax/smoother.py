"""Closed-loop error-state Rauch-Tung-Striebel smoother over the filter (docs/smoother.md).

The forward filter (navjax.filter, ``run(..., tape=True)``) keeps per epoch the two segments'
Phi, the covariance before and after each of the epoch's two updates and the updates'
increments (:class:`navjax.inputs.Tape`).  Every epoch has two *nodes*: ``a``, the odometer
sample (stage A's update), and ``b``, the epoch end (stage B's update, feedback, reset).  The
backward pass runs over that chain of nodes, j = ..., b_{k-1}, a_k, b_k, ...

RTS in correction form (Rauch, Tung & Striebel 1965; Groves 2013, *Principles of GNSS, Inertial,
and Multisensor Integrated Navigation Systems*, 2nd ed., ch. 3, Kalman smoothing).  With ``x+_j`` the filtered
estimate at node j, ``x-_{j+1} = Phi_{j+1} x+_j`` the prediction and ``u_{j+1} = x+_{j+1} -
x-_{j+1}`` the update's increment at node j+1, the smoothed estimate ``x^s_j = x+_j + d_j`` has
the correction

    C_j   = P+_j Phi_{j+1}^T (P-_{j+1})^-1                         (smoother gain)
    d_j   = C_j (d_{j+1} + u_{j+1}),          d_N = 0              (x^s_{j+1} - x-_{j+1} = d_{j+1} + u_{j+1})
    P^s_j = P+_j + C_j (P^s_{j+1} - P-_{j+1}) C_j^T,   P^s_N = P+_N

This form holds for the closed-loop error-state filter unchanged: the nominal trajectory already
holds x+ (the filter fed it back), so d is the smoothed error state *relative to the forward
posterior solution*.  At node b the error state was reset: x+_b = 0 relative to the corrected
nominal, the next node's prediction is x-_a = Phi_A 0 = 0 and u_a = dx_a (stage A's correction,
which the filter carries to the epoch end instead of feeding it back); at b,
x-_b = Phi_B dx_a and x+_b = Phi_B dx_a + dx_B, so u_b = dx_B, stage B's own increment.  The
shift of the coordinates at each reset (the error relative to the corrected nominal is the error
of the mechanized one minus the fed-back correction, a known constant) does not change a
covariance, so P^s is the covariance of d.

The smoothed navigation solution applies d_b to the forward one with the filter's feedback
convention (navjax.filter._feedback, navjax.states: dr = INS - truth): lla - dr, v - dv,
C_nb = exp([phi x]) C_nb_ins, the sensor-error estimates + their rows of d.

States a configuration switches off have zero rows and columns in P (and zero coupling in Phi):
the gain's solve runs on P- scaled to unit diagonal, with a unit diagonal put on the states whose
variance is zero, so those rows of C are exactly zero (Phi P+ has zero rows there) and no
pseudo-inverse is needed.  Both gains of an epoch are one stacked solve (one LAPACK call per
backward step).

Memory: the tape is 6 n x n matrices and 2 n-vectors per epoch (n = 20: 19.5 kB), a 3-h drive at
1-s epochs 211 MB, at 0.1-s epochs 2.1 GB; nothing is kept per IMU sample.  The backward scan
indexes the tape in place.  :func:`smooth_blocked` (what :func:`run_and_smooth` and ``navjax
smooth`` use beyond :data:`BLOCK` epochs) keeps only one block's tape: the forward pass stores the
filter's carry at each block start, the backward pass reruns each block's filter from it.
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
from navjax.epochs import pad_epochs, trim  # the smoother's blocks and the runner's buckets share the padding
from navjax import states as S
from navjax.rotations import euler_from_quat, quat_from_euler, quat_from_rotvec, quat_mul


class Smoothed(NamedTuple):
    """The smoothed solution at every epoch end (the filter's epochs, after the update)."""

    t: jnp.ndarray  # (nb,)
    lla: jnp.ndarray  # (nb, 3)
    v_n: jnp.ndarray  # (nb, 3)
    rpy: jnp.ndarray  # (nb, 3)
    sigma: jnp.ndarray  # (nb, n) smoothed state standard deviations
    P_nav: jnp.ndarray  # (nb, 9, 9) smoothed covariance of position, velocity, attitude
    sensor_est: jnp.ndarray  # (nb, n - 9) smoothed sensor-error estimates (the order of EpochOut.sensor_est)
    dx: jnp.ndarray  # (nb, n) the smoothed correction d of the forward posterior solution


def gains(P_post, Phi, P_prior):
    """RTS gains ``C = P+ Phi^T (P-)^-1`` of a stack (leading axes) in one solve: ``C^T = D^-1
    A^-1 D^-1 Phi P+`` with ``A = D^-1 P- D^-1`` (unit diagonal; a state of zero variance gets a
    unit diagonal, so its rows of C are zero)."""
    d = jnp.diagonal(P_prior, axis1=-2, axis2=-1)
    zero = ~(d > 0)
    s = jnp.where(zero, 1.0, jnp.sqrt(jnp.where(zero, 1.0, d)))
    A = P_prior / (s[..., :, None] * s[..., None, :]) + zero[..., :, None] * jnp.eye(d.shape[-1], dtype=d.dtype)
    B = jnp.matmul(Phi, P_post) / s[..., :, None]
    Ct = jnp.linalg.solve(A, B) / s[..., :, None]
    return jnp.swapaxes(Ct, -1, -2)


def rts_step(d_next, Ps_next, P_post, C, P_prior_next, u_next):
    """One backward step: ``d_j = C (d_{j+1} + u_{j+1})``, ``P^s_j = P+_j + C (P^s_{j+1} -
    P-_{j+1}) C^T`` (module docstring)."""
    d = C @ (d_next + u_next)
    Ps = P_post + C @ (Ps_next - P_prior_next) @ C.T
    return d, 0.5 * (Ps + Ps.T)


def rts(P_post, Phi, P_prior, u):
    """The RTS correction form over a chain of N nodes (any linear-Gaussian filter).

    Args:
      P_post: (N, n, n) filtered covariance at each node.
      Phi: (N, n, n) ``Phi[j]`` the transition from node j-1 into node j (``Phi[0]`` unused).
      P_prior: (N, n, n) predicted covariance at node j (``P_prior[0]`` unused).
      u: (N, n) the update's increment at node j, ``x+_j - Phi_j x+_{j-1}`` (``u[0]`` unused).
    Returns:
      d (N, n), the smoothed minus the filtered estimate, and the smoothed covariance (N, n, n).
    """
    N = P_post.shape[0]

    def body(carry, j):
        d_next, Ps_next = carry
        C = gains(P_post[j][None], Phi[j + 1][None], P_prior[j + 1][None])[0]
        d, Ps = rts_step(d_next, Ps_next, P_post[j], C, P_prior[j + 1], u[j + 1])
        return (d, Ps), (d, Ps)

    init = (jnp.zeros_like(u[-1]), P_post[-1])
    _, (d, Ps) = jax.lax.scan(body, init, jnp.arange(N - 1), reverse=True)
    return jnp.concatenate([d, init[0][None]]), jnp.concatenate([Ps, init[1][None]])


def smooth_tape(tape: inputs.Tape):
    """The backward pass over the filter's epochs (two nodes each, module docstring): the
    smoothed correction d (nb, n) at every epoch end, its sigma (nb, n) and its position,
    velocity and attitude covariance (nb, 9, 9)."""
    nb = tape.dx.shape[0]

    def body(carry, k):
        d_b, Ps_b = carry  # at node b_k
        Pa_post, Pa_prior, Pb_prior = tape.P_post[k, 0], tape.P_prior[k, 0], tape.P_prior[k, 1]
        P_prev = tape.P_post[k - 1, 1]
        C = gains(jnp.stack([Pa_post, P_prev]), tape.Phi[k, ::-1], jnp.stack([Pb_prior, Pa_prior]))
        d_a, Ps_a = rts_step(d_b, Ps_b, Pa_post, C[0], Pb_prior, tape.dx[k, 1])  # node a_k
        d, Ps = rts_step(d_a, Ps_a, P_prev, C[1], Pa_prior, tape.dx[k, 0])  # node b_{k-1}
        return (d, Ps), _emit(d, Ps)

    P_last = tape.P_post[nb - 1, 1]
    init = (jnp.zeros_like(tape.dx[nb - 1, 1]), P_last)
    _, outs = jax.lax.scan(body, init, jnp.arange(1, nb), reverse=True)
    last = _emit(*init)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), outs, last)


def _emit(d, Ps):
    return d, jnp.sqrt(jnp.maximum(jnp.diagonal(Ps), 0.0)), Ps[S.NAV, S.NAV]


def apply_correction(lla, v_n, rpy, sensor_est, d):
    """The forward solution corrected by the smoothed error state d, with the filter's feedback
    convention (navjax.filter._feedback): lla - dr, v - dv, exp([phi x]) C_nb, estimates + d."""
    lla_s = lla - jax.vmap(earth.ned_to_dlla)(d[:, S.POS], lla)
    v_s = v_n - d[:, S.VEL]

    def att(r, phi):
        q = quat_mul(quat_from_rotvec(phi), quat_from_euler(r))
        return euler_from_quat(q / jnp.linalg.norm(q))

    rpy_s = jax.vmap(att)(rpy, d[:, S.ATT])
    return lla_s, v_s, rpy_s, sensor_est + d[:, S.BA.start:]


def smooth(result: inputs.Result) -> Smoothed:
    """The smoothed solution of a filter run made with ``tape=True`` (pure, jit- and
    differentiable: a backward ``lax.scan``; no second filter pass)."""
    if result.tape is None:
        raise ValueError("the filter Result has no tape: run the filter with tape=True "
                         "(navjax.filter.run, navjax.smoother.run_with_tape)")
    out = result.epochs
    d, sigma, P_nav = smooth_tape(result.tape)
    lla, v, rpy, est = apply_correction(out.lla, out.v_n, out.rpy, out.sensor_est, d)
    return Smoothed(out.t, lla, v, rpy, sigma, P_nav, est, d)


def as_epochs(sm: Smoothed, out: inputs.EpochOut) -> inputs.EpochOut:
    """The filter's EpochOut with its solution replaced by the smoothed one (position, velocity,
    attitude, sigma, covariance, sensor estimates; the "prior" fields too, so the outage metrics
    of navjax.metrics read the smoothed error at the outage end)."""
    return out._replace(lla=sm.lla, lla_prior=sm.lla, v_n=sm.v_n, rpy=sm.rpy, sigma=sm.sigma,
                        sigma_pos_prior=sm.sigma[..., :3], P_pos_prior=sm.P_nav[..., :3, :3],
                        P_nav=sm.P_nav, sensor_est=sm.sensor_est)


_run_tape = jax.jit(partial(flt.run, tape=True, checkpoint=False, likelihood_terms=False),
                    static_argnames=("layout",))
_smooth_jit = jax.jit(smooth)


def run_with_tape(prep, params, config: str = "full", outages=(), gating="default") -> inputs.Result:
    """navjax.runner.run with the tape (``gating``: the gate probability, None off, default the runner's);
    like it, the epochs run padded to their bucket and the per-epoch outputs and the tape come back
    cut to the real epochs, as NumPy arrays."""
    from navjax import runner

    res, nb = _run_tape_padded(prep, params, config, outages, gating)
    return runner.trim_result(res, nb)


def _run_tape_padded(prep, params, config, outages, gating, pad: bool = True):
    """The filter with its tape over the epochs padded to their bucket (navjax.epochs.bucket):
    ``(Result of the padded epochs, the real epoch count)``."""
    from navjax import runner

    gating = runner.GATE_PROB if gating == "default" else gating
    layout = noisemap.layout_for(params)
    noise = noisemap.noise_from_params(params, layout)
    epochs, nb = runner.padded(prep.epochs, pad)
    res = _run_tape(epochs, prep.start, noise, inputs.aiding(config, layout), runner.outage_array(outages),
                    runner.gate_thresholds(gating), layout=layout)
    return res, nb


def run_and_smooth(prep, params, config: str = "full", outages=(), gating="default", block: int | None = None,
                   *, pad: bool = True):
    """The filter with its tape, then the smoother: ``(Result without the tape, Smoothed)``
    (the tape is dropped once used: it is the large part; NumPy per-epoch arrays).  A drive of
    more than ``block`` epochs (default :data:`BLOCK`) is done in blocks (:func:`smooth_blocked`,
    the same numbers in bounded memory).  Otherwise both passes run over the epochs padded to
    their bucket (navjax.epochs.bucket, ``pad=False``: as they are): the empty epochs at the end
    pass the last real epoch's state and covariance back unchanged (d = 0, P^s = P+), and the
    outputs are cut to the real epochs after the smoother."""
    from navjax import runner

    block = BLOCK if block is None else block
    if int(prep.epochs.t_end.shape[0]) > block:
        return smooth_blocked(prep, params, config, outages, gating, block=block)
    res, nb = _run_tape_padded(prep, params, config, outages, gating, pad)
    sm = _smooth_jit(res)
    jax.block_until_ready(sm)
    return runner.trim_result(res._replace(tape=None), nb), trim(sm, nb)


# --- blocked: the same smoother in bounded memory (a long drive, short epochs) -------------------

BLOCK = 2048  # epochs per block: a tape of 40 MB (n = 20)


@partial(jax.jit, static_argnames=("layout",))
def _block_forward(carry, blk, start, noise, aid, outages, gate, *, layout):
    """The filter over one block of epochs from ``carry``, with the tape (navjax.filter's epoch)."""
    body = partial(flt._epoch, start=start, noise=noise, aid=aid, outages=outages, gate_chi2=gate,  # noqa: SLF001
                   layout=layout, tape=True)
    return jax.lax.scan(body, carry, blk)


@jax.jit
def _block_backward(tape: inputs.Tape, P_before, init):
    """The backward pass over one block (:func:`smooth_tape`'s step), ``P_before`` the posterior
    P of the epoch before the block, ``init`` (d, P^s) at the block's last epoch end.  Returns
    (d, P^s) at the epoch end before the block and the outputs for the epochs ``[-1, B - 1)`` of
    the block (the step into epoch k emits epoch k - 1)."""
    B = tape.dx.shape[0]

    def body(carry, k):
        d_b, Ps_b = carry
        Pa_post, Pa_prior, Pb_prior = tape.P_post[k, 0], tape.P_prior[k, 0], tape.P_prior[k, 1]
        P_prev = jnp.where(k > 0, tape.P_post[jnp.maximum(k - 1, 0), 1], P_before)
        C = gains(jnp.stack([Pa_post, P_prev]), tape.Phi[k, ::-1], jnp.stack([Pb_prior, Pa_prior]))
        d_a, Ps_a = rts_step(d_b, Ps_b, Pa_post, C[0], Pb_prior, tape.dx[k, 1])
        d, Ps = rts_step(d_a, Ps_a, P_prev, C[1], Pa_prior, tape.dx[k, 0])
        return (d, Ps), _emit(d, Ps)

    return jax.lax.scan(body, init, jnp.arange(B), reverse=True)


def smooth_blocked(prep, params, config: str = "full", outages=(), gating="default", block: int = BLOCK):
    """Filter and smoother in blocks of ``block`` epochs, the same numbers as
    :func:`run_and_smooth` in bounded memory: the forward pass keeps the filter's outputs and the
    carry at each block start; the backward pass reruns each block's filter from its carry to
    get its tape (the filter runs twice) and smooths it.  Returns ``(Result without the tape,
    Smoothed)``, NumPy.  Not for differentiation (a Python loop over blocks; use :func:`smooth`)."""
    from navjax import runner

    g = runner.GATE_PROB if gating == "default" else gating
    layout = noisemap.layout_for(params)
    noise = noisemap.noise_from_params(params, layout)
    aid = inputs.aiding(config, layout)
    ow, gate = runner.outage_array(outages), runner.gate_thresholds(g)
    n = int(prep.epochs.t_end.shape[0])
    nblk = -(-n // block)
    ep = pad_epochs(jax.device_get(prep.epochs), nblk * block)
    blk = lambda b: jax.tree_util.tree_map(lambda x: x[b * block:(b + 1) * block], ep)  # noqa: E731
    carry = flt.initial_carry(prep.start, noise, aid)
    carries, out = [], None
    for b in range(nblk):
        carries.append(carry)
        carry, (o, _) = _block_forward(carry, blk(b), prep.start, noise, aid, ow, gate, layout=layout)
        o = jax.tree_util.tree_map(np.asarray, o)
        if out is None:  # the filter's outputs, filled block by block (no second copy)
            out = jax.tree_util.tree_map(lambda x: np.empty((nblk * block,) + x.shape[1:], x.dtype), o)
        for dst, src in zip(out, o):
            dst[b * block:(b + 1) * block] = src
        del o
    final = carry
    out = jax.tree_util.tree_map(lambda x: x[:n], out)
    nn = layout.n
    d, sigma, P_nav = np.zeros((nblk * block, nn)), np.zeros((nblk * block, nn)), np.zeros((nblk * block, 9, 9))
    state = (jnp.zeros(nn), final.P)  # the padded epochs pass the last real epoch's values through
    for b in reversed(range(nblk)):
        _, (_, tape) = _block_forward(carries[b], blk(b), prep.start, noise, aid, ow, gate, layout=layout)
        state, (d_b, s_b, P_b) = _block_backward(tape, carries[b].P, state)
        del tape
        lo = b * block
        sl = slice(lo - 1, lo + block - 1) if b > 0 else slice(0, block - 1)
        cut = 0 if b > 0 else 1  # epoch -1, the start, is not an output
        d[sl], sigma[sl], P_nav[sl] = (np.asarray(x)[cut:] for x in (d_b, s_b, P_b))
    d[nblk * block - 1], sigma[nblk * block - 1] = 0.0, np.sqrt(np.maximum(np.diagonal(np.asarray(final.P)), 0.0))
    P_nav[nblk * block - 1] = np.asarray(final.P)[S.NAV, S.NAV]
    d, sigma, P_nav = d[:n], sigma[:n], P_nav[:n]
    lla, v, rpy, est = (np.asarray(x) for x in _apply_jit(out.lla, out.v_n, out.rpy, out.sensor_est, jnp.asarray(d)))
    res = inputs.Result(out, np.asarray(final.loglik), np.asarray(final.n_rows), jax.device_get(final))
    return res, Smoothed(out.t, lla, v, rpy, sigma, P_nav, est, d)


_apply_jit = jax.jit(apply_correction)
