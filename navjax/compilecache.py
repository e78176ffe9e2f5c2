"""JAX's persistent compilation cache for navjax's processes: a rerun loads its programs instead
of compiling them (the command line turns it on, :func:`enable`)."""

from __future__ import annotations

import os

OFF = ("off", "0", "no", "false", "none")
CACHE_MAX_BYTES = 2 << 30  # the persistent cache's cap on disk (least recently used go first)


def enable(path=None):
    """JAX's persistent compilation cache, in ``path``, else ``$NAVJAX_COMPILATION_CACHE``, else
    the user's cache folder: a rerun does not compile.  ``NAVJAX_COMPILATION_CACHE=off`` turns it
    off.  Takes effect before this process's first compile.

    The size cap is what turns on JAX's file lock around each read and write of the cache
    (``jax._src.lru_cache``): without it an entry is written in place, unlocked, while another
    navjax process may be reading it.

    Known: jaxlib 0.10.2 on CPU has aborted the process (SIGABRT) inside ``executable.serialize()``
    while writing a large program (a Fisher-scoring fit's) to the cache, three times in the test
    suite's workers and never yet in a command; a run that meets it can go on with
    ``NAVJAX_COMPILATION_CACHE=off`` (tests/conftest.py keeps the cache off in-process)."""
    import jax

    env = os.environ.get("NAVJAX_COMPILATION_CACHE", "").strip()
    if path is None and env.lower() in OFF:
        try:
            jax.config.update("jax_enable_compilation_cache", False)
        except Exception:  # noqa: BLE001
            pass
        return
    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = env or os.path.join(base, "navjax", "jax")
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    except Exception:  # a read-only home must not stop the run  # noqa: BLE001
        pass
