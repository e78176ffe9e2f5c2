"""Glue between a drive folder and the pure filter: prepare the inputs once, run them jitted.

``prepare`` does the NumPy work (start-up, epochs) once per drive, in NumPy only (navjax.eager):
an eager ``jax.numpy`` call compiles a small XLA program; ``run`` maps parameters to
noise and calls the single compiled program :func:`navjax.filter.run`.  Outage windows are padded
to a fixed number of rows, so a different outage schedule reuses the compiled program; the
configuration, the gate and the parameters are arrays too.  The epochs are padded to a bucket
of their count (navjax.epochs.bucket, "Buckets" there) and the outputs cut back right after the
filter, so drives of different lengths in one bucket reuse it as well (in the process, and
through JAX's persistent compilation cache across processes).  What stays static, one program
each: the epoch length K (samples per epoch: the IMU rate over the aiding rate), the state
layout (navjax.states.Layout, from the parameters) and the bucket.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import epochs as ep
from navjax import exportcache
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import startup
from navjax.errors import NavjaxError
from navjax.ins import Mech, NavState

MAX_OUTAGES = 64
GATE_PROB = 0.9999


class Prepared(NamedTuple):
    epochs: inputs.Epochs
    start: inputs.Start
    info: startup.StartInfo
    K: int


def _chi2_cdf_small(x: float, dof: int) -> float:
    """The chi-square CDF for 1, 2 or 3 degrees of freedom in closed form, P(dof/2, x/2):
    erf(sqrt(x/2)); 1 - exp(-x/2); erf(sqrt(x/2)) - sqrt(2x/pi) exp(-x/2)."""
    if dof == 2:
        return -math.expm1(-0.5 * x)
    e = math.erf(math.sqrt(0.5 * x))
    return e if dof == 1 else e - math.sqrt(2.0 * x / math.pi) * math.exp(-0.5 * x)


@functools.lru_cache(maxsize=None)
def chi2_quantile(p: float, dof: float) -> float:
    """Chi-square quantile by bisection on the regularized lower incomplete gamma function.

    For 1, 2 or 3 degrees of freedom (the gate's) the CDF is the closed form of
    :func:`_chi2_cdf_small` in plain Python: an eager ``jax.scipy.special.gammainc`` compiles
    XLA programs (0.4 s of every process's start).  The two agree to rounding (tests/test_startup_numpy.py).
    Other (also fractional) degrees of freedom use ``gammainc`` in one jitted bisection, evaluated
    eagerly, also when called while tracing."""
    lo, hi = 0.0, 10.0 * dof + 100.0
    if dof not in (1, 2, 3):
        with jax.ensure_compile_time_eval():
            return float(_chi2_bisection(p, float(dof), lo, hi))
    cdf = functools.partial(_chi2_cdf_small, dof=int(dof))
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


BISECTIONS = 100


@jax.jit
def _chi2_bisection(p, dof, lo, hi):
    """:func:`chi2_quantile`'s bisection on ``gammainc`` as one program (eagerly, each of its
    operations is a program of its own to compile or load: 0.3 s of a warm `navjax montecarlo`)."""
    from jax.scipy.special import gammainc

    def halve(_, b):
        mid = 0.5 * (b[0] + b[1])
        below = gammainc(dof / 2.0, mid / 2.0) < p
        return jnp.where(below, mid, b[0]), jnp.where(below, b[1], mid)

    lo, hi = jax.lax.fori_loop(0, BISECTIONS, halve, (lo, hi))
    return 0.5 * (lo + hi)


def gate_thresholds(prob: float | None = GATE_PROB) -> jnp.ndarray:
    """Thresholds by degrees of freedom 0..3; ``None`` turns gating off."""
    if prob is None:
        return jax.device_put(np.full(4, np.inf))
    return jax.device_put(np.array([np.inf] + [chi2_quantile(prob, m) for m in (1, 2, 3)]))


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
    return jax.device_put(w)


def prepare(folder, K: int | None = None) -> Prepared:
    """Start-up and epochs for a navjax.io.DriveFolder."""
    info = startup.initialize(folder)
    K = K or ep.default_epoch_length(folder.drive, info.start_index)
    i0 = ep.aligned_start(folder.drive, info.start_index, K)
    if i0 != info.start_index:  # mechanize the few samples up to the aligned start first
        info = _advance(folder.drive, info, i0)
    epochs = ep.make_epochs(folder.drive, info.start_index, K, info.baro_ref, folder.gnss_sigma_ref)
    return Prepared(jax.device_put(epochs), info.start, info, K)


def _advance(drive, info, i0):
    """Free-mechanize from the start state up to sample i0 (less than one epoch, at rest)."""
    from navjax import eager

    sl = slice(info.start_index, i0)
    dt = ep.sample_dt(drive.t)[sl]
    s = jax.device_get(info.start)
    lla, v, q = eager.mechanize(s.nav.lla, s.nav.v_n, s.nav.q_nb, drive.dtheta[sl], drive.dvel[sl], dt)
    start = startup.device_start(lla, v, q, s.h0, s.lever_b, s.h0_sigma, s.att_sigma)
    return info._replace(start=start, start_index=i0)


@functools.partial(jax.jit, static_argnames=("layout", "likelihood_terms"))
def _run_jit(epochs, start, noise, aid, outages, gate, n_valid, *, layout, likelihood_terms=False):
    """navjax.filter.run as :func:`run` calls it, every array argument positional (so that
    navjax.exportcache can store its trace)."""
    return flt.run(epochs, start, noise, aid, outages, gate, layout=layout, n_valid=n_valid,
                   likelihood_terms=likelihood_terms, differentiable=False)


# the NamedTuple types of a run's output (navjax.exportcache serializes its structure)
_RESULT_TYPES = (inputs.Result, inputs.EpochOut, inputs.Carry, Mech, NavState)


def padded(epochs: inputs.Epochs, pad: bool = True) -> tuple[inputs.Epochs, int]:
    """``(epochs padded to their bucket, the real epoch count)`` (navjax.epochs.bucket;
    ``pad=False``: the epochs as they are)."""
    nb = int(epochs.t_end.shape[0])
    return (ep.pad_epochs(epochs, ep.bucket(nb)) if pad else epochs), nb


def trim_result(res: inputs.Result, nb: int) -> inputs.Result:
    """A Result of padded epochs cut back to the first ``nb`` (navjax.epochs.trim): the per-epoch
    outputs (and the tape) as NumPy arrays; the totals and the final carry are those of the real
    epochs already (the empty ones add nothing)."""
    tape = None if res.tape is None else ep.trim(res.tape, nb)
    return res._replace(epochs=ep.trim(res.epochs, nb), tape=tape)


def run(prep: Prepared, params, config: str = "full", outages=(), gating: float | None = GATE_PROB,
        *, pad: bool = True, likelihood_terms: bool = False) -> inputs.Result:
    """Run one configuration with fixed parameters (navjax.params.Params).  The epochs run padded
    to their bucket (module docstring; ``pad=False``: as they are, a program for this epoch
    count); ``Result.epochs`` holds the real epochs only, as NumPy arrays.  The fields of
    navjax.inputs.LIKELIHOOD_TERMS are None unless ``likelihood_terms`` (what the held-out
    likelihood per sensor reads, tuning.validate); a run does not need them, and they cost time."""
    layout = noisemap.layout_for(params)
    noise = noisemap.noise_from_params(params, layout)
    epochs, nb = padded(prep.epochs, pad)
    epochs = jax.device_put(epochs)  # the padded NumPy copy is not held through the compile
    args = (epochs, prep.start, noise, inputs.aiding(config, layout), outage_array(outages), gate_thresholds(gating),
            np.int32(nb) if pad else None)
    # the traced program from disk when the command line keeps them (navjax.exportcache)
    res = exportcache.call("run", _run_jit, args, dict(layout=layout, likelihood_terms=likelihood_terms),
                           namedtuples=_RESULT_TYPES)
    return trim_result(res, nb)
