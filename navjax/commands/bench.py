"""``navjax bench --report bench.json [--hours 1.0] [--quick] [--profile] [--no-peers]``.

A thin shell over the suite in :mod:`navjax.bench.suite` (imported when the command runs: the
suite imports the fit).  The pyins peer is optional: without ``python-ins`` installed its entry
records the error and the rest of the suite runs.
"""

from __future__ import annotations

from pathlib import Path

from navjax.errors import NavjaxError


def check_args(hours: float, sections, suite) -> None:
    """Raise a NavjaxError for a non-positive ``--hours`` or a section the suite does not have."""
    if not hours > 0:
        raise NavjaxError(f"--hours must be positive, got {hours:g}", field="--hours")
    if sections is not None:
        bad = [x for x in sections if x not in suite.SECTIONS] or ([] if sections else ["(none)"])
        if bad:
            raise NavjaxError(f"unknown section(s) {', '.join(bad)}; choose from {', '.join(suite.SECTIONS)}",
                              field="--sections")


def cmd_bench(*, report: Path, hours: float = 1.0, quick: bool = False, no_peers: bool = False, profile: bool = False,
              workdir: Path | None = None, compile_cache: Path | None = None, sections=None) -> int:
    """``navjax bench``: the suite (:func:`navjax.bench.suite.run_suite`) on a ``hours``-long drive,
    written to ``report``; ``sections`` (None: all) picks the sections."""
    from navjax import timing
    from navjax.bench import suite
    from navjax.commands.common import check_outputs

    check_args(hours, sections, suite)
    check_outputs(files={"report": report})
    sizes = suite.Sizes.for_run(hours, quick)
    with timing.stage("bench"):
        rep = suite.run_suite(sizes, peers=not no_peers, profile=profile, workdir=workdir,
                              quick=quick, compile_cache=compile_cache, sections=sections)
    suite.write_report(report, rep, timing.current())
    for line in suite.summary_lines(rep):
        print(line)
    print(f"wrote {report}")
    return 0


def add_arguments(p) -> None:
    """The options of ``navjax bench`` (also those of ``python -m navjax.bench.suite``)."""
    p.add_argument("--report", type=Path, required=True, help="JSON report (written atomically)")
    p.add_argument("--hours", type=float, default=1.0, help="length of the main simulated drive [h]")
    p.add_argument("--quick", action="store_true", help="a small version (minutes; not comparable to the targets)")
    p.add_argument("--no-peers", action="store_true", help="skip the pyins comparison")
    p.add_argument("--profile", action="store_true", help="also time the filter's sub-functions")
    p.add_argument("--workdir", type=Path, help="keep the simulated drive folders here (default: a temp folder)")
    p.add_argument("--compile-cache", type=Path, metavar="DIR",
                   help="use JAX's persistent compilation cache in DIR (default: off, so compile_s is a real compile)")
    p.add_argument("--sections", metavar="A,B", type=_sections,
                   help="run only these sections (filter, grad, numpy, peak_rss, montecarlo, fit, pyins, end_to_end, "
                        "compile_by_length, profile)")


def add_parser(sub):
    p = sub.add_parser("bench", help="speed benchmark: filter, gradient, compile, memory, Monte Carlo, fit, peers")
    add_arguments(p)
    p.set_defaults(func=cmd_bench)


def _sections(text: str):
    return tuple(x.strip() for x in text.split(",") if x.strip())
