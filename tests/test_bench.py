"""Smoke test of the speed benchmark (navjax.bench.suite, ``navjax bench``): runs, not speeds.

The suite runs at its tiny size (a 120-s campus drive: 60 s standstill for the start-up, then
driving) and the report must have every key, with positive numbers where a section ran.  No
timing target is asserted.  On the 2-core CI machine every section compiles its own large
program (filter 5 s, gradient 25-35 s, peak-RSS child 40 s, Monte Carlo 40 s, fit gradient and
Hessian 90 s: about 3.5 minutes in all), so the default test runs the drive, filter, NumPy and
pyins sections (about 30 s) and the test of every section is marked slow (``pytest -m slow``).
"""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from navjax.bench import suite as SUITE
from navjax.commands import bench as bench_cmd

# the peer runs where pyins is installed (the `bench` extra); CI's test install has no pyins
FAST = ("filter", "numpy") + (("pyins",) if importlib.util.find_spec("pyins") else ())


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _check(report, sections):
    for k in SUITE.KEYS:
        assert k in report and k in report["targets"]
    for k in ("machine", "date", "sizes", "targets", "peers", "wall_s", "all_pass"):
        assert k in report
    for k in ("platform", "cpu_model", "cpu_count", "jax", "jaxlib", "numpy", "device"):
        assert k in report["machine"]
    assert not report.get("errors"), report.get("errors")
    assert report["sections"] == [s for s in SUITE.SECTIONS if s in sections]
    ran = {
        "filter": ["filter_s_per_hour"],
        "grad": ["grad_s_per_hour", "grad_over_filter"],
        "numpy": ["numpy_s_per_hour"],
        "peak_rss": ["peak_rss_mb"],
        "montecarlo": ["montecarlo_runs_per_minute", "montecarlo_config_runs_per_minute"],
        "fit": ["fit_s_10min", "fit_s_10min_adam"],
        "end_to_end": ["run_1h_cold_s", "run_1h_warm_s"],
    }
    for s, keys in ran.items():
        for k in keys:
            if s in sections:
                assert _positive(report[k]), (k, report[k])
            else:
                assert report[k] is None
    if "filter" in sections and "numpy" in sections:
        assert _positive(report["speedup_vs_numpy"])
    if "filter" in sections:
        assert report["compile_s"] >= 0.0
        assert report["drive"]["profile"] == "campus" and report["drive"]["config"] == "full"
        f = report["details"]["filter"]  # every timed repeat, so that a reader sees the spread
        assert len(f["runs_s"]) == f["repeats"] and min(f["runs_s"]) == f["run_s"]
    for s in sections:  # the machine's load around each section
        if s in report["load_average"]:
            la = report["load_average"][s]
            assert set(la) == {"start", "end"}
            assert all(x is None or (len(x) == 3 and min(x) >= 0.0) for x in la.values())
    assert "filter" not in sections or "filter" in report["load_average"]
    for k, t in report["targets"].items():
        assert set(t) == {"target", "value", "pass"}
        assert t["pass"] in (None, True, False)
        if t["value"] is not None and t["target"] is not None:
            assert isinstance(t["pass"], bool)
    if "pyins" in sections:
        py = report["peers"]["pyins"]
        if "error" not in py:
            for k in ("wall_s", "horizontal_rms_m", "navjax_wall_s", "navjax_horizontal_rms_m"):
                assert _positive(py[k]), (k, py[k])
            # the same 15-state problem on the same drive: both solutions close to the truth
            assert py["horizontal_rms_m"] < 5.0 and py["navjax_horizontal_rms_m"] < 5.0
    json.dumps(report, default=SUITE._json_default)  # serializable


def test_bench_smoke(tmp_path):
    report = SUITE.run_suite(SUITE.Sizes.tiny(), workdir=tmp_path, sections=FAST, quick=True)
    _check(report, FAST)
    out = tmp_path / "bench.json"
    SUITE.write_report(out, report)
    back = json.loads(out.read_text())
    assert back["filter_s_per_hour"] == report["filter_s_per_hour"]


@pytest.mark.slow
def test_bench_every_section(tmp_path):
    report = SUITE.run_suite(SUITE.Sizes.tiny(), workdir=tmp_path, quick=True)
    _check(report, SUITE.DEFAULT_SECTIONS)
    assert report["montecarlo_chunk"] == SUITE.Sizes.tiny().mc_chunk


def test_cli_registered_and_sections_checked(tmp_path, capsys):
    from navjax import cli

    args = cli.build_parser().parse_args(["bench", "--report", str(tmp_path / "b.json"), "--quick",
                                          "--sections", "filter,nope"])
    assert args.func is bench_cmd.cmd_bench
    assert cli.main(["bench", "--report", str(tmp_path / "b.json"), "--sections", "filter,nope"]) == 2
    assert "unknown section" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_importable_without_pyins():
    """The subcommand and the suite load without pyins; the peer then records an error."""
    code = (
        "import sys; sys.modules['pyins'] = None\n"
        "from navjax.commands import bench\n"
        "from navjax.bench import suite as s\n"
        "r = s.bench_pyins(None)\n"
        "assert set(r) == {'error'} and 'python-ins' in r['error'], r\n"
        "print('ok')\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().endswith("ok")


def test_cli_end_to_end_section_and_timings(tmp_path, check_timings):
    """``navjax bench --sections end_to_end``: ``navjax run`` twice as a fresh process on the bench
    drive (here 120 s), with an empty compilation cache and then with the same cache; the
    bench's own report has timings_s too."""
    from navjax import cli

    rep = tmp_path / "b.json"
    assert cli.main(["bench", "--report", str(rep), "--quick", "--hours", "0.01", "--no-peers",
                     "--sections", "end_to_end", "--workdir", str(tmp_path / "w")]) == 0
    r = json.loads(rep.read_text())
    check_timings(r, ("bench", "write"))
    assert not r.get("errors"), r.get("errors")
    e = r["details"]["end_to_end"]
    assert r["run_1h_cold_s"] == e["cold"]["wall_s"] and r["run_1h_warm_s"] == e["warm"]["wall_s"]
    for name in ("cold", "warm"):
        t = check_timings(e[name], ("read", "prepare", "filter", "write"))
        assert t["total"] <= e[name]["wall_s"] and e[name]["exit"] == 0
    # the warm run loads what the cold one compiled: less compile time, the same answer
    assert e["warm"]["timings_s"]["compile"] < e["cold"]["timings_s"]["compile"]
    assert e["warm"]["log_likelihood"] == e["cold"]["log_likelihood"]
    assert r["targets"]["run_1h_cold_s"]["target"] == "<= 10" and r["targets"]["run_1h_warm_s"]["target"] == "<= 3"
