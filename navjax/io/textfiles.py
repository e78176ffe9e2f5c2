"""Low-level text tables of the drive folder: a fast validated reader and an exact writer.

A table is UTF-8 text with one row a line and numbers separated by whitespace or commas.  ``#``
starts a comment (a whole line or the rest of one); blank lines are skipped.  Every failure
raises :class:`navjax.errors.NavjaxError` naming the file and the 1-based line of the text file.

The reader reads the text once, splits it and converts every token in one pass; only when that
fails does a slow path walk the rows to find the offending line.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError

_MAX_TOKEN_SHOWN = 40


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
    rows, lines = _data_rows(read_text(path, name))
    if not rows:
        raise NavjaxError(f"{name} has no data rows (empty file)", path=path)
    tokens, width = _split_rows(rows, lines, allowed, path)
    data = _to_floats(tokens, rows, lines, path).reshape(len(rows), width)
    _check_finite(data, lines, path)
    return data, np.asarray(lines, dtype=np.int64)


def read_text(path: Path, name: str) -> str:
    """The file's text, decoded as UTF-8 (an optional BOM is dropped)."""
    if not path.exists():
        raise NavjaxError(f"missing file {name}", path=path)
    if not path.is_file():
        raise NavjaxError(f"{name} is not a regular file", path=path)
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


def format_table(data: np.ndarray, header: str) -> str:
    """Text of a table: one ``#`` header line, then rows of shortest exact (``repr``) floats.

    ``repr`` of a float64 is the shortest string that reads back to the same bits, so a write and
    read round trip is lossless.
    """
    body = "\n".join(" ".join(map(repr, row)) for row in np.asarray(data, dtype=np.float64).tolist())
    return f"# {header}\n{body}\n"
