"""Monte Carlo throughput and core use for one chunk size on this process's CPU devices.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/mc_devices.py --chunk 64 --runs 512

navjax.mc.run_study as `navjax bench` times it (60 s aided, 20-s outages on curves, the four
configurations, the bench's sensors and profile): one chunk to compile, then ``--rounds`` studies
of ``--runs`` runs.  Each round prints runs per minute and the process's CPU time over the wall
time (how many cores the study kept busy; session 21: 1.3 of 2 on one device, 1.9 on two).
"""

import argparse
import json
import time

import navjax  # noqa: F401  (navjax's XLA options before JAX starts; a user's XLA_FLAGS win)
import jax
import numpy as np

from navjax import mc, runner, sim
from navjax import params as prm
from navjax.bench import suite
from navjax.inputs import CONFIGS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk", type=int, default=None, help="runs per chunk (default navjax.mc.chunk_size)")
    ap.add_argument("--runs", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--vehicle-s", type=float, default=1200.0)
    a = ap.parse_args(argv)
    p = prm.load(suite.SENSORS)
    win = mc.Window(pre=60, length=20, imu_rate_hz=suite.IMU_RATE_HZ)
    vehicle = sim.ideal_imu(sim.profiles.get(suite.PROFILE), duration_s=a.vehicle_s, imu_rate_hz=suite.IMU_RATE_HZ)
    starts = suite.curve_starts(vehicle, win, a.vehicle_s)
    gate = runner.gate_thresholds(runner.GATE_PROB)
    chunk = mc.chunk_size(a.chunk)

    def study(n, seed):
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        st = starts[np.arange(n) % len(starts)]
        return mc.run_study(vehicle, p, p, keys, st, np.full(n, win.length), CONFIGS, win, gate=gate, chunk=chunk)

    study(chunk, 1)
    for r in range(a.rounds):
        t, c = time.perf_counter(), time.process_time()
        study(a.runs, 2 + r)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        print(json.dumps({"devices": len(jax.devices()), "chunk": chunk, "runs": a.runs,
                          "runs_per_minute": a.runs / wall * 60.0, "cpu_over_wall": cpu / wall}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
