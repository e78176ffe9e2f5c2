"""The library layer (navjax/api.py, tuning/api.py): the README's example runs, the in-memory drive
is the one the folder reads back, and the library gives the commands' numbers."""

import contextlib
import io
import json
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import navjax
import tuning
from navjax.cli import main
from navjax.errors import NavjaxError

README = Path(__file__).resolve().parents[1] / "README.md"


def _library_example() -> str:
    text = README.read_text(encoding="utf-8")
    m = re.search(r"<!-- library-example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no library example"
    return m.group(1)


def test_readme_library_example_runs():
    code = _library_example()
    assert len(code.strip().splitlines()) < 25  # the bound
    assert "navjax.commands" not in code and "tuning.cli" not in code and "argparse" not in code
    scope = {}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, str(README), "exec"), scope)  # noqa: S102
    fit, run, study = scope["fit"], scope["run"], scope["study"]
    assert fit.report()["fitted"] == ["gnss.pos_sigma_h_m", "odometer.speed_sigma_m_per_s"]
    assert np.isfinite(fit.history.loss).all() and fit.history.loss[-1] <= fit.history.loss[0]
    o = run.outages[0]
    assert o["valid"] and 0.0 < o["horizontal_error_m"] < 3.0 * o["predicted_horizontal_sigma_m"] + 1.0
    assert set(study.summary()) == {"gnss_ins", "full"} and study.report()["faults"] == 0
    assert "| gnss_ins | 8 |" in printed.getvalue() and "| full | 8 |" in printed.getvalue()


def test_simulated_drive_is_the_folder_read_back(tmp_path):
    """navjax.simulate (in memory) = navjax simulate's folder read back, array for array."""
    drive = navjax.simulate("campus", duration_s=40.0, seed=3)
    assert main(["simulate", "--duration", "40", "--seed", "3", "--out", str(tmp_path / "d")]) == 0
    read = navjax.read_drive(tmp_path / "d")
    for name in read.drive._fields:
        assert np.array_equal(getattr(read.drive, name), getattr(drive.drive, name)), name
    for name in read.truth._fields:
        assert np.array_equal(getattr(read.truth, name), getattr(drive.truth, name)), name
    assert read.config == drive.config and read.counts == drive.counts
    # and navjax.write_drive writes it back the same
    navjax.write_drive(tmp_path / "w", drive)
    again = navjax.read_drive(tmp_path / "w")
    assert all(np.array_equal(getattr(again.drive, n), getattr(drive.drive, n)) for n in drive.drive._fields)
    with pytest.raises(NavjaxError, match="read from a folder"):
        navjax.write_drive(tmp_path / "x", read)


def test_run_gives_the_commands_numbers(tmp_path, simulated_folder):
    folder = simulated_folder(180.0, 1)
    t0 = float(folder.drive.t[0])
    rep = tmp_path / "r.json"
    assert main(["run", str(folder.path), "--config", "gnss_ins_odo", "--outage", "+100:130",
                 "--report", str(rep)]) == 0
    cli = json.loads(rep.read_text())
    r = navjax.run(folder.path, "paper", "gnss_ins_odo", outages=[(t0 + 100.0, t0 + 130.0)])
    lib = r.report()
    assert lib["log_likelihood"] == cli["log_likelihood"]
    assert lib["outages"] == cli["outages"] and lib["nis_by_sensor"] == cli["nis_by_sensor"]
    assert lib["params"] == cli["params"] and r.trajectory.t.shape == (cli["epochs"],)


@pytest.mark.parametrize("call, field", [
    (lambda d: navjax.run(d, config="odo"), "config"),
    (lambda d: navjax.run(d, outages=[(10.0, 5.0)]), "outages"),
    (lambda d: navjax.run(d, span="abc"), "span"),
    (lambda d: navjax.montecarlo(runs=0, outage_length=10, pre=10), "runs"),
    (lambda d: navjax.montecarlo(placement="ring", outage_length=10, pre=10), "placement"),
    (lambda d: navjax.montecarlo(configs="full,odo"), "configs"),
    (lambda d: navjax.simulate(duration_s=0.0), "duration_s"),
    (lambda d: tuning.fit([d], config="gnss_ins", states=("nope",)), None),
    (lambda d: tuning.fit([d], config="gnss_ins", optimizer="sgd"), "optimizer"),
    (lambda d: tuning.fit([d], config="gnss_ins", optimizer=0.01), "optimizer"),
])
def test_bad_arguments_name_themselves(simulated_folder, call, field):
    with pytest.raises(NavjaxError) as e:
        call(simulated_folder(180.0, 1))
    if field is not None:
        assert e.value.field == field, str(e.value)
    assert "\n" not in str(e.value)


def test_fit_takes_an_optax_transformation(simulated_folder):
    """tuning.fit(optimizer=...) takes any optax GradientTransformation: it steps in the fit's
    ln-coordinates with the loop's rules; one with extra arguments (a line search's) gets the
    loss, the gradient and the loss function at the current point, chained behind a clip.  (The
    L-BFGS preset, optax's own line search, runs in tests/test_fit_bounds.py and
    tests/test_tuning.py.)"""
    import optax

    drive = simulated_folder(180.0, 1)
    keys = ("gnss__pos_sigma_h_m", "odometer__speed_sigma_m_per_s")
    seen = []

    def update(g, state, params=None, *, value=None, grad=None, value_fn=None, **extra):
        seen.append((float(value), float(value_fn(params)), float(np.linalg.norm(g)), float(np.linalg.norm(grad))))
        return jax.tree_util.tree_map(lambda x: -x, g), state

    probe = optax.GradientTransformationExtraArgs(lambda params: optax.EmptyState(), update)
    for tx in (optax.sgd(0.05), optax.chain(optax.clip_by_global_norm(0.01), probe)):
        fit = tuning.fit([drive], init="paper", config="gnss_ins_odo", keys=keys, optimizer=tx, steps=3)
        assert fit.report()["optimizer"] == "optax"
        assert len(fit.history.loss) >= 2 and fit.history.loss[-1] < fit.history.loss[0]
    assert len(seen) == len(fit.history.loss) - 1
    for (value, at_params, g_norm, grad_norm), loss, norm in zip(seen, fit.history.loss, fit.history.grad_norm):
        assert value == loss and at_params == pytest.approx(loss, rel=1e-12)  # value_fn is the loss
        assert grad_norm == pytest.approx(norm, rel=1e-12)  # grad: the loop's gradient
        assert g_norm <= min(0.01, grad_norm) + 1e-12  # g: the clip's output, chained before the probe
    assert max(s[3] for s in seen) > 0.01  # so the clip did something


def test_fit_takes_a_fisher_scoring_transformation(simulated_folder):
    """``optimizer=fisher_scoring()`` is the preset ``"fisher"``, to the bit; its settings reach
    the fit (``max_step=0.05``: no ln-coordinate moves more than 0.05 a step)."""
    from tuning.optimize import fisher_scoring

    drive = simulated_folder(180.0, 1)
    keys = ("gnss__pos_sigma_h_m", "odometer__speed_sigma_m_per_s")
    kw = dict(init="paper", config="gnss_ins_odo", keys=keys, steps=2)
    preset = tuning.fit([drive], optimizer="fisher", **kw)
    same = tuning.fit([drive], optimizer=fisher_scoring(), **kw)
    assert same.report()["optimizer"] == "fisher"
    np.testing.assert_array_equal(np.asarray(same.history.u), np.asarray(preset.history.u))
    small = tuning.fit([drive], optimizer=fisher_scoring(max_step=0.05), **kw)
    moves = np.abs(np.diff(np.asarray(small.history.u), axis=0))
    assert moves.max() <= 0.05 + 1e-12 and small.history.loss[-1] < small.history.loss[0]
    assert np.abs(np.diff(np.asarray(preset.history.u), axis=0)).max() > 0.05  # the bound did something


def test_a_run_after_prepare_needs_only_the_fixes_of_the_drive(simulated_folder):
    """navjax run drops the per-sample sensor arrays once the drive is prepared (navjax.io.drive.
    fixes_only, the 10-h drive's memory): the run, its summary and the KF-GINS protocol read only
    AFTER_PREPARE (a dropped array is None, so a read of one would fail, not pass unseen)."""
    from navjax import runner
    from navjax.io.drive import AFTER_PREPARE, fixes_only

    folder = simulated_folder(180.0, 1)
    slim = fixes_only(folder)
    kept = [f for f in slim.drive._fields if getattr(slim.drive, f) is not None]
    assert sorted(kept) == sorted(AFTER_PREPARE)
    assert folder.drive.dtheta is not None  # the folder given is left as it was
    prep = runner.prepare(folder)
    t0 = float(folder.drive.t[0])
    a = navjax.run(folder, config="gnss_ins_odo", outages=[(t0 + 100.0, t0 + 130.0)], prepared=prep)
    b = navjax.run(slim, config="gnss_ins_odo", outages=[(t0 + 100.0, t0 + 130.0)], prepared=prep,
                   outage_protocol="kfgins", settle=20.0)
    assert a.report()["outages"] == b.report()["outages"]
    assert b.protocol is not None
