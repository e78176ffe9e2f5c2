"""``navjax montecarlo`` (report, table, bad input), sharding over devices, and the outage protocols.

The two small studies run as subprocesses side by side: one with a single CPU device, one with
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (two CPU devices, so run_study shards
each chunk over both).  Same seed, same placements: the per-run metrics must agree.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import mc, protocols
from navjax.cli import main
from navjax.commands import montecarlo as mcc
from navjax.errors import NavjaxError
from navjax.sim import profiles, trajectory

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("gnss_ins", "full")
RUNS = 8
STUDY = ["montecarlo", "--params", "paper", "--profile", "campus", "--runs", str(RUNS), "--chunk", "8",
         "--configs", ",".join(CONFIGS), "--lengths", "10,20", "--outage-length", "20", "--pre", "30",
         "--duration", "200", "--placement", "curve", "--seed", "3"]


def _env(devices: int):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["JAX_PLATFORMS"] = "cpu"
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"  # navjax's default: one per core
    return env


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """The same study with 1 and with 2 devices, and as 2 processes of one jax.distributed run
    (``--processes 2``, one device each), in parallel; {1 | 2 | "processes": (folder, stdout, stderr)}."""
    root = tmp_path_factory.mktemp("mc")
    procs = {}
    for n in (1, 2, "processes"):
        d = root / f"dev{n}"
        argv = [sys.executable, "-m", "navjax.cli", *STUDY, "--report", str(d / "mc.json"),
                "--save-runs", str(d / "runs.npz")]
        if n == 1:
            argv += ["--table", str(d / "mc.md"), "--plot", str(d / "mc.png")]
        if n == "processes":
            argv += ["--table", str(d / "mc.md"), "--processes", "2"]
        procs[n] = (d, subprocess.Popen(argv, env=_env(n if n != "processes" else 1), cwd=ROOT, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True))
    out = {}
    for n, (d, p) in procs.items():
        try:
            stdout, stderr = p.communicate(timeout=400)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
        assert p.returncode == 0, stderr[-2000:]
        out[n] = (d, stdout, stderr)
    return out


# --------------------------------------------------------------------------------- the command


def test_report_keys(studies, check_timings):
    d, stdout, stderr = studies[1]
    r = json.loads((d / "mc.json").read_text())
    # a fresh process (python -m navjax.cli): import counts from the process start
    t = check_timings(r, ("read", "prepare", "montecarlo", "summary", "plot", "write"))
    assert t["import"] > 0.05 and t["montecarlo"] > 0
    assert r["runs"] == RUNS and r["windows"] == 2 * RUNS
    assert "seed" in r["run_definition"] and r["wall_s"] > 0 and r["runs_per_minute"] > 0
    assert r["outage_length_s"] == 20
    for name in CONFIGS:
        c = r["configs"][name]
        for k in ("horizontal_error_m", "vertical_error_m", "max_horizontal_error_m", "error_percent_of_distance"):
            assert set(c[k]) == {"mean", "rms", "p50", "p95"}
        assert c["predicted_horizontal_sigma_m"] > 0 and c["predicted_vertical_sigma_m"] > 0
        assert c["runs"] == RUNS and c["faults"] == 0
        for L in ("10", "20"):
            assert r["lengths"][L]["configs"][name]["runs"] == RUNS
        assert r["lengths"]["20"]["configs"][name] == c  # top level = --outage-length
        # a longer outage drifts further
        assert r["lengths"]["20"]["configs"][name]["horizontal_error_m"]["rms"] > \
            r["lengths"]["10"]["configs"][name]["horizontal_error_m"]["rms"]
        k = r["consistency"]["configs"][name]
        for axis, e, s in (("horizontal", "horizontal_error_m", "predicted_horizontal_sigma_m"),
                           ("vertical", "vertical_error_m", "predicted_vertical_sigma_m")):
            ratio = c[s] / c[e]["rms"]
            assert k[axis]["ratio"] == pytest.approx(ratio, rel=1e-12)
            assert k[axis]["pass"] == (abs(ratio - 1) <= 0.15)
            lo, hi = k[axis]["interval_if_consistent"]
            assert lo < 1 < hi
        assert k["pass"] == (k["horizontal"]["pass"] and k["vertical"]["pass"])
    assert r["consistency"]["all_pass"] == all(v["pass"] for v in r["consistency"]["configs"].values())
    assert r["params"]["gnss"]["pos_sigma_h_m"] == 1.5 and r["sensors"] == r["params"]
    assert r["machine"]["device_count"] == 1 and r["machine"]["cpu_count"] >= 1 and r["machine"]["platform"]
    assert r["command_line"].startswith("navjax montecarlo ") and "--lengths 10,20" in r["command_line"]
    assert r["placement"]["kind"] == "curve" and r["placement"]["count"] >= 1
    assert "montecarlo" in stderr  # the progress bar


def test_two_processes_give_the_table_of_one(studies, report_numbers):
    """``--processes 2`` (navjax.distributed: the runs sharded over the devices of two processes)
    gives the one-process study: every summary figure to 1e-9, the per-run metrics too, the
    same table; process 0 alone prints and writes."""
    d1, _, _ = studies[1]
    dp, stdout, stderr = studies["processes"]
    r1, rp = (json.loads((d / "mc.json").read_text()) for d in (d1, dp))
    assert r1["processes"] == 1 and rp["processes"] == 2
    assert rp["machine"]["device_count"] == 2  # the global devices: one per process
    for key in ("configs", "lengths", "consistency"):
        a, b = report_numbers(r1[key]), report_numbers(rp[key])
        assert a.keys() == b.keys() and len(a) > 20
        for k in a:
            assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), (key, k)
    runs1, runsp = (np.load(d / "runs.npz") for d in (d1, dp))
    for k in runs1.files:
        if runs1[k].dtype.kind == "f":
            np.testing.assert_allclose(runsp[k], runs1[k], rtol=1e-9, atol=1e-12, err_msg=k)
    assert (dp / "mc.md").read_text() == (d1 / "mc.md").read_text()
    assert stdout.count("| configuration |") == 2  # the two lengths' tables, printed once (by process 0)
    assert "Traceback" not in stderr
    assert sorted(p.name for p in dp.iterdir()) == ["mc.json", "mc.md", "runs.npz"]


def test_table_and_plot(studies):
    d, stdout, _ = studies[1]
    r = json.loads((d / "mc.json").read_text())
    md = (d / "mc.md").read_text()
    assert md.count("| configuration |") == 2  # one table per length
    assert "10-s GNSS outage" in md and "20-s GNSS outage" in md
    assert md in stdout  # also printed
    for L, table in zip(("10", "20"), md.split("**")[2::2]):
        rows = [line for line in table.splitlines() if line.startswith("| ") and "configuration" not in line]
        assert [row.split("|")[1].strip() for row in rows] == list(CONFIGS)
        for row, name in zip(rows, CONFIGS):
            cells = [x.strip() for x in row.strip("|").split("|")]
            s = r["lengths"][L]["configs"][name]
            assert cells[3] == f"{s['horizontal_error_m']['rms']:.2f}"
            assert cells[7] == f"{s['vertical_error_m']['rms']:.2f}"
            assert cells[-2] == f"{s['predicted_horizontal_sigma_m']:.2f}"
    assert (d / "mc.png").stat().st_size > 20_000
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]  # atomic writes leave no temp files


def test_runs_repeat_each_length_and_cycle_placements(studies):
    d, _, _ = studies[1]
    r = json.loads((d / "mc.json").read_text())
    st = mcc.load_runs(d / "runs.npz")
    assert st.configs == CONFIGS
    np.testing.assert_array_equal(st.lengths, [10] * RUNS + [20] * RUNS)
    P = r["placement"]["starts_s"]
    np.testing.assert_array_equal(st.starts_s, [P[i % len(P)] for i in range(RUNS)] * 2)
    m = st.metrics
    # same seed and placement for both lengths: identical until the shorter outage ends
    np.testing.assert_allclose(m.h_error_curve[RUNS:, :, :10], m.h_error_curve[:RUNS, :, :10], rtol=1e-9)
    assert np.all(np.isnan(m.h_error_curve[:RUNS, :, 10:]))
    assert np.all(m.distance_m[RUNS:] > m.distance_m[:RUNS])


def test_sharding_two_devices_same_metrics(studies):
    """The 2-device run saw 2 devices and gives the 1-device run's metrics.

    Not bit for bit: the partitioned program rounds a few height sums differently, ~1e-13 m."""
    r1 = json.loads((studies[1][0] / "mc.json").read_text())
    r2 = json.loads((studies[2][0] / "mc.json").read_text())
    assert r1["machine"]["device_count"] == 1
    assert r2["machine"]["device_count"] == 2 and len(r2["machine"]["devices"]) == 2
    a, b = mcc.load_runs(studies[1][0] / "runs.npz"), mcc.load_runs(studies[2][0] / "runs.npz")
    np.testing.assert_array_equal(a.starts_s, b.starts_s)
    for name, x, y in zip(a.metrics._fields, a.metrics, b.metrics):
        if x.dtype.kind in "iub":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12, err_msg=name)
    assert r1["placement"] == r2["placement"]


BAD = [
    (["--configs", "gnss_ins,bogus"], "unknown configuration"),
    (["--runs", "0"], "--runs"),
    (["--runs", "-2"], "--runs"),
    (["--lengths", "10,2.5"], "whole number"),
    (["--lengths", "0,10"], "whole number"),
    (["--lengths", "10,10"], "repeated"),
    (["--outage-length", "abc"], "whole number"),
    (["--chunk", "0"], "--chunk"),
    (["--duration", "40"], "does not fit"),
    (["--params", "no/such/file.toml"], "not found"),
]


@pytest.mark.parametrize("extra,needle", BAD)
def test_bad_input_is_one_line_exit_2(extra, needle, capsys, tmp_path):
    base = ["montecarlo", "--runs", "4", "--pre", "30", "--lengths", "10,20", "--report", str(tmp_path / "r.json")]
    assert main(base + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("navjax: error:") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "r.json").exists()


def test_no_curve_in_profile_is_an_error(capsys):
    assert main(["montecarlo", "--profile", "static", "--runs", "2", "--pre", "10", "--outage-length", "10",
                 "--duration", "60"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no curve" in err, err


def test_parsers():
    from navjax import mcplan

    assert mcplan.parse_lengths("10, 20,60.0") == (10, 20, 60) == mcplan.parse_lengths([10, 20.0, "60"])
    assert mcplan.parse_configs("full,gnss_ins") == ("full", "gnss_ins") == mcplan.parse_configs(["full", "gnss_ins"])
    for bad in ("", "10,-5", "1e400", "nan", "10,10"):
        with pytest.raises(NavjaxError, match="field 'lengths'"):
            mcplan.parse_lengths(bad)
    with pytest.raises(NavjaxError, match="field 'configs'.*unknown configuration 'odo'"):
        mcplan.parse_configs("full,odo")


# ------------------------------------------------------------------------------------ protocols


@pytest.fixture(scope="module")
def vehicle():
    return trajectory.ideal_imu(profiles.get("campus"), duration_s=200.0)


def test_kfgins_schedule():
    t0, t1 = 100.0, 1100.0
    sched = protocols.kfgins(t0, t1)
    assert len(sched) == 3
    for shift, w in zip((0.0, 60.0, 120.0), sched):
        assert w[0][0] == t0 + shift
        assert all(b - a == 60.0 for a, b in w)
        assert all(w[i + 1][0] - w[i][0] == 180.0 for i in range(len(w) - 1))
        assert w[-1][1] <= t1
    # together they tile the drive: contiguous, no overlap, the uncovered tail shorter than a window
    allw = sorted(x for w in sched for x in w)
    assert allw[0][0] == t0
    assert all(allw[i + 1][0] == allw[i][1] for i in range(len(allw) - 1))
    assert t1 - allw[-1][1] < 60.0
    settled = protocols.kfgins(t0, t1, settle=180.0)
    assert settled[0][0][0] == t0 + 180.0


def test_on_curves_starts_where_the_vehicle_turns(vehicle):
    t = np.asarray(vehicle.t)
    yaw = np.asarray(vehicle.w_nb_b[:, 2])
    thr, L, t_min = 5.0, 20.0, 31.0
    w = protocols.on_curves(t, yaw, L, n=10**6, t_min=t_min, min_rate_deg_s=thr)
    starts = np.array([a for a, _ in w])
    assert all(b - a == L for a, b in w)
    rate = np.abs(np.rad2deg(yaw))
    expected = [s for s in np.arange(np.ceil(t_min), t[-1] - L) if rate[np.searchsorted(t, s)] >= thr]
    assert 0 < len(starts) < len(np.arange(np.ceil(t_min), t[-1] - L))  # some seconds are not in a curve
    np.testing.assert_array_equal(starts, expected)
    assert np.all(rate[np.searchsorted(t, starts)] >= thr) and np.all(starts == np.round(starts))
    spaced = protocols.on_curves(t, yaw, L, n=10**6, t_min=t_min, min_rate_deg_s=thr, min_gap=10.0)
    assert np.all(np.diff([a for a, _ in spaced]) >= 10.0)
    assert len(protocols.on_curves(t, yaw, L, n=3, t_min=t_min)) == 3
    with pytest.raises(NavjaxError):
        protocols.on_curves(t, yaw, L, n=5, t_min=t_min, min_rate_deg_s=1e4)


def test_random_windows_bounds_and_key():
    k = jax.random.PRNGKey(7)
    w = protocols.random_windows(k, 500, 20.0, 31.0, 200.0)
    a = np.array([x for x, _ in w])
    assert len(w) == 500 and np.all(a >= 31.0) and np.all(a + 20.0 <= 200.0) and np.all(a == np.floor(a))
    assert len(set(a.tolist())) > 50
    assert w == protocols.random_windows(k, 500, 20.0, 31.0, 200.0)
    assert w != protocols.random_windows(jax.random.PRNGKey(8), 500, 20.0, 31.0, 200.0)
    with pytest.raises(NavjaxError):
        protocols.random_windows(k, 5, 200.0, 31.0, 200.0)


def test_chunk_size_is_a_multiple_of_the_devices():
    """The chunk the study runs and the report states (navjax.mc.chunk_size): 32 per device by
    default, an asked-for size rounded down to whole devices, at least one run per device."""
    two = [object(), object()]
    assert mc.chunk_size(None, two) == 64 and mc.chunk_size(None, two[:1]) == 32
    assert mc.chunk_size(65, two) == 64 and mc.chunk_size(1, two) == 2 and mc.chunk_size(7, two[:1]) == 7
