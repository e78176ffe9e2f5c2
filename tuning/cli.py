"""``navjax fit DRIVE [DRIVE ...] --init paper|FILE --config NAME --out params.toml --report fit.json``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from navjax import timing
from navjax.errors import NavjaxError


OBJECTIVES = ("innovation", "outage", "both")
REFIT_STEPS = 10  # Fisher-scoring steps of the refit after unidentifiable keys are frozen
# an unidentifiable key is held at its start value unless the data reject the start: then at the
# value nearest the start within this many nats of the fit's log-likelihood (chi2_1(0.95) / 2,
# the edge of a one-sided 95 % interval)
HOLD_NATS = 1.92


def held_value(value, u, i: int, u_start, rows: float, nats: float = HOLD_NATS):
    """``(u_i, how)``: where an unidentifiable key ``i`` is held, its other keys at ``u``.  The
    start ``u_start[i]`` where the loss ``value`` (per row, ``rows`` rows) there is within
    ``nats`` of ``value(u)`` (``how = "start"``); else the point nearest the start on the line from
    ``u[i]`` to it at which the log-likelihood has fallen by ``nats`` (``how = "limit"``): a scan of
    eight steps from the start, then ten of bisection between the first point within ``nats`` and the
    one before (a gated likelihood jumps where a gate decision flips, so the loss along the line
    is not monotonic; the scan keeps a jump next to ``u`` from pinning the key there).  A key
    the likelihood leaves flat towards a bound (a de-noised IMU's white noise, a constraint that
    another key explains) is so written as close to its start as the data allow, not at the
    degenerate fitted value and not at a start the data reject."""
    u = np.asarray(u, dtype=np.float64)
    f0, tol = float(value(u)), nats / rows

    def at(t):
        v = u.copy()
        v[i] = u[i] + t * (u_start[i] - u[i])
        return v

    if float(value(at(1.0))) <= f0 + tol:
        return float(u_start[i]), "start"
    grid = np.linspace(1.0, 0.0, 9)
    k = next(k for k in range(1, grid.size) if grid[k] == 0.0 or float(value(at(grid[k]))) <= f0 + tol)
    lo, hi = float(grid[k]), float(grid[k - 1])
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        if float(value(at(mid))) <= f0 + tol:
            lo = mid
        else:
            hi = mid
    return float(at(lo)[i]), "limit"


# the optimizer of `navjax fit` and fit_drives when none is given: Fisher scoring converges in a
# few forward-mode passes where Adam takes ~100 gradient steps (benchmarks/README.md, fit_s_10min)
DEFAULT_OPTIMIZER = "fisher"


def fit_drives(folders, init, config, *, keys=None, freeze=(), prior_sigma=None, options=None, gating=None,
               resume=None, progress=None, K=None, outages=None, objective="innovation", settle=180.0,
               validate=None, freeze_unidentifiable=False, bounded=True):
    """Fit the parameters on drive folders; returns (fitted Params, report dict, history).

    This is the library entry point behind ``navjax fit`` (notebooks call it too).  ``outages``
    (one list of ``(start, end)`` windows per folder, or None) holds the GNSS out of those windows
    during the fit, so the likelihood of the first fixes after each window scores the filter's
    prediction over the outage (:func:`protocol_copies` builds them for the KF-GINS schedule).

    ``objective``: ``innovation`` (the likelihood of the drives as given), ``outage`` (only the
    KF-GINS copies of each drive, :func:`protocol_copies` with ``settle``: ``navjax fit
    --outage-protocol kfgins``) or ``both`` (the drives and their copies, summed).

    Every fitted value stays inside its physical range (:data:`navjax.params.BOUNDS`; the start
    is clipped into it, the report's ``start_clipped`` says where; ``bounded=False``: no bounds).
    The report's ``flags`` say, per fitted key, whether it ended on a bound or moved more than 30x.
    ``freeze_unidentifiable`` (``navjax fit`` without ``--keep-unidentifiable``): the keys the
    Fisher information flags as unidentifiable are set back to their start values and the others
    refitted from where they are (a short Fisher-scoring fit, the report's ``refit``), instead of
    being returned at degenerate values (``frozen_unidentifiable``).  ``validate``: drive folders
    held out of the fit, on which the start values (``init`` as given) and the fitted values are
    compared (:func:`tuning.validate.held_out`, the report's ``validation``; the KF-GINS outages
    there start after ``settle`` seconds too).
    """
    from navjax import params as prm
    from navjax import runner
    from tuning import fit as fitmod
    from tuning import parameters as tp
    from tuning import uncertainty
    from tuning import validate as val
    from tuning.loss import Problem, make_loss, restrict

    t0 = time.perf_counter()
    options = options or fitmod.Options(optimizer=DEFAULT_OPTIMIZER)
    if objective not in OBJECTIVES:
        raise NavjaxError(f"unknown objective {objective!r} (choose {', '.join(OBJECTIVES)})", field="--objective")
    if objective != "innovation":
        if outages is not None:
            raise NavjaxError("give outage windows or an outage objective, not both", field="--objective")
        copies, windows = protocol_copies(folders, settle=settle)
        if not any(windows):
            raise NavjaxError(f"the drive is too short for a 60-s outage after {settle:g} s of settling "
                              "(--objective outage/both, --outage-protocol)", field="--objective")
        if objective == "outage":
            folders, outages = copies, windows
        else:
            folders, outages = list(folders) + copies, [[] for _ in folders] + windows
    prepared = {}  # a folder given several times (protocol_copies) is prepared once
    with timing.stage("prepare"):
        for f in folders:
            if id(f) not in prepared:
                prepared[id(f)] = runner.prepare(f, K=K)
        preps = tuple(prepared[id(f)] for f in folders)
        validate = list(validate or [])
        val_preps = [runner.prepare(f, K=K) for f in validate]  # before the fit: a drive that cannot start fails now
    outages_t = tuple(outages) if outages is not None else ()
    spec = tp.make_spec(config, init, keys=keys or tp.DEFAULT, freeze=freeze, prior_sigma=prior_sigma,
                        bounded=bounded)
    lo, hi = tp.bounds(spec)
    box = (lo, hi) if bounded else None
    u_given = np.asarray(tp.to_unconstrained(init, spec))
    u0 = tp.project(u_given, spec)  # the start, clipped into the bounds
    start = tp.from_unconstrained(u0, init, spec)
    identity = fit_identity(folders, init, config, spec, freeze, options.optimizer, gating, prior_sigma, outages)
    if resume is not None:  # before the expensive part
        fitmod.check_resume(resume, options, u0, identity)
    prob = Problem(preps, init, spec, config, gating, outages_t)
    loss = make_loss(prob, u0)
    try:
        if options.optimizer == "fisher":
            out = fitmod.minimize_fisher(loss.value, loss.score_and_fisher, u0, options, progress=progress,
                                         resume=resume, identity=identity, bounds=box)
        else:
            out = fitmod.minimize(loss.value_and_grad, loss.value, u0, options, resume=resume, progress=progress,
                                  identity=identity, bounds=box)
    except FloatingPointError as e:
        raise NavjaxError(f"{e}{_initial_faults(preps, folders, init, config, gating, outages)}: "
                          "check the initial parameters and the drive") from None
    u_fit = np.asarray(out.u, dtype=np.float64)
    unc = uncertainty.from_information(loss.fisher(u_fit), signed=tp.is_signed(spec))
    n = len(spec.keys)
    names = [k.replace("__", ".") for k in spec.keys]

    def reasons_of(u_info, idx_map):
        got = {}
        for i, why in u_info.reasons.items():
            if why.startswith("correlated with "):
                idx = [int(j) for j in why[len("correlated with "):].split(", ")]
                why = "correlated with " + ", ".join(names[idx_map[j]] for j in idx)
            got[names[idx_map[i]]] = why
        return got

    std = np.asarray(unc.std, dtype=np.float64).copy()
    unident = [int(i) for i in unc.unidentifiable]
    reasons = reasons_of(unc, list(range(n)))
    hessian_pd = unc.hessian_pd
    u_final, frozen, refit, held = u_fit.copy(), [], None, {}
    # hold the unidentifiable keys (at their start, or as near it as the data allow: held_value)
    # and refit the others; a refit can leave another key unidentifiable (its partner now held):
    # hold that too and refit again, until none is left
    new = list(unident) if freeze_unidentifiable else []
    while new:
        frozen += new
        free = [i for i in range(n) if i not in frozen]
        for i in new:
            u_final[i], held[i] = held_value(loss.value, u_final, i, u0, loss.rows)
        std[frozen] = np.inf
        if not free:
            break
        spec2 = tp.subset(spec, free)
        loss2 = restrict(loss, u_final, free)  # the fit's own programs: nothing recompiles
        opt2 = fitmod.Options(optimizer="fisher", steps=min(REFIT_STEPS, options.steps), rtol=options.rtol,
                              decrement_tol=options.decrement_tol)
        try:
            out2 = fitmod.minimize_fisher(loss2.value, loss2.score_and_fisher, u_final[free], opt2,
                                          bounds=tp.bounds(spec2) if bounded else None)
        except FloatingPointError as e:
            raise NavjaxError(f"{e} (the refit with the unidentifiable keys frozen)") from None
        u_final[free] = out2.u
        unc2 = uncertainty.from_information(loss2.fisher(np.asarray(out2.u)), signed=tp.is_signed(spec2))
        std[free] = unc2.std
        new = [free[i] for i in unc2.unidentifiable]
        unident += [i for i in new if i not in unident]
        reasons.update(reasons_of(unc2, free))
        hessian_pd = unc2.hessian_pd
        rounds = (refit or {}).get("rounds", 0) + 1
        refit = {"optimizer": "fisher", "fitted": [names[i] for i in free], "rounds": rounds,
                 "iterations": out2.iterations + (refit or {}).get("iterations", 0),
                 "converged": out2.converged, "stop_reason": out2.reason,
                 "loss": (refit or {}).get("loss", []) + list(out2.history.loss)}
    fitted = tp.from_unconstrained(u_final, init, spec)
    ll, rows = loss.loglik(u_final)
    final_loss = out.final_loss if refit is None and not frozen else float(loss.value(u_final))
    ds, ds_start, ds_given = prm.to_datasheet(fitted), prm.to_datasheet(start), prm.to_datasheet(init)
    ds_first = prm.to_datasheet(tp.from_unconstrained(u_fit, init, spec))

    def dsv(table, i):
        sec, key = spec.keys[i].split("__", 1)
        return table[sec][key]

    std_d = {}
    for i, k in enumerate(spec.keys):
        sec, key = k.split("__", 1)
        std_d.setdefault(sec, {})[key] = float(std[i]) if np.isfinite(std[i]) else None
    flags = tp.bound_flags(u_final, u0, spec)
    for i, name in enumerate(names):
        flags[name].update(start=dsv(ds_start, i), value=dsv(ds, i), range=list(prm.BOUNDS[spec.keys[i]]))
    first_flags = tp.bound_flags(u_fit, u0, spec)
    report = {
        "config": config,
        "drives": [str(f.path) for f in folders],
        "optimizer": options.optimizer,
        "objective": objective,
        "params": ds,
        "fitted": names,
        "std_errors": std_d,
        "unidentifiable": [names[i] for i in unident],
        "unidentifiable_reasons": reasons,
        "frozen_unidentifiable": {names[i]: {"fitted": dsv(ds_first, i), "written": dsv(ds, i),
                                             "fitted_on_bound": first_flags[names[i]]["bound"],
                                             "reason": reasons.get(names[i]), "held": held[i]} for i in frozen},
        "refit": refit,
        "bounded": bool(bounded),
        "start_clipped": {names[i]: {"given": dsv(ds_given, i), "used": dsv(ds_start, i)}
                          for i in range(n) if u0[i] != u_given[i]},
        "flags": flags,
        "flagged": [k for k, f in flags.items() if f["on_bound"] or f["moved_over_30x"]],
        "initial_loss": out.initial_loss,
        "final_loss": final_loss,
        "log_likelihood": float(ll),
        "measurement_rows": int(rows),
        "iterations": out.iterations,
        "converged": out.converged,
        "stop_reason": out.reason,
        "newton_decrement_nats": out.newton_decrement,
        "rejected_steps": out.history.rejected,
        "hessian_positive_definite": hessian_pd,
        "prior_sigma_ln": prior_sigma,
        "outage_windows": [len(w) for w in outages] if outages is not None else None,
        "param_path": {k.replace("__", "."): [float(tp.values(u, spec)[i]) for u in out.history.u]
                       for i, k in enumerate(spec.keys)},
        "validation": None,
    }
    if validate:
        report["validation"] = val.held_out(validate, {"start": init, "fitted": fitted}, config,
                                            gating=gating, settle=settle, preps=val_preps)
    report["wall_s"] = time.perf_counter() - t0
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
        with timing.stage("prepare"):
            start = float(np.asarray(runner.prepare(f).epochs.t_end)[0])
        for windows in protocols.kfgins(start, float(f.drive.t[-1]), settle=settle):
            out_f.append(f)
            out_w.append(windows)
    return out_f, out_w


def cmd_fit(args) -> int:
    from navjax import params as prm
    from navjax.inputs import configuration
    from navjax.io import read_drive
    from navjax.io.crop import apply_span
    from navjax.report import write_report
    from tuning import fit as fitmod
    from tuning import parameters as tp

    configuration(args.config, field="--config")
    if args.resume and not args.checkpoint:
        raise NavjaxError("--resume needs --checkpoint FILE", field="--resume")
    from navjax.commands.common import check_outputs
    from navjax.io.atomic import clean_stale

    check_outputs(args, files=("out", "report", "checkpoint"))
    resume = None
    if args.resume:
        if not Path(args.checkpoint).is_file():
            raise NavjaxError("no checkpoint to resume from", path=args.checkpoint)
        resume = fitmod.load_checkpoint(args.checkpoint)  # data only; a one-line error if it is not one
    if args.checkpoint:
        clean_stale(args.checkpoint)  # the temporary file of a killed fit
    objective = args.objective or "innovation"
    if args.outage_protocol:  # the older spelling of --objective outage
        if args.objective not in (None, "outage"):
            raise NavjaxError(f"--outage-protocol is --objective outage; it contradicts --objective {args.objective}",
                              field="--outage-protocol")
        objective = "outage"
    with timing.stage("read"):
        drives = [read_drive(d) for d in args.drives]
        folders = [apply_span(f, args.span) for f in drives] if getattr(args, "span", None) else drives
        # the held-out drives are checked before the fit starts, so bad input costs no fit
        validate = [apply_span(f, args.validate, field="--validate") for f in drives] if args.validate else []
        validate += [read_drive(d) for d in (args.validate_drives or [])]
        init = prm.load(args.init)
        states = [n.strip() for n in (args.states or "").split(",") if n.strip()]
        init = prm.with_states(init, states)
    options = fitmod.Options(optimizer=args.optimizer, steps=args.steps, learning_rate=args.lr,
                             checkpoint=str(args.checkpoint) if args.checkpoint else None)
    freeze = [k for k in (args.freeze or "").split(",") if k.strip()]
    bar = _progress_bar(args.steps)
    try:
        with timing.stage("fit"):
            fitted, report, hist = fit_drives(folders, init, args.config, keys=tp.keys_for_states(states), freeze=freeze,
                                              prior_sigma=args.prior_sigma,
                                              options=options, gating=None if args.no_gating else 0.9999,
                                              resume=resume, progress=bar.update if bar else None,
                                              objective=objective, settle=args.settle, validate=validate or None,
                                              freeze_unidentifiable=not args.keep_unidentifiable)
    finally:
        if bar:
            bar.close()
    report["history"] = {"loss": hist.loss, "grad_norm": hist.grad_norm}
    header = (f"navjax fit ({args.config}) of {', '.join(str(d) for d in args.drives)}\n"
              f"converged: {report['converged']} ({report['stop_reason']}), iterations {report['iterations']}\n"
              f"unidentifiable: {', '.join(report['unidentifiable']) or 'none'}")
    if report["frozen_unidentifiable"]:
        header += ("\nheld at the start value, or as near it as the data allow (unidentifiable): "
                   + ", ".join(report["frozen_unidentifiable"]))
    with timing.stage("write"):
        prm.dump(fitted, args.out, header=header)
    if args.report:
        write_report(args.report, report, timing.current())
    print(f"fit {args.config}: loss {report['initial_loss']:.4f} -> {report['final_loss']:.4f} in "
          f"{report['iterations']} steps ({report['stop_reason']}), {report['wall_s']:.1f} s; wrote {args.out}")
    if report["stop_reason"] == "no_descent":
        print(f"  not converged: the line search found no lower loss while the Newton step still predicts "
              f"{report['newton_decrement_nats']:.2g} nats (the loss is probably not smooth there, a chi-square "
              "gate decision flipping); the file holds the best parameters found")
    for line in verdict_lines(report):
        print(line)
    return 0


_HOW_TO_FIT = "give it a prior (--prior-sigma 1.0), or bring a longer or livelier drive"


def verdict_lines(report: dict) -> list:
    """What ``navjax fit`` prints after its summary line: a clipped start, one line per flagged
    or frozen key (what happened, what to do), and the held-out comparison (its verdict last)."""
    lines = []
    for k, c in report.get("start_clipped", {}).items():
        lo, hi = report["flags"][k]["range"]
        lines.append(f"  {k}: the start {c['given']:g} is outside its physical range {lo:g}..{hi:g}; "
                     f"the fit started from {c['used']:g}")
    for k in report.get("flagged", []):
        f = report["flags"][k]
        lo, hi = f["range"]
        todo = f"freeze it (--freeze {k}), {_HOW_TO_FIT}"
        if f["on_bound"]:
            lines.append(f"  {k}: ended on its {f['bound']} bound {f['value']:g} (physical range {lo:g}..{hi:g}, "
                         f"start {f['start']:g}): the data push it out of range; {todo}")
        else:
            up = f["factor"] >= 1.0
            lines.append(f"  {k}: moved {f['factor'] if up else 1.0 / f['factor']:.0f}x {'up' if up else 'down'} "
                         f"from its start ({f['start']:g} -> {f['value']:g}); check it: {todo}")
    frozen = report.get("frozen_unidentifiable", {})
    refit = report.get("refit")
    for k, z in frozen.items():
        had = f"{z['fitted']:g}" + (f", on its {z['fitted_on_bound']} bound" if z["fitted_on_bound"] else "")
        where = ("its start value" if z.get("held", "start") == "start" else
                 f"the value nearest its start that the data allow (the start is {HOLD_NATS:g} nats or more less likely)")
        lines.append(f"  {k}: not identifiable ({z['reason']}); written at {where} {z['written']:g} "
                     f"(the fit had {had}). To fit it: {_HOW_TO_FIT}; --keep-unidentifiable writes the fitted value")
    if refit:
        lines.append(f"  the other {len(refit['fitted'])} keys refitted with those held: "
                     f"{refit['iterations']} Fisher step{'' if refit['iterations'] == 1 else 's'}"
                     + (f" in {refit['rounds']} rounds" if refit["rounds"] > 1 else "") + f" ({refit['stop_reason']})")
    rest = [k for k in report["unidentifiable"] if k not in frozen]
    if rest:
        lines.append("  not identifiable from these drives: " + ", ".join(rest))
    v = report.get("validation")
    if v:
        a, b = v["start"], v["fitted"]
        sens = ", ".join(f"{name} {a['by_sensor'][name]['per_row']:.3f} -> {b['by_sensor'][name]['per_row']:.3f}"
                         for name in a["by_sensor"]
                         if a["by_sensor"][name]["per_row"] is not None and b["by_sensor"][name]["per_row"] is not None)
        lines.append(f"  held out ({len(v['drives'])} drive(s)): log-likelihood per row, start -> fitted: "
                     f"{_f(a['per_row'])} -> {_f(b['per_row'])} nats ({a['rows']} -> {b['rows']} rows); {sens}")
        if a["outage_protocol"] and b["outage_protocol"]:
            oa, ob = a["outage_protocol"], b["outage_protocol"]
            lines.append(f"  held out, KF-GINS outages ({oa['outages']}): RMS of the max horizontal error "
                         f"{oa['rms_max_horizontal_error_m']:.2f} -> {ob['rms_max_horizontal_error_m']:.2f} m, "
                         f"mean {oa['mean_max_horizontal_error_percent_of_distance']:.2f} -> "
                         f"{ob['mean_max_horizontal_error_percent_of_distance']:.2f} % of distance, worst "
                         f"{oa['worst_max_horizontal_error_m']:.1f} -> {ob['worst_max_horizontal_error_m']:.1f} m")
        d = v["fitted_minus_start_nats_per_row"]
        if d is None:
            lines.append("held-out verdict: no held-out rows to compare")
        elif d < 0:
            lines.append(f"held-out verdict: WORSE - the fitted values' held-out log-likelihood is {-d:.4f} nats per "
                         "row below the start's")
        else:
            lines.append(f"held-out verdict: better - the fitted values' held-out log-likelihood is {d:.4f} nats per "
                         "row above the start's")
    return lines


def _f(x):
    return "-" if x is None else f"{x:.4f}"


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
                        "rear axle, x, y, z in metres, fitted from 0; no states)")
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
    p.set_defaults(func=cmd_fit)
