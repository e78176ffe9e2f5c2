"""``navjax run DRIVE --params FILE|paper --config NAME --outage START:END ... --out DIR``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from navjax import timing
from navjax.errors import NavjaxError

TRAJECTORY_HEADER = (
    "t lat_deg lon_deg h_m vN vE vD roll_deg pitch_deg yaw_deg "
    "sigma_N_m sigma_E_m sigma_D_m sigma_vN sigma_vE sigma_vD sigma_roll_deg sigma_pitch_deg sigma_yaw_deg"
)


def parse_outage(text: str, t0: float):
    """``START:END`` in GPS seconds, or ``+S:E`` in seconds from the drive's start."""
    rel = text.startswith("+")
    body = text[1:] if rel else text
    try:
        a, b = (float(x) for x in body.split(":"))
    except ValueError:
        raise NavjaxError(f"outage must be START:END or +S:E seconds, got {text!r}", field="--outage") from None
    if rel:
        a, b = a + t0, b + t0
    if not b > a:
        raise NavjaxError(f"outage end must follow its start, got {text!r}", field="--outage")
    return a, b


def summarize(res, prep, folder, windows):
    """The report's accuracy and consistency keys from a filter Result."""
    from navjax import inputs
    from navjax import metrics

    out = _numpy(res.epochs)
    used = out.used
    nis = {}
    for j, name in enumerate(inputs.SENSORS):
        m = used[:, j]
        nis[name] = {
            "mean": float(out.nis[m, j].mean()) if m.any() else None,
            "dof": int(out.nis_dof[m, j].max()) if m.any() else 0,
            "updates": int(m.sum()),
        }
    norm = out.nis[used] / np.maximum(out.nis_dof[used], 1)
    gated = {name: int(out.gated[:, j].sum()) for j, name in enumerate(inputs.SENSORS)}
    from navjax.report import fault_summary

    faults = fault_summary(out.fault, out.t)
    report = {
        "log_likelihood": float(res.loglik),
        **faults,
        "measurement_rows": int(res.n_rows),
        "nis_mean": float(norm.mean()) if norm.size else None,
        "nis_by_sensor": nis,
        "updates_gated": sum(gated.values()),
        "updates_gated_by_sensor": gated,
        "sensor_events": sensor_events(out),
        "epochs": int(len(out.t)),
        "epoch_samples": prep.K,
        "start": {
            "t": float(out.t[0] - prep.K * float(np.median(np.diff(folder.drive.t)))),
            "static_s": prep.info.static_s,
            "moving_start": prep.info.moving_start,
            "standstill_from": (prep.info.standstill or {}).get("source"),
            "standstill": prep.info.standstill,
            "rpy_deg": np.rad2deg(prep.info.rpy0).tolist(),
            "leveling_in_motion": prep.info.leveling,
        },
    }
    report["states"] = _optional_states(out)
    if folder.truth is not None:
        report["position_rms_m"] = metrics.position_rms(out.t, out.lla, folder.truth)
    else:
        report["position_rms_m"] = None
    g = folder.drive
    fixes = (g.t[g.gnss_mask] - g.gnss_dt[g.gnss_mask], g.gnss_lla[g.gnss_mask])
    report["outages"] = metrics.outage_metrics(out, windows, folder.truth, fixes)
    if faults["faults"]:
        report["log_likelihood_note"] = (
            f"{faults['faults']} epochs had a numerical fault (S not positive definite or a non-finite state or "
            "covariance); a faulted update is skipped and makes the log-likelihood -inf (null in this JSON), "
            "so the total is not a likelihood of these parameters")
    return report, out


MAX_EVENTS = 20  # listed per sensor in a report (all are counted)


def sensor_events(out) -> dict:
    """Per sensor, the runs of rejected updates that reached navjax.filter.GATE_MAX_STREAK (a fault
    of the sensor or a filter that had drifted away): how many, how many epochs inflated the
    sigma of what the sensor measures, and the first MAX_EVENTS runs as [first, last] rejected
    epoch times; under ``imu`` the flagged IMU samples by kind (:func:`imu_events`).  Detected
    and handled, so not failures (``faults`` counts those)."""
    from navjax import filter as flt
    from navjax import inputs

    rep = {}
    for j, name in enumerate(inputs.SENSORS):
        g = out.gated[:, j].astype(int)
        edges = np.diff(np.r_[0, g, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        long = [(a, b) for a, b in zip(starts, ends) if b - a + 1 >= flt.GATE_MAX_STREAK]
        rep[name] = {"long_rejection_runs": len(long),
                     "inflated_epochs": int(out.inflated[:, j].sum()),
                     "runs": [[float(out.t[a]), float(out.t[b])] for a, b in long[:MAX_EVENTS]]}
    rep["imu"] = imu_events(out)
    return rep


def imu_events(out) -> dict:
    """Per kind of IMU fault (navjax.inputs.IMU_EVENTS: saturated or spiking gyro or accelerometer
    samples, whose increments got their error's variance in Qd): how many samples, in how many
    epochs, and the first MAX_EVENTS runs of consecutive epochs with such samples as [first, last]
    epoch times."""
    from navjax import inputs

    flagged = getattr(out, "imu_flagged", None)
    n = len(out.t)
    flagged = np.zeros((n, len(inputs.IMU_EVENTS)), dtype=int) if flagged is None else np.asarray(flagged)
    rep = {}
    for j, kind in enumerate(inputs.IMU_EVENTS):
        g = (flagged[:, j] > 0).astype(int)
        edges = np.diff(np.r_[0, g, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        rep[kind] = {"samples": int(flagged[:, j].sum()), "epochs": int(g.sum()),
                     "runs": [[float(out.t[a]), float(out.t[b])] for a, b in list(zip(starts, ends))[:MAX_EVENTS]]}
    return rep


def _optional_states(out) -> dict:
    """The state count and, for the optional blocks (navjax.states.Layout), their estimates at the
    last epoch with sigma (scale factors in ppm) or, for the GNSS error, its RMS over the run."""
    from navjax import states as S

    lay = S.layout_of_size(out.sigma.shape[1])
    rep = {"count": lay.n, "names": list(lay.names[S.N:])}
    # sensor_est holds the estimates of the states from b_a on, in the state order
    est = lambda sl: out.sensor_est[:, sl.start - S.BA.start : sl.stop - S.BA.start]  # noqa: E731
    sig = out.sigma[-1]
    if lay.imu_scale:
        for name, sl in (("accel", lay.SA), ("gyro", lay.SG)):
            rep[f"{name}_scale_factor_ppm"] = {"estimate": (est(sl)[-1] * 1e6).tolist(), "sigma": (sig[sl] * 1e6).tolist()}
    if lay.gnss_gm:
        rep["gnss_error_estimate_rms_m"] = np.sqrt(np.mean(est(lay.GM) ** 2, axis=0)).tolist()
    return rep


def _numpy(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


RUN_FILES = ("trajectory.csv", "trajectory.npz")  # what --out DIR holds


def write_trajectory(out_dir: Path, out) -> None:
    """trajectory.csv (degrees, metres) and trajectory.npz (every filter output, with the fault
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
            np.savez_compressed(f, **out._asdict())


def check_windows(windows, texts, prep, folder) -> None:
    """Each outage window must end inside the filtered drive, or its error cannot be measured
    (it would be reported as ``"valid": false``): one-line errors before the run."""
    t0, t_last = float(folder.drive.t[0]), float(folder.drive.t[-1])
    t_first = float(np.asarray(prep.epochs.t_end)[0])
    for (a, b), text in zip(windows, texts):
        if b > t_last + 1e-9:
            raise NavjaxError(f"outage {text!r} ends at {b - t0:.1f} s from the drive start, after the drive's "
                              f"last sample at {t_last - t0:.1f} s: the error at its end cannot be measured",
                              field="--outage")
        if b <= t_first:
            raise NavjaxError(f"outage {text!r} ends at {b - t0:.1f} s from the drive start, before the filter "
                              f"starts at {t_first - t0:.1f} s (after the start-up standstill)", field="--outage")


def run_protocol(prep, p, args, folder, gating):
    """The KF-GINS schedule (navjax.protocols.evaluate_kfgins): one run per shift, pooled metrics."""
    from navjax import protocols

    return protocols.evaluate_kfgins(prep, p, args.config, folder, gating=gating, settle=args.settle,
                                     name=args.outage_protocol)


def read_inputs(args, out_files):
    """What ``navjax run`` and ``navjax smooth`` share before the filter: the configuration and
    the output paths checked (``--out`` may hold ``out_files``), the drive read (cropped to
    ``--span``), the parameters loaded and the ``--outage`` windows parsed.  Returns the folder,
    the parameters and the windows."""
    from navjax import params as prm
    from navjax.commands.common import check_outputs
    from navjax.inputs import configuration
    from navjax.io import read_drive
    from navjax.io.atomic import check_output_folder

    configuration(args.config, field="--config")
    check_outputs(args, files=("report", "plot"))
    if args.out:
        check_output_folder(args.out, "--out", out_files)
    with timing.stage("read"):
        folder = read_drive(args.drive)
        if getattr(args, "span", None):
            from navjax.io.crop import apply_span

            folder = apply_span(folder, args.span)
        p = prm.load(args.params)
    windows = [parse_outage(o, float(folder.drive.t[0])) for o in (args.outage or [])]
    return folder, p, windows


def prepare_checked(folder, windows, args):
    """The start-up and epochs (the "prepare" stage), with the ``--outage`` windows checked."""
    from navjax import runner

    with timing.stage("prepare"):
        prep = runner.prepare(folder)
        check_windows(windows, args.outage or [], prep, folder)
    return prep


def cmd_run(args) -> int:
    from navjax import params as prm
    from navjax import runner
    from navjax.report import write_report
    from navjax.commands.common import fault_exit

    watch = timing.current()
    for path in args.export or []:
        from navjax.io import export
        from navjax.io.atomic import check_writable

        export.export_format(path)
        check_writable(path, "--export")
    folder, p, windows = read_inputs(args, RUN_FILES)
    gating = None if args.no_gating else runner.GATE_PROB
    t = time.perf_counter()
    prep = prepare_checked(folder, windows, args)
    with timing.stage("filter"):
        res = runner.run(prep, p, args.config, windows, gating=gating)
        res.loglik.block_until_ready()
    wall = time.perf_counter() - t
    with timing.stage("summary"):
        report, out = summarize(res, prep, folder, windows)
    if args.outage_protocol:
        with timing.stage("filter"):
            report["protocol"] = run_protocol(prep, p, args, folder, gating)
    report = {"drive": str(args.drive), "config": args.config, "gating": not args.no_gating, **report,
              "wall_s": wall, "params": prm.to_datasheet(p)}
    if args.out:
        with timing.stage("write"):
            write_trajectory(args.out, out)
    if args.export:
        from navjax.io import export

        with timing.stage("write"):
            for path in args.export:
                export.write(path, out.t, out.lla, windows, f"navjax {args.config}: {args.drive}")
    if args.plot:
        with timing.stage("plot"):
            from navjax import plots

            fig = plots.run_overview(out, truth=folder.truth, gnss=plots.gnss_fixes(folder.drive),
                                     baro_height=plots.baro_height(prep, out), outages=windows)
            plots.save(fig, args.plot)
    if args.report:
        write_report(args.report, report, watch)
    rms = report["position_rms_m"]
    msg = f"{args.config}: {len(out.t)} epochs, log-likelihood {report['log_likelihood']:.1f}"
    if rms:
        msg += f", RMS horizontal {rms['horizontal']:.2f} m, vertical {rms['vertical']:.2f} m"
    print(msg)
    for o in report["outages"]:
        if o.get("valid"):
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: horizontal {o['horizontal_error_m']:.2f} m "
                  f"(sigma {o['predicted_horizontal_sigma_m']:.2f}), vertical {o['vertical_error_m']:.2f} m")
        else:
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: not measured ({o.get('why', 'no data')})")
    n_faults, first = report["faults"], report["first_fault_t"]
    if args.outage_protocol:
        n_faults += report["protocol"]["faults"]
        firsts = [x for x in (first, report["protocol"]["first_fault_t"]) if x is not None]
        first = min(firsts) if firsts else None
    where = "" if first is None else f"the first at t = {first:.3f} s ({first - float(folder.drive.t[0]):.1f} s from the drive start)"
    return fault_exit(n_faults, where, args.allow_faults)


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
