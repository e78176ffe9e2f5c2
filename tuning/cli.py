"""``navjax fit DRIVE [DRIVE ...] --init paper|FILE --config NAME --out params.toml --report fit.json``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError


def fit_drives(folders, init, config, *, keys=None, freeze=(), prior_sigma=None, options=None, gating=None,
               resume=None, progress=None, K=None, outages=None):
    """Fit the parameters on drive folders; returns (fitted Params, report dict, history).

    This is the library entry point behind ``navjax fit`` (notebooks call it too).  ``outages``
    (one list of ``(start, end)`` windows per folder, or None) holds the GNSS out of those windows
    during the fit, so the likelihood of the first fixes after each window scores the filter's
    prediction over the outage (:func:`protocol_copies` builds them for the KF-GINS schedule).
    """
    from navjax import params as prm
    from navjax import runner
    from tuning import fit as fitmod
    from tuning import parameters as tp
    from tuning import uncertainty
    from tuning.loss import Problem, make_loss

    t0 = time.perf_counter()
    options = options or fitmod.Options()
    prepared = {}  # a folder given several times (protocol_copies) is prepared once
    for f in folders:
        if id(f) not in prepared:
            prepared[id(f)] = runner.prepare(f, K=K)
    preps = tuple(prepared[id(f)] for f in folders)
    spec = tp.make_spec(config, init, keys=keys or tp.DEFAULT, freeze=freeze, prior_sigma=prior_sigma)
    identity = fit_identity(folders, init, config, spec, freeze, options.optimizer, gating, prior_sigma, outages)
    u0 = tp.to_unconstrained(init, spec)
    if resume is not None:  # before the expensive part
        fitmod.check_resume(resume, options, u0, identity)
    prob = Problem(preps, init, spec, config, gating, tuple(outages) if outages is not None else ())
    loss = make_loss(prob, u0)
    try:
        if options.optimizer == "fisher":
            out = fitmod.minimize_fisher(loss.value, loss.score_and_fisher, u0, options, progress=progress,
                                         resume=resume, identity=identity)
        else:
            out = fitmod.minimize(loss.value_and_grad, loss.value, u0, options, resume=resume, progress=progress,
                                  identity=identity)
    except FloatingPointError as e:
        raise NavjaxError(f"{e}{_initial_faults(preps, folders, init, config, gating, outages)}: "
                          "check the initial parameters and the drive") from None
    unc = uncertainty.from_information(loss.fisher(out.u))
    fitted = tp.from_unconstrained(out.u, init, spec)
    ll, rows = loss.loglik(out.u)
    ds = prm.to_datasheet(fitted)
    std = {}
    for i, k in enumerate(spec.keys):
        sec, key = k.split("__", 1)
        std.setdefault(sec, {})[key] = float(unc.std[i]) if np.isfinite(unc.std[i]) else None
    unident = []
    for i in unc.unidentifiable:
        sec, key = spec.keys[i].split("__", 1)
        unident.append(f"{sec}.{key}")
    reasons = {}
    for i, why in unc.reasons.items():
        sec, key = spec.keys[i].split("__", 1)
        if why.startswith("correlated with "):
            idx = [int(j) for j in why[len("correlated with "):].split(", ")]
            why = "correlated with " + ", ".join(spec.keys[j].replace("__", ".") for j in idx)
        reasons[f"{sec}.{key}"] = why
    report = {
        "config": config,
        "drives": [str(f.path) for f in folders],
        "optimizer": options.optimizer,
        "params": ds,
        "fitted": [k.replace("__", ".") for k in spec.keys],
        "std_errors": std,
        "unidentifiable": unident,
        "unidentifiable_reasons": reasons,
        "initial_loss": out.initial_loss,
        "final_loss": out.final_loss,
        "log_likelihood": float(ll),
        "measurement_rows": int(rows),
        "iterations": out.iterations,
        "converged": out.converged,
        "stop_reason": out.reason,
        "newton_decrement_nats": out.newton_decrement,
        "rejected_steps": out.history.rejected,
        "hessian_positive_definite": unc.hessian_pd,
        "prior_sigma_ln": prior_sigma,
        "outage_windows": [len(w) for w in outages] if outages is not None else None,
        "param_path": {k.replace("__", "."): [float(np.exp(u[i])) for u in out.history.u] for i, k in enumerate(spec.keys)},
        "wall_s": time.perf_counter() - t0,
    }
    return fitted, report, out.history


def fit_identity(folders, init, config, spec, freeze, optimizer, gating, prior_sigma, outages) -> dict:
    """What makes a fit this fit (stored in its checkpoint; a resume must match it)."""
    from navjax import params as prm

    drives = []
    for f in folders:
        d = f.drive
        drives.append({"path": str(Path(f.path).resolve()), "imu_samples": int(len(d.t)),
                       "t": [float(d.t[0]), float(d.t[-1])], "gnss_fixes": int(np.count_nonzero(d.gnss_mask))})
    return {
        "keys": [k.replace("__", ".") for k in spec.keys],
        "config": config,
        "freeze": sorted(str(k) for k in freeze),
        "optimizer": optimizer,
        "drives": drives,
        "init": prm.to_datasheet(init),
        "gating": gating,
        "prior_sigma": prior_sigma,
        "outages": [[[float(a), float(b)] for a, b in w] for w in outages] if outages is not None else None,
    }


def _initial_faults(preps, folders, init, config, gating, outages) -> str:
    """Where the filter faulted with the initial parameters (the usual reason for an infinite
    initial loss: a faulted update's log-likelihood is -inf), as text for the error message."""
    from navjax import runner

    for i, (prep, f) in enumerate(zip(preps, folders)):
        res = runner.run(prep, init, config, outages[i] if outages is not None else (), gating=gating)
        fault, t = np.asarray(res.epochs.fault), np.asarray(res.epochs.t)
        bad = np.flatnonzero(fault != 0)
        if bad.size:
            n = f"{bad.size} epoch{'s' if bad.size != 1 else ''}"
            return (f" ({n} of {f.path} with a numerical fault of the filter at the initial parameters, the first "
                    f"at t = {t[bad[0]]:.3f} s)")
    return ""


def protocol_copies(folders, settle: float = 180.0):
    """The KF-GINS schedule for a fit: each folder three times, once per shift of its 60-s outages
    every 180 s (the same schedule as ``navjax run --outage-protocol kfgins``).  Returns
    (folders, outages) for :func:`fit_drives`."""
    from navjax import protocols, runner

    out_f, out_w = [], []
    for f in folders:
        start = float(runner.prepare(f).epochs.t_end[0])
        for windows in protocols.kfgins(start, float(f.drive.t[-1]), settle=settle):
            out_f.append(f)
            out_w.append(windows)
    return out_f, out_w


def cmd_fit(args) -> int:
    from navjax import params as prm
    from navjax.cli import write_report
    from navjax.filter import CONFIGS
    from navjax.io import read_drive
    from tuning import fit as fitmod

    if args.config not in CONFIGS:
        raise NavjaxError(f"unknown configuration {args.config!r} (choose {', '.join(CONFIGS)})", field="--config")
    if args.resume and not args.checkpoint:
        raise NavjaxError("--resume needs --checkpoint FILE", field="--resume")
    from navjax.cli import check_outputs
    from navjax.io.atomic import clean_stale

    check_outputs(args, files=("out", "report", "checkpoint"))
    resume = None
    if args.resume:
        if not Path(args.checkpoint).is_file():
            raise NavjaxError("no checkpoint to resume from", path=args.checkpoint)
        resume = fitmod.load_checkpoint(args.checkpoint)  # data only; a one-line error if it is not one
    if args.checkpoint:
        clean_stale(args.checkpoint)  # the temporary file of a killed fit
    folders = [read_drive(d) for d in args.drives]
    if getattr(args, "span", None):
        from navjax.io.crop import apply_span

        folders = [apply_span(f, args.span) for f in folders]
    init = prm.load(args.init)
    if args.states:
        init = prm.with_states(init, [n.strip() for n in args.states.split(",") if n.strip()])
    options = fitmod.Options(optimizer=args.optimizer, steps=args.steps, learning_rate=args.lr,
                             checkpoint=str(args.checkpoint) if args.checkpoint else None)
    freeze = [k for k in (args.freeze or "").split(",") if k.strip()]
    outages = None
    if args.outage_protocol:
        folders, outages = protocol_copies(folders, settle=args.settle)
        if not any(outages):
            raise NavjaxError(f"the drive is too short for a 60-s outage after {args.settle:g} s of settling",
                              field="--outage-protocol")
    bar = _progress_bar(args.steps)
    try:
        fitted, report, hist = fit_drives(folders, init, args.config, freeze=freeze, prior_sigma=args.prior_sigma,
                                          options=options, gating=None if args.no_gating else 0.9999,
                                          resume=resume, progress=bar.update if bar else None, outages=outages)
    finally:
        if bar:
            bar.close()
    report["history"] = {"loss": hist.loss, "grad_norm": hist.grad_norm}
    header = (f"navjax fit ({args.config}) of {', '.join(str(d) for d in args.drives)}\n"
              f"converged: {report['converged']} ({report['stop_reason']}), iterations {report['iterations']}\n"
              f"unidentifiable: {', '.join(report['unidentifiable']) or 'none'}")
    prm.dump(fitted, args.out, header=header)
    if args.report:
        write_report(args.report, report)
    print(f"fit {args.config}: loss {report['initial_loss']:.4f} -> {report['final_loss']:.4f} in "
          f"{report['iterations']} steps ({report['stop_reason']}), {report['wall_s']:.1f} s; wrote {args.out}")
    if report["stop_reason"] == "no_descent":
        print(f"  not converged: the line search found no lower loss while the Newton step still predicts "
              f"{report['newton_decrement_nats']:.2g} nats (the loss is probably not smooth there, a chi-square "
              "gate decision flipping); the file holds the best parameters found")
    if report["unidentifiable"]:
        print("  not identifiable from these drives: " + ", ".join(report["unidentifiable"]))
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
                   help="optional filter states to add and fit, comma-separated: gnss_gm (time-correlated "
                        "GNSS position error: sigma and tau), imu_scale (gyro and accelerometer scale factors)")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--optimizer", choices=["adam", "lbfgs", "fisher"], default="adam",
                   help="adam (default: decaying step, clipping), lbfgs, or fisher (Fisher scoring: "
                        "a few forward-mode iterations, much faster on long drives)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate (log-parameter units)")
    p.add_argument("--freeze", help="comma-separated keys not to fit, e.g. gnss.pos_sigma_v_m")
    p.add_argument("--prior-sigma", type=float, default=None,
                   help="log-normal prior on each fitted value around --init, sigma of ln (MAP); default none (ML)")
    p.add_argument("--no-gating", action="store_true", help="no chi-square gating during the fit")
    p.add_argument("--outage-protocol", choices=["kfgins"],
                   help="hold the GNSS out of 60-s windows every 180 s (three shifts, fitted jointly), so the fit "
                        "also scores the prediction over outages")
    p.add_argument("--settle", type=float, default=180.0, help="seconds without outages at the start (protocol)")
    p.add_argument("--checkpoint", type=Path, help="checkpoint file, written every few steps and on Ctrl-C")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    p.set_defaults(func=cmd_fit)
