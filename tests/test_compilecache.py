"""navjax.compilecache: the persistent cache's switch and the memory-map guard."""

import jax
import jax.numpy as jnp

from navjax import compilecache


def test_memory_maps_are_counted():
    assert compilecache.memory_maps() > 0  # Linux: every process maps at least its interpreter


def test_the_guard_releases_compiled_programs_only_above_its_limit():
    f = jax.jit(lambda x: x * 2.0 + 1.0)
    assert float(f(jnp.float64(1.0))) == 3.0
    assert f._cache_size() == 1
    assert not compilecache.release_if_many_maps(max_maps=10**9)
    assert f._cache_size() == 1  # below the limit nothing is released
    assert compilecache.release_if_many_maps(max_maps=0)
    assert f._cache_size() == 0  # above it the compiled program is gone ...
    assert float(f(jnp.float64(2.0))) == 5.0  # ... and compiled again when next used


def test_the_heap_goes_back_after_a_long_compile(monkeypatch):
    """After an XLA compile of at least TRIM_AFTER_S the freed heap is handed back (malloc_trim);
    after a short one, or another event, nothing is done."""
    import sys

    from navjax import compilecache

    calls = []
    monkeypatch.setattr(compilecache, "trim_heap", lambda: calls.append(1) or True)
    compilecache._on_compile(compilecache._BACKEND_COMPILE, 10.0, 10.0 + compilecache.TRIM_AFTER_S)
    compilecache._on_compile(compilecache._BACKEND_COMPILE, 10.0, 10.0 + 0.5 * compilecache.TRIM_AFTER_S)
    compilecache._on_compile("/jax/core/compile/jaxpr_trace_duration", 0.0, 100.0)
    assert calls == [1]
    monkeypatch.undo()
    assert compilecache.trim_heap() is sys.platform.startswith("linux")
