"""Where a Monte Carlo chunk's time goes, by navjax function: a profile of one chunk of
``navjax.mc.run_chunk`` (the bench's set-up: the campus profile, the paper sensors, 60 s aided,
20-s outages on curves, four configurations), with each XLA operation charged to the innermost
navjax function that made it.  ``--drive FOLDER`` profiles one run of the filter instead
(``navjax.runner.run(prep, paper, "full")``, what ``navjax run`` and the bench's
``filter_s_per_hour`` time).

    python benchmarks/mc_profile.py --chunk 256 --report mc_profile.json [--top 25]
    python benchmarks/mc_profile.py --drive FOLDER --report filter_profile.json

How: the functions named in ``LABELLED`` are wrapped in ``jax.named_scope`` before the program is
traced, so each operation's ``op_name`` in XLA's optimized module (dumped with ``--xla_dump_to``)
holds the scopes it came from; ``jax.profiler`` records every operation's run time on the CPU
(the trace's events are named by operation); an event's time without the events nested in it
is charged to the innermost scope of its operation (a fusion: the scope most of its fused
operations have).  ``<none>`` is outside every labelled function (the scans' own bookkeeping,
the metrics), ``?`` an operation with no name in the module.

The profile is of one chunk after a first one that compiles; the profiler costs some time of its
own, so read the shares, not the absolute times, and compare runs on the same machine.  On one
lane (``--drive``) that cost is large beside the operations (a 300-s drive: 1.8 s under the
profiler, about 0.1 s without at the 1 s/h measured beside); the strapdown's share read 61 % there (session 22), and the
filter with the strapdown replaced by a stub ran in 0.40 against 0.98 s/h (about 60 %).
"""

import argparse
import collections
import functools
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

# (module, functions) wrapped in a named scope each
LABELLED = {
    "navjax.filter": ["_mechanize_epoch", "_latches", "_segments", "_imu_flags", "_imu_errors", "_imu_clean",
                      "_imu_noise_if_flagged", "_transitions", "_propagate", "_stack", "_rows_available", "_gate",
                      "_feedback", "_apply", "_loglik_rest", "_inflate", "_carry_baro_reading"],
    "navjax.error_model": ["system_matrix_core", "discretize"],
    "navjax.kalman": ["update", "density", "mask_rows"],
    "navjax.mc": ["simulate_window", "window_epochs", "_metrics", "_perturbed_start"],
    "navjax.sim.sensors": ["draw_constants", "true_motion", "imu_measurements", "gnss_measurements",
                           "odometer_measurements", "barometer_measurements", "slip", "mount", "_normal"],
}
PREFIX = "NJ_"
# the Python thread waiting for a result (no operation of the program): a third of a chunk's
# events by time, charged to "?" before session 24
HOST_WAITS = ("np.asarray(jax.Array)",)


def _label(mods):
    import jax

    for mod, names in LABELLED.items():
        m = mods[mod]
        for name in names:
            f = getattr(m, name)

            @functools.wraps(f)
            def g(*a, _f=f, _n=name, **k):
                with jax.named_scope(PREFIX + _n):
                    return _f(*a, **k)

            setattr(m, name, g)


def _self_times(trace_dir):
    """{operation name: its time without the events nested in it [us]} over the trace."""
    f = glob.glob(os.path.join(trace_dir, "plugins", "profile", "*", "*.trace.json.gz"))[0]
    events = [e for e in json.load(gzip.open(f))["traceEvents"]
              if e.get("ph") == "X" and not e["name"].startswith("$") and "ThunkExecutor" not in e["name"]
              and e["name"] not in HOST_WAITS]
    by_thread = collections.defaultdict(list)
    for e in events:
        by_thread[(e["pid"], e["tid"])].append(e)
    own = collections.Counter()
    for es in by_thread.values():
        es.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []
        for e in es:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] <= e["ts"]:
                stack.pop()
            if stack:
                own[stack[-1]["name"]] -= e["dur"]
            own[e["name"]] += e["dur"]
            stack.append(e)
    return own


def _scopes(dump_dir, module="jit_run_chunk"):
    """{operation name: its innermost labelled scope} from the optimized module ``module``."""
    text = Path(glob.glob(os.path.join(dump_dir, f"*{module}.cpu_after_optimizations.txt"))[0]).read_text()
    comps, op, calls, cur = {}, {}, {}, None
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m and not line.startswith(" "):
            cur = m.group(1)
            comps[cur] = []
            continue
        m = re.match(r"^\s+(?:ROOT )?%?([\w.\-]+) = ", line)
        if m and cur:
            name = m.group(1)
            comps[cur].append(name)
            s = re.search(r'op_name="([^"]+)"', line)
            if s:
                op[name] = s.group(1)
            c = re.search(r"calls=%?([\w.\-]+)", line)
            if c:
                calls[name] = c.group(1)

    def label(o):
        found = re.findall(PREFIX + r"(\w+)", o)
        return found[-1] if found else "<none>"

    def where(name):
        if name in op:
            return label(op[name])
        inner = collections.Counter(label(op[n]) for n in comps.get(calls.get(name), []) if n in op)
        return inner.most_common(1)[0][0] if inner else "?"

    return where


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunk", type=int, default=256, help="runs in the profiled chunk")
    ap.add_argument("--report", type=Path, help="write the shares as JSON here")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--drive", type=Path, help="profile one filter run of this drive folder instead")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="navjax_mc_profile_"))
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_dump_to={work / 'hlo'} --xla_dump_hlo_as_text --xla_dump_hlo_pass_re=^$")
    import importlib

    import jax
    import numpy as np

    import navjax  # noqa: F401  (x64)

    mods = {name: importlib.import_module(name) for name in LABELLED}
    _label(mods)
    from navjax import mc, runner, sim
    from navjax import params as prm
    from navjax.bench.suite import IMU_RATE_HZ, PROFILE, SENSORS, curve_starts
    from navjax.inputs import CONFIGS

    p = prm.load(SENSORS)
    win = mc.Window(pre=60, length=20, imu_rate_hz=IMU_RATE_HZ)
    vehicle = sim.ideal_imu(sim.profiles.get(PROFILE), duration_s=1200.0, imu_rate_hz=IMU_RATE_HZ)
    starts = curve_starts(vehicle, win, 1200.0)
    gate = runner.gate_thresholds(runner.GATE_PROB)

    if args.drive is None:
        what, module = f"one chunk of {args.chunk} runs x {len(CONFIGS)} configurations", "jit_run_chunk"

        def study(key):
            keys = jax.random.split(jax.random.PRNGKey(key), args.chunk)
            st = starts[np.arange(args.chunk) % len(starts)]
            return mc.run_study(vehicle, p, p, keys, st, np.full(args.chunk, win.length), CONFIGS, win, gate=gate,
                                chunk=args.chunk)
    else:
        from navjax.io import read_drive

        prep = runner.prepare(read_drive(args.drive))
        what, module = f"one filter run of {args.drive} ({prep.epochs.t_end.shape[0]} epochs, full)", "jit__run_jit"

        def study(key):
            return jax.block_until_ready(runner.run(prep, prm.paper(), "full"))

    study(1)  # compiles
    jax.profiler.start_trace(str(work / "trace"))
    t = time.perf_counter()
    study(2)
    wall = time.perf_counter() - t
    jax.profiler.stop_trace()
    own, where = _self_times(work / "trace"), _scopes(work / "hlo", module)
    by = collections.Counter()
    for name, us in own.items():
        by[where(name)] += us
    total = sum(by.values())
    rows = [{"function": k, "s": v / 1e6, "share": v / total} for k, v in by.most_common()]
    rate = f" ({args.chunk / wall * 60:.0f} runs/min)" if args.drive is None else ""
    print(f"{what}: {wall:.2f} s under the profiler{rate}, {total / 1e6:.2f} s of operations")
    for r in rows[: args.top]:
        print(f"  {r['share'] * 100:5.1f} %  {r['s']:7.3f} s  {r['function']}")
    if args.report:
        from navjax.bench.suite import machine

        out = {"what": what, "chunk": args.chunk, "configs": list(CONFIGS), "wall_s": wall, "operations_s": total / 1e6,
               "functions": rows, "machine": machine()}
        tmp = args.report.with_suffix(args.report.suffix + ".tmp")
        tmp.write_text(json.dumps(out, indent=2))
        tmp.replace(args.report)
        print(f"wrote {args.report}")


if __name__ == "__main__":
    sys.exit(main())
