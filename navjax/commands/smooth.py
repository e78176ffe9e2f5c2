"""``navjax smooth DRIVE --params P --config C [--outage ...] [--outage-protocol kfgins] --out DIR``.

The forward filter with its tape, then the RTS smoother (navjax.smoother, docs/smoother.md): the
smoothed trajectory (the CSV/NPZ of ``navjax run``, its sigma the smoothed one), the report of
``navjax run`` for the filtered solution and the same outage metrics for the smoothed solution
beside it, and a plot of both errors with their sigma bands.

The reference of the outage metrics (``--reference``): ``truth`` (the drive's ``truth.nav``),
``smoothed`` (the smoothed solution of the whole drive without outages: a reference for drives
without a reference system, truth-free evaluation), or ``auto`` (truth if the drive has one,
else smoothed).  The report's ``reference`` says which was used and, for the smoothed one, its
sigma over the outage windows; with ``smoothed`` on a drive that has a truth the report also has
the same metrics against the truth (``against_truth``), to judge the truth-free evaluation.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from navjax import timing
from navjax.errors import NavjaxError
from navjax.summary import numpy_tree

SMOOTH_FILES = ("trajectory.csv", "trajectory.npz")


def reference_from(sm_full):
    """A truth-like reference (navjax.io.Truth) from a smoothed solution (NumPy)."""
    from navjax.io.drive import Truth

    return Truth(np.asarray(sm_full.t), np.asarray(sm_full.lla), np.asarray(sm_full.v_n), np.asarray(sm_full.rpy))


def _ref_sigma(sm_full, windows) -> dict:
    """The smoothed reference's horizontal and vertical sigma over the outage windows [m]."""
    t = np.asarray(sm_full.t)
    m = np.zeros(len(t), bool)
    for a, b in windows:
        m |= (t > a) & (t <= b + 1e-9)
    if not m.any():
        return {"horizontal_m": None, "vertical_m": None, "epochs": 0}
    sig = np.asarray(sm_full.sigma)[m]
    sh = np.hypot(sig[:, 0], sig[:, 1])
    return {"horizontal_m": {"mean": float(sh.mean()), "max": float(sh.max())},
            "vertical_m": {"mean": float(sig[:, 2].mean()), "max": float(sig[:, 2].max())}, "epochs": int(m.sum())}


def pool(rows) -> dict:
    """The KF-GINS pooled metrics of outage rows (navjax.protocols.evaluate_kfgins)."""
    rows = [o for o in rows if o.get("valid")]
    mh = np.array([o["max_horizontal_error_m"] for o in rows])
    dist = np.array([o["distance_m"] for o in rows])
    return {
        "outages": len(rows),
        "rms_max_horizontal_error_m": float(np.sqrt(np.mean(mh**2))) if rows else None,
        "mean_max_horizontal_error_percent_of_distance": float(np.mean(100 * mh / np.maximum(dist, 1e-9))) if rows else None,
        "worst_max_horizontal_error_m": float(np.max(mh)) if rows else None,
    }


def compare_outages(filt_rows, smooth_rows) -> list:
    """Per outage: the filtered and the smoothed errors side by side."""
    keys = ("horizontal_error_m", "vertical_error_m", "max_horizontal_error_m", "predicted_horizontal_sigma_m")
    rows = []
    for f, s in zip(filt_rows, smooth_rows):
        r = {"start_s": f["start_s"], "end_s": f["end_s"], "valid": bool(f.get("valid") and s.get("valid"))}
        if "shift_s" in f:
            r["shift_s"] = f["shift_s"]
        if r["valid"]:
            r["distance_m"] = f["distance_m"]
            r.update({f"filtered_{k}": f[k] for k in keys})
            r.update({f"smoothed_{k}": s[k] for k in keys})
        else:
            r["why"] = f.get("why") or s.get("why")
        rows.append(r)
    return rows


def evaluate_outages(prep, p, config, windows, ref, gating, shift=None):
    """Filter + smoother with ``windows``; outage rows of both against ``ref`` (truth-like), and
    the run's (Result, Smoothed, fault count)."""
    from navjax import metrics
    from navjax import smoother as smo

    res, sm = smo.run_and_smooth(prep, p, config, windows, gating)
    out = numpy_tree(res.epochs)
    sm = numpy_tree(sm)
    s_out = smo.as_epochs(sm, out)
    f_rows = metrics.outage_metrics(out, windows, ref, None) if ref is not None else []
    s_rows = metrics.outage_metrics(s_out, windows, ref, None) if ref is not None else []
    if shift is not None:
        for o in f_rows + s_rows:
            o["shift_s"] = shift
    return res, out, sm, f_rows, s_rows


def protocol(prep, p, config, folder, ref, gating, settle: float, truth=None) -> dict:
    """The KF-GINS schedule (navjax.protocols.kfgins: 60-s outages every 180 s, shifts 0, 60,
    120 s), filtered and smoothed, against ``ref``; with ``truth`` also against it."""
    from navjax import metrics, protocols
    from navjax import smoother as smo

    shifts = (0, 60, 120)
    schedules = protocols.kfgins(float(np.asarray(prep.epochs.t_end)[0]), float(folder.drive.t[-1]), shifts=shifts, settle=settle)
    f_all, s_all, ft_all, st_all, faults = [], [], [], [], 0
    for shift, windows in zip(shifts, schedules):
        res, out, sm, f_rows, s_rows = evaluate_outages(prep, p, config, windows, ref, gating, shift)
        faults += int(np.count_nonzero(out.fault))
        f_all += [o for o in f_rows if o.get("valid")]
        s_all += [o for o in s_rows if o.get("valid")]
        if truth is not None:
            s_out = smo.as_epochs(sm, out)
            for rows, o_ in ((ft_all, out), (st_all, s_out)):
                for o in metrics.outage_metrics(o_, windows, truth, None):
                    o["shift_s"] = shift
                    if o.get("valid"):
                        rows.append(o)
    rep = {"name": "kfgins", "settle_s": settle, "faults": faults,
           "filtered": pool(f_all), "smoothed": pool(s_all), "windows": compare_outages(f_all, s_all)}
    if truth is not None:
        rep["against_truth"] = {"filtered": pool(ft_all), "smoothed": pool(st_all),
                                "windows": compare_outages(ft_all, st_all)}
    return rep


def write_smoothed(out_dir: Path, s_out, out, sm) -> None:
    """trajectory.csv (the smoothed solution, smoothed sigma; the columns of ``navjax run``) and
    trajectory.npz (the smoothed EpochOut fields, the filtered solution as ``filtered_*`` and the
    smoothed correction ``smoothed_dx``), one folder replaced whole (navjax.io.atomic.atomic_dir)."""
    from navjax.commands.run import TRAJECTORY_HEADER
    from navjax.io.atomic import atomic_dir

    deg = np.rad2deg
    cols = np.column_stack(
        [s_out.t, deg(s_out.lla[:, 0]), deg(s_out.lla[:, 1]), s_out.lla[:, 2], s_out.v_n, deg(s_out.rpy),
         s_out.sigma[:, 0:6], deg(s_out.sigma[:, 6:9])])
    arrays = {k: v for k, v in s_out._asdict().items() if v is not None}
    for k in ("lla", "lla_prior", "v_n", "rpy", "sigma", "sigma_pos_prior", "P_pos_prior", "P_nav", "sensor_est"):
        arrays[f"filtered_{k}"] = getattr(out, k)
    arrays["smoothed_dx"] = np.asarray(sm.dx)
    with atomic_dir(out_dir) as tmp:
        np.savetxt(tmp / SMOOTH_FILES[0], cols, fmt="%.10f", header=TRAJECTORY_HEADER + " (smoothed)")
        with open(tmp / SMOOTH_FILES[1], "wb") as f:
            np.savez_compressed(f, **arrays)


def cmd_smooth(*, drive: Path, params: str = "paper", config: str = "full", span: str | None = None, outage=None,
               outage_protocol: str | None = None, settle: float = 180.0, reference: str = "auto",
               no_gating: bool = False, out: Path | None = None, report: Path | None = None,
               plot: Path | None = None, allow_faults: bool = False) -> int:
    """``navjax smooth``: the forward filter and the RTS smoother on the drive folder ``drive``
    (the options as keyword arguments, as :func:`navjax.commands.run.cmd_run`); the outage metrics
    of both against ``reference``; writes the smoothed trajectory, the report and the plot."""
    from navjax import metrics
    from navjax import params as prm
    from navjax import runner
    from navjax import smoother as smo
    from navjax.report import write_report
    from navjax.commands.common import fault_exit
    from navjax.commands.run import prepare_checked, read_inputs
    from navjax.summary import summarize

    watch = timing.current()
    folder, p, windows = read_inputs(drive=drive, params=params, config=config, span=span, outage=outage, out=out,
                                     out_files=SMOOTH_FILES, report=report, plot=plot)
    if reference == "truth" and folder.truth is None:
        raise NavjaxError("--reference truth: the drive has no truth.nav", path=Path(drive) / "truth.nav",
                          field="--reference")
    gating = None if no_gating else runner.GATE_PROB
    t = time.perf_counter()
    prep = prepare_checked(folder, windows, outage)
    with timing.stage("filter_smooth"):
        res, sm = smo.run_and_smooth(prep, p, config, windows, gating)
    wall = time.perf_counter() - t
    use_truth = folder.truth is not None and reference in ("auto", "truth")
    need_ref = bool(windows) or bool(outage_protocol)
    sm_full = None
    with timing.stage("summary"):
        rep, traj = summarize(res, prep, folder, windows)
        sm_np = numpy_tree(sm)
        s_out = smo.as_epochs(sm_np, traj)
    if use_truth:
        ref, ref_info = folder.truth, {"source": "truth.nav"}
    elif need_ref:
        with timing.stage("filter_smooth"):
            if windows:
                _, sm_full = smo.run_and_smooth(prep, p, config, (), gating)
                sm_full = numpy_tree(sm_full)
            else:
                sm_full = sm_np
        ref = reference_from(sm_full)
        ref_info = {"source": "smoothed_full_drive", "config": config,
                    "note": "the smoothed solution of the whole drive without outages (navjax smooth); "
                            "its sigma over the outage windows is sigma_in_windows"}
    else:
        ref, ref_info = None, {"source": None}
    with timing.stage("summary"):
        smoothed = {"log_likelihood_of_filter": rep["log_likelihood"]}
        if folder.truth is not None:
            smoothed["position_rms_m"] = metrics.position_rms(traj.t, sm_np.lla, folder.truth)
        f_rows = metrics.outage_metrics(traj, windows, ref, None) if ref is not None else []
        s_rows = metrics.outage_metrics(s_out, windows, ref, None) if ref is not None else []
        if ref is not None:
            rep["outages"] = f_rows
        smoothed["outages"] = s_rows
        rep["outages_compared"] = compare_outages(f_rows, s_rows)
        if sm_full is not None and windows:
            ref_info["sigma_in_windows"] = _ref_sigma(sm_full, windows)
            if folder.truth is not None and windows:
                rep["against_truth"] = compare_outages(metrics.outage_metrics(traj, windows, folder.truth, None),
                                                          metrics.outage_metrics(s_out, windows, folder.truth, None))
        rep["smoothed"] = smoothed
    if outage_protocol:
        with timing.stage("filter_smooth"):
            if ref is None or (sm_full is None and not use_truth):
                _, sm_full = smo.run_and_smooth(prep, p, config, (), gating)
                sm_full = numpy_tree(sm_full)
                ref = reference_from(sm_full)
            truth = folder.truth if (not use_truth and folder.truth is not None) else None
            rep["protocol"] = protocol(prep, p, config, folder, ref, gating, settle, truth)
        if sm_full is not None:
            schedules = _kfgins_windows(prep, folder, settle)
            ref_info["sigma_in_protocol_windows"] = _ref_sigma(sm_full, schedules)
    rep = {"drive": str(drive), "config": config, "gating": not no_gating, "reference": ref_info,
           **rep, "wall_s": wall, "params": prm.to_datasheet(p)}
    if out:
        with timing.stage("write"):
            write_smoothed(out, s_out, traj, sm_np)
    if plot:
        with timing.stage("plot"):
            from navjax import plots
            from navjax.plots.smooth import smoothed_errors

            fig = smoothed_errors(traj, s_out, ref, outages=windows, reference_label=ref_info["source"])
            plots.save(fig, plot)
    if report:
        write_report(report, rep, watch)
    _print(config, rep, traj)
    n_faults, first = rep["faults"], rep["first_fault_t"]
    if outage_protocol:
        n_faults += rep["protocol"]["faults"]
    where = "" if first is None else f"the first at t = {first:.3f} s ({first - float(folder.drive.t[0]):.1f} s from the drive start)"
    return fault_exit(n_faults, where, allow_faults)


def _kfgins_windows(prep, folder, settle):
    from navjax import protocols

    return [w for s in protocols.kfgins(float(np.asarray(prep.epochs.t_end)[0]), float(folder.drive.t[-1]), settle=settle) for w in s]


def _print(config, report, out):
    rms = report["position_rms_m"]
    msg = f"{config}: {len(out.t)} epochs smoothed, reference {report['reference']['source']}"
    if rms:
        s = report["smoothed"]["position_rms_m"]
        msg += (f", RMS horizontal {rms['horizontal']:.2f} m filtered, {s['horizontal']:.2f} m smoothed"
                f" (vertical {rms['vertical']:.2f}, {s['vertical']:.2f} m)")
    print(msg)
    for o in report["outages_compared"]:
        if o["valid"]:
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: max horizontal {o['filtered_max_horizontal_error_m']:.2f} m "
                  f"filtered, {o['smoothed_max_horizontal_error_m']:.2f} m smoothed")
        else:
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: not measured ({o.get('why', 'no data')})")
    if "protocol" in report:
        pr = report["protocol"]
        f, s = pr["filtered"], pr["smoothed"]
        if f["outages"]:
            print(f"  kfgins ({f['outages']} outages): RMS of the max horizontal error {f['rms_max_horizontal_error_m']:.2f} m "
                  f"filtered, {s['rms_max_horizontal_error_m']:.2f} m smoothed; worst {f['worst_max_horizontal_error_m']:.2f}, "
                  f"{s['worst_max_horizontal_error_m']:.2f} m")


def add_parser(sub):
    p = sub.add_parser("smooth", help="forward filter + RTS smoother on a drive folder (post-processing)")
    p.add_argument("drive", type=Path, help="drive folder")
    p.add_argument("--params", default="paper", help="'paper' or a parameter TOML file")
    p.add_argument("--config", default="full", help="gnss_ins, gnss_ins_odo, gnss_ins_baro or full")
    p.add_argument("--span", metavar="START:END",
                   help="use only this time span, seconds from the drive start (either end may be empty: :1500, 1500:)")
    p.add_argument("--outage", action="append", metavar="START:END",
                   help="GNSS outage window, GPS seconds, or +S:E from the drive start (repeatable)")
    p.add_argument("--outage-protocol", choices=["kfgins"],
                   help="kfgins: 60-s outages every 180 s, repeated with shifts 0, 60, 120 s, filtered and smoothed")
    p.add_argument("--settle", type=float, default=180.0, help="seconds without outages at the start (protocol)")
    p.add_argument("--reference", choices=["auto", "truth", "smoothed"], default="auto",
                   help="outage metrics against truth.nav, or the smoothed full drive (truth-free); auto: truth if present")
    p.add_argument("--no-gating", action="store_true", help="turn the chi-square innovation gate off")
    p.add_argument("--out", type=Path, help="folder for trajectory.csv and trajectory.npz (smoothed; replaced whole)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: filtered and smoothed errors with their sigma bands")
    from navjax.commands.common import add_allow_faults

    add_allow_faults(p)
    p.set_defaults(func=cmd_smooth)
