"""The optimizer loop: optax Adam (decaying step, gradient clipping), L-BFGS, or Fisher scoring.

Fisher scoring (``optimizer="fisher"``) is the classic method for variance parameters: a
Levenberg-damped Newton step on the log-posterior with the expected Fisher information, both
from one forward-mode pass (tuning.loss.score_and_fisher), with a backtracking line search.  It
converges in a handful of iterations where Adam needs a hundred gradient steps.

Bounds: with ``bounds=(lower, upper)`` (ln-bounds, tuning.parameters.FitSpec) every optimizer
keeps ``u`` in that box.  The start is clipped into it, Adam's and L-BFGS's proposals are
projected (clipped) into it (L-BFGS's line search sees the projected loss), and Fisher scoring
solves its Newton system over the free coordinates only: a coordinate on a bound whose score
points outward is held there (projected Newton), and the Newton decrement that stops it is that
of the free coordinates.  The gradient-norm stop of Adam / L-BFGS uses the projected gradient.

Each step proposes ``u + scale * update``.  A proposal whose loss (or gradient) is not finite is
rejected: ``u`` stays, and ``scale`` is halved, so the parameters never become NaN.  The loop
stops when the relative loss change stays below ``rtol`` for ``patience`` steps, when the
gradient norm falls below ``gtol``, or after ``steps`` steps.  A checkpoint (u, optimizer state,
history) is written atomically every ``checkpoint_every`` steps and on interruption, so a killed
fit resumes where it was.
"""

from __future__ import annotations

import pickle
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from navjax.io.atomic import atomic_path


class Options(NamedTuple):
    optimizer: str = "adam"  # "adam" | "lbfgs" | "fisher"
    steps: int = 200
    learning_rate: float = 0.05  # Adam, in log-parameter units
    decay: float = 0.1  # Adam learning-rate factor at the last step (exponential decay)
    clip: float = 1.0  # global gradient-norm clip (Adam)
    rtol: float = 1e-6
    gtol: float = 1e-5
    patience: int = 5
    decrement_tol: float = 0.05  # Fisher scoring: stop when < 0.05 nats of log-likelihood remain
    checkpoint: str | None = None
    checkpoint_every: int = 5


class History(NamedTuple):
    loss: list
    grad_norm: list
    u: list  # parameter path, one array per accepted step
    rejected: int


class FitOutput(NamedTuple):
    u: np.ndarray
    initial_loss: float
    final_loss: float
    iterations: int
    converged: bool
    reason: str
    history: History
    wall_s: float
    newton_decrement: float | None = None  # Fisher scoring: nats a full Newton step would still gain


def make_optimizer(opt: Options):
    if opt.optimizer == "adam":
        sched = optax.exponential_decay(opt.learning_rate, max(opt.steps, 1), opt.decay)
        return optax.chain(optax.clip_by_global_norm(opt.clip), optax.adam(sched))
    if opt.optimizer == "lbfgs":
        return optax.lbfgs()
    raise ValueError(f"unknown optimizer {opt.optimizer!r} (adam, lbfgs or fisher)")


def _save(path, state: dict) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump(jax.tree_util.tree_map(np.asarray, state), f)


def load_checkpoint(path) -> dict:
    with open(path, "rb") as f:
        return pickle.load(f)


def _box(bounds, n):
    """(lower, upper) as float arrays; +-inf without bounds."""
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo, hi = (np.broadcast_to(np.asarray(b, dtype=np.float64), (n,)) for b in bounds)
    return lo, hi


def _pinned(u, lo, hi, descent):
    """Coordinates on a bound that the descent direction ``descent`` pushes out of the box."""
    return ((u <= lo) & (descent < 0)) | ((u >= hi) & (descent > 0))


def minimize_fisher(value: Callable, score_and_fisher: Callable, u0, opt: Options, *,
                    progress: Callable | None = None, max_step: float = 1.0, bounds=None) -> FitOutput:
    """Fisher scoring with Levenberg damping; each coordinate moves at most ``max_step`` in ln;
    ``bounds`` (lower, upper) keep u in a box (module docstring)."""
    t0 = time.perf_counter()
    u = np.asarray(u0, dtype=np.float64)
    lo, hi = _box(bounds, u.shape[0])
    u = np.clip(u, lo, hi)
    loss = float(value(u))
    if not np.isfinite(loss):
        raise FloatingPointError("the loss is not finite at the initial parameters")
    hist = History([loss], [], [u.copy()], 0)
    lam, small, reason, k, remaining = 1e-3, 0, "max_steps", 0, None
    for k in range(opt.steps):
        s, info = (np.asarray(x) for x in score_and_fisher(u))
        hist.grad_norm.append(float(np.linalg.norm(s)))
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(info))):
            reason = "no_finite_step"
            break
        # a coordinate on a bound whose score points outward is held there; the rest is free
        free = ~_pinned(u, lo, hi, s)
        sf, info_f = s[free], info[np.ix_(free, free)]
        # the Newton decrement: the log-likelihood a full Newton step from here would still
        # gain, 1/2 s^T I^-1 s [nats] (pseudo-inverse: flat directions have no score either)
        remaining = 0.5 * float(sf @ np.linalg.pinv(info_f, rcond=1e-12, hermitian=True) @ sf) if sf.size else 0.0
        if remaining < opt.decrement_tol:
            reason = "newton_decrement"
            break
        d = np.diag(info_f).copy()
        d = d + 1e-9 * max(float(d.max()), 1e-300)
        accepted = False
        for _ in range(12):
            step = np.zeros_like(u)
            step[free] = np.clip(np.linalg.solve(info_f + lam * np.diag(d), sf), -max_step, max_step)
            u_try = np.clip(u + step, lo, hi)
            l_new = float(value(u_try))
            if np.isfinite(l_new) and l_new <= loss:
                accepted = True
                break
            hist = hist._replace(rejected=hist.rejected + 1)
            lam *= 4.0
        if not accepted:
            reason = "no_descent"
            break
        rel = abs(l_new - loss) / max(abs(loss), 1.0)
        u, loss = u_try, l_new
        lam = max(lam / 3.0, 1e-6)
        hist.loss.append(loss)
        hist.u.append(u.copy())
        if progress:
            progress(k + 1, loss, hist.grad_norm[-1])
        small = small + 1 if rel < opt.rtol else 0
        if small >= 2:
            reason = "relative_loss_change"
            break
    converged = reason in ("relative_loss_change", "newton_decrement")
    return FitOutput(u, hist.loss[0], loss, len(hist.loss) - 1, converged, reason, hist, time.perf_counter() - t0,
                     remaining)


def minimize(value_and_grad: Callable, value: Callable, u0, opt: Options, *, resume: dict | None = None,
             progress: Callable | None = None, bounds=None) -> FitOutput:
    """Minimize ``value(u)`` from ``u0`` within ``bounds`` (module docstring for the rules)."""
    t0 = time.perf_counter()
    tx = make_optimizer(opt)
    lo, hi = (jnp.asarray(b) for b in _box(bounds, np.shape(u0)[0]))
    u = jnp.clip(jnp.asarray(u0, dtype=jnp.float64), lo, hi)
    if bounds is not None:  # the line search of L-BFGS sees the loss of the projected point
        value = (lambda f: lambda v: f(jnp.clip(v, lo, hi)))(value)
    state = tx.init(u)
    hist = History([], [], [], 0)
    scale, step0 = 1.0, 0
    if resume is not None:
        u = jnp.asarray(resume["u"])
        state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state),
                                             [jnp.asarray(x) for x in resume["opt_leaves"]])
        hist = History(list(resume["loss"]), list(resume["grad_norm"]), [np.asarray(x) for x in resume["u_path"]],
                       int(resume["rejected"]))
        scale, step0 = float(resume["scale"]), int(resume["step"])
    loss, g = value_and_grad(u)
    if not (np.isfinite(float(loss)) and np.all(np.isfinite(np.asarray(g)))):
        raise FloatingPointError("the loss is not finite at the initial parameters")
    initial = hist.loss[0] if hist.loss else float(loss)
    if not hist.loss:
        hist.loss.append(float(loss))
        hist.grad_norm.append(float(jnp.linalg.norm(g)))
        hist.u.append(np.asarray(u))
    small, reason, k = 0, "max_steps", step0

    def checkpoint(step):
        if opt.checkpoint:
            _save(opt.checkpoint, {
                "u": u, "opt_leaves": jax.tree_util.tree_leaves(state), "loss": hist.loss,
                "grad_norm": hist.grad_norm, "u_path": hist.u, "rejected": hist.rejected,
                "scale": scale, "step": step,
            })

    try:
        for k in range(step0, opt.steps):
            if float(jnp.linalg.norm(jnp.where(_pinned(u, lo, hi, -g), 0.0, g))) < opt.gtol:
                reason = "gradient_norm"
                break
            if opt.optimizer == "lbfgs":
                updates, new_state = tx.update(g, state, u, value=loss, grad=g, value_fn=value)
            else:
                updates, new_state = tx.update(g, state, u)
            u_new = jnp.clip(u + scale * updates, lo, hi)
            l_new, g_new = value_and_grad(u_new)
            if not (np.isfinite(float(l_new)) and np.all(np.isfinite(np.asarray(g_new)))):
                scale *= 0.5
                hist = hist._replace(rejected=hist.rejected + 1)
                if scale < 1e-6:
                    reason = "no_finite_step"
                    break
                continue
            rel = abs(float(l_new) - float(loss)) / max(abs(float(loss)), 1.0)
            u, state, loss, g = u_new, new_state, l_new, g_new
            hist.loss.append(float(loss))
            hist.grad_norm.append(float(jnp.linalg.norm(g)))
            hist.u.append(np.asarray(u))
            if progress:
                progress(k + 1, float(loss), float(jnp.linalg.norm(g)))
            small = small + 1 if rel < opt.rtol else 0
            if small >= opt.patience:
                reason = "relative_loss_change"
                k += 1
                break
            if (k + 1) % opt.checkpoint_every == 0:
                checkpoint(k + 1)
        else:
            k = opt.steps
    except KeyboardInterrupt:
        checkpoint(k)
        raise
    checkpoint(k)
    converged = reason in ("gradient_norm", "relative_loss_change")
    return FitOutput(np.asarray(u), initial, float(loss), len(hist.loss) - 1, converged, reason, hist,
                     time.perf_counter() - t0)
