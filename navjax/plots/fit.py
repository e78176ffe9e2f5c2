"""Figure of a fit: the loss and the parameter path over the optimizer steps."""

from __future__ import annotations

import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator

from navjax.plots.common import COLORS, figure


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
