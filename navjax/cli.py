"""The ``navjax`` command line: parse arguments, call the library, write reports atomically.

Every subcommand exits 0 on success and 2 with one line ``navjax: error: ...`` on bad input
(a :class:`navjax.errors.NavjaxError`), never a traceback.  Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import NamedTuple

from navjax import compilecache
from navjax.commands.common import EXIT_FAULTS
from navjax.errors import NavjaxError


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand: each lives in its own module with ``add_parser(sub)``;
    ``fit`` is the tuning layer's (tuning imports navjax; only this shell, the top, sees both)."""
    from navjax.commands import bench, budget, convert, demo, montecarlo, run, simulate, smooth
    from tuning import cli as fit

    parser = argparse.ArgumentParser(prog="navjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command in (simulate, run, smooth, fit, montecarlo, budget, convert, bench, demo):
        command.add_parser(sub)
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


# what the parser adds beside a subcommand's own options
_NOT_OPTIONS = ("func", "command", "verbose", "format", "processes")


class Parsed(NamedTuple):
    """A parsed command line: the subcommand's name and function, the keyword arguments of that
    function, and ``--verbose``."""

    command: str
    func: object
    options: dict
    verbose: bool
    processes: int | None = None  # --processes (navjax.distributed): the shell's, not the function's


def parse(argv=None) -> Parsed:
    """Parse ``argv`` (None: ``sys.argv[1:]``).  Each subcommand is a plain function of keyword
    arguments named after its options (``--save-runs``: ``save_runs``), so a script can call it
    too; ``convert``'s format picks its function."""
    args = vars(build_parser().parse_args(argv))
    options = {k: v for k, v in args.items() if k not in _NOT_OPTIONS}
    return Parsed(args["command"], args["func"], options, bool(args.get("verbose", False)), args.get("processes"))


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
    from navjax import distributed

    cmd = parse(argv)
    if cmd.processes is not None and cmd.processes < 1:
        print(f"navjax: error: {NavjaxError(f'must be positive, got {cmd.processes}', field='--processes')}",
              file=sys.stderr)
        return 2
    if (cmd.processes or 1) > 1 and not distributed.requested():  # this process only starts the workers
        return distributed.launch(list(sys.argv[1:] if argv is None else argv), cmd.processes)
    if distributed.requested():
        try:
            n = distributed.initialize()
        except NavjaxError as e:
            print(f"navjax: error: {e}", file=sys.stderr)
            return 2
        if cmd.processes not in (None, n):
            e = NavjaxError(f"{cmd.processes} given, but the distributed run has {n} processes", field="--processes")
            print(f"navjax: error: {e}", file=sys.stderr)
            os._exit(2)
        distributed.watch_parent()  # a worker of --processes: gone with its launcher
        rc = _run(cmd, watch, start)
        if rc != 0:  # not through JAX's shutdown barrier, which would wait for the other processes
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        return rc
    return _run(cmd, watch, start)


def _run(cmd, watch, start) -> int:
    compilecache.enable()
    compilecache.trim_after_compiles()  # the compiler's freed memory goes back (peak RSS)
    watch.verbose, watch.command_name = cmd.verbose, cmd.command
    watch.add("import", time.perf_counter() - start)
    try:
        return int(cmd.func(**cmd.options) or 0)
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
