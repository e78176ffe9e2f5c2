"""Correlated GNSS errors on a simulated drive: the white-only fit against the Gauss-Markov fit.

    python benchmarks/gnss_gm_study.py --duration 1800 --mc-runs 200 --report gm_study.json

The true sensors are the datasheet (paper) ones except the GNSS position error: white 0.5 m per
axis plus a first-order Gauss-Markov error of sigma 2 m and tau 20 s (the kind of wander the
real Kingston fixes show, docs/kingston.md).  One campus drive of ``--duration`` seconds is
simulated with them and fitted twice from the datasheet values (``full``, Fisher scoring):

- **white**: the seed's model (no correlated state), as every fit before the Gauss-Markov block;
- **gm**: ``--states gnss_gm`` (start sigma 1 m, tau 60 s), which also fits sigma and tau;
- **gm_auto** (``--gm-tau-auto``): the same with tau held at the correlation time of the white
  start's GNSS position innovations (``navjax fit --gm-tau auto``, tuning/whiteness.py).

Each fitted file and the true one (oracle) then go through the same paired
``navjax montecarlo --sensors TRUE --params P --runs N --configs full --outage-length 60``, and
the report gives the RMS horizontal and height errors at the outage end, each fit's ratio to the
oracle, and the recovered sigma and tau.  ``--fit-keys gnss`` fits only the GNSS keys (the other
parameters at their true values: the fast version of the test suite).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

TRUE_GNSS = {"pos_sigma_h_m": 0.5, "pos_sigma_v_m": 0.5, "pos_corr_sigma_m": 2.0, "pos_corr_tau_s": 20.0}
GNSS_KEYS = ("gnss__pos_sigma_h_m", "gnss__pos_sigma_v_m", "gnss__vel_sigma_m_per_s",
             "gnss__pos_corr_sigma_m", "gnss__pos_corr_tau_s")


def true_params():
    from navjax import params as prm

    return prm.from_datasheet({"gnss": dict(TRUE_GNSS)})


def _mc(sensors, params, runs, outage, workdir: Path, name: str) -> dict:
    from navjax.cli import main as navjax

    rep = workdir / f"mc_{name}.json"
    args = ["montecarlo", "--sensors", str(sensors), "--params", str(params), "--runs", str(runs), "--configs", "full",
            "--outage-length", str(outage), "--seed", "7", "--report", str(rep)]
    print("navjax " + " ".join(args), file=sys.stderr, flush=True)
    if navjax(args) != 0:
        raise SystemExit(f"navjax montecarlo failed for {name}")
    r = json.loads(rep.read_text())["configs"]["full"]
    return {"horizontal_rms_m": r["horizontal_error_m"]["rms"], "vertical_rms_m": r["vertical_error_m"]["rms"],
            "predicted_horizontal_sigma_m": r["predicted_horizontal_sigma_m"], "runs": r["runs"]}


def run(duration=1800.0, seed=0, mc_runs=200, outage=60, fit_keys="default", steps=30, workdir=None,
        config="full", gm_tau_auto=False, mc_fits=None) -> dict:
    """The study's report (module docstring); ``mc_fits``: the fits that go through the Monte
    Carlo beside the oracle (default: all)."""
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import read_drive, write_drive
    from tuning import optimize as fm
    from tuning.fitting import fit_drives

    work = Path(workdir or tempfile.mkdtemp())
    work.mkdir(parents=True, exist_ok=True)
    truth = true_params()
    d = sim.simulate(sim.profiles.get("campus"), truth, jax.random.PRNGKey(300 + seed), duration_s=duration)
    a = sim.to_folder_arrays(d)
    cfg = a.pop("config")
    write_drive(work / "drive", config=cfg, **a)
    folder = read_drive(work / "drive")
    if fit_keys == "gnss":  # the other parameters at their true values
        base = prm.from_datasheet({**prm.to_datasheet(truth), "gnss": prm.to_datasheet(prm.paper())["gnss"]})
        keys = GNSS_KEYS
    else:
        base, keys = prm.paper(), None
    inits = {"white": base.replace(gnss__pos_corr_sigma_m=jax.numpy.asarray(0.0)),
             "gm": prm.with_states(base.replace(gnss__pos_corr_sigma_m=jax.numpy.asarray(0.0)), ["gnss_gm"])}
    truth_file = work / "truth.toml"
    prm.dump(truth, truth_file)
    rep = {"duration_s": duration, "seed": seed, "true_gnss": TRUE_GNSS, "fit_keys": fit_keys, "fits": {}, "mc": {}}
    if gm_tau_auto:
        inits["gm_auto"] = inits["gm"]
    for name, init in inits.items():
        if name == "gm_auto":  # the same fit through tuning.api.fit, which holds tau (gm_tau="auto")
            from tuning import api

            f = api.fit([folder], init, config, keys=keys, optimizer="fisher", steps=steps, gm_tau="auto",
                        keep_unidentifiable=True)
            fitted, fr = f.params, f.report()
        else:
            fitted, fr, _ = fit_drives([folder], init, config, keys=keys, gating=0.9999,
                                       options=fm.Options(optimizer="fisher", steps=steps))
        prm.dump(fitted, work / f"{name}.toml")
        g = fr["params"]["gnss"]
        rep["fits"][name] = {"gnss": {k: g[k] for k in TRUE_GNSS}, "std_errors_ln": fr["std_errors"].get("gnss"),
                             "iterations": fr["iterations"],
                             "converged": fr["converged"], "unidentifiable": fr["unidentifiable"],
                             "log_likelihood": fr["log_likelihood"], "wall_s": fr["wall_s"]}
        print(json.dumps({name: rep["fits"][name]}), file=sys.stderr, flush=True)
    gm = rep["fits"]["gm"]["gnss"]
    rep["recovery"] = {k: gm[k] / TRUE_GNSS[k] - 1.0 for k in ("pos_corr_sigma_m", "pos_corr_tau_s")}
    if mc_runs:
        fits = [n for n in inits if mc_fits is None or n in mc_fits]
        for name, params in (("oracle", truth_file), *((n, work / f"{n}.toml") for n in fits)):
            rep["mc"][name] = _mc(truth_file, params, mc_runs, outage, work, name)
        for name in fits:
            rep["mc"][f"{name}_over_oracle"] = rep["mc"][name]["horizontal_rms_m"] / rep["mc"]["oracle"]["horizontal_rms_m"]
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mc-runs", type=int, default=200)
    ap.add_argument("--outage", type=int, default=60, help="outage length [s]")
    ap.add_argument("--fit-keys", choices=("default", "gnss"), default="default")
    ap.add_argument("--config", default="full", help="the fitted configuration")
    ap.add_argument("--gm-tau-auto", action="store_true", help="also the gm fit with tau held at the innovations' time")
    ap.add_argument("--work", type=Path)
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    from navjax import compilecache

    compilecache.enable()
    rep = run(a.duration, a.seed, a.mc_runs, a.outage, a.fit_keys, workdir=a.work, config=a.config,
              gm_tau_auto=a.gm_tau_auto)
    from navjax.report import strict_json, write_report

    if a.report:
        write_report(a.report, rep)
    print(strict_json(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
