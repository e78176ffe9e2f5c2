"""``navjax montecarlo``: vmap Monte Carlo of GNSS outages, several configurations side by side.

    navjax montecarlo --params paper --profile campus --runs 1000 --outage-length 20 \\
        --placement curve --configs gnss_ins,gnss_ins_odo,gnss_ins_baro,full \\
        --report mc.json --table mc.md --plot mc.png

One *run* is one seed and one outage placement: a window of the profile (``--pre`` GNSS-aided
seconds, the outage, 2 s after the longest outage) with its own sensor errors, filtered by every
configuration on the same data (paired).  With ``--lengths`` every run is repeated for each
outage length in the same study (same seed, same placement), so the study holds
``runs x lengths`` simulated windows; ``runs_per_minute`` counts those windows.

Placements: ``curve`` cycles through the whole seconds where the profile's yaw rate is at least
``--min-yaw-rate`` (:func:`navjax.protocols.on_curves`; run i uses placement i mod P);
``random`` draws one uniform start per run (:func:`navjax.protocols.random_windows`, key from
``--seed``).  The profile is simulated for one full loop beyond the earliest start unless
``--duration`` says otherwise.

Outputs (each written atomically): ``--report`` JSON (see :func:`build_report` for the keys),
``--table`` markdown (one table per length; also printed), ``--plot`` one PNG with the CDFs of
the end-of-outage errors (top) and the error growth through the longest outage (bottom)
(:func:`navjax.plots.mc_overview`), ``--save-runs`` the per-run metrics as ``.npz``
(:func:`load_runs` reads them back into a :class:`navjax.montecarlo.Study`).
"""

from __future__ import annotations

import math
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError

CONSISTENCY_TOLERANCE = 0.15
RUN_DEFINITION = ("one run = one seed and one outage placement (a simulated window of the profile) filtered by "
                  "every configuration in 'configs' on the same sensor data; with several outage lengths each run "
                  "is simulated once per length, and runs_per_minute counts these windows "
                  "(windows / study_s * 60, compilation included)")


# ------------------------------------------------------------------------------------ arguments


def parse_configs(text: str) -> tuple:
    from navjax.inputs import configuration

    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise NavjaxError("no configuration given", field="--configs")
    for n in names:
        configuration(n, field="--configs")
    if len(set(names)) != len(names):
        raise NavjaxError(f"a configuration is repeated in {text!r}", field="--configs")
    return names


def whole_seconds(text, field: str, minimum: int = 1) -> int:
    """A positive whole number of seconds (``20`` or ``20.0``)."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise NavjaxError(f"must be a whole number of seconds, got {text!r}", field=field) from None
    if not math.isfinite(v) or v != round(v) or v < minimum:
        raise NavjaxError(f"must be a whole number of seconds >= {minimum}, got {text!r}", field=field)
    return int(round(v))


def parse_lengths(text: str) -> tuple:
    parts = [x.strip() for x in str(text).split(",") if x.strip()]
    if not parts:
        raise NavjaxError("no outage length given", field="--lengths")
    lengths = tuple(whole_seconds(x, "--lengths") for x in parts)
    if len(set(lengths)) != len(lengths):
        raise NavjaxError(f"an outage length is repeated in {text!r}", field="--lengths")
    return lengths


class Setup:
    """The validated options of a study (everything but the arrays)."""

    def __init__(self, args):
        from navjax import params as prm
        from navjax.sim import profiles

        if args.runs <= 0:
            raise NavjaxError(f"must be positive, got {args.runs}", field="--runs")
        if args.chunk <= 0:
            raise NavjaxError(f"must be positive, got {args.chunk}", field="--chunk")
        self.configs = parse_configs(args.configs)
        self.outage_length = whole_seconds(args.outage_length, "--outage-length")
        self.lengths = parse_lengths(args.lengths) if args.lengths else (self.outage_length,)
        self.main_length = self.outage_length if self.outage_length in self.lengths else self.lengths[0]
        self.pre = whole_seconds(args.pre, "--pre", minimum=3)
        if not args.min_yaw_rate > 0:
            raise NavjaxError(f"must be positive, got {args.min_yaw_rate:g}", field="--min-yaw-rate")
        self.profile = profiles.get(args.profile)
        self.p_filter = prm.load(args.params)
        self.p_true = prm.load(args.sensors) if args.sensors else self.p_filter
        from navjax.montecarlo import Window

        self.win = Window(pre=self.pre, length=max(self.lengths))
        lead = sum(s.duration_s for s in self.profile.lead)
        loop = sum(s.duration_s for s in self.profile.loop)
        # the window starts once the car has left its standstill: the filter's own start-up never
        # begins at rest with an unknown heading (it takes the heading when the car moves), and a
        # window that did would start the odometer/NHC updates on a yaw error of several degrees
        self.first_start = int(math.ceil(lead)) + self.pre + 1
        self.last_start_min = self.first_start + lead + loop  # one loop of starts beyond the first
        if args.duration is None:
            self.duration = float(math.ceil(self.last_start_min + self.win.length + self.win.post + 1))
        else:
            self.duration = float(whole_seconds(args.duration, "--duration"))
        self.last_start = int(math.floor(self.duration - self.win.length - self.win.post))
        if self.last_start < self.first_start:
            raise NavjaxError(
                f"a {self.win.seconds}-s window (pre {self.pre} s, outage {self.win.length} s, post {self.win.post} s) "
                f"does not fit in {self.duration:g} s of profile", field="--duration")


def placements(setup: Setup, args, vehicle, key):
    """Outage start times [s] of the P placements (whole seconds, each fits in the profile)."""
    from navjax import protocols

    if args.placement == "curve":
        t = np.asarray(vehicle.t)
        w = protocols.on_curves(t, np.asarray(vehicle.w_nb_b[:, 2]), float(setup.win.length), n=10**9,
                                t_min=float(setup.first_start), min_rate_deg_s=args.min_yaw_rate)
        starts = np.array([a for a, _ in w if a <= setup.last_start])
        if not starts.size:
            raise NavjaxError(f"no curve (yaw rate >= {args.min_yaw_rate:g} deg/s) leaves room for a "
                              f"{setup.win.seconds}-s window in {setup.duration:g} s of profile", field="--placement")
    else:
        span = setup.win.length + setup.win.post
        w = protocols.random_windows(key, args.runs, float(span), float(setup.first_start),
                                     float(setup.last_start + span + 1) - 1e-9)
        starts = np.array([a for a, _ in w])
    if np.any(starts < setup.first_start) or np.any(starts > setup.last_start):
        raise NavjaxError("an outage placement does not fit in the simulated profile", field="--placement")
    return starts


# ---------------------------------------------------------------------------------------- study


def run(args):
    """Simulate, run the study, summarize: (report dict, Study, Setup)."""
    import jax
    from tqdm import tqdm

    from navjax import montecarlo as mc
    from navjax import runner
    from navjax.sim import trajectory
    from navjax.timing import stage

    t_all = time.perf_counter()
    with stage("read"):
        setup = Setup(args)
    with stage("prepare"):  # the vehicle's ideal trajectory and the outage placements
        base = jax.random.PRNGKey(args.seed)
        run_keys = np.asarray(jax.random.split(jax.random.fold_in(base, 0), args.runs))
        t = time.perf_counter()
        vehicle = jax.block_until_ready(trajectory.ideal_imu(setup.profile, duration_s=setup.duration,
                                                             imu_rate_hz=setup.win.imu_rate_hz))
        vehicle_s = time.perf_counter() - t
        starts = placements(setup, args, vehicle, jax.random.fold_in(base, 1))
    run_starts = starts[np.arange(args.runs) % len(starts)]
    nL = len(setup.lengths)
    keys = np.tile(run_keys, (nL, 1))
    st = np.tile(run_starts, nL)
    lens = np.repeat(np.asarray(setup.lengths), args.runs)
    total = len(lens)
    marks = []
    t = time.perf_counter()
    with stage("montecarlo"), tqdm(total=total, unit="run", desc="montecarlo", file=sys.stderr,
                                   dynamic_ncols=True) as bar:
        def progress(n):
            marks.append((time.perf_counter(), n))
            bar.update(n)

        try:
            study = mc.run_study(vehicle, setup.p_true, setup.p_filter, keys, st, lens, setup.configs, setup.win,
                                 gate=runner.gate_thresholds(runner.GATE_PROB), chunk=args.chunk, progress=progress)
        except ValueError as e:  # a window outside the profile (checked above; kept as a guard)
            raise NavjaxError(str(e), field="--placement") from None
    study_s = time.perf_counter() - t
    timing = {"vehicle_s": vehicle_s, "study_s": study_s,
              "first_chunk_s": marks[0][0] - t if marks else None, "chunks": len(marks)}
    if len(marks) > 1:
        done_after_first = total - marks[0][1]
        timing["steady_runs_per_minute"] = done_after_first / (marks[-1][0] - marks[0][0]) * 60.0
    else:
        timing["steady_runs_per_minute"] = None
    with stage("summary"):
        report = build_report(args, setup, study, starts, timing)
    report["wall_s"] = time.perf_counter() - t_all
    return report, study, setup


def consistency(summary: dict, study=None, length=None) -> dict:
    """Predicted sigma / Monte Carlo RMS per configuration, horizontal and vertical.

    ``interval_if_consistent`` is where the ratio falls with 95 % probability for a consistent
    filter: the sum of squared end errors over the runs is then a sum of sigma_i^2 chi-square(k)
    terms (k = 2 horizontal, 1 vertical), taken as chi-square with the Satterthwaite degrees of
    freedom ``k (sum sigma_i^2)^2 / sum sigma_i^4`` (``k x runs`` when every run has the same sigma).
    With few runs a ratio outside the +-15 % tolerance can still be chance; a ratio inside the
    tolerance but outside the interval is a real (if small) mismatch.
    """
    out = {}
    for j, (name, s) in enumerate(summary.items()):
        row = {}
        for axis, dof, key_e, key_s in (("horizontal", 2, "horizontal_error_m", "predicted_horizontal_sigma_m"),
                                         ("vertical", 1, "vertical_error_m", "predicted_vertical_sigma_m")):
            rms = s[key_e]["rms"]
            ratio = s[key_s] / rms if rms > 0 else float("inf")
            k = dof * s["runs"]
            if study is not None:
                sel = study.lengths == length
                var = np.asarray(getattr(study.metrics, key_s))[sel, study.configs.index(name)] ** 2
                k = dof * float(np.sum(var)) ** 2 / max(float(np.sum(var**2)), 1e-300)
            row[axis] = {
                "predicted_sigma_m": s[key_s],
                "mc_rms_m": rms,
                "ratio": ratio,
                "pass": bool(abs(ratio - 1.0) <= CONSISTENCY_TOLERANCE),
                "interval_if_consistent": list(_ratio_interval(k)),
                "effective_dof": k,
            }
        row["pass"] = row["horizontal"]["pass"] and row["vertical"]["pass"]
        out[name] = row
    return {"tolerance": CONSISTENCY_TOLERANCE, "definition": "ratio = predicted sigma (RMS over runs) / "
            "Monte Carlo RMS error at the outage end; pass: |ratio - 1| <= tolerance",
            "all_pass": all(r["pass"] for r in out.values()), "configs": out}


_INTERVALS = {}


def _ratio_interval(k: float):
    """95 % interval of sqrt(k / X), X ~ chi-square(k) (k rounded to 0.01 for the cache)."""
    k = max(round(float(k), 2), 0.01)
    if k not in _INTERVALS:
        from navjax.runner import chi2_quantile

        lo, hi = chi2_quantile(0.025, k), chi2_quantile(0.975, k)
        _INTERVALS[k] = (math.sqrt(k / hi), math.sqrt(k / lo))
    return _INTERVALS[k]


def machine() -> dict:
    import jax

    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "device_count": len(jax.devices()),
        "devices": [str(d) for d in jax.devices()],
    }


def command_line(args) -> str:
    """The canonical command line that reproduces the study (every option spelled out)."""
    argv = ["navjax", "montecarlo", "--params", str(args.params)]
    if args.sensors:
        argv += ["--sensors", str(args.sensors)]
    argv += ["--profile", args.profile, "--runs", str(args.runs), "--outage-length", str(args.outage_length)]
    if args.lengths:
        argv += ["--lengths", args.lengths]
    argv += ["--placement", args.placement, "--pre", str(args.pre), "--configs", args.configs, "--seed", str(args.seed),
             "--chunk", str(args.chunk), "--min-yaw-rate", f"{args.min_yaw_rate:g}"]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    for opt in ("report", "plot", "table", "save_runs"):
        v = getattr(args, opt)
        if v:
            argv += ["--" + opt.replace("_", "-"), str(v)]
    return shlex.join(argv)


def build_report(args, setup: Setup, study, starts, timing: dict) -> dict:
    from navjax import montecarlo as mc
    from navjax import params as prm

    windows = len(study.lengths)
    per_length = {}
    for L in setup.lengths:
        s = mc.summarize(study, length=L)
        per_length[str(L)] = {"configs": s, "consistency": consistency(s, study, L)}
    main = per_length[str(setup.main_length)]
    report = {
        "command": "montecarlo",
        "command_line": command_line(args),
        "runs": args.runs,
        "windows": windows,
        "run_definition": RUN_DEFINITION,
        "wall_s": None,
        "runs_per_minute": windows / timing["study_s"] * 60.0,
        "config_runs_per_minute": windows * len(setup.configs) / timing["study_s"] * 60.0,
        "timing": timing,
        "configs_used": list(setup.configs),
        "outage_length_s": setup.main_length,
        "configs": main["configs"],
        "consistency": main["consistency"],
    }
    if args.lengths:
        report["lengths"] = per_length
    report.update({
        "window": {"pre_s": setup.win.pre, "length_max_s": setup.win.length, "post_s": setup.win.post,
                   "imu_rate_hz": setup.win.imu_rate_hz},
        "profile": {"name": args.profile, "duration_s": setup.duration},
        "placement": {"kind": args.placement, "count": int(len(starts)),
                      "min_yaw_rate_deg_s": args.min_yaw_rate if args.placement == "curve" else None,
                      "rule": "run i uses placement i mod count", "starts_s": [float(x) for x in starts]},
        "seed": args.seed,
        "chunk": args.chunk,
        "faults": int(np.sum(study.metrics.faults)),
        "params_source": str(args.params),
        "sensors_source": str(args.sensors or args.params),
        "params": prm.to_datasheet(setup.p_filter),
        "sensors": prm.to_datasheet(setup.p_true),
        "machine": machine(),
    })
    return report


# --------------------------------------------------------------------------------------- output


def _f(x, nd=2):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def markdown_table(summary: dict, *, title: str | None = None) -> str:
    """A seed-Table-4-style table: one row per configuration (``summary``: navjax.montecarlo.summarize).

    Columns: horizontal error at the outage end (mean, RMS, p50, p95), height error (the same),
    the maximum horizontal error inside the outage (mean over runs), the end error as % of the
    distance travelled (mean), and the filter's predicted sigma at the end (RMS over runs).
    """
    head = ["configuration", "runs", "H mean [m]", "H RMS [m]", "H p50 [m]", "H p95 [m]",
            "V mean [m]", "V RMS [m]", "V p50 [m]", "V p95 [m]", "max H in outage, mean [m]",
            "H error [% of distance]", "predicted σ_H [m]", "predicted σ_V [m]"]
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|")
    for name, s in summary.items():
        h, v = s["horizontal_error_m"], s["vertical_error_m"]
        row = [name, str(s["runs"]), *(_f(h[k]) for k in ("mean", "rms", "p50", "p95")),
               *(_f(v[k]) for k in ("mean", "rms", "p50", "p95")), _f(s["max_horizontal_error_m"]["mean"]),
               _f(s["error_percent_of_distance"]["mean"]), _f(s["predicted_horizontal_sigma_m"]),
               _f(s["predicted_vertical_sigma_m"])]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def tables(report: dict) -> str:
    """The markdown of every outage length in a report (H: horizontal, V: height)."""
    per = report.get("lengths") or {str(report["outage_length_s"]): {"configs": report["configs"]}}
    parts = []
    for L, d in per.items():
        first = next(iter(d["configs"].values()))
        title = (f"{L}-s GNSS outage, {report['runs']} runs, {report['placement']['kind']} placement, "
                 f"mean distance {first['distance_m']:.0f} m; H horizontal, V height error at the outage end")
        parts.append(markdown_table(d["configs"], title=title))
    return "\n".join(parts)


def save_runs(path, study) -> None:
    """The per-run metrics (arrays of navjax.montecarlo.RunMetrics, (windows, configs, ...)) as npz."""
    from navjax.io.atomic import atomic_path

    arrays = {f"metrics_{k}": np.asarray(v) for k, v in study.metrics._asdict().items()}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, configs=np.array(study.configs), lengths=study.lengths, starts_s=study.starts_s,
                                **arrays)


def load_runs(path):
    """Read :func:`save_runs` back into a :class:`navjax.montecarlo.Study`."""
    from navjax import montecarlo as mc

    with np.load(path) as z:
        m = mc.RunMetrics(**{k: z[f"metrics_{k}"] for k in mc.RunMetrics._fields})
        return mc.Study(m, tuple(str(c) for c in z["configs"]), z["lengths"], z["starts_s"])


def fault_report(study) -> dict:
    """Faulted epochs over the study, and where the first faulted run is (report keys)."""
    f = np.asarray(study.metrics.faults)  # (windows, configs)
    runs = np.argwhere(f != 0)
    first = None
    if runs.size:
        i, j = (int(x) for x in runs[0])
        first = {"window": i, "config": study.configs[j], "length_s": int(study.lengths[i]),
                 "start_s": float(study.starts_s[i]), "epochs": int(f[i, j])}
    return {"faulted_runs": int(runs.shape[0]), "first_faulted_run": first}


def cmd_montecarlo(args) -> int:
    from navjax import timing
    from navjax.report import write_report
    from navjax.commands.common import check_outputs, fault_exit
    from navjax.io.atomic import atomic_write_text

    check_outputs(args, files=("report", "plot", "table", "save_runs"))
    report, study, setup = run(args)
    with timing.stage("summary"):
        report.update(fault_report(study))
        text = tables(report)
    with timing.stage("write"):
        if args.table:
            atomic_write_text(args.table, text)
        if args.save_runs:
            save_runs(args.save_runs, study)
    if args.plot:
        with timing.stage("plot"):
            from navjax import plots

            title = (f"{args.runs} runs, {args.placement} placement, {setup.main_length}-s outage "
                     f"(growth: {setup.win.length} s); filter {args.params}, sensors {args.sensors or args.params}")
            plots.save(plots.mc_overview(study, setup.configs, length=setup.main_length, title=title), args.plot)
    if args.report:  # last, so that its timings_s covers the other outputs
        write_report(args.report, report, timing.current())
    print(text, end="")
    c = report["consistency"]
    ratios = ", ".join(f"{k} {v['horizontal']['ratio']:.2f}/{v['vertical']['ratio']:.2f}"
                       for k, v in c["configs"].items())
    print(f"consistency (predicted sigma / MC RMS, horizontal/vertical): {ratios}; "
          f"{'all within' if c['all_pass'] else 'not all within'} ±{100 * CONSISTENCY_TOLERANCE:.0f} %")
    print(f"{report['windows']} runs in {report['timing']['study_s']:.1f} s "
          f"({report['runs_per_minute']:.0f} runs/min), {report['faults']} numerical faults")
    first = report["first_faulted_run"]
    where = "" if first is None else (
        f"in {report['faulted_runs']} runs; the first in window {first['window']} ({first['config']}, "
        f"{first['length_s']}-s outage starting at t = {first['start_s']:.0f} s of the profile)")
    return fault_exit(report["faults"], where, args.allow_faults)


def add_parser(sub):
    p = sub.add_parser("montecarlo", help="vmap Monte Carlo of GNSS outages over seeds and placements")
    p.add_argument("--params", default="paper", help="the filter's fixed parameters: 'paper' or a TOML file")
    p.add_argument("--sensors", help="the simulator's true parameters: 'paper' or a TOML file (default: --params)")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
    p.add_argument("--runs", type=int, default=100, help="number of runs (seeds), each with its own placement")
    p.add_argument("--outage-length", default="20", help="outage length [whole s] (the top-level 'configs')")
    p.add_argument("--lengths", help="several outage lengths [whole s], e.g. 10,20,60,120: each run once per length")
    p.add_argument("--placement", choices=("curve", "random"), default="curve",
                   help="curve: outages start in curves, cycled over the runs; random: a uniform start per run")
    p.add_argument("--min-yaw-rate", type=float, default=5.0, help="curve placement: yaw-rate threshold [deg/s]")
    p.add_argument("--pre", default="60", help="GNSS-aided seconds before each outage [whole s]")
    p.add_argument("--configs", default="gnss_ins,gnss_ins_odo,gnss_ins_baro,full",
                   help="comma-separated filter configurations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=256, help="runs per compiled batch (memory bound)")
    p.add_argument("--duration", help="seconds of profile to simulate (default: one loop beyond the first start)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: CDFs of the end errors and the error growth")
    p.add_argument("--table", type=Path, help="markdown table(s), seed Table 4 style")
    p.add_argument("--save-runs", type=Path, help="per-run metrics (.npz), read back by load_runs")
    from navjax.commands.common import add_allow_faults

    add_allow_faults(p)
    p.set_defaults(func=cmd_montecarlo)
