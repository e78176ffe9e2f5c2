"""Fuzzing every adapter: the only allowed outcomes are success or a one-line NavjaxError naming the file.

Classes of bad input, each with a test: NMEA (bad checksums, truncated sentences, binary garbage,
malformed fields behind valid checksums, empty files), CSV (NaN/inf, wrong column counts,
duplicate or backwards times, token soup), OB_GINS (wrong column counts, random rows), Kingston (a
missing, garbage, truncated or altered .mat file in a copied folder).  The command line answers
every one of them with exit code 2 and one line on stderr, no traceback.
"""

import navjax  # noqa: F401  (x64)

import contextlib
import datetime as dt
import io
import math
import random
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navjax.errors import NavjaxError
from navjax.io import csvmap, kingston, nmea, obgins, read_drive

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FEW = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])

KINGSTON = Path("/work/shared/data/kingston2008/2008-06-23_Downtown_Kingston")
if not KINGSTON.exists():
    KINGSTON = Path(__file__).resolve().parents[2] / "shared/data/kingston2008/2008-06-23_Downtown_Kingston"
needs_kingston = pytest.mark.skipif(not KINGSTON.exists(), reason="Kingston data not present")

DAY = dt.date(2024, 3, 15)


def cli(argv) -> tuple[int, str]:
    """Exit code and stderr of ``navjax.cli.main``."""
    from navjax import cli as navcli

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = navcli.main(argv)
    return rc, err.getvalue()


def _outcome(fn, path, *, out=None, line_expected=False):
    """Run a conversion: success (the folder reads back) or a one-line NavjaxError naming ``path``."""
    try:
        summary = fn()
    except NavjaxError as exc:
        text = str(exc)
        assert "\n" not in text and str(path) in text, text
        if line_expected and exc.line is not None:
            assert f"{path}:{exc.line}" in text
        if out is not None:
            assert not Path(out).exists()
        return None
    if out is not None:
        read_drive(out)
    return summary


def _check_cli_error(argv, path):
    rc, err = cli(argv)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("navjax: error:") and str(path) in lines[0], err
    assert "Traceback" not in err


# ------------------------------------------------------------------------------------------ helpers


def _imu_rows(t0, n, rate=10.0, odo=None):
    t = t0 + np.arange(1, n + 1) / rate
    cols = [t, np.full((n, 3), 1e-6), np.tile([0.0, 0.0, -9.8 / rate], (n, 1))]
    return np.column_stack(cols + ([np.full(n, odo)] if odo is not None else []))


def _write_rows(path, rows):
    path.write_text("\n".join(" ".join(repr(float(x)) for x in r) for r in rows) + "\n")
    return path


def _cs(body: str) -> str:
    c = 0
    for ch in body:
        c ^= ord(ch)
    return f"${body}*{c:02X}"


def _sow(tod):
    s = nmea.gps_seconds(DAY, tod)
    return s - math.floor(s / nmea.WEEK) * nmea.WEEK


def nmea_valid(line: bytes) -> bool:
    """The sentence's checksum is right (what the converter keeps at all)."""
    try:
        body, cs = line.decode("ascii").strip()[1:].rsplit("*", 1)
    except (UnicodeDecodeError, ValueError):
        return False
    c = 0
    for ch in body:
        c ^= ord(ch)
    return cs.upper() == f"{c:02X}"


def _good_epoch(k: int) -> list[str]:
    tod = f"1200{k:02d}.00"
    return [_cs(f"GPRMC,{tod},A,3030.0000,N,11418.0000,E,10.0,90.0,150324,,,A"),
            _cs(f"GPGGA,{tod},3030.0000,N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,"),
            _cs("GPGSA,A,3,01,02,03,04,05,06,07,08,,,,,1.8,1.0,1.5"),
            _cs("GPVTG,90.0,T,,M,10.0,N,18.5,K,A")]


FIELD_TOKENS = ["", "0", "1", "-1", "9", "08", "99.99", "1e400", "nan", "inf", "0x1F", "12", "120000.00",
                "235960.99", "999999", "3030.0000", "9959.9999", "18100.0", "N", "S", "E", "W", "A", "V", "M",
                "T", "K", "150324", "310224", "000000", "abc", "-0", "1e5", "+5", ".", "1.2.3"]


@st.composite
def nmea_lines(draw):
    """A line: a good sentence, a damaged one, fuzzed fields behind a valid checksum, or garbage."""
    kind = draw(st.sampled_from(["good"] * 4 + ["bad_checksum", "truncated", "fields", "binary", "text"]))
    k = draw(st.integers(0, 20))
    good = draw(st.sampled_from(_good_epoch(k)))
    if kind == "good":
        return good.encode()
    if kind == "bad_checksum":
        flip = "00" if good[-2:] != "00" else "11"
        return (good[:-2] + flip).encode()
    if kind == "truncated":
        return good[:draw(st.integers(0, len(good) - 1))].encode()
    if kind == "fields":
        name = draw(st.sampled_from(["GPGGA", "GNRMC", "GPVTG", "GPGSA", "GPZDA", "GPGSV", "PUBX"]))
        fields = draw(st.lists(st.sampled_from(FIELD_TOKENS), max_size=18))
        return _cs(",".join([name, *fields])).encode()
    if kind == "binary":
        return draw(st.binary(max_size=40))
    return draw(st.text(max_size=40)).encode("utf-8", "surrogatepass")


def _nmea_run(tmp: Path, data: bytes, **kw):
    log = tmp / "log.nmea"
    log.write_bytes(data)
    imu = _write_rows(tmp / "imu.txt", _imu_rows(_sow(43200.0) - 2.0, 300))
    out = tmp / "drive"
    summary = _outcome(lambda: nmea.convert_nmea(log, out, imu_path=imu, **kw), log, out=out)
    return summary, log


# ------------------------------------------------------------------------------------------ NMEA


def _is_good_gga(line: bytes) -> bool:
    return any(line == s.encode() for k in range(21) for s in _good_epoch(k)[1:2])


@pytest.mark.parametrize("empty", [b"$GPGGA,120000.00*57", b"$GPGGA,235960.99*5F"], ids=["same time", "leap second"])
def test_an_empty_gga_before_the_real_one_does_not_drop_the_fix(tmp_path, empty):
    """What the soup below found (session 17): a receiver's empty GGA, then the real one.  At the
    same time, the epoch kept the first and the log had no fix; at 23:59:60.99 the given date
    was the empty epoch's, and the fix at noon after it was dated the next day (outside the IMU):
    the date is the first fix's."""
    lines = [empty, b"$GPGGA,120000.00,3030.0000,N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,*7D"]
    summary, _ = _nmea_run(tmp_path, b"\n".join(lines), date=DAY)
    assert summary is not None and summary["counts"]["written"] == 1


@FUZZ
@given(lines=st.lists(nmea_lines(), max_size=40), sep=st.sampled_from([b"\n", b"\r\n", b"\r"]))
def test_nmea_line_soup(lines, sep):
    """An intact GGA of a good epoch (a fix inside the IMU's span, the date given) is always a
    drive, whatever surrounds it; without any line that has a valid checksum the log is refused."""
    with tempfile.TemporaryDirectory() as tmp:
        summary, _ = _nmea_run(Path(tmp), sep.join(lines), date=DAY)
    checksummed = [ln for ln in lines if ln.startswith(b"$") and b"*" in ln and nmea_valid(ln)]
    if any(_is_good_gga(ln) for ln in lines):
        assert summary is not None and summary["counts"]["written"] >= 1
    if not checksummed:
        assert summary is None
    if summary is not None:
        assert 1 <= summary["counts"]["written"] <= len(checksummed)


@FUZZ
@given(n_good=st.integers(1, 12), bad=st.lists(st.integers(0, 47), max_size=8, unique=True))
def test_nmea_bad_checksums_are_counted_exactly(n_good, bad):
    lines = [s for k in range(n_good) for s in _good_epoch(k)]
    bad = [b for b in bad if b < len(lines)]
    for b in bad:
        lines[b] = lines[b][:-2] + ("00" if lines[b][-2:] != "00" else "11")
    with tempfile.TemporaryDirectory() as tmp:
        summary, _ = _nmea_run(Path(tmp), "\n".join(lines).encode())
    # a drive needs one intact GGA (the fix) and one intact RMC (the date: none is given)
    has_fix = any(4 * k + 1 not in bad for k in range(n_good))
    has_date = any(4 * k not in bad for k in range(n_good))
    assert (summary is not None) == (has_fix and has_date), (bad, summary)
    if summary is not None:
        assert summary["counts"]["checksum_failed"] == len(bad)
        assert summary["counts"]["first_bad_lines"] == sorted(b + 1 for b in bad)[:10]
        # the velocity (RMC or VTG) decides the columns: if half the fixes or more have one, only
        # those are written (13 columns), else every fix (7 columns; navjax/io/nmea.py).  The
        # untimed VTG belongs to the epoch of the last intact timed sentence (RMC, GGA) before it,
        # or the first one after it: with both of epoch k's timed sentences broken, its VTG is
        # the previous epoch's
        fixes = [k for k in range(n_good) if 4 * k + 1 not in bad]
        moving = {k for k in range(n_good) if 4 * k not in bad}  # an intact RMC
        timed = [k for k in range(n_good) if 4 * k not in bad or 4 * k + 1 not in bad]
        for k in range(n_good):
            if 4 * k + 3 not in bad and timed:
                before = [j for j in timed if j <= k]
                moving.add(before[-1] if before else timed[0])
        moving = [k for k in fixes if k in moving]
        assert summary["counts"]["written"] == (len(moving) if 2 * len(moving) >= len(fixes) else len(fixes))


@FUZZ
@given(raw=st.binary(max_size=400))
def test_nmea_binary_garbage(raw):
    """Random bytes hold no sentence with a valid checksum: always a one-line refusal."""
    with tempfile.TemporaryDirectory() as tmp:
        summary, _ = _nmea_run(Path(tmp), raw, date=DAY)
    assert summary is None


@FUZZ
@given(cut=st.integers(0, 400))
def test_nmea_truncated_file(cut):
    """A log cut anywhere: every GGA that is whole (its checksum included) is a fix; the first
    epoch's RMC comes before its GGA, so the date is there whenever a fix is."""
    lines = [s for k in range(5) for s in _good_epoch(k)]
    text = "\n".join(lines).encode()
    ends = np.cumsum([len(ln) + 1 for ln in lines]) - 1  # the offset just past each line's checksum
    whole_gga = sum(1 for i, e in enumerate(ends) if i % 4 == 1 and e <= cut)
    with tempfile.TemporaryDirectory() as tmp:
        summary, _ = _nmea_run(Path(tmp), text[:cut])
    assert (summary is not None) == (whole_gga > 0), cut
    if summary is not None:
        assert summary["counts"]["written"] == whole_gga


def test_nmea_empty_file_and_cli(tmp_path):
    for data in (b"", b"\n\n  \r\n", b"\x00\x01\x02"):
        summary, log = _nmea_run(tmp_path, data, date=DAY)
        assert summary is None
    imu = _write_rows(tmp_path / "imu.txt", _imu_rows(_sow(43200.0) - 2.0, 300))
    _check_cli_error(["convert", "nmea", str(log), "--imu", str(imu), "--out", str(tmp_path / "d")], log)
    missing = tmp_path / "nope.nmea"
    _check_cli_error(["convert", "nmea", str(missing), "--imu", str(imu), "--out", str(tmp_path / "d")], missing)
    log.write_text("\n".join(_good_epoch(0)))
    bad_imu = tmp_path / "bad_imu.txt"
    bad_imu.write_text("1 2 3\n")
    _check_cli_error(["convert", "nmea", str(log), "--imu", str(bad_imu), "--out", str(tmp_path / "d")], bad_imu)


# ------------------------------------------------------------------------------------------ CSV


CSV_TOKENS = ["0", "1.5", "-2e-3", "1e400", "nan", "inf", "-inf", "NaN", "abc", "1_0", "", " ", "1e308",
              "1e-320", '"3"', '"', "10", "10", "11"]


@st.composite
def csv_tables(draw):
    """An IMU-like CSV: header t,a..f; rows of random tokens or numbers, random widths, times shuffled."""
    n = draw(st.integers(0, 14))
    rows = []
    for i in range(n):
        kind = draw(st.sampled_from(["good"] * 6 + ["floats", "time", "soup"]))
        t = 1.0 + 0.1 * i
        if kind == "good":
            row = [repr(t)] + [repr(v) for v in draw(st.lists(st.floats(-50, 50), min_size=6, max_size=6))]
        elif kind == "floats":
            vals = draw(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=6, max_size=6))
            row = [repr(t)] + [repr(v) for v in vals]
        elif kind == "time":
            row = [repr(draw(st.sampled_from([t - 0.1, t - 0.2, 0.0, 1e11, t + 5.0])))] + ["0"] * 6
        else:
            row = draw(st.lists(st.sampled_from(CSV_TOKENS), min_size=0, max_size=9))
        rows.append(",".join(row))
    return "t,a,b,c,d,e,f\n" + "\n".join(rows)


IMU_MAP = "t=t,gx=a,gy=b,gz=c,ax=d,ay=e,az=f"


def _csv_run(tmp: Path, imu_text: str, gnss_text: str | None = None, **opts):
    imu_csv = tmp / "imu.csv"
    imu_csv.write_text(imu_text)
    gnss_csv = tmp / "gnss.csv"
    gnss_csv.write_text(gnss_text if gnss_text is not None else "t,lat,lon,h\n1,30,114,20\n2,30,114,20\n")
    out = tmp / "drive"
    entries = [(imu_csv, "imu", csvmap.parse_map(IMU_MAP, "imu"), opts),
               (gnss_csv, "gnss", csvmap.parse_map("t=t,lat=lat,lon=lon,h=h", "gnss"), {"sigma_m": [1, 1, 2]})]
    try:
        return csvmap.convert_csv(entries, out)
    except NavjaxError as exc:
        text = str(exc)
        assert "\n" not in text and (str(imu_csv) in text or str(gnss_csv) in text), text
        assert not out.exists()
        return None


@FUZZ
@given(text=csv_tables(), skip=st.booleans())
def test_csv_token_soup(text, skip):
    with tempfile.TemporaryDirectory() as tmp:
        summary = _csv_run(Path(tmp), text, skip_nonfinite=skip)
        if summary is not None:
            read_drive(summary["out"])


@FUZZ
@given(bad=st.sampled_from(["nan", "inf", "-inf", "1e400"]), row=st.integers(0, 9), col=st.integers(0, 6))
def test_csv_nan_inf_names_line(bad, row, col):
    rows = [[float(i) * 0.1 + 1.0] + [0.01] * 6 for i in range(10)]
    text = "t,a,b,c,d,e,f\n" + "\n".join(",".join(repr(v) for v in r) for r in rows)
    lines = text.split("\n")
    fields = lines[row + 1].split(",")
    fields[col] = bad
    lines[row + 1] = ",".join(fields)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        assert _csv_run(tmp, "\n".join(lines)) is None
        with pytest.raises(NavjaxError, match=rf"imu.csv:{row + 2} field") as exc:
            csvmap.read_columns(tmp / "imu.csv", csvmap.parse_map(IMU_MAP, "imu"))
        assert "non-finite" in str(exc.value)


@FUZZ
@given(width=st.integers(1, 12).filter(lambda w: w != 7), row=st.integers(0, 5))
def test_csv_wrong_column_count_names_line(width, row):
    rows = [",".join(["1.0"] * 7) for _ in range(6)]
    rows[row] = ",".join(["1.0"] * width)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "imu.csv").write_text("t,a,b,c,d,e,f\n" + "\n".join(rows))
        with pytest.raises(NavjaxError, match=rf"imu.csv:{row + 2}"):
            csvmap.read_columns(tmp / "imu.csv", csvmap.parse_map(IMU_MAP, "imu"))


@FUZZ
@given(times=st.lists(st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.4, 0.5]), min_size=2, max_size=8))
def test_csv_duplicate_or_backwards_times(times):
    text = "t,a,b,c,d,e,f\n" + "\n".join(f"{t!r},0,0,0,0,0,9.8" for t in times)
    increasing = all(b > a for a, b in zip(times, times[1:]))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        summary = _csv_run(tmp, text, gnss_text="t,lat,lon,h\n0.3,30,114,20\n")
        if not increasing:
            assert summary is None
            k = next(i for i, (a, b) in enumerate(zip(times, times[1:])) if not b > a) + 1
            with pytest.raises(NavjaxError, match=rf"imu.csv:{k + 2} field 't'.*(duplicate|backwards)"):
                csvmap.sensor_table(tmp / "imu.csv", "imu", csvmap.parse_map(IMU_MAP, "imu"),
                                    csvmap._options({}, "csv.imu"))


def test_csv_cli_errors(tmp_path):
    imu = tmp_path / "imu.csv"
    imu.write_text("t,a,b,c,d,e,f\n0,0,0,0,0,0,9.8\n0,0,0,0,0,0,9.8\n")
    gnss = tmp_path / "gnss.csv"
    gnss.write_text("t,lat,lon,h\n0,30,114,20\n")
    base = ["convert", "csv", str(imu), str(gnss), "--out", str(tmp_path / "d"), "--sensor", "imu", "--map", IMU_MAP,
            "--sensor", "gnss", "--map", "t=t,lat=lat,lon=lon,h=h", "--gnss-sigma", "1,1,2"]
    _check_cli_error(base, imu)  # duplicate time
    imu.write_text("t,a,b,c,d,e,f\n0,0,0,0,0,0,9.8\n1,0,0,0\n")
    _check_cli_error(base, imu)  # wrong column count
    imu.write_text("t,x\n0,1\n")
    _check_cli_error(base, imu)  # missing column
    assert not (tmp_path / "d").exists()


# ------------------------------------------------------------------------------------------ OB_GINS


@FUZZ
@given(widths=st.lists(st.integers(0, 10), min_size=1, max_size=8), odd=st.booleans())
def test_obgins_wrong_column_counts(widths, odd):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        imu = tmp / "imu.txt"
        base = _imu_rows(0.0, 60, odo=1.0)
        lines = [" ".join(repr(float(x)) for x in r) for r in base]
        for k, w in enumerate(widths):
            lines[3 * k] = " ".join(lines[3 * k].split()[:w]) if w <= 8 else lines[3 * k] + " 1.0" * (w - 8)
        if odd:
            lines = [" ".join(line.split()[:7]) for line in lines]
        imu.write_text("\n".join(lines))
        gnss = _write_rows(tmp / "gnss.txt", [[1.0, 30.0, 114.0, 20.0, 1.0, 1.0, 2.0]])
        out = tmp / "d"
        _outcome(lambda: obgins.convert_obgins(imu, out, gnss_path=gnss), imu, out=out, line_expected=True)


@FUZZ
@given(rows=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=8, max_size=8),
                     min_size=0, max_size=6),
       gnss_rows=st.lists(st.lists(st.floats(-1e3, 1e6), min_size=7, max_size=7), min_size=0, max_size=3))
def test_obgins_random_rows(rows, gnss_rows):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        imu = _write_rows(tmp / "imu.txt", rows) if rows else (tmp / "imu.txt")
        imu.touch()
        gnss = _write_rows(tmp / "gnss.txt", gnss_rows) if gnss_rows else (tmp / "gnss.txt")
        gnss.touch()
        out = tmp / "d"
        try:
            obgins.convert_obgins(imu, out, gnss_path=gnss)
        except NavjaxError as exc:
            assert "\n" not in str(exc) and (str(imu) in str(exc) or str(gnss) in str(exc))
            assert not out.exists()
        else:
            read_drive(out)


def test_obgins_cli_errors(tmp_path):
    imu = tmp_path / "imu.txt"
    imu.write_text("1 2 3 4 5\n")
    gnss = _write_rows(tmp_path / "gnss.txt", [[1.0, 30.0, 114.0, 20.0, 1.0, 1.0, 2.0]])
    _check_cli_error(["convert", "obgins", str(imu), "--gnss", str(gnss), "--out", str(tmp_path / "d")], imu)
    _write_rows(imu, _imu_rows(0.0, 50, odo=1.0))
    gnss.write_text("1 2 3\n")
    _check_cli_error(["convert", "obgins", str(imu), "--gnss", str(gnss), "--out", str(tmp_path / "d")], gnss)


# ------------------------------------------------------------------------------------------ Kingston


@pytest.fixture(scope="module")
def kingston_arrays():
    """The real variables of every Kingston file (to write altered copies)."""
    import scipy.io

    out = {}
    for key, rel in kingston.FILES.items():
        names = [n for n in kingston.VARIABLES[key] if n not in ("f", "w")]
        m = scipy.io.loadmat(KINGSTON / rel, squeeze_me=True, variable_names=names)
        out[key] = {n: np.asarray(m[n], dtype=np.float64) for n in names}
    return out


def _kingston_copy(root: Path) -> Path:
    for rel in kingston.FILES.values():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).symlink_to(KINGSTON / rel)
    return root


@st.composite
def kingston_damage(draw):
    key = draw(st.sampled_from(sorted(kingston.FILES)))
    how = draw(st.sampled_from(["garbage", "truncated", "empty", "nan", "shuffle", "short", "drop_var", "string",
                                "scale"]))
    return key, how, draw(st.integers(0, 2**31 - 1))


def _damage(root: Path, key: str, how: str, seed: int, arrays: dict) -> Path:
    import scipy.io

    rng = random.Random(seed)
    target = root / kingston.FILES[key]
    real = (KINGSTON / kingston.FILES[key]).read_bytes()
    target.unlink()
    if how == "garbage":
        target.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 600))))
    elif how == "truncated":
        target.write_bytes(real[: rng.randrange(0, min(len(real), 4000))])
    elif how == "empty":
        target.write_bytes(b"")
    else:
        data = {n: v.copy() for n, v in arrays[key].items()}
        name = rng.choice(sorted(data))
        if how == "nan":
            data[name][rng.randrange(len(data[name]))] = rng.choice([math.nan, math.inf])
        elif how == "shuffle":
            i = rng.randrange(len(data[name]) - 1)
            data[name][[i, i + 1]] = data[name][[i + 1, i]]
        elif how == "short":
            data[name] = data[name][: rng.randrange(0, 3)]
        elif how == "drop_var":
            del data[name]
        elif how == "scale":  # wild values: caught when the converted folder is validated
            data[name] = data[name] * rng.choice([1e6, -1.0, 0.0])
        else:
            data[name] = "not numbers"
        scipy.io.savemat(target, data)
    return target


@needs_kingston
@FEW
@given(damage=kingston_damage())
def test_kingston_damaged_file(damage, kingston_arrays):
    key, how, seed = damage
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = _kingston_copy(tmp / "src")
        target = _damage(root, key, how, seed, kingston_arrays)
        out = tmp / "drive"
        try:
            kingston.convert_kingston(root, out)
        except NavjaxError as exc:
            assert "\n" not in str(exc) and str(root) in str(exc), str(exc)
            assert not out.exists()
        else:  # a harmless change (e.g. a swapped pair of equal values) converts fine
            read_drive(out)
        assert target.exists()


@needs_kingston
@pytest.mark.parametrize("how", ["missing", "garbage"])
def test_kingston_cli_damaged_imu(tmp_path, how):
    root = _kingston_copy(tmp_path / "src")
    target = root / kingston.FILES["imu"]
    target.unlink()
    if how == "garbage":
        target.write_bytes(b"\x00garbage" * 100)
    _check_cli_error(["convert", "kingston", str(root), "--out", str(tmp_path / "d")], target)
    assert not (tmp_path / "d").exists()
    _check_cli_error(["convert", "kingston", str(tmp_path / "nothing"), "--out", str(tmp_path / "d")],
                     tmp_path / "nothing")
