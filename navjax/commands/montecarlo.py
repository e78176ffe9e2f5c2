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

Outputs (each written atomically): ``--report`` JSON (:meth:`navjax.api.MonteCarlo.report` and :func:`run`),
``--table`` markdown (one table per length; also printed), ``--plot`` one PNG with the CDFs of
the end-of-outage errors (top) and the error growth through the longest outage (bottom)
(:func:`navjax.plots.mc_overview`), ``--save-runs`` the per-run metrics as ``.npz``
(:func:`load_runs` reads them back into a :class:`navjax.mc.Study`).
"""

from __future__ import annotations

import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navjax import distributed
from navjax.commands.common import option_names
from navjax.errors import NavjaxError

RUN_DEFINITION = ("one run = one seed and one outage placement (a simulated window of the profile) filtered by "
                  "every configuration in 'configs' on the same sensor data; with several outage lengths each run "
                  "is simulated once per length, and runs_per_minute counts these windows "
                  "(windows / study_s * 60, compilation included)")


# ---------------------------------------------------------------------------------------- study


class Options(NamedTuple):
    """The options of ``navjax montecarlo`` (``--outage-length``: ``outage_length``), with its
    defaults; :func:`cmd_montecarlo` takes them as keyword arguments."""

    params: str = "paper"  # the filter's fixed parameters: 'paper' or a TOML file
    sensors: str | None = None  # the simulator's true parameters (None: params)
    profile: str = "campus"
    runs: int = 100
    outage_length: str = "20"  # [whole s]
    lengths: str | None = None  # several outage lengths, "10,20,60"
    placement: str = "curve"  # or "random"
    min_yaw_rate: float = 5.0  # [deg/s], curve placement
    pre: str = "60"  # GNSS-aided seconds before each outage
    configs: str = "gnss_ins,gnss_ins_odo,gnss_ins_baro,full"
    seed: int = 0
    chunk: int | None = None  # runs per compiled batch (None: navjax.mc.chunk_size)
    duration: str | None = None  # seconds of profile (None: one loop beyond the first start)
    report: Path | None = None
    plot: Path | None = None
    table: Path | None = None
    save_runs: Path | None = None
    allow_faults: bool = False


def setup_from(opts: Options):
    """The study's plan (:class:`navjax.mcplan.Setup`) from the command's options; a bad value's
    error names its option."""
    from navjax import mcplan

    with option_names():
        for name in ("runs", "chunk"):
            if getattr(opts, name) is not None and getattr(opts, name) <= 0:
                raise NavjaxError(f"must be positive, got {getattr(opts, name)}", field=name)
        return mcplan.Setup(profile=opts.profile, params=opts.params, sensors=opts.sensors, configs=opts.configs,
                            outage_length=opts.outage_length, lengths=opts.lengths, pre=opts.pre,
                            duration=opts.duration, min_yaw_rate=opts.min_yaw_rate)


def run(opts: Options):
    """Simulate, run the study, summarize: (report dict, navjax.api.MonteCarlo)."""
    from tqdm import tqdm

    from navjax import api, mc
    from navjax.timing import stage

    t_all = time.perf_counter()
    with stage("read"):
        setup = setup_from(opts)  # the options checked before any work
    bar = []  # the progress bar, from the moment the study starts (an error before it prints one line only)

    def progress(n):
        if not distributed.is_main():
            return
        if not bar:
            bar.append(tqdm(total=opts.runs * len(setup.lengths), unit="run", desc="montecarlo", file=sys.stderr,
                            dynamic_ncols=True))
        bar[0].update(n)

    try:
        with option_names():
            mcr = api.montecarlo(runs=opts.runs, placement=opts.placement, seed=opts.seed, chunk=opts.chunk,
                                 progress=progress, setup=setup)
    except mc.WindowOutsideProfile as e:  # checked in the plan; kept as a guard
        raise NavjaxError(str(e), field="--placement") from None
    finally:
        if bar:
            bar[0].close()
    with stage("summary"):
        report = {"command": "montecarlo", "command_line": command_line(opts), "run_definition": RUN_DEFINITION,
                  **mcr.report(), "chunk": mc.chunk_size(opts.chunk),
                  "params_source": str(opts.params),
                  "sensors_source": str(opts.sensors or opts.params), "machine": machine(),
                  "processes": distributed.count()}
    report["wall_s"] = time.perf_counter() - t_all
    return report, mcr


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


def command_line(opts: Options) -> str:
    """The canonical command line that reproduces the study (every option spelled out)."""
    argv = ["navjax", "montecarlo", "--params", str(opts.params)]
    if opts.sensors:
        argv += ["--sensors", str(opts.sensors)]
    argv += ["--profile", opts.profile, "--runs", str(opts.runs), "--outage-length", str(opts.outage_length)]
    if opts.lengths:
        argv += ["--lengths", opts.lengths]
    argv += ["--placement", opts.placement, "--pre", str(opts.pre), "--configs", opts.configs, "--seed", str(opts.seed),
             "--min-yaw-rate", f"{opts.min_yaw_rate:g}"]
    if opts.chunk is not None:  # the study's numbers do not depend on it (nor on the devices)
        argv += ["--chunk", str(opts.chunk)]
    if opts.duration is not None:
        argv += ["--duration", str(opts.duration)]
    for opt in ("report", "plot", "table", "save_runs"):
        v = getattr(opts, opt)
        if v:
            argv += ["--" + opt.replace("_", "-"), str(v)]
    return shlex.join(argv)


# --------------------------------------------------------------------------------------- output


def tables(report: dict) -> str:
    """The markdown of every outage length in a report (H: horizontal, V: height)."""
    from navjax.mc import markdown_table

    per = report.get("lengths") or {str(report["outage_length_s"]): {"configs": report["configs"]}}
    parts = []
    for L, d in per.items():
        first = next(iter(d["configs"].values()))
        title = (f"{L}-s GNSS outage, {report['runs']} runs, {report['placement']['kind']} placement, "
                 f"mean distance {first['distance_m']:.0f} m; H horizontal, V height error at the outage end")
        parts.append(markdown_table(d["configs"], title=title))
    return "\n".join(parts)


def save_runs(path, study) -> None:
    """The per-run metrics (arrays of navjax.mc.RunMetrics, (windows, configs, ...)) as npz."""
    from navjax.io.atomic import atomic_path

    arrays = {f"metrics_{k}": np.asarray(v) for k, v in study.metrics._asdict().items()}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, configs=np.array(study.configs), lengths=study.lengths, starts_s=study.starts_s,
                                **arrays)


def load_runs(path):
    """Read :func:`save_runs` back into a :class:`navjax.mc.Study`."""
    from navjax import mc

    with np.load(path) as z:
        m = mc.RunMetrics(**{k: z[f"metrics_{k}"] for k in mc.RunMetrics._fields})
        return mc.Study(m, tuple(str(c) for c in z["configs"]), z["lengths"], z["starts_s"])


def cmd_montecarlo(**options) -> int:
    """``navjax montecarlo``: the study of :class:`Options` (keyword arguments), its report,
    table, plot and per-run metrics."""
    from navjax import timing
    from navjax.mc import CONSISTENCY_TOLERANCE
    from navjax.report import write_report
    from navjax.commands.common import check_outputs, fault_exit
    from navjax.io.atomic import atomic_write_text

    opts = Options(**options)
    check_outputs(files={"report": opts.report, "plot": opts.plot, "table": opts.table, "save_runs": opts.save_runs})
    report, mcr = run(opts)
    if not distributed.is_main():  # several processes (--processes): process 0 has the same study and writes it
        return 0
    study, setup = mcr.study, mcr.setup
    with timing.stage("summary"):
        text = tables(report)
    with timing.stage("write"):
        if opts.table:
            atomic_write_text(opts.table, text)
        if opts.save_runs:
            save_runs(opts.save_runs, study)
    if opts.plot:
        with timing.stage("plot"):
            from navjax import plots

            title = (f"{opts.runs} runs, {opts.placement} placement, {setup.main_length}-s outage "
                     f"(growth: {setup.win.length} s); filter {opts.params}, sensors {opts.sensors or opts.params}")
            plots.save(plots.mc_overview(study, setup.configs, length=setup.main_length, title=title), opts.plot)
    if opts.report:  # last, so that its timings_s covers the other outputs
        write_report(opts.report, report, timing.current())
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
    return fault_exit(report["faults"], where, opts.allow_faults)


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
    p.add_argument("--chunk", type=int, default=None,
                   help="runs per compiled batch, sharded over the CPU devices (memory bound; default 32 per device)")
    p.add_argument("--duration", help="seconds of profile to simulate (default: one loop beyond the first start)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: CDFs of the end errors and the error growth")
    p.add_argument("--table", type=Path, help="markdown table(s), seed Table 4 style")
    p.add_argument("--save-runs", type=Path, help="per-run metrics (.npz), read back by load_runs")
    from navjax.commands.common import add_allow_faults, add_processes

    add_allow_faults(p)
    add_processes(p, "the runs sharded over them; process 0 writes the outputs")
    p.set_defaults(func=cmd_montecarlo)
