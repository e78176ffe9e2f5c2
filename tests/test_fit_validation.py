"""Held-out validation inside the fit and the outage objectives (issue 12, items 4 and 5)."""

import json
import shutil

import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import params as prm
from navjax import runner
from navjax.cli import main
from navjax.errors import NavjaxError
from navjax.io import read_drive
from navjax.io.crop import crop
from tuning import optimize as fm
from tuning import validate as val
from tuning.fitting import fit_drives, protocol_copies


def test_sensor_marginals_rebuild_the_filters_likelihood(simulated_folder):
    """The odometer is stage A of each epoch alone and GNSS position + velocity + barometer are
    stage B, so block_loglik over those two row sets plus the gated blocks' terms adds up to the
    filter's own log-likelihood (its Cholesky per stage), and the rows found applied plus the gated
    rows add up to its row count."""
    folder = crop(simulated_folder(300.0, seed=5), None, 150.0)
    prep = runner.prepare(folder)
    res = runner.run(prep, prm.paper(), "full", likelihood_terms=True)
    z, S = np.asarray(res.epochs.z_used), np.asarray(res.epochs.S_used)
    a = val.block_loglik(z, S, np.arange(6, 9))
    b = val.block_loglik(z, S, np.r_[0:6, 9])
    rest = np.asarray(res.epochs.loglik_rest)
    gated = np.asarray(res.epochs.gated)
    n_gated = int(np.sum(np.asarray(res.epochs.nis_dof)[gated]))
    assert a[0] + b[0] + rest.sum() == pytest.approx(float(res.loglik), rel=1e-10)
    assert a[1] + b[1] + n_gated == int(res.n_rows)
    rep = val.evaluate(folder, prm.paper(), "full", gating=runner.GATE_PROB, prep=prep)
    by = rep["by_sensor"]
    assert by["odo"]["log_likelihood"] == pytest.approx(a[0], rel=1e-12)
    assert sum(v["rows"] for v in by.values()) == rep["rows"] == int(res.n_rows)
    assert all(v["rows"] > 0 for v in by.values())
    # position and velocity share stage B: their marginals are not parts of its joint likelihood
    pos_vel = by["gnss_pos"]["log_likelihood"] + by["gnss_vel"]["log_likelihood"]
    assert pos_vel != pytest.approx(val.block_loglik(z, S, np.arange(0, 6))[0], rel=1e-6)


def test_fit_with_a_held_out_span(simulated_folder, tmp_path, capsys):
    folder = simulated_folder(300.0, seed=5)
    out, rep = tmp_path / "fitted.toml", tmp_path / "fit.json"
    capsys.readouterr()
    assert main(["fit", str(folder.path), "--config", "gnss_ins_odo", "--optimizer", "fisher", "--steps", "2",
                 "--span", ":170", "--validate", "170:", "--settle", "30", "--out", str(out),
                 "--report", str(rep)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    v = json.loads(rep.read_text())["validation"]
    t0 = float(folder.drive.t[0])
    assert v["drives"][0]["t_first"] >= t0 + 170.0 and v["drives"][0]["reference"]
    for name in ("start", "fitted"):
        s = v[name]
        assert np.isfinite(s["log_likelihood"]) and s["rows"] > 0
        assert s["per_row"] == pytest.approx(s["log_likelihood"] / s["rows"], rel=1e-12)
        assert sum(b["rows"] for b in s["by_sensor"].values()) == s["rows"]
        for sensor in ("gnss_pos", "gnss_vel", "odo"):
            assert s["by_sensor"][sensor]["rows"] > 0 and np.isfinite(s["by_sensor"][sensor]["log_likelihood"])
        assert s["by_sensor"]["baro"]["rows"] == 0  # gnss_ins_odo has no barometer
        o = s["outage_protocol"]
        assert o["outages"] >= 1 and np.isfinite(o["rms_max_horizontal_error_m"])
    d = v["fitted_minus_start_nats_per_row"]
    assert d == pytest.approx(v["fitted"]["per_row"] - v["start"]["per_row"], rel=1e-12)
    assert v["fitted_worse"] == (d < 0)
    assert lines[-1].startswith("held-out verdict: " + ("WORSE" if d < 0 else "better"))
    assert f"{abs(d):.4f} nats per row" in lines[-1]
    # the outage errors are the figures `navjax run --outage-protocol kfgins` gives on that span
    for name, params in (("start", "paper"), ("fitted", str(out))):
        run_rep = tmp_path / f"run_{name}.json"
        assert main(["run", str(folder.path), "--span", "170:", "--params", params, "--config", "gnss_ins_odo",
                     "--outage-protocol", "kfgins", "--settle", "30", "--report", str(run_rep)]) == 0
        prot = json.loads(run_rep.read_text())["protocol"]
        got = v[name]["outage_protocol"]
        assert got["outages"] == prot["outages"]
        for key in ("rms_max_horizontal_error_m", "mean_max_horizontal_error_percent_of_distance",
                    "worst_max_horizontal_error_m"):
            assert got[key] == pytest.approx(prot[key], rel=1e-9), key


def test_validation_drives_with_and_without_a_reference(simulated_folder, tmp_path):
    other = simulated_folder(300.0, seed=6)
    bare = tmp_path / "bare"
    shutil.copytree(other.path, bare)
    (bare / "truth.nav").unlink()
    drives = [other, read_drive(bare)]
    fitted = prm.paper().replace(gnss__pos_sigma_h_m=prm.paper()["gnss__pos_sigma_h_m"] * 2.0)
    v = val.held_out(drives, {"start": prm.paper(), "fitted": fitted}, "gnss_ins", gating=runner.GATE_PROB,
                     settle=30.0)
    assert [d["reference"] for d in v["drives"]] == [True, False]
    for name in ("start", "fitted"):
        per = v[name]["per_drive"]
        assert per[0]["outage_protocol"]["outages"] > 0 and per[1]["outage_protocol"] is None
        # the totals pool both drives; the outages only the one with a reference
        assert v[name]["log_likelihood"] == pytest.approx(per[0]["log_likelihood"] + per[1]["log_likelihood"])
        assert v[name]["outage_protocol"]["outages"] == per[0]["outage_protocol"]["outages"]
        assert v[name]["outage_protocol"]["rms_max_horizontal_error_m"] == pytest.approx(
            per[0]["outage_protocol"]["rms_max_horizontal_error_m"], rel=1e-12)
    # the same drive with and without its reference: the same likelihood
    assert v["start"]["per_drive"][0]["log_likelihood"] == pytest.approx(v["start"]["per_drive"][1]["log_likelihood"],
                                                                         rel=1e-12)
    # GNSS position sigma doubled on a drive simulated with the paper's: the held-out likelihood drops
    assert v["fitted"]["by_sensor"]["gnss_pos"]["per_row"] < v["start"]["by_sensor"]["gnss_pos"]["per_row"]


@pytest.mark.parametrize("span", ["5000:", "100:120", "x:"])
def test_bad_validate_span_is_one_line_and_writes_nothing(simulated_folder, tmp_path, capsys, span):
    folder = simulated_folder(300.0, seed=5)
    out = tmp_path / "p.toml"
    assert main(["fit", str(folder.path), "--validate", span, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'--validate'" in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("extra, field", [(["--validate-drives", "MISSING"], "MISSING"),
                                          (["--outage-protocol", "kfgins", "--objective", "both"], "'--outage-protocol'")])
def test_bad_validation_drive_or_objective_is_one_line(simulated_folder, tmp_path, capsys, extra, field):
    folder = simulated_folder(300.0, seed=5)
    out = tmp_path / "p.toml"
    extra = [str(tmp_path / "missing") if x == "MISSING" else x for x in extra]
    assert main(["fit", str(folder.path), *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and (str(tmp_path / "missing") if field == "MISSING" else field) in err[0]
    assert not out.exists()


def test_objectives_innovation_outage_and_both(simulated_folder):
    """Each objective runs; ``both`` is the plain drive plus its protocol copies, so its rows are
    the sum of the other two and its loss at the start their row-weighted mean."""
    folder = crop(simulated_folder(300.0, seed=5), None, 240.0)
    keys = ("gnss__pos_sigma_h_m", "gnss__vel_sigma_m_per_s")
    got = {}
    for objective in ("innovation", "outage", "both"):
        _, rep, _ = fit_drives([folder], prm.paper(), "gnss_ins", keys=keys, objective=objective, settle=30.0,
                               options=fm.Options(optimizer="fisher", steps=1))
        assert rep["objective"] == objective and np.isfinite(rep["final_loss"])
        got[objective] = rep
    assert got["innovation"]["outage_windows"] is None
    assert len(got["outage"]["outage_windows"]) == 3 and got["outage"]["outage_windows"][0] > 0
    assert got["both"]["outage_windows"] == [0] + got["outage"]["outage_windows"]
    assert len(got["both"]["drives"]) == 4
    # no gating (fit_drives' default), so the rows do not depend on the parameters
    rows = {k: r["measurement_rows"] for k, r in got.items()}
    # the held-out fixes are not in the likelihood: each window drops its 60 fixes' position and
    # velocity rows (6 each) from one of the three copies (within a fix at either end of a window)
    _, windows = protocol_copies([folder], settle=30.0)
    held = sum(len(w) for w in windows) * 60 * 6
    assert rows["outage"] == pytest.approx(3 * rows["innovation"] - held, abs=6 * 3)
    assert rows["both"] == rows["innovation"] + rows["outage"]
    ll0 = {k: -r["initial_loss"] * rows[k] for k, r in got.items()}  # no prior: -loss * rows = log-likelihood
    assert ll0["both"] == pytest.approx(ll0["innovation"] + ll0["outage"], rel=1e-10)
    with pytest.raises(NavjaxError, match="objective"):
        fit_drives([folder], prm.paper(), "gnss_ins", keys=keys, objective="outages")
