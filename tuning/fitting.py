"""Fitting drives: the top of the fit behind ``navjax fit`` and :func:`tuning.fit`.

:func:`fit_drives` prepares the drives (and their KF-GINS copies for an outage objective), builds
the loss (tuning.loss), runs the optimizer (tuning.optimize) inside the physical bounds, computes
the standard errors (tuning.uncertainty), holds the unidentifiable keys and refits the others,
and compares the start and the fit on held-out drives (tuning.validate); :func:`verdict_lines`
says what happened, key by key.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from navjax import distributed, timing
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
    from tuning import optimize
    from tuning import parameters as tp
    from tuning import uncertainty
    from tuning import validate as val
    from tuning.loss import Problem, make_loss, restrict

    t0 = time.perf_counter()
    options = options or optimize.Options(optimizer=DEFAULT_OPTIMIZER)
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
    # several processes (navjax.distributed): each prepares and filters its own drives only
    shared = distributed.count() > 1
    if distributed.count() > len(folders):
        raise NavjaxError(f"{distributed.count()} processes for {len(folders)} drives to fit: give at most one "
                          "process per drive", field="--processes")
    own = distributed.mine(len(folders))  # every drive in one process
    prepared = {}  # a folder given several times (protocol_copies) is prepared once
    with timing.stage("prepare"):
        for i in own:
            if id(folders[i]) not in prepared:
                prepared[id(folders[i])] = runner.prepare(folders[i], K=K)
        preps = tuple(prepared[id(folders[i])] for i in own)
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
    identity = fit_identity(folders, init, config, spec, freeze, optimize.optimizer_name(options.optimizer), gating,
                            prior_sigma, outages)
    if resume is not None:  # before the expensive part
        optimize.check_resume(resume, options, u0, identity)
    prob = Problem(preps, init, spec, config, gating, tuple(outages_t[i] for i in own) if outages_t else (),
                   n_drives=len(folders) if shared else None)
    loss = make_loss(prob, u0)
    try:
        if optimize.is_fisher(options.optimizer):
            out = optimize.minimize_fisher(loss.value, loss.score_and_fisher, u0, options, progress=progress,
                                         resume=resume, identity=identity, bounds=box)
        else:
            out = optimize.minimize(loss.value_and_grad, loss.value, u0, options, resume=resume, progress=progress,
                                  identity=identity, bounds=box)
    except FloatingPointError as e:
        mine = [folders[i] for i in own]
        held_out = [outages[i] for i in own] if outages is not None else None
        raise NavjaxError(f"{e}{_initial_faults(preps, mine, init, config, gating, held_out)}: "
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
        opt2 = optimize.Options(optimizer="fisher", steps=min(REFIT_STEPS, options.steps), rtol=options.rtol,
                              decrement_tol=options.decrement_tol)
        try:
            out2 = optimize.minimize_fisher(loss2.value, loss2.score_and_fisher, u_final[free], opt2,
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
        "optimizer": optimize.optimizer_name(options.optimizer),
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
        # each fitted key along the iterations, in the datasheet units its name says
        "param_path": {k.replace("__", "."): [prm.datasheet_value(k, tp.values(u, spec)[i]) for u in out.history.u]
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
