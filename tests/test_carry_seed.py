"""The carry seed of a differentiated filter run (navjax.filter.seeded, ``run(carry_seed=)``):
it changes no number, and it seeds exactly the carries that the epochs give a derivative, so
JAX's fixpoint over the scan's nonzero tangents ends after one round without carrying tangents
that stay zero."""

from types import SimpleNamespace

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from navjax import filter as flt
from navjax import inputs, noisemap, runner
from navjax import params as prm
from tuning import parameters as tp
from tuning.loss import _noise


@pytest.fixture(scope="module")
def case(simulated_folder):
    prep = runner.prepare(simulated_folder(120))
    p = prm.paper()
    spec = tp.make_spec("full", p)
    layout = noisemap.layout_for(p)
    epochs = jax.tree_util.tree_map(lambda a: np.asarray(a)[:6], prep.epochs)  # 6 epochs, GNSS in each

    def final(u, seed):
        r = flt.run(epochs, prep.start, _noise(u, p, spec, layout), inputs.aiding("full", layout), runner.outage_array(()),
                    runner.gate_thresholds(runner.GATE_PROB), layout=layout, checkpoint=False,
                    carry_seed=0.0 * jnp.sum(u) if seed else None)
        return r.final

    u = np.asarray(tp.to_unconstrained(p, spec))
    c0 = flt.initial_carry(prep.start, _noise(u, p, spec, layout), inputs.aiding("full", layout))
    return SimpleNamespace(final=final, u=u, layout=layout, c0=c0)


def _float_leaves(c):
    return [x for x in jax.tree_util.tree_leaves(c) if np.issubdtype(np.asarray(x).dtype, np.floating)]


def test_seeding_changes_no_value_and_no_derivative(case, same_to_rounding):
    final, u = case.final, case.u
    du = np.random.default_rng(0).normal(size=u.shape)
    c0, t0 = jax.jvp(lambda v: final(v, False), (u,), (du,))
    c1, t1 = jax.jvp(lambda v: final(v, True), (u,), (du,))
    for a, b in zip(jax.tree_util.tree_leaves(c1), jax.tree_util.tree_leaves(c0)):
        same_to_rounding(a, b, rtol=1e-12)
    for a, b in zip(_float_leaves(t1), _float_leaves(t0)):
        same_to_rounding(a, b, rtol=1e-9)


def _symbolic_nonzero(f, u):
    """Which floating outputs of ``f`` have a tangent in JAX's forward mode (not its symbolic
    zero, which ``jax.jvp`` hands out as a broadcast literal 0)."""
    closed = jax.make_jaxpr(lambda v, dv: jax.jvp(f, (v,), (dv,))[1])(u, u)
    made_by = {v: e for e in closed.jaxpr.eqns for v in e.outvars}

    def is_zero(v):
        if isinstance(v, jax.extend.core.Literal):
            return np.all(np.asarray(v.val) == 0)
        e = made_by.get(v)
        return (e is not None and e.primitive.name in ("broadcast_in_dim", "convert_element_type")
                and isinstance(e.invars[0], jax.extend.core.Literal) and np.all(np.asarray(e.invars[0].val) == 0))

    return [not is_zero(v) for v, aval in zip(closed.jaxpr.outvars, closed.out_avals)
            if np.issubdtype(aval.dtype, np.floating)]


def test_the_seeded_carries_are_the_ones_the_epochs_differentiate(case):
    """The scan's own fixpoint (no seed) ends with a tangent on every carry that navjax.filter.seeded
    seeds, and on no other."""
    has_tangent = _symbolic_nonzero(lambda v: case.final(v, False), case.u)
    c = case.c0
    marked = [bool(np.any(np.asarray(a) != np.asarray(b)))
              for a, b in zip(_float_leaves(flt.seeded(c, jnp.asarray(1.0), case.layout)), _float_leaves(c))]
    names = [jax.tree_util.keystr(k) for k, x in jax.tree_util.tree_flatten_with_path(c)[0]
             if np.issubdtype(np.asarray(x).dtype, np.floating)]
    assert len(names) == len(marked) == len(has_tangent)
    assert {n for n, m in zip(names, marked) if m} == {n for n, h in zip(names, has_tangent) if h}
    assert sum(marked) >= 10  # the navigation state, the estimates, P and the likelihood
