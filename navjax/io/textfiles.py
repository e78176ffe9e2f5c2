"""Low-level text tables of the drive folder: a fast validated reader and an exact writer.

A table is UTF-8 text with one row a line and numbers separated by whitespace or commas.  ``#``
starts a comment (a whole line or the rest of one); blank lines are skipped.  Every failure
raises :class:`navjax.errors.NavjaxError` naming the file and the 1-based line of the text file.

The reader parses with NumPy's C reader (``numpy.loadtxt``), in bounded memory: a 10-hour
drive's 250-MB ``imu.txt`` in about 5 s, where splitting it into Python strings took 15 s and 2 GB.
One streaming pass over the bytes before it finds the line number of every row.  Only when the
fast reader refuses the file (a bad token, a wrong column count, bytes that are not UTF-8, mixed
separators) does the exact reader walk the rows, to read it after all or to name the line at fault.
The writer (:func:`table_blocks`) gives the text in blocks of rows, so a large table is never one
string.
"""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError

_MAX_TOKEN_SHOWN = 40
_BLOCK = 1 << 24  # bytes a block of the streaming scan
_ROWS_A_BLOCK = 1 << 16  # rows a block of the writer
_BOM = b"\xef\xbb\xbf"


def read_table(path, ncols: int | tuple[int, ...], *, name: str | None = None) -> np.ndarray:
    """Read a numeric text table and validate its shape and finiteness.

    Args:
        path: the text file.
        ncols: the allowed column count, or a tuple of allowed counts; every row must have the
            same count as the first.
        name: what to call the file in messages (default: its file name).

    Returns:
        ``(n, k)`` float64 array, ``n >= 1`` rows and ``k`` one of ``ncols``.

    Raises:
        NavjaxError: missing or unreadable file, binary data, no data rows, a token that is not
            a number, a wrong column count, or NaN/inf; with the file and line.
    """
    data, _ = read_table_lines(path, ncols, name=name)
    return data


def read_table_lines(path, ncols, *, name: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`read_table`, and also return the 1-based text line number of every row."""
    path = Path(path)
    name = name or path.name
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    _check_file(path, name)
    fast = _read_fast(path, allowed)
    return fast if fast is not None else read_exact(path, allowed, name)


def read_exact(path: Path, allowed: tuple[int, ...], name: str) -> tuple[np.ndarray, np.ndarray]:
    """The exact reader (module docstring): every row split in Python, the first fault named.
    :func:`read_table_lines` gives the same table, lines and errors, faster."""
    rows, lines = _data_rows(read_text(path, name))
    if not rows:
        raise NavjaxError(f"{name} has no data rows (empty file)", path=path)
    tokens, width = _split_rows(rows, lines, allowed, path)
    data = _to_floats(tokens, rows, lines, path).reshape(len(rows), width)
    _check_finite(data, lines, path)
    return data, np.asarray(lines, dtype=np.int64)


def _check_file(path: Path, name: str) -> None:
    if not path.exists():
        raise NavjaxError(f"missing file {name}", path=path)
    if not path.is_file():
        raise NavjaxError(f"{name} is not a regular file", path=path)


def _read_fast(path: Path, allowed) -> tuple[np.ndarray, np.ndarray] | None:
    """The table and its rows' line numbers by ``numpy.loadtxt``, or None where it refuses the
    file (the exact reader then reads it or names the fault).  A row of NaN/inf raises here."""
    try:
        first, comma, odd = _scan(path)
        if odd:
            return None
        data = _loadtxt(path, None)
        if data is None and comma:  # a comma in a comment does not make a CSV file
            data = _loadtxt(path, ",")
    except (OSError, UnicodeDecodeError):
        return None
    if data is None:
        return None
    if data.shape[0] == 0 or data.shape[1] not in allowed:
        return None
    lines = _row_lines(first, data.shape[0])
    if lines is None:
        return None
    _check_finite(data, lines, path)
    return data, lines


def _loadtxt(path: Path, delimiter: str | None) -> np.ndarray | None:
    """``numpy.loadtxt`` split on whitespace or on ``delimiter``; None where it refuses the text."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "input contained no data": the exact reader says it
        try:
            return np.loadtxt(path, dtype=np.float64, comments="#", delimiter=delimiter, ndmin=2,
                              encoding="utf-8-sig")
        except ValueError:
            return None


def _scan(path: Path) -> tuple[np.ndarray, bool, bool]:
    """One pass over the file in blocks: the first byte of every line (``\\n`` for an empty
    last line; after a BOM on the first), whether it holds a comma, and whether it holds a NUL
    or a carriage return that does not end a line (which Python's text mode, and so loadtxt,
    takes as a line break, where the exact reader does not)."""
    first, comma, odd, starts_line, offset = [], False, False, True, 0
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            if offset == 0 and block.startswith(_BOM):
                block = block[len(_BOM):]
            offset += len(block)
            comma = comma or b"," in block
            odd = odd or b"\x00" in block or block.count(b"\r") != block.count(b"\r\n")
            a = np.frombuffer(block, np.uint8)
            if starts_line and a.size:
                first.append(a[:1])
            after = np.flatnonzero(a == 10) + 1
            first.append(a[after[after < a.size]])
            starts_line = bool(after.size) and after[-1] == a.size
    if starts_line:
        first.append(np.array([10], np.uint8))
    return np.concatenate(first), comma, odd


def _row_lines(first: np.ndarray, n_rows: int) -> np.ndarray | None:
    """The 1-based line numbers of the data rows from the first byte of each line, when the
    lines that are not rows all start with ``#`` or are empty (else None: the exact reader
    counts).  Every non-row line is such a line or blank, so equal counts mean the same lines."""
    candidate = (first != ord("#")) & (first != ord("\n")) & (first != ord("\r"))
    if int(candidate.sum()) != n_rows:
        return None
    return np.flatnonzero(candidate).astype(np.int64) + 1


def read_text(path: Path, name: str) -> str:
    """The file's text, decoded as UTF-8 (an optional BOM is dropped)."""
    _check_file(path, name)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise NavjaxError(f"cannot read {name}: {exc.strerror}", path=path) from None
    nul = raw.find(b"\x00")
    if nul >= 0:
        line = raw.count(b"\n", 0, nul) + 1
        raise NavjaxError(f"binary data (NUL byte) in {name}, not a text table", path=path, line=line)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise NavjaxError(f"undecodable bytes in {name} (not UTF-8 text)", path=path, line=line) from None


def _data_rows(text: str) -> tuple[list[str], list[int]]:
    """Non-blank, non-comment rows (commas turned into spaces) and their 1-based line numbers."""
    text = text.replace(",", " ")
    rows, lines = [], []
    for n, row in enumerate(text.split("\n"), 1):
        if "#" in row:
            row = row.partition("#")[0]
        if row and not row.isspace():
            rows.append(row)
            lines.append(n)
    return rows, lines


def _split_rows(rows, lines, allowed, path) -> tuple[list[list[str]], int]:
    """Tokens of every row and the common column count; a row of another count raises."""
    tokens = [row.split() for row in rows]
    counts = np.fromiter(map(len, tokens), dtype=np.int64, count=len(tokens))
    width = int(counts[0])
    if width not in allowed:
        expected = " or ".join(map(str, allowed))
        raise NavjaxError(f"expected {expected} columns, got {width}", path=path, line=lines[0])
    bad = np.flatnonzero(counts != width)
    if bad.size:
        k = int(bad[0])
        raise NavjaxError(
            f"expected {width} columns (as on line {lines[0]}), got {int(counts[k])}", path=path, line=lines[k]
        )
    return tokens, width


def _to_floats(tokens, rows, lines, path) -> np.ndarray:
    """All tokens as one flat float64 array; the first bad token raises with its line."""
    if not any("_" in row for row in rows):
        try:
            return np.array(list(map(float, itertools.chain.from_iterable(tokens))), dtype=np.float64)
        except ValueError:
            pass
    for row_tokens, line in zip(tokens, lines):
        for token in row_tokens:
            if not _is_number(token):
                shown = token if len(token) <= _MAX_TOKEN_SHOWN else token[:_MAX_TOKEN_SHOWN] + "..."
                raise NavjaxError(f"{shown!r} is not a number", path=path, line=line)
    raise NavjaxError("cannot convert the table to numbers", path=path)  # pragma: no cover


def _is_number(token: str) -> bool:
    """Whether ``token`` is a plain decimal number (Python's ``float`` syntax without ``_``)."""
    if "_" in token:
        return False
    try:
        float(token)
    except ValueError:
        return False
    return True


def _check_finite(data: np.ndarray, lines, path) -> None:
    """Raise at the first row holding NaN or inf."""
    finite = np.isfinite(data)
    bad = np.flatnonzero(~finite.all(axis=1))
    if bad.size:
        k = int(bad[0])
        col = int(np.flatnonzero(~finite[k])[0])
        value = float(data[k, col])
        raise NavjaxError(f"non-finite value {value!r} in column {col + 1}", path=path, line=lines[k])


def table_blocks(data: np.ndarray, header: str):
    """The text of a table in blocks of rows: one ``#`` header line, then rows of shortest exact
    (``repr``) floats.

    ``repr`` of a float64 is the shortest string that reads back to the same bits, so a write and
    read round trip is lossless.
    """
    data = np.asarray(data, dtype=np.float64)
    yield f"# {header}\n"
    for k in range(0, len(data), _ROWS_A_BLOCK):
        rows = data[k:k + _ROWS_A_BLOCK].tolist()
        yield "".join(" ".join(map(repr, row)) + "\n" for row in rows)
