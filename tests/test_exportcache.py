"""navjax.exportcache: a traced program stored once (jax.export) and loaded, not traced, the next
time; the same answer; a new entry for other shapes or static arguments; off unless enabled."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import exportcache

traced = []


@partial(jax.jit, static_argnames=("power",))
def _f(x, tree, *, power):
    traced.append(power)  # runs only while tracing
    return jnp.sum(x**power) + tree["a"] @ tree["b"], x * 2.0


@pytest.fixture
def cache(tmp_path):
    exportcache.enable(tmp_path / "export")
    yield tmp_path / "export"
    exportcache.disable()


def test_a_stored_program_is_loaded_not_traced(cache):
    x = jnp.arange(5.0)
    tree = {"a": jnp.ones(3), "b": jnp.arange(3.0)}
    want = (float(np.sum(np.arange(5.0) ** 3) + 3.0), np.arange(5.0) * 2.0)
    jax.clear_caches()  # (jit's own cache would hide a trace)
    traced.clear()
    got = exportcache.call("f", _f, (x, tree), {"power": 3})
    assert traced == [3] and len(list(cache.iterdir())) == 1  # traced once, to export it
    assert float(got[0]) == want[0]
    np.testing.assert_array_equal(np.asarray(got[1]), want[1])
    jax.clear_caches()
    exportcache._LOADED.clear()  # as in a new process
    traced.clear()
    again = exportcache.call("f", _f, (x + 1.0, tree), {"power": 3})  # new values, same shapes
    assert traced == []  # loaded from the entry
    np.testing.assert_array_equal(np.asarray(again[1]), np.asarray(x + 1.0) * 2.0)
    assert float(again[0]) == float(jnp.sum((x + 1.0) ** 3) + 3.0)
    jax.clear_caches()
    exportcache.call("f", _f, (jnp.arange(6.0), tree), {"power": 3})  # another shape
    exportcache.call("f", _f, (x, tree), {"power": 2})  # another static argument
    assert traced == [3, 2] and len(list(cache.iterdir())) == 3


def test_a_program_of_static_arguments_only(cache):
    """navjax.mcplan's profile trajectory: no array argument, a NamedTuple out, a profile (a
    hashable dataclass) as a static argument."""
    from navjax import mcplan
    from navjax.sim import profiles, trajectory

    setup = mcplan.Setup(profile="campus", outage_length=5, pre=3, duration=80)
    want = trajectory.ideal_imu(profiles.get("campus"), duration_s=80.0, imu_rate_hz=50.0)
    got = setup.vehicle()
    (entry,) = cache.iterdir()
    assert entry.name.startswith("ideal_imu-") and isinstance(got, trajectory.Trajectory)
    exportcache._LOADED.clear()  # as in a new process: loaded from the entry
    again = setup.vehicle()
    for a, b, c in zip(want, got, again):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-13, atol=1e-13 * float(np.max(np.abs(a))))
        np.testing.assert_array_equal(np.asarray(c), np.asarray(b))


def test_a_damaged_entry_is_exported_again(cache):
    x, tree = jnp.arange(4.0), {"a": jnp.ones(2), "b": jnp.ones(2)}
    exportcache.call("g", _f, (x, tree), {"power": 1})
    (entry,) = cache.iterdir()
    entry.write_bytes(b"not an export")
    jax.clear_caches()
    exportcache._LOADED.clear()
    traced.clear()
    got = exportcache.call("g", _f, (x, tree), {"power": 1})
    assert traced == [1] and float(got[0]) == 8.0
    assert entry.read_bytes() != b"not an export"


def test_off_it_calls_the_function():
    exportcache.disable()
    traced.clear()
    x, tree = jnp.arange(7.0), {"a": jnp.ones(2), "b": jnp.ones(2)}
    got = exportcache.call("h", _f, (x, tree), {"power": 5})
    assert float(got[0]) == float(jnp.sum(x**5) + 2.0)
    assert traced == [5]


def test_the_folder_is_capped_least_recently_used_first(tmp_path):
    import os
    import time

    for i, name in enumerate(("old", "mid", "new")):
        f = tmp_path / f"{name}.jaxexport"
        f.write_bytes(b"x" * 100)
        os.utime(f, (time.time() - 100 + i, time.time() - 100 + i))
    exportcache._prune(tmp_path, max_bytes=250)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mid.jaxexport", "new.jaxexport"]


def test_a_program_is_loaded_once_per_process(cache):
    """The second call in a process uses the jitted program it has: no read, no new compile."""
    from navjax import timing

    x, tree = jnp.arange(3.0), {"a": jnp.ones(2), "b": jnp.ones(2)}
    exportcache.call("k", _f, (x, tree), {"power": 2})
    xs = [x + i for i in range(3)]
    n0 = timing.programs_compiled()
    got = [exportcache.call("k", _f, (xi, tree), {"power": 2}) for xi in xs]
    assert timing.programs_compiled() == n0
    for i, g in enumerate(got):
        assert float(g[0]) == float(np.sum((np.arange(3.0) + i) ** 2) + 2.0)


def test_an_environment_variable_turns_it_off(tmp_path, monkeypatch):
    monkeypatch.setenv("NAVJAX_EXPORT_CACHE", "off")
    exportcache.enable(tmp_path / "export")
    assert exportcache._DIR[0] is None and not (tmp_path / "export").exists()
    monkeypatch.delenv("NAVJAX_EXPORT_CACHE")
    exportcache.enable(tmp_path / "export")
    assert exportcache._DIR[0] == tmp_path / "export"
    exportcache.disable()
