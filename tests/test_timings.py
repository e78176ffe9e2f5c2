"""Stage timings (navjax.timing): every command's report has ``timings_s``, the stages are
exclusive, JAX compilation is counted apart, and ``--verbose`` prints the table."""

import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navjax import timing
from navjax.report import write_report
from navjax.cli import main


def test_stages_are_exclusive_and_compile_is_apart(tmp_path, check_timings):
    with timing.command() as w:
        with timing.stage("read"):
            time.sleep(0.05)
            with timing.stage("prepare"):  # inside read: counts only in prepare
                time.sleep(0.05)
        with timing.stage("filter"):
            k = float(np.random.default_rng().uniform())  # a program never compiled before
            f = jax.jit(lambda x: jnp.sin(x) * k + jnp.cumsum(x) ** 2)
            f(jnp.arange(7.0)).block_until_ready()
        with timing.stage("read"):  # a stage accumulates
            time.sleep(0.02)
        write_report(tmp_path / "r.json", {"x": 1.0, "nested": {"y": [1, 2]}}, w)
    r = json.loads((tmp_path / "r.json").read_text())
    t = check_timings(r, ("read", "prepare", "filter", "write"))
    assert r["x"] == 1.0 and r["nested"] == {"y": [1, 2]}
    assert 0.065 <= t["read"] < 0.5 and 0.045 <= t["prepare"] < 0.5
    assert t["compile"] > 0.0 and r["compiled_programs"] >= 1
    assert list(t)[:4] == ["import", "read", "prepare", "compile"] and list(t)[-2:] == ["other", "total"]
    # the file's numbers are the stopwatch's, frozen at the end of the report's write
    assert t == pytest.approx(w.timings(), abs=1e-6)


def test_nested_command_adds_its_stages_to_the_outer_one():
    with timing.command() as outer:
        with timing.stage("read"):
            time.sleep(0.02)
        with timing.command() as inner:
            with timing.stage("fit"):
                time.sleep(0.03)
    assert inner.timings()["fit"] >= 0.03
    t = outer.timings()
    assert t["fit"] >= 0.03 and t["read"] >= 0.02
    assert math.isclose(sum(v for k, v in t.items() if k != "total"), t["total"], abs_tol=1e-3)


def test_stage_outside_a_command_does_nothing():
    assert timing.current() is None
    with timing.stage("read"):
        pass


def test_process_start_is_before_the_import():
    assert timing.PROCESS_T0 <= timing.IMPORT_T0 <= time.perf_counter()


def test_simulate_and_run_reports_have_timings(tmp_path, check_timings, capsys):
    drive, sim_rep = tmp_path / "drive", tmp_path / "sim.json"
    assert main(["simulate", "--duration", "130", "--out", str(drive), "--report", str(sim_rep), "--verbose"]) == 0
    err = capsys.readouterr().err
    assert "navjax simulate: where the time went" in err and "compile" in err and "XLA programs" in err
    check_timings(json.loads(sim_rep.read_text()), ("read", "simulate", "write"))
    rep = tmp_path / "run.json"
    assert main(["run", str(drive), "--config", "gnss_ins_odo", "--outage", "+100:110", "--out", str(tmp_path / "out"),
                 "--report", str(rep), "--verbose"]) == 0
    r = json.loads(rep.read_text())
    t = check_timings(r, ("read", "prepare", "filter", "summary", "write"))
    assert t["total"] > 0 and r["log_likelihood"] is not None
    table = capsys.readouterr().err
    assert "navjax run: where the time went" in table
    for k in t:
        assert k in table


def test_timings_slot_has_a_fixed_width():
    from navjax.report import timings_block

    t = {"import": 0.0, "total": 0.0}
    assert len(timings_block({"import": 1e12, "total": -1.0})) == len(timings_block(t))
    assert json.loads(timings_block({"import": 1.5, "total": 2.25})) == {"import": 1.5, "total": 2.25}


def test_verbose_bad_input_stays_one_line(tmp_path, capsys):
    assert main(["run", str(tmp_path / "no_such_drive"), "--verbose"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("navjax: error:") and err.count("\n") == 1, err


def test_a_runs_inputs_are_host_arrays():
    """What runner.run builds before its program (the parameters' noise and priors, the
    configuration's flags, the outage windows, the gate) is NumPy, so a warm command compiles no
    small program for it (each one is about 10 ms of XLA, README "Where the time goes")."""
    from navjax import inputs, noisemap
    from navjax import params as prm

    def host(tree):
        return all(isinstance(x, (np.ndarray, np.generic, float, int)) for x in jax.tree_util.tree_leaves(tree))

    p = prm.paper()
    for q in (p, prm.with_states(p, ["imu_scale", "gnss_gm"])):
        assert host(noisemap.noise_from_params(q))
    assert all(host(inputs.aiding(c)) for c in inputs.CONFIGS)
    # traced parameters still give a traced noise (the fit differentiates through it)
    g = jax.grad(lambda s: noisemap.noise_from_params(p.replace(priors__pos_sigma_m=s)).P0_diag[0])(2.0)
    assert g == pytest.approx(4.0)
