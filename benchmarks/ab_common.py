"""What the A/B scripts of this folder share: the 10-minute drive of one source tree, the Monte Carlo
set-up of navjax bench's section, and the alternated timing of compiled programs.

The scripts run as ``python benchmarks/NAME.py``, so this folder is on ``sys.path``; the functions
import navjax when called, so a script that put another tree first on ``sys.path`` gets that
tree's navjax.
"""

import hashlib
import time
from pathlib import Path


def ten_minute_drive(tree: str) -> Path:
    """A 10-minute simulated campus drive with the paper sensors, written once per source tree into
    /tmp/navjax_ab_10min/<tree hash> in that tree's file format (the 13-column gnss.txt changed
    order at 43c3698, and each reader refuses the other's)."""
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import write_drive

    drive = Path("/tmp/navjax_ab_10min") / hashlib.sha1(tree.encode()).hexdigest()[:12]
    if not drive.exists():
        d = sim.simulate(sim.profiles.get("campus"), prm.paper(), jax.random.PRNGKey(3), duration_s=600.0)
        a = sim.to_folder_arrays(d)
        cfg = a.pop("config")
        write_drive(drive, config=cfg, **a)
    return drive


def montecarlo_setup():
    """navjax.mcplan.Setup of navjax bench's Monte Carlo section: campus, paper sensors, 60 s aided,
    20-s outages on curves, four configurations."""
    from navjax import mcplan

    return mcplan.Setup(profile="campus", params="paper", sensors=None, configs=mcplan.DEFAULT_CONFIGS,
                        outage_length=20, lengths=None, pre=60, duration=1200, min_yaw_rate=5.0)


def alternate(compiled: dict, call, rounds: int):
    """Run each compiled program on ``call`` in turn, ``rounds`` times: ({name: seconds of each
    round}, {name: its last output})."""
    import jax

    times, out = {k: [] for k in compiled}, {}
    for _ in range(rounds):
        for name, c in compiled.items():
            t = time.perf_counter()
            out[name] = jax.block_until_ready(c(*call))
            times[name].append(time.perf_counter() - t)
    return times, out


def print_runs_per_minute(times: dict, runs: int, width: int = 10) -> None:
    """One line a program of :func:`alternate`'s times: runs a minute, best and median."""
    import numpy as np

    for name, ts in times.items():
        print(f"{name:{width}s} runs/min best {runs / min(ts) * 60:6.0f}  median {runs / np.median(ts) * 60:6.0f}"
              f"  ({', '.join(f'{x:.2f}' for x in ts)} s)")
