"""Where a command's time goes: named stages, JAX compilation counted apart, for ``timings_s``.

Every command (``navjax.cli.main``) starts a :class:`Stopwatch` and wraps its steps in
``with timing.stage("read"): ...``; its JSON report gets ``timings_s`` (seconds, in this order):

``import``
    ``navjax`` on the command line: from the start of the Python process (read from
    ``/proc/self/stat``, else the import of ``navjax``) until the command begins, i.e. the
    interpreter, ``import jax`` and the subcommand modules.  Called as ``navjax.cli.main(argv)``
    from a program that had imported navjax already: only the time this call spent building the
    parser and importing what it needs.
``read``, ``prepare``, ..., ``write``
    the wall time of each stage, exclusive: a stage opened inside another one (or inside a
    command called by a command, as ``navjax demo`` does) counts only in the inner one, and the
    JAX compilation done inside a stage counts only in ``compile``.  The compute stage is named
    for the command: ``filter`` (``run``), ``fit``, ``montecarlo``, ``simulate``, ``convert``,
    ``bench``.
``compile``
    the time JAX spent turning Python into XLA programs during the command, wherever it
    happened: tracing to a jaxpr, lowering to MLIR and the XLA compile (or loading the program
    from the persistent compilation cache), as JAX itself reports it through
    ``jax.monitoring`` (the events ``/jax/core/compile/jaxpr_trace_duration``,
    ``.../jaxpr_to_mlir_module_duration`` and ``.../backend_compile_duration``).  That is the
    honest measure: it needs no change of code path (an AOT ``jit(f).lower(...).compile()``
    would give the same number for one program, but the commands also compile small eager
    programs and the fit's several functions), and it does not assume, as "first call minus
    second call" does, that the second call costs what the first one did without the compile.
    JAX reports each as a time span; spans inside others (a program compiled while another is
    being traced) are counted once, as the union of the spans.
``other``
    the rest of the command's time outside every stage (argument checks, summaries, printing).
``total``
    wall time from the process start (or from the start of this call, see ``import``) to the
    end of the report's write; the stages, ``compile`` and ``other`` add up to it.

The report's ``write`` stage ends just before the report's own last few hundred bytes (these
timings) are put into the already written temporary file, which is then renamed into place:
see :func:`navjax.report.write_report`.  ``compiled_programs`` beside ``timings_s`` counts the XLA
programs compiled (or loaded from the cache) during the command.

This module imports nothing heavy, so that ``navjax/__init__.py`` can take the import's start
time before ``import jax``.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time

COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_BACKEND_EVENT = COMPILE_EVENTS[2]
# the report's keys in this order; stages not listed come after the compute stages
ORDER = ("import", "read", "prepare", "compile")
TAIL = ("summary", "plot", "write", "other", "total")

IMPORT_T0 = time.perf_counter()  # when navjax was first imported (this module is its first import)


def _process_start() -> float:
    """``time.perf_counter()`` value at the start of this process: its start time in
    ``/proc/self/stat`` (clock ticks since boot, 10 ms) against CLOCK_BOOTTIME; else when
    navjax was imported."""
    now = time.perf_counter()
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22, starttime
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return IMPORT_T0
    return now - age if 0.0 <= age < now - IMPORT_T0 + 3600.0 else IMPORT_T0


PROCESS_T0 = _process_start()

_compile = {"seconds": 0.0, "programs": 0}
_spans: list[list[float]] = []  # the compile time spans counted so far, disjoint, sorted by start
_listening = [False]


def _on_span(event: str, start: float, end: float, **_kw) -> None:
    """Add the part of [start, end] not yet counted: an eager program compiled while a function is
    being traced (a constant evaluated at trace time) lies inside the trace's span."""
    if event not in COMPILE_EVENTS:
        return
    if event == _BACKEND_EVENT:
        _compile["programs"] += 1
    if not end > start:
        return
    covered, keep, lo, hi = 0.0, [], start, end
    for a, b in _spans:
        if b < start or a > end:
            keep.append([a, b])
        else:
            covered += min(b, end) - max(a, start)
            lo, hi = min(lo, a), max(hi, b)
    _compile["seconds"] += (end - start) - covered
    keep.append([lo, hi])
    keep.sort()
    _spans[:] = keep[-256:]  # spans long past cannot contain a new one for long; keep the list short


def listen() -> None:
    """Count JAX's compile events from now on (navjax/__init__.py calls it after ``import jax``)."""
    if not _listening[0]:
        import jax

        jax.monitoring.register_event_time_span_listener(_on_span)
        _listening[0] = True


def compile_seconds() -> float:
    """Seconds JAX has spent tracing, lowering and compiling in this process so far."""
    return _compile["seconds"]


def programs_compiled() -> int:
    """XLA programs compiled (or loaded from the persistent cache) in this process so far."""
    return _compile["programs"]


class _Frame:
    __slots__ = ("watch", "name", "t", "compile0", "child_wall", "child_compile")

    def __init__(self, watch, name):
        self.watch, self.name = watch, name
        self.t, self.compile0 = time.perf_counter(), compile_seconds()
        self.child_wall = self.child_compile = 0.0


_stack: list[_Frame] = []  # the open stages of every stopwatch, innermost last
_current: list["Stopwatch"] = []  # the stopwatches of the commands running, innermost last


class Stopwatch:
    """Named stages of one command (module docstring); ``start``: its ``perf_counter`` origin."""

    def __init__(self, start: float | None = None, compute: str | None = None):
        self.t0 = time.perf_counter() if start is None else start
        self.compute = compute
        self.stages: dict[str, float] = {}
        self.compile0 = compile_seconds()
        self.programs0 = programs_compiled()
        self.t_end: float | None = None
        self.compile_end: float | None = None

    def add(self, name: str, seconds: float) -> None:
        self.stages[name] = self.stages.get(name, 0.0) + seconds

    @contextlib.contextmanager
    def stage(self, name: str):
        """Time the block as stage ``name`` (accumulates over several blocks of one name)."""
        fr = _Frame(self, name)
        _stack.append(fr)
        try:
            yield self
        finally:
            _stack.remove(fr)
            wall = time.perf_counter() - fr.t
            comp = compile_seconds() - fr.compile0
            self.add(name, wall - fr.child_wall - (comp - fr.child_compile))
            if _stack:
                _stack[-1].child_wall += wall
                _stack[-1].child_compile += comp

    def merge(self, other: "Stopwatch") -> None:
        """Add the stages of a command that ran inside this one (its compile is already counted)."""
        for k, v in other.stages.items():
            if k not in ("compile", "other", "total"):
                self.add(k, v)

    def timings(self, end: float | None = None) -> dict:
        """The ``timings_s`` dict (module docstring) at ``end`` (default: now, or :meth:`Stopwatch.stop`'s time)."""
        end = end if end is not None else (self.t_end if self.t_end is not None else time.perf_counter())
        total = end - self.t0
        now_c = self.compile_end if self.compile_end is not None and end == self.t_end else compile_seconds()
        comp = self.stages.get("compile", 0.0) + now_c - self.compile0
        st = {k: max(v, 0.0) for k, v in self.stages.items() if k != "compile"}
        other = max(total - sum(st.values()) - comp, 0.0)
        named = [k for k in ORDER if k in st or k in ("import", "compile")]
        rest = [k for k in st if k not in ORDER and k not in TAIL]
        out = {}
        for k in named + rest + [k for k in TAIL if k in st]:
            out[k] = comp if k == "compile" else st.get(k, 0.0)
        out["other"], out["total"] = other, total
        return out

    def programs(self) -> int:
        return programs_compiled() - self.programs0

    def stop(self) -> None:
        """Freeze the figures (the end of ``total``) at this moment."""
        self.t_end = time.perf_counter()
        self.compile_end = compile_seconds()

    def table(self, end: float | None = None) -> str:
        """The timings as one short table (``--verbose`` prints it on stderr)."""
        t = self.timings(end)
        total = t["total"] or 1.0
        lines = [f"{'stage':10s} {'seconds':>9s} {'share':>6s}"]
        for k, v in t.items():
            if k == "total":
                continue
            lines.append(f"{k:10s} {v:9.3f} {100.0 * v / total:5.1f}%")
        lines.append(f"{'total':10s} {t['total']:9.3f}  ({self.programs()} XLA programs compiled)")
        return "\n".join(lines)


def current() -> Stopwatch | None:
    """The stopwatch of the innermost command running, or None (a library call)."""
    return _current[-1] if _current else None


def stage(name: str):
    """``with timing.stage("read"):`` in the stopwatch of the running command; outside a command
    (library use, tests) it does nothing."""
    w = current()
    return w.stage(name) if w is not None else contextlib.nullcontext()


@contextlib.contextmanager
def command(start: float | None = None, compute: str | None = None):
    """Run a command under a new :class:`Stopwatch` (the current one while it runs); when it ends,
    its stages are added to the command it ran inside, if any."""
    w = Stopwatch(start, compute)
    parent = current()
    _current.append(w)
    try:
        yield w
    finally:
        _current.remove(w)
        if w.t_end is None:
            w.stop()
        if parent is not None:
            parent.merge(w)


def print_table(w: Stopwatch, file=None) -> None:
    print(w.table(), file=file or sys.stderr)
