"""navjax as a library: simulate or read a drive, run the filter, study GNSS outages by Monte Carlo.

The same work as the command line, with plain arguments and the same defaults; the commands are
shells over these (the fit is :func:`tuning.fit`: ``tuning`` sits above ``navjax``)::

    import navjax, tuning

    drive = navjax.simulate("campus", duration_s=600.0, seed=0)      # in memory, a DriveFolder
    fit = tuning.fit([drive], init="paper", config="gnss_ins_odo")    # .params, .report(), .history
    run = navjax.run(drive, fit.params, "gnss_ins_odo", outages=["+400:430"])
    run.outages[0]["horizontal_error_m"]                              # .report(), .trajectory, .plot()
    study = navjax.montecarlo(fit.params, runs=64, outage_length=20)  # .table(), .plot(), .report()

Units: seconds, metres, SI inside; parameter files and reports in datasheet units (navjax.params).
Outage windows are ``(start, end)`` pairs of GPS seconds, or strings as ``navjax run --outage``
writes them: ``"START:END"`` in GPS seconds, ``"+S:E"`` in seconds from the drive's start.
Every bad argument raises a :class:`navjax.errors.NavjaxError` that names it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navjax import timing
from navjax.errors import NavjaxError


def _params(value):
    """A navjax.params.Params from ``"paper"``, a TOML file or a Params."""
    from navjax import params as prm

    return value if isinstance(value, prm.Params) else prm.load(value)


def _drive(value):
    """A DriveFolder from a DriveFolder or a folder path."""
    from navjax.io import DriveFolder, read_drive

    return value if isinstance(value, DriveFolder) else read_drive(value)


# ------------------------------------------------------------------------------------------ drives


def simulate(profile: str = "campus", sensors="paper", *, duration_s: float = 600.0, imu_rate_hz: float = 50.0,
             seed: int = 0):
    """A simulated drive in memory (``navjax simulate`` without the folder).

    Args:
      profile: trajectory profile (navjax.sim.profiles: ``campus``, ``static``).
      sensors: the true sensors: ``"paper"``, a TOML file or a navjax.params.Params.
      duration_s: seconds of drive; imu_rate_hz: the IMU rate; seed: the sensor errors' PRNG seed
        (``jax.random.PRNGKey(seed)``).
    Returns:
      a :class:`navjax.io.DriveFolder`, the one ``navjax.read_drive`` would read back from the
      folder ``navjax simulate`` writes with the same arguments (:func:`navjax.io.from_arrays`);
      :func:`write_drive` writes it.
    """
    import jax

    from navjax import sim
    from navjax.io import from_arrays

    if not duration_s > 0:
        raise NavjaxError(f"must be positive, got {duration_s!r}", field="duration_s")
    if not imu_rate_hz > 0:
        raise NavjaxError(f"must be positive, got {imu_rate_hz!r}", field="imu_rate_hz")
    p = _params(sensors)
    name = sensors if isinstance(sensors, (str, Path)) else "custom"
    drive = sim.simulate(sim.profiles.get(profile), p, jax.random.PRNGKey(seed), duration_s=duration_s,
                         imu_rate_hz=imu_rate_hz)
    arrays = sim.to_folder_arrays(drive, profile=profile, seed=seed, sensors_name=str(name))
    arrays["config"].setdefault("source", {}).update({"seed": seed, "sensors": str(name)})
    return from_arrays(**arrays, name=f"simulated {profile} {duration_s:g} s seed {seed}")


def read_drive(path):
    """Read and validate a drive folder (:func:`navjax.io.read_drive`, docs/formats.md)."""
    from navjax.io import read_drive as read

    return read(path)


def write_drive(path, drive) -> None:
    """Write a drive made in memory (:func:`simulate`, :func:`navjax.io.from_arrays`) as a drive
    folder, atomically.  For the raw per-sensor tables use :func:`navjax.io.write_drive`."""
    from navjax.io import write_drive as write

    tables = getattr(drive, "tables", None)
    if tables is None:
        raise NavjaxError("this drive was read from a folder (or cropped), not made in memory: copy its folder, "
                          "or write raw tables with navjax.io.write_drive", field="drive")
    write(path, **tables)


# --------------------------------------------------------------------------------------------- run


@dataclass
class Run:
    """One filter run on a drive (:func:`run`)."""

    drive: object  # navjax.io.DriveFolder
    params: object  # navjax.params.Params
    config: str
    windows: list  # [(start, end)] GPS s
    gating: bool
    prepared: object  # navjax.runner.Prepared (start-up and epochs)
    result: object  # navjax.inputs.Result of the filter
    trajectory: object  # navjax.inputs.EpochOut, NumPy arrays, one row per epoch
    summary: dict  # the report's accuracy and consistency keys (navjax.summary.summarize)
    protocol: dict | None = None  # the KF-GINS outage evaluation (outage_protocol="kfgins")
    wall_s: float = 0.0  # prepare + filter, seconds

    @property
    def outages(self) -> list:
        """Per outage window: its errors against the truth (or the next fix) and predicted sigma."""
        return self.summary["outages"]

    def report(self) -> dict:
        """The report of ``navjax run`` (the keys scripts rely on; drive and timings aside)."""
        from navjax import params as prm

        rep = {"config": self.config, "gating": self.gating, **self.summary}
        if self.protocol is not None:
            rep["protocol"] = self.protocol
        return {**rep, "wall_s": self.wall_s, "params": prm.to_datasheet(self.params)}

    def plot(self, path=None):
        """Map, height, error with its 3-sigma band, NIS (navjax.plots.run_overview); saved
        atomically to ``path`` when given.  Returns the figure."""
        from navjax import plots

        out = self.trajectory
        fig = plots.run_overview(out, truth=self.drive.truth, gnss=plots.gnss_fixes(self.drive.drive),
                                 baro_height=plots.baro_height(self.prepared, out), outages=self.windows)
        if path is not None:
            plots.save(fig, path)
        return fig


def outage_windows(outages, drive) -> tuple[list, list]:
    """``(windows in GPS s, how each was written)`` from pairs or ``"START:END"`` / ``"+S:E"``."""
    from navjax.protocols import parse_outage

    t0 = float(drive.drive.t[0])
    windows, texts = [], []
    for o in outages or ():
        if isinstance(o, str):
            windows.append(parse_outage(o, t0))
            texts.append(o)
        else:
            try:
                a, b = (float(x) for x in o)
            except (TypeError, ValueError):
                raise NavjaxError(f"an outage is (start, end) or 'START:END', got {o!r}", field="outages") from None
            if not b > a:
                raise NavjaxError(f"outage end must follow its start, got {a}:{b}", field="outages")
            windows.append((a, b))
            texts.append(f"{a}:{b}")
    return windows, texts


def prepare(drive):
    """The start-up (alignment, the initial state) and the filter epochs of a drive
    (navjax.runner.Prepared); :func:`run` takes it back as ``prepared=`` to run the same drive
    again without repeating them.  ``drive``: a DriveFolder or a folder's path."""
    from navjax import runner

    with timing.stage("prepare"):
        return runner.prepare(_drive(drive))


def run(drive, params="paper", config: str = "full", *, outages=(), span: str | None = None, gating: bool = True,
        outage_protocol: str | None = None, settle: float = 180.0, prepared=None,
        likelihood_terms: bool = False) -> Run:
    """Run the fixed-parameter filter on a drive (``navjax run``).

    Args:
      drive: a navjax.io.DriveFolder or a drive folder's path.
      params: ``"paper"``, a TOML file or a navjax.params.Params.
      config: ``gnss_ins``, ``gnss_ins_odo``, ``gnss_ins_baro`` or ``full`` (navjax.inputs.CONFIGURATIONS).
      outages: GNSS outage windows (module docstring); each must end inside the filtered drive.
      span: only this span, seconds from the drive's start (``":1500"``, ``"1500:"``).
      gating: the chi-square innovation gate (probability navjax.runner.GATE_PROB); False: off.
      outage_protocol: ``"kfgins"``: also the KF-GINS evaluation (60-s outages every 180 s, three
        shifts, after ``settle`` seconds), in ``Run.protocol``.
      prepared: :func:`prepare` of this drive (and span), reused instead of preparing it again.
      likelihood_terms: the trajectory also holds the applied and gated innovations with their
        covariances (navjax.inputs.LIKELIHOOD_TERMS, ``z_used``, ``S_used``, ...); by default they
        are None (a run does not need them, and they cost time).
    """
    from navjax import runner
    from navjax.inputs import configuration
    from navjax.protocols import check_windows, evaluate_kfgins
    from navjax.summary import summarize

    configuration(config)
    if outage_protocol not in (None, "kfgins"):
        raise NavjaxError(f"unknown outage protocol {outage_protocol!r} (choose kfgins)", field="outage_protocol")
    with timing.stage("read"):
        folder = _drive(drive)
        if span is not None:
            from navjax.io.crop import apply_span

            folder = apply_span(folder, span, field="span")
        p = _params(params)
    windows, texts = outage_windows(outages, folder)
    gate = runner.GATE_PROB if gating else None
    t = time.perf_counter()
    with timing.stage("prepare"):
        prep = runner.prepare(folder) if prepared is None else prepared
        check_windows(windows, texts, prep, folder)
    with timing.stage("filter"):
        res = runner.run(prep, p, config, windows, gating=gate, likelihood_terms=likelihood_terms)
        res.loglik.block_until_ready()
    wall = time.perf_counter() - t
    with timing.stage("summary"):
        summary, out = summarize(res, prep, folder, windows)
    protocol = None
    if outage_protocol:
        with timing.stage("filter"):
            protocol = evaluate_kfgins(prep, p, config, folder, gating=gate, settle=settle, name=outage_protocol)
    return Run(folder, p, config, windows, bool(gating), prep, res, out, summary, protocol, wall)


# ------------------------------------------------------------------------------------- Monte Carlo


@dataclass
class MonteCarlo:
    """A Monte Carlo study of GNSS outages (:func:`montecarlo`)."""

    setup: object  # navjax.mcplan.Setup: window, profile, parameters, configurations, lengths
    study: object  # navjax.mc.Study: the per-run metrics
    starts: np.ndarray  # the placements' outage starts [s of profile]
    runs: int
    placement: str
    seed: int
    timing: dict = field(default_factory=dict)  # vehicle_s, study_s, ...

    def summary(self, length=None) -> dict:
        """Per configuration: end errors (mean, RMS, p50, p95), predicted sigma, ... for one outage
        length (default: the main one)."""
        from navjax import mc

        return mc.summarize(self.study, length=self.setup.main_length if length is None else length)

    def consistency(self, length=None) -> dict:
        """Predicted sigma over Monte Carlo RMS per configuration, with the 95 % interval of a
        consistent filter (navjax.mc.consistency)."""
        from navjax import mc

        L = self.setup.main_length if length is None else length
        return mc.consistency(self.summary(L), self.study, L)

    def table(self, length=None) -> str:
        """The seed's Table 4 as markdown, one row per configuration."""
        from navjax import mc

        L = self.setup.main_length if length is None else length
        s = self.summary(L)
        first = next(iter(s.values()))
        title = (f"{L}-s GNSS outage, {self.runs} runs, {self.placement} placement, mean distance "
                 f"{first['distance_m']:.0f} m; H horizontal, V height error at the outage end")
        return mc.markdown_table(s, title=title)

    def plot(self, path=None, length=None, title=None):
        """CDFs of the outage-end errors and the error growth (navjax.plots.mc_overview); saved
        atomically to ``path`` when given.  Returns the figure."""
        from navjax import plots

        L = self.setup.main_length if length is None else length
        fig = plots.mc_overview(self.study, self.setup.configs, length=L, title=title)
        if path is not None:
            plots.save(fig, path)
        return fig

    def report(self) -> dict:
        """The report of ``navjax montecarlo`` (without its command line and machine)."""
        from navjax import mc
        from navjax import params as prm

        s = self.setup
        windows = len(self.study.lengths)
        per_length = {str(L): {"configs": self.summary(L), "consistency": self.consistency(L)} for L in s.lengths}
        main = per_length[str(s.main_length)]
        study_s = self.timing.get("study_s") or float("nan")
        rep = {
            "runs": self.runs,
            "windows": windows,
            "runs_per_minute": windows / study_s * 60.0,
            "config_runs_per_minute": windows * len(s.configs) / study_s * 60.0,
            "timing": self.timing,
            "configs_used": list(s.configs),
            "outage_length_s": s.main_length,
            "configs": main["configs"],
            "consistency": main["consistency"],
        }
        if s.lengths_given:
            rep["lengths"] = per_length
        rep.update({
            "window": {"pre_s": s.win.pre, "length_max_s": s.win.length, "post_s": s.win.post,
                       "imu_rate_hz": s.win.imu_rate_hz},
            "profile": {"name": s.profile_name, "duration_s": s.duration},
            "placement": {"kind": self.placement, "count": int(len(self.starts)),
                          "min_yaw_rate_deg_s": s.min_yaw_rate if self.placement == "curve" else None,
                          "rule": "run i uses placement i mod count", "starts_s": [float(x) for x in self.starts]},
            "seed": self.seed,
            "faults": int(np.sum(self.study.metrics.faults)),
            "params": prm.to_datasheet(s.p_filter),
            "sensors": prm.to_datasheet(s.p_true),
            **mc.fault_report(self.study),
        })
        return rep


def montecarlo(params="paper", sensors=None, profile: str = "campus", *, runs: int = 100, outage_length=20,
               lengths=None, placement: str = "curve", pre=60, configs=None, seed: int = 0, chunk: int | None = None,
               duration=None, min_yaw_rate: float = 5.0, progress=None, setup=None) -> MonteCarlo:
    """A vmap Monte Carlo of GNSS outages (``navjax montecarlo``): ``runs`` seeds, each with its
    own placement, filtered by every configuration on the same simulated data.

    Args:
      params: the filter's fixed parameters; sensors: the simulator's true ones (None: ``params``);
        each ``"paper"``, a TOML file or a navjax.params.Params.
      profile, outage_length, lengths, pre, duration, min_yaw_rate: the plan (navjax.mcplan.Setup).
      placement: ``curve`` (outages start in curves, cycled over the runs) or ``random``.
      configs: configuration names (default: all four).
      seed: the runs' keys and the random placement come from ``jax.random.PRNGKey(seed)``.
      chunk: runs per compiled batch, sharded over the devices (bounds the memory; None:
        navjax.mc.chunk_size, 32 per device); progress: called with 0 once the plan and
        the placements stand (the study starts), then with each chunk's run count.
      setup: a plan already built (navjax.mcplan.Setup, e.g. to check the arguments before any
        work, as ``navjax montecarlo`` does); it replaces params, sensors, profile, configs,
        outage_length, lengths, pre, duration and min_yaw_rate.
    """
    from navjax import mc, mcplan
    from navjax import runner

    if chunk is not None and int(chunk) <= 0:
        raise NavjaxError(f"must be positive, got {chunk}", field="chunk")
    with timing.stage("read"):
        if setup is None:
            setup = mcplan.Setup(profile=profile, params=params, sensors=sensors,
                                 configs=mcplan.DEFAULT_CONFIGS if configs is None else configs,
                                 outage_length=outage_length, lengths=lengths, pre=pre, duration=duration,
                                 min_yaw_rate=min_yaw_rate)
    with timing.stage("prepare"):
        d = mcplan.draw(setup, runs, placement, seed)
    marks = []
    if progress:
        progress(0)

    def on_chunk(n):
        marks.append((time.perf_counter(), n))
        if progress:
            progress(n)

    t = time.perf_counter()
    with timing.stage("montecarlo"):
        study = mc.run_study(d.vehicle, setup.p_true, setup.p_filter, d.keys, d.outage_starts, d.lengths,
                             setup.configs, setup.win, gate=runner.gate_thresholds(runner.GATE_PROB),
                             chunk=None if chunk is None else int(chunk),
                             progress=on_chunk)
    study_s = time.perf_counter() - t
    total = len(d.lengths)
    tm = {"vehicle_s": d.vehicle_s, "study_s": study_s, "first_chunk_s": marks[0][0] - t if marks else None,
          "chunks": len(marks), "steady_runs_per_minute": None}
    if len(marks) > 1:
        tm["steady_runs_per_minute"] = (total - marks[0][1]) / (marks[-1][0] - marks[0][0]) * 60.0
    return MonteCarlo(setup, study, d.starts, int(runs), placement, int(seed), tm)
