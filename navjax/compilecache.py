"""JAX's persistent compilation cache for navjax's processes: a rerun loads its programs instead
of compiling them (the command line turns it on, :func:`enable`)."""

from __future__ import annotations

import os

CACHE_MAX_BYTES = 2 << 30  # the persistent cache's cap on disk (least recently used go first)


def enable(path=None):
    """JAX's persistent compilation cache, in ``path`` or the user's cache folder: a rerun does
    not compile.  Takes effect before this process's first compile.

    The size cap is what turns on JAX's file lock around each read and write of the cache
    (``jax._src.lru_cache``): without it an entry is written in place, unlocked, and a second
    navjax process (or a test worker) that reads it half-written crashes in the executable's
    deserialization."""
    import jax

    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = os.path.join(base, "navjax", "jax")
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    except Exception:  # a read-only home must not stop the run  # noqa: BLE001
        pass
