"""The ``navjax`` command line: parse arguments, call the library, write reports atomically.

Every subcommand exits 0 on success and 2 with one line ``navjax: error: ...`` on bad input
(a :class:`navjax.errors.NavjaxError`), never a traceback.  Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from navjax.errors import NavjaxError


def enable_compilation_cache():
    """JAX's persistent compilation cache in the user's cache folder: a rerun does not compile."""
    import jax

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "navjax", "jax")
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except Exception:  # a read-only home must not stop the run  # noqa: BLE001
        pass


def write_report(path, report: dict) -> None:
    from navjax.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(report, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(x):
    import numpy as np

    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if hasattr(x, "item"):
        return x.item()
    raise TypeError(f"not JSON serializable: {type(x)}")


def _positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return v


# --- simulate -------------------------------------------------------------------------------------


def cmd_simulate(args) -> int:
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import write_drive

    p = prm.load(args.sensors)
    profile = sim.profiles.get(args.profile)
    t = time.perf_counter()
    drive = sim.simulate(profile, p, jax.random.PRNGKey(args.seed), duration_s=args.duration,
                         imu_rate_hz=args.imu_rate)
    arrays = sim.to_folder_arrays(drive, profile=args.profile, seed=args.seed, sensors_name=str(args.sensors))
    cfg = arrays.pop("config")
    cfg.setdefault("source", {}).update({"seed": args.seed, "sensors": str(args.sensors)})
    write_drive(args.out, config=cfg, **arrays)
    report = {
        "out": str(args.out),
        "profile": args.profile,
        "duration_s": args.duration,
        "imu_rate_hz": args.imu_rate,
        "seed": args.seed,
        "samples": int(arrays["imu"].shape[0]),
        "wall_s": time.perf_counter() - t,
        "params": prm.to_datasheet(p),
    }
    if args.report:
        write_report(args.report, report)
    print(f"wrote {args.out} ({report['samples']} IMU samples, {args.duration:g} s) in {report['wall_s']:.1f} s")
    return 0


def _add_simulate(sub):
    p = sub.add_parser("simulate", help="simulate a drive folder with the paper's sensors")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
    p.add_argument("--sensors", default="paper", help="'paper' or a parameter TOML file")
    p.add_argument("--duration", type=_positive_float, default=600.0, help="seconds")
    p.add_argument("--imu-rate", type=_positive_float, default=50.0, help="IMU rate [Hz]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="drive folder to write")
    p.add_argument("--report", type=Path, help="JSON report")
    p.set_defaults(func=cmd_simulate)


# --- run ------------------------------------------------------------------------------------------


# The other subcommands live in their own modules, each with add_parser(sub).  `fit` is the
# tuning layer's (tuning imports navjax; only this command-line shell looks the other way).
SUBCOMMANDS = ("navjax.commands.run", "tuning.cli", "navjax.commands.montecarlo", "navjax.commands.convert",
               "navjax.commands.bench", "navjax.commands.demo")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(prog="navjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    for name in SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except NavjaxError as e:
        print(f"navjax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("navjax: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        name = f" {e.filename}" if getattr(e, "filename", None) else ""
        print(f"navjax: error:{name}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
