"""The fitting loss: ``-(sum over drives of the filter log-likelihood + log prior) / rows``.

``rows`` is the number of measurement rows the filter used with the initial parameters, a
constant, so the loss is a per-update negative log-likelihood that is comparable across drives
and steps.  Each drive is a :class:`navjax.runner.Prepared`; several drives are fitted jointly
by summing their log-likelihoods.

Each drive is its own jitted call (value, gradient, Fisher information), summed in Python: drives
of the same shape (the three outage schedules of one drive, and drives whose epoch counts
pad to one bucket, navjax.epochs.bucket) share one compiled program, and
no program holds several independent filter scans (one that held three hung for good inside the
XLA CPU runtime, twice, at a later Fisher step).  The drives' arrays are arguments of the jitted
functions, not constants baked into them.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import distributed, exportcache
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import runner
from navjax import states as S
from tuning.parameters import FitSpec, from_unconstrained, log_prior


class Problem(NamedTuple):
    preps: tuple  # navjax.runner.Prepared, one per drive
    base: object  # navjax.params.Params (the values of the parameters that are not fitted)
    spec: FitSpec
    config: str
    gating: float | None
    outages: tuple = ()  # per drive: windows held out of the GNSS during the fit (usually none)
    # None: ``preps`` are all the drives.  Several processes (navjax.distributed): the number of
    # drives of the whole fit, of which ``preps`` are this process's (navjax.distributed.mine)
    n_drives: int | None = None


def _drives(prob: Problem, pad: bool = True):
    """The array part of each drive (a PyTree for jit): epochs, start, held-out GNSS windows.  The
    epochs are padded to their bucket (navjax.epochs.bucket; ``pad=False``: as they are), so drives
    of different lengths in one bucket share the compiled functions: the empty epochs add nothing
    to the log-likelihood, the rows, the gradient or the Fisher information (no measurement), and
    the filter does not run them (the real epoch count, ``n_valid`` of navjax.filter.run)."""
    drives = []
    for i, p in enumerate(prob.preps):
        epochs, nb = runner.padded(p.epochs, pad)
        drives.append((epochs, p.start, runner.outage_array(prob.outages[i] if prob.outages else ()),
                       np.int32(nb) if pad else None))
    return tuple(drives)


def _noise(u, base, spec: FitSpec, layout):
    return noisemap.noise_from_params(from_unconstrained(u, base, spec), layout)


def drive_loglik(u, drive, base, spec: FitSpec, *, config, gating, layout=S.BASE, seed=True):
    """(log-likelihood, rows used) of one drive.  ``seed``: the program is differentiated in u
    (navjax.filter.seeded: a shorter trace); False for the value alone."""
    epochs, start, outages, n_valid = drive
    r = flt.run(epochs, start, _noise(u, base, spec, layout), inputs.aiding(config, layout), outages,
                runner.gate_thresholds(gating), layout=layout, n_valid=n_valid, likelihood_terms=False,
                carry_seed=0.0 * jnp.sum(u) if seed else None)
    return r.loglik, r.n_rows


class _Scored(NamedTuple):
    """What the Fisher information of one drive needs from its filter run (per epoch k)."""

    z_used: jnp.ndarray  # (nb, 10) applied innovations, S_used their covariance (nb, 10, 10)
    S_used: jnp.ndarray
    z_gated: jnp.ndarray  # (nb, 10) the blocks the gate rejected, S_gated their own covariances
    S_gated: jnp.ndarray
    jump_J: jnp.ndarray  # (nb, 2, 3, 3) the GNSS position jump and velocity outlier covariances
    log_p: jnp.ndarray  # (2,) log of their probabilities (0 where it is 0)
    loglik: jnp.ndarray  # () the filter's total log-likelihood


def _scored(u, drive, base, spec: FitSpec, *, config, gating, layout=S.BASE):
    """The filter run of one drive, reduced to :class:`_Scored`, and its epochs' constant parts
    (the responsibilities of the GNSS second hypotheses and which epochs had a GNSS position and
    velocity: not differentiated)."""
    epochs, start, outages, n_valid = drive
    noise = _noise(u, base, spec, layout)
    r = flt.run(epochs, start, noise, inputs.aiding(config, layout), outages, runner.gate_thresholds(gating),
                checkpoint=False, layout=layout, n_valid=n_valid, carry_seed=0.0 * jnp.sum(u))
    e = r.epochs
    p = flt.second_probs(noise, layout)[:2]
    log_p = jnp.log(jnp.where(p > 0, p, 1.0))
    fix = e.used[:, :2] | e.gated[:, :2]
    return _Scored(e.z_used, e.S_used, e.z_gated, e.S_gated, e.jump_J, log_p, r.loglik), (e.jump_resp, fix, p)


def _gauss_info(S, dz, dS, w=None):
    """Expected information of Gaussian innovations z_k ~ N(0, S_k), weighted by w_k:
    sum_k w_k (1/2 tr(S^-1 dS_i S^-1 dS_j) + dz_i^T S^-1 dz_j), for a list of such sets (S, dz,
    dS, w) of the same row count.  All the inverses are one batched call: jaxlib 0.10's LAPACK
    kernels fan a batch out over XLA's intra-op thread pool and wait on it, so two batched
    inverses that XLA runs at the same time on a 2-thread pool wait on each other for good (the
    Fisher information of a Kingston fit hung five times that way: gdb showed both workers in
    ParallelBatchMap)."""
    sets = list(zip(S, dz, dS, w))
    n = [s[0].shape[0] for s in sets]
    Sinv_all = jnp.linalg.inv(jnp.concatenate([s[0] for s in sets]))
    info, k0 = 0.0, 0
    for (S_k, dz_k, dS_k, w_k), nk in zip(sets, n):
        Sinv = Sinv_all[k0:k0 + nk]
        k0 += nk
        A = jnp.einsum("kab,kbci->kaci", Sinv, dS_k)  # S^-1 dS/du_i
        per = 0.5 * jnp.einsum("kabi,kbaj->kij", A, A) + jnp.einsum("kai,kab,kbj->kij", dz_k, Sinv, dz_k)
        info = info + jnp.sum(per if w_k is None else w_k[:, None, None] * per, axis=0)
    return info


def _pad(M, r, fill, square=True):
    """A sensor's block M (nb, 3, 3, ...), or (nb, 3, ...) with ``square=False``, of each epoch
    in its rows ``r`` (and columns) of the 10-row stack, ``fill`` elsewhere."""
    return fill.at[:, r, r].set(M) if square else fill.at[:, r].set(M)


# the sensors with a second hypothesis (navjax.filter._loglik_rest): index in jump_J / log_p
_SECOND = (("gnss_pos", "gnss_gm"), ("gnss_vel", "gnss_vel_outliers"))


def drive_score_and_fisher(u, drive, base, spec: FitSpec, *, config, gating, layout=S.BASE):
    """Score (gradient of the log-likelihood) and Fisher information of u on one drive, from one
    forward-mode pass through the filter.  The score is the exact derivative of the filter's
    log-likelihood.  The information is the expected one of Gaussian innovations z ~ N(0, S),

        I_ij = sum_k 1/2 tr(S^-1 dS_i S^-1 dS_j) + dz_i^T S^-1 dz_j,

    over the applied innovations and the blocks the gate rejected (each its own Gaussian).  With
    a mixture (navjax.filter: the GNSS position jump, the GNSS velocity outlier), each such block
    counts as the hypotheses weighted by the posterior probability r_k of the second one (the
    complete-data information): ``+ r_k (I(S_b + J) - I(S_b))``, and the probability p gets the
    Bernoulli information of one draw per block, ``p / (1 - p)`` in log p.
    """
    def f(v):  # one filter pass gives the tangents and (as aux) the values: a program holding two
        # independent filter scans can hang in the XLA CPU runtime (module docstring)
        val, aux = _scored(v, drive, base, spec, config=config, gating=gating, layout=layout)
        return val, (val, *aux)

    d, (val, resp, fix, p) = jax.jacfwd(f, has_aux=True)(u)
    S, dz, dS, w = [val.S_used, val.S_gated], [d.z_used, d.z_gated], [d.S_used, d.S_gated], [None, None]
    on = [(j, inputs.ROWS[name]) for j, (name, block) in enumerate(_SECOND) if getattr(layout, block)]
    eye = jnp.broadcast_to(jnp.eye(inputs.N_ROWS), val.S_used.shape)
    zero_S = jnp.zeros_like(d.S_used)
    for j, r in on:  # the sensor's block at each epoch: applied (S_used) or gated (S_gated)
        S_b = val.S_used[:, r, r] + val.S_gated[:, r, r] - jnp.eye(3)
        dS_b = d.S_used[:, r, r] + d.S_gated[:, r, r]
        # padded to the 10 rows (identity, zero derivative elsewhere) to share the one batched inverse
        dz10 = _pad(d.z_used[:, r] + d.z_gated[:, r], r, jnp.zeros_like(d.z_used), square=False)
        S += [_pad(S_b + val.jump_J[:, j], r, eye), _pad(S_b, r, eye)]
        dz += [dz10, dz10]
        dS += [_pad(dS_b + d.jump_J[:, j], r, zero_S), _pad(dS_b, r, zero_S)]
        w += [resp[:, j], -resp[:, j]]
    info = _gauss_info(S, dz, dS, w)
    for j, _ in on:  # p < 0.5 (its bound); 0 at p = 0
        info = info + jnp.sum(fix[:, j]) * p[j] / (1.0 - p[j]) * jnp.outer(d.log_p[j], d.log_p[j])
    return d.loglik, info


class Loss(NamedTuple):
    """Jitted functions of u for one problem."""

    value: callable  # normalized loss
    value_and_grad: callable
    neg_log_posterior: callable  # not normalized (for the Hessian)
    hessian: callable  # observed information (forward over reverse: n gradient passes)
    fisher: callable  # expected information (one forward-mode pass): the default
    score_and_fisher: callable  # (score of the unnormalized log-posterior, information)
    loglik: callable  # (total log-likelihood, rows)
    rows: float


# The compiled functions of every fit, at module level: their static arguments (the fitted keys,
# the configuration, the gate, the state layout) and the drives' shapes are the jit cache's key,
# so a second fit in the same process (a refit, a resumed fit, the notebooks' and the tests' fits)
# reuses the programs of the first instead of tracing and compiling closures of its own.
_STATIC = ("keys", "config", "gating", "layout")


def _per_drive(fn):
    return lambda u, d, b, c, s, *, keys, config, gating, layout: fn(
        u, d, b, FitSpec(keys, c, s), config=config, gating=gating, layout=layout)


def _nll(*a, **k):
    return -_per_drive(drive_loglik)(*a, **k)[0]


def _log_p(u, c, s, *, keys):
    return log_prior(u, FitSpec(keys, c, s))


_ll_j = jax.jit(_per_drive(functools.partial(drive_loglik, seed=False)), static_argnames=_STATIC)
_vg_j = jax.jit(jax.value_and_grad(_nll), static_argnames=_STATIC)
_h_j = jax.jit(jax.jacfwd(jax.grad(_nll)), static_argnames=_STATIC)
_sf_j = jax.jit(_per_drive(drive_score_and_fisher), static_argnames=_STATIC)
_lp_j = jax.jit(_log_p, static_argnames=("keys",))
_lp_vg_j = jax.jit(jax.value_and_grad(_log_p), static_argnames=("keys",))
_lp_h_j = jax.jit(jax.hessian(_log_p), static_argnames=("keys",))


def make_loss(prob: Problem, u0, *, pad: bool = True) -> Loss:
    """The jitted loss functions of ``prob`` (``pad``: the epochs padded to their bucket, :func:`_drives`)."""
    drives = _drives(prob, pad)
    base, keys = prob.base, prob.spec.keys
    prior = (prob.spec.prior_center, prob.spec.prior_sigma)  # arguments (data); the keys are static
    # the state layout is static: decided by the starting values (navjax.noisemap.layout_for)
    static = dict(keys=keys, config=prob.config, gating=prob.gating, layout=noisemap.layout_for(base))

    def stored(name, fn):  # the traced program from disk when the command line keeps them (navjax.exportcache)
        return lambda *args: exportcache.call(name, fn, args, static)

    ll_j = stored("fit_loglik", _ll_j)
    vg_j = stored("fit_value_and_grad", _vg_j)
    h_j = stored("fit_hessian", _h_j)
    sf_j = stored("fit_score_and_fisher", _sf_j)
    lp = functools.partial(_lp_j, keys=keys)
    lp_vg = functools.partial(_lp_vg_j, keys=keys)
    lp_h = functools.partial(_lp_h_j, keys=keys)

    def every(fn):  # each drive's term, in the drives' order (several processes: gathered from all)
        parts = [fn(d) for d in drives]
        return parts if prob.n_drives is None else distributed.gather(parts, prob.n_drives)

    def loglik(u):
        parts = every(lambda d: ll_j(u, d, base, *prior))
        return sum(p[0] for p in parts), sum(p[1] for p in parts)

    rows = float(loglik(u0)[1])

    def nlp(u):  # the un-normalized negative log-posterior
        return -(loglik(u)[0] + lp(u, *prior))

    def value_and_grad(u):
        v, g = lp_vg(u, *prior)
        v, g = -v, -g
        for vd, gd in every(lambda d: vg_j(u, d, base, *prior)):
            v, g = v + vd, g + gd
        return v / rows, g / rows

    def hessian(u):
        return sum(every(lambda d: h_j(u, d, base, *prior))) - lp_h(u, *prior)

    def score_and_fisher(u):  # of the log-posterior (the prior's gradient and curvature added)
        s, info = lp_vg(u, *prior)[1], -lp_h(u, *prior)
        for sd, idd in every(lambda d: sf_j(u, d, base, *prior)):
            s, info = s + sd, info + idd
        return s, info

    return Loss(
        value=lambda u: nlp(u) / rows,
        value_and_grad=value_and_grad,
        neg_log_posterior=nlp,
        hessian=hessian,
        fisher=lambda u: score_and_fisher(u)[1],
        score_and_fisher=score_and_fisher,
        loglik=loglik,
        rows=rows,
    )


def restrict(loss: Loss, u, free) -> Loss:
    """``loss`` as a function of the coordinates ``free`` only, the others held at ``u``: the
    same compiled programs (a refit with some keys held compiles nothing new), the score, gradient
    and information the sub-vectors and sub-blocks of the full ones (exactly: each coordinate's
    tangent is its own in forward mode)."""
    free = np.asarray(free, dtype=int)
    u = np.asarray(u, dtype=np.float64)
    block = np.ix_(free, free)

    def embed(uf):
        v = u.copy()
        v[free] = np.asarray(uf, dtype=np.float64)
        return jnp.asarray(v)

    def value_and_grad(uf):
        v, g = loss.value_and_grad(embed(uf))
        return v, g[free]

    def score_and_fisher(uf):
        s, info = loss.score_and_fisher(embed(uf))
        return s[free], info[block]

    return Loss(
        value=lambda uf: loss.value(embed(uf)),
        value_and_grad=value_and_grad,
        neg_log_posterior=lambda uf: loss.neg_log_posterior(embed(uf)),
        hessian=lambda uf: loss.hessian(embed(uf))[block],
        fisher=lambda uf: score_and_fisher(uf)[1],
        score_and_fisher=score_and_fisher,
        loglik=lambda uf: loss.loglik(embed(uf)),
        rows=loss.rows,
    )
