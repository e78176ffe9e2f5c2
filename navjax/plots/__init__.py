"""Figures of a filter run, a fit and a Monte Carlo study (matplotlib, Agg; no pyplot state).

Every function returns a :class:`matplotlib.figure.Figure` drawn on an Agg canvas (so it works
headless and in notebooks alike); :func:`save` writes it as a PNG atomically.  Axis labels carry
units.  Inputs are NumPy or JAX arrays:

- ``out``: the filter's per-epoch output (:class:`navjax.inputs.EpochOut`, e.g. ``res.epochs``).
- ``truth``: anything with ``.t`` [s] and ``.lla`` [rad, rad, m] (:class:`navjax.io.Truth`, a
  simulated :class:`navjax.sim.trajectory.Trajectory`) or a tuple ``(t, lla)``.
- ``gnss``: ``(t_fix, lla_fix)``, an object with ``.t`` and ``.lla`` (``SimDrive.gnss``) or a
  :class:`navjax.io.Drive` (its fixes are taken from ``gnss_mask``; see :func:`gnss_fixes`).
- ``outages``: windows ``[(start, end), ...]`` in drive time [s].

Functions: :func:`trajectory_map`, :func:`error_over_time`, :func:`height_profile`,
:func:`nis_over_time`, :func:`run_overview` (the four together), :func:`fit_convergence`,
:func:`mc_cdfs`, :func:`mc_error_growth`, :func:`mc_overview` (CDFs and growth together, the
figure of ``navjax montecarlo --plot``), :func:`budget_bars`, :func:`tornado`, :func:`budget_overview`
(the figure of ``navjax budget --plot``).
"""

from navjax.plots.common import (COLORS, CONFIG_LABELS, LINESTYLES, OUTAGE_COLOR, SENSOR_LABELS, baro_height,
                                 chi2_bounds, figure, gnss_fixes, save)
from navjax.plots.budget import budget_bars, budget_overview, tornado
from navjax.plots.fit import fit_convergence
from navjax.plots.montecarlo import mc_cdfs, mc_error_growth, mc_overview
from navjax.plots.run import (error_over_time, height_profile, nis_over_time, run_overview, sensor_event_times,
                              trajectory_map)

__all__ = ["figure", "save", "gnss_fixes", "baro_height", "trajectory_map", "error_over_time", "height_profile",
           "nis_over_time", "run_overview", "sensor_event_times", "fit_convergence", "mc_cdfs", "mc_error_growth",
           "mc_overview", "budget_bars", "budget_overview", "tornado",
           "chi2_bounds", "COLORS", "LINESTYLES", "OUTAGE_COLOR", "SENSOR_LABELS", "CONFIG_LABELS"]
