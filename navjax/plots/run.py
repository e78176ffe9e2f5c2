"""Figures of one filter run: the map, the errors, the height, the NIS (navjax run --plot)."""

from __future__ import annotations

import numpy as np

from navjax.plots.common import (COLORS, OUTAGE_COLOR, SENSOR_LABELS, _errors, _local_ne, _np, _shade, _t_lla,
                                 chi2_bounds, figure, finish_error_axes)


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
    ax_v.plot(t, -e[:, 2], color="tab:blue", lw=1.0, label="height error")
    ax_v.fill_between(t, -3 * sig[:, 2], 3 * sig[:, 2], color="0.6", alpha=0.3, lw=0, label=r"$\pm3\sigma$ (filter)")
    finish_error_axes(ax_h, ax_v, outages)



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
    (seed Fig. 12-13).  ``baro_height`` e.g. :func:`navjax.plots.common.baro_height` of the prepared drive."""
    out = _np(out)
    fig, ax = figure(size=(9.0, 4.5))
    _draw_height(ax[0, 0], out, gnss, baro_height, outages)
    return fig


def _draw_nis(axes, out, sensors=None):
    """NIS panels; ``sensors``: indices into navjax.inputs.SENSORS, one per axis (default all)."""
    from navjax.inputs import SENSORS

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
    from navjax.inputs import SENSORS

    out = _np(out)
    fig, ax = figure(len(SENSORS), 1, size=(9.0, 8.0), sharex=True)
    _draw_nis(ax[:, 0], out)
    ax[0, 0].set_title("normalized innovation squared")
    return fig


EVENT_STYLE = {"gnss_pos": ("tab:green", "GNSS position rejected"), "gnss_vel": ("tab:olive", "GNSS velocity rejected"),
               "odo": ("tab:brown", "odometer rejected"), "baro": ("tab:orange", "barometer rejected"),
               "imu": ("tab:purple", "IMU saturated / spike")}


def sensor_event_times(out) -> dict:
    """The epochs with a sensor event of the run report's ``sensor_events``
    (navjax.commands.run.sensor_events): per sensor the epochs of its runs of at least
    GATE_MAX_STREAK rejections, and (``imu``) the epochs with flagged IMU samples."""
    from navjax import filter as flt
    from navjax import inputs

    t = np.asarray(out.t)
    marks = {}
    for j, name in enumerate(inputs.SENSORS):
        g = np.asarray(out.gated)[:, j].astype(int)
        edges = np.diff(np.r_[0, g, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        sel = np.zeros(len(t), bool)
        for a, b in zip(starts, ends):
            if b - a >= flt.GATE_MAX_STREAK:
                sel[a:b] = True
        marks[name] = t[sel]
    flagged = getattr(out, "imu_flagged", None)
    marks["imu"] = t[np.asarray(flagged).sum(axis=1) > 0] if flagged is not None else t[:0]
    return marks


def _draw_events(ax, out):
    """Ticks along the bottom of a time axis at each sensor event's epochs (one row per kind)."""
    marks = {k: v for k, v in sensor_event_times(out).items() if len(v)}
    tr = ax.get_xaxis_transform()
    for i, (name, tm) in enumerate(marks.items()):
        color, label = EVENT_STYLE[name]
        ax.plot(tm, np.full(len(tm), 0.03 + 0.04 * i), "|", ms=8, mew=1.5, color=color, transform=tr,
                label=f"{label} ({len(tm)} epochs)", zorder=6)


def run_overview(out, truth=None, gnss=None, baro_height=None, outages=()):
    """One page of a filter run: map, height profile, position error (if ``truth``) and the NIS of
    GNSS position and of the odometer; the sensor events of the report (rejection runs, flagged
    IMU samples: :func:`sensor_event_times`) as ticks along the bottom of each time axis."""
    out = _np(out)
    fig = figure(size=(14.0, 10.0))[0]
    fig.clear()
    gs = fig.add_gridspec(3, 2)
    _draw_map(fig.add_subplot(gs[:2, 0]), out, truth, gnss, outages)
    ax_height = fig.add_subplot(gs[2, 0])
    _draw_height(ax_height, out, gnss, baro_height, outages)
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
    # the sensor events of the report on every time axis, listed in the first one's legend
    time_axes = ([ax_h, ax_v] if truth is not None else []) + nis_axes
    for ax in time_axes + [ax_height]:
        _draw_events(ax, out)
    if any(len(v) for v in sensor_event_times(out).values()):
        time_axes[0].legend(loc="upper left", fontsize="small")
    return fig
