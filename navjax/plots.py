"""Figures of a filter run, a fit and a Monte Carlo study (matplotlib, Agg; no pyplot state).

Every function returns a :class:`matplotlib.figure.Figure` drawn on an Agg canvas (so it works
headless and in notebooks alike); :func:`save` writes it as a PNG atomically.  Axis labels carry
units.  Inputs are NumPy or JAX arrays:

- ``out``: the filter's per-epoch output (:class:`navjax.filter.EpochOut`, e.g. ``res.epochs``).
- ``truth``: anything with ``.t`` [s] and ``.lla`` [rad, rad, m] (:class:`navjax.io.Truth`, a
  simulated :class:`navjax.sim.trajectory.Trajectory`) or a tuple ``(t, lla)``.
- ``gnss``: ``(t_fix, lla_fix)``, an object with ``.t`` and ``.lla`` (``SimDrive.gnss``) or a
  :class:`navjax.io.Drive` (its fixes are taken from ``gnss_mask``; see :func:`gnss_fixes`).
- ``outages``: windows ``[(start, end), ...]`` in drive time [s].

Functions: :func:`trajectory_map`, :func:`error_over_time`, :func:`height_profile`,
:func:`nis_over_time`, :func:`run_overview` (the four together), :func:`fit_convergence`,
:func:`mc_cdfs`, :func:`mc_error_growth`, :func:`mc_overview` (CDFs and growth together, the
figure of ``navjax montecarlo --plot``).
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray")
LINESTYLES = ("-", "--", "-.", ":")
OUTAGE_COLOR = "tab:red"
SENSOR_LABELS = {"gnss_pos": "GNSS position", "gnss_vel": "GNSS velocity", "odo": "odometer + NHC",
                 "baro": "barometer"}
CONFIG_LABELS = {"gnss_ins": "GNSS/INS", "gnss_ins_odo": "GNSS/INS/odometer", "gnss_ins_baro": "GNSS/INS/barometer",
                 "full": "full (19+1 states)"}


# --------------------------------------------------------------------------------------- helpers


def figure(nrows=1, ncols=1, *, size=(8.0, 5.0), **kw):
    """A Figure on an Agg canvas and its axes (no pyplot: nothing to leak in long sessions)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def save(fig, path, *, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG at ``path`` atomically (temporary file, then rename) and close it."""
    from navjax.io.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    if getattr(fig.canvas, "manager", None) is not None:  # a pyplot figure: let pyplot forget it
        import matplotlib.pyplot as plt

        plt.close(fig)
    else:
        fig.clear()
    return path


def _np(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


def _t_lla(x):
    """``(t, lla)`` of a truth-like or fix-like input (see the module docstring)."""
    if x is None:
        return None
    if hasattr(x, "gnss_mask"):
        return gnss_fixes(x)
    if hasattr(x, "lla") and hasattr(x, "t"):
        return np.asarray(x.t, dtype=float), np.asarray(x.lla, dtype=float)
    t, lla = x
    return np.asarray(t, dtype=float), np.asarray(lla, dtype=float)


def gnss_fixes(drive):
    """``(t_fix, lla_fix)`` of a :class:`navjax.io.Drive`: the time of each fix and its position."""
    m = np.asarray(drive.gnss_mask)
    return np.asarray(drive.t)[m] - np.asarray(drive.gnss_dt)[m], np.asarray(drive.gnss_lla)[m]


def baro_height(prep, out=None):
    """``(t, h)`` [s, m] of the barometer as the filter sees it (seed eq. 8 on a prepared drive).

    ``h = h0 + dh`` (the raw relative height on the start-up reference); with ``out`` the filter's
    estimates are applied, ``h = h0 + b_h + (1 + K_zb) dh`` (seed eq. 9), per epoch.  None when
    the drive has no barometer.
    """
    ep = _np(prep.epochs)
    ok = ep.baro_idx >= 0
    if not ok.any():
        return None
    K = ep.dt.shape[1]
    after = np.where(np.arange(K)[None, :] > ep.baro_idx[:, None], ep.dt, 0.0).sum(axis=1)
    t = ep.t_end - after  # time of the sample the barometer reading is attached to
    h = float(np.asarray(prep.start.h0)) + ep.baro_dh
    if out is not None:
        est = np.asarray(out.sensor_est)
        h = float(np.asarray(prep.start.h0)) + est[:, 10] + (1.0 + est[:, 9]) * ep.baro_dh
    return t[ok], h[ok]


def _local_ne(lla, lla0):
    """North, east [m] of ``lla`` in the local NED frame at ``lla0`` (exact, through ECEF)."""
    from navjax import earth

    ned = np.asarray(earth.lla_to_ned(np.asarray(lla, dtype=float), np.asarray(lla0, dtype=float)))
    return ned[..., 0], ned[..., 1]


def _shade(ax, outages, *, label=True):
    for i, (a, b) in enumerate(outages or ()):
        ax.axvspan(a, b, color=OUTAGE_COLOR, alpha=0.12, lw=0, label="GNSS outage" if label and i == 0 else None)


def _inside(t, outages):
    m = np.zeros(len(t), bool)
    for a, b in outages or ():
        m |= (t >= a) & (t <= b)
    return m


def _errors(out, truth):
    """Time, NED error [m] of the filter against the truth (interpolated), filter minus truth."""
    from navjax import metrics

    t, lla = _t_lla(truth)
    ref = metrics.interp_truth(_Ref(t, lla), np.asarray(out.t))
    ok = np.all(np.isfinite(ref), axis=1)
    e = np.full((len(out.t), 3), np.nan)
    e[ok] = metrics.ned_error(np.asarray(out.lla)[ok], ref[ok])
    return e


class _Ref:
    def __init__(self, t, lla):
        self.t, self.lla = t, lla


# ------------------------------------------------------------------------------------- filter run


def _draw_map(ax, out, truth=None, gnss=None, outages=()):
    lla = np.asarray(out.lla)
    t = np.asarray(out.t)
    lla0 = lla[0]
    n, e = _local_ne(lla, lla0)
    if truth is not None:
        _, tl = _t_lla(truth)
        tn, te = _local_ne(tl, lla0)
        ax.plot(te, tn, color="k", lw=1.0, ls="--", label="truth", zorder=2)
    if gnss is not None:
        _, gl = _t_lla(gnss)
        gn, ge = _local_ne(gl, lla0)
        ax.plot(ge, gn, ".", ms=3, color="tab:green", alpha=0.6, label="GNSS fixes", zorder=1)
    ax.plot(e, n, color="tab:blue", lw=1.2, label="filter", zorder=3)
    for i, (a, b) in enumerate(outages or ()):
        m = (t >= a) & (t <= b)
        if m.any():
            ax.plot(e[m], n[m], color=OUTAGE_COLOR, lw=3.0, label="filter in outage" if i == 0 else None, zorder=4)
            j = np.flatnonzero(m)[0]
            ax.plot(e[j], n[j], marker="o", color=OUTAGE_COLOR, ms=5, zorder=5)
    ax.plot(e[0], n[0], marker="^", color="k", ms=7, ls="", label="start", zorder=5)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("trajectory (local level frame at the start)")


def trajectory_map(out, truth=None, gnss=None, outages=()):
    """The filter trajectory east vs north [m] (local frame at its first epoch), the truth, GNSS
    fixes as dots, and the part of the trajectory inside each outage window thick in red (a dot
    at its start)."""
    out = _np(out)
    fig, ax = figure(size=(7.0, 7.0))
    _draw_map(ax[0, 0], out, truth, gnss, outages)
    return fig


def _draw_errors(ax_h, ax_v, out, truth, outages=()):
    t = np.asarray(out.t)
    e = _errors(out, truth)
    sig = np.asarray(out.sigma)
    sh = np.hypot(sig[:, 0], sig[:, 1])
    ax_h.plot(t, np.hypot(e[:, 0], e[:, 1]), color="tab:blue", lw=1.0, label="horizontal error")
    ax_h.plot(t, 3 * sh, color="k", lw=0.8, ls="--", label=r"+3$\sigma_h$ (filter)")
    ax_h.set_ylabel("horizontal error [m]")
    ax_h.set_ylim(bottom=0.0)
    ax_v.plot(t, -e[:, 2], color="tab:blue", lw=1.0, label="height error")
    ax_v.fill_between(t, -3 * sig[:, 2], 3 * sig[:, 2], color="0.6", alpha=0.3, lw=0, label=r"$\pm3\sigma$ (filter)")
    ax_v.set_ylabel("height error [m]")
    ax_v.set_xlabel("time [s]")
    for ax in (ax_h, ax_v):
        _shade(ax, outages)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize="small")


def error_over_time(out, truth, outages=()):
    """Horizontal error (with the filter's +3 sigma_h, sigma_h = hypot(sigma_N, sigma_E)) and height
    error (filter minus truth, with +-3 sigma_D) against time; outages shaded."""
    out = _np(out)
    fig, ax = figure(2, 1, size=(9.0, 6.0), sharex=True)
    _draw_errors(ax[0, 0], ax[1, 0], out, truth, outages)
    ax[0, 0].set_title("position error against the reference")
    return fig


def _draw_height(ax, out, gnss=None, baro_height=None, outages=()):
    if gnss is not None:
        tg, lg = _t_lla(gnss)
        hg = lg[:, 2] if lg.ndim == 2 else lg
        ax.plot(tg, hg, ".", ms=3, color="tab:green", label="GNSS height")
    if baro_height is not None:
        tb, hb = (np.asarray(x, dtype=float) for x in baro_height)
        ax.plot(tb, hb, color="tab:orange", lw=1.0, label="barometer height")
    ax.plot(np.asarray(out.t), np.asarray(out.lla)[:, 2], color="tab:blue", lw=1.4, label="filter height")
    _shade(ax, outages)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("ellipsoidal height [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("height: GNSS, barometer and filter")


def height_profile(out, gnss=None, baro_height=None, outages=()):
    """GNSS height (dots), barometer height ``(t, h)`` and the filter height [m] against time
    (seed Fig. 12-13).  ``baro_height`` e.g. :func:`baro_height` of the prepared drive."""
    out = _np(out)
    fig, ax = figure(size=(9.0, 4.5))
    _draw_height(ax[0, 0], out, gnss, baro_height, outages)
    return fig


@functools.lru_cache(maxsize=None)
def chi2_bounds(dof: int, prob: float = 0.95):
    """Two-sided ``prob`` interval of a chi-square(dof) variable (navjax.runner.chi2_quantile)."""
    from navjax.runner import chi2_quantile

    a = (1.0 - prob) / 2.0
    return chi2_quantile(a, dof), chi2_quantile(1.0 - a, dof)


def _draw_nis(axes, out, sensors=None):
    """NIS panels; ``sensors``: indices into navjax.filter.SENSORS, one per axis (default all)."""
    from navjax.filter import SENSORS

    t = np.asarray(out.t)
    nis, dof = np.asarray(out.nis), np.asarray(out.nis_dof).astype(int)
    used, gated = np.asarray(out.used), np.asarray(out.gated)
    sensors = range(len(SENSORS)) if sensors is None else sensors
    for ax, j in zip(axes, sensors):
        name = SENSORS[j]
        m = dof[:, j] > 0
        ax.set_ylabel(f"NIS [-]\n{SENSOR_LABELS[name]}")
        ax.grid(True, alpha=0.3)
        if not m.any():
            ax.text(0.5, 0.5, "no updates", transform=ax.transAxes, ha="center", va="center", color="0.4")
            continue
        y = np.maximum(nis[:, j], 1e-6)
        u = m & used[:, j]
        ax.plot(t[u], y[u], ".", ms=3, color=COLORS[j])
        g = m & gated[:, j]
        if g.any():
            ax.plot(t[g], y[g], "x", ms=4, color="k")
        inside, notes = 0, []
        for k, d in enumerate(sorted(set(dof[m, j].tolist()))):
            lo, hi = chi2_bounds(d)
            ls = ("--", ":", "-.")[k % 3]
            ax.axhline(lo, color="k", lw=0.8, ls=ls)
            ax.axhline(hi, color="k", lw=0.8, ls=ls)
            sel = u & (dof[:, j] == d)
            inside += int(np.sum((nis[sel, j] >= lo) & (nis[sel, j] <= hi)))
            notes.append(f"{d} dof: [{lo:.2g}, {hi:.3g}]")
        frac = inside / max(int(u.sum()), 1)
        text = f"{100 * frac:.0f} % inside the 95 % chi-square bounds ({'; '.join(notes)})"
        if g.any():
            text += f"; {int(g.sum())} gated (x)"
        ax.text(0.01, 0.97, text, transform=ax.transAxes, ha="left", va="top", fontsize="x-small",
                bbox=dict(facecolor="white", alpha=0.8, lw=0))
        ax.set_yscale("log")
    axes[-1].set_xlabel("time [s]")


def nis_over_time(out):
    """The prior NIS of each sensor block against time with its two-sided 95 % chi-square bounds
    for its degrees of freedom (log scale; gated updates as crosses)."""
    from navjax.filter import SENSORS

    out = _np(out)
    fig, ax = figure(len(SENSORS), 1, size=(9.0, 8.0), sharex=True)
    _draw_nis(ax[:, 0], out)
    ax[0, 0].set_title("normalized innovation squared")
    return fig


def run_overview(out, truth=None, gnss=None, baro_height=None, outages=()):
    """One page of a filter run: map, height profile, position error (if ``truth``) and the NIS of
    GNSS position and of the odometer."""
    out = _np(out)
    fig = figure(size=(14.0, 10.0))[0]
    fig.clear()
    gs = fig.add_gridspec(3, 2)
    _draw_map(fig.add_subplot(gs[:2, 0]), out, truth, gnss, outages)
    _draw_height(fig.add_subplot(gs[2, 0]), out, gnss, baro_height, outages)
    if truth is not None:
        ax_h = fig.add_subplot(gs[0, 1])
        ax_v = fig.add_subplot(gs[1, 1], sharex=ax_h)
        _draw_errors(ax_h, ax_v, out, truth, outages)
        ax_h.set_title("position error against the reference")
        nis_axes = [fig.add_subplot(gs[2, 1], sharex=ax_h)]
    else:
        sub = gs[:, 1].subgridspec(4, 1)
        nis_axes = [fig.add_subplot(sub[i]) for i in range(4)]
    if len(nis_axes) == 1:  # only the GNSS position NIS fits beside the errors
        _draw_nis(nis_axes, out, sensors=[0])
    else:
        _draw_nis(nis_axes, out)
    return fig


# ------------------------------------------------------------------------------------------- fit


def fit_convergence(history_loss, param_path: dict):
    """The loss against the optimizer step, and each parameter's path relative to its start
    (``value / first value``, log scale); ``param_path`` as in the ``navjax fit`` report."""
    loss = np.asarray(history_loss, dtype=float)
    fig, ax = figure(2, 1, size=(9.0, 7.0), sharex=True)
    a0, a1 = ax[0, 0], ax[1, 0]
    a0.plot(np.arange(len(loss)), loss, color="tab:blue", lw=1.2, marker="." if len(loss) < 60 else None)
    a0.set_ylabel("loss (negative log-likelihood) [-]")
    a0.grid(True, alpha=0.3)
    a0.set_title("fit convergence")
    for i, (k, v) in enumerate(param_path.items()):
        v = np.asarray(v, dtype=float)
        if not v.size or not np.isfinite(v[0]) or v[0] == 0:
            continue
        ls = ("-", "--", ":", "-.")[(i // len(COLORS)) % 4]
        a1.plot(np.arange(len(v)), v / v[0], lw=1.1, ls=ls, color=COLORS[i % len(COLORS)], label=k.replace("__", "."))
    a1.set_yscale("log")
    _label_log_ticks(a1)
    a1.xaxis.set_major_locator(MaxNLocator(integer=True))
    a1.axhline(1.0, color="k", lw=0.6)
    a1.set_ylabel("parameter / initial value [-]")
    a1.set_xlabel("step")
    a1.grid(True, alpha=0.3, which="both")
    if param_path:
        a1.legend(fontsize="x-small", ncol=2, loc="best")
    return fig


def _label_log_ticks(ax):
    """Readable labels on a log axis that spans less than a few decades (minor ticks labelled)."""
    lo, hi = ax.get_ylim()
    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(fmt)
    if hi / max(lo, 1e-300) <= 30.0:
        ax.yaxis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 3.0, 5.0)))
        ax.yaxis.set_minor_formatter(fmt)


# ----------------------------------------------------------------------------------- Monte Carlo


def _configs_of(study, configs):
    if configs is None:
        configs = study.configs if hasattr(study, "configs") else tuple(study)
    return tuple(configs)


def _end_errors(study, configs, length=None):
    """name -> (horizontal, height) end-of-outage errors [m] of a Study or of a dict of arrays."""
    out = {}
    if hasattr(study, "metrics"):
        sel = np.ones(len(study.lengths), bool) if length is None else np.asarray(study.lengths) == length
        for name in configs:
            j = study.configs.index(name)
            out[name] = (np.asarray(study.metrics.horizontal_error_m)[sel, j],
                         np.asarray(study.metrics.vertical_error_m)[sel, j])
    else:
        for name in configs:
            d = study[name]
            out[name] = (np.asarray(d["horizontal_error_m"], dtype=float),
                         np.asarray(d["vertical_error_m"], dtype=float))
    return out


def _draw_cdfs(ax_h, ax_v, study, configs, length=None):
    errs = _end_errors(study, configs, length)
    for i, name in enumerate(configs):
        for ax, x in zip((ax_h, ax_v), errs[name]):
            x = np.sort(x[np.isfinite(x)])
            if not x.size:
                continue
            p = np.arange(1, x.size + 1) / x.size
            ax.step(x, p, where="post", color=COLORS[i % len(COLORS)], lw=1.6, ls=LINESTYLES[i % len(LINESTYLES)],
                    label=f"{CONFIG_LABELS.get(name, name)} (p50 {np.median(x):.2f} m)")
    what = "" if length is None else f" after a {length:g}-s outage"
    for ax, q in ((ax_h, "horizontal"), (ax_v, "height")):
        ax.set_xlabel(f"{q} error at the outage end [m]")
        ax.set_ylabel("fraction of runs [-]")
        ax.set_ylim(0.0, 1.0)
        ax.set_xlim(left=0.0)
        ax.axhline(0.95, color="0.5", lw=0.6, ls=":")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", fontsize="x-small")
        ax.set_title(f"CDF of the {q} error{what}")


def mc_cdfs(study_or_report_arrays, configs=None, *, length=None):
    """CDFs of the end-of-outage horizontal and height error of each configuration.

    Args:
      study_or_report_arrays: a :class:`navjax.montecarlo.Study`, or ``{config:
        {"horizontal_error_m": array, "vertical_error_m": array}}``.
      configs: the configurations to draw, in order (default: all).
      length: with a Study of several outage lengths, the runs of this length only.
    """
    configs = _configs_of(study_or_report_arrays, configs)
    fig, ax = figure(1, 2, size=(11.0, 4.5))
    _draw_cdfs(ax[0, 0], ax[0, 1], study_or_report_arrays, configs, length)
    return fig


def _growth_length(study, length):
    if length is not None:
        return length
    return int(np.max(study.lengths))


def _draw_growth(axes_h, axes_v, study, configs, length=None):
    """One column per configuration: horizontal (``axes_h``) and height (``axes_v``) error growth."""
    L = _growth_length(study, length)
    sel = np.asarray(study.lengths) == L
    m = study.metrics
    sec = np.arange(1, L + 1)
    n = int(sel.sum())
    # a consistent filter's error magnitude: horizontal sigma_h sqrt(chi2_2 / 2), height sigma_D |N(0,1)|
    q = {2: [np.sqrt(x / 2.0) for x in chi2_bounds(2, 0.90)], 1: [np.sqrt(x) for x in chi2_bounds(1, 0.90)]}
    for i, name in enumerate(configs):
        j = study.configs.index(name)
        c = COLORS[i % len(COLORS)]
        for ax, e, s, dof, what in ((axes_h[i], m.h_error_curve, m.h_sigma_curve, 2, "horizontal"),
                                    (axes_v[i], m.v_error_curve, m.v_sigma_curve, 1, "height")):
            e = np.asarray(e)[sel, j, :L]
            s = np.asarray(s)[sel, j, :L]
            with warnings.catch_warnings():  # a second without any finite run is left empty
                warnings.simplefilter("ignore", RuntimeWarning)
                lo, hi = np.nanpercentile(e, [5, 95], axis=0)
                rms_e, rms_s = np.sqrt(np.nanmean(e**2, axis=0)), np.sqrt(np.nanmean(s**2, axis=0))
            ax.fill_between(sec, lo, hi, color=c, alpha=0.25, lw=0, label="runs: 5-95 %")
            ax.plot(sec, rms_e, color=c, lw=1.8, label="runs: RMS error")
            ax.plot(sec, rms_s, color="k", lw=1.2, ls="--", label=r"filter: $\sigma$ (RMS)")
            ax.plot(sec, q[dof][0] * rms_s, color="k", lw=0.8, ls=":", label=r"filter: 5-95 % if consistent")
            ax.plot(sec, q[dof][1] * rms_s, color="k", lw=0.8, ls=":")
            ax.set_xlim(0, L)
            ax.set_ylim(bottom=0.0)
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.set_ylabel(f"{what} error [m]")
        axes_h[i].set_title(CONFIG_LABELS.get(name, name), fontsize="medium")
        axes_v[i].set_xlabel("time into the outage [s]")
    axes_h[0].legend(loc="upper left", fontsize="x-small")
    return L, n


def mc_error_growth(study, configs=None, *, length=None):
    """Error growth through the outage, one column per configuration (horizontal top, height
    bottom, each on its own scale): the RMS over runs of the error at each outage second
    (solid) and the 5-95 % band of the runs (shaded), against the filter's predicted sigma (RMS
    over runs of h_sigma_curve / v_sigma_curve, dashed: on the solid line for a consistent filter)
    and the 5-95 % band that sigma predicts (dotted).  With several lengths, the runs of
    ``length`` (default: the longest)."""
    configs = _configs_of(study, configs)
    fig, ax = figure(2, len(configs), size=(3.4 * len(configs) + 1.0, 6.0), sharex=True)
    L, n = _draw_growth(ax[0], ax[1], study, configs, length)
    fig.suptitle(f"error growth through a {L}-s outage, {n} runs")
    return fig


def mc_overview(study, configs=None, *, length=None, title=None):
    """The ``navjax montecarlo --plot`` figure: CDFs of the errors at the end of the ``length``-s
    outage (top; horizontal left, height right) and the error growth through the longest outage,
    one column per configuration (bottom, as :func:`mc_error_growth`)."""
    configs = _configs_of(study, configs)
    fig = figure(size=(max(13.0, 3.4 * len(configs) + 1.0), 11.5))[0]
    fig.clear()
    top, bottom = fig.subfigures(2, 1, height_ratios=(1.0, 1.25))
    a = top.subplots(1, 2)
    _draw_cdfs(a[0], a[1], study, configs, length)
    b = bottom.subplots(2, len(configs), sharex=True, squeeze=False)
    L, n = _draw_growth(b[0], b[1], study, configs, None)
    bottom.suptitle(f"error growth through a {L}-s outage, {n} runs", fontsize="medium")
    if title:
        fig.suptitle(title)
    return fig


__all__ = ["figure", "save", "gnss_fixes", "baro_height", "trajectory_map", "error_over_time", "height_profile",
           "nis_over_time", "run_overview", "fit_convergence", "mc_cdfs", "mc_error_growth", "mc_overview",
           "chi2_bounds"]
