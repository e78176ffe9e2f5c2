"""The XLA compiler options navjax asks for, set in ``XLA_FLAGS`` before JAX starts its backend.

XLA's CPU backend (jax 0.10) emits each fusion through its MLIR-based fusion emitters.  Its older
LLVM-IR emitters (``--xla_cpu_use_fusion_emitters=false``) compile navjax's programs in about half
the time, and the compiled programs run as fast (session 20, 2-core VM, ``navjax bench --sections
filter,grad,montecarlo``, two runs each: the filter's ``compile_s`` 8.3 / 9.0 s -> 4.9 / 4.8 s,
the gradient's compile 29.8 -> 23.7 / 24.0 s, ``filter_s_per_hour``, ``grad_s_per_hour`` and the
Monte Carlo's runs per minute the same within the machine's noise; a 3-min filter run agrees to
3e-14 m).  A user is waiting for the compile, so navjax asks for the older emitters.

XLA's CPU client runs one program on one core at a time, save the few large operations it splits
over its threads: the Monte Carlo's batched filter kept 1.3 of 2 cores busy.  So navjax also asks
for one CPU device per core it may use (``--xla_force_host_platform_device_count``), and
navjax.mc shards each chunk of runs over them: 2 devices on the 2-core VM ran 5200-6700 runs per
minute against 2400-3400 on one (session 21, ``navjax bench``'s set-up).  Every other program runs
on the first device as before.

A flag the user already put in ``XLA_FLAGS`` wins; ``NAVJAX_XLA_FLAGS=off`` leaves ``XLA_FLAGS``
as it is.  XLA reads ``XLA_FLAGS`` once, when the backend starts: in a process that ran a JAX
program before it imported navjax, these options do not apply.  They are XLA's CPU options, so
a GPU's programs are unaffected.
"""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; the machine's count without one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


FLAGS = ("--xla_cpu_use_fusion_emitters=false", f"--xla_force_host_platform_device_count={usable_cores()}")
OFF = ("off", "0", "no", "false", "none")


def with_defaults(xla_flags: str, flags=FLAGS) -> str:
    """``xla_flags`` (an ``XLA_FLAGS`` value) with each of ``flags`` appended unless it names that
    flag already (with any value)."""
    have = {f.split("=", 1)[0].lstrip("-") for f in xla_flags.split()}
    extra = [f for f in flags if f.split("=", 1)[0].lstrip("-") not in have]
    return " ".join([xla_flags.strip(), *extra]).strip()


def set_defaults(environ=os.environ) -> None:
    """Put :data:`FLAGS` into ``environ["XLA_FLAGS"]`` (:func:`with_defaults`), unless
    ``NAVJAX_XLA_FLAGS`` is ``off``."""
    if environ.get("NAVJAX_XLA_FLAGS", "").strip().lower() in OFF:
        return
    environ["XLA_FLAGS"] = with_defaults(environ.get("XLA_FLAGS", ""))
