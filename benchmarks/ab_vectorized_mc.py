"""In-process A/B of the Monte Carlo's vectorized filter (session 18) against the forms before it:
one chunk of ``navjax.mc.run_chunk`` (the bench's set-up: campus, paper sensors, 60 s aided, 20-s
outages on curves, four configurations) compiled four ways in one process and timed alternately,
so that the machine's load moves every variant alike.

    python benchmarks/ab_vectorized_mc.py [--chunk 256] [--rounds 3] [--old-rev 229bf73]

Variants: ``before`` (the strapdown of ``--old-rev``'s navjax/ins.py, read with ``git show``, and
the whole-matrix discretization), ``vectorized`` (this tree), ``strapdown only`` and
``discretization only``.  Prints runs per minute (best and median of the rounds) and the largest
difference of the outage-end horizontal error between ``before`` and ``vectorized``.
"""

import argparse
import subprocess
import sys
import types
from pathlib import Path

from ab_common import alternate, print_runs_per_minute

ROOT = Path(__file__).resolve().parents[1]


def _old_ins(rev: str):
    """navjax/ins.py of ``rev`` as a module, its mech_step wrapped to this tree's Mech type."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:navjax/ins.py"], check=True,
                         capture_output=True, text=True).stdout
    mod = types.ModuleType("navjax_ins_" + rev)
    exec(compile(src, f"{rev}:navjax/ins.py", "exec"), mod.__dict__)
    from navjax import ins

    def mech_step(m, dtheta, dvel, dt, ref=None):
        r = mod.mech_step(mod.Mech(mod.NavState(*m.nav), m.dtheta_prev, m.dvel_prev), dtheta, dvel, dt)
        return ins.Mech(ins.NavState(*r.nav), r.dtheta_prev, r.dvel_prev)

    return mech_step


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--old-rev", default="229bf73", help="the commit whose strapdown is 'before'")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from navjax import error_model, mc, noisemap, runner, sim
    from navjax import ins
    from navjax import params as prm
    from navjax.bench.suite import IMU_RATE_HZ, PROFILE, SENSORS, curve_starts
    from navjax.inputs import CONFIGS

    new_mech, new_disc = ins.mech_step, error_model.discretize
    old_mech = _old_ins(args.old_rev)

    def old_disc(F, q, T, squarings=4, coupled=None, driven=None):
        return new_disc(F, q, T, squarings, coupled)

    variants = {"before": (old_mech, old_disc), "vectorized": (new_mech, new_disc),
                "strapdown only": (new_mech, old_disc), "discretization only": (old_mech, new_disc)}
    p = prm.load(SENSORS)
    win = mc.Window(pre=60, length=20, imu_rate_hz=IMU_RATE_HZ)
    vehicle = sim.ideal_imu(sim.profiles.get(PROFILE), duration_s=1200.0, imu_rate_hz=IMU_RATE_HZ)
    starts = curve_starts(vehicle, win, 1200.0)
    gate = runner.gate_thresholds(runner.GATE_PROB)
    layout = noisemap.layout_for(p)
    noise, aids = noisemap.noise_from_params(p, layout), mc.stack_aiding(CONFIGS, layout)
    keys = jax.random.split(jax.random.PRNGKey(2), args.chunk)
    st = starts[np.arange(args.chunk) % len(starts)]
    i0 = jnp.asarray(np.round((st - win.pre) * IMU_RATE_HZ).astype(np.int32))
    lens = jnp.full(args.chunk, win.length, dtype=jnp.int32)
    call = (vehicle, p, noise, aids, gate, keys, i0, lens)
    compiled = {}
    try:
        for name, (m, d) in variants.items():
            ins.mech_step, error_model.discretize = m, d  # read when the program is traced
            compiled[name] = jax.jit(lambda *a: mc.run_chunk.__wrapped__(*a, win=win)).lower(*call).compile()
    finally:
        ins.mech_step, error_model.discretize = new_mech, new_disc
    times, out = alternate(compiled, call, args.rounds)
    print_runs_per_minute(times, args.chunk, width=22)
    d = jnp.max(jnp.abs(out["before"].horizontal_error_m - out["vectorized"].horizontal_error_m))
    print(f"largest difference of the outage-end horizontal error, before vs vectorized: {float(d):.2e} m")


if __name__ == "__main__":
    sys.exit(main())
