"""navjax.tuning: fit the filter's noise parameters and priors by maximizing its innovation
likelihood (gradient descent with optax), with standard errors and identifiability flags.

Layers (each a pure function over arrays; ``tuning`` imports ``navjax``, never the reverse):

- :mod:`tuning.parameters`: which parameters are fitted, the log coordinates and their
  physical bounds, the optional log-normal priors centred on datasheet values;
- :mod:`tuning.loss`: ``loss(u) = -(sum of drive log-likelihoods + log prior) / rows``;
- :mod:`tuning.optimize`: the optimizer loop (Adam with decay and clipping, L-BFGS, or Fisher
  scoring), kept inside the bounds, NaN-safe steps, stopping rules, checkpoints;
- :mod:`tuning.uncertainty`: standard errors of the log-parameters from the Hessian at the
  optimum, and the parameters the data cannot identify;
- :mod:`tuning.validate`: the held-out likelihood per sensor and outage errors of the start and
  the fitted values on data the fit did not see;
- :mod:`tuning.api`: :func:`fit`, the library call (``tuning.fit(drives, init, config, ...)`` ->
  :class:`Fit`) over :mod:`tuning.fitting` (:func:`tuning.fitting.fit_drives`: the start clipped,
  the unidentifiable keys held, the held-out comparison); :mod:`tuning.cli`: ``navjax fit``.
"""

from tuning.api import Fit, fit

__all__ = ["Fit", "fit"]
