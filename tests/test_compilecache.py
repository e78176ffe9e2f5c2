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
