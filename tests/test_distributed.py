"""Several processes, one run (navjax.distributed, issue 18 item 7): the gather of the fit's
per-drive terms across two real processes, the whole fit across two local CPU processes (slow:
three processes compiling the fit) taking the one-process steps, bad input and a failed process
giving one line.  The Monte Carlo across two processes is checked in tests/test_montecarlo.py
(its study fixture)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navjax import distributed

ROOT = Path(__file__).resolve().parents[1]


def _navjax(*argv, env=None, timeout=400):
    e = dict(os.environ)
    e.pop("XLA_FLAGS", None)
    for k in (distributed.ADDRESS, distributed.PROCESSES, distributed.PROCESS_ID):
        e.pop(k, None)
    e["JAX_PLATFORMS"] = "cpu"
    e.update(env or {})
    return subprocess.Popen([sys.executable, "-m", "navjax.cli", *map(str, argv)], env=e, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _done(p, timeout=400):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise
    return p.returncode, out, err


def test_one_process_shares_nothing_out():
    assert distributed.count() == 1 and distributed.is_main() and distributed.mine(5) == [0, 1, 2, 3, 4]
    items = [{"a": np.float64(i), "b": np.arange(3.0) + i} for i in range(3)]
    got = distributed.gather(items, 3)
    assert [float(x["a"]) for x in got] == [0.0, 1.0, 2.0]
    np.testing.assert_array_equal(got[2]["b"], [2.0, 3.0, 4.0])


GATHER = """
import sys
import numpy as np
from navjax import distributed
assert distributed.initialize() == 2
items = [{"i": np.float64(i), "v": np.arange(3.0) * i} for i in distributed.mine(5)]
got = distributed.gather(items, 5)
if distributed.is_main():
    print([float(x["i"]) for x in got], [float(x["v"][2]) for x in got])
"""


def test_gather_puts_every_process_items_in_the_drives_order(tmp_path):
    """Two real processes: drive i lives on process i mod 2, and every process gets the five
    items back in the order 0..4 (what the fit sums, tuning.loss)."""
    script = tmp_path / "gather.py"
    script.write_text(GATHER)
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.update({distributed.ADDRESS: f"127.0.0.1:{distributed._free_port()}", distributed.PROCESSES: "2",
                "JAX_PLATFORMS": "cpu"})
    procs = [subprocess.Popen([sys.executable, str(script)], env={**env, distributed.PROCESS_ID: str(i)}, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    outs = [_done(p, timeout=120) for p in procs]
    for rc, _, err in outs:
        assert rc == 0, err[-2000:]
    assert outs[0][1].strip().splitlines()[-1] == "[0.0, 1.0, 2.0, 3.0, 4.0] [0.0, 2.0, 4.0, 6.0, 8.0]"


@pytest.mark.slow
def test_fit_across_two_processes_takes_the_steps_of_one(simulated_folder, tmp_path, report_numbers):
    """Three drives, two processes (drives 0 and 2 on process 0, drive 1 on process 1): the per-drive
    terms are gathered and summed in the drives' order, so the fit is the one-process fit."""
    drives = [simulated_folder(120, seed).path for seed in (11, 12, 13)]
    common = ["fit", *drives, "--config", "gnss_ins", "--steps", "4"]
    runs = {}
    for name, extra in (("one", []), ("two", ["--processes", "2"])):
        d = tmp_path / name
        d.mkdir()
        runs[name] = (d, _navjax(*common, "--out", d / "p.toml", "--report", d / "fit.json", *extra))
    out = {}
    for name, (d, p) in runs.items():
        rc, stdout, stderr = _done(p)
        assert rc == 0, stderr[-2000:]
        out[name] = (d, stdout, stderr)
    (d1, s1, _), (d2, s2, e2) = out["one"], out["two"]
    r1, r2 = (json.loads((d / "fit.json").read_text()) for d in (d1, d2))
    assert r1["processes"] == 1 and r2["processes"] == 2
    assert r1["iterations"] == r2["iterations"] >= 1 and r1["stop_reason"] == r2["stop_reason"]
    for key in ("params", "param_path", "std_errors", "initial_loss", "final_loss", "log_likelihood",
                "measurement_rows"):
        a, b = report_numbers({key: r1[key]}), report_numbers({key: r2[key]})
        assert a.keys() == b.keys() and a, key
        for k in a:
            assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k
    assert (d2 / "p.toml").read_text() == (d1 / "p.toml").read_text()
    assert s2.count("fit gnss_ins: loss") == 1  # printed by process 0 only
    assert "Traceback" not in e2
    assert sorted(p.name for p in d2.iterdir()) == ["fit.json", "p.toml"]


def test_bad_input_across_processes_is_one_line(tmp_path):
    rc, out, err = _done(_navjax("montecarlo", "--runs", "0", "--processes", "2", "--report", tmp_path / "r.json"))
    assert rc == 2 and err.strip().splitlines() == ["navjax: error: field '--runs': must be positive, got 0"], err
    assert not (tmp_path / "r.json").exists()
    rc, _, err = _done(_navjax("montecarlo", "--processes", "0"))
    assert rc == 2 and err.strip() == "navjax: error: field '--processes': must be positive, got 0"
    env = {distributed.ADDRESS: "127.0.0.1:1", distributed.PROCESSES: "two", distributed.PROCESS_ID: "0"}
    rc, _, err = _done(_navjax("montecarlo", "--runs", "1", env=env))
    assert rc == 2 and err.strip() == "navjax: error: field 'JAX_NUM_PROCESSES': must be a whole number, got 'two'", err


def test_a_failed_worker_stops_the_run_with_one_line(tmp_path, monkeypatch, capsys):
    """The launcher (navjax.distributed.launch) stops every process when one fails and names it."""
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\nif [ \"$JAX_PROCESS_ID\" = 1 ]; then echo 'navjax: error: disk full' >&2; exit 2; fi\n"
                    "sleep 60\n")
    fake.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(fake))
    rc = distributed.launch(["montecarlo"], 3, grace_s=0.5)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == "navjax: error: process 1 of 3 failed (exit 2): navjax: error: disk full", err
