"""How well the innovations tell the GNSS error's correlation time (tuning/whiteness.py, docs/whiteness.md).

    python benchmarks/gnss_tau_study.py [--report tau.json]                       # simulated drives
    python benchmarks/gnss_tau_study.py --drive W/drive --span :1500 --init paper examples/kingston_handset.toml

Simulated: 900-s campus drives with the paper sensors except the GNSS position error, Gauss-Markov
of sigma 2 m and correlation time tau (0: white) plus 0.5 m white, two seeds each.  For each
drive, the correlation time of the GNSS position innovations of the paper's white model
(``whiteness.gnss_correlation``: what ``navjax fit --gm-tau auto`` holds) beside the correlation
time of the fixes' own error against the truth (the same estimator on ``fix - truth``, N/E/D
averaged).  ``--drive``: the same two figures for a real drive with ``truth.nav``, for each
``--init`` parameter set.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def error_tau(folder, max_lag: int = 60) -> dict:
    """Correlation time of the fixes' NED error against the reference (1-s grid of fix times)."""
    from navjax import earth
    from tuning import whiteness

    d, tr = folder.drive, folder.truth
    g = np.flatnonzero(d.gnss_mask)
    t = d.t[g] - d.gnss_dt[g]
    ref = np.column_stack([np.interp(t, tr.t, tr.lla[:, k]) for k in range(3)])
    e = np.asarray(earth.dlla_to_ned(d.gnss_lla[g] - ref, ref))
    dt = float(np.median(np.diff(t)))
    k = np.round((t - t[0]) / dt).astype(int)
    present = np.zeros(k[-1] + 1, dtype=bool)
    present[k] = True
    acfs = []
    for ax in range(3):
        x = np.zeros(present.size)
        x[k] = e[:, ax]
        acfs.append(whiteness.autocorrelation(x, present, max_lag))
    acf = np.mean(acfs, axis=0)
    return {"tau_s": whiteness.correlation_time(acf, dt), "acf": np.round(acf, 3).tolist()}


def innovation_tau(folder, params, config: str) -> dict:
    from navjax import runner
    from tuning import whiteness

    r = whiteness.gnss_correlation([runner.prepare(folder)], params, config, runner.GATE_PROB)
    return {"tau_s": r["tau_s"], "acf": np.round(r["acf"], 3).tolist(), "fixes": r["fixes"]}


def simulated(taus=(0.0, 5.0, 20.0, 60.0), seeds=(0, 1), duration=900.0) -> list:
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import read_drive, write_drive

    root = Path(tempfile.mkdtemp())
    rows = []
    for tau in taus:
        for seed in seeds:
            gnss = {"pos_sigma_h_m": 0.5, "pos_sigma_v_m": 0.5, "pos_corr_sigma_m": 2.0 if tau else 0.0,
                    "pos_corr_tau_s": tau or 60.0}
            d = sim.simulate(sim.profiles.get("campus"), prm.from_datasheet({"gnss": gnss}), jax.random.PRNGKey(seed),
                             duration_s=duration)
            a = sim.to_folder_arrays(d)
            cfg = a.pop("config")
            write_drive(root / f"tau{tau:g}_s{seed}", config=cfg, **a)
            folder = read_drive(root / f"tau{tau:g}_s{seed}")
            row = {"true_tau_s": tau, "seed": seed, "innovations": innovation_tau(folder, prm.paper(), "full"),
                   "error": error_tau(folder)}
            print(f"tau {tau:5.1f} seed {seed}: innovations {_s(row['innovations']['tau_s'], row['innovations']['acf'])}, "
                  f"error vs truth {_s(row['error']['tau_s'], row['error']['acf'])}", file=sys.stderr, flush=True)
            rows.append(row)
    return rows


def real(drive: Path, span: str | None, inits, config: str) -> dict:
    from navjax import params as prm
    from navjax.io import read_drive
    from navjax.io.crop import apply_span

    folder = read_drive(drive)
    folder = apply_span(folder, span) if span else folder
    out = {"drive": str(drive), "span": span, "config": config,
           "error": error_tau(folder) if folder.truth is not None else None, "innovations": {}}
    for init in inits:
        out["innovations"][init] = innovation_tau(folder, prm.load(init), config)
        inn = out["innovations"][init]
        print(f"{init}: innovations {_s(inn['tau_s'], inn['acf'])}", file=sys.stderr, flush=True)
    if out["error"]:
        print(f"error vs truth {_s(out['error']['tau_s'], out['error']['acf'])}", file=sys.stderr)
    return out


LAGS = (1, 2, 5, 10, 20, 30)  # the lags printed [epochs = s at 1 Hz]


def _s(tau, acf=None):
    text = "white" if tau is None else f"{tau:.2f} s"
    if acf is not None:
        text += " (acf at " + ", ".join(f"{k}: {acf[k]:.2f}" for k in LAGS if k < len(acf)) + ")"
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", type=Path, help="a real drive folder (with truth.nav for the error's own time)")
    ap.add_argument("--span", help="its span, as navjax fit --span")
    ap.add_argument("--init", nargs="+", default=["paper"], help="parameter sets whose innovations are read")
    ap.add_argument("--config", default="gnss_ins_odo")
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    rep = real(a.drive, a.span, a.init, a.config) if a.drive else {"simulated": simulated()}
    if a.report:
        from navjax.report import write_report

        write_report(a.report, rep)
    return 0


if __name__ == "__main__":
    sys.exit(main())
