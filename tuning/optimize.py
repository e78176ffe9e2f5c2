"""The optimizer loop: optax Adam (decaying step, gradient clipping), L-BFGS, or Fisher scoring.

Fisher scoring (``optimizer="fisher"``) is the classic method for variance parameters: a
Levenberg-damped Newton step on the log-posterior with the expected Fisher information, both
from one forward-mode pass (tuning.loss.score_and_fisher), with a backtracking line search.  It
converges in a handful of iterations where Adam needs a hundred gradient steps.  Its update is
an optax transformation (:func:`fisher_scoring`) that takes the information as an extra
argument; :func:`minimize_fisher` is the loop that computes it.

Bounds: with ``bounds=(lower, upper)`` (ln-bounds, tuning.parameters.FitSpec) every optimizer
keeps ``u`` in that box.  The start is clipped into it, Adam's and L-BFGS's proposals are
projected (clipped) into it (L-BFGS's line search sees the projected loss), and Fisher scoring
solves its Newton system over the free coordinates only: a coordinate on a bound whose score
points outward is held there (projected Newton), and the Newton decrement that stops it is that
of the free coordinates.  The gradient-norm stop of Adam / L-BFGS uses the projected gradient.

Each step proposes ``u + scale * update``.  A proposal whose loss (or gradient) is not finite is
rejected: ``u`` stays, and ``scale`` is halved, so the parameters never become NaN.  The loop
stops when the relative loss change stays below ``rtol`` for ``patience`` steps, when the
gradient norm falls below ``gtol``, or after ``steps`` steps.

Checkpoints.  With ``Options.checkpoint`` a checkpoint is written atomically every
``checkpoint_every`` steps (Adam, L-BFGS) or after every step (Fisher scoring, whose steps are
expensive), on Ctrl-C, and at the end; a killed fit resumes from it to the same result, bit for
bit, as a fit that was never interrupted.  The checkpoint is data, never code: an ``.npz``
(read with ``allow_pickle=False``) holding ``u``, the optimizer state's leaves (its tree structure
is rebuilt from ``optimizer.init(u0)`` on resume and every leaf's shape and dtype checked), the
history, the loop's counters, and a JSON ``meta`` with the fit's identity (fitted keys,
configuration, freeze list, optimizer, drives, ...: :func:`check_identity`), so resuming another
fit is a one-line error that names what differs.
"""

from __future__ import annotations

import json
import time
import zipfile
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from navjax.errors import NavjaxError
from navjax.io.atomic import atomic_path


class Options(NamedTuple):
    optimizer: str | optax.GradientTransformation = "adam"  # "adam" | "lbfgs" | "fisher" | an optax transformation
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


def optimizer_name(optimizer) -> str:
    """How an optimizer is named in reports and checkpoints: the preset's name, or ``optax`` for a
    transformation passed in."""
    if isinstance(optimizer, FisherScoring):
        return "fisher"
    return optimizer if isinstance(optimizer, str) else "optax"


def is_fisher(optimizer) -> bool:
    """Whether ``optimizer`` is Fisher scoring: the preset ``"fisher"`` or a :func:`fisher_scoring`
    transformation (both run in :func:`minimize_fisher`, which computes the information)."""
    return optimizer == "fisher" if isinstance(optimizer, str) else isinstance(optimizer, FisherScoring)


PRESETS = ("fisher", "adam", "lbfgs")


def check_optimizer(optimizer) -> None:
    """Raise a NavjaxError (field ``optimizer``) unless ``optimizer`` is a preset's name or an
    optax transformation (an ``init`` and an ``update``)."""
    if isinstance(optimizer, str):
        if optimizer not in PRESETS:
            raise NavjaxError(f"unknown optimizer {optimizer!r}: {', '.join(PRESETS)} or an optax GradientTransformation",
                              field="optimizer")
    elif not (callable(getattr(optimizer, "init", None)) and callable(getattr(optimizer, "update", None))):
        raise NavjaxError(f"optimizer must be {', '.join(PRESETS)} or an optax GradientTransformation, not "
                          f"{type(optimizer).__name__}", field="optimizer")


def make_optimizer(opt: Options):
    """The optax transformation of ``opt.optimizer``: a preset by name (Adam with gradient-norm
    clipping and an exponentially decaying step, or L-BFGS), or the transformation itself when
    one is passed in (``Options(optimizer=optax.adam(1e-2))``; a
    ``GradientTransformationExtraArgs`` gets ``value``, ``grad`` and ``value_fn``, as optax's
    line searches need).  Fisher scoring (:func:`fisher_scoring`) needs the information, which
    :func:`minimize_fisher` computes for it."""
    check_optimizer(opt.optimizer)
    if not isinstance(opt.optimizer, str):
        return opt.optimizer
    if opt.optimizer == "adam":
        sched = optax.exponential_decay(opt.learning_rate, max(opt.steps, 1), opt.decay)
        return optax.chain(optax.clip_by_global_norm(opt.clip), optax.adam(sched))
    if opt.optimizer == "lbfgs":
        return optax.lbfgs()
    raise ValueError(f"unknown optimizer {opt.optimizer!r} (adam, lbfgs or fisher)")


# ------------------------------------------------------------------------------------ checkpoints

CHECKPOINT_FORMAT = "navjax-fit-checkpoint"
CHECKPOINT_VERSION = 1
_META_INT = ("step", "small", "rejected", "n_leaves")
# how each identity field is named in messages (the navjax fit option that sets it)
IDENTITY_LABELS = {"keys": "fitted keys", "config": "--config", "freeze": "--freeze", "optimizer": "--optimizer",
                   "drives": "drives", "init": "--init", "gating": "--no-gating", "prior_sigma": "--prior-sigma",
                   "outages": "--outage-protocol/--settle"}


def _save(path, *, optimizer: str, identity, u, hist: History, step: int, small: int, scale: float = 1.0,
          lam: float = 0.0, remaining=None, leaves=()) -> None:
    """Write a checkpoint (module docstring) atomically."""
    meta = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "optimizer": optimizer,
            "identity": identity, "step": int(step), "small": int(small), "rejected": int(hist.rejected),
            "n_leaves": len(leaves)}
    arrays = {
        "u": np.asarray(u, dtype=np.float64),
        "loss": np.asarray(hist.loss, dtype=np.float64),
        "grad_norm": np.asarray(hist.grad_norm, dtype=np.float64),
        "u_path": np.asarray(hist.u, dtype=np.float64).reshape(len(hist.u), -1),
        "scalars": np.array([scale, lam, np.nan if remaining is None else remaining], dtype=np.float64),
    }
    arrays.update({f"leaf_{i}": np.asarray(x) for i, x in enumerate(leaves)})
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)


def _bad(path, why: str):
    return NavjaxError(f"not a usable navjax fit checkpoint: {why}", path=path)


def load_checkpoint(path) -> dict:
    """Read and check a checkpoint; a one-line NavjaxError for anything that is not one (a
    truncated or corrupt file, a pickle, another format, inconsistent arrays)."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise NavjaxError("no checkpoint to resume from", path=path) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        why = "it holds pickled data, which navjax never loads" if "pickle" in str(e) else f"{type(e).__name__}"
        raise _bad(path, f"truncated, corrupt or another format ({why})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise _bad(path, "an .npy array, not an .npz checkpoint")
    try:
        with z:
            if "meta" not in z.files:
                raise _bad(path, "no 'meta' entry")
            meta = json.loads(str(z["meta"][()]))
            arrays = {k: np.asarray(z[k]) for k in z.files if k != "meta"}
    except NavjaxError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, UnicodeDecodeError) as e:
        if "pickle" in str(e):
            raise _bad(path, "it holds pickled (object) arrays, which navjax never loads") from None
        raise _bad(path, f"truncated or corrupt ({type(e).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise _bad(path, f"its meta does not say format {CHECKPOINT_FORMAT!r}")
    if meta.get("version") != CHECKPOINT_VERSION:
        raise _bad(path, f"version {meta.get('version')!r}, this navjax reads version {CHECKPOINT_VERSION}")
    for k in _META_INT:
        if isinstance(meta.get(k), bool) or not isinstance(meta.get(k), int) or meta[k] < 0:
            raise _bad(path, f"meta '{k}' must be a non-negative integer")
    if not isinstance(meta.get("optimizer"), str):
        raise _bad(path, "meta 'optimizer' must be a string")
    need = ["u", "loss", "grad_norm", "u_path", "scalars"] + [f"leaf_{i}" for i in range(meta["n_leaves"])]
    missing = [k for k in need if k not in arrays]
    if missing:
        raise _bad(path, f"missing array {missing[0]!r}")
    u, loss, gn, up, sc = (arrays[k] for k in ("u", "loss", "grad_norm", "u_path", "scalars"))
    for name, a in (("u", u), ("loss", loss), ("grad_norm", gn), ("u_path", up), ("scalars", sc)):
        if a.dtype != np.float64:
            raise _bad(path, f"array {name!r} has dtype {a.dtype}, expected float64")
    n = loss.shape[0] if loss.ndim == 1 else -1
    if u.ndim != 1 or n < 1 or up.shape != (n, u.shape[0]) or gn.ndim != 1 or sc.shape != (3,):
        raise _bad(path, f"inconsistent array shapes (u {u.shape}, loss {loss.shape}, u_path {up.shape}, "
                         f"grad_norm {gn.shape})")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(loss)) and np.all(np.isfinite(up))):
        raise _bad(path, "non-finite parameters or loss")
    return {
        "path": str(path), "optimizer": meta["optimizer"], "identity": meta.get("identity"),
        "u": u, "loss": [float(x) for x in loss], "grad_norm": [float(x) for x in gn],
        "u_path": [x.copy() for x in up], "rejected": meta["rejected"], "step": meta["step"],
        "small": meta["small"], "scale": float(sc[0]), "lam": float(sc[1]),
        "remaining": None if np.isnan(sc[2]) else float(sc[2]),
        "opt_leaves": [arrays[f"leaf_{i}"] for i in range(meta["n_leaves"])],
    }


def _short(v, n: int = 60) -> str:
    if isinstance(v, (list, tuple)):
        text = ",".join(str(x) for x in v) or "none"
    elif v is None:
        text = "none"
    else:
        text = str(v)
    return text if len(text) <= n else text[: n - 3] + "..."


def _differs(key, a, b) -> str:
    label = IDENTITY_LABELS.get(key, key)
    if key == "init" and isinstance(a, dict) and isinstance(b, dict):
        diff = []
        for sec in sorted(set(a) | set(b)):
            for k in sorted(set(a.get(sec, {})) | set(b.get(sec, {}))):
                x, y = a.get(sec, {}).get(k), b.get(sec, {}).get(k)
                if x != y:
                    diff.append(f"{sec}.{k} {x!r} in the checkpoint, {y!r} now")
        return f"{label} ({'; '.join(diff[:2])}{'; ...' if len(diff) > 2 else ''})"
    if key == "drives" and isinstance(a, list) and isinstance(b, list):
        pa = [d.get("path") if isinstance(d, dict) else d for d in a]
        pb = [d.get("path") if isinstance(d, dict) else d for d in b]
        if pa == pb:
            return f"{label} (the same folders, but their data differ: another --span, or edited files)"
        return f"{label} (checkpoint {_short(pa)}, now {_short(pb)})"
    return f"{label} (checkpoint {_short(a)}, now {_short(b)})"


def check_identity(resume: dict, identity: dict | None) -> None:
    """A one-line NavjaxError naming every field of the fit's identity that differs between the
    checkpoint and this run (no check when ``identity`` is None: a library caller's own loop)."""
    if identity is None:
        return
    saved = resume.get("identity")
    now = json.loads(json.dumps(identity))  # what the checkpoint would hold
    if not isinstance(saved, dict):
        raise NavjaxError("the checkpoint does not say which fit it belongs to; start without --resume",
                          path=resume.get("path"), field="--resume")
    keys = [k for k in now if saved.get(k) != now[k]] + [k for k in saved if k not in now]
    if "keys" in keys and ({"freeze", "config"} & set(keys)):
        keys.remove("keys")  # implied by the option that changed
    if keys:
        what = "; ".join(_differs(k, saved.get(k), now.get(k)) for k in keys)
        raise NavjaxError(f"the checkpoint belongs to another fit: {what}; rerun with the checkpoint's options, "
                          "or start without --resume", path=resume.get("path"), field="--resume")


def check_resume(resume: dict, opt: Options, u0, identity: dict | None = None) -> None:
    """Everything :func:`minimize` / :func:`minimize_fisher` check about a checkpoint, without
    running anything (the identity, the optimizer, the parameter vector, the optimizer state's
    tree from ``optimizer.init(u0)``): call it before the expensive set-up."""
    check_identity(resume, identity)
    ref = None if is_fisher(opt.optimizer) else jax.tree_util.tree_leaves(make_optimizer(opt).init(jnp.asarray(u0)))
    _check_resume(resume, optimizer_name(opt.optimizer), np.asarray(u0), ref)


def _check_resume(resume: dict, optimizer: str, u0, ref_leaves=None) -> list:
    """The optimizer, the parameter vector and the optimizer state's leaves of a checkpoint
    against this fit's; returns the leaves (one-line NavjaxError on a mismatch)."""
    path = resume.get("path")
    if resume.get("optimizer") != optimizer:
        raise NavjaxError(f"the checkpoint belongs to another fit: --optimizer (checkpoint {resume.get('optimizer')}, "
                          f"now {optimizer})", path=path, field="--resume")
    u = np.asarray(resume["u"])
    if u.shape != np.shape(u0):
        raise NavjaxError(f"the checkpoint fits {u.shape[0] if u.ndim else 0} parameters, this fit "
                          f"{np.shape(u0)[0]}", path=path, field="--resume")
    leaves = list(resume.get("opt_leaves", []))
    if ref_leaves is None:
        return leaves
    if len(leaves) != len(ref_leaves):
        raise NavjaxError(f"the checkpoint's optimizer state has {len(leaves)} arrays, {optimizer} has "
                          f"{len(ref_leaves)}", path=path, field="--resume")
    for i, (a, r) in enumerate(zip(leaves, ref_leaves)):
        if np.shape(a) != np.shape(r) or np.asarray(a).dtype != np.asarray(r).dtype:
            raise NavjaxError(f"the checkpoint's optimizer state array {i} is {np.asarray(a).dtype}{np.shape(a)}, "
                              f"{optimizer} needs {np.asarray(r).dtype}{np.shape(r)}", path=path, field="--resume")
    return leaves


class FisherScoring(optax.GradientTransformationExtraArgs):
    """The transformation :func:`fisher_scoring` returns (a type of its own, so that a fit knows
    to compute the Fisher information for it)."""

    __slots__ = ()


class FisherScoringState(NamedTuple):
    """The state of :func:`fisher_scoring`: the Levenberg damping, and what its last update found."""

    lam: float  # the damping, relative to the information's diagonal
    value: float  # the loss at params + the last update (at params where it found no descent)
    accepted: bool  # the last update lowers the loss
    rejected: int  # proposals the last update tried and rejected


def fisher_scoring(max_step: float = 1.0, damping: float = 1e-3, grow: float = 4.0, shrink: float = 3.0,
                   floor: float = 1e-6, tries: int = 12) -> FisherScoring:
    """Fisher scoring as an optax transformation: the Levenberg-damped Newton step with the Fisher
    information, and its line search on the damping.

    ``update(grads, state, params, *, fisher, value, value_fn, free=None)``: ``grads`` is the
    gradient of the loss (minus the score), ``fisher`` the information at ``params``, ``value``
    the loss there, ``value_fn(params + update)`` the loss of a proposal (the caller projects it
    into its bounds), ``free`` a mask of the coordinates that may move (the others get 0).  The
    step is ``clip((I_f + lam diag(I_f)) \\ s_f, +-max_step)``; while its loss is not below
    ``value`` (or not finite) the damping grows ``grow`` times, at most ``tries`` times, and after
    a descent it shrinks ``shrink`` times (not below ``floor``).  The damping and the line search
    are one transformation because the search re-solves the Newton system with a new damping
    rather than rescaling one direction.  It runs in NumPy, outside ``jit``: one update costs up
    to ``tries`` loss evaluations and the information's solve.  Without descent the update is 0
    and ``state.accepted`` is False.

    ``tuning.fit(optimizer=fisher_scoring(max_step=0.5))`` runs a fit with it (the preset
    ``"fisher"`` is ``fisher_scoring()``); the fit's loop supplies the information, the bounds and
    the stopping rules (:func:`minimize_fisher`).  It is not chained with other transformations:
    its line search must see the step that is taken."""

    def init(params):
        del params
        return FisherScoringState(float(damping), float("nan"), False, 0)

    def update(updates, state, params=None, *, fisher, value, value_fn, free=None, **extra):
        del params, extra
        s = -np.asarray(updates, dtype=np.float64)
        free = np.ones(s.shape, bool) if free is None else np.asarray(free, bool)
        sf, info_f = s[free], np.asarray(fisher)[np.ix_(free, free)]
        d = np.diag(info_f).copy()
        d = d + 1e-9 * max(float(d.max()), 1e-300)
        lam, rejected = state.lam, 0
        for _ in range(tries):
            step = np.zeros_like(s)
            step[free] = np.clip(np.linalg.solve(info_f + lam * np.diag(d), sf), -max_step, max_step)
            l_new = float(value_fn(step))
            if np.isfinite(l_new) and l_new <= value:
                return step, FisherScoringState(max(lam / shrink, floor), l_new, True, rejected)
            rejected += 1
            lam *= grow
        return np.zeros_like(s), FisherScoringState(lam, float(value), False, rejected)

    return FisherScoring(init, update)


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
                    progress: Callable | None = None, max_step: float = 1.0, resume: dict | None = None,
                    identity: dict | None = None, bounds=None) -> FitOutput:
    """Fisher scoring with Levenberg damping (:func:`fisher_scoring`, or ``opt.optimizer`` when it
    is one); each coordinate moves at most ``max_step`` in ln; ``bounds`` (lower, upper) keep u in a box (module docstring).

    With ``opt.checkpoint`` the state after every accepted step is written (module docstring);
    ``resume`` (:func:`load_checkpoint`) continues from one.
    """
    t0 = time.perf_counter()
    u = np.asarray(u0, dtype=np.float64)
    lo, hi = _box(bounds, u.shape[0])
    u = np.clip(u, lo, hi)
    tx = opt.optimizer if isinstance(opt.optimizer, FisherScoring) else fisher_scoring(max_step)
    lam, small, reason, k0, remaining = tx.init(u).lam, 0, "max_steps", 0, None
    if resume is not None:
        check_identity(resume, identity)
        _check_resume(resume, "fisher", u)
        u = np.asarray(resume["u"], dtype=np.float64).copy()
        hist = History([float(x) for x in resume["loss"]], [float(x) for x in resume["grad_norm"]],
                       [np.asarray(x, dtype=np.float64).copy() for x in resume["u_path"]], int(resume["rejected"]))
        loss, lam, small, k0 = hist.loss[-1], float(resume["lam"]), int(resume["small"]), int(resume["step"])
        remaining = resume.get("remaining")
    else:
        loss = float(value(u))
        if not np.isfinite(loss):
            raise FloatingPointError("the loss is not finite at the initial parameters")
        hist = History([loss], [], [u.copy()], 0)

    def snapshot(step):  # the state between two iterations (what a resume starts from)
        return dict(u=u.copy(), n=len(hist.loss), n_g=len(hist.grad_norm), rejected=hist.rejected, step=step,
                    small=small, lam=lam, remaining=remaining)

    def checkpoint(snap):
        if opt.checkpoint:
            h = History(hist.loss[: snap["n"]], hist.grad_norm[: snap["n_g"]], hist.u[: snap["n"]], snap["rejected"])
            _save(opt.checkpoint, optimizer="fisher", identity=identity, u=snap["u"], hist=h, step=snap["step"],
                  small=snap["small"], lam=snap["lam"], remaining=snap["remaining"])

    snap = snapshot(k0)
    k = k0
    try:
        for k in range(k0, opt.steps):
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
            step, state = tx.update(-s, FisherScoringState(lam, loss, False, 0), u, fisher=info, value=loss,
                                    value_fn=lambda d_u: value(np.clip(u + d_u, lo, hi)), free=free)
            hist = hist._replace(rejected=hist.rejected + state.rejected)
            lam = state.lam
            if not state.accepted:
                reason = "no_descent"
                break
            u_try, l_new = np.clip(u + step, lo, hi), state.value
            rel = abs(l_new - loss) / max(abs(loss), 1.0)
            u, loss = u_try, l_new
            hist.loss.append(loss)
            hist.u.append(u.copy())
            small = small + 1 if rel < opt.rtol else 0
            snap = snapshot(k + 1)
            checkpoint(snap)
            if progress:
                progress(k + 1, loss, hist.grad_norm[-1])
            if small >= 2:
                reason = "relative_loss_change"
                break
    except KeyboardInterrupt:
        checkpoint(snap)
        raise
    checkpoint(snap)  # also when no step was accepted
    converged = reason in ("relative_loss_change", "newton_decrement")
    return FitOutput(u, hist.loss[0], loss, len(hist.loss) - 1, converged, reason, hist, time.perf_counter() - t0,
                     remaining)


def minimize(value_and_grad: Callable, value: Callable, u0, opt: Options, *, resume: dict | None = None,
             progress: Callable | None = None, identity: dict | None = None, bounds=None) -> FitOutput:
    """Minimize ``value(u)`` from ``u0`` within ``bounds`` (module docstring for the rules and the
    checkpoints)."""
    t0 = time.perf_counter()
    tx = make_optimizer(opt)
    lo, hi = (jnp.asarray(b) for b in _box(bounds, np.shape(u0)[0]))
    u = jnp.clip(jnp.asarray(u0, dtype=jnp.float64), lo, hi)
    if bounds is not None:  # the line search of L-BFGS sees the loss of the projected point
        value = (lambda f: lambda v: f(jnp.clip(v, lo, hi)))(value)
    state = tx.init(u)
    hist = History([], [], [], 0)
    scale, step0, small = 1.0, 0, 0
    if resume is not None:
        check_identity(resume, identity)
        ref = jax.tree_util.tree_leaves(state)
        leaves = _check_resume(resume, optimizer_name(opt.optimizer), np.asarray(u0), ref)
        u = jnp.asarray(resume["u"])
        state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state), [jnp.asarray(x) for x in leaves])
        hist = History([float(x) for x in resume["loss"]], [float(x) for x in resume["grad_norm"]],
                       [np.asarray(x) for x in resume["u_path"]], int(resume["rejected"]))
        scale, step0, small = float(resume["scale"]), int(resume["step"]), int(resume["small"])
    loss, g = value_and_grad(u)
    if not (np.isfinite(float(loss)) and np.all(np.isfinite(np.asarray(g)))):
        raise FloatingPointError("the loss is not finite at the initial parameters")
    initial = hist.loss[0] if hist.loss else float(loss)
    if not hist.loss:
        hist.loss.append(float(loss))
        hist.grad_norm.append(float(jnp.linalg.norm(g)))
        hist.u.append(np.asarray(u))
    reason, k = "max_steps", step0

    def snapshot(step):  # the state between two iterations (what a resume starts from)
        return dict(u=np.asarray(u), leaves=[np.asarray(x) for x in jax.tree_util.tree_leaves(state)],
                    n=len(hist.loss), rejected=hist.rejected, scale=scale, small=small, step=step)

    def checkpoint(snap):
        if opt.checkpoint:
            n = snap["n"]
            h = History(hist.loss[:n], hist.grad_norm[:n], hist.u[:n], snap["rejected"])
            _save(opt.checkpoint, optimizer=optimizer_name(opt.optimizer), identity=identity, u=snap["u"], hist=h,
                  step=snap["step"],
                  small=snap["small"], scale=snap["scale"], leaves=snap["leaves"])

    snap = snapshot(step0)
    try:
        for k in range(step0, opt.steps):
            if float(jnp.linalg.norm(jnp.where(_pinned(u, lo, hi, -g), 0.0, g))) < opt.gtol:
                reason = "gradient_norm"
                break
            if opt.optimizer == "lbfgs" or (not isinstance(opt.optimizer, str)  # a line search's arguments
                                            and isinstance(tx, optax.GradientTransformationExtraArgs)):
                updates, new_state = tx.update(g, state, u, value=loss, grad=g, value_fn=value)
            else:
                updates, new_state = tx.update(g, state, u)
            u_new = jnp.clip(u + scale * updates, lo, hi)
            l_new, g_new = value_and_grad(u_new)
            if not (np.isfinite(float(l_new)) and np.all(np.isfinite(np.asarray(g_new)))):
                scale *= 0.5
                hist = hist._replace(rejected=hist.rejected + 1)
                snap = snapshot(k + 1)
                if scale < 1e-6:
                    reason = "no_finite_step"
                    break
                if (k + 1) % opt.checkpoint_every == 0:
                    checkpoint(snap)
                continue
            rel = abs(float(l_new) - float(loss)) / max(abs(float(loss)), 1.0)
            u, state, loss, g = u_new, new_state, l_new, g_new
            hist.loss.append(float(loss))
            hist.grad_norm.append(float(jnp.linalg.norm(g)))
            hist.u.append(np.asarray(u))
            small = small + 1 if rel < opt.rtol else 0
            snap = snapshot(k + 1)
            if progress:
                progress(k + 1, float(loss), float(jnp.linalg.norm(g)))
            if small >= opt.patience:
                reason = "relative_loss_change"
                k += 1
                break
            if (k + 1) % opt.checkpoint_every == 0:
                checkpoint(snap)
        else:
            k = opt.steps
    except KeyboardInterrupt:
        checkpoint(snap)
        raise
    checkpoint(snap)
    converged = reason in ("gradient_norm", "relative_loss_change")
    return FitOutput(np.asarray(u), initial, float(loss), len(hist.loss) - 1, converged, reason, hist,
                     time.perf_counter() - t0)
