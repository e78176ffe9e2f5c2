"""A binary cache of the drive folder's parsed text tables, beside them (docs/formats.md).

Parsing a 10-hour drive's text (250 MB of ``imu.txt``, 320 MB of ``truth.nav``) takes about 12 s
even in NumPy's C reader; loading the parsed arrays takes a fraction of a second.  So a large
file's table is kept in ``DRIVE/.navjax-cache/<file>.npz`` with the file's size and modification
time (ns): a later read whose file has the same size and time loads the arrays instead of
parsing the text.  Only the parse is cached: validation and alignment run on the loaded table as
on a fresh one, so a change to them never meets a stale result.

When it is written, and when not:

- only for files of at least :data:`MIN_BYTES` (small files parse faster than a cache loads);
- not for a file modified less than :data:`SETTLE_S` ago: a rewrite of the same size within the
  clock's tick would keep its time, so only a file that has settled is trusted by its time;
- never where the folder cannot be written (a read-only data set): the read goes on uncached;
- not at all with ``NAVJAX_NO_CACHE=1`` in the environment.

The cache file is written to a temporary name and renamed, so readers never see half of one; an
unreadable or mismatched cache file is ignored and replaced.  ``rm -r DRIVE/.navjax-cache`` drops
it.
"""

from __future__ import annotations

import os
import time
import uuid
import zipfile
from pathlib import Path

import numpy as np

from navjax.io.textfiles import read_table_lines

CACHE_DIR = ".navjax-cache"
VERSION = 1  # of the cache files' layout; a reader of another version parses the text
MIN_BYTES = 8 << 20
SETTLE_S = 2.0


def enabled() -> bool:
    """Whether the cache is on (``NAVJAX_NO_CACHE`` unset, empty or 0)."""
    return os.environ.get("NAVJAX_NO_CACHE", "") in ("", "0")


def read_table_cached(path: Path, ncols, *, name: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """:func:`navjax.io.textfiles.read_table_lines` through the cache (module docstring): the same
    table and line numbers, and the same errors (a file that does not parse is never cached);
    the third value says whether the table came from the cache."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        st = None
    if st is None or st.st_size < MIN_BYTES or not enabled():
        return (*read_table_lines(path, ncols, name=name), False)
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    cache = path.parent / CACHE_DIR / f"{path.name}.npz"
    key = np.array([VERSION, st.st_size, st.st_mtime_ns], dtype=np.int64)
    hit = _load(cache, key)
    if hit is not None and hit[0].ndim == 2 and hit[0].shape[1] in allowed:
        return (*hit, True)
    data, lines = read_table_lines(path, ncols, name=name)
    if time.time() - st.st_mtime >= SETTLE_S:
        _store(cache, key, data, lines)
    return data, lines, False


def _load(cache: Path, key: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The cached table and lines, or None (absent, unreadable, or of another file or version)."""
    try:
        with np.load(cache, allow_pickle=False) as z:
            if not np.array_equal(z["key"], key):
                return None
            data = z["data"]
            lines = z["lines"] if "lines" in z.files else np.arange(len(data), dtype=np.int64) + int(z["first_line"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
        return None
    if lines.shape != (len(data),) or data.dtype != np.float64:
        return None
    return data, lines


def _store(cache: Path, key: np.ndarray, data: np.ndarray, lines: np.ndarray) -> None:
    """Write the cache file atomically; where that fails (a read-only folder), do without it."""
    arrays = {"key": key, "data": data}
    if np.array_equal(lines, np.arange(len(lines)) + lines[0]):  # rows on consecutive lines
        arrays["first_line"] = np.int64(lines[0])
    else:
        arrays["lines"] = lines
    tmp = None
    try:
        cache.parent.mkdir(exist_ok=True)
        tmp = cache.parent / f".{cache.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
        with open(tmp, "xb") as f:  # the umask's permissions, as the drive's own files
            np.savez(f, **arrays)
        os.replace(tmp, cache)
        tmp = None
    except OSError:
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
