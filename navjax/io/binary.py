"""The i2Nav binary IMU file: seven little-endian float64 per sample (docs/formats.md).

``t [GPS s] dθx dθy dθz [rad] dvx dvy dvz [m/s]``, the columns of ``imu.txt``, 56 bytes a sample and
no header, as KF-GINS's ``FileLoader`` reads it in its binary mode and as i2Nav's
awesome-gins-datasets ship their MEMS IMUs.  A drive folder holds it as ``imu.bin``, or as an
``imu.txt`` that is binary (:func:`looks_binary` tells them apart).  The file is read with
``numpy.fromfile`` into an ``(n, 7)`` float64 array; the drive reader then applies the same checks as
to the text table (time strictly increasing, sample spacing, plausible increments).  Errors name the
file and the sample (1-based) with its byte offset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError

IMU_COLUMNS = 7
RECORD_DTYPE = np.dtype("<f8")
RECORD_BYTES = IMU_COLUMNS * RECORD_DTYPE.itemsize  # 56
COLUMN_NAMES = ("t", "dthx", "dthy", "dthz", "dvx", "dvy", "dvz")
SNIFF_BYTES = 4096
# share of bytes in the first SNIFF_BYTES that text tables never have (NUL and other control
# characters, bytes >= 0x80): random float64 bytes give ~60 %, a text table 0 (a few % for one
# stray byte or UTF-8 comments, which then get the text reader's error with their line)
BINARY_SHARE = 0.3
_TEXT_BYTES = np.zeros(256, dtype=bool)
_TEXT_BYTES[[9, 10, 13]] = True
_TEXT_BYTES[0x20:0x7F] = True


def looks_binary(path) -> bool:
    """Whether a file is binary rather than a text table, from its first 4 KiB (see BINARY_SHARE)."""
    try:
        with open(path, "rb") as f:
            head = f.read(SNIFF_BYTES)
    except OSError:
        return False  # the text reader reports the error
    if not head:
        return False
    b = np.frombuffer(head, dtype=np.uint8)
    return bool(np.count_nonzero(~_TEXT_BYTES[b]) >= BINARY_SHARE * len(b))


def where(k: int) -> str:
    """How a message names 0-based sample ``k``."""
    return f"sample {k + 1} (byte {k * RECORD_BYTES})"


def read_imu_binary(path, *, name: str | None = None) -> np.ndarray:
    """An i2Nav binary IMU file as an ``(n, 7)`` float64 array, every value finite.

    Raises:
        NavjaxError: missing or unreadable file, empty, a size that is not a multiple of 56 bytes,
            NaN or inf (naming the sample, its byte offset and the column).
    """
    path = Path(path)
    name = name or path.name
    if not path.is_file():
        raise NavjaxError(f"missing file {name}" if not path.exists() else f"{name} is not a regular file", path=path)
    size = path.stat().st_size
    if size == 0:
        raise NavjaxError(f"{name} is empty (binary IMU file, 56 bytes a sample)", path=path)
    if size % RECORD_BYTES:
        hint = " (a multiple of 64: 8 columns, with an odometer? navjax reads 7)" if size % 64 == 0 else ""
        raise NavjaxError(
            f"binary IMU data of {size} bytes is not a multiple of {RECORD_BYTES} (seven little-endian float64 "
            f"per sample): truncated, or not in this format{hint}; {size // RECORD_BYTES} whole samples and "
            f"{size % RECORD_BYTES} bytes over", path=path)
    try:
        data = np.fromfile(path, dtype=RECORD_DTYPE).reshape(-1, IMU_COLUMNS)
    except OSError as exc:
        raise NavjaxError(f"cannot read {name}: {exc.strerror or exc}", path=path) from None
    finite = np.isfinite(data)
    bad = np.flatnonzero(~finite.all(axis=1))
    if bad.size:
        k = int(bad[0])
        col = int(np.flatnonzero(~finite[k])[0])
        raise NavjaxError(f"{where(k)}: non-finite value {float(data[k, col])!r} in column {col + 1} "
                          f"({COLUMN_NAMES[col]}){endian_hint(data)}", path=path)
    return data.astype(np.float64, copy=False)


def endian_hint(data: np.ndarray) -> str:
    """A hint when the same bytes read big-endian give plausible, increasing times."""
    swapped = data.byteswap()
    t = swapped[:, 0]
    with np.errstate(all="ignore"):
        ok = np.isfinite(swapped).all() and (np.abs(t) < 1e10).all() and (np.diff(t) > 0).all()
    return "; read big-endian the file makes sense: it must be little-endian" if ok else ""

def write_imu_binary(path, table) -> None:
    """Write an ``(n, 7)`` table as seven little-endian float64 per sample (exact: the same bits)."""
    np.ascontiguousarray(table, dtype=RECORD_DTYPE).tofile(path)
