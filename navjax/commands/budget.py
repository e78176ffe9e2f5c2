"""``navjax budget``: the error budget and spec sensitivities of outage drift, without data.

    navjax budget --params paper --sensors paper --profile campus --outage-length 20 \\
        --placement curve --configs gnss_ins,gnss_ins_odo,gnss_ins_baro,full \\
        --report budget.json --table budget.md --plot budget.png

The covariance analysis of :mod:`navjax.budget` over the same outage placements as ``navjax
montecarlo`` (curve: every curve placement of the profile once; random: ``--placements`` uniform
starts from ``--seed``), so ``configs.<name>.horizontal_sigma_m`` is the number a Monte Carlo's
``horizontal_error_m.rms`` estimates.  Report keys (:func:`build_report`):
``configs.<name>.{horizontal,vertical}_sigma_m`` (the true error sigma at the outage end, RMS over
the placements), ``predicted_{horizontal,vertical}_sigma_m`` (the filter's own),
``terms.<source>.{horizontal,vertical}_variance_m2`` (and ``_share``), and
``sensitivities.<key>.d_{horizontal,vertical}_sigma_d_ln`` (filter retuned with the spec) with
``..._fixed_filter`` beside them (the sensor alone changes).  With ``--costs TABLE.toml
--target-horizontal M [--target-vertical M]`` also ``spec_search.<name>``: the cheapest specs
that meet the target (navjax.spec_search), and the table of what to buy.  Outputs are written
atomically.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import NamedTuple

from navjax.budget_report import configs_report, markdown
from navjax.errors import NavjaxError

METHOD = ("covariance analysis along the true trajectory (navjax/budget.py, docs/budget.md): the filter's own Phi, "
          "Qd, H, R (navjax.filter.epoch_model) and gains, the true noises in Joseph form, gate off; the total "
          "truth recursion forwards, each source's term by one adjoint sweep backwards, which add up to the total")


RANDOM_PLACEMENTS = 100  # --placement random without --placements


class Options(NamedTuple):
    """The options of ``navjax budget`` (``--outage-length``: ``outage_length``), with its
    defaults; :func:`cmd_budget` takes them as keyword arguments."""

    params: str = "paper"  # the filter's parameters: 'paper' or a TOML file
    sensors: str | None = None  # the sensors' true parameters (None: params)
    profile: str = "campus"
    drive: Path | None = None  # instead of the profile: a drive folder with truth.nav (navjax.vehicle)
    outage_length: str = "20"  # [whole s]
    pre: str = "60"  # GNSS-aided seconds before each outage
    placement: str = "curve"  # or "random"
    placements: int | None = None  # random: how many (None: RANDOM_PLACEMENTS); curve: at most this many
    min_yaw_rate: float = 5.0  # [deg/s], curve placement
    configs: str = "gnss_ins,gnss_ins_odo,gnss_ins_baro,full"
    seed: int = 0
    duration: str | None = None  # seconds of profile (None: one loop beyond the first start; a drive: all)
    no_sensitivities: bool = False
    fixed_filter: bool = False  # sensitivities with the filter's parameters held
    costs: Path | None = None  # the spec search's price table (navjax.spec_search)
    target_horizontal: float | None = None  # [m] the search's target sigma_H at the outage end
    target_vertical: float | None = None  # [m] ... and sigma_V
    report: Path | None = None
    plot: Path | None = None
    table: Path | None = None


def _setup(opts: Options):
    """The montecarlo command's validated set-up (the same placements), for one outage length;
    along the profile, or along the drive ``--drive`` (its reference trajectory)."""
    from navjax import mcplan
    from navjax.commands.common import option_names

    if opts.placements is not None and opts.placements <= 0:
        raise NavjaxError(f"must be positive, got {opts.placements}", field="--placements")
    folder = None
    if opts.drive is not None:
        from navjax.io import read_drive

        folder = read_drive(opts.drive)
    with option_names():
        return mcplan.Setup(profile=opts.profile, params=opts.params, sensors=opts.sensors, configs=opts.configs,
                            outage_length=opts.outage_length, pre=opts.pre, duration=opts.duration,
                            min_yaw_rate=opts.min_yaw_rate, drive=folder)


def _targets(opts: Options) -> dict:
    """The spec search's targets, checked (one line naming the option)."""
    targets = {ax: v for ax, v in (("horizontal", opts.target_horizontal), ("vertical", opts.target_vertical))
               if v is not None}
    for ax, v in targets.items():
        if not (v > 0 and v < float("inf")):
            raise NavjaxError(f"must be a positive number of metres, got {v:g}", field=f"--target-{ax}")
    if bool(targets) != (opts.costs is not None):
        raise NavjaxError("the spec search needs both a price table and a target: --costs FILE with "
                          "--target-horizontal M and/or --target-vertical M", field="--costs" if targets else
                          "--target-horizontal")
    return targets


def run(opts: Options):
    """Set up, compute the budget and the sensitivities (and, with ``--costs``, the spec search):
    (report dict, Budget, setup)."""
    import jax

    from navjax import budget as bd
    from navjax import mcplan
    from navjax.commands.common import option_names
    from navjax.timing import stage

    t_all = time.perf_counter()
    targets = _targets(opts)
    with stage("read"):
        setup = _setup(opts)
        prices = None
        if opts.costs is not None:
            from navjax import spec_search

            prices = spec_search.read_costs(opts.costs, setup.p_true)
        for name, p in (("--params", setup.p_filter), ("--sensors", setup.p_true)):
            try:
                bd._check_layout(p)
            except ValueError as e:
                raise NavjaxError(str(e), field=name) from None
    with stage("prepare"), option_names():
        vehicle = setup.vehicle()
        count = RANDOM_PLACEMENTS if opts.placements is None else opts.placements
        starts = mcplan.placements(setup, opts.placement, count, vehicle,
                                   jax.random.fold_in(jax.random.PRNGKey(opts.seed), 1))
        if opts.placement == "curve" and opts.placements is not None and len(starts) > opts.placements:
            starts = starts[: opts.placements]
    win = bd.Window(setup.pre, setup.outage_length, setup.win.imu_rate_hz)
    t = time.perf_counter()
    if opts.no_sensitivities:
        with stage("budget"):
            b, sens = bd.budget(vehicle, setup.p_true, setup.p_filter, starts, setup.configs, win), None
        timing = {"budget_s": time.perf_counter() - t}
    else:  # one program: the sensitivities' recursion computes the budget on the way
        with stage("budget_and_sensitivities"):
            b, sens = bd.budget_and_sensitivities(vehicle, setup.p_true, setup.p_filter, starts, setup.configs, win,
                                                  retune=not opts.fixed_filter)
        timing = {"budget_and_sensitivities_s": time.perf_counter() - t}
    searches = None
    if prices is not None:
        from navjax import spec_search

        t = time.perf_counter()
        with stage("spec_search"):
            searches = {name: spec_search.report(spec_search.search(vehicle, setup.p_true, starts, name, win,
                                                                    prices, targets))
                        for name in setup.configs}
        timing["spec_search_s"] = time.perf_counter() - t
    with stage("summary"):
        report = build_report(opts, setup, b, sens, starts, timing)
        if searches is not None:
            report["spec_search"] = searches
            report["spec_search_definition"] = (
                "the cheapest specs of the --costs table (price per halving, within [best, worst]) whose true sigma at "
                "the outage end (RMS over the placements, the filter told the specs) meets the targets; "
                "majorize-minimize on the budget's terms (navjax/spec_search.py, docs/budget.md)")
    report["wall_s"] = time.perf_counter() - t_all
    return report, b, setup


def build_report(opts: Options, setup, b, sens, starts, timing: dict) -> dict:
    from navjax import budget as bd
    from navjax import params as prm
    from navjax.commands.montecarlo import machine

    configs = configs_report(b, sens)
    return {
        "command": "budget",
        "command_line": command_line(opts),
        "method": METHOD,
        "outage_length_s": setup.outage_length,
        "configs_used": list(setup.configs),
        "configs": configs,
        "sensitivities_definition": (
            "d sigma / d ln(spec) at the outage end, by reverse mode through the recursion; the spec is scaled in "
            "the sensors and " + ("not in the filter (--fixed-filter)" if opts.fixed_filter else
                                  "in the filter too (a better sensor, and the filter told)")
            + "; *_fixed_filter: the sensor alone (term / sigma)") if sens is not None else None,
        "sources": list(bd.SOURCES),
        "sources_nonzero": list(b.sources),
        "filter_only_terms": list(bd.FILTER_ONLY),
        "not_modelled": list(bd.UNMODELLED),
        "timing": timing,
        "window": {"pre_s": setup.pre, "outage_s": setup.outage_length, "imu_rate_hz": setup.win.imu_rate_hz},
        "profile": {"name": setup.profile_name, "duration_s": setup.duration},
        "drive": None if opts.drive is None else str(opts.drive),
        "placement": {"kind": opts.placement, "count": int(len(starts)),
                      "min_yaw_rate_deg_s": opts.min_yaw_rate if opts.placement == "curve" else None,
                      "starts_s": [float(x) for x in starts]},
        "seed": opts.seed,
        "params_source": str(opts.params),
        "sensors_source": str(opts.sensors or opts.params),
        "params": prm.to_datasheet(setup.p_filter),
        "sensors": prm.to_datasheet(setup.p_true),
        "machine": machine(),
        "wall_s": None,
    }


def command_line(opts: Options) -> str:
    """The canonical command line that reproduces the budget (every option spelled out)."""
    argv = ["navjax", "budget", "--params", str(opts.params)]
    if opts.sensors:
        argv += ["--sensors", str(opts.sensors)]
    argv += ["--profile", opts.profile] if opts.drive is None else ["--drive", str(opts.drive)]
    argv += ["--outage-length", str(opts.outage_length), "--pre", str(opts.pre),
             "--placement", opts.placement]
    if opts.placements is not None:
        argv += ["--placements", str(opts.placements)]
    argv += ["--configs", opts.configs, "--seed", str(opts.seed), "--min-yaw-rate", f"{opts.min_yaw_rate:g}"]
    if opts.duration is not None:
        argv += ["--duration", str(opts.duration)]
    for flag in ("no_sensitivities", "fixed_filter"):
        if getattr(opts, flag):
            argv.append("--" + flag.replace("_", "-"))
    if opts.costs is not None:
        argv += ["--costs", str(opts.costs)]
    for opt in ("target_horizontal", "target_vertical"):
        v = getattr(opts, opt)
        if v is not None:
            argv += ["--" + opt.replace("_", "-"), f"{v:g}"]
    for opt in ("report", "plot", "table"):
        v = getattr(opts, opt)
        if v:
            argv += ["--" + opt, str(v)]
    return shlex.join(argv)


def cmd_budget(**options) -> int:
    """``navjax budget``: the budget of :class:`Options` (keyword arguments), its report, table
    and plot."""
    from navjax import timing
    from navjax.report import write_report
    from navjax.commands.common import check_outputs
    from navjax.io.atomic import atomic_write_text

    opts = Options(**options)
    check_outputs(files={"report": opts.report, "plot": opts.plot, "table": opts.table})
    report, b, setup = run(opts)
    with timing.stage("summary"):
        text = markdown(report)
        if "spec_search" in report:
            from navjax import spec_search

            text += "\n" + spec_search.markdown(report["spec_search"])
    with timing.stage("write"):
        if opts.table:
            atomic_write_text(opts.table, text)
    if opts.plot:
        with timing.stage("plot"):
            from navjax import plots

            title = (f"{report['outage_length_s']}-s outage, {report['placement']['count']} {opts.placement} "
                     f"placements; filter {opts.params}, sensors {opts.sensors or opts.params}")
            plots.save(plots.budget_overview(report, title=title), opts.plot)
    if opts.report:
        write_report(opts.report, report, timing.current())
    print(text, end="")
    tm = report["timing"]
    what, s = (("budget", tm["budget_s"]) if "budget_s" in tm else
               ("budget and sensitivities", tm["budget_and_sensitivities_s"]))
    print(f"{what} of {report['placement']['count']} placements x {len(setup.configs)} configurations in "
          f"{s:.1f} s", file=sys.stderr)
    return 0


def add_parser(sub):
    p = sub.add_parser("budget", help="error budget and spec sensitivities of the outage drift (no data needed)")
    p.add_argument("--params", default="paper", help="the filter's parameters: 'paper' or a TOML file")
    p.add_argument("--sensors", help="the sensors' true parameters: 'paper' or a TOML file (default: --params)")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
    p.add_argument("--drive", type=Path, metavar="DIR",
                   help="instead of --profile: a drive folder with truth.nav; the budget walks its reference "
                        "trajectory with its own IMU increments (placements in seconds from its start)")
    p.add_argument("--outage-length", default="20", help="outage length [whole s]")
    p.add_argument("--pre", default="60", help="GNSS-aided seconds before each outage [whole s]")
    p.add_argument("--placement", choices=("curve", "random"), default="curve",
                   help="curve: every curve placement of navjax montecarlo once; random: --placements uniform starts")
    p.add_argument("--placements", type=int, default=None,
                   help="random: number of placements (default 100); curve: at most this many (default all)")
    p.add_argument("--min-yaw-rate", type=float, default=5.0, help="curve placement: yaw-rate threshold [deg/s]")
    p.add_argument("--configs", default="gnss_ins,gnss_ins_odo,gnss_ins_baro,full",
                   help="comma-separated filter configurations")
    p.add_argument("--seed", type=int, default=0, help="the random placements' seed (as navjax montecarlo)")
    p.add_argument("--duration", help="seconds of profile to simulate (default: one loop beyond the first start; "
                   "with --drive: the first seconds of the drive, default all)")
    p.add_argument("--no-sensitivities", action="store_true", help="skip the reverse-mode sensitivities")
    p.add_argument("--fixed-filter", action="store_true",
                   help="sensitivities with the filter's parameters held (default: the filter follows the spec)")
    p.add_argument("--costs", type=Path, metavar="TOML",
                   help="spec search: a price table, [costs.\"section.key\"] per_halving = PRICE [best = V, worst = V] "
                        "(docs/budget.md); finds the cheapest specs that meet --target-horizontal / --target-vertical")
    p.add_argument("--target-horizontal", type=float, metavar="M",
                   help="spec search: the target true sigma_H at the outage end [m]")
    p.add_argument("--target-vertical", type=float, metavar="M",
                   help="spec search: the target true sigma_V at the outage end [m]")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: stacked bars of the budget and a tornado of the sensitivities")
    p.add_argument("--table", type=Path, help="markdown tables (also printed)")
    p.set_defaults(func=cmd_budget)
