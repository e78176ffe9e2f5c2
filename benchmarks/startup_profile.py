"""How long the start-up (``navjax.runner.prepare``) takes, cold and warm, and how many XLA programs it compiles.

    python benchmarks/startup_profile.py DRIVE [DRIVE ...] --report startup.json [--processes 3]

Each drive folder is read and prepared in ``--processes`` fresh Python processes (one after the
other), so every first ``prepare`` is cold: nothing compiled in the process and JAX's persistent
compilation cache off.  In each process ``prepare`` then runs a second time (warm: whatever it
compiled is in the in-process cache).  The report gives, per drive, the best and the median of
the cold and warm times, the XLA programs the first ``prepare`` compiled (counted with
a listener on JAX's compile events) and the seconds per hour of IMU data.

Make a 1-hour 50-Hz drive with
``navjax simulate --profile campus --sensors paper --duration 3600 --imu-rate 50 --seed 0 --out sim1h``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def child(folder_path: str) -> dict:
    """In this (fresh) process: read the drive, then time two prepares."""
    import jax

    import navjax  # noqa: F401  (x64)

    jax.config.update("jax_enable_compilation_cache", False)
    from navjax import runner
    from navjax.io import read_drive

    compiles = _compile_counter()
    t = time.perf_counter()
    folder = read_drive(folder_path)
    read_s = time.perf_counter() - t
    n0 = compiles()
    t = time.perf_counter()
    prep = runner.prepare(folder)
    jax.block_until_ready(prep.epochs)
    cold = time.perf_counter() - t
    n1 = compiles()
    t = time.perf_counter()
    jax.block_until_ready(runner.prepare(folder).epochs)
    warm = time.perf_counter() - t
    return {"read_s": read_s, "prepare_cold_s": cold, "prepare_warm_s": warm, "programs_compiled_cold": n1 - n0,
            "imu_samples": int(len(folder.drive.t)),
            "imu_hours": float(folder.drive.t[-1] - folder.drive.t[0]) / 3600.0,
            "imu_rate_hz": float(1.0 / __import__("numpy").median(__import__("numpy").diff(folder.drive.t)))}


def _compile_counter():
    """A function returning the number of XLA programs compiled so far (JAX's backend compile
    events; its own listener, so that it also counts with the code before navjax.timing)."""
    import jax

    n = [0]

    def listen(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            n[0] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    return lambda: n[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drives", nargs="+", type=Path)
    ap.add_argument("--report", type=Path, required=True)
    ap.add_argument("--processes", type=int, default=3)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(str(args.drives[0]))))
        return 0
    from navjax.bench.suite import machine

    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = {"script": "benchmarks/startup_profile.py", "processes": args.processes, "drives": {}}
    for d in args.drives:
        runs = []
        for _ in range(args.processes):
            p = subprocess.run([sys.executable, str(HERE), str(d), "--child", "--report", os.devnull],
                               capture_output=True, text=True, env=env, check=True)
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
        cold = [r["prepare_cold_s"] for r in runs]
        warm = [r["prepare_warm_s"] for r in runs]
        hours = runs[0]["imu_hours"]
        out["drives"][str(d)] = {
            "imu_samples": runs[0]["imu_samples"], "imu_hours": hours, "imu_rate_hz": runs[0]["imu_rate_hz"],
            "prepare_cold_s": {"best": min(cold), "median": statistics.median(cold)},
            "prepare_warm_s": {"best": min(warm), "median": statistics.median(warm)},
            "prepare_cold_s_per_hour": min(cold) / hours,
            "programs_compiled_cold": runs[0]["programs_compiled_cold"],
            "read_s": {"best": min(r["read_s"] for r in runs)},
            "runs": runs,
        }
        r = out["drives"][str(d)]
        print(f"{d}: prepare cold {r['prepare_cold_s']['best']:.3f} s (median {r['prepare_cold_s']['median']:.3f}), "
              f"warm {r['prepare_warm_s']['best']:.3f} s, {r['programs_compiled_cold']} XLA programs compiled; "
              f"{r['prepare_cold_s_per_hour']:.3f} s per hour of {r['imu_rate_hz']:.0f}-Hz data")
    out["machine"] = machine()
    from navjax.report import write_report

    write_report(args.report, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
