"""Fuzzing the drive-folder reader: the only allowed outcomes are success or NavjaxError."""

import navjax  # noqa: F401  (x64)

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from navjax.errors import NavjaxError
from navjax.io import read_drive, read_table, write_drive

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])

TOKENS = ["0", "1.5", "-2e-3", "1e400", "nan", "inf", "-inf", "NaN", "abc", "1_0", "0x10", "--1", ".", "1e",
          "١", "\x00", "\x0c", "\u2028", "\ufeff", "#", ",", ",,", "1,2", "\t", "\r"]
LINES = st.lists(st.sampled_from(TOKENS), max_size=9).map(" ".join)
TEXTS = st.lists(LINES, max_size=8).map("\n".join)


def _read_table_outcome(path, ncols):
    """read_table either returns a finite 2-D table of an allowed width or raises NavjaxError;
    and the fast reader gives what the exact one gives (:func:`_fast_is_exact`)."""
    _fast_is_exact(path, ncols)
    try:
        data = read_table(path, ncols, name=path.name)
    except NavjaxError as exc:
        assert "\n" not in str(exc)
        return
    allowed = (ncols,) if isinstance(ncols, int) else ncols
    assert data.ndim == 2 and data.shape[0] >= 1 and data.shape[1] in allowed
    assert data.dtype == np.float64 and np.isfinite(data).all()


@FUZZ
@given(raw=st.binary(max_size=300), ncols=st.sampled_from([1, 2, 3, (7, 13)]))
def test_read_table_random_bytes(raw, ncols):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.txt"
        path.write_bytes(raw)
        _read_table_outcome(path, ncols)


@FUZZ
@given(text=TEXTS, ncols=st.sampled_from([1, 2, 3, (2, 3)]))
def test_read_table_token_soup(text, ncols):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.txt"
        path.write_text(text, encoding="utf-8")
        _read_table_outcome(path, ncols)


@FUZZ
@given(rows=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=4),
                     min_size=0, max_size=6), ncols=st.sampled_from([1, 2, 3]))
def test_read_table_float_rows(rows, ncols):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.txt"
        path.write_text("\n".join(" ".join(map(repr, r)) for r in rows))
        _read_table_outcome(path, ncols)


def test_read_table_missing_file(tmp_path):
    try:
        read_table(tmp_path / "absent.txt", 7, name="absent.txt")
    except NavjaxError as exc:
        assert "absent.txt" in str(exc)
    else:
        raise AssertionError("no error for a missing file")


# ------------------------------------------------------------------------------------ whole folders


def _folder(root: Path) -> Path:
    """A small valid folder with all the files."""
    t = 50.0 + 0.02 * np.arange(60)
    imu = np.column_stack([t, np.full((60, 3), 1e-4), np.tile([0.0, 0.0, -0.196], (60, 1))])
    tg = 50.0 + 0.2 * np.arange(6) + 0.001
    gnss = np.column_stack([tg, np.full((6, 3), [45.0, 7.0, 300.0]), np.full((6, 3), 2.0),  # KF-GINS's order:
                            np.ones((6, 3)), np.full((6, 3), 0.1)])  # velocity, then the sigmas
    odo = np.column_stack([50.0 + 0.1 * np.arange(12), np.full(12, 2.0)])
    baro = np.column_stack([50.0 + 0.3 * np.arange(4), np.full(4, 95000.0), np.full(4, 280.0)])
    truth = np.column_stack([np.full(6, 2000.0), tg, np.full((6, 3), [45.0, 7.0, 300.0]), np.zeros((6, 3)),
                             np.tile([1.0, 2.0, 3.0], (6, 1))])
    folder = root / "drive"
    write_drive(folder, imu=imu, gnss=gnss, odo=odo, baro=baro, truth=truth,
                config={"imu": {"rate_hz": 50.0}, "odometer": {"kind": "speed"}})
    return folder


FILES = ["imu.txt", "gnss.txt", "odo.txt", "baro.txt", "truth.nav", "drive.toml"]


@st.composite
def mutations(draw):
    """One mutation of one file: (file, kind, parameters)."""
    file = draw(st.sampled_from(FILES))
    kind = draw(st.sampled_from(["truncate", "replace_line", "swap", "duplicate", "delete_file", "empty",
                                 "garbage", "nan", "drop_token", "toml"]))
    return file, kind, draw(st.integers(0, 10_000)), draw(st.integers(0, 10_000)), draw(LINES), \
        draw(st.binary(max_size=64))


def _mutate(path: Path, kind, a, b, line, garbage):
    """Apply one mutation to a file of the folder."""
    raw = path.read_bytes() if path.exists() else b""
    rows = raw.decode("utf-8", "replace").split("\n")
    i, j = a % max(len(rows), 1), b % max(len(rows), 1)
    if kind == "truncate":
        path.write_bytes(raw[: a % (len(raw) + 1)])
    elif kind == "replace_line":
        rows[i] = line
        path.write_text("\n".join(rows))
    elif kind == "swap":
        rows[i], rows[j] = rows[j], rows[i]
        path.write_text("\n".join(rows))
    elif kind == "duplicate":
        rows.insert(i, rows[j])
        path.write_text("\n".join(rows))
    elif kind == "delete_file":
        path.unlink(missing_ok=True)
    elif kind == "empty":
        path.write_text("")
    elif kind == "garbage":
        path.write_bytes(raw[: a % (len(raw) + 1)] + garbage + raw[a % (len(raw) + 1):])
    elif kind == "nan":
        tokens = rows[i].split()
        if tokens:
            tokens[b % len(tokens)] = ["nan", "inf", "-inf", "1e999"][a % 4]
        rows[i] = " ".join(tokens)
        path.write_text("\n".join(rows))
    elif kind == "drop_token":
        rows[i] = " ".join(rows[i].split()[1:])
        path.write_text("\n".join(rows))
    elif kind == "toml":
        path.write_text(["[imu", "[imu]\nrate_hz = 'x'", "imu = 3", "[odometer]\nkind = 'pulses'",
                         "[gnss]\nlever_arm_m = [1]", "[odometer]\nkind='pulses'\npulse_factor=0.5",
                         "[alignment]\nstatic_s = true", line][a % 8])


def _check_drive(folder):
    """Success has aligned, finite arrays; failure is a one-line NavjaxError."""
    try:
        got = read_drive(folder)
    except NavjaxError as exc:
        assert "\n" not in str(exc)
        return
    d = got.drive
    n = d.t.shape[0]
    for name, value in d._asdict().items():
        assert value.shape[0] == n and np.isfinite(value).all(), name
    assert (np.diff(d.t) > 0).all()
    for prefix in ("gnss", "odo", "baro"):
        dt = getattr(d, f"{prefix}_dt")
        assert (dt >= 0).all() and (dt[~getattr(d, f"{prefix}_mask")] == 0).all()


@FUZZ
@given(muts=st.lists(mutations(), min_size=1, max_size=3))
def test_read_drive_mutated_folders(muts):
    with tempfile.TemporaryDirectory() as tmp:
        folder = _folder(Path(tmp))
        for file, *args in muts:
            _mutate(folder / file, *args)
        _check_drive(folder)


@FUZZ
@given(times=st.lists(st.floats(-1e12, 1e12), min_size=1, max_size=12), sensor=st.sampled_from(FILES[:5]))
def test_read_drive_arbitrary_times(times, sensor):
    """Non-monotonic, duplicated or huge times in any sensor file."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = _folder(Path(tmp))
        path = folder / sensor
        rows = [r.split() for r in path.read_text().split("\n")[1:] if r]
        col = 1 if sensor == "truth.nav" else 0
        for k, t in enumerate(times[: len(rows)]):
            rows[k][col] = repr(t)
        path.write_text("\n".join(" ".join(r) for r in rows))
        _check_drive(folder)


def _outcome(read):
    try:
        data, lines = read()
    except NavjaxError as exc:
        return str(exc)
    return data.tobytes(), data.shape, lines.tolist()


def _fast_is_exact(path, ncols):
    """The fast reader (numpy.loadtxt) gives what the exact one gives: the same bits, the same
    line numbers, the same error."""
    from navjax.io.textfiles import read_exact, read_table_lines

    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    fast = _outcome(lambda: read_table_lines(path, ncols, name=path.name))
    exact = _outcome(lambda: read_exact(path, allowed, path.name))
    assert fast == exact


NUMBERS = st.one_of(st.floats(allow_nan=False, allow_infinity=False).map(repr),
                    st.integers(-10**20, 10**20).map(str), st.sampled_from(["1e400", "nan", "-inf", "+1.5", ".5",
                                                                            "5.", "1E-3", "abc", "1_0"]))
SEPARATORS = st.sampled_from([" ", "  ", "\t", ",", ", ", " ,"])
ROW = st.builds(lambda xs, sep, lead, tail: lead + sep.join(xs) + tail, st.lists(NUMBERS, min_size=1, max_size=4),
                SEPARATORS, st.sampled_from(["", " ", "\t"]), st.sampled_from(["", " ", " # note, here", "\r"]))
OTHER_LINE = st.sampled_from(["# header, with a comma", "", " ", "  # indented comment", "\r", "#", "\t\t"])
LAYOUT = st.builds(lambda rows, bom, end: ("\ufeff" if bom else "") + "\n".join(rows) + end,
                   st.lists(st.one_of(ROW, ROW, ROW, OTHER_LINE), min_size=0, max_size=8), st.booleans(),
                   st.sampled_from(["", "\n", "\n\n", "\r\n"]))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=LAYOUT, ncols=st.sampled_from([1, 2, 3, (2, 3)]))
@example(text="1 2\r3 4\n \n", ncols=2)  # a lone CR: a line break to loadtxt, whitespace to the exact reader
@example(text="# t, x\n1 2\n", ncols=2)  # a comma in the header only
def test_fast_reader_is_the_exact_reader_on_layouts(text, ncols):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.txt"
        path.write_bytes(text.encode("utf-8"))
        _fast_is_exact(path, ncols)
