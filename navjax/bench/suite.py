"""The navjax speed benchmark: filter, gradient, compile, memory, NumPy reference, Monte Carlo, fit, peers.

    navjax bench --report bench.json [--hours 1.0] [--quick] [--profile] [--no-peers]
    python -m navjax.bench.suite --report bench.json  (the same suite; also python benchmarks/bench.py)

Everything runs on a simulated campus drive (``navjax.sim.profiles.campus``) with the ``paper``
sensors, IMU at 50 Hz, GNSS/odometer/barometer at 1 Hz, the ``full`` configuration, on the CPU
of the machine the suite runs on.  The persistent JAX compilation cache is turned off (so
``compile_s`` is a real compile); the in-process cache is not, so each jitted function is
compiled once and the steady-state timings are after that.  See benchmarks/README.md for the
keys, targets and the findings of the last profile.

The suite is a set of functions (``run_suite`` runs them all and returns the report dict); each
section records ``{"error": ...}`` instead of stopping the suite when it fails.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, NamedTuple


# key: (comparison, target); None: recorded without a target
TARGETS = {
    "filter_s_per_hour": ("<=", 1.0),
    "grad_s_per_hour": None,
    "grad_over_filter": ("<=", 5.0),
    "compile_s": ("<=", 5.0),  # issue 18
    "peak_rss_mb": ("<=", 2000.0),
    "numpy_s_per_hour": None,
    "speedup_vs_numpy": (">=", 30.0),
    "montecarlo_runs_per_minute": (">=", 5000.0),
    "fit_s_10min": ("<=", 60.0),
    "fit_s_10min_adam": None,
    "run_1h_cold_s": ("<=", 10.0),
    "run_1h_warm_s": ("<=", 3.0),
}
KEYS = tuple(TARGETS)
# the sections of the suite, in the order they run; "profile" only on request
SECTIONS = ("filter", "grad", "numpy", "peak_rss", "montecarlo", "fit", "pyins", "end_to_end", "compile_by_length",
            "profile")
DEFAULT_SECTIONS = SECTIONS[:-1]
CONFIG = "full"
PROFILE = "campus"
SENSORS = "paper"
IMU_RATE_HZ = 50.0


class Sizes(NamedTuple):
    """How big each section is (the defaults are the full benchmark)."""

    drive_s: float = 3600.0  # the main drive (filter, gradient, peak RSS, pyins)
    repeats: int = 3  # best of this many steady-state runs (filter, gradient)
    numpy_s: float = 300.0  # filtered seconds of the NumPy reference run
    mc_runs: int = 512  # timed Monte Carlo runs (after one warm-up chunk)
    mc_chunk: int | None = None  # None: navjax.mc.chunk_size (32 runs per CPU device, one device per core)
    mc_vehicle_s: float = 1200.0  # profile span the Monte Carlo windows are placed in
    fit_drive_s: float = 600.0
    fit_steps: int | None = None  # None: tuning.optimize.Options() default
    compile_lengths_s: tuple = (600.0, 3600.0, 10800.0)  # drives of the compile_by_length section
    seed: int = 0

    @classmethod
    def for_run(cls, hours: float = 1.0, quick: bool = False) -> "Sizes":
        """``hours`` of main drive (whole seconds, at least 120: the campus start-up needs 60 s of
        standstill and some driving); ``quick``: a five-minute drive per hour asked for."""
        if quick:
            return cls(drive_s=float(max(120, round(300.0 * hours))), repeats=2, numpy_s=60.0, mc_runs=64, mc_chunk=32,
                       mc_vehicle_s=400.0, fit_drive_s=180.0, fit_steps=20, compile_lengths_s=(180.0, 600.0))
        return cls(drive_s=float(max(120, round(3600.0 * hours))))

    @classmethod
    def tiny(cls) -> "Sizes":
        """The smallest run that exercises every section (the smoke test)."""
        return cls(drive_s=120.0, repeats=1, numpy_s=10.0, mc_runs=2, mc_chunk=2, mc_vehicle_s=240.0,
                   fit_drive_s=120.0, fit_steps=2, compile_lengths_s=(120.0,))


# --------------------------------------------------------------------------------- helpers


def log(msg: str) -> None:
    """Progress on stderr, with the time since the suite started."""
    t = time.perf_counter() - _T0[0]
    print(f"[bench {t:7.1f} s] {msg}", file=sys.stderr, flush=True)


_T0 = [time.perf_counter()]


def _block(x):
    import jax

    jax.tree_util.tree_map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, x)
    return x


def timed(fn: Callable, repeats: int = 1, runs: list | None = None):
    """(first call seconds, best of ``repeats`` later calls, last result); ``runs``: a list that
    gets every later call's seconds (the spread tells how noisy the machine was)."""
    t = time.perf_counter()
    out = _block(fn())
    first = time.perf_counter() - t
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = _block(fn())
        dt = time.perf_counter() - t
        best = min(best, dt)
        if runs is not None:
            runs.append(dt)
    return first, best, out


def load_average() -> list | None:
    """The 1-, 5- and 15-minute load averages (os.getloadavg), None where there are none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def vm_hwm_mb() -> float:
    """Peak resident set size of this process [MB]: VmHWM, else ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / 2**20


def vm_rss_mb() -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def set_persistent_cache(path=None) -> None:
    """``None``: off, so a compile in this process is a real compile (the CLI turns the
    persistent cache on); a folder: use it (the smoke test shares compiles between processes).
    Takes effect only before this process's first compile."""
    import jax

    if path is not None:
        from navjax import compilecache

        compilecache.enable(path)
        return
    try:
        jax.config.update("jax_enable_compilation_cache", False)
    except Exception:  # noqa: BLE001  (an older jax without the flag)
        pass


def machine() -> dict:
    import jax
    import jaxlib
    import numpy as np

    cpu = None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from navjax.xla import usable_cores

    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        mem = None
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_model": cpu or platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable_cores(),
        "memory_gib": round(mem, 1) if mem else None,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "device": str(jax.devices()[0]),
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
        "x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS"),
    }


def _section(report: dict, name: str, fn: Callable, *args, **kw):
    """Run a section; on failure record its error under ``errors`` and return None."""
    t = time.perf_counter()
    log(f"{name} ...")
    load = report.setdefault("load_average", {})  # of the machine, at each section's start and end
    load[name] = {"start": load_average()}
    try:
        out = fn(*args, **kw)
    except Exception as e:  # noqa: BLE001  (a benchmark reports, it does not stop)
        msg = f"{type(e).__name__}: {e}"
        report.setdefault("errors", {})[name] = msg
        log(f"{name} FAILED: {msg}")
        traceback.print_exc(file=sys.stderr)
        return None
    finally:
        load[name]["end"] = load_average()
    log(f"{name} done in {time.perf_counter() - t:.1f} s")
    return out


# --------------------------------------------------------------------------------- the drive


class Drive(NamedTuple):
    folder: object  # navjax.io.DriveFolder
    prep: object  # navjax.runner.Prepared
    params: object  # navjax.params.Params
    description: dict


def simulate_folder(duration_s: float, root: Path, *, seed: int = 0, name: str | None = None, sensors=None,
                    sensors_name: str = SENSORS) -> Path:
    """Simulate a campus drive and write it as a drive folder (``sensors``: a navjax.params.Params
    for the simulator; default the ``SENSORS`` file); returns its path."""
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import write_drive

    p = prm.load(SENSORS) if sensors is None else sensors
    d = sim.simulate(sim.profiles.get(PROFILE), p, jax.random.PRNGKey(seed), duration_s=duration_s,
                     imu_rate_hz=IMU_RATE_HZ)
    arrays = sim.to_folder_arrays(d, profile=PROFILE, seed=seed, sensors_name=sensors_name)
    cfg = arrays.pop("config")
    path = Path(root) / (name or f"{PROFILE}_{duration_s:g}s_seed{seed}")
    write_drive(path, config=cfg, **arrays)
    return path


def make_drive(duration_s: float, root: Path, *, seed: int = 0, name: str | None = None, sensors=None,
               sensors_name: str = SENSORS) -> Drive:
    """Simulate a campus drive, write it as a drive folder, read it back and prepare it
    (``sensors``: a navjax.params.Params for the simulator; default the ``SENSORS`` file)."""
    import numpy as np

    from navjax import params as prm
    from navjax import runner
    from navjax.io import read_drive

    p = prm.load(SENSORS) if sensors is None else sensors
    t = time.perf_counter()
    path = simulate_folder(duration_s, root, seed=seed, name=name, sensors=p, sensors_name=sensors_name)
    sim_s = time.perf_counter() - t
    folder = read_drive(path)
    prep = runner.prepare(folder)
    ep = prep.epochs
    filtered = float(np.sum(np.asarray(ep.dt)))
    desc = {
        "profile": PROFILE,
        "sensors": sensors_name,
        "seed": seed,
        "duration_s": float(duration_s),
        "imu_rate_hz": IMU_RATE_HZ,
        "aiding_rates_hz": {"gnss": 1.0, "odometer": 1.0, "barometer": 1.0},
        "imu_samples": int(len(folder.drive.t)),
        "epochs": int(ep.dt.shape[0]),
        "epoch_samples": int(prep.K),
        "filtered_s": filtered,
        "static_s": float(prep.info.static_s),
        "config": CONFIG,
        "simulate_and_write_s": sim_s,
        "path": str(path),
    }
    return Drive(folder, prep, p, desc)


def truncated(prep, seconds: float):
    """The first epochs of a prepared drive covering ``seconds`` (a shorter run of the same drive)."""
    import jax
    import numpy as np

    dt = np.asarray(prep.epochs.dt)
    n = int(np.searchsorted(np.cumsum(dt.sum(axis=1)), seconds - 1e-9) + 1)
    n = max(1, min(n, dt.shape[0]))
    return prep._replace(epochs=jax.tree_util.tree_map(lambda a: a[:n], prep.epochs))


def _hours(prep) -> float:
    import numpy as np

    return float(np.sum(np.asarray(prep.epochs.dt))) / 3600.0


# --------------------------------------------------------------------------------- sections


def bench_filter(drive: Drive, repeats: int = 3, config: str = CONFIG) -> dict:
    """One filter run after compile, best of ``repeats``, scaled to 1 h; compile = first - best."""
    from navjax import runner

    runs = []
    first, best, res = timed(lambda: runner.run(drive.prep, drive.params, config).loglik, repeats, runs)
    h = _hours(drive.prep)
    return {
        "config": config,
        "first_call_s": first,
        "run_s": best,
        "runs_s": runs,
        "repeats": repeats,
        "filtered_hours": h,
        "s_per_hour": best / h,
        "compile_s": max(first - best, 0.0),
        "loglik": float(res),
    }


def grad_problem(prep, params, config: str = CONFIG):
    """tuning's loss on one drive: Problem, u0 (log of tuning.parameters.DEFAULT, paper values)."""
    from tuning import parameters as tp
    from tuning.loss import Problem

    spec = tp.make_spec(config, params)
    # gating=None as fit_drives' default; the gate costs the same either way (thresholds are data)
    prob = Problem((prep,), params, spec, config, None)
    return prob, tp.to_unconstrained(params, spec)


def bench_grad(drive: Drive, repeats: int = 3, config: str = CONFIG) -> dict:
    """value_and_grad of tuning's loss (the normalized negative log-likelihood) w.r.t. the log
    noise parameters, after compile."""
    import numpy as np

    from tuning.loss import make_loss

    prob, u0 = grad_problem(drive.prep, drive.params, config)
    t = time.perf_counter()
    loss = make_loss(prob, u0)  # compiles and runs the log-likelihood once (for the row count)
    make_s = time.perf_counter() - t
    runs = []
    first, best, (v, g) = timed(lambda: loss.value_and_grad(u0), repeats, runs)
    h = _hours(drive.prep)
    g = np.asarray(g)
    return {
        "config": config,
        "loss": "tuning.loss.make_loss(...).value_and_grad (jax.value_and_grad of -loglik/rows)",
        "parameters": list(prob.spec.keys),
        "make_loss_s": make_s,
        "first_call_s": first,
        "compile_s": max(first - best, 0.0),
        "run_s": best,
        "runs_s": runs,
        "repeats": repeats,
        "filtered_hours": h,
        "s_per_hour": best / h,
        "value": float(v),
        "grad_norm": float(np.linalg.norm(g)),
        "grad_finite": bool(np.all(np.isfinite(g))),
    }


def bench_numpy(drive: Drive, seconds: float, config: str = CONFIG) -> dict:
    """navjax.bench.numpy_reference.time_numpy_reference on the first ``seconds`` of the drive."""
    from navjax.bench import numpy_reference as ref
    short = truncated(drive.prep, seconds)
    r = ref.time_numpy_reference(short, drive.params, config)
    return {
        "config": config,
        "seconds": r["seconds"],
        "simulated_s": r["simulated_s"],
        "samples_per_s": r["samples_per_s"],
        "s_per_hour": r["seconds"] / r["simulated_s"] * 3600.0,
    }


def peak_rss_child(folder_path: str, config: str = CONFIG, compile_cache=None) -> dict:
    """In a fresh process: read, prepare and compute the gradient once; VmHWM at the end."""
    import navjax  # noqa: F401  (x64)

    set_persistent_cache(compile_cache)
    from navjax import params as prm
    from navjax import runner
    from navjax.io import read_drive
    from tuning.loss import make_loss

    t = time.perf_counter()
    base = vm_hwm_mb()
    folder = read_drive(folder_path)
    prep = runner.prepare(folder)
    p = prm.load(SENSORS)
    prob, u0 = grad_problem(prep, p, config)
    before = vm_hwm_mb()
    loss = make_loss(prob, u0)
    v, g = loss.value_and_grad(u0)
    _block(g)
    return {
        "peak_rss_mb": vm_hwm_mb(),
        "rss_after_imports_mb": base,
        "rss_before_gradient_mb": before,
        "rss_end_mb": vm_rss_mb(),
        "wall_s": time.perf_counter() - t,
        "value": float(v),
    }


def bench_peak_rss(drive: Drive, config: str = CONFIG, timeout_s: float = 1800.0, compile_cache=None) -> dict:
    """Peak RSS of a separate process that computes the gradient on the drive."""
    cmd = [sys.executable, "-m", "navjax.bench.suite", "--rss-child", drive.description["path"], "--config", config]
    if compile_cache is not None:
        cmd += ["--compile-cache", str(compile_cache)]
    env = dict(os.environ)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-5:]
        raise RuntimeError(f"child exited {p.returncode}: {' | '.join(tail)}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["method"] = "VmHWM of /proc/self/status in a fresh python process (compile included)"
    return out


def navjax_command() -> list:
    """The ``navjax`` program of this environment (beside ``sys.executable``), else ``python -m navjax.cli``."""
    exe = Path(sys.executable).parent / "navjax"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "navjax.cli"]


def bench_end_to_end(drive: Drive, root: Path, config: str = CONFIG, timeout_s: float = 1800.0) -> dict:
    """What a user waits for: ``navjax run DRIVE --config full --report R`` as a fresh process on
    the bench drive, twice with one new, empty JAX compilation cache (``XDG_CACHE_HOME`` pointed
    at a temporary folder): ``cold`` compiles everything, ``warm`` finds it in the cache.  The
    wall time is the child's whole life as seen from here (interpreter start to exit); the
    child's own ``timings_s`` (navjax.timing) say where it went."""
    cache = Path(tempfile.mkdtemp(prefix="navjax-bench-cache-", dir=root))
    env = dict(os.environ)
    env["XDG_CACHE_HOME"] = str(cache)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = {"command": None, "drive_s": drive.description["duration_s"], "cache": "a new empty folder for cold, "
           "the same folder again for warm"}
    for name in ("cold", "warm"):
        rep = root / f"end_to_end_{name}.json"
        out["command"] = f"navjax run {drive.description['path']} --config {config} --report {rep}"
        out[name] = _navjax_run(drive.description["path"], rep, env, config, timeout_s)
    out["run_cold_s"], out["run_warm_s"] = out["cold"]["wall_s"], out["warm"]["wall_s"]
    shutil.rmtree(cache, ignore_errors=True)
    return out


def _navjax_run(folder, report: Path, env: dict, config: str, timeout_s: float) -> dict:
    """``navjax run FOLDER --config CONFIG --report REPORT`` as a fresh process: its wall time
    (interpreter start to exit, seen from here) and what its report says about the time."""
    cmd = navjax_command() + ["run", str(folder), "--config", config, "--report", str(report)]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    wall = time.perf_counter() - t
    if p.returncode not in (0, 3):  # 3: numerical faults, the timing still counts
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"navjax run exited {p.returncode}: {' | '.join(tail)}")
    r = json.loads(report.read_text())
    t_s = r["timings_s"]
    return {"wall_s": wall, "compile_s": t_s["compile"], "compiled_programs": r["compiled_programs"],
            "epochs": r["epochs"], "epoch_samples": r["epoch_samples"], "timings_s": t_s, "exit": p.returncode, "log_likelihood": r["log_likelihood"]}


def _cache_entries(cache: Path) -> int:
    return sum(1 for x in cache.rglob("*") if x.is_file())


def bench_compile_by_length(lengths_s, root: Path, config: str = CONFIG, seed: int = 0,
                            timeout_s: float = 1800.0) -> dict:
    """``compile_s`` of ``navjax run`` by drive length (issue 18 item 3): for each length, a fresh
    process with a new, empty JAX compilation cache (``XDG_CACHE_HOME`` a new folder: ``cold``),
    the same drive again with that cache (``warm``), and then a second drive of another length
    whose epoch count pads to the same bucket (navjax.epochs.bucket), with the same cache
    (``other_length``: everything it needs is in the cache, nothing is compiled).  ``compile_s``
    is the child's ``timings_s.compile`` (tracing, lowering and compiling or loading from the
    cache, navjax.timing); ``cache_entries_added`` counts the files the run added to the cache (0:
    every program was a hit).  Drives are simulated into ``root`` unless there already."""
    from navjax.epochs import bucket

    out = {"command": f"navjax run DRIVE --config {config} --report R (fresh process; XDG_CACHE_HOME: a new "
                      "empty folder per length for cold, the same folder for warm and other_length)",
           "lengths": []}
    by_length = {}
    for length in lengths_s:
        path = Path(root) / f"{PROFILE}_{length:g}s_seed{seed}"
        if not path.is_dir():
            simulate_folder(length, root, seed=seed)
        cache = Path(tempfile.mkdtemp(prefix="navjax-compile-cache-", dir=root))
        env = dict(os.environ)
        env["XDG_CACHE_HOME"] = str(cache)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        row = {"drive_s": float(length)}
        for name in ("cold", "warm"):
            n0 = _cache_entries(cache)
            row[name] = _navjax_run(path, Path(root) / f"compile_{length:g}_{name}.json", env, config, timeout_s)
            row[name]["cache_entries_added"] = _cache_entries(cache) - n0
        nb = row["cold"]["epochs"]
        b = bucket(nb)
        lo = max(k for k in range(1, b) if bucket(k) < b) + 1 if b > 4 else 1  # the bucket's smallest count
        nb2 = (lo + b) // 2 if (lo + b) // 2 != nb else (lo + b) // 2 + 1
        length2 = float(length + (nb2 - nb) * row["cold"]["epoch_samples"] / IMU_RATE_HZ)
        path2 = Path(root) / f"{PROFILE}_{length2:g}s_seed{seed}"
        if not path2.is_dir():
            simulate_folder(length2, root, seed=seed)
        n0 = _cache_entries(cache)
        other = _navjax_run(path2, Path(root) / f"compile_{length:g}_other.json", env, config, timeout_s)
        other["cache_entries_added"] = _cache_entries(cache) - n0
        other["drive_s"] = length2
        row["other_length"] = other
        row["epochs"], row["bucket"] = nb, b
        row["other_length_bucket"] = bucket(other["epochs"])
        row["compile_cold_s"], row["compile_warm_s"] = row["cold"]["compile_s"], row["warm"]["compile_s"]
        row["compile_other_length_s"] = other["compile_s"]
        out["lengths"].append(row)
        by_length[f"{length:g}"] = {k: row[k] for k in ("compile_cold_s", "compile_warm_s", "compile_other_length_s")}
        shutil.rmtree(cache, ignore_errors=True)
    out["compile_s_by_length"] = by_length
    return out


def curve_starts(vehicle, win, vehicle_s: float):
    """Outage starts on curves (navjax.protocols.on_curves) that leave room for the window."""
    import numpy as np

    from navjax import protocols

    t = np.asarray(vehicle.t)
    yaw_rate = np.asarray(vehicle.w_nb_b[:, 2])
    w = protocols.on_curves(t, yaw_rate, length=float(win.length), n=100000, t_min=float(win.pre + 1))
    last = float(t[-1]) - (win.length + win.post) - 1.0
    starts = np.array([a for a, _ in w if a <= last])
    if starts.size == 0:
        raise RuntimeError(f"no curve to place an outage on in {vehicle_s:g} s of profile")
    return starts


def bench_montecarlo(runs: int, chunk: int, vehicle_s: float, seed: int = 0) -> dict:
    """run_study throughput: Window(pre=60, length=20) at 50 Hz, the four configurations per run
    counted as one run; one warm-up chunk (compile), then ``runs`` timed runs."""
    import jax
    import numpy as np

    from navjax import mc
    from navjax import params as prm
    from navjax import runner, sim
    from navjax.inputs import CONFIGS

    p = prm.load(SENSORS)
    win = mc.Window(pre=60, length=20, imu_rate_hz=IMU_RATE_HZ)
    t = time.perf_counter()
    vehicle = _block(sim.ideal_imu(sim.profiles.get(PROFILE), duration_s=vehicle_s, imu_rate_hz=IMU_RATE_HZ))
    vehicle_time = time.perf_counter() - t
    starts = curve_starts(vehicle, win, vehicle_s)
    gate = runner.gate_thresholds(runner.GATE_PROB)

    def study(n, key):
        keys = jax.random.split(jax.random.PRNGKey(key), n)
        st = starts[np.arange(n) % len(starts)]
        return mc.run_study(vehicle, p, p, keys, st, np.full(n, win.length), CONFIGS, win, gate=gate, chunk=chunk)

    chunk = mc.chunk_size(chunk)
    t = time.perf_counter()
    study(chunk, seed + 1)
    warm = time.perf_counter() - t
    t = time.perf_counter()
    s = study(runs, seed + 2)
    wall = time.perf_counter() - t
    summ = mc.summarize(s)
    rpm = runs / wall * 60.0
    return {
        "window": {"pre_s": win.pre, "length_s": win.length, "post_s": win.post, "imu_rate_hz": win.imu_rate_hz},
        "configs": list(CONFIGS),
        "runs": runs,
        "chunk": chunk,
        "devices": len(jax.devices()),
        "vehicle_s": vehicle_s,
        "vehicle_time_s": vehicle_time,
        "placements": int(len(starts)),
        "warmup_chunk_s": warm,
        "wall_s": wall,
        "runs_per_minute": rpm,
        "config_runs_per_minute": rpm * len(CONFIGS),
        "filter_hours_per_s": runs * len(CONFIGS) * win.seconds / 3600.0 / wall,
        "faults": int(sum(v["faults"] for v in summ.values())),
        "horizontal_error_rms_m": {k: v["horizontal_error_m"]["rms"] for k, v in summ.items()},
    }


def fit_drive(duration_s: float, root: Path, seed: int = 1) -> Drive:
    """The fit section's drive: the campus profile simulated with the "true" sensors of
    navjax.bench.truth (each noise term 3x away from the datasheet)."""
    from navjax.bench.truth import true_params

    truth = true_params()
    return make_drive(duration_s, root, seed=seed, name=f"fit_{duration_s:g}s_seed{seed}", sensors=truth,
                      sensors_name="navjax.bench.truth.true_params()")


def bench_fit(duration_s: float, root: Path, steps: int | None = None, seed: int = 1, optimizer: str | None = None) -> dict:
    """A complete tuning.fitting.fit_drives (compile included) on :func:`fit_drive`, fitted from the
    datasheet values with the default options of ``optimizer`` (None: the default one)."""
    from navjax import params as prm
    from tuning import optimize
    from tuning.fitting import DEFAULT_OPTIMIZER, fit_drives

    optimizer = optimizer or DEFAULT_OPTIMIZER

    d = fit_drive(duration_s, root, seed)
    options = optimize.Options(optimizer=optimizer)
    if steps is not None:
        options = options._replace(steps=steps)
    last = [time.perf_counter()]

    def progress(step, loss, gnorm):
        if time.perf_counter() - last[0] > 15.0:
            last[0] = time.perf_counter()
            log(f"  fit step {step}: loss {loss:.5f}, |grad| {gnorm:.2e}")

    t = time.perf_counter()
    _, rep, hist = fit_drives([d.folder], prm.load(SENSORS), CONFIG, options=options, progress=progress)
    wall = time.perf_counter() - t
    return {
        "drive_s": duration_s,
        "filtered_s": d.description["filtered_s"],
        "optimizer": optimizer,
        "options": dict(options._asdict()),
        "wall_s": wall,
        "fit_wall_s": rep["wall_s"],
        "iterations": rep["iterations"],
        "stop_reason": rep["stop_reason"],
        "converged": rep["converged"],
        "initial_loss": rep["initial_loss"],
        "final_loss": rep["final_loss"],
        "s_per_iteration": wall / max(rep["iterations"], 1),
    }


def bench_pyins(drive: Drive, repeats: int = 3) -> dict:
    """pyins' feedback filter on the same drive next to navjax's gnss_ins."""
    import jax
    import numpy as np

    from navjax import runner

    from navjax.bench import pyins_peer as peer
    why = peer.available()
    if why:
        return {"error": why}
    _, best, res = timed(lambda: runner.run(drive.prep, drive.params, "gnss_ins"), repeats)
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    return peer.compare(drive.folder, drive.prep, drive.params, out, best)


# --------------------------------------------------------------------------------- profile


@contextmanager
def _patched(module, name, value):
    old = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, old)


def no_strapdown(m, dtheta, dvel, dt, ref=None, jacobians=True):
    """A stand-in for navjax.filter._strapdown that holds the state over the epoch (wrong
    answers): the filter without its strapdown, what :func:`bench_profile`'s ``epoch_algebra``
    and benchmarks/strapdown_fixed_point.py's ``--stub`` time."""
    import jax.numpy as jnp

    K = dt.shape[0]
    return m, type(m.nav)(*(jnp.broadcast_to(x, (K,) + x.shape) for x in m.nav))


def bench_profile(drive: Drive, repeats: int = 2) -> dict:
    """Where the filter's time goes (findings in benchmarks/README.md).

    On the same drive, jitted separately (forward = the log-likelihood; gradient = its
    value_and_grad w.r.t. the log noise parameters of tuning.parameters.DEFAULT):

    - ``filter`` / ``grad`` / ``grad_no_checkpoint``: the whole filter (navjax.filter.run);
    - ``mechanization``: an epoch scan of only the inner strapdown scan
      (``navjax.filter._mechanize_epoch``: K samples per epoch, no covariance), and its gradient
      w.r.t. the bias estimates it is fed (the reverse pass through the inner scan, checkpointed
      per epoch as in the filter);
    - ``epoch_algebra``: the whole filter with no strapdown (:func:`no_strapdown`: the state
      held over the epoch; so what is left is Phi/Qd, P propagation, the stacked measurement,
      the gate, the Joseph update, the feedback), and its gradient.

    This uses private pieces of navjax.filter, so it may break when filter.py changes; the
    suite then records an error for this section only.
    """
    import jax
    import jax.numpy as jnp

    from navjax import filter as flt
    from navjax import inputs, noisemap
    from navjax import runner
    from tuning import parameters as tp

    prep, p = drive.prep, drive.params
    ep, start = prep.epochs, prep.start
    aid = inputs.aiding(CONFIG)
    outages = runner.outage_array(())
    gate = runner.gate_thresholds(runner.GATE_PROB)
    spec = tp.make_spec(CONFIG, p)
    u0 = tp.to_unconstrained(p, spec)
    h = _hours(prep)

    def loglik(u, ep, checkpoint=True):
        noise = noisemap.noise_from_params(tp.from_unconstrained(u, p, spec))
        return flt.run(ep, start, noise, aid, outages, gate, checkpoint=checkpoint).loglik

    t = {}
    fwd = jax.jit(lambda u, ep: loglik(u, ep, False))
    vg = jax.jit(jax.value_and_grad(lambda u, ep: loglik(u, ep, True)))
    vg_nc = jax.jit(jax.value_and_grad(lambda u, ep: loglik(u, ep, False)))
    _, t["filter"], _ = timed(lambda: fwd(u0, ep), repeats)
    _, t["grad"], _ = timed(lambda: vg(u0, ep), repeats)
    _, t["grad_no_checkpoint"], _ = timed(lambda: vg_nc(u0, ep), repeats)

    real = flt._mechanize_epoch
    layout = noisemap.layout_for(p)
    c0 = flt.initial_carry(start, noisemap.noise_from_params(p), aid)

    def mech_only(bias, ep):
        def body(c, blk):
            m, navs, dth_c, dv_c = real(c, blk, layout)
            s = sum(jnp.sum(x) for x in jax.tree_util.tree_leaves((m.nav, navs, dth_c, dv_c)))
            return c._replace(mech=m), s

        c = c0._replace(b_a=bias[:3], b_g=bias[3:])
        _, s = jax.lax.scan(jax.checkpoint(body), c, ep)
        return jnp.sum(s)

    z6 = jnp.zeros(6)
    m_fwd = jax.jit(mech_only)
    m_vg = jax.jit(jax.value_and_grad(mech_only))
    _, t["mechanization"], _ = timed(lambda: m_fwd(z6, ep), repeats)
    _, t["mechanization_grad"], _ = timed(lambda: m_vg(z6, ep), repeats)

    a_fwd = jax.jit(lambda u, ep: loglik(u, ep, False))
    a_vg = jax.jit(jax.value_and_grad(lambda u, ep: loglik(u, ep, True)))
    with _patched(flt, "_strapdown", no_strapdown):  # traced (first call) inside
        _, t["epoch_algebra"], _ = timed(lambda: a_fwd(u0, ep), repeats)
        _, t["epoch_algebra_grad"], _ = timed(lambda: a_vg(u0, ep), repeats)

    out = {f"{k}_s_per_hour": v / h for k, v in t.items()}
    out["mechanization_share_of_filter"] = t["mechanization"] / t["filter"]
    out["epoch_algebra_share_of_filter"] = t["epoch_algebra"] / t["filter"]
    out["grad_over_filter"] = t["grad"] / t["filter"]
    out["mechanization_grad_over_forward"] = t["mechanization_grad"] / t["mechanization"]
    out["epoch_algebra_grad_over_forward"] = t["epoch_algebra_grad"] / t["epoch_algebra"]
    out["repeats"] = repeats
    out["filtered_hours"] = h
    return out


# --------------------------------------------------------------------------------- the suite


def _pass(key, value):
    tgt = TARGETS.get(key)
    if tgt is None or value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    op, x = tgt
    return bool(value <= x) if op == "<=" else bool(value >= x)


def run_suite(sizes: Sizes | None = None, *, peers: bool = True, profile: bool = False, workdir=None,
              quick: bool = False, compile_cache=None, sections=None) -> dict:
    """Run the whole benchmark; returns the report dict (see benchmarks/README.md).

    ``sections``: the names of :data:`SECTIONS` to run (default: all but ``profile``; ``peers``
    and ``profile`` remove/add theirs); the keys of the others stay ``null`` and are listed
    under ``skipped``.

    ``compile_cache``: None (the default) turns JAX's persistent compilation cache off, so
    ``compile_s`` is a real compile; a folder shares compiled programs with the peak-RSS child
    (the smoke test uses it to stay short; the compile numbers then mean little).
    """
    import navjax  # noqa: F401  (x64)

    set_persistent_cache(compile_cache)
    _T0[0] = time.perf_counter()
    sizes = sizes or Sizes()
    run = set(DEFAULT_SECTIONS if sections is None else sections)
    unknown = run - set(SECTIONS)
    if unknown:
        raise ValueError(f"unknown sections {sorted(unknown)}; choose from {', '.join(SECTIONS)}")
    if not peers:
        run.discard("pyins")
    if profile:
        run.add("profile")
    t_start = time.perf_counter()
    report = {
        "benchmark": "navjax bench",
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "quick": bool(quick),
        "machine": machine(),
        "sizes": dict(sizes._asdict()),
        "compilation_cache": ("persistent cache off; each jitted function compiled once in this process"
                              if compile_cache is None
                              else f"persistent cache in {compile_cache} (compile_s not meaningful)"),
    }
    for k in (*KEYS, "montecarlo_config_runs_per_minute", "montecarlo_chunk", "compile_s_by_length"):
        report[k] = None
    details = report["details"] = {}
    report["peers"] = {}
    tmp = tempfile.TemporaryDirectory(prefix="navjax-bench-") if workdir is None else None
    root = Path(workdir) if workdir is not None else Path(tmp.name)
    try:
        needs_drive = run & {"filter", "grad", "numpy", "peak_rss", "pyins", "end_to_end", "profile"}
        drive = _section(report, "drive", make_drive, sizes.drive_s, root, seed=sizes.seed) if needs_drive else None
        f = g = None
        if drive is not None:
            report["drive"] = drive.description
            if "filter" in run:
                f = _section(report, "filter", bench_filter, drive, sizes.repeats)
            if f:
                details["filter"] = f
                report["filter_s_per_hour"] = f["s_per_hour"]
                report["compile_s"] = f["compile_s"]
            if "grad" in run:
                g = _section(report, "grad", bench_grad, drive, sizes.repeats)
            if g:
                details["grad"] = g
                report["grad_s_per_hour"] = g["s_per_hour"]
                if f:
                    report["grad_over_filter"] = g["s_per_hour"] / f["s_per_hour"]
            n = _section(report, "numpy", bench_numpy, drive, sizes.numpy_s) if "numpy" in run else None
            if n:
                details["numpy"] = n
                report["numpy_s_per_hour"] = n["s_per_hour"]
                if f:
                    report["speedup_vs_numpy"] = n["s_per_hour"] / f["s_per_hour"]
            r = (_section(report, "peak_rss", bench_peak_rss, drive, compile_cache=compile_cache)
                 if "peak_rss" in run else None)
            if r:
                details["peak_rss"] = r
                report["peak_rss_mb"] = r["peak_rss_mb"]
        m = (_section(report, "montecarlo", bench_montecarlo, sizes.mc_runs, sizes.mc_chunk, sizes.mc_vehicle_s,
                      sizes.seed) if "montecarlo" in run else None)
        if m:
            details["montecarlo"] = m
            report["montecarlo_runs_per_minute"] = m["runs_per_minute"]
            report["montecarlo_config_runs_per_minute"] = m["config_runs_per_minute"]
            report["montecarlo_chunk"] = m["chunk"]
        ft = _section(report, "fit", bench_fit, sizes.fit_drive_s, root, sizes.fit_steps) if "fit" in run else None
        if ft:
            details["fit"] = ft
            report["fit_s_10min"] = ft["wall_s"]
        fa = (_section(report, "fit_adam", bench_fit, sizes.fit_drive_s, root, sizes.fit_steps, optimizer="adam")
              if "fit" in run else None)
        if fa:
            details["fit_adam"] = fa
            report["fit_s_10min_adam"] = fa["wall_s"]
        if "end_to_end" in run and drive is not None:
            e = _section(report, "end_to_end", bench_end_to_end, drive, root)
            if e:
                details["end_to_end"] = e
                report["run_1h_cold_s"], report["run_1h_warm_s"] = e["run_cold_s"], e["run_warm_s"]
        if "compile_by_length" in run:
            c = _section(report, "compile_by_length", bench_compile_by_length, sizes.compile_lengths_s, root,
                         seed=sizes.seed)
            if c:
                details["compile_by_length"] = c
                report["compile_s_by_length"] = c["compile_s_by_length"]
        if "pyins" in run and drive is not None:
            pr = _section(report, "pyins", bench_pyins, drive, sizes.repeats)
            report["peers"]["pyins"] = pr if pr is not None else {"error": report["errors"]["pyins"]}
        if "profile" in run and drive is not None:
            pf = _section(report, "profile", bench_profile, drive)
            if pf:
                details["profile"] = pf
    finally:
        if tmp is not None:
            tmp.cleanup()
    report["sections"] = [x for x in SECTIONS if x in run]
    report["skipped"] = [x for x in SECTIONS if x not in run]
    report["targets"] = {
        k: {"target": None if TARGETS[k] is None else f"{TARGETS[k][0]} {TARGETS[k][1]:g}", "value": report[k],
            "pass": _pass(k, report[k])}
        for k in KEYS
    }
    checked = [v["pass"] for v in report["targets"].values() if v["target"] is not None]
    report["all_pass"] = all(x is True for x in checked)
    report["wall_s"] = time.perf_counter() - t_start
    # the headline keys first, the rest after
    order = ["benchmark", "date", "quick", "wall_s", "all_pass", *KEYS, "montecarlo_config_runs_per_minute",
             "montecarlo_chunk", "compile_s_by_length", "targets", "peers", "drive", "machine", "load_average",
             "sizes", "sections", "skipped", "compilation_cache", "details", "errors"]
    return {k: report[k] for k in order if k in report} | {k: v for k, v in report.items() if k not in order}


def write_report(path, report: dict, timings=None) -> None:
    """Atomically, strict JSON (navjax.report.write_report; ``timings``: a navjax.timing.Stopwatch
    whose ``timings_s`` the report gets)."""
    from navjax.report import write_report as write

    write(path, report, timings, default=_json_default)


def _json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x)}")


def summary_lines(report: dict) -> list:
    lines = []
    for k, v in report["targets"].items():
        val = v["value"]
        s = "n/a" if val is None else f"{val:.4g}"
        flag = "" if v["pass"] is None else ("  ok" if v["pass"] else "  MISS")
        tgt = f" (target {v['target']})" if v["target"] else ""
        lines.append(f"{k:28s} {s:>10s}{tgt}{flag}")
    py = report.get("peers", {}).get("pyins")
    if py:
        if "error" in py:
            lines.append(f"peers.pyins: error: {py['error']}")
        else:
            lines.append(f"peers.pyins: {py['wall_s']:.1f} s, horizontal RMS {py['horizontal_rms_m']:.3f} m; navjax "
                         f"gnss_ins {py['navjax_wall_s']:.3f} s, {py['navjax_horizontal_rms_m']:.3f} m")
    cl = report.get("compile_s_by_length")
    if cl:
        lines.append("compile_s by drive length (cold / warm / other length, same bucket): " + ", ".join(
            f"{k} s: {v['compile_cold_s']:.1f} / {v['compile_warm_s']:.1f} / {v['compile_other_length_s']:.1f}"
            for k, v in cl.items()))
    lines.append(f"whole benchmark: {report['wall_s']:.0f} s")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m navjax.bench.suite", description=__doc__.splitlines()[0])
    ap.add_argument("--rss-child", metavar="FOLDER", help=argparse.SUPPRESS)
    ap.add_argument("--config", default=CONFIG, help=argparse.SUPPRESS)
    ap.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the smoke test's sizes
    if "--rss-child" in (argv if argv is not None else sys.argv[1:]):
        ap.add_argument("--compile-cache", type=Path)
        args, _ = ap.parse_known_args(argv)
        print(json.dumps(peak_rss_child(args.rss_child, args.config, args.compile_cache)))
        return 0
    from navjax.commands.bench import add_arguments, check_args
    from navjax.errors import NavjaxError

    add_arguments(ap)
    args = ap.parse_args(argv)
    try:
        check_args(args.hours, args.sections, sys.modules[__name__])
    except NavjaxError as exc:
        ap.error(str(exc))
    sizes = Sizes.tiny() if args.tiny else Sizes.for_run(args.hours, args.quick)
    report = run_suite(sizes, peers=not args.no_peers, profile=args.profile, workdir=args.workdir,
                       quick=args.quick or args.tiny, compile_cache=args.compile_cache, sections=args.sections)
    write_report(args.report, report)
    for line in summary_lines(report):
        print(line)
    print(f"wrote {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
