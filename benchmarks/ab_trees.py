"""Time the filter, its gradient and its Fisher pass for the navjax of a given source tree, so two
commits can be compared side by side (A/B) on one machine in one session.

    git worktree add /tmp/old <commit>
    for i in 1 2; do for T in /tmp/old .; do python benchmarks/ab_trees.py $T; done; done
    python benchmarks/ab_trees.py TREE --forward-only --repeats 40     # the forward run alone, best of 40
    python benchmarks/ab_trees.py TREE --montecarlo                    # the Monte Carlo's runs per minute

Each call prints one JSON line: forward (``runner.run``, ``full``), value-and-gradient of the fit
loss and the score + Fisher information (``tuning.loss``), in seconds per hour of drive, best of
3 after the first call (and the first calls of the last two, which trace and compile them), on
a 10-minute simulated campus drive with the paper sensors (simulated once per tree into
/tmp/navjax_ab_10min/<tree hash>, in that tree's file format).  Alternate the trees and repeat:
the machine's load moves absolute times by tens of percent.
"""

import json
import sys
import time
from pathlib import Path

import argparse  # noqa: E402

_ap = argparse.ArgumentParser(description="time one source tree's filter (module docstring)")
_ap.add_argument("tree", nargs="?", default=".")
_ap.add_argument("--repeats", type=int, default=7, help="forward runs timed after the first (best of)")
_ap.add_argument("--forward-only", action="store_true", help="time the forward run only")
_ap.add_argument("--cost", action="store_true", help="also XLA's cost analysis of the compiled forward program")
_ap.add_argument("--montecarlo", action="store_true",
                 help="time the Monte Carlo instead: navjax.mc.run_study as navjax bench times it (60 s aided, "
                      "20-s outages on curves, four configurations), one 128-run chunk to compile, best of 2 x 512 runs")
ARGS = _ap.parse_args()
tree = str(Path(ARGS.tree).resolve())
sys.path.insert(0, tree)

import jax  # noqa: E402
import numpy as np  # noqa: E402

import navjax  # noqa: E402
from navjax import params as prm  # noqa: E402
from navjax import runner  # noqa: E402
from navjax.io import read_drive  # noqa: E402
from tuning import parameters as tp  # noqa: E402
from tuning.loss import Problem, make_loss  # noqa: E402

from ab_common import montecarlo_setup, ten_minute_drive  # noqa: E402

assert navjax.__file__.startswith(tree), f"navjax imported from {navjax.__file__}, not from {tree}"


def best(f, n=3):
    """``(first call, best of n after it)`` in seconds (the first call traces and compiles)."""
    t = time.perf_counter()
    f()
    first = time.perf_counter() - t
    times = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return first, min(times)


def montecarlo():
    """Runs per minute of navjax.mc.run_study in this tree (the set-up of navjax bench's section)."""
    from navjax import mc, mcplan

    setup = montecarlo_setup()
    d = mcplan.draw(setup, 640, "curve", 0)
    gate = runner.gate_thresholds(runner.GATE_PROB)

    def study(sl):
        return mc.run_study(d.vehicle, setup.p_true, setup.p_filter, d.keys[sl], d.outage_starts[sl], d.lengths[sl],
                            setup.configs, setup.win, gate=gate, chunk=128)

    study(slice(0, 128))
    times = []
    for _ in range(2):
        t = time.perf_counter()
        s = study(slice(128, 640))
        times.append(time.perf_counter() - t)
    rms = np.sqrt(np.mean(np.asarray(s.metrics.horizontal_error_m) ** 2, axis=0))
    print(json.dumps({"tree": tree, "montecarlo_runs_per_minute": 512 / min(times) * 60.0,
                      "horizontal_error_rms_m": dict(zip(setup.configs, map(float, rms)))}))


def main():
    if ARGS.montecarlo:
        montecarlo()
        return
    prep = runner.prepare(read_drive(ten_minute_drive(tree)))
    p = prm.paper()
    hours = float(np.sum(np.asarray(prep.epochs.dt))) / 3600.0
    fwd = best(lambda: runner.run(prep, p, "full").loglik.block_until_ready(), ARGS.repeats)[1]
    extra = forward_cost(prep, p) if ARGS.cost else {}
    if ARGS.forward_only:
        print(json.dumps({"tree": tree, "forward_s_per_h": fwd / hours, "repeats": ARGS.repeats, **extra}))
        return
    spec = tp.make_spec("full", p)
    u0 = tp.to_unconstrained(p, spec)
    loss = make_loss(Problem((prep,), p, spec, "full", None), u0)
    grad_first, grad = best(lambda: loss.value_and_grad(u0)[1].block_until_ready())
    fisher_first, fisher = best(lambda: loss.score_and_fisher(u0)[1].block_until_ready(), 2)
    print(json.dumps({"tree": tree, "forward_s_per_h": fwd / hours, "grad_s_per_h": grad / hours,
                      "grad_over_forward": grad / fwd, "fisher_s_per_h": fisher / hours,
                      "grad_first_call_s": grad_first, "fisher_first_call_s": fisher_first, **extra}))


def forward_cost(prep, p) -> dict:
    """XLA's cost analysis (flops, bytes accessed: of the scan's body, once) of the compiled
    forward program of ``runner.run(prep, p, "full")``, in this tree's own API (the parameter ->
    noise map left filter.py at 414c427; the padding's n_valid came after 9b6a7e5)."""
    import inspect

    from navjax import filter as flt

    if not (Path(tree) / "navjax" / "noisemap.py").exists():  # before the split (the editable
        # install would find the current tree's module instead)
        noise, aid, kw = flt.noise_from_params(p), flt.aiding("full"), {}
    else:
        from navjax import inputs, noisemap

        layout = noisemap.layout_for(p)
        noise, aid, kw = noisemap.noise_from_params(p, layout), inputs.aiding("full", layout), {"layout": layout}
    epochs = prep.epochs
    if "n_valid" in inspect.signature(flt.run).parameters:
        epochs, nb = runner.padded(prep.epochs)
        kw["n_valid"] = np.int32(nb)
    run_jit = jax.jit(flt.run, static_argnames=("checkpoint", "layout", "likelihood_terms", "differentiable"))
    compiled = run_jit.lower(epochs, prep.start, noise, aid, runner.outage_array(()),
                             runner.gate_thresholds(runner.GATE_PROB), **kw).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return {"forward_flops": cost.get("flops"), "forward_bytes_accessed": cost.get("bytes accessed")}


if __name__ == "__main__":
    main()
