"""What the subcommands share: output checks before any work, the exit on numerical faults,
argument types."""

from __future__ import annotations

import argparse
import contextlib
import sys

from navjax.errors import NavjaxError

EXIT_FAULTS = 3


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


def add_processes(p, what: str) -> None:
    """``--processes N``: the command as N processes of one jax.distributed run (navjax.distributed)."""
    p.add_argument("--processes", type=int, default=None, metavar="N",
                   help=f"run as N local processes of one jax.distributed run ({what}); on a cluster set "
                        "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID instead (docs/distributed.md)")


def check_outputs(files: dict | None = None, folders: dict | None = None) -> None:
    """Check the output paths before any work: ``files`` and ``folders`` map an option's name
    (``save_runs``: ``--save-runs``) to its path; None is skipped."""
    from navjax.io.atomic import check_writable

    for folder, paths in ((False, files or {}), (True, folders or {})):
        for name, v in paths.items():
            if v is not None:
                check_writable(v, "--" + name.replace("_", "-"), folder=folder)


def positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return v


@contextlib.contextmanager
def option_names():
    """A library error that names an argument (``field='outage_length'``) names the command's
    option instead (``--outage-length``)."""
    try:
        yield
    except NavjaxError as e:
        if e.field and not str(e.field).startswith("-") and str(e.field).isidentifier():
            raise NavjaxError(e.message, path=e.path, line=e.line, field="--" + e.field.replace("_", "-")) from None
        raise
