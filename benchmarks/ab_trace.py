"""Where the first call of a program goes, for the navjax of a given source tree: tracing (Python),
lowering, XLA's compile, then the compiled run; and how many rounds JAX's fixpoints over the
epoch scan's carries took (session 25: navjax.filter.seeded).

    git worktree add /tmp/old <commit>
    for i in 1 2; do for T in /tmp/old .; do python benchmarks/ab_trace.py $T; done; done
    python benchmarks/ab_trace.py TREE --programs fisher,montecarlo --save out.npz

Programs (``--programs``, comma-separated): ``loglik``, ``gradient``, ``fisher`` (tuning.loss's
value, value-and-gradient and score-and-Fisher programs of the fit, on a 10-minute simulated
campus drive with the paper sensors, as benchmarks/ab_trees.py simulates it) and ``montecarlo``
(one 64-run chunk of navjax.mc.run_chunk, the set-up of navjax bench's section).  Each is traced,
lowered and compiled once (``jit(...).trace / .lower / .compile``, no persistent cache), then
run ``--repeats`` times (best of).  A round is one call of JAX's ``ad.jvp_jaxpr`` (forward mode,
"jvp") or ``batching.batch_jaxpr`` (vmap, "batch") on a program of more than 300 equations (the
epoch's), with the count of its inputs that have a tangent or are batched.  One JSON line; with
``--save``, the programs' outputs, to compare two trees' answers.  Alternate the trees and
repeat: the machine's load moves absolute times by tens of percent.
"""

import argparse
import json
import sys
import time
from pathlib import Path

ap = argparse.ArgumentParser(description="trace / lower / compile / run of navjax's programs (module docstring)")
ap.add_argument("tree", nargs="?", default=".")
ap.add_argument("--programs", default="loglik,gradient,fisher,montecarlo")
ap.add_argument("--repeats", type=int, default=3)
ap.add_argument("--save", help="npz of the programs' outputs")
ARGS = ap.parse_args()
tree = str(Path(ARGS.tree).resolve())
sys.path.insert(0, tree)

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax._src.interpreters import ad, batching  # noqa: E402
from jax._src.lax.control_flow import loops  # noqa: E402

import navjax  # noqa: E402
from ab_common import montecarlo_setup, ten_minute_drive  # noqa: E402

assert navjax.__file__.startswith(tree), f"navjax imported from {navjax.__file__}, not from {tree}"

ROUNDS: list = []


def _counted(kind, fn):
    def wrapped(closed, *a, **k):
        big = len(closed.jaxpr.eqns) > 300
        t = time.perf_counter()
        out = fn(closed, *a, **k)
        if big:
            flags = a[1] if kind == "batch" else a[0]
            ROUNDS.append({"kind": kind, "eqns": len(closed.jaxpr.eqns), "inputs": len(flags),
                           "on": int(sum(map(bool, flags))), "s": round(time.perf_counter() - t, 3)})
        return out
    return wrapped


ad.jvp_jaxpr = loops.ad.jvp_jaxpr = _counted("jvp", ad.jvp_jaxpr)
batching.batch_jaxpr = loops.batching.batch_jaxpr = _counted("batch", batching.batch_jaxpr)


def fit_programs():
    """{name: (jitted function, args, static kwargs)} of tuning.loss on the 10-min drive."""
    from navjax import noisemap, runner
    from navjax import params as prm
    from navjax.io import read_drive
    from tuning import loss as L
    from tuning import parameters as tp

    prep = runner.prepare(read_drive(ten_minute_drive(tree)))
    p = prm.paper()
    spec = tp.make_spec("full", p)
    u0 = tp.to_unconstrained(p, spec)
    prob = L.Problem((prep,), p, spec, "full", None)  # the fit's default: no gate (as ab_trees.py)
    args = (u0, L._drives(prob, True)[0], p, spec.prior_center, spec.prior_sigma)
    static = dict(keys=spec.keys, config="full", gating=prob.gating, layout=noisemap.layout_for(p))
    return {"loglik": (L._ll_j, args, static), "gradient": (L._vg_j, args, static), "fisher": (L._sf_j, args, static)}


def montecarlo_program():
    from navjax import mc, mcplan, noisemap, runner

    setup = montecarlo_setup()
    d = mcplan.draw(setup, 64, "curve", 0)
    layout = noisemap.layout_for(setup.p_filter)
    noise = noisemap.noise_from_params(setup.p_filter, layout)
    i0 = np.round((np.asarray(d.outage_starts, float) - setup.win.pre) * setup.win.imu_rate_hz).astype(np.int32)
    args = (d.vehicle, setup.p_true, noise, mc.stack_aiding(setup.configs, layout), runner.gate_thresholds(runner.GATE_PROB),
            d.keys[:64], i0[:64], np.asarray(d.lengths[:64], np.int32))
    return mc.run_chunk, args, dict(win=setup.win)


def measure(fn, args, static):
    ROUNDS.clear()
    t = time.perf_counter()
    traced = fn.trace(*args, **static)
    trace_s = time.perf_counter() - t
    rounds = list(ROUNDS)
    t = time.perf_counter()
    lowered = traced.lower()
    lower_s = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(ARGS.repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    row = {"trace_s": round(trace_s, 2), "lower_s": round(lower_s, 2), "compile_s": round(compile_s, 2),
           "run_s": round(min(runs), 3), "rounds": rounds}
    return row, [np.asarray(x) for x in jax.tree_util.tree_leaves(out)]


def main():
    wanted = ARGS.programs.split(",")
    unknown = set(wanted) - {"loglik", "gradient", "fisher", "montecarlo"}
    if unknown:
        sys.exit(f"ab_trace.py: unknown program(s) {sorted(unknown)}")
    programs = fit_programs() if set(wanted) & {"loglik", "gradient", "fisher"} else {}
    report, saved = {"tree": tree}, {}
    for name in wanted:
        fn, args, static = montecarlo_program() if name == "montecarlo" else programs[name]
        report[name], leaves = measure(fn, args, static)
        saved.update({f"{name}_{i}": x for i, x in enumerate(leaves)})
    if ARGS.save:
        np.savez(ARGS.save, **saved)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
