"""The helpers every adapter into a drive folder shares (CSV, Kingston, NMEA, OB_GINS).

- :func:`increments`: a sampled rate as increments over ``(t[i-1], t[i]]``;
- :func:`check_increasing`, :func:`imu_span`, :func:`drop_outside`: times checked, and the
  samples of the other sensors kept to the IMU's span;
- :func:`parse_vector`, :func:`quiet_numpy`: hostile input becomes a :class:`NavjaxError`;
- :func:`write_converted`: the converted folder written atomically, and only after it reads back.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.atomic import atomic_dir, clean_stale
from navjax.io.drive import FILES, IMU_BINARY, read_drive, write_drive
from navjax.io.driveconfig import CONFIG_FILE
from navjax.io.tablecache import CACHE_DIR

DRIVE_FILES = frozenset(FILES) | {CONFIG_FILE, IMU_BINARY, CACHE_DIR}  # CACHE_DIR: navjax.io.tablecache


def quiet_numpy(fn):
    """Run ``fn`` with numpy floating-point warnings off: overflow in hostile input becomes a
    non-finite value that the checks report as a NavjaxError, never a RuntimeWarning."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


def increments(t: np.ndarray, x: np.ndarray, rule: str = "rect") -> np.ndarray:
    """Increments over ``(t[i-1], t[i]]`` of a rate ``x`` sampled at ``t`` (``(n, k)``).

    ``rect``: ``x[i] dt[i]``; ``trapezoid``: ``(x[i-1] + x[i]) / 2 dt[i]``.  The first sample
    has no previous one: it uses ``dt[0] = t[1] - t[0]`` and ``x[0] dt[0]``.
    """
    dt = np.diff(t)
    dt = np.concatenate([dt[:1], dt])[:, None]
    if rule == "rect":
        return x * dt
    if rule == "trapezoid":
        mid = np.concatenate([x[:1], 0.5 * (x[1:] + x[:-1])])
        return mid * dt
    raise NavjaxError(f"integration rule must be 'rect' or 'trapezoid', got {rule!r}", field="integration")


def check_increasing(t: np.ndarray, path, *, lines=None, field: str = "t", what: str = "time") -> None:
    """Raise at the first non-finite, duplicate or backwards time (naming the line if known)."""
    t = np.asarray(t, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        k = int(bad[0])
        raise NavjaxError(f"non-finite {what} {float(t[k])!r}" + ("" if lines is not None else f" at index {k}"),
                          path=path, line=None if lines is None else int(lines[k]), field=field)
    with np.errstate(all="ignore"):
        step = np.diff(t)
    bad = np.flatnonzero(~(step > 0))
    if bad.size:
        k = int(bad[0]) + 1
        why = "duplicate time" if t[k] == t[k - 1] else "time goes backwards"
        where = "" if lines is not None else f" at index {k}"
        raise NavjaxError(f"{what} {float(t[k])!r} is not after the previous {float(t[k - 1])!r} ({why}){where}",
                          path=path, line=None if lines is None else int(lines[k]), field=field)


def imu_span(t_imu: np.ndarray) -> tuple[float, float]:
    """The times the drive reader maps onto the IMU grid: ``(t[0] - (t[1] - t[0]), t[-1]]``."""
    with np.errstate(all="ignore"):
        return float(t_imu[0] - (t_imu[1] - t_imu[0])), float(t_imu[-1])


def drop_outside(table: np.ndarray | None, span: tuple[float, float], col: int = 0):
    """Rows of ``table`` whose time (column ``col``) lies in the IMU span, and how many were dropped."""
    if table is None:
        return None, 0
    keep = (table[:, col] > span[0]) & (table[:, col] <= span[1])
    return table[keep], int(np.count_nonzero(~keep))


def parse_vector(text, n: int, field: str) -> list[float]:
    """``"a,b,c"`` (or a list) as ``n`` finite floats."""
    items = text if isinstance(text, (list, tuple)) else str(text).replace(" ", "").split(",")
    try:
        values = [float(v) for v in items]
    except (TypeError, ValueError):
        raise NavjaxError(f"must be {n} comma-separated numbers, got {text!r}", field=field) from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise NavjaxError(f"must be {n} finite comma-separated numbers, got {text!r}", field=field)
    return values


def check_out(out) -> Path:
    """The output folder: absent, or a folder holding only drive-folder files (it is replaced whole)."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise NavjaxError("output exists and is not a folder", path=out, field="--out")
        other = sorted(p.name for p in out.iterdir() if p.name not in DRIVE_FILES)
        if other:
            raise NavjaxError(f"output folder holds files that are not part of a drive folder ({other[0]!r}, ...): "
                              "refusing to replace it; choose a new --out", path=out, field="--out")
    return out


def write_converted(out, source, *, imu, gnss, odo=None, baro=None, truth=None, config=None) -> dict:
    """Write a converted drive atomically, after checking it reads back; return the reader's counts.

    The folder is written with :func:`navjax.io.write_drive` into a staging folder beside ``out``
    and read back with :func:`navjax.io.read_drive`; only a folder that passes moves into place
    (through :func:`navjax.io.atomic.atomic_dir`), so an interrupted or failed conversion leaves
    ``out`` as it was (absent, or the previous folder) and no staging folder behind.
    """
    out = check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage_name = out.with_name(f"{out.name}.convert")
    clean_stale(stage_name)  # the staging folders of killed conversions
    stage = Path(tempfile.mkdtemp(prefix=f".{stage_name.name}.{os.getpid()}.", suffix=".tmp", dir=out.parent))
    try:
        staged = stage / "drive"
        try:
            write_drive(staged, imu=imu, gnss=gnss, odo=odo, baro=baro, truth=truth, config=config)
        except NavjaxError as exc:
            raise NavjaxError(f"the conversion produced an invalid table ({exc})", path=source) from None
        try:
            counts = read_drive(staged).counts
        except NavjaxError as exc:
            text = str(exc).replace(str(staged) + os.sep, "")
            raise NavjaxError(f"the converted drive does not validate ({text})", path=source) from None
        with atomic_dir(out) as tmp:
            for item in staged.iterdir():
                os.replace(item, tmp / item.name)
        return counts
    finally:
        shutil.rmtree(stage, ignore_errors=True)
