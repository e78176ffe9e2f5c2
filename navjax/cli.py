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


CACHE_MAX_BYTES = 2 << 30  # the persistent cache's cap on disk (least recently used go first)


def enable_compilation_cache(path=None):
    """JAX's persistent compilation cache, in ``path`` or the user's cache folder: a rerun does
    not compile.  Takes effect before this process's first compile.

    The size cap is what turns on JAX's file lock around each read and write of the cache
    (``jax._src.lru_cache``): without it an entry is written in place, unlocked, and a second
    navjax process (or a test worker) that reads it half-written crashes in the executable's
    deserialization."""
    import jax

    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "navjax", "jax")
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    except Exception:  # a read-only home must not stop the run  # noqa: BLE001
        pass


def write_report(path, report: dict, timings=None, **kw) -> None:
    """Write ``report`` as strict JSON (RFC 8259), atomically: see :func:`strict_json`.

    With ``timings`` (a :class:`navjax.timing.Stopwatch`, normally ``navjax.timing.current()``)
    the report gets ``timings_s`` and ``compiled_programs``, and the write itself is the stage
    ``write``.  The stage covers serializing the whole report and writing it to the temporary
    file; the timings are known only once that is done, so the file is written with a blank slot
    of fixed width where they go, the stage ends, and the timings (taken at that moment, which
    is also the end of ``total``) are written into the slot.  Left out of the figures: that
    overwrite of a few hundred bytes and the final rename.  ``kw`` goes to ``json.dumps``.
    """
    from navjax.io.atomic import atomic_path, atomic_write_text

    if timings is None:
        atomic_write_text(path, strict_json(report, **kw) + "\n")
        return
    slot = json.dumps("@@navjax-timings-slot@@")
    timings.add("write", 0.0)  # the key set of timings_s is fixed from here on
    with atomic_path(path) as tmp:
        with timings.stage("write"):
            keys = list(timings.timings())
            body = {k: v for k, v in report.items() if k not in ("timings_s", "compiled_programs")}
            body.update(timings_s="@@navjax-timings-slot@@", compiled_programs=timings.programs())
            pre, _, post = (strict_json(body, **kw) + "\n").partition(slot)
            width = len(_timings_block(dict.fromkeys(keys, 0.0)))
            data = pre.encode() + b" " * width + post.encode()
            with open(tmp, "wb") as f:
                f.write(data)
        timings.stop()
        block = _timings_block({k: timings.timings()[k] for k in keys}).encode()
        assert len(block) == width
        with open(tmp, "r+b") as f:
            f.seek(len(pre.encode()))
            f.write(block)


def _timings_block(t: dict) -> str:
    """``timings_s`` as one line of fixed width (numbers padded with spaces, valid JSON)."""
    return "{" + ", ".join(f"{json.dumps(k)}: {min(max(v, 0.0), 9.9e7):15.6f}" for k, v in t.items()) + "}"


def strict_json(report: dict, **kw) -> str:
    """JSON text with no bare NaN/Infinity (which JSON does not have and strict parsers reject).

    Every non-finite number becomes ``null`` and the dict holding it gets a sibling key
    ``KEY_not_finite`` saying what it was: ``"-inf"`` for a value, or ``{"index": "nan", ...}``
    for the entries of a list (nested lists: the index path joined by ``/``).
    """
    return json.dumps(_finite(_plain(report)), indent=2, sort_keys=False, allow_nan=False, **kw)


def _plain(x):
    """Numpy scalars and arrays (and anything with ``.item``/``.tolist``) to Python values."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    if hasattr(x, "tolist"):
        return _plain(x.tolist())
    if hasattr(x, "item"):
        return x.item()
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return x  # json.dumps's ``default`` (or its TypeError) decides


def _bad(v) -> bool:
    import math

    return isinstance(v, float) and not math.isfinite(v)


def _list_nonfinite(x, path=""):
    """(index path, repr) of each non-finite number in a nested list; x with them as None."""
    found, out = [], []
    for i, v in enumerate(x):
        where = f"{path}/{i}" if path else str(i)
        if isinstance(v, list):
            f, w = _list_nonfinite(v, where)
            found += f
            out.append(w)
        elif _bad(v):
            found.append((where, repr(v)))
            out.append(None)
        else:
            out.append(_finite(v))
    return found, out


def _finite(x):
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if _bad(v):
                out[k], out[f"{k}_not_finite"] = None, repr(v)
            elif isinstance(v, list):
                found, out[k] = _list_nonfinite(v)
                if found:
                    out[f"{k}_not_finite"] = dict(found)
            else:
                out[k] = _finite(v)
        return out
    if isinstance(x, list):
        return _list_nonfinite(x)[1]
    return None if _bad(x) else x


# --- numerical faults -----------------------------------------------------------------------------

EXIT_FAULTS = 3
FAULT_BITS = {1: "s_not_positive_definite", 2: "nonfinite_covariance", 4: "nonfinite_state"}


def fault_summary(fault, t) -> dict:
    """The report keys of the filter's per-epoch fault flags (navjax.filter.FAULT_*)."""
    import numpy as np

    fault = np.asarray(fault)
    bad = np.flatnonzero(fault != 0)
    return {
        "faults": int(bad.size),
        "first_fault_t": float(np.asarray(t)[bad[0]]) if bad.size else None,
        "faults_by_kind": {name: int(np.count_nonzero(fault & bit)) for bit, name in FAULT_BITS.items()},
    }


def fault_exit(count: int, where: str, allow: bool) -> int:
    """Print the one-line warning for ``count`` faulted epochs (``where``: "first at t = ...");
    returns the exit code: 3, or 0 with ``--allow-faults``.  Nothing is printed for 0."""
    if not count:
        return 0
    what = (f"{count} epoch{'s' if count != 1 else ''} with a numerical fault of the filter (S not positive "
            f"definite, or a non-finite state or covariance), {where}")
    if allow:
        print(f"navjax: warning: {what}; accepted (--allow-faults)", file=sys.stderr)
        return 0
    print(f"navjax: warning: {what}; the outputs say so (faults, first_fault_t); exit {EXIT_FAULTS} "
          "(--allow-faults accepts them)", file=sys.stderr)
    return EXIT_FAULTS


def add_allow_faults(p) -> None:
    p.add_argument("--allow-faults", action="store_true",
                   help=f"exit 0 even when the filter had numerical faults (default: exit {EXIT_FAULTS})")


def check_outputs(args, files=(), folders=()) -> None:
    """Check the output paths of ``args`` (attribute names; None skipped) before any work."""
    from navjax.io.atomic import check_writable

    for name in files:
        v = getattr(args, name, None)
        if v is not None:
            check_writable(v, "--" + name.replace("_", "-"))
    for name in folders:
        v = getattr(args, name, None)
        if v is not None:
            check_writable(v, "--" + name.replace("_", "-"), folder=True)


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

    check_outputs(args, files=("report",))
    from navjax.io.adapters import check_out

    check_out(args.out)  # replaced whole: only a drive folder may be there
    check_outputs(args, folders=("out",))
    from navjax import timing

    with timing.stage("read"):
        p = prm.load(args.sensors)
        profile = sim.profiles.get(args.profile)
    t = time.perf_counter()
    with timing.stage("simulate"):
        drive = sim.simulate(profile, p, jax.random.PRNGKey(args.seed), duration_s=args.duration,
                             imu_rate_hz=args.imu_rate)
        arrays = sim.to_folder_arrays(drive, profile=args.profile, seed=args.seed, sensors_name=str(args.sensors))
    cfg = arrays.pop("config")
    cfg.setdefault("source", {}).update({"seed": args.seed, "sensors": str(args.sensors)})
    with timing.stage("write"):
        write_drive(args.out, config=cfg, imu_binary=args.imu_format == "bin", **arrays)
    report = {
        "out": str(args.out),
        "profile": args.profile,
        "duration_s": args.duration,
        "imu_rate_hz": args.imu_rate,
        "imu_file": "imu.bin" if args.imu_format == "bin" else "imu.txt",
        "seed": args.seed,
        "samples": int(arrays["imu"].shape[0]),
        "wall_s": time.perf_counter() - t,
        "params": prm.to_datasheet(p),
    }
    if args.report:
        write_report(args.report, report, timing.current())
    print(f"wrote {args.out} ({report['samples']} IMU samples, {args.duration:g} s) in {report['wall_s']:.1f} s")
    return 0


def _add_simulate(sub):
    p = sub.add_parser("simulate", help="simulate a drive folder with the paper's sensors")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
    p.add_argument("--sensors", default="paper", help="'paper' or a parameter TOML file")
    p.add_argument("--duration", type=_positive_float, default=600.0, help="seconds")
    p.add_argument("--imu-rate", type=_positive_float, default=50.0, help="IMU rate [Hz]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--imu-format", choices=("txt", "bin"), default="txt",
                   help="imu.txt (text) or imu.bin (i2Nav binary: 7 little-endian float64 per sample)")
    p.add_argument("--out", type=Path, required=True, help="drive folder to write")
    p.add_argument("--report", type=Path, help="JSON report")
    p.set_defaults(func=cmd_simulate)


# --- run ------------------------------------------------------------------------------------------


# The other subcommands live in their own modules, each with add_parser(sub).  `fit` is the
# tuning layer's (tuning imports navjax; only this command-line shell looks the other way).
SUBCOMMANDS = ("navjax.commands.run", "navjax.commands.smooth", "tuning.cli", "navjax.commands.montecarlo",
               "navjax.commands.budget", "navjax.commands.convert", "navjax.commands.bench", "navjax.commands.demo")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(prog="navjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    for name in SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    for p in sub.choices.values():
        add_verbose(p)
    return parser


def add_verbose(p) -> None:
    """``--verbose`` on a subcommand (on the leaves: ``convert FORMAT ... --verbose``)."""
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    for a in subs:
        for q in a.choices.values():
            add_verbose(q)
    if not subs and not any("--verbose" in a.option_strings for a in p._actions):
        p.add_argument("--verbose", action="store_true",
                       help="print where the time went (the report's timings_s) on stderr at the end")


def main(argv=None) -> int:
    """The command line; ``argv`` None: ``sys.argv`` (the ``navjax`` program), whose ``import``
    timing then starts at the process start (navjax.timing)."""
    from navjax import timing

    start = timing.PROCESS_T0 if argv is None else time.perf_counter()
    with timing.command(start) as watch:
        rc = _main(argv, watch, start)
    if getattr(watch, "verbose", False) and rc in (0, EXIT_FAULTS):  # bad input stays one line
        print(f"navjax {watch.command_name}: where the time went", file=sys.stderr)
        print(watch.table(), file=sys.stderr)
    return rc


def _main(argv, watch, start) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    enable_compilation_cache()
    watch.verbose, watch.command_name = bool(getattr(args, "verbose", False)), args.command
    watch.add("import", time.perf_counter() - start)
    try:
        return int(args.func(args) or 0)
    except NavjaxError as e:
        print(f"navjax: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 2)
    except KeyboardInterrupt:
        print("navjax: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        name = f" {e.filename}" if getattr(e, "filename", None) else ""
        print(f"navjax: error:{name}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
