"""Atomic output: write to a temporary file (or folder) beside the target, then rename over it.

* Temporary names are ``.NAME.PID.XXXXXXXX.tmp`` (PID: the writing process).  A writer that was
  killed (``kill -9``, a power cut) leaves its temporary behind; the next write of the same
  target removes every such temporary whose process no longer runs (:func:`clean_stale`).
* What is renamed into place gets the user's umask (``mkstemp``/``mkdtemp`` create 0600/0700
  entries, and their mode would otherwise survive the rename).
* :func:`check_writable` and :func:`check_output_folder` test an output path before a command
  starts its computation, so an unwritable ``--report`` fails at once, not after an hour.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from navjax.errors import NavjaxError


def umask() -> int:
    """The process's umask (read without changing it for longer than the call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _prefix(path: Path) -> str:
    return f".{path.name}.{os.getpid()}."


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # it exists (another user's process) or cannot be told
        return True
    return True


def clean_stale(path) -> list[Path]:
    """Remove the temporaries that killed writers of ``path`` left beside it; returns them.

    Only names of this module's pattern ``.NAME.PID.XXXXXXXX.tmp`` whose PID is not a running
    process are removed, so a concurrent writer of the same target keeps its own.
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        return []
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[a-z0-9_]{{8}}\.tmp$")
    removed = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    for entry in entries:
        m = pattern.match(entry.name)
        if not m or int(m.group(1)) == os.getpid() or _pid_alive(int(m.group(1))):
            continue
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
        except OSError:
            pass
    return removed


@contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's folder; rename it onto ``path`` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    fd, tmp = tempfile.mkstemp(prefix=_prefix(path), suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


@contextmanager
def atomic_dir(path):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole.

    An interrupted writer leaves no half-written folder at ``path``: the old folder stays until
    the new one is complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = Path(tempfile.mkdtemp(prefix=_prefix(path), suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~umask())
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ------------------------------------------------------------------------- checks before the work


def _existing_ancestor(path: Path) -> Path:
    p = path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(path, field: str, *, folder: bool = False) -> Path:
    """Raise a one-line NavjaxError unless ``path`` can be written (atomically) by this process.

    The nearest existing ancestor must be a folder this process can create a file in (tested by
    creating and removing a probe file there, which also finds read-only file systems); an
    existing ``path`` must be a file (``folder=False``) or a folder (``folder=True``).  Nothing
    is left behind.
    """
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise NavjaxError("exists and is not a folder", path=path, field=field)
        if not folder and path.is_dir():
            raise NavjaxError("is a folder, not a file", path=path, field=field)
    base = _existing_ancestor(path)
    if not base.is_dir():
        raise NavjaxError(f"cannot be written: {base} is a file, not a folder", path=path, field=field)
    try:
        fd, probe = tempfile.mkstemp(prefix=".navjax-probe.", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise NavjaxError(f"cannot be written: no permission to create files in {base} ({e.strerror})",
                          path=path, field=field) from None
    return path


def check_output_folder(path, field: str, allowed) -> Path:
    """An output folder that is replaced whole: writable, and absent or holding only ``allowed``
    names (what this command writes there), so a folder of other files is never replaced."""
    path = check_writable(path, field, folder=True)
    if path.is_dir():
        other = sorted(p.name for p in path.iterdir() if p.name not in set(allowed))
        if other:
            raise NavjaxError(f"the output folder holds files this command did not write ({other[0]!r}, ...): "
                              "refusing to replace it; choose a new folder", path=path, field=field)
    return path
