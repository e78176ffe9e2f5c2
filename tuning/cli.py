"""``navjax fit DRIVE [DRIVE ...] --init paper|FILE --config NAME --out params.toml --report fit.json``."""

from __future__ import annotations

from pathlib import Path


from navjax import distributed, timing
from navjax.errors import NavjaxError
from tuning.fitting import DEFAULT_OPTIMIZER, OBJECTIVES, verdict_lines


def cmd_fit(*, drives, out: Path, init: str = "paper", config: str = "full", report: Path | None = None,
            span: str | None = None, states: str | None = None, steps: int = 200, optimizer: str = DEFAULT_OPTIMIZER,
            lr: float = 0.05, freeze: str | None = None, prior_sigma: float | None = None, no_gating: bool = False,
            objective: str | None = None, outage_protocol: str | None = None, settle: float = 180.0,
            validate: str | None = None, validate_drives=None, keep_unidentifiable: bool = False,
            checkpoint: Path | None = None, resume: bool = False, gm_tau: str = "fit") -> int:
    """``navjax fit``: fit the drive folders ``drives`` jointly from ``init`` (the options as
    keyword arguments: ``--prior-sigma`` is ``prior_sigma``; ``states`` and ``freeze`` are
    comma-separated); writes the parameter file ``out`` and the report (tuning.api.fit does the work)."""
    from navjax import params as prm
    from navjax.commands.common import option_names
    from navjax.inputs import configuration
    from navjax.io import read_drive
    from navjax.io.crop import apply_span
    from navjax.report import write_report
    from tuning import api, optimize

    configuration(config, field="--config")
    if resume and not checkpoint:
        raise NavjaxError("--resume needs --checkpoint FILE", field="--resume")
    from navjax.commands.common import check_outputs
    from navjax.io.atomic import clean_stale

    check_outputs(files={"out": out, "report": report, "checkpoint": checkpoint})
    state = None
    if resume:
        if not Path(checkpoint).is_file():
            raise NavjaxError("no checkpoint to resume from", path=checkpoint)
        state = optimize.load_checkpoint(checkpoint)  # data only; a one-line error if it is not one
    if checkpoint:
        clean_stale(checkpoint)  # the temporary file of a killed fit
    chosen = objective or "innovation"
    if outage_protocol:  # the older spelling of --objective outage
        if objective not in (None, "outage"):
            raise NavjaxError(f"--outage-protocol is --objective outage; it contradicts --objective {objective}",
                              field="--outage-protocol")
        chosen = "outage"
    with timing.stage("read"):
        read = [read_drive(d) for d in drives]
        folders = [apply_span(f, span) for f in read] if span else read
        # the held-out drives are checked before the fit starts, so bad input costs no fit
        held_out = [apply_span(f, validate, field="--validate") for f in read] if validate else []
        held_out += [read_drive(d) for d in (validate_drives or [])]
        p0 = prm.load(init)
        blocks = [n.strip() for n in (states or "").split(",") if n.strip()]
        prm.with_states(p0, blocks)  # an unknown block fails before the fit
    frozen = [k for k in (freeze or "").split(",") if k.strip()]
    main = distributed.is_main()  # several processes (--processes): only process 0 prints and writes
    bar = _progress_bar(steps) if main else None
    try:
        with timing.stage("fit"), option_names():
            result = api.fit(folders, p0, config, states=blocks, freeze=frozen, prior_sigma=prior_sigma,
                             optimizer=optimizer, steps=steps, learning_rate=lr,
                             gating=not no_gating, validate_drives=held_out, objective=chosen,
                             settle=settle, keep_unidentifiable=keep_unidentifiable,
                             progress=bar.update if bar else None, checkpoint=checkpoint if main else None,
                             resume=state,
                             gm_tau=gm_tau)
    finally:
        if bar:
            bar.close()
    fitted, rep = result.params, result.report()
    rep["processes"] = distributed.count()
    if not main:
        return 0
    header = (f"navjax fit ({config}) of {', '.join(str(d) for d in drives)}\n"
              f"converged: {rep['converged']} ({rep['stop_reason']}), iterations {rep['iterations']}\n"
              f"unidentifiable: {', '.join(rep['unidentifiable']) or 'none'}")
    if rep["frozen_unidentifiable"]:
        header += ("\nheld at the start value, or as near it as the data allow (unidentifiable): "
                   + ", ".join(rep["frozen_unidentifiable"]))
    with timing.stage("write"):
        prm.dump(fitted, out, header=header)
    if report:
        write_report(report, rep, timing.current())
    if rep["gm_tau"]["mode"] == "auto":
        g = rep["gm_tau"]
        print(f"gnss.pos_corr_tau_s held at {g['tau_s']:.2f} s: the e-folding time of the start's GNSS position "
              f"innovations (lag-1 autocorrelation {g['acf'][1]:.2f}, {g['fixes']} fixes)")
    print(f"fit {config}: loss {rep['initial_loss']:.4f} -> {rep['final_loss']:.4f} in "
          f"{rep['iterations']} steps ({rep['stop_reason']}), {rep['wall_s']:.1f} s; wrote {out}")
    if rep["stop_reason"] == "no_descent":
        print(f"  not converged: the line search found no lower loss while the Newton step still predicts "
              f"{rep['newton_decrement_nats']:.2g} nats (the loss is probably not smooth there, a chi-square "
              "gate decision flipping); the file holds the best parameters found")
    for line in verdict_lines(rep):
        print(line)
    return 0


class _Bar:
    """A tqdm bar that appears at the first step: a fit that stops on bad input before it (a
    checkpoint of another fit, say) prints its one-line error and nothing else."""

    def __init__(self, total):
        import tqdm  # noqa: F401  (fail here, not at the first step, when tqdm is missing)

        self.total, self.t = total, None

    def update(self, step, loss, gnorm):
        if self.t is None:
            from tqdm import tqdm

            self.t = tqdm(total=self.total, desc="fit", unit="step", leave=False)
        self.t.n = step
        self.t.set_postfix(loss=f"{loss:.5f}", grad=f"{gnorm:.2e}")
        self.t.refresh()

    def close(self):
        if self.t is not None:
            self.t.close()


def _progress_bar(total):
    try:
        return _Bar(total)
    except Exception:  # noqa: BLE001
        return None


def add_parser(sub):
    p = sub.add_parser("fit", help="fit the noise parameters (Q, R, priors) by maximum likelihood")
    p.add_argument("drives", nargs="+", type=Path, help="drive folders (fitted jointly)")
    p.add_argument("--init", default="paper", help="'paper' or a parameter TOML file to start from")
    p.add_argument("--config", default="full", help="gnss_ins, gnss_ins_odo, gnss_ins_baro or full")
    p.add_argument("--out", type=Path, required=True, help="fitted parameter file (TOML)")
    p.add_argument("--report", type=Path, help="JSON report")
    p.add_argument("--span", metavar="START:END",
                   help="fit only this time span of every drive, seconds from its start (e.g. :1500)")
    p.add_argument("--states", metavar="BLOCKS",
                   help="optional model blocks to add and fit, comma-separated: gnss_gm (time-correlated "
                        "GNSS position error: sigma, tau and its jumps), imu_scale (gyro and accelerometer "
                        "scale factors), gnss_vel_outliers (an outlier hypothesis for the GNSS velocity in "
                        "the likelihood: its sigma and probability; no states), gnss_vel_vertical (a vertical GNSS "
                        "velocity sigma of its own; no states), odo_dynamics (odometer and "
                        "constraint noise that grows with the dynamics: lever-arm, side-slip and "
                        "acceleration sigmas; no states), odo_lever (the lever arm from the IMU to the "
                        "rear axle, x, y, z in metres, fitted from 0; no states), gnss_lever (a correction to the "
                        "drive's GNSS antenna lever arm, x, y, z in metres, fitted from 0; no states)")
    p.add_argument("--gm-tau", default="fit", metavar="fit|auto|SECONDS",
                   help="with gnss_gm, the correlation time of the GNSS error: fit (the default) fits it; auto sets "
                        "it to the e-folding time of the start's GNSS position innovations with the block off "
                        "(tuning/whiteness.py) and holds it; a number of seconds sets it and holds it")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--optimizer", choices=["fisher", "adam", "lbfgs"], default=DEFAULT_OPTIMIZER,
                   help="fisher (the default: Fisher scoring, a few forward-mode iterations; 41 s against "
                        "Adam's 183 s on the 10-minute bench fit), adam (decaying step, clipping) or lbfgs")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate (log-parameter units)")
    p.add_argument("--freeze", help="comma-separated keys not to fit, e.g. gnss.pos_sigma_v_m")
    p.add_argument("--prior-sigma", type=float, default=None,
                   help="log-normal prior on each fitted value around --init, sigma of ln (MAP); default none (ML)")
    p.add_argument("--no-gating", action="store_true", help="no chi-square gating during the fit")
    p.add_argument("--objective", choices=list(OBJECTIVES),
                   help="innovation (default): the likelihood of the drives as given; outage: of their KF-GINS copies "
                        "only (the GNSS held out of 60-s windows every 180 s, three shifts, fitted jointly), so the "
                        "fit scores the prediction over outages; both: the drives and their copies, summed")
    p.add_argument("--outage-protocol", choices=["kfgins"], help="the same as --objective outage")
    p.add_argument("--settle", type=float, default=180.0,
                   help="seconds without outages at the start (the outage objective and the held-out outages)")
    p.add_argument("--validate", metavar="START:END",
                   help="hold out this span of every drive (seconds from its start, as --span, e.g. 1500:) and compare "
                        "the start and fitted values on it: likelihood per sensor, KF-GINS outages where it has truth")
    p.add_argument("--validate-drives", nargs="+", type=Path, metavar="DIR",
                   help="drive folders held out of the fit and compared the same way (whole)")
    p.add_argument("--keep-unidentifiable", action="store_true",
                   help="write unidentifiable keys at their fitted values (default: keep them at the start value "
                        "and refit the others)")
    p.add_argument("--checkpoint", type=Path, help="checkpoint file, written every few steps and on Ctrl-C")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    from navjax.commands.common import add_processes

    add_processes(p, "the drives shared out, each prepared and filtered by one process; process 0 writes")
    p.set_defaults(func=cmd_fit)
