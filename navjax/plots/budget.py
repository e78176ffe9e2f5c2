"""The figure of ``navjax budget --plot``: the error budget as stacked bars and a tornado of the
spec sensitivities (from the report dict of navjax.commands.budget)."""

from __future__ import annotations

import numpy as np

from navjax.plots.common import COLORS, CONFIG_LABELS, figure

OTHER = "other (each < 2 %)"


def _label(key: str) -> str:
    return key


def _keys(report: dict, floor: float):
    """The sources at or above ``floor`` of the horizontal or vertical variance in some configuration,
    and one colour each (the same in every panel)."""
    cfg = report["configs"].values()
    keys = [k for k in report["sources"]
            if max(max(c["terms"][k]["horizontal_share"], c["terms"][k]["vertical_share"]) for c in cfg) >= floor]
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    return keys, {k: cmap(i % 20) for i, k in enumerate(keys)}


def budget_bars(ax, report: dict, axis: str = "horizontal", floor: float = 0.02):
    """Stacked bars of each source's share of the outage-end variance per configuration, the true
    sigma written above each bar; sources below ``floor`` in every configuration are lumped."""
    cfg = report["configs"]
    names = list(cfg)
    share = f"{axis}_share"
    keys, colors = _keys(report, floor)
    bottom = np.zeros(len(names))
    for k in keys + [OTHER]:
        if k == OTHER:
            v = np.array([1.0 - sum(c["terms"][q][share] for q in keys) for c in cfg.values()])
            col = "lightgray"
        else:
            v = np.array([c["terms"][k][share] for c in cfg.values()])
            col = colors[k]
        ax.bar(range(len(names)), 100 * v, bottom=100 * bottom, color=col, label=_label(k),
               edgecolor="white", linewidth=0.5)
        bottom += v
    for i, c in enumerate(cfg.values()):
        ax.text(i, 101, f"σ {c[f'{axis}_sigma_m']:.2f} m", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(names)), [CONFIG_LABELS.get(n, n).replace("/", "/\n", 2) for n in names], fontsize=8)
    ax.set_ylim(0, 110)
    ax.set_ylabel(f"share of the {axis} variance at the outage end [%]")
    ax.set_title(f"{axis} budget")
    return ax


def tornado(ax, report: dict, top: int = 10, axis: str = "horizontal"):
    """Horizontal bars of d sigma / d ln(spec) per spec (the largest ``top``), one bar per
    configuration: what scaling a spec by e changes sigma by, to first order."""
    cfg = report["configs"]
    key = f"d_{axis}_sigma_d_ln"
    first = next(iter(cfg.values()))["sensitivities"]
    if not any(key in r for r in first.values()):
        key += "_fixed_filter"
    specs = sorted(first, key=lambda k: -max(abs(c["sensitivities"][k].get(key, 0.0)) for c in cfg.values()))[:top]
    n = len(cfg)
    h = 0.8 / n
    y = np.arange(len(specs))[::-1]
    for j, (name, c) in enumerate(cfg.items()):
        v = [c["sensitivities"][k].get(key, 0.0) for k in specs]
        ax.barh(y + (n - 1 - 2 * j) * h / 2, v, height=h, color=COLORS[j % len(COLORS)],
                label=CONFIG_LABELS.get(name, name))
    ax.set_yticks(y, [_label(k) for k in specs], fontsize=7)
    ax.axvline(0, color="black", linewidth=0.6)
    ax.set_xscale("symlog", linthresh=1e-2)
    ax.set_xlabel(f"d σ_{axis[0].upper()} / d ln(spec) [m]" + (" (filter fixed)" if "fixed" in key else ""))
    ax.set_title("sensitivities (halving a spec: ≈ −0.69 × bar)", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    return ax


def budget_overview(report: dict, *, title: str | None = None):
    """Horizontal and vertical budgets (stacked shares) and the tornado of d sigma_H / d ln(spec)."""
    fig, axes = figure(1, 3, size=(17.0, 6.0))
    budget_bars(axes[0, 0], report, "horizontal")
    budget_bars(axes[0, 1], report, "vertical")
    handles, labels = [], []
    for ax in axes[0, :2]:
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            if lb not in labels:
                handles.append(hd)
                labels.append(lb)
    axes[0, 1].legend(handles[::-1], labels[::-1], fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    tornado(axes[0, 2], report)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig
