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


def _neg_log_posterior(u, data, keys, config, gating):
    ll, _ = _total_loglik(u, data, keys, config, gating)
    return -(ll + log_prior(u, FitSpec(keys, data[2], data[3])))


class Loss(NamedTuple):
    """Jitted functions of u for one problem."""

    value: callable  # normalized loss
    value_and_grad: callable
    neg_log_posterior: callable  # not normalized (for the Hessian)
    hessian: callable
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
    nlp_j = jax.jit(nlp)
    return Loss(
        value=lambda u: v(u, data),
        value_and_grad=lambda u: vg(u, data),
        neg_log_posterior=lambda u: nlp_j(u, data),
        hessian=lambda u: h(u, data),
        loglik=lambda u: ll_j(u, data),
        rows=rows,
    )
