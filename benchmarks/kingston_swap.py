"""Which parameter makes the difference?  Two parameter files on one drive's outage protocol, and
the first with each of its values replaced, one at a time, by the second's.

    python benchmarks/kingston_swap.py WORK/drive --span 1500: --base WORK/fitted.toml \
        --other examples/kingston_handset.toml --report swap.json

For each parameter set, the KF-GINS protocol of ``navjax run --outage-protocol kfgins`` (60-s
outages every 180 s after a 180-s settle, shifts 0, 60, 120 s; ``gnss_ins_odo`` by default) and,
per outage, the horizontal error at its end split into an along-track and a cross-track part: the
error's increments over the outage projected on the reference direction of travel at each epoch
and summed (an odometer scale error accumulates along the path, a heading error across it).
Printed and reported: the RMS of the per-outage maximum horizontal error (the Kingston study's
metric) and the RMS of the along-track and cross-track parts; also the autocorrelation of the GNSS
fixes' true north and east errors (against the reference) at lags of 1 to 60 s, which says how far
the white-noise GNSS model of the filter is from the receiver's errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def outage_errors(prep, folder, params, config: str, settle: float = 180.0) -> dict:
    """The protocol's per-outage maximum horizontal error (navjax.metrics.outage_metrics, as
    ``navjax run --outage-protocol kfgins`` pools it) and its along/cross-track split (module
    docstring)."""
    from navjax import earth, metrics, protocols, runner

    t0 = float(prep.epochs.t_end[0])
    mx, along, cross = [], [], []
    for windows in protocols.kfgins(t0, float(folder.drive.t[-1]), settle=settle):
        out = runner.run(prep, params, config, windows).epochs
        t = np.asarray(out.t)
        ref = metrics.interp_truth(folder.truth, t)
        e = np.asarray(metrics.ned_error(np.asarray(out.lla_prior), ref))[:, :2]  # before each GNSS update
        e_post = np.asarray(metrics.ned_error(np.asarray(out.lla), ref))[:, :2]
        ne = np.asarray(earth.lla_to_ned(ref, ref[0]))[:, :2]
        u = np.gradient(ne, t, axis=0)
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-6)
        for (a, b), row in zip(windows, metrics.outage_metrics(out, windows, truth=folder.truth)):
            if not row["valid"]:
                continue
            k = np.flatnonzero((t > a) & (t <= b + 1e-9))
            de = np.diff(np.vstack([e_post[k[0] - 1], e[k]]), axis=0)  # increments from the last fix on
            along.append(float(np.sum(de[:, 0] * u[k, 0] + de[:, 1] * u[k, 1])))
            cross.append(float(np.sum(-de[:, 0] * u[k, 1] + de[:, 1] * u[k, 0])))
            mx.append(row["max_horizontal_error_m"])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {"outages": len(mx), "rms_max_horizontal_m": rms(mx), "rms_along_track_m": rms(along),
            "rms_cross_track_m": rms(cross), "mean_along_track_m": float(np.mean(along))}


def gnss_error_autocorrelation(folder, lags=(1, 2, 5, 10, 30, 60)) -> dict:
    """Autocorrelation of the fixes' true N and E errors at ``lags`` seconds, and their standard
    deviation (1-Hz fixes; pairs whose time difference is not the lag are left out, and so are
    the outliers, fixes more than 20 m off, which the gate rejects)."""
    from navjax import earth, metrics

    d = folder.drive
    g = np.flatnonzero(d.gnss_mask)
    t = d.t[g] - d.gnss_dt[g]
    ref = metrics.interp_truth(folder.truth, t)
    e = np.asarray(earth.dlla_to_ned(d.gnss_lla[g] - ref, ref))[:, :2]
    ok = np.all(np.isfinite(e), axis=1) & (np.hypot(e[:, 0], e[:, 1]) < 20.0)
    e, t = e[ok] - e[ok].mean(axis=0), t[ok]
    ts = np.round(t).astype(int)
    index = {v: i for i, v in enumerate(ts)}
    out = {"fixes": int(ok.sum()), "std_ne_m": [float(x) for x in e.std(axis=0)]}
    for lag in lags:
        pairs = np.array([(i, index[v + lag]) for i, v in enumerate(ts) if v + lag in index])
        a, b = e[pairs[:, 0]], e[pairs[:, 1]]
        out[f"lag_{lag}_s"] = [float(np.corrcoef(a[:, k], b[:, k])[0, 1]) for k in range(2)]
    return out


def differing_keys(base: dict, other: dict) -> list[tuple[str, str]]:
    return [(s, k) for s in base for k in base[s]
            if k in other.get(s, {}) and not np.isclose(base[s][k], other[s][k], rtol=1e-9, atol=0.0)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drive", type=Path)
    ap.add_argument("--span", default=None, help="START:END as in navjax run (e.g. 1500:)")
    ap.add_argument("--base", required=True, help="parameter file (or 'paper') whose values are swapped")
    ap.add_argument("--other", required=True, help="parameter file (or 'paper') the swapped values come from")
    ap.add_argument("--config", default="gnss_ins_odo")
    ap.add_argument("--report", type=Path, required=True)
    a = ap.parse_args(argv)

    from navjax import params as prm
    from navjax import runner
    from navjax.report import write_report
    from navjax import compilecache
    from navjax.io import read_drive
    from navjax.io.crop import crop

    compilecache.enable()
    folder = read_drive(a.drive)
    if a.span:
        lo, hi = (float(x) if x else None for x in a.span.split(":"))
        folder = crop(folder, lo, hi)
    prep = runner.prepare(folder)
    base, other = prm.to_datasheet(prm.load(a.base)), prm.to_datasheet(prm.load(a.other))
    variants = {"base": base, "other": other}
    for s, k in differing_keys(base, other):
        v = json.loads(json.dumps(base))
        v[s][k] = other[s][k]
        variants[f"base, {s}.{k} = {other[s][k]:.4g} (was {base[s][k]:.4g})"] = v
    acf = gnss_error_autocorrelation(folder)
    print("GNSS true-error autocorrelation (N, E): " + ", ".join(
        f"{k[4:]} {v[0]:.2f}/{v[1]:.2f}" for k, v in acf.items() if k.startswith("lag_")), flush=True)
    rows, t0 = {}, time.perf_counter()
    for name, ds in variants.items():
        rows[name] = outage_errors(prep, folder, prm.from_datasheet(ds), a.config)
        r = rows[name]
        print(f"{r['rms_max_horizontal_m']:6.2f} m  along {r['rms_along_track_m']:5.2f}  cross "
              f"{r['rms_cross_track_m']:5.2f}  {name}", flush=True)
    write_report(a.report, {"drive": str(a.drive), "span": a.span, "config": a.config, "base": a.base,
                            "other": a.other, "gnss_error_autocorrelation": acf, "variants": rows, "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
