"""The fitting loss: ``-(sum over drives of the filter log-likelihood + log prior) / rows``.

``rows`` is the number of measurement rows the filter used with the initial parameters, a
constant, so the loss is a per-update negative log-likelihood that is comparable across drives
and steps.  Each drive is a :class:`navjax.runner.Prepared`; several drives are fitted jointly
by summing their log-likelihoods.  The drives' arrays are arguments of the jitted functions,
not constants baked into them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from navjax import filter as flt
from navjax import runner
from tuning.parameters import FitSpec, from_unconstrained, log_prior


class Problem(NamedTuple):
    preps: tuple  # navjax.runner.Prepared, one per drive
    base: object  # navjax.params.Params (the values of the parameters that are not fitted)
    spec: FitSpec
    config: str
    gating: float | None
    outages: tuple = ()  # per drive: windows held out of the GNSS during the fit (usually none)


def _data(prob: Problem):
    """The array part of a problem (a PyTree for jit)."""
    drives = tuple((p.epochs, p.start, runner.outage_array(prob.outages[i] if prob.outages else ()))
                   for i, p in enumerate(prob.preps))
    return drives, prob.base, prob.spec.prior_center, prob.spec.prior_sigma


def _total_loglik(u, data, keys, config, gating):
    drives, base, center, sigma = data
    spec = FitSpec(keys, center, sigma)
    noise = flt.noise_from_params(from_unconstrained(u, base, spec))
    aid = flt.aiding(config)
    gate = runner.gate_thresholds(gating)
    ll, rows = 0.0, 0.0
    for epochs, start, outages in drives:
        r = flt.run(epochs, start, noise, aid, outages, gate)
        ll, rows = ll + r.loglik, rows + r.n_rows
    return ll, rows


def _innovations(u, data, keys, config, gating):
    """Per drive: the applied innovations z_k (nb, 10) and their covariances S_k (nb, 10, 10)."""
    drives, base, center, sigma = data
    noise = flt.noise_from_params(from_unconstrained(u, base, FitSpec(keys, center, sigma)))
    aid = flt.aiding(config)
    gate = runner.gate_thresholds(gating)
    outs = [flt.run(ep, st, noise, aid, ou, gate, checkpoint=False).epochs for ep, st, ou in drives]
    return tuple((o.z_used, o.S_used) for o in outs)


def score_and_fisher(u, data, keys, config, gating):
    """Score (gradient of the log-posterior) and expected Fisher information of u, from one
    forward-mode pass through the filter (Gaussian innovations z_k ~ N(0, S_k)):

        s_i  = sum_k -1/2 tr(S^-1 dS_i) + 1/2 z^T S^-1 dS_i S^-1 z - dz_i^T S^-1 z
        I_ij = sum_k 1/2 tr(S^-1 dS_i S^-1 dS_j) + dz_i^T S^-1 dz_j

    plus the prior's gradient and curvature (1/sigma^2 on the diagonal).
    """
    zs = _innovations(u, data, keys, config, gating)
    dzs = jax.jacfwd(lambda v: _innovations(v, data, keys, config, gating))(u)
    n = u.shape[0]
    info, score = jnp.zeros((n, n)), jnp.zeros(n)
    for (z, S), (dz, dS) in zip(zs, dzs):
        Sinv = jnp.linalg.inv(S)  # (nb, m, m)
        A = jnp.einsum("kab,kbci->kaci", Sinv, dS)  # S^-1 dS/du_i
        w = jnp.einsum("kab,kb->ka", Sinv, z)  # S^-1 z
        info = info + 0.5 * jnp.einsum("kabi,kbaj->ij", A, A) + jnp.einsum("kai,kab,kbj->ij", dz, Sinv, dz)
        score = score + (-0.5 * jnp.einsum("kaai->i", A) + 0.5 * jnp.einsum("ka,kabi,kb->i", w, dS, w)
                         - jnp.einsum("kai,ka->i", dz, w))
    _, _, center, sigma = data
    has = jnp.isfinite(sigma)
    s = jnp.where(has, sigma, 1.0)
    score = score + jnp.where(has, -(u - jnp.log(center)) / s**2, 0.0)
    return score, info + jnp.diag(jnp.where(has, 1.0 / s**2, 0.0))


def _neg_log_posterior(u, data, keys, config, gating):
    ll, _ = _total_loglik(u, data, keys, config, gating)
    return -(ll + log_prior(u, FitSpec(keys, data[2], data[3])))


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


def make_loss(prob: Problem, u0) -> Loss:
    data = _data(prob)
    static = dict(keys=prob.spec.keys, config=prob.config, gating=prob.gating)
    ll_j = jax.jit(lambda u, d: _total_loglik(u, d, **static))
    rows = float(ll_j(u0, data)[1])

    def loss(u, d):
        return _neg_log_posterior(u, d, **static) / rows

    nlp = lambda u, d: _neg_log_posterior(u, d, **static)  # noqa: E731
    v = jax.jit(loss)
    vg = jax.jit(jax.value_and_grad(loss))
    h = jax.jit(jax.jacfwd(jax.grad(nlp)))
    sf = jax.jit(lambda u, d: score_and_fisher(u, d, **static))
    nlp_j = jax.jit(nlp)
    return Loss(
        value=lambda u: v(u, data),
        value_and_grad=lambda u: vg(u, data),
        neg_log_posterior=lambda u: nlp_j(u, data),
        hessian=lambda u: h(u, data),
        fisher=lambda u: sf(u, data)[1],
        score_and_fisher=lambda u: sf(u, data),
        loglik=lambda u: ll_j(u, data),
        rows=rows,
    )
