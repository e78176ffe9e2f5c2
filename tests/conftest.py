"""Shared test configuration.  Keep it small: other test files add their own fixtures."""

import os

# The suite spends most of its time compiling XLA programs, not running them, so it compiles with
# LLVM's cheap passes: the same programs, slower machine code, and rounding-level differences
# (a 5-min simulated run: 1e-9 relative at most, in a covariance element).  This cut the
# compile-bound tests by 30-45 % (session 19).  Importing navjax then adds its own option
# (navjax.xla: the older fusion emitters); with both, test_demo, test_buckets'
# padded-fit-loss test and test_filter's gradient test took 245 s in one process against 279 s
# with navjax's option alone (session 20).  A user's XLA_FLAGS win; the subprocesses that
# tests start inherit them; benchmarks/ and `navjax bench` never see this.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")

import jax  # noqa: E402
from hypothesis import settings

import navjax  # noqa: F401  (turns on jax_enable_x64)

jax.config.update("jax_numpy_dtype_promotion", "standard")

# In a test worker JAX's persistent compilation cache stays off, whatever the code under test asks
# for (`navjax.cli.main` turns it on for the rest of a process, `navjax bench --compile-cache` too):
# the programs a worker compiled then go nowhere else, and the workers' aborts (see below)
# are not mixed with the cache's serialization.  The commands that tests run as subprocesses still
# use the cache, as a user's do (tests/test_buckets.py, tests/test_bench.py).
from navjax import compilecache  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)
compilecache.enable = lambda path=None: None

# A worker compiles hundreds of XLA programs, and each CPU executable keeps memory maps.  At
# Linux's default vm.max_map_count the next mmap fails and XLA aborts: the likeliest cause of the
# workers' SIGABRTs (CI at 389e713, three local runs, always late in a worker's life, never in a
# test run alone).  So after each test JAX's caches are cleared once the worker holds more than
# compilecache.MAX_MAPS maps; the next tests recompile what they use.
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _bounded_memory_maps():
    yield
    compilecache.release_if_many_maps()


# JIT compilation makes the first example of a test slow, so no per-example deadline.  The suite
# draws the same examples at every run (derandomize): a fuzz test that finds a new case makes its
# own run red, not somebody's later one.  HYPOTHESIS_PROFILE=explore draws new examples at random
# (that is how the NMEA soup of tests/test_adapters_fuzz.py found the two GGA cases of session 17).
settings.register_profile("ci", deadline=None, derandomize=True)
settings.register_profile("explore", deadline=None, derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# --- simulated drive folders, cached per session ---------------------------------------------------

import functools  # noqa: E402

import pytest  # noqa: E402


@functools.lru_cache(maxsize=None)
def _simulated_folder(tmpdir: str, duration_s: float, seed: int, sensors: str = "paper"):
    from pathlib import Path

    from navjax import params as prm
    from navjax import sim
    from navjax.io import read_drive, write_drive

    p = prm.load(sensors)
    drive = sim.simulate(sim.profiles.get("campus"), p, jax.random.PRNGKey(seed), duration_s=duration_s)
    arrays = sim.to_folder_arrays(drive)
    config = arrays.pop("config")
    tag = "" if sensors == "paper" else "_" + Path(sensors).stem
    path = Path(tmpdir) / f"campus_{duration_s:g}s_seed{seed}{tag}"
    write_drive(path, config=config, **arrays)
    return read_drive(path)


@pytest.fixture(scope="session")
def simulated_folder(tmp_path_factory):
    """``simulated_folder(duration_s, seed)``: a campus drive with the paper sensors, read back
    through the drive-folder reader (cached for the session)."""
    root = str(tmp_path_factory.mktemp("drives"))
    return lambda duration_s, seed=0, sensors="paper": _simulated_folder(root, float(duration_s), int(seed), str(sensors))


def _check_timings(report: dict, stages=()) -> dict:
    """A report's ``timings_s`` (navjax.timing): the standard keys and ``stages``, every value
    finite and >= 0, and the parts adding up to ``total``."""
    import math

    t = report["timings_s"]
    for k in ("import", "compile", "other", "total", *stages):
        assert k in t, (k, t)
    for k, v in t.items():
        assert isinstance(v, float) and math.isfinite(v) and v >= 0.0, (k, v)
    parts = sum(v for k, v in t.items() if k != "total")
    assert parts == pytest.approx(t["total"], abs=2e-5 * len(t) + 1e-3 * t["total"]), t
    assert isinstance(report["compiled_programs"], int) and report["compiled_programs"] >= 0
    return t


def _check_score_and_information(prep, init, spec, config):
    """The Fisher-scoring score of ``tuning.loss.make_loss`` on one prepared drive (gate on) is the
    exact gradient of the log-likelihood, nonzero in every key, and the information is symmetric
    and positive definite; returns ``(score, information)``."""
    import jax.numpy as jnp
    import numpy as np

    from tuning.loss import Problem, make_loss
    from tuning.parameters import to_unconstrained

    loss = make_loss(Problem((prep,), init, spec, config, 0.9999), to_unconstrained(init, spec))
    u = np.asarray(to_unconstrained(init, spec))
    score, info = (np.asarray(x) for x in loss.score_and_fisher(u))
    grad = -np.asarray(jax.grad(loss.neg_log_posterior)(jnp.asarray(u)))
    np.testing.assert_allclose(score, grad, rtol=1e-7, atol=1e-9)
    assert np.all(np.abs(score) > 0)
    np.testing.assert_allclose(info, info.T, rtol=1e-10, atol=1e-12)
    assert np.linalg.eigvalsh(info)[0] > 0
    return score, info


@pytest.fixture
def check_score_and_information():
    """``check_score_and_information(prep, init, spec, config)``: see :func:`_check_score_and_information`."""
    return _check_score_and_information


def _same_to_rounding(actual, desired, err_msg="", rtol=1e-13):
    """Two arrays that two compiled programs computed with the same arithmetic (a padded and an
    unpadded run, with and without an extra output): equal to ``rtol`` relative, and to ``rtol``
    times the array's largest magnitude where an element is near zero (an angle near 0, a sum
    that cancels); integers and booleans exactly.  XLA fuses two programs differently, so "the
    same bits" is not a property of navjax's arithmetic: with the CPU backend's older fusion
    emitters (navjax.xla, session 20) such pairs differ by 1-2 units in the last place."""
    import numpy as np

    a, d = np.asarray(actual), np.asarray(desired)
    assert a.shape == d.shape, (err_msg, a.shape, d.shape)
    if not np.issubdtype(d.dtype, np.inexact):
        np.testing.assert_array_equal(a, d, err_msg=err_msg)
        return
    finite = np.isfinite(d)
    scale = float(np.max(np.abs(d[finite]))) if finite.any() else 0.0
    np.testing.assert_allclose(a, d, rtol=rtol, atol=rtol * scale, err_msg=err_msg)


@pytest.fixture
def same_to_rounding():
    """``same_to_rounding(actual, desired, err_msg="", rtol=1e-13)``: see :func:`_same_to_rounding`."""
    return _same_to_rounding


@pytest.fixture
def check_timings():
    """``check_timings(report, stages)``: see :func:`_check_timings`."""
    return _check_timings


def _report_numbers(report) -> dict:
    """``{key path: float}`` of every number in a JSON report (booleans left out), the key paths of
    tools/compare_reports.py's ``flatten`` (``.configs.full.horizontal_error_m.rms``, ``[0]``)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "compare_reports", Path(__file__).resolve().parents[1] / "tools" / "compare_reports.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return {k: float(v) for k, v in tool.flatten(report)
            if isinstance(v, (int, float)) and not isinstance(v, bool)}


@pytest.fixture
def report_numbers():
    """``report_numbers(report)``: see :func:`_report_numbers`."""
    return _report_numbers
