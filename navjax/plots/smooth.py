"""The figure of ``navjax smooth --plot``: the filtered and the smoothed errors with their sigma bands."""

from __future__ import annotations

import numpy as np

from navjax.plots.common import _errors, _np, figure, finish_error_axes


def smoothed_errors(out, s_out, reference=None, outages=(), reference_label=None):
    """Horizontal error (with each solution's +3 sigma_h) and height error (with +-3 sigma_D) of
    the filtered (``out``) and the smoothed (``s_out``, navjax.smoother.as_epochs) solutions
    against ``reference`` (truth-like); without one, the filtered minus the smoothed solution
    with both sigma bands.  Outages shaded."""
    out, s_out = _np(out), _np(s_out)
    t = np.asarray(out.t)
    fig, ax = figure(2, 1, size=(9.0, 6.0), sharex=True)
    ax_h, ax_v = ax[0, 0], ax[1, 0]
    if reference is not None:
        series = (("filtered", out, _errors(out, reference), "tab:blue"),
                  ("smoothed", s_out, _errors(s_out, reference), "tab:orange"))
        title = f"position error against the reference ({reference_label or 'truth'})"
    else:
        series = (("filtered - smoothed", out, _errors(out, (s_out.t, s_out.lla)), "tab:blue"),
                  ("smoothed sigma", s_out, None, "tab:orange"))
        title = "filtered minus smoothed position (no reference)"
    for label, o, e, color in series:
        sig = np.asarray(o.sigma)
        if e is not None:
            ax_h.plot(t, np.hypot(e[:, 0], e[:, 1]), color=color, lw=1.0, label=f"{label}: horizontal error")
            ax_v.plot(t, -e[:, 2], color=color, lw=1.0, label=f"{label}: height error")
        name = label.split(" ")[0] if e is None else label
        ax_h.plot(t, 3 * np.hypot(sig[:, 0], sig[:, 1]), color=color, lw=0.8, ls="--", label=rf"+3$\sigma_h$ ({name})")
        ax_v.fill_between(t, -3 * sig[:, 2], 3 * sig[:, 2], color=color, alpha=0.2, lw=0, label=rf"$\pm3\sigma$ ({name})")
    finish_error_axes(ax_h, ax_v, outages)
    ax_h.set_title(title)
    return fig
