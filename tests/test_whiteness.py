"""The innovations' autocorrelation and the GNSS correlation time read from it (tuning/whiteness.py),
and ``navjax fit --gm-tau`` that holds the Gauss-Markov correlation time at it (issue 12)."""

import json

import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import params as prm
from navjax import runner
from navjax.cli import main
from tuning import whiteness


def test_autocorrelation_of_an_ar1_series_with_gaps():
    """An AR(1) series x_k = phi x_(k-1) + w_k has the autocorrelation phi^L; a third of its values
    missing at random leaves the estimate on it (pairs where both are present)."""
    rng = np.random.default_rng(0)
    n, phi = 40000, 0.8
    w = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = w[0]
    for k in range(1, n):
        x[k] = phi * x[k - 1] + np.sqrt(1 - phi**2) * w[k]
    present = rng.random(n) > 1 / 3
    acf = whiteness.autocorrelation(x + 5.0, present, 10)  # about the mean: the offset does not matter
    np.testing.assert_allclose(acf, phi ** np.arange(11), atol=0.03)
    assert acf[0] == pytest.approx(1.0)
    white = whiteness.autocorrelation(w, present, 5)
    assert np.all(np.abs(white[1:]) < 0.03)


@pytest.mark.parametrize("tau", [0.6, 1.0, 3.3, 8.0, 25.0])
def test_correlation_time_of_an_exponential_is_its_tau(tau):
    """exp(-lag / tau) sampled at 1 s gives tau back (log-linear between the lags around 1/e is
    exact for an exponential; below one lag, -dt / ln acf[1])."""
    dt = 1.0
    lags = np.arange(61) * dt
    assert whiteness.correlation_time(np.exp(-lags / tau), dt) == pytest.approx(tau, rel=1e-12)
    assert whiteness.correlation_time(np.exp(-lags / tau), 0.5) == pytest.approx(tau / 2, rel=1e-12)


def test_correlation_time_is_none_where_there_is_none():
    assert whiteness.correlation_time([1.0, -0.02, 0.01, 0.0], 1.0) is None  # white
    assert whiteness.correlation_time([1.0, 0.9, 0.8, 0.7], 1.0) is None  # never falls to 1/e in the lags given
    assert whiteness.correlation_time([1.0, 0.6, -0.1], 1.0) == 2.0  # crossed zero within one lag


def _gm_sensors(tmp_path_factory, tau):
    path = tmp_path_factory.mktemp("sensors") / f"gm_{tau:g}.toml"
    prm.dump(prm.from_datasheet({"gnss": {"pos_sigma_h_m": 0.5, "pos_sigma_v_m": 0.5, "pos_corr_sigma_m": 2.0,
                                          "pos_corr_tau_s": tau}}), path)
    return str(path)


def test_the_innovations_tell_correlated_fixes_from_white_ones(simulated_folder, tmp_path_factory):
    """A 900-s campus drive, filtered with the paper's white GNSS model: with white fixes the
    innovations' correlation time is under a second (0.56 s measured), with Gauss-Markov errors of
    tau 5 s it is 3.8 s and it grows with tau (20 s: 10.9 s).  The filter follows part of a slow
    error, so the innovations read a shorter time than the error's own (docs/whiteness.md)."""
    got = {}
    for tau, sensors in ((0.0, "paper"), (5.0, _gm_sensors(tmp_path_factory, 5.0)),
                         (20.0, _gm_sensors(tmp_path_factory, 20.0))):
        prep = runner.prepare(simulated_folder(900.0, seed=0, sensors=sensors))
        r = whiteness.gnss_correlation([prep], prm.paper(), "full", runner.GATE_PROB)
        assert r["fixes"] > 800 and r["epoch_s"] == pytest.approx(1.0) and len(r["acf"]) == len(r["lags_s"]) == 61
        got[tau] = r["tau_s"]
    assert got[0.0] < 1.0
    assert 0.5 * 5.0 < got[5.0] <= 5.0
    assert got[5.0] < got[20.0] <= 20.0


def test_fit_gm_tau_holds_the_correlation_time(simulated_folder, tmp_path_factory, tmp_path, capsys):
    """``--gm-tau auto`` reads the time off the start's innovations, holds it (the file and the
    report say so) and fits the rest; a number holds that; without the block, or with a time that
    is not one, the fit stops with a one-line error before it starts."""
    folder = simulated_folder(900.0, seed=0, sensors=_gm_sensors(tmp_path_factory, 5.0))
    base = ["fit", str(folder.path), "--config", "gnss_ins", "--span", ":300", "--steps", "2"]
    out, rep = tmp_path / "auto.toml", tmp_path / "auto.json"
    capsys.readouterr()
    assert main(base + ["--states", "gnss_gm", "--gm-tau", "auto", "--out", str(out), "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    g = r["gm_tau"]
    assert g["mode"] == "auto" and 1.0 < g["tau_s"] < 10.0 and g["acf"][0] == pytest.approx(1.0)
    assert prm.to_datasheet(prm.load(out))["gnss"]["pos_corr_tau_s"] == pytest.approx(g["tau_s"], rel=1e-12)
    assert "gnss.pos_corr_tau_s" not in r["fitted"]
    assert f"gnss.pos_corr_tau_s held at {g['tau_s']:.2f} s" in capsys.readouterr().out

    out2 = tmp_path / "given.toml"
    assert main(base + ["--states", "gnss_gm", "--gm-tau", "7.5", "--out", str(out2)]) == 0
    assert prm.to_datasheet(prm.load(out2))["gnss"]["pos_corr_tau_s"] == pytest.approx(7.5, rel=1e-12)

    for extra, text in ((["--gm-tau", "auto"], "needs the Gauss-Markov GNSS block"),
                        (["--states", "gnss_gm", "--gm-tau", "soon"], "is not 'fit', 'auto' or a number"),
                        (["--states", "gnss_gm", "--gm-tau", "-3"], "positive and finite")):
        capsys.readouterr()
        assert main(base + extra + ["--out", str(tmp_path / "bad.toml")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--gm-tau" in err[0] and text in err[0], err
        assert not (tmp_path / "bad.toml").exists()
