"""Traced programs kept on disk (``jax.export``), so that a warm command skips the tracing.

JAX's persistent compilation cache (navjax.compilecache) keeps the compiled executables, but each
process still traces and lowers every program before it can look one up.  :func:`call` serializes
the lowered program once (``jax.export``, StableHLO) and loads it in the next process instead of
tracing again; the compiled executable then comes from the persistent cache as before.  Used by
the programs whose tracing a user waits for (warm ``compile`` stage before -> after, on the 2-core
VM): the fit's Fisher pass and gradient (tuning.loss; `navjax fit` of a 10-min drive 9.6 -> 1.8 s),
the budget and its sensitivities (navjax.budget; 6.7 -> 1.3 s), the Monte Carlo's chunk
(navjax.mc, exported with its arguments' sharding over the CPU devices; 4.3 -> 1.8 s) and the
filter of `navjax run` (navjax.runner; 1.05 -> 0.6 s).  The answers are the same bits (the
same StableHLO, compiled by the same XLA).

A program is stored under a key made of its name, its static arguments, the shapes and dtypes of
its arguments, the jax version and a hash of the source files of navjax and tuning, so a code
change or another shape is a new entry, never a stale one.  Only the command line turns it on (:func:`enable`, with
the compilation cache, in ``<cache>/export``); a library caller, a notebook or a test traces as
before.  ``NAVJAX_COMPILATION_CACHE=off`` turns both off.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import numpy as np

_DIR: list = [None]  # the folder of the entries; None: off
MAX_BYTES = 256 << 20  # the folder's cap: the least recently used entries go first


def enable(path) -> None:
    """Keep exported programs in ``path`` (navjax.compilecache.enable calls it);
    ``NAVJAX_EXPORT_CACHE=off`` keeps it off (the compilation cache stays on)."""
    if os.environ.get("NAVJAX_EXPORT_CACHE", "").strip().lower() in ("off", "0", "no", "false", "none"):
        _DIR[0] = None
        return
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
        _DIR[0] = Path(path)
    except OSError:  # a read-only cache folder: trace as before
        _DIR[0] = None


def disable() -> None:
    _DIR[0] = None


PACKAGES = ("navjax", "tuning")  # whose sources the programs are traced from


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    """sha256 of the Python sources (names and contents) of navjax and tuning, and the jax version."""
    import jax

    top = Path(__file__).resolve().parent.parent
    h = hashlib.sha256(jax.__version__.encode())
    for pkg in PACKAGES:
        for f in sorted((top / pkg).rglob("*.py")):
            h.update(str(f.relative_to(top)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _key(name: str, static: dict, treedef, leaves) -> str:
    h = hashlib.sha256(_source_hash().encode())
    h.update(name.encode())
    h.update(repr(sorted(static.items())).encode())
    h.update(str(treedef).encode())
    for x in leaves:
        h.update(f"{tuple(x.shape)}:{x.dtype}:{_sharding(x)};".encode())
    return h.hexdigest()[:40]


def _sharding(x):
    """The sharding of a leaf placed over several devices (navjax.mc's chunks), else None: a
    program is exported for the layout of its arguments."""
    s = getattr(x, "sharding", None)
    return s if s is not None and len(s.device_set) > 1 else None


_REGISTERED: set = set()
_LOADED: dict = {}  # entry path -> the jitted call of its program, in this process


def _register(types) -> None:
    """Let jax.export serialize the NamedTuple types of a program's output."""
    from jax import export

    for cls in types:
        if cls not in _REGISTERED:
            export.register_namedtuple_serialization(cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}")
            _REGISTERED.add(cls)


def call(name: str, fn, args: tuple, static: dict, namedtuples=()):
    """``fn(*args, **static)``; with the cache on, through the stored export of that program
    (exported here the first time).  ``fn`` is a jitted function whose ``static`` keyword
    arguments are static; ``args`` a tuple of PyTrees of arrays; ``namedtuples``: the NamedTuple
    types in its output (jax.export serializes the output's structure)."""
    if _DIR[0] is None:
        return fn(*args, **static)
    import jax
    from jax import export

    try:
        import flatbuffers  # noqa: F401  (what jax.export serializes with; without it, trace as before)
    except ImportError:
        return fn(*args, **static)
    _register(namedtuples)

    leaves, treedef = jax.tree_util.tree_flatten(args)
    leaves = [x if isinstance(x, jax.Array) else np.asarray(x) for x in leaves]  # host data stays on the host
    path = _DIR[0] / f"{name}-{_key(name, static, treedef, leaves)}.jaxexport"
    known = _LOADED.get(path)
    if known is not None:  # this process has it: jit's own cache, no second load or compile
        return known(*leaves)
    exp = None
    if path.is_file():
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
            os.utime(path)  # recently used (the cap removes the oldest)
        except Exception:  # noqa: BLE001  (a damaged or foreign entry: export it again)
            exp = None
    if exp is None:
        flat = jax.jit(lambda *xs: fn(*jax.tree_util.tree_unflatten(treedef, xs), **static))
        exp = export.export(flat)(*[jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=_sharding(x)) for x in leaves])
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        try:
            tmp.write_bytes(exp.serialize())
            os.replace(tmp, path)
            _prune(path.parent)
        except OSError:  # a full or read-only disk: this run still has its program
            try:
                tmp.unlink()
            except OSError:
                pass
    fn_exp = jax.jit(exp.call)
    _LOADED[path] = fn_exp
    return fn_exp(*leaves)


def _prune(folder: Path, max_bytes: int = MAX_BYTES) -> None:
    """Remove the least recently used entries until the folder holds at most ``max_bytes``."""
    entries = []
    for f in folder.glob("*.jaxexport"):
        try:
            st = f.stat()
        except OSError:  # removed by another process meanwhile
            continue
        entries.append((st.st_mtime, st.st_size, f))
    total = sum(e[1] for e in entries)
    for _, size, f in sorted(entries):
        if total <= max_bytes:
            break
        try:
            f.unlink()
        except OSError:
            pass
        total -= size
