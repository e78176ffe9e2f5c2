"""Fitting the Gauss-Markov GNSS error (issue 12): on a drive whose fixes wander (sigma 2 m,
tau 20 s, plus 0.5 m white), the correlated fit recovers sigma and tau and its outage error
matches the oracle's, where the white-only fit falls short (benchmarks/gnss_gm_study.py)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "gnss_gm_study", Path(__file__).resolve().parents[1] / "benchmarks" / "gnss_gm_study.py")
study = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(study)


def _check(rep, recovery=0.20):
    rec = rep["recovery"]
    assert abs(rec["pos_corr_sigma_m"]) <= recovery, rep["fits"]["gm"]
    assert abs(rec["pos_corr_tau_s"]) <= recovery, rep["fits"]["gm"]
    assert abs(rep["mc"]["gm_over_oracle"] - 1.0) <= 0.10, rep["mc"]
    # the correlated model explains the fixes far better than white noise does
    assert rep["fits"]["gm"]["log_likelihood"] > rep["fits"]["white"]["log_likelihood"] + 100.0


def test_gm_fit_fast(tmp_path):
    """The fast version: 30 minutes, only the GNSS keys fitted (the rest at the truth), 60 paired
    runs.  Seed 1; measured on seeds 0, 1, 2 (benchmarks/gnss_gm_study.py --fit-keys gnss): sigma
    -12 / +3 / +1 %, tau -24 / -3 / +3 %: seed 0's drive lands 2.7 of its standard errors low on
    tau (the slow test runs all three).  Only the gm fit goes through the Monte Carlo (beside the
    oracle): the white fit's is not checked here."""
    rep = study.run(duration=1800.0, seed=1, mc_runs=60, outage=60, fit_keys="gnss", workdir=tmp_path,
                    mc_fits=("gm",))
    assert set(rep["mc"]) == {"oracle", "gm", "gm_over_oracle"}
    _check(rep)


@pytest.mark.slow
def test_gm_fit_full(tmp_path):
    """The issue's study on three drives: 30 minutes each, every default key fitted from the
    datasheet, 200 paired runs; sigma and tau within 20 % on the median drive and within 3 of each
    fit's own standard errors on every drive."""
    reps = [study.run(duration=1800.0, seed=s, mc_runs=200 if s == 0 else 0, outage=60, fit_keys="default",
                      workdir=tmp_path / f"s{s}") for s in range(3)]
    for key in ("pos_corr_sigma_m", "pos_corr_tau_s"):
        errs = sorted(r["recovery"][key] for r in reps)
        assert abs(errs[1]) <= 0.20, errs
        for r in reps:
            se = r["fits"]["gm"]["std_errors_ln"][key]
            assert abs(np.log1p(r["recovery"][key])) <= 3 * se, (key, r["recovery"], se)
    mc = reps[0]["mc"]
    assert abs(mc["gm_over_oracle"] - 1.0) <= 0.10, mc
    # the white-only fit's gap to the oracle is reported beside it (and it is a gap)
    assert mc["white_over_oracle"] > mc["gm_over_oracle"]
