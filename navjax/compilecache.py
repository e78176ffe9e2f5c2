"""JAX's persistent compilation cache for navjax's processes: a rerun loads its programs instead
of compiling them (the command line turns it on, :func:`enable`)."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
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

    A process that compiles many programs can abort (SIGABRT) for another reason, the memory-map
    limit: see :func:`release_if_many_maps`."""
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
        return
    from navjax import exportcache

    exportcache.enable(str(path).rstrip("/\\") + "-export")  # the traced programs (beside: JAX prunes its own folder)


MAX_MAPS = 30000  # half of Linux's default vm.max_map_count (65530)


def memory_maps() -> int:
    """The number of memory maps this process holds (``/proc/self/maps``; 0 where there is none)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


def release_if_many_maps(max_maps: int = MAX_MAPS) -> bool:
    """Clear JAX's in-memory caches of compiled programs when this process holds more than
    ``max_maps`` memory maps; True when it did.

    Each compiled CPU executable keeps some memory maps (a test worker gained about 4000 a minute),
    and at Linux's ``vm.max_map_count`` (65530 by default) the next mmap fails and XLA aborts the
    process (SIGABRT), late in a long session, in whatever program comes next.
    ``jax.clear_caches()`` releases them; the programs used afterwards are compiled again (or
    loaded from the persistent cache).  Call it between the steps of a long notebook or script that
    runs many different fits or studies; tests/conftest.py calls it after every test."""
    if memory_maps() <= max_maps:
        return False
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
    return True


TRIM_AFTER_S = 1.0  # a backend compile at least this long hands back the heap it freed
_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_trimming = [False]


def trim_heap() -> bool:
    """Give the memory freed on the C heap back to the system (glibc's ``malloc_trim(0)``); False
    where there is no glibc.  XLA's compiler frees its working memory (about 0.45 GB for the
    filter) when it is done, but glibc keeps it in the process, so a command's peak was that
    plus everything it allocated afterwards: `navjax run` on a 10-hour drive with a cold
    compilation cache peaked at 1.81 GB without the trim and 1.56 GB with it
    (benchmarks/long_drive.py, README "Long drives")."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's ``malloc_trim``, looked up once (``find_library`` may run ``ldconfig``); None
    without it."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c")).malloc_trim
    except (OSError, AttributeError, TypeError):  # no C library found, or not glibc
        return None


def _on_compile(event: str, start: float, end: float, **_kw) -> None:
    if event == _BACKEND_COMPILE and end - start >= TRIM_AFTER_S:
        trim_heap()


def trim_after_compiles() -> None:
    """From now on, :func:`trim_heap` after every XLA compile of at least TRIM_AFTER_S (the
    command line turns it on; a short compile frees too little to be worth the call)."""
    if not _trimming[0]:
        import jax

        jax.monitoring.register_event_time_span_listener(_on_compile)
        _trimming[0] = True
