"""The error budget's report (navjax.budget): per configuration the true and predicted outage-end
sigma, each source's term and share, the sensitivities; and its markdown tables.

``navjax budget`` writes it with its command line and timings; :func:`library_report` is the same
keys for a budget computed in a notebook or a script.
"""

from __future__ import annotations


def configs_report(b, sens) -> dict:
    """``configs.<name>`` of the report: :func:`navjax.budget.summary` with every source listed and
    the sensitivities (``sens``: navjax.budget.sensitivities's (keys, {config: (2, k)}), or None)."""
    from navjax import budget as bd

    configs = bd.summary(b)
    for name, c in configs.items():
        for s in bd.SOURCES:  # every source is listed; those with a true value of 0 add nothing
            c["terms"].setdefault(s, {"horizontal_variance_m2": 0.0, "vertical_variance_m2": 0.0,
                                      "horizontal_share": 0.0, "vertical_share": 0.0})
        c["terms"] = {s: c["terms"][s] for s in bd.SOURCES}
        sh, sv = c["horizontal_sigma_m"], c["vertical_sigma_m"]
        out = {}
        keys = sens[0] if sens is not None else b.sources
        for i, k in enumerate(keys):
            t = c["terms"][k]
            row = {}
            if sens is not None:
                J = sens[1][name]
                row = {"d_horizontal_sigma_d_ln": float(J[0, i]), "d_vertical_sigma_d_ln": float(J[1, i])}
            # with the filter fixed, sigma^2 is linear in spec^2: d sigma / d ln spec = term / sigma
            row["d_horizontal_sigma_d_ln_fixed_filter"] = t["horizontal_variance_m2"] / sh if sh > 0 else 0.0
            row["d_vertical_sigma_d_ln_fixed_filter"] = t["vertical_variance_m2"] / sv if sv > 0 else 0.0
            out[k] = row
        c["sensitivities"] = out
        c["placements"] = int(b.total.shape[1])
    return configs


def library_report(b, sens, outage_length_s: int, placement: str = "curve") -> dict:
    """The part of the report that :func:`markdown` and navjax.plots.budget_overview read, for a
    budget computed with the library (notebooks, scripts)."""
    from navjax import budget as bd

    return {"configs": configs_report(b, sens), "sources": list(bd.SOURCES), "outage_length_s": outage_length_s,
            "placement": {"kind": placement, "count": int(b.total.shape[1])}}


def markdown(report: dict, top: int = 6) -> str:
    """Two tables: the sigmas per configuration, and the share of each source in the horizontal
    (and vertical) outage-end variance (sources above 0.5 % in some configuration)."""
    cfg = report["configs"]
    L, n = report["outage_length_s"], next(iter(cfg.values()))["placements"]
    lines = [f"**{L}-s GNSS outage, {n} {report['placement']['kind']} placements: true and predicted σ at the "
             f"outage end (RMS over the placements)**", "",
             "| configuration | σ_H true [m] | σ_H predicted [m] | σ_V true [m] | σ_V predicted [m] "
             "| largest sources of σ_H² |",
             "|:---|---:|---:|---:|---:|:---|"]
    for name, c in cfg.items():
        big = sorted(c["terms"].items(), key=lambda kv: -kv[1]["horizontal_share"])[:3]
        lines.append(f"| {name} | {c['horizontal_sigma_m']:.3f} | {c['predicted_horizontal_sigma_m']:.3f} | "
                     f"{c['vertical_sigma_m']:.3f} | {c['predicted_vertical_sigma_m']:.3f} | "
                     + ", ".join(f"{k} {100 * v['horizontal_share']:.0f} %" for k, v in big) + " |")
    lines += ["", "**Share of each source in the outage-end variance, horizontal / vertical [%]**", "",
              "| source | " + " | ".join(cfg) + " |", "|:---|" + "---:|" * len(cfg)]
    for s in report["sources"]:
        shares = [(c["terms"][s]["horizontal_share"], c["terms"][s]["vertical_share"]) for c in cfg.values()]
        if max(max(a, b) for a, b in shares) < 0.005:
            continue
        lines.append(f"| {s} | " + " | ".join(f"{100 * a:.1f} / {100 * b:.1f}" for a, b in shares) + " |")
    has_sens = any("d_horizontal_sigma_d_ln" in r for c in cfg.values() for r in c["sensitivities"].values())
    key = "d_horizontal_sigma_d_ln" if has_sens else "d_horizontal_sigma_d_ln_fixed_filter"
    lines += ["", f"**Sensitivity d σ_H / d ln(spec) [m] ({'filter retuned' if has_sens else 'filter fixed'}); "
              "halving a spec changes σ_H by about −0.69 × this**", "",
              "| spec | " + " | ".join(cfg) + " |", "|:---|" + "---:|" * len(cfg)]
    keys = next(iter(cfg.values()))["sensitivities"].keys()
    ranked = sorted(keys, key=lambda k: -max(abs(c["sensitivities"][k].get(key, 0.0)) for c in cfg.values()))
    for k in ranked[:top * 2]:
        lines.append(f"| {k} | " + " | ".join(f"{c['sensitivities'][k].get(key, 0.0):.4f}" for c in cfg.values())
                     + " |")
    return "\n".join(lines) + "\n"
