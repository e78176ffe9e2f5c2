"""Shared pieces of the figures: the Agg figure and its atomic save, the colours, and the
inputs normalized (truth, fixes, barometer height, errors against the truth)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from navjax.inputs import CONFIGURATIONS

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray")
LINESTYLES = ("-", "--", "-.", ":")
OUTAGE_COLOR = "tab:red"
SENSOR_LABELS = {"gnss_pos": "GNSS position", "gnss_vel": "GNSS velocity", "odo": "odometer + NHC",
                 "baro": "barometer"}
CONFIG_LABELS = {c.name: c.label for c in CONFIGURATIONS.values()}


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


@functools.lru_cache(maxsize=None)
def chi2_bounds(dof: int, prob: float = 0.95):
    """Two-sided ``prob`` interval of a chi-square(dof) variable (navjax.runner.chi2_quantile)."""
    from navjax.runner import chi2_quantile

    a = (1.0 - prob) / 2.0
    return chi2_quantile(a, dof), chi2_quantile(1.0 - a, dof)


def finish_error_axes(ax_h, ax_v, outages=()):
    """Labels, outage shading, grid and legend of a horizontal-error and a height-error axis."""
    ax_h.set_ylabel("horizontal error [m]")
    ax_h.set_ylim(bottom=0.0)
    ax_v.set_ylabel("height error [m]")
    ax_v.set_xlabel("time [s]")
    for ax in (ax_h, ax_v):
        _shade(ax, outages)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize="small")
