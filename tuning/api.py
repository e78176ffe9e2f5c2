"""The fit as a library call (``navjax fit`` is a shell over it): :func:`fit` -> :class:`Fit`.

    import navjax, tuning

    drive = navjax.simulate("campus", duration_s=600.0)
    fit = tuning.fit([drive], init="paper", config="gnss_ins_odo")
    fit.params                 # navjax.params.Params (SI), the fitted values
    fit.report()["std_errors"]  # the report of navjax fit, in datasheet units
    fit.history.loss           # one value per accepted step
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navjax.errors import NavjaxError


@dataclass
class Fit:
    """A fit's outcome (:func:`fit`)."""

    params: object  # navjax.params.Params, the fitted values (the others as in ``init``)
    history: object  # tuning.optimize.History: loss and score norm per step, the parameter path
    _report: dict

    def report(self) -> dict:
        """The report of ``navjax fit``: fitted keys, standard errors, flags, the held-out
        comparison, the loss history (datasheet units, ``param_path`` too)."""
        return {**self._report, "history": {"loss": self.history.loss, "grad_norm": self.history.grad_norm}}

    def verdict(self) -> list:
        """What ``navjax fit`` prints after its summary: per flagged or held key what happened and
        what to do, and the held-out comparison (tuning.fitting.verdict_lines)."""
        from tuning.fitting import verdict_lines

        return verdict_lines(self._report)

    def save(self, path, header: str | None = None) -> None:
        """Write the fitted parameters as a TOML file (datasheet units), atomically."""
        from navjax import params as prm

        prm.dump(self.params, path, header=header)


def _drive(value):
    from navjax.io import DriveFolder, read_drive

    return value if isinstance(value, DriveFolder) else read_drive(value)


def fit(drives, init="paper", config: str = "full", *, states=(), keys=None, freeze=(), prior_sigma=None,
        optimizer=None, steps: int = 200, learning_rate: float = 0.05, gating: bool = True,
        span: str | None = None, validate: str | None = None, validate_drives=(), objective: str = "innovation",
        settle: float = 180.0, keep_unidentifiable: bool = False, progress=None, checkpoint=None,
        resume=None, gm_tau="fit") -> Fit:
    """Fit the filter's noise parameters and priors by maximum likelihood (or MAP), as ``navjax fit``.

    Args:
      drives: drive folders or their paths, fitted jointly.
      init: the start: ``"paper"``, a TOML file or a navjax.params.Params.
      config: the configuration fitted (navjax.inputs.CONFIGURATIONS).
      states: optional model blocks to add and fit (navjax.params.OPTIONAL_STATES: ``gnss_gm``,
        ``imu_scale``, ``gnss_vel_outliers``, ``gnss_vel_vertical``, ``odo_dynamics``, ``odo_lever``,
        ``gnss_lever``).
      keys: the fitted keys (``section__key``; default: every noise and prior key ``config``
        uses, tuning.parameters.DEFAULT, plus the signed keys of ``states``).
      freeze: keys not to fit (``section.key`` or ``section__key``).
      prior_sigma: a log-normal prior on each fitted value around ``init``, sigma of ln (None: ML).
      optimizer: ``fisher`` (the default, tuning.fitting.DEFAULT_OPTIMIZER), ``adam`` or ``lbfgs``,
        or any optax GradientTransformation (``optax.adam(1e-2)``, ``optax.chain(...)``: it steps
        in the fit's ln-coordinates, inside the bounds, under the same stopping rules;
        tuning.optimize.make_optimizer), or ``tuning.optimize.fisher_scoring(...)`` for Fisher
        scoring with other settings than the preset's; steps, learning_rate: its iterations at
        most, the Adam preset's step in ln.
      gating: the chi-square gate during the fit (navjax.runner.GATE_PROB), as the commands.
      span: fit only this span of each drive (``":1500"``); validate: hold out this span of each
        drive (``"1500:"``) and compare the start and fitted values on it; validate_drives: whole
        drives held out the same way.
      objective: ``innovation``, ``outage`` (the KF-GINS copies) or ``both`` (tuning.fitting.fit_drives).
      keep_unidentifiable: keep the keys the data cannot identify at their fitted values (default:
        back at the start value, the others refitted).
      progress: ``progress(step, loss, score_norm)`` after each step; checkpoint: a file written
        every few steps; resume: a checkpoint to continue from (tuning.optimize.load_checkpoint).
      gm_tau: the Gauss-Markov GNSS error's correlation time (with ``gnss_gm``): ``"fit"`` fits it
        with the others; ``"auto"`` sets it to the correlation time of the GNSS position
        innovations of ``init`` with the block off, on the fitted drives (tuning.whiteness), and
        holds it; a number [s] sets it and holds it.  The report's ``gm_tau`` says which.
    """
    from navjax import params as prm
    from navjax.io.crop import apply_span
    from tuning import optimize
    from tuning import parameters as tp
    from tuning.fitting import DEFAULT_OPTIMIZER, fit_drives

    if isinstance(drives, (str, bytes)) or not hasattr(drives, "__iter__"):
        drives = [drives]
    drives = [_drive(d) for d in drives]
    if not drives:
        raise NavjaxError("no drive to fit", field="drives")
    folders = [apply_span(f, span, field="span") for f in drives] if span else drives
    held = [apply_span(f, validate, field="validate") for f in drives] if validate else []
    held += [_drive(d) for d in validate_drives]
    p0 = init if isinstance(init, prm.Params) else prm.load(init)
    states = [states] if isinstance(states, str) else list(states)
    p0 = prm.with_states(p0, states)
    p0, freeze, gm = _gm_tau(gm_tau, folders, p0, config, _gate(gating), list(freeze))
    optimizer = DEFAULT_OPTIMIZER if optimizer is None else optimizer
    optimize.check_optimizer(optimizer)
    options = optimize.Options(optimizer=optimizer, steps=int(steps), learning_rate=learning_rate,
                             checkpoint=None if checkpoint is None else str(checkpoint))
    fitted, report, history = fit_drives(
        folders, p0, config, keys=tp.keys_for_states(states, keys or tp.DEFAULT), freeze=freeze,
        prior_sigma=prior_sigma, options=options, gating=_gate(gating), progress=progress, objective=objective,
        settle=settle, validate=held or None, freeze_unidentifiable=not keep_unidentifiable, resume=resume)
    return Fit(fitted, history, {**report, "gm_tau": gm})


def _gm_tau(gm_tau, folders, p0, config: str, gating, freeze: list):
    """The start, the frozen keys and the report's ``gm_tau`` entry for :func:`fit`'s ``gm_tau``."""
    import jax.numpy as jnp

    from navjax import runner
    from tuning import whiteness

    if gm_tau in (None, "fit"):
        return p0, freeze, {"mode": "fit"}
    if not float(p0["gnss__pos_corr_sigma_m"]) > 0:
        raise NavjaxError("a correlation time needs the Gauss-Markov GNSS block: add --states gnss_gm (or an "
                          "--init with gnss.pos_corr_sigma_m > 0)", field="--gm-tau")
    if gm_tau == "auto":
        gm = {"mode": "auto", **whiteness.gnss_correlation([runner.prepare(f) for f in folders], p0, config, gating)}
        if gm["tau_s"] is None:
            raise NavjaxError(f"the GNSS position innovations of the start are white (lag-1 autocorrelation "
                              f"{gm['acf'][1]:.2f} over {gm['fixes']} fixes): no correlation time to set; "
                              "fit without gnss_gm, or give --gm-tau SECONDS", field="--gm-tau")
        tau = gm["tau_s"]
    else:
        try:
            tau = float(gm_tau)
        except (TypeError, ValueError):
            raise NavjaxError(f"{gm_tau!r} is not 'fit', 'auto' or a number of seconds", field="--gm-tau") from None
        if not (np.isfinite(tau) and tau > 0):
            raise NavjaxError(f"{gm_tau!r}: a correlation time is positive and finite", field="--gm-tau")
        gm = {"mode": "given"}
    gm["tau_s"] = tau
    return p0.replace(gnss__pos_corr_tau_s=jnp.asarray(tau)), [*freeze, "gnss.pos_corr_tau_s"], gm


def _gate(gating: bool):
    from navjax.runner import GATE_PROB

    return GATE_PROB if gating else None
