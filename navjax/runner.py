"""Glue between a drive folder and the pure filter: prepare the inputs once, run them jitted.

``prepare`` does the NumPy work (start-up, epochs) once per drive; ``run`` maps parameters to
noise and calls the single compiled program :func:`navjax.filter.run`.  Outage windows are padded
to a fixed number of rows, so a different outage schedule reuses the compiled program.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import epochs as ep
from navjax import filter as flt
from navjax import startup
from navjax.errors import NavjaxError

MAX_OUTAGES = 64
GATE_PROB = 0.9999


class Prepared(NamedTuple):
    epochs: flt.Epochs
    start: flt.Start
    info: startup.StartInfo
    K: int


@functools.lru_cache(maxsize=None)
def chi2_quantile(p: float, dof: int) -> float:
    """Chi-square quantile by bisection on the regularized lower incomplete gamma function
    (evaluated eagerly, also when called while tracing)."""
    from jax.scipy.special import gammainc

    lo, hi = 0.0, 10.0 * dof + 100.0
    with jax.ensure_compile_time_eval():
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            if float(gammainc(dof / 2.0, mid / 2.0)) < p:
                lo = mid
            else:
                hi = mid
    return 0.5 * (lo + hi)


def gate_thresholds(prob: float | None = GATE_PROB) -> jnp.ndarray:
    """Thresholds by degrees of freedom 0..3; ``None`` turns gating off."""
    if prob is None:
        return jnp.full(4, jnp.inf)
    return jnp.array([jnp.inf] + [chi2_quantile(prob, m) for m in (1, 2, 3)])


def outage_array(windows=()) -> jnp.ndarray:
    """(MAX_OUTAGES, 2) windows [start, end) in drive time; unused rows are +inf."""
    w = np.full((MAX_OUTAGES, 2), np.inf)
    windows = list(windows)
    if len(windows) > MAX_OUTAGES:
        raise NavjaxError(f"at most {MAX_OUTAGES} outage windows per run, got {len(windows)}", field="outage")
    for i, (a, b) in enumerate(windows):
        if not b > a:
            raise NavjaxError(f"outage end must follow its start, got {a}:{b}", field="outage")
        w[i] = (a, b)
    return jnp.asarray(w)


def prepare(folder, K: int | None = None) -> Prepared:
    """Start-up and epochs for a navjax.io.DriveFolder."""
    info = startup.initialize(folder)
    K = K or ep.default_epoch_length(folder.drive, info.start_index)
    i0 = ep.aligned_start(folder.drive, info.start_index, K)
    if i0 != info.start_index:  # mechanize the few samples up to the aligned start first
        info = _advance(folder.drive, info, i0)
    epochs = ep.make_epochs(folder.drive, info.start_index, K, info.baro_ref, folder.gnss_sigma_ref)
    return Prepared(jax.tree_util.tree_map(jnp.asarray, epochs), info.start, info, K)


def _advance(drive, info, i0):
    """Free-mechanize from the start state up to sample i0 (less than one epoch, at rest)."""
    from navjax import ins

    sl = slice(info.start_index, i0)
    dt = ep.sample_dt(drive.t)[sl]
    navs = ins.mechanize(info.start.nav, jnp.asarray(drive.dtheta[sl]), jnp.asarray(drive.dvel[sl]), jnp.asarray(dt))
    nav = jax.tree_util.tree_map(lambda a: a[-1], navs)
    start = info.start._replace(nav=nav)
    return info._replace(start=start, start_index=i0)


_run_jit = jax.jit(flt.run, static_argnames=("checkpoint",))


def run(prep: Prepared, params, config: str = "full", outages=(), gating: float | None = GATE_PROB) -> flt.Result:
    """Run one configuration with fixed parameters (navjax.params.Params)."""
    layout = flt.layout_for(params)
    noise = flt.noise_from_params(params, layout)
    return _run_jit(prep.epochs, prep.start, noise, flt.aiding(config, layout), outage_array(outages),
                    gate_thresholds(gating))
