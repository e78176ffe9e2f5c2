"""``navjax run DRIVE --params FILE|paper --config NAME --outage START:END ... --out DIR``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navjax import timing

TRAJECTORY_HEADER = (
    "t lat_deg lon_deg h_m vN vE vD roll_deg pitch_deg yaw_deg "
    "sigma_N_m sigma_E_m sigma_D_m sigma_vN sigma_vE sigma_vD sigma_roll_deg sigma_pitch_deg sigma_yaw_deg"
)


RUN_FILES = ("trajectory.csv", "trajectory.npz")  # what --out DIR holds


def write_trajectory(out_dir: Path, out) -> None:
    """trajectory.csv (degrees, metres) and trajectory.npz (every filter output of a run, with the fault
    flags), written as a set: into a temporary folder beside ``out_dir`` that then replaces it
    whole (navjax.io.atomic.atomic_dir), so the two files always come from the same run."""
    from navjax.io.atomic import atomic_dir

    deg = np.rad2deg
    cols = np.column_stack(
        [out.t, deg(out.lla[:, 0]), deg(out.lla[:, 1]), out.lla[:, 2], out.v_n, deg(out.rpy),
         out.sigma[:, 0:6], deg(out.sigma[:, 6:9])]
    )
    with atomic_dir(out_dir) as tmp:
        np.savetxt(tmp / RUN_FILES[0], cols, fmt="%.10f", header=TRAJECTORY_HEADER)
        with open(tmp / RUN_FILES[1], "wb") as f:
            np.savez_compressed(f, **{k: v for k, v in out._asdict().items() if v is not None})


def read_inputs(*, drive, params, config, span, outage, out, out_files, report, plot):
    """What ``navjax run`` and ``navjax smooth`` share before the filter: the configuration and
    the output paths checked (``out`` may hold ``out_files``), the drive read (cropped to
    ``span``), the parameters loaded and the ``outage`` windows parsed.  Returns the folder,
    the parameters and the windows."""
    from navjax import params as prm
    from navjax.commands.common import check_outputs
    from navjax.inputs import configuration
    from navjax.io import read_drive
    from navjax.io.atomic import check_output_folder

    configuration(config, field="--config")
    check_outputs(files={"report": report, "plot": plot})
    if out:
        check_output_folder(out, "--out", out_files)
    with timing.stage("read"):
        folder = read_drive(drive)
        if span:
            from navjax.io.crop import apply_span

            folder = apply_span(folder, span)
        p = prm.load(params)
    from navjax.protocols import parse_outage

    windows = [parse_outage(o, float(folder.drive.t[0])) for o in (outage or [])]
    return folder, p, windows


def prepare_checked(folder, windows, outage):
    """The start-up and epochs (the "prepare" stage), with the windows parsed from the
    ``--outage`` texts ``outage`` checked."""
    from navjax import runner
    from navjax.protocols import check_windows

    with timing.stage("prepare"):
        prep = runner.prepare(folder)
        check_windows(windows, outage or [], prep, folder)
    return prep


def cmd_run(*, drive: Path, params: str = "paper", config: str = "full", span: str | None = None, outage=None,
            outage_protocol: str | None = None, settle: float = 180.0, no_gating: bool = False,
            out: Path | None = None, report: Path | None = None, export=None, plot: Path | None = None,
            allow_faults: bool = False) -> int:
    """``navjax run``: the fixed-parameter filter on the drive folder ``drive`` (the options as
    keyword arguments: ``--outage-protocol`` is ``outage_protocol``; ``outage`` and ``export`` are
    lists); writes the trajectory, the report, the exports and the plot."""
    from navjax import api
    from navjax.commands.common import fault_exit, option_names
    from navjax.io.drive import fixes_only
    from navjax.report import write_report

    watch = timing.current()
    for path in export or []:
        from navjax.io import export as exporter
        from navjax.io.atomic import check_writable

        exporter.export_format(path)
        check_writable(path, "--export")
    folder, p, windows = read_inputs(drive=drive, params=params, config=config, span=span, outage=outage, out=out,
                                     out_files=RUN_FILES, report=report, plot=plot)
    with option_names():
        prep = prepare_checked(folder, windows, outage)
        folder = fixes_only(folder)  # the per-sample sensor arrays are in the epochs now
        r = api.run(folder, p, config, outages=outage or [], gating=not no_gating,
                    outage_protocol=outage_protocol, settle=settle, prepared=prep)
    rep = {"drive": str(drive), "drive_cached_files": folder.counts.get("cached_files", []), **r.report()}
    traj = r.trajectory
    if out:
        with timing.stage("write"):
            write_trajectory(out, traj)
    if export:
        from navjax.io import export as exporter

        with timing.stage("write"):
            for path in export:
                exporter.write(path, traj.t, traj.lla, windows, f"navjax {config}: {drive}")
    if plot:
        with timing.stage("plot"):
            r.plot(plot)
    if report:
        write_report(report, rep, watch)
    rms = rep["position_rms_m"]
    msg = f"{config}: {len(traj.t)} epochs, log-likelihood {rep['log_likelihood']:.1f}"
    if rms:
        msg += f", RMS horizontal {rms['horizontal']:.2f} m, vertical {rms['vertical']:.2f} m"
    print(msg)
    for o in rep["outages"]:
        if o.get("valid"):
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: horizontal {o['horizontal_error_m']:.2f} m "
                  f"(sigma {o['predicted_horizontal_sigma_m']:.2f}), vertical {o['vertical_error_m']:.2f} m")
        else:
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: not measured ({o.get('why', 'no data')})")
    n_faults, first = rep["faults"], rep["first_fault_t"]
    if outage_protocol:
        n_faults += rep["protocol"]["faults"]
        firsts = [x for x in (first, rep["protocol"]["first_fault_t"]) if x is not None]
        first = min(firsts) if firsts else None
    where = "" if first is None else f"the first at t = {first:.3f} s ({first - float(folder.drive.t[0]):.1f} s from the drive start)"
    return fault_exit(n_faults, where, allow_faults)


def add_parser(sub):
    p = sub.add_parser("run", help="run the fixed-parameter filter on a drive folder")
    p.add_argument("drive", type=Path, help="drive folder")
    p.add_argument("--params", default="paper", help="'paper' or a parameter TOML file")
    p.add_argument("--config", default="full", help="gnss_ins, gnss_ins_odo, gnss_ins_baro or full")
    p.add_argument("--span", metavar="START:END",
                   help="use only this time span, seconds from the drive start (either end may be empty: :1500, 1500:)")
    p.add_argument("--outage", action="append", metavar="START:END",
                   help="GNSS outage window, GPS seconds, or +S:E from the drive start (repeatable)")
    p.add_argument("--outage-protocol", choices=["kfgins"],
                   help="kfgins: 60-s outages every 180 s, repeated with shifts 0, 60, 120 s (three runs)")
    p.add_argument("--settle", type=float, default=180.0, help="seconds without outages at the start (protocol)")
    p.add_argument("--no-gating", action="store_true", help="turn the chi-square innovation gate off")
    p.add_argument("--out", type=Path, help="folder for trajectory.csv and trajectory.npz (replaced whole)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--export", type=Path, action="append", metavar="FILE",
                   help="the trajectory for a map viewer, cut at the --outage windows (marked): .geojson, .kml "
                        "or .gpx by the suffix; repeatable")
    p.add_argument("--plot", type=Path, help="PNG: map, height profile, error with 3-sigma, NIS")
    from navjax.commands.common import add_allow_faults

    add_allow_faults(p)
    p.set_defaults(func=cmd_run)
