"""The cheapest sensor specs that meet an outage-drift target (docs/budget.md, "What to buy").

The user prices each spec in a TOML table (:func:`read_costs`)::

    [costs."imu.gyro_arw_deg_per_sqrt_h"]
    per_halving = 120.0   # the price of each halving of the spec (any currency)
    best = 0.02           # the best value on the market (default: the spec / 100)
    worst = 0.3           # the worst one would accept (default: the spec as it is)

With ``u_i = ln(spec_i / spec_i,0)`` (log-spec space, 0 at the sensors as they are), the problem
is::

    minimize   sum_i c_i (-u_i),          c_i = per_halving_i / ln 2     (the price of the purchase)
    subject to sigma_a^2(u) <= T_a^2      (a = horizontal and / or vertical, at the outage end)
               ln(best_i / spec_i,0) <= u_i <= ln(worst_i / spec_i,0)

where sigma^2 is the budget's true outage-end variance (navjax.budget, RMS over the placements)
with the filter told the specs it is given (matched: the sensors' values, scaled, are the
filter's parameters too).

**Majorize-minimize on the budget.**  At ``u_k`` the budget gives each source's term ``a_i``
(its part of the outage-end variance, the filter tuned to ``u_k``).  With the gains held, the
variance at ``u`` is exactly ``M_k(u) = sum_i a_i exp(2 (u_i - u_k,i)) + a_rest`` (a term scales
with its spec squared; ``a_rest``: the sources not priced), and the filter tuned to ``u`` (the
Kalman filter of those noises) does no worse than the held gains, so ``sigma^2(u) <= M_k(u)``,
with equality and the same gradient at ``u_k`` (``2 a_i = d sigma^2 / d u_i``: the budget's
terms are its gradient).  Each step solves the convex problem under ``M_k`` exactly: the KKT
conditions give ``u_i = u_k,i + 1/2 ln(c_i / (2 sum_a lambda_a a_ia))``, clipped to the box, with
the multipliers ``lambda_a >= 0`` found by bisection on the active constraints
(:func:`solve_majorized`).  The budget at the solution starts the next step: every step after the
first is feasible, and the price never rises.  The loop stops when no spec moves by more than
``tol`` in log space.  A target the box cannot meet is reported with the sigmas of the best specs.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navjax.errors import NavjaxError

AXES = ("horizontal", "vertical")
DEFAULT_BEST_FACTOR = 100.0  # best = the spec / this, when the table does not say
MAX_STEPS = 12
TOL = 1e-3  # in ln(spec): 0.1 %


class Price(NamedTuple):
    """One priced spec: the price of a halving, the box [best, worst] of its value and its value
    now (the datasheet units of navjax.params, as the table writes them)."""

    per_halving: float
    best: float
    worst: float
    now: float


class Search(NamedTuple):
    """The result of :func:`search` for one configuration."""

    config: str
    targets: dict  # {"horizontal": T_H [m], "vertical": T_V [m]} (the axes given)
    keys: tuple  # the priced specs
    current: np.ndarray  # (k,) their values now
    chosen: np.ndarray  # (k,) the values to buy
    cost: np.ndarray  # (k,) the price of each change (negative: a saving, a worse spec accepted)
    sigma_now: np.ndarray  # (2,) sigma_H, sigma_V [m] with the sensors as they are
    sigma_chosen: np.ndarray  # (2,) with the chosen specs (the budget's, not the bound's)
    feasible: bool
    steps: int
    converged: bool


def read_costs(path, sensors) -> dict:
    """``{spec key: Price}`` from the TOML table at ``path`` (module docstring); ``sensors``: the
    sensors' parameters (navjax.params.Params), whose values are the specs as they are.  Values are
    in the datasheet units of the parameter files (navjax.params.to_datasheet).  Bad input is one
    NavjaxError naming the file and the key."""
    from navjax import budget as bd
    from navjax import params as prm

    sheet = prm.to_datasheet(sensors)

    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise NavjaxError("no such file", path=str(path)) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise NavjaxError(f"not valid TOML: {e}", path=str(path)) from None
    table = doc.get("costs")
    if not isinstance(table, dict) or not table:
        raise NavjaxError("needs a [costs.\"section.key\"] table per priced spec", path=str(path))
    unknown = set(doc) - {"costs"}
    if unknown:
        raise NavjaxError(f"unknown top-level key {sorted(unknown)[0]!r} (only [costs.*] tables)", path=str(path))
    out = {}
    for key, row in table.items():
        where = f"costs.{key}"
        if key not in bd.SOURCES:
            raise NavjaxError(f"not an error source of the budget (one of navjax.budget.SOURCES, e.g. "
                              f"imu.gyro_arw_deg_per_sqrt_h)", path=str(path), field=where)
        if not isinstance(row, dict):
            raise NavjaxError("must be a table with per_halving [, best, worst]", path=str(path), field=where)
        extra = set(row) - {"per_halving", "best", "worst"}
        if extra:
            raise NavjaxError(f"unknown key {sorted(extra)[0]!r} (per_halving, best, worst)", path=str(path),
                              field=where)
        section, name = key.split(".", 1)
        now = float(sheet[section][name])
        if not now > 0.0:
            raise NavjaxError(f"the sensors' value is {now:g}: a spec of 0 cannot be scaled", path=str(path),
                              field=where)
        vals = {}
        for item, default in (("per_halving", None), ("best", now / DEFAULT_BEST_FACTOR), ("worst", now)):
            v = row.get(item, default)
            if v is None:
                raise NavjaxError("missing per_halving (the price of each halving of the spec)", path=str(path),
                                  field=where)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise NavjaxError(f"{item} must be a positive number, got {v!r}", path=str(path), field=where)
            vals[item] = float(v)
        if not vals["best"] <= now <= vals["worst"]:
            raise NavjaxError(f"needs best <= the sensors' value {now:g} <= worst, got best {vals['best']:g}, "
                              f"worst {vals['worst']:g}", path=str(path), field=where)
        out[key] = Price(now=now, **vals)
    return out


def solve_majorized(a, rest, targets2, c, u_k, lo, hi):
    """The convex step of the module docstring: ``u`` (k,) minimizing ``sum c (-u)`` subject to
    ``sum_i a[i, j] exp(2 (u_i - u_k,i)) + rest[j] <= targets2[j]`` for each constrained axis j
    (``targets2[j]`` inf: none) and ``lo <= u <= hi``.  Returns ``(u, feasible)``; infeasible:
    the best specs ``lo``."""
    a = np.maximum(np.asarray(a, dtype=np.float64), 0.0)  # (k, 2)
    rest, t2 = np.asarray(rest, dtype=np.float64), np.asarray(targets2, dtype=np.float64)
    c, u_k, lo, hi = (np.asarray(x, dtype=np.float64) for x in (c, u_k, lo, hi))
    on = np.isfinite(t2)

    def u_of(lam):
        w = 2.0 * (a @ lam)
        with np.errstate(divide="ignore"):
            step = 0.5 * np.log(c / np.where(w > 0, w, 1.0))
        return np.clip(np.where(w > 0, u_k + step, hi), lo, hi)

    def var(u):
        return (a * np.exp(2.0 * (u - u_k))[:, None]).sum(axis=0) + rest

    if np.any(var(lo)[on] > t2[on]):
        return lo.copy(), False

    def root(f, j):
        """The smallest lam_j >= 0 with f(lam_j) <= t2[j] (f non-increasing in lam_j): bisection
        on ln(lam) over [1e-300, 1e300], to 1e-13 relative."""
        if f(0.0) <= t2[j]:
            return 0.0
        lo_l, hi_l = -690.0, 690.0
        for _ in range(100):
            mid = 0.5 * (lo_l + hi_l)
            if f(math.exp(mid)) > t2[j]:
                lo_l = mid
            else:
                hi_l = mid
        return math.exp(hi_l)

    if on.all():  # both axes: lam_H for each lam_V (inner), lam_V on the vertical (outer; module docstring)
        def inner(lv):
            lh = root(lambda x: var(u_of(np.array([x, lv])))[0], 0)
            return np.array([lh, lv])

        lv = root(lambda x: var(u_of(inner(x)))[1], 1)
        lam = inner(lv)
    else:
        j = int(np.flatnonzero(on)[0])
        e = np.eye(2)[j]
        lam = e * root(lambda x: var(u_of(x * e))[j], j)
    return u_of(lam), True


def _variances(vehicle, p, starts, config, win, keys):
    """The budget at the sensors ``p`` (filter matched): the priced sources' terms (k, 2), the
    rest (2,) and the total (2,), mean over the placements."""
    from navjax import budget as bd

    b = bd.budget(vehicle, p, p, starts, (config,), win)
    terms = b.terms[0].mean(axis=0)  # (m, 2)
    total = b.total[0].mean(axis=0)
    a = np.zeros((len(keys), 2))
    for i, k in enumerate(keys):
        if k in b.sources:
            a[i] = terms[b.sources.index(k)]
    return a, total - a.sum(axis=0), total


def search(vehicle, sensors, starts, config: str, win, prices: dict, targets: dict, max_steps: int = MAX_STEPS,
           tol: float = TOL) -> Search:
    """The cheapest specs of ``prices`` (:func:`read_costs`) for which the budget's sigma at the
    outage end meets ``targets`` ({"horizontal": m, "vertical": m}, one or both) for ``config``
    (module docstring)."""
    import jax.numpy as jnp

    from navjax import budget as bd

    if not targets or set(targets) - set(AXES):
        raise ValueError(f"targets: one or both of {AXES} (metres), got {sorted(targets)}")
    keys = tuple(prices)
    now = np.array([prices[k].now for k in keys])  # datasheet units; the ratios below are unit-free
    si = np.array([float(np.asarray(sensors[bd.field(k)])) for k in keys])
    c = np.array([prices[k].per_halving for k in keys]) / math.log(2.0)
    lo = np.log(np.array([prices[k].best for k in keys]) / now)
    hi = np.log(np.array([prices[k].worst for k in keys]) / now)
    t2 = np.array([targets.get(ax, math.inf) ** 2 for ax in AXES])

    def at(u):
        p = sensors.replace(**{bd.field(k): jnp.asarray(si[i] * math.exp(u[i])) for i, k in enumerate(keys)})
        return _variances(vehicle, p, starts, config, win, keys)

    u = np.zeros(len(keys))
    a, rest, total = at(u)
    sigma_now = np.sqrt(total)
    feasible, converged, steps = bool(np.all(total <= t2 * (1 + 1e-9))), False, 0
    for steps in range(1, max_steps + 1):
        u_new, ok = solve_majorized(a, rest, t2, c, u, lo, hi)
        moved = float(np.max(np.abs(u_new - u))) if len(u) else 0.0
        u = u_new
        a, rest, total = at(u)
        feasible = bool(np.all(total <= t2 * (1 + 1e-9)))
        if not ok and not feasible:  # not even the best specs of the table meet it
            break
        if moved <= tol and feasible:
            converged = True
            break
    chosen = now * np.exp(u)
    return Search(config, dict(targets), keys, now, chosen, -c * u + 0.0, sigma_now, np.sqrt(total), feasible, steps,
                  converged)


def report(s: Search) -> dict:
    """The report's ``spec_search.<config>`` entry."""
    return {
        "targets_m": s.targets,
        "feasible": s.feasible,
        "converged": s.converged,
        "steps": s.steps,
        "total_cost": float(np.sum(s.cost)),
        "sigma_now_m": {"horizontal": float(s.sigma_now[0]), "vertical": float(s.sigma_now[1])},
        "sigma_chosen_m": {"horizontal": float(s.sigma_chosen[0]), "vertical": float(s.sigma_chosen[1])},
        "specs": {k: {"current": float(s.current[i]), "chosen": float(s.chosen[i]),
                      "improvement_factor": float(s.current[i] / s.chosen[i]),
                      "cost": float(s.cost[i])}
                  for i, k in enumerate(s.keys)},
    }


def markdown(entries: dict) -> str:
    """The table of what to buy, per configuration (``entries``: ``spec_search`` of the report)."""
    lines = []
    for config, e in entries.items():
        tgt = ", ".join(f"σ_{ax[0].upper()} ≤ {v:g} m" for ax, v in e["targets_m"].items())
        now, ch = e["sigma_now_m"], e["sigma_chosen_m"]
        head = (f"**What to buy for `{config}` ({tgt} at the outage end): σ_H {now['horizontal']:.3f} → "
                f"{ch['horizontal']:.3f} m, σ_V {now['vertical']:.3f} → {ch['vertical']:.3f} m, price "
                f"{e['total_cost']:.2f}")
        if not e["feasible"]:
            head += "; **not met** even with the best specs of the table"
        lines += [head + "**", "", "| spec | now | buy | better by | price |", "|:---|---:|---:|---:|---:|"]
        for k, r in e["specs"].items():
            lines.append(f"| {k} | {r['current']:.4g} | {r['chosen']:.4g} | {r['improvement_factor']:.2f}× | "
                         f"{r['cost']:.2f} |")
        lines.append("")
    return "\n".join(lines)


__all__ = ["Price", "Search", "read_costs", "solve_majorized", "search", "report", "markdown"]
