"""Fitting the noise parameters: transforms, NaN safety, checkpoints, recovery, the CLI."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import params as prm
from navjax.cli import main
from navjax.errors import NavjaxError
from tuning import optimize as fm
from tuning import parameters as tp
from tuning.fitting import fit_drives

# a fast recovery check: the measurement noises, which a 5-minute drive pins to a few percent
FAST_FACTORS = {
    ("gnss", "pos_sigma_h_m"): 1 / 3,
    ("gnss", "vel_sigma_m_per_s"): 1 / 3,
    ("odometer", "speed_sigma_m_per_s"): 3.0,
    ("barometer", "height_sigma_m"): 3.0,
}


def _true_file(tmp_path_factory, factors):
    ds = prm.to_datasheet(prm.paper())
    sec = {}
    for (s, k), f in factors.items():
        sec.setdefault(s, {})[k] = ds[s][k] * f
    path = tmp_path_factory.mktemp("sensors") / "true.toml"
    prm.dump(prm.from_datasheet(sec), path)
    return path, prm.to_datasheet(prm.load(path))


def test_unconstrained_round_trip_and_freeze():
    p = prm.paper()
    spec = tp.make_spec("full", p, freeze=["gnss.pos_sigma_v_m", "speed_sigma_m_per_s"])
    assert "gnss__pos_sigma_v_m" not in spec.keys and "odometer__speed_sigma_m_per_s" not in spec.keys
    u = tp.to_unconstrained(p, spec)
    q = tp.from_unconstrained(u, p, spec)
    for k in prm.FIELDS:
        assert float(q[k]) == pytest.approx(float(p[k]), rel=1e-14)
    # configurations only fit what they can see
    assert not any(k.startswith("barometer") for k in tp.make_spec("gnss_ins_odo", p).keys)
    with pytest.raises(NavjaxError, match="unknown parameter"):
        tp.make_spec("full", p, freeze=["gnss.nope"])


def test_log_prior_is_a_gaussian_on_the_log():
    p = prm.paper()
    spec = tp.make_spec("full", p, prior_sigma=0.5)
    u = tp.to_unconstrained(p, spec)
    lp0 = float(tp.log_prior(u, spec))
    lp1 = float(tp.log_prior(u.at[0].add(0.5), spec))
    assert lp0 - lp1 == pytest.approx(0.5, rel=1e-12)  # one sigma costs 1/2
    assert float(tp.log_prior(u, tp.make_spec("full", p))) == 0.0  # no prior: maximum likelihood


def test_nan_steps_are_rejected_and_parameters_stay_finite():
    """A loss that is NaN beyond |u| > 1: every step that lands there is rejected."""

    def value(u):
        return jnp.where(jnp.max(jnp.abs(u)) > 1.0, jnp.nan, jnp.sum((u - 3.0) ** 2))

    import jax

    vg = jax.value_and_grad(value)
    out = fm.minimize(vg, value, jnp.zeros(2), fm.Options(learning_rate=0.5, steps=40, decay=1.0, clip=10.0))
    assert np.all(np.isfinite(out.u)) and np.max(np.abs(out.u)) <= 1.0
    assert out.history.rejected > 0
    assert out.final_loss < out.initial_loss


def test_fisher_scoring_converges_on_the_newton_decrement_and_reports_a_step_it_cannot_take():
    """A quadratic: Fisher scoring stops on the decrement.  The same quadratic with a jump just
    past the start (a gate flipping): the line search fails, the start is kept, and the report
    says how much the Newton step still predicted."""

    def score_and_fisher(u):
        return -2.0 * (u - 1.0), 2.0 * np.eye(2)

    smooth = lambda u: float(np.sum((u - 1.0) ** 2))  # noqa: E731
    out = fm.minimize_fisher(smooth, score_and_fisher, np.zeros(2), fm.Options(optimizer="fisher", steps=10))
    assert out.converged and out.reason == "newton_decrement"
    np.testing.assert_allclose(out.u, 1.0, atol=1e-2)  # Levenberg damping 1e-3

    jump = lambda u: smooth(u) + (10.0 if np.max(np.abs(u)) > 0.0 else 0.0)  # noqa: E731
    out = fm.minimize_fisher(jump, score_and_fisher, np.zeros(2), fm.Options(optimizer="fisher", steps=10))
    assert not out.converged and out.reason == "no_descent"
    np.testing.assert_array_equal(out.u, 0.0)
    assert out.newton_decrement == pytest.approx(2.0)  # 1/2 s^T I^-1 s with s = (2, 2), I = 2 I



def test_fisher_scoring_is_an_optax_transformation():
    """``fisher_scoring`` on a quadratic with the exact information: the first update is the
    damped Newton step (1 + lam)^-1 H^-1 g, the damping shrinks after the descent, a held
    coordinate gets 0, and a loss that never descends gives a zero update, not accepted, with
    the damping grown ``grow**tries`` times."""
    h = np.array([[3.0, 1.0], [1.0, 2.0]])
    target = np.array([0.4, -0.3])
    loss = lambda u: float(0.5 * (u - target) @ h @ (u - target))  # noqa: E731
    u = np.zeros(2)
    grad = h @ (u - target)
    tx = fm.fisher_scoring(max_step=10.0)
    state = tx.init(u)
    step, state = tx.update(grad, state, u, fisher=h, value=loss(u), value_fn=lambda d: loss(u + d))
    d = np.diag(h) + 1e-9 * 3.0  # the diagonal, lifted by 1e-9 of its largest entry
    np.testing.assert_allclose(step, np.linalg.solve(h + 1e-3 * np.diag(d), -grad), rtol=1e-14)
    assert state.accepted and state.rejected == 0
    assert state.lam == pytest.approx(1e-3 / 3.0) and state.value == pytest.approx(loss(u + step))

    step, _ = tx.update(grad, tx.init(u), u, fisher=h, value=loss(u), value_fn=lambda d: loss(u + d),
                        free=np.array([True, False]))
    assert step[1] == 0.0 and step[0] == pytest.approx(-grad[0] / (h[0, 0] + 1e-3 * (h[0, 0] + 3e-9)), rel=1e-14)

    step, state = tx.update(grad, tx.init(u), u, fisher=h, value=loss(u), value_fn=lambda d: np.nan)
    np.testing.assert_array_equal(step, 0.0)
    assert not state.accepted and state.rejected == 12 and state.lam == pytest.approx(1e-3 * 4.0 ** 12)

def test_checkpoint_and_resume(tmp_path):
    import jax

    def value(u):
        return jnp.sum((u - jnp.array([1.0, -2.0])) ** 2)

    vg = jax.value_and_grad(value)
    ck = tmp_path / "fit.ckpt"
    first = fm.minimize(vg, value, jnp.zeros(2), fm.Options(steps=5, checkpoint=str(ck), checkpoint_every=1, rtol=0))
    state = fm.load_checkpoint(ck)
    assert state["step"] == 5 and len(state["loss"]) == 6
    more = fm.minimize(vg, value, jnp.zeros(2), fm.Options(steps=10, checkpoint=str(ck), rtol=0), resume=state)
    assert more.iterations == 10 and more.final_loss < first.final_loss
    np.testing.assert_allclose(more.history.loss[:6], first.history.loss)


class _Killed(BaseException):
    """Stands for kill -9: not a KeyboardInterrupt, so no checkpoint is written on the way out."""


def _kill_at(step):
    def progress(k, loss, gnorm):
        if k == step:
            raise _Killed

    return progress


def _same_fit(a, b):
    """Bit-identical results: parameters, losses, path, counters."""
    assert a.u.tobytes() == b.u.tobytes()
    assert a.history.loss == b.history.loss and a.history.grad_norm == b.history.grad_norm
    assert len(a.history.u) == len(b.history.u)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a.history.u, b.history.u))
    assert (a.iterations, a.reason, a.history.rejected, a.final_loss) == (b.iterations, b.reason, b.history.rejected,
                                                                          b.final_loss)


@pytest.mark.parametrize("interrupt", [_Killed, KeyboardInterrupt])
def test_killed_adam_fit_resumes_bit_identically(tmp_path, interrupt):
    """The NaN-walled quadratic (rejected steps, a halved step scale): killed at its 4th accepted
    step (the last periodic checkpoint is from before it) or interrupted there (Ctrl-C writes
    the step it was at), then resumed."""
    import jax

    def value(u):
        return jnp.where(jnp.max(jnp.abs(u)) > 1.0, jnp.nan, jnp.sum((u - 3.0) ** 2))

    vg = jax.value_and_grad(value)
    opt = dict(learning_rate=0.5, steps=20, decay=1.0, clip=10.0, rtol=0, checkpoint_every=3)
    whole = fm.minimize(vg, value, jnp.zeros(2), fm.Options(**opt))
    assert whole.history.rejected > 0  # the case that needs the scale and counters saved
    ck = tmp_path / "fit.ckpt"

    at = []

    def stop(k, loss, gnorm):
        at.append(k)
        if len(at) == 4:
            raise interrupt

    with pytest.raises(interrupt):
        fm.minimize(vg, value, jnp.zeros(2), fm.Options(**opt, checkpoint=str(ck)), progress=stop)
    state = fm.load_checkpoint(ck)
    if interrupt is _Killed:
        assert 0 < state["step"] < at[-1] and state["step"] % 3 == 0
    else:
        assert state["step"] == at[-1]
    again = fm.minimize(vg, value, jnp.zeros(2), fm.Options(**opt, checkpoint=str(ck)), resume=state)
    _same_fit(whole, again)
    assert not list(tmp_path.glob(".*.tmp"))


def test_killed_lbfgs_fit_resumes_bit_identically(tmp_path):
    """L-BFGS keeps a memory and a line-search state in its optimizer state: all of it is saved."""
    import jax

    def value(u):
        return jnp.sum((u - jnp.array([1.0, -2.0])) ** 2 * jnp.array([1.0, 10.0])) + jnp.sum(u**4)

    vg = jax.value_and_grad(value)
    opt = fm.Options(optimizer="lbfgs", steps=12, rtol=0, gtol=0, checkpoint_every=3)
    whole = fm.minimize(vg, value, jnp.zeros(2), opt)
    ck = tmp_path / "fit.ckpt"
    with pytest.raises(_Killed):
        fm.minimize(vg, value, jnp.zeros(2), opt._replace(checkpoint=str(ck)), progress=_kill_at(8))
    state = fm.load_checkpoint(ck)
    assert state["step"] == 6 and len(state["opt_leaves"]) > 3
    _same_fit(whole, fm.minimize(vg, value, jnp.zeros(2), opt._replace(checkpoint=str(ck)), resume=state))


def _fisher_problem():
    c = np.array([20.0, 0.05, 3.0])
    value = lambda u: float(np.sum(np.exp(u) - c * u))  # noqa: E731
    score_and_fisher = lambda u: (c - np.exp(u), np.diag(np.exp(u)))  # noqa: E731
    return value, score_and_fisher


def test_fisher_scoring_writes_checkpoints_and_a_killed_fit_resumes_bit_identically(tmp_path):
    value, sf = _fisher_problem()
    opt = fm.Options(optimizer="fisher", steps=30, decrement_tol=1e-10)
    whole = fm.minimize_fisher(value, sf, np.zeros(3), opt)
    assert whole.converged and whole.iterations >= 5
    ck = tmp_path / "fisher.ckpt"
    with pytest.raises(_Killed):
        fm.minimize_fisher(value, sf, np.zeros(3), opt._replace(checkpoint=str(ck)), progress=_kill_at(3))
    state = fm.load_checkpoint(ck)  # written after every Fisher step
    assert state["step"] == 3 and state["optimizer"] == "fisher" and len(state["loss"]) == 4
    again = fm.minimize_fisher(value, sf, np.zeros(3), opt._replace(checkpoint=str(ck)), resume=state)
    _same_fit(whole, again)
    assert again.newton_decrement == whole.newton_decrement
    # the final checkpoint is the finished fit; another optimizer cannot resume it
    assert fm.load_checkpoint(ck)["step"] == whole.iterations
    with pytest.raises(NavjaxError, match="--optimizer"):
        fm.minimize(lambda u: (0.0, u), None, jnp.zeros(3), fm.Options(), resume=fm.load_checkpoint(ck))


@pytest.fixture(scope="module")
def fast_truth(tmp_path_factory):
    return _true_file(tmp_path_factory, FAST_FACTORS)


def test_fast_recovery_of_measurement_noise(simulated_folder, fast_truth):
    """5-minute drive, truth 3x away from the datasheet start: within 15 % (the slow version in
    benchmarks/fit_recovery.py fits every noise term on 30 minutes)."""
    path, truth = fast_truth
    folder = simulated_folder(300.0, seed=5, sensors=path)
    keys = tuple(f"{s}__{k}" for s, k in FAST_FACTORS)
    fitted, rep, _ = fit_drives([folder], prm.paper(), "full", keys=keys,
                                options=fm.Options(optimizer="fisher", steps=15))
    assert rep["converged"], rep["stop_reason"]
    for s, k in FAST_FACTORS:
        got, want = rep["params"][s][k], truth[s][k]
        assert abs(got / want - 1.0) < 0.15, (s, k, got, want)
        se = rep["std_errors"][s][k]
        assert se is not None and se < 0.1
    assert rep["unidentifiable"] == []
    assert rep["final_loss"] < rep["initial_loss"]


def test_fit_cli_writes_a_file_that_run_and_simulate_read(simulated_folder, fast_truth, tmp_path, check_timings):
    path, _ = fast_truth
    folder = simulated_folder(300.0, seed=5, sensors=path)
    out, rep = tmp_path / "fitted.toml", tmp_path / "fit.json"
    # --keep-unidentifiable: a 3-step fit's unidentifiable keys would be held and the rest refitted
    # (tests/test_fit_bounds.py tests that); this test is about the file and the report
    rc = main(["fit", str(folder.path), "--init", "paper", "--config", "gnss_ins_odo", "--keep-unidentifiable",
               "--optimizer", "adam", "--steps", "3", "--freeze", "imu.gyro_bias_rw_deg_per_h_per_sqrt_h", "--out", str(out),
               "--report", str(rep)])
    assert rc == 0
    r = json.loads(rep.read_text())
    for key in ("params", "std_errors", "initial_loss", "final_loss", "log_likelihood", "iterations", "converged",
                "wall_s", "unidentifiable"):
        assert key in r
    assert r["iterations"] == 3
    t = check_timings(r, ("read", "prepare", "fit", "write"))
    assert t["fit"] > 0 and t["compile"] > 0
    fitted = prm.load(out)
    # the file means the same parameters to every command
    ds = prm.to_datasheet(fitted)
    for sec, kv in r["params"].items():
        for key, v in kv.items():
            assert ds[sec][key] == pytest.approx(v, rel=1e-12)
    assert main(["run", str(folder.path), "--params", str(out), "--config", "gnss_ins_odo",
                 "--report", str(tmp_path / "run.json")]) == 0
    assert main(["simulate", "--sensors", str(out), "--duration", "5", "--out", str(tmp_path / "sim")]) == 0


def test_fit_cli_bad_input_is_one_line(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "missing"), "--out", str(tmp_path / "p.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("navjax: error:")
    assert not (tmp_path / "p.toml").exists()


@pytest.mark.slow  # 260 s on 2 cores: two CLI fits; tests/test_fit_validation.py counts the same rows in the library
def test_fit_with_the_outage_protocol_holds_the_gnss_out(simulated_folder, fast_truth, tmp_path):
    """--outage-protocol kfgins: the drive is fitted three times jointly, once per shift of the
    60-s windows, and the held-out fixes are not in the likelihood."""
    from tuning.fitting import protocol_copies

    path, _ = fast_truth
    folder = simulated_folder(300.0, seed=5, sensors=path)
    copies, windows = protocol_copies([folder], settle=30.0)
    assert len(copies) == 3 and all(c is folder for c in copies)
    assert windows[0][0][1] - windows[0][0][0] == 60.0
    assert [w[0][0] - windows[0][0][0] for w in windows] == [0.0, 60.0, 120.0]
    rep = tmp_path / "fit.json"
    assert main(["fit", str(folder.path), "--config", "gnss_ins", "--keep-unidentifiable", "--optimizer", "adam",
                 "--steps", "1", "--freeze", "imu.gyro_bias_rw_deg_per_h_per_sqrt_h,imu.accel_bias_rw_mg_per_sqrt_h",
                 "--outage-protocol", "kfgins", "--settle", "30", "--no-gating", "--out", str(tmp_path / "p.toml"),
                 "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    assert r["outage_windows"] == [len(w) for w in windows]
    # each held-out window drops 60 fixes of position and velocity rows from the likelihood
    plain = main(["fit", str(folder.path), "--config", "gnss_ins", "--keep-unidentifiable", "--optimizer", "adam",
                  "--steps", "1",
                  "--freeze", "imu.gyro_bias_rw_deg_per_h_per_sqrt_h,imu.accel_bias_rw_mg_per_sqrt_h",
                  "--no-gating", "--out", str(tmp_path / "q.toml"), "--report", str(tmp_path / "plain.json")])
    assert plain == 0
    rows_plain = json.loads((tmp_path / "plain.json").read_text())["measurement_rows"]
    held = sum(len(w) for w in windows) * 60 * 6
    assert r["measurement_rows"] == pytest.approx(3 * rows_plain - held, abs=6 * 3)


@pytest.mark.slow
def test_full_recovery_study(tmp_path):
    """The issue's acceptance on simulated drives, in full (hours on 2 cores; the README's table
    comes from the same study, `benchmarks/fit_recovery.py --duration 1800 --seeds 20 --mc-runs
    200`): every target noise term within 15 % on 20 seeds of 30 minutes, the truth within +-2
    standard errors for >= 85 % of the pairs, and the fitted filter within 10 % of the oracle on 200
    Monte Carlo outages."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fit_recovery.py"
    spec = importlib.util.spec_from_file_location("fit_recovery", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    rep = study.run(1800.0, 20, mc_runs=200, report=tmp_path / "recovery.json")
    assert all(rep["within_15_percent_checked"].values()), rep["within_15_percent_checked"]
    assert rep["fraction_within_2se"] >= 0.85
    mc = rep["tuned_vs_oracle"]
    assert mc["horizontal_rms_m_within_10_percent"] and mc["vertical_rms_m_within_10_percent"], mc
