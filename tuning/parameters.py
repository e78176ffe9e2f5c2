"""Fitted parameters: a subset of navjax.params, in log coordinates, with optional priors.

Every fitted parameter but a signed one (:data:`navjax.params.SIGNED`: a lever arm) is positive,
so its coordinate is ``u = ln(value_SI)``; a signed key's coordinate is its SI value.  It is kept inside
the physical range of its key (:data:`navjax.params.BOUNDS`, in ``u``: ``FitSpec.lower/upper``):
every optimizer of :mod:`tuning.optimize` projects (clips) its steps into that box, and
:func:`bound_flags` says which fitted values ended on a bound or moved more than 30x.
A log-normal prior centred on the datasheet value ``c`` with log-standard-deviation ``s`` is a
Gaussian on ``u``: ``log p(u) = -1/2 ((u - ln c) / s)^2 - ln(s sqrt(2 pi))``.  With priors the fit
is a MAP estimate, without them maximum likelihood.  Reports give the standard error of ``u``,
i.e. of the natural log of the parameter (0.1 means about +-10 %), or of a signed key's SI value.
"""

from __future__ import annotations

from typing import NamedTuple

import math

import jax.numpy as jnp
import numpy as np

from navjax.errors import NavjaxError
from navjax.inputs import configuration
from navjax.params import FIELDS, OPTIONAL_STATES, SIGNED, Params, bounds_si

# What `navjax fit` estimates by default: the noise densities and sigmas (Q and R) and the
# priors of the odometer/barometer random constants.  Keys are "section__key" of navjax.params.
NOISE = (
    "imu__gyro_arw_deg_per_sqrt_h",
    "imu__accel_vrw_m_per_s_per_sqrt_h",
    "imu__gyro_bias_rw_deg_per_h_per_sqrt_h",
    "imu__accel_bias_rw_mg_per_sqrt_h",
    "gnss__pos_sigma_h_m",
    "gnss__pos_sigma_v_m",
    "gnss__vel_sigma_m_per_s",
    "gnss__vel_sigma_v_m_per_s",  # fitted when nonzero (0: the vertical takes the horizontal sigma)
    "odometer__speed_sigma_m_per_s",
    "odometer__nhc_sigma_m_per_s",
    "barometer__height_sigma_m",
    # the optional Gauss-Markov GNSS error (navjax.states.Layout.gnss_gm): fitted when it is on
    "gnss__pos_corr_sigma_m",
    "gnss__pos_corr_tau_s",
    "gnss__pos_jump_sigma_m",
    "gnss__pos_jump_prob",
    # the GNSS velocity's outlier hypothesis (Layout.gnss_vel_outliers): fitted when it is on
    "gnss__vel_outlier_sigma_m_per_s",
    "gnss__vel_outlier_prob",
    # the odometer/NHC noise that grows with the dynamics (navjax.measurements.odometer_dynamics_cov)
    "odometer__lever_sigma_m",
    "odometer__slip_sigma_s",
    "odometer__speed_accel_sigma_s",
)
PRIORS = (
    "odometer__scale_factor_error",
    "odometer__yaw_misalignment_deg",
    "odometer__pitch_misalignment_deg",
    "barometer__scale_factor_error",
    # the optional IMU scale-factor states (Layout.imu_scale): their prior sigma, when they are on
    "imu__gyro_scale_factor_ppm",
    "imu__accel_scale_factor_ppm",
)
DEFAULT = NOISE + PRIORS


def keys_for_states(names, keys=DEFAULT) -> tuple:
    """``keys`` plus the signed keys of the optional blocks ``names`` (a lever arm starts at 0,
    where the positive keys' rule "fitted when nonzero" cannot see that it was asked for)."""
    extra = tuple(k for n in names for k in OPTIONAL_STATES.get(n, {}) if k in SIGNED and k not in keys)
    return tuple(keys) + extra


def is_signed(spec: "FitSpec") -> np.ndarray:
    """(n,) bool: which of the spec's coordinates are SI values (signed keys), not logs."""
    return np.array([k in SIGNED for k in spec.keys], dtype=bool)


# a key that means something only while another is on (nonzero): fitted only then
_NEEDS = {"gnss__pos_corr_tau_s": ("gnss__pos_corr_sigma_m",),
          "gnss__pos_jump_sigma_m": ("gnss__pos_corr_sigma_m",),
          "gnss__pos_jump_prob": ("gnss__pos_corr_sigma_m", "gnss__pos_jump_sigma_m"),
          "gnss__vel_outlier_sigma_m_per_s": ("gnss__vel_outlier_prob",),
          "gnss__vel_outlier_prob": ("gnss__vel_outlier_sigma_m_per_s",)}


class FitSpec(NamedTuple):
    """What is fitted: keys, the log-normal prior (centre in SI, sigma of ln) of each, and the
    physical range of each in ln (None: unbounded)."""

    keys: tuple  # fitted "section__key" names
    prior_center: jnp.ndarray  # (n,) SI; ignored where prior_sigma is inf
    prior_sigma: jnp.ndarray  # (n,) sigma of ln(value); inf = no prior
    lower: np.ndarray | None = None  # (n,) ln of the lower bound (SI)
    upper: np.ndarray | None = None  # (n,) ln of the upper bound (SI)


def parse_key(text: str) -> str:
    """``section.key`` or ``section__key`` or the bare key name -> the "section__key" field."""
    t = text.strip().replace(".", "__")
    if t in FIELDS:
        return t
    hits = [f for f in FIELDS if f.split("__", 1)[1] == t]
    if len(hits) == 1:
        return hits[0]
    raise NavjaxError(f"unknown parameter {text!r} (use section.key, e.g. gnss.pos_sigma_h_m)", field="--freeze")


def make_spec(config: str, init: Params, *, keys=DEFAULT, freeze=(), prior_sigma=None, prior_center=None,
              bounded: bool = True) -> FitSpec:
    """Fitted keys usable by ``config``, minus ``freeze``; priors centred on ``prior_center``
    (default: the initial values) with log-sigma ``prior_sigma`` (None: maximum likelihood);
    each key bounded by its physical range (``bounded=False``: unbounded)."""
    frozen = {parse_key(k) for k in freeze}
    uses = tuple(f"{section}__" for section in configuration(config).sections)  # the keys it can see at all
    ks = tuple(k for k in keys if k not in frozen and k.startswith(uses) and (k in SIGNED or float(init[k]) > 0)
               and all(float(init[n]) > 0 for n in _NEEDS.get(k, ())))
    if not ks:
        raise NavjaxError("nothing left to fit (every parameter is frozen or unused by this configuration)", field="--freeze")
    center = prior_center if prior_center is not None else init
    c = jnp.array([float(center[k]) for k in ks])
    s = jnp.full(len(ks), jnp.inf if prior_sigma is None else float(prior_sigma))
    if not bounded:
        return FitSpec(ks, c, s)
    lo, hi = np.array([_coord(k, np.array(bounds_si(k))) for k in ks]).T
    return FitSpec(ks, c, s, lo, hi)


def _coord(key, value):
    """The fit's coordinate of ``value`` (SI) of ``key``: ln, or the value itself if signed."""
    return value if key in SIGNED else np.log(value)


def bounds(spec: FitSpec):
    """``(lower, upper)`` arrays of ln-bounds (+-inf where the spec has none)."""
    n = len(spec.keys)
    lo = np.full(n, -np.inf) if spec.lower is None else np.asarray(spec.lower, dtype=np.float64)
    hi = np.full(n, np.inf) if spec.upper is None else np.asarray(spec.upper, dtype=np.float64)
    return lo, hi


def project(u, spec: FitSpec) -> np.ndarray:
    """``u`` clipped into the spec's ln-bounds."""
    lo, hi = bounds(spec)
    return np.clip(np.asarray(u, dtype=np.float64), lo, hi)


def subset(spec: FitSpec, idx) -> FitSpec:
    """The spec of the keys ``idx`` (indices into ``spec.keys``) only."""
    idx = np.asarray(idx, dtype=int)
    pick = lambda a: None if a is None else a[idx]  # noqa: E731
    return FitSpec(tuple(spec.keys[i] for i in idx), spec.prior_center[idx], spec.prior_sigma[idx],
                   pick(spec.lower), pick(spec.upper))


ON_BOUND_TOL = 1e-6  # in ln: a value this close to a bound is on it
MOVED_FACTOR = 30.0


def bound_flags(u, u_start, spec: FitSpec) -> dict:
    """Per fitted key ("section.key"): ``on_bound`` (within 1e-6 in ln of a bound), ``bound``
    ("lower", "upper" or None), ``moved_over_30x`` (``|ln(final / start)| > ln 30``) and
    ``factor`` (final / start)."""
    u, u_start = np.asarray(u, dtype=np.float64), np.asarray(u_start, dtype=np.float64)
    lo, hi = bounds(spec)
    out = {}
    for i, k in enumerate(spec.keys):
        side = ("lower" if abs(u[i] - lo[i]) <= ON_BOUND_TOL else
                "upper" if abs(u[i] - hi[i]) <= ON_BOUND_TOL else None)
        signed = k in SIGNED  # a lever arm: no factor (it may start at 0 or change sign)
        out[k.replace("__", ".")] = {
            "on_bound": side is not None,
            "bound": side,
            "moved_over_30x": False if signed else bool(abs(u[i] - u_start[i]) > math.log(MOVED_FACTOR)),
            "factor": None if signed else float(np.exp(u[i] - u_start[i])),
        }
    return out


def to_unconstrained(p: Params, spec: FitSpec) -> jnp.ndarray:
    return jnp.array([p[k] if k in SIGNED else jnp.log(p[k]) for k in spec.keys])


def from_unconstrained(u, base: Params, spec: FitSpec) -> Params:
    return base.replace(**{k: u[i] if k in SIGNED else jnp.exp(u[i]) for i, k in enumerate(spec.keys)})


def values(u, spec: FitSpec) -> np.ndarray:
    """(n,) the SI values of the coordinates ``u``."""
    u = np.asarray(u, dtype=np.float64)
    return np.where(is_signed(spec), u, np.exp(u))


def log_prior(u, spec: FitSpec):
    """Sum of the Gaussian log-densities of u (constant terms included); 0 without priors (a
    signed key's prior is Gaussian on its value, with ``prior_sigma`` in SI)."""
    has = jnp.isfinite(spec.prior_sigma)
    s = jnp.where(has, spec.prior_sigma, 1.0)
    signed = jnp.asarray(is_signed(spec))
    c = jnp.where(signed, spec.prior_center, jnp.log(jnp.where(signed, 1.0, spec.prior_center)))
    r = (u - c) / s
    lp = -0.5 * r**2 - jnp.log(s * jnp.sqrt(2.0 * jnp.pi))
    return jnp.sum(jnp.where(has, lp, 0.0))
