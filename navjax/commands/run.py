"""``navjax run DRIVE --params FILE|paper --config NAME --outage START:END ... --out DIR``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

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
    from navjax import filter as flt
    from navjax import metrics

    out = _numpy(res.epochs)
    used = out.used
    nis = {}
    for j, name in enumerate(flt.SENSORS):
        m = used[:, j]
        nis[name] = {
            "mean": float(out.nis[m, j].mean()) if m.any() else None,
            "dof": int(out.nis_dof[m, j].max()) if m.any() else 0,
            "updates": int(m.sum()),
        }
    norm = out.nis[used] / np.maximum(out.nis_dof[used], 1)
    gated = {name: int(out.gated[:, j].sum()) for j, name in enumerate(flt.SENSORS)}
    report = {
        "log_likelihood": float(res.loglik),
        "measurement_rows": int(res.n_rows),
        "nis_mean": float(norm.mean()) if norm.size else None,
        "nis_by_sensor": nis,
        "updates_gated": sum(gated.values()),
        "updates_gated_by_sensor": gated,
        "faults": int(np.count_nonzero(out.fault)),
        "epochs": int(len(out.t)),
        "epoch_samples": prep.K,
        "start": {
            "t": float(out.t[0] - prep.K * float(np.median(np.diff(folder.drive.t)))),
            "static_s": prep.info.static_s,
            "moving_start": prep.info.moving_start,
            "rpy_deg": np.rad2deg(prep.info.rpy0).tolist(),
        },
    }
    if folder.truth is not None:
        report["position_rms_m"] = metrics.position_rms(out.t, out.lla, folder.truth)
    else:
        report["position_rms_m"] = None
    g = folder.drive
    fixes = (g.t[g.gnss_mask] - g.gnss_dt[g.gnss_mask], g.gnss_lla[g.gnss_mask])
    report["outages"] = metrics.outage_metrics(out, windows, folder.truth, fixes)
    return report, out


def _numpy(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


def write_trajectory(out_dir: Path, out) -> None:
    """trajectory.csv (degrees, metres) and trajectory.npz (every filter output), atomically."""
    from navjax.io.atomic import atomic_path

    deg = np.rad2deg
    cols = np.column_stack(
        [out.t, deg(out.lla[:, 0]), deg(out.lla[:, 1]), out.lla[:, 2], out.v_n, deg(out.rpy),
         out.sigma[:, 0:6], deg(out.sigma[:, 6:9])]
    )
    with atomic_path(out_dir / "trajectory.csv") as tmp:
        np.savetxt(tmp, cols, fmt="%.10f", header=TRAJECTORY_HEADER)
    with atomic_path(out_dir / "trajectory.npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **out._asdict())


def run_protocol(prep, p, args, folder, gating):
    """The KF-GINS schedule (navjax.protocols.evaluate_kfgins): one run per shift, pooled metrics."""
    from navjax import protocols

    return protocols.evaluate_kfgins(prep, p, args.config, folder, gating=gating, settle=args.settle,
                                     name=args.outage_protocol)


def cmd_run(args) -> int:
    from navjax import params as prm
    from navjax import runner
    from navjax.cli import write_report
    from navjax.filter import CONFIGS
    from navjax.io import read_drive

    if args.config not in CONFIGS:
        raise NavjaxError(f"unknown configuration {args.config!r} (choose {', '.join(CONFIGS)})", field="--config")
    folder = read_drive(args.drive)
    if getattr(args, "span", None):
        from navjax.io.crop import apply_span

        folder = apply_span(folder, args.span)
    p = prm.load(args.params)
    windows = [parse_outage(o, float(folder.drive.t[0])) for o in (args.outage or [])]
    gating = None if args.no_gating else runner.GATE_PROB
    t = time.perf_counter()
    prep = runner.prepare(folder)
    res = runner.run(prep, p, args.config, windows, gating=gating)
    res.loglik.block_until_ready()
    wall = time.perf_counter() - t
    report, out = summarize(res, prep, folder, windows)
    if args.outage_protocol:
        report["protocol"] = run_protocol(prep, p, args, folder, gating)
    if not np.all(np.isfinite(out.lla)):
        raise NavjaxError("the filter diverged (non-finite state); see the fault flags in trajectory.npz", path=args.drive)
    report = {"drive": str(args.drive), "config": args.config, "gating": not args.no_gating, **report,
              "wall_s": wall, "params": prm.to_datasheet(p)}
    if args.out:
        write_trajectory(args.out, out)
    if args.plot:
        from navjax import plots

        fig = plots.run_overview(out, truth=folder.truth, gnss=plots.gnss_fixes(folder.drive),
                                 baro_height=plots.baro_height(prep, out), outages=windows)
        plots.save(fig, args.plot)
    if args.report:
        write_report(args.report, report)
    rms = report["position_rms_m"]
    msg = f"{args.config}: {len(out.t)} epochs, log-likelihood {report['log_likelihood']:.1f}"
    if rms:
        msg += f", RMS horizontal {rms['horizontal']:.2f} m, vertical {rms['vertical']:.2f} m"
    print(msg)
    for o in report["outages"]:
        if o.get("valid"):
            print(f"  outage {o['start_s']:.0f}-{o['end_s']:.0f} s: horizontal {o['horizontal_error_m']:.2f} m "
                  f"(sigma {o['predicted_horizontal_sigma_m']:.2f}), vertical {o['vertical_error_m']:.2f} m")
    return 0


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
    p.add_argument("--out", type=Path, help="folder for trajectory.csv and trajectory.npz")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--plot", type=Path, help="PNG: map, height profile, error with 3-sigma, NIS")
    p.set_defaults(func=cmd_run)
