"""In-process A/B of the Monte Carlo chunk with the chunk's ``imu_faults`` (navjax.filter.run: no
lane has a flagged IMU sample, so no lane computes the IMU faults' handling) against the
filter's per-epoch choice, which vmap turns into both branches for every lane: one chunk of
``navjax.mc.run_chunk`` (the bench's set-up: campus, paper sensors, 60 s aided, 20-s outages on
curves, four configurations), sharded over the CPU devices as ``mc.run_study`` shards it,
compiled both ways in one process and timed alternately.

    python benchmarks/ab_imu_faults.py [--chunk 64] [--rounds 5]

Prints runs per minute (best and median of the rounds) of each variant and whether their
metrics are the same bits.
"""

import argparse
import sys
import time

from ab_common import alternate, print_runs_per_minute


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunk", type=int, default=None, help="runs per chunk (default: mc.chunk_size's)")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)

    import jax
    import numpy as np
    from jax.sharding import Mesh

    from navjax import filter as flt
    from navjax import mc, noisemap, runner, sim
    from navjax import params as prm
    from navjax.bench.suite import IMU_RATE_HZ, PROFILE, SENSORS, curve_starts
    from navjax.inputs import CONFIGS

    chunk = mc.chunk_size(args.chunk)
    p = prm.load(SENSORS)
    win = mc.Window(pre=60, length=20, imu_rate_hz=IMU_RATE_HZ)
    vehicle = jax.tree_util.tree_map(np.asarray, sim.ideal_imu(sim.profiles.get(PROFILE), duration_s=1200.0,
                                                               imu_rate_hz=IMU_RATE_HZ))
    starts = curve_starts(vehicle, win, 1200.0)
    layout = noisemap.layout_for(p)
    mesh = Mesh(np.array(jax.devices()), ("runs",))
    st = starts[np.arange(chunk) % len(starts)]
    batch = [mc.shard_batch(x, mesh) for x in (np.asarray(jax.random.split(jax.random.PRNGKey(2), chunk)),
                                                np.round((st - win.pre) * IMU_RATE_HZ).astype(np.int32),
                                                np.full(chunk, win.length, dtype=np.int32))]
    call = (vehicle, p, noisemap.noise_from_params(p, layout), mc.stack_aiding(CONFIGS, layout),
            runner.gate_thresholds(runner.GATE_PROB), *batch)
    run = flt.run

    def per_epoch(*a, imu_faults=None, **k):
        return run(*a, **k)

    variants = {"per epoch": per_epoch, "chunk": run}
    compiled = {}
    try:
        for name, f in variants.items():
            flt.run = f  # read when the program is traced
            t = time.perf_counter()
            compiled[name] = jax.jit(lambda *a: mc.run_chunk.__wrapped__(*a, win=win)).lower(*call).compile()
            print(f"{name}: compiled in {time.perf_counter() - t:.1f} s", flush=True)
    finally:
        flt.run = run
    times, out = alternate(compiled, call, args.rounds)
    print_runs_per_minute(times, chunk)
    same = True
    for field, a, b in zip(out["per epoch"]._fields, out["per epoch"], out["chunk"]):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if not np.array_equal(a, b, equal_nan=True):
            same = False
            d = np.nanmax(np.abs(a - b))
            print(f"  {field}: largest difference {d:.3g} (largest value {np.nanmax(np.abs(a)):.3g})")
    print(f"chunk of {chunk} runs on {len(jax.devices())} devices; the same metrics, bit for bit: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
