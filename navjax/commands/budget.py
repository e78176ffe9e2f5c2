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
``..._fixed_filter`` beside them (the sensor alone changes).  Outputs are written atomically.
"""

from __future__ import annotations

import shlex
import sys
import time
import types
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError

METHOD = ("covariance analysis along the true trajectory (navjax/budget.py, docs/budget.md): the filter's own Phi, "
          "Qd, H, R (navjax.filter.epoch_model) and gains, the true noises in Joseph form, gate off; one truth "
          "recursion per source, which add up to the total")


def _setup(args):
    """The montecarlo command's validated set-up (the same placements), for one outage length."""
    from navjax.commands import montecarlo as mcc

    if args.placements <= 0:
        raise NavjaxError(f"must be positive, got {args.placements}", field="--placements")
    ns = types.SimpleNamespace(runs=args.placements, chunk=1, configs=args.configs, outage_length=args.outage_length,
                               lengths=None, pre=args.pre, min_yaw_rate=args.min_yaw_rate, profile=args.profile,
                               params=args.params, sensors=args.sensors, duration=args.duration,
                               placement=args.placement)
    return mcc.Setup(ns), ns


def run(args):
    """Set up, compute the budget and the sensitivities: (report dict, Budget, setup)."""
    import jax

    from navjax import budget as bd
    from navjax.commands import montecarlo as mcc
    from navjax.sim import trajectory
    from navjax.timing import stage

    t_all = time.perf_counter()
    with stage("read"):
        setup, ns = _setup(args)
        for name, p in (("--params", setup.p_filter), ("--sensors", setup.p_true)):
            try:
                bd._check_layout(p)
            except ValueError as e:
                raise NavjaxError(str(e), field=name) from None
    with stage("prepare"):
        vehicle = jax.block_until_ready(trajectory.ideal_imu(setup.profile, duration_s=setup.duration,
                                                             imu_rate_hz=setup.win.imu_rate_hz))
        starts = mcc.placements(setup, ns, vehicle, jax.random.fold_in(jax.random.PRNGKey(args.seed), 1))
        if args.placement == "curve" and len(starts) > args.placements and args.placements_given:
            starts = starts[: args.placements]
    win = bd.Window(setup.pre, setup.outage_length, setup.win.imu_rate_hz)
    t = time.perf_counter()
    with stage("budget"):
        b = bd.budget(vehicle, setup.p_true, setup.p_filter, starts, setup.configs, win)
    timing = {"budget_s": time.perf_counter() - t}
    sens = None
    if not args.no_sensitivities:
        t = time.perf_counter()
        with stage("sensitivities"):
            sens = bd.sensitivities(vehicle, setup.p_true, setup.p_filter, starts, setup.configs, win,
                                    retune=not args.fixed_filter)
        timing["sensitivities_s"] = time.perf_counter() - t
    with stage("summary"):
        report = build_report(args, setup, b, sens, starts, timing)
    report["wall_s"] = time.perf_counter() - t_all
    return report, b, setup


def configs_report(b, sens) -> dict:
    """``configs.<name>`` of the report: :func:`navjax.budget.summary` with every source listed and
    the sensitivities (``sens``: navjax.budget.sensitivities's (keys, {config: (2, k)}), or None)."""
    from navjax import budget as bd

    configs = bd.summary(b)
    for name, c in configs.items():
        for s in bd.SOURCES:  # every source is listed; those with a true value of 0 add nothing
            c["terms"].setdefault(s, {"horizontal_variance_m2": 0.0, "vertical_variance_m2": 0.0,
                                      "horizontal_share": 0.0, "vertical_share": 0.0})
        c["terms"] = {s: c["terms"][s] for s in bd.SOURCES}
        sh, sv = c["horizontal_sigma_m"], c["vertical_sigma_m"]
        out = {}
        keys = sens[0] if sens is not None else b.sources
        for i, k in enumerate(keys):
            t = c["terms"][k]
            row = {}
            if sens is not None:
                J = sens[1][name]
                row = {"d_horizontal_sigma_d_ln": float(J[0, i]), "d_vertical_sigma_d_ln": float(J[1, i])}
            # with the filter fixed, sigma^2 is linear in spec^2: d sigma / d ln spec = term / sigma
            row["d_horizontal_sigma_d_ln_fixed_filter"] = t["horizontal_variance_m2"] / sh if sh > 0 else 0.0
            row["d_vertical_sigma_d_ln_fixed_filter"] = t["vertical_variance_m2"] / sv if sv > 0 else 0.0
            out[k] = row
        c["sensitivities"] = out
        c["placements"] = int(b.total.shape[1])
    return configs


def library_report(b, sens, outage_length_s: int, placement: str = "curve") -> dict:
    """The part of the report that :func:`markdown` and navjax.plots.budget_overview read, for a
    budget computed with the library (notebooks)."""
    from navjax import budget as bd

    return {"configs": configs_report(b, sens), "sources": list(bd.SOURCES), "outage_length_s": outage_length_s,
            "placement": {"kind": placement, "count": int(b.total.shape[1])}}


def build_report(args, setup, b, sens, starts, timing: dict) -> dict:
    from navjax import budget as bd
    from navjax import params as prm
    from navjax.commands.montecarlo import machine

    configs = configs_report(b, sens)
    return {
        "command": "budget",
        "command_line": command_line(args),
        "method": METHOD,
        "outage_length_s": setup.outage_length,
        "configs_used": list(setup.configs),
        "configs": configs,
        "sensitivities_definition": (
            "d sigma / d ln(spec) at the outage end, by reverse mode through the recursion; the spec is scaled in "
            "the sensors and " + ("not in the filter (--fixed-filter)" if args.fixed_filter else
                                  "in the filter too (a better sensor, and the filter told)")
            + "; *_fixed_filter: the sensor alone (term / sigma)") if sens is not None else None,
        "sources": list(bd.SOURCES),
        "sources_nonzero": list(b.sources),
        "filter_only_terms": list(bd.FILTER_ONLY),
        "not_modelled": list(bd.UNMODELLED),
        "timing": timing,
        "window": {"pre_s": setup.pre, "outage_s": setup.outage_length, "imu_rate_hz": setup.win.imu_rate_hz},
        "profile": {"name": args.profile, "duration_s": setup.duration},
        "placement": {"kind": args.placement, "count": int(len(starts)),
                      "min_yaw_rate_deg_s": args.min_yaw_rate if args.placement == "curve" else None,
                      "starts_s": [float(x) for x in starts]},
        "seed": args.seed,
        "params_source": str(args.params),
        "sensors_source": str(args.sensors or args.params),
        "params": prm.to_datasheet(setup.p_filter),
        "sensors": prm.to_datasheet(setup.p_true),
        "machine": machine(),
        "wall_s": None,
    }


def command_line(args) -> str:
    argv = ["navjax", "budget", "--params", str(args.params)]
    if args.sensors:
        argv += ["--sensors", str(args.sensors)]
    argv += ["--profile", args.profile, "--outage-length", str(args.outage_length), "--pre", str(args.pre),
             "--placement", args.placement, "--placements", str(args.placements), "--configs", args.configs,
             "--seed", str(args.seed), "--min-yaw-rate", f"{args.min_yaw_rate:g}"]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    for flag in ("no_sensitivities", "fixed_filter"):
        if getattr(args, flag):
            argv.append("--" + flag.replace("_", "-"))
    for opt in ("report", "plot", "table"):
        v = getattr(args, opt)
        if v:
            argv += ["--" + opt, str(v)]
    return shlex.join(argv)


def markdown(report: dict, top: int = 6) -> str:
    """Two tables: the sigmas per configuration, and the share of each source in the horizontal
    (and vertical) outage-end variance (sources above 0.5 % in some configuration)."""
    cfg = report["configs"]
    L, n = report["outage_length_s"], next(iter(cfg.values()))["placements"]
    lines = [f"**{L}-s GNSS outage, {n} {report['placement']['kind']} placements: true and predicted σ at the "
             f"outage end (RMS over the placements)**", "",
             "| configuration | σ_H true [m] | σ_H predicted [m] | σ_V true [m] | σ_V predicted [m] "
             "| largest sources of σ_H² |",
             "|:---|---:|---:|---:|---:|:---|"]
    for name, c in cfg.items():
        big = sorted(c["terms"].items(), key=lambda kv: -kv[1]["horizontal_share"])[:3]
        lines.append(f"| {name} | {c['horizontal_sigma_m']:.3f} | {c['predicted_horizontal_sigma_m']:.3f} | "
                     f"{c['vertical_sigma_m']:.3f} | {c['predicted_vertical_sigma_m']:.3f} | "
                     + ", ".join(f"{k} {100 * v['horizontal_share']:.0f} %" for k, v in big) + " |")
    lines += ["", "**Share of each source in the outage-end variance, horizontal / vertical [%]**", "",
              "| source | " + " | ".join(cfg) + " |", "|:---|" + "---:|" * len(cfg)]
    for s in report["sources"]:
        shares = [(c["terms"][s]["horizontal_share"], c["terms"][s]["vertical_share"]) for c in cfg.values()]
        if max(max(a, b) for a, b in shares) < 0.005:
            continue
        lines.append(f"| {s} | " + " | ".join(f"{100 * a:.1f} / {100 * b:.1f}" for a, b in shares) + " |")
    has_sens = any("d_horizontal_sigma_d_ln" in r for c in cfg.values() for r in c["sensitivities"].values())
    key = "d_horizontal_sigma_d_ln" if has_sens else "d_horizontal_sigma_d_ln_fixed_filter"
    lines += ["", f"**Sensitivity d σ_H / d ln(spec) [m] ({'filter retuned' if has_sens else 'filter fixed'}); "
              "halving a spec changes σ_H by about −0.69 × this**", "",
              "| spec | " + " | ".join(cfg) + " |", "|:---|" + "---:|" * len(cfg)]
    keys = next(iter(cfg.values()))["sensitivities"].keys()
    ranked = sorted(keys, key=lambda k: -max(abs(c["sensitivities"][k].get(key, 0.0)) for c in cfg.values()))
    for k in ranked[:top * 2]:
        lines.append(f"| {k} | " + " | ".join(f"{c['sensitivities'][k].get(key, 0.0):.4f}" for c in cfg.values())
                     + " |")
    return "\n".join(lines) + "\n"


def cmd_budget(args) -> int:
    from navjax import timing
    from navjax.report import write_report
    from navjax.commands.common import check_outputs
    from navjax.io.atomic import atomic_write_text

    check_outputs(args, files=("report", "plot", "table"))
    report, b, setup = run(args)
    with timing.stage("summary"):
        text = markdown(report)
    with timing.stage("write"):
        if args.table:
            atomic_write_text(args.table, text)
    if args.plot:
        with timing.stage("plot"):
            from navjax import plots

            title = (f"{report['outage_length_s']}-s outage, {report['placement']['count']} {args.placement} "
                     f"placements; filter {args.params}, sensors {args.sensors or args.params}")
            plots.save(plots.budget_overview(report, title=title), args.plot)
    if args.report:
        write_report(args.report, report, timing.current())
    print(text, end="")
    tm = report["timing"]
    extra = f", sensitivities {tm['sensitivities_s']:.1f} s" if "sensitivities_s" in tm else ""
    print(f"budget of {report['placement']['count']} placements x {len(setup.configs)} configurations in "
          f"{tm['budget_s']:.1f} s{extra}", file=sys.stderr)
    return 0


def add_parser(sub):
    p = sub.add_parser("budget", help="error budget and spec sensitivities of the outage drift (no data needed)")
    p.add_argument("--params", default="paper", help="the filter's parameters: 'paper' or a TOML file")
    p.add_argument("--sensors", help="the sensors' true parameters: 'paper' or a TOML file (default: --params)")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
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
    p.add_argument("--duration", help="seconds of profile to simulate (default: one loop beyond the first start)")
    p.add_argument("--no-sensitivities", action="store_true", help="skip the reverse-mode sensitivities")
    p.add_argument("--fixed-filter", action="store_true",
                   help="sensitivities with the filter's parameters held (default: the filter follows the spec)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: stacked bars of the budget and a tornado of the sensitivities")
    p.add_argument("--table", type=Path, help="markdown tables (also printed)")

    def func(args):
        args.placements_given = args.placements is not None
        if args.placements is None:
            args.placements = 100
        return cmd_budget(args)

    p.set_defaults(func=func)
