"""Figures of a Monte Carlo outage study: the CDFs of the outage-end errors and their growth."""

from __future__ import annotations

import warnings

import numpy as np

from navjax.plots.common import COLORS, CONFIG_LABELS, LINESTYLES, chi2_bounds, figure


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
      study_or_report_arrays: a :class:`navjax.mc.Study`, or ``{config:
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
