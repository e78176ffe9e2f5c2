"""Drive folder reader/writer: round trip, alignment, counts, validation messages, atomic writes."""

import navjax  # noqa: F401  (x64)

import math

import numpy as np
import pytest

import navjax.io.drive as drive_module
from navjax.errors import NavjaxError
from navjax.io import read_drive, read_table, write_drive

DT = 0.01
T0 = 1000.0
N = 201


def _imu(n=N):
    """A level, slowly turning vehicle at 100 Hz: small rates and gravity on the z axis (FRD)."""
    rng = np.random.default_rng(1)
    t = T0 + DT * np.arange(n)
    dtheta = rng.normal(0.0, 1e-4, (n, 3))
    dvel = rng.normal(0.0, 1e-3, (n, 3)) + np.array([0.0, 0.0, -9.81 * DT])
    return np.column_stack([t, dtheta, dvel])


POS_SIGMA = [1.5, 1.6, 3.0]
VEL = [10.0, 1.0, -0.1]


def _gnss():
    """13-column fixes in KF-GINS's order (t lat lon h vN vE vD σN σE σD σvN σvE σvD): one exactly
    on t[10], one between t[20] and t[21], then every 0.5 s + 3 ms."""
    t = np.concatenate([[T0 + 10 * DT, T0 + 20 * DT + 0.004], T0 + 0.303 + 0.5 * np.arange(3)])
    m = len(t)
    lat, lon = 30.123456789012 + 1e-6 * np.arange(m), 114.987654321098 + 1e-6 * np.arange(m)
    return np.column_stack([t, lat, lon, 25.0 + np.arange(m), np.full((m, 3), VEL), np.full((m, 3), POS_SIGMA),
                            np.full((m, 3), 0.1)])


def _gnss7():
    """The same fixes as 7 columns: t lat lon h σN σE σD."""
    g = _gnss()
    return np.column_stack([g[:, :4], g[:, 7:10]])


def _odo():
    t = T0 + 0.055 + 0.1 * np.arange(19)
    return np.column_stack([t, 10.0 + 0.01 * np.arange(19)])


def _baro():
    t = T0 + 0.0 + 0.25 * np.arange(8)
    return np.column_stack([t, 101325.0 - np.arange(8), np.full(8, 288.15)])


def _truth():
    sow = T0 + 0.1 * np.arange(21)
    m = len(sow)
    return np.column_stack([np.full(m, 2100.0), sow, np.full(m, 30.1), np.full(m, 114.9), np.full(m, 20.0),
                            np.full((m, 3), [10.0, 1.0, 0.0]), np.full((m, 3), [1.0, -2.0, 95.0])])


CONFIG = {
    "imu": {"rate_hz": 100.0},
    "gnss": {"lever_arm_m": [0.5, -0.2, -1.1]},
    "odometer": {"kind": "speed"},
    "alignment": {"static_s": 0.5},
    "drive": {"sensors": "paper"},
    "source": {"adapter": "test", "dropped": 0},
}


def _write(path, **changes):
    """A valid folder with all five files and drive.toml; keyword arguments replace tables."""
    tables = {"imu": _imu(), "gnss": _gnss(), "odo": _odo(), "baro": _baro(), "truth": _truth(), "config": CONFIG}
    tables.update(changes)
    write_drive(path, **tables)
    return path


def _edit_line(path, line, text):
    """Replace 1-based line ``line`` of a text file."""
    lines = path.read_text().split("\n")
    lines[line - 1] = text
    path.write_text("\n".join(lines))


# --------------------------------------------------------------------------------------- round trip


def test_round_trip_is_lossless(tmp_path):
    folder = _write(tmp_path / "drive")
    for name, table, ncols in [("imu.txt", _imu(), 7), ("gnss.txt", _gnss(), (7, 13)), ("odo.txt", _odo(), 2),
                               ("baro.txt", _baro(), 3), ("truth.nav", _truth(), 11)]:
        np.testing.assert_array_equal(read_table(folder / name, ncols, name=name), table)
    got = read_drive(folder)
    imu = _imu()
    np.testing.assert_array_equal(got.drive.t, imu[:, 0])
    np.testing.assert_array_equal(got.drive.dtheta, imu[:, 1:4])
    np.testing.assert_array_equal(got.drive.dvel, imu[:, 4:7])
    fixes = got.drive.gnss_lla[got.drive.gnss_mask]
    np.testing.assert_allclose(np.degrees(fixes[:, :2]), _gnss()[:, 1:3], rtol=1e-14)
    np.testing.assert_array_equal(fixes[:, 2], _gnss()[:, 3])
    np.testing.assert_array_equal(got.drive.gnss_vel[got.drive.gnss_vel_mask], np.tile(VEL, (5, 1)))
    np.testing.assert_array_equal(got.drive.gnss_vel_sigma[got.drive.gnss_mask], 0.1)
    np.testing.assert_array_equal(got.drive.gnss_pos_sigma[got.drive.gnss_mask], np.tile(POS_SIGMA, (5, 1)))
    assert got.truth.t.shape == (21,)
    np.testing.assert_allclose(got.truth.rpy[0], np.radians([1.0, -2.0, 95.0]), rtol=1e-15)
    np.testing.assert_array_equal(got.truth.week, 2100.0)
    assert got.config["gnss"]["lever_arm_m"] == [0.5, -0.2, -1.1]
    assert got.config["alignment"]["static_s"] == 0.5
    assert got.config["drive"]["sensors"] == "paper"
    assert got.config["source"] == {"adapter": "test", "dropped": 0}
    assert got.config["meta"] == {}  # an unknown section is an error (tests/test_faults.py)


def test_dtypes_and_no_nan(tmp_path):
    got = read_drive(_write(tmp_path / "drive")).drive
    for name, value in got._asdict().items():
        assert value.shape[0] == N, name
        assert value.dtype == (bool if name.endswith("_mask") else np.float64), name
        assert np.isfinite(value).all(), name


def test_config_written_back_round_trips(tmp_path):
    first = read_drive(_write(tmp_path / "a"))
    second = read_drive(_write(tmp_path / "b", config=first.config))
    assert second.config == first.config


def test_minimal_folder_defaults(tmp_path):
    folder = tmp_path / "drive"
    write_drive(folder, imu=_imu(), gnss=_gnss7())
    got = read_drive(folder)
    assert got.truth is None
    assert got.config["imu"]["rate_hz"] == pytest.approx(100.0)
    assert got.config["gnss"]["lever_arm_m"] == [0.0, 0.0, 0.0]
    assert got.config["odometer"] == {"kind": "speed", "pulse_factor": None}
    assert got.config["alignment"]["static_s"] is None
    assert not got.drive.gnss_vel_mask.any() and not got.drive.odo_mask.any() and not got.drive.baro_mask.any()
    assert got.counts["odo"] == 0 and got.counts["baro"] == 0 and got.counts["gnss_vel"] == 0


def test_comma_separated_crlf_and_comments(tmp_path):
    path = tmp_path / "odo.txt"
    path.write_bytes(b"\xef\xbb\xbf# t, v\r\n1.0, 2.5\r\n\r\n  # note\r\n2.0,3.5 # trailing comment\r\n")
    np.testing.assert_array_equal(read_table(path, 2, name="odo.txt"), [[1.0, 2.5], [2.0, 3.5]])


# ---------------------------------------------------------------------------------------- alignment


def test_alignment_exact_and_between(tmp_path):
    got = read_drive(_write(tmp_path / "drive"))
    d = got.drive
    assert d.gnss_mask[10] and d.gnss_dt[10] == 0.0
    assert d.gnss_mask[21] and d.gnss_dt[21] == pytest.approx(0.006, abs=1e-9)
    expected = {10, 21, 31, 81, 131}  # T0+0.303 -> sample 31 (dt 0.007), and every 0.5 s later
    assert set(np.flatnonzero(d.gnss_mask)) == expected
    assert d.gnss_dt[31] == pytest.approx(0.007, abs=1e-9)
    assert (d.gnss_dt >= 0).all() and (d.gnss_dt[~d.gnss_mask] == 0).all()
    assert (d.gnss_lla[~d.gnss_mask] == 0).all()
    odo_idx = np.flatnonzero(d.odo_mask)
    np.testing.assert_array_equal(odo_idx, 6 + 10 * np.arange(19))  # T0+0.055 -> sample 6
    np.testing.assert_allclose(d.odo_dt[odo_idx], 0.005, atol=1e-9)
    np.testing.assert_array_equal(d.odo_speed[odo_idx], _odo()[:, 1])
    baro_idx = np.flatnonzero(d.baro_mask)
    np.testing.assert_array_equal(baro_idx, 25 * np.arange(8))
    np.testing.assert_array_equal(d.baro_dt[baro_idx], 0.0)
    assert got.counts["gnss"] == 5 and got.counts["odo"] == 19 and got.counts["baro"] == 8


def test_first_sample_window_and_outside_dropped(tmp_path):
    t = [T0 - 0.02, T0 - 0.005, T0 + 0.5, T0 + (N - 1) * DT, T0 + (N - 1) * DT + 0.001]
    gnss = np.column_stack([t, np.full((5, 3), [30.0, 114.0, 10.0]), np.ones((5, 3))])
    got = read_drive(_write(tmp_path / "drive", gnss=gnss))
    d = got.drive
    assert d.gnss_mask[0] and d.gnss_dt[0] == pytest.approx(0.005, abs=1e-9)
    assert d.gnss_mask[N - 1] and d.gnss_dt[N - 1] == 0.0
    assert got.counts["gnss"] == 3 and got.counts["gnss_dropped_outside"] == 2 and got.counts["gnss_rows"] == 5


def test_same_sample_keeps_last_and_counts(tmp_path):
    t = [T0 + 0.101, T0 + 0.103, T0 + 0.109, T0 + 0.2]
    gnss = np.column_stack([t, [30.0, 30.1, 30.2, 30.3], np.full((4, 2), [114.0, 10.0]), np.ones((4, 3))])
    got = read_drive(_write(tmp_path / "drive", gnss=gnss))
    d = got.drive
    assert np.flatnonzero(d.gnss_mask).tolist() == [11, 20]
    assert np.degrees(d.gnss_lla[11, 0]) == pytest.approx(30.2)
    assert d.gnss_dt[11] == pytest.approx(0.001, abs=1e-9)
    assert got.counts["gnss_dropped_same_sample"] == 2 and got.counts["gnss"] == 2


def test_odometer_pulses_become_speed(tmp_path):
    t = T0 + 0.2 * np.arange(6)
    odo = np.column_stack([t, [0, 100, 120, 80, 0, 50]])
    config = {"odometer": {"kind": "pulses", "pulse_factor": 0.02}}
    got = read_drive(_write(tmp_path / "drive", odo=odo, config=config))
    idx = np.flatnonzero(got.drive.odo_mask)
    np.testing.assert_array_equal(idx, 20 * np.arange(1, 6))
    np.testing.assert_allclose(got.drive.odo_speed[idx], np.array([100, 120, 80, 0, 50]) * 0.02 / 0.2)
    assert got.counts["odo_dropped_first_pulse"] == 1 and got.counts["odo"] == 5


# --------------------------------------------------------------------------------------- validation


def _expect(folder, file, line, *words):
    """read_drive raises NavjaxError naming ``file`` and ``line`` (None: no line) and the words."""
    with pytest.raises(NavjaxError) as info:
        read_drive(folder)
    message = str(info.value)
    assert "\n" not in message and "np." not in message, message
    assert file in message, message
    assert info.value.line == line, message
    if line is not None:
        assert f"{file}:{line}" in message, message
    for word in words:
        assert word.lower() in message.lower(), message
    return message


# (file, 1-based line, replacement text, words the message must contain).  Line 1 is the header,
# data row k (0-based) is line k + 2.
LINE_CASES = [
    ("imu.txt", 5, "1000.03 0 0 0 0 0 abc", ["'abc'", "not a number"]),
    ("imu.txt", 6, "1000.04 0 0 0 0 0", ["expected 7", "got 6"]),
    ("imu.txt", 7, "1000.05 0 0 0 0 0 0 0", ["expected 7", "got 8"]),
    ("imu.txt", 8, "1000.06 0 nan 0 0 0 0", ["non-finite"]),
    ("imu.txt", 9, "1000.07 0 0 0 0 inf 0", ["non-finite"]),
    ("imu.txt", 10, "1000.07 0 0 0 0 0 0", ["duplicate"]),
    ("imu.txt", 10, "1000.05 0 0 0 0 0 0", ["backwards"]),
    ("imu.txt", 12, "1000.10 0 0 0 0 0 10", ["100 g"]),
    ("imu.txt", 13, "1000.11 0 0 2 0 0 0", ["10000 deg/s"]),
    ("imu.txt", 3, "1e11 0 0 0 0 0 0", ["implausible"]),
    ("gnss.txt", 2, "1000.1 30 114 10 1 1 1 0", ["expected 7 or 13", "got 8"]),
    ("gnss.txt", 2, "1000.1 30 114 10 1 1 1", ["expected 7 columns (as on line 2)", "got 13"]),
    ("gnss.txt", 3, "1000.3 91 114 10 0 0 0 1 1 1 1 1 1", ["latitude"]),
    ("gnss.txt", 3, "1000.3 30 361 10 0 0 0 1 1 1 1 1 1", ["longitude"]),
    ("gnss.txt", 4, "1000.4 30 114 100001 0 0 0 1 1 1 1 1 1", ["height"]),
    ("gnss.txt", 4, "1000.4 30 114 10 0 0 0 1 0 1 1 1 1", ["position sigma", "columns 8-10"]),
    ("gnss.txt", 5, "1000.9 30 114 10 0 0 0 1 1 1 1 -1 1", ["velocity sigma", "columns 11-13"]),
    ("odo.txt", 4, "1000.255 101", ["odometer speed"]),
    ("baro.txt", 3, "1000.25 5000 288", ["pressure"]),
    ("baro.txt", 4, "1000.5 100000 100", ["temperature"]),
    ("truth.nav", 6, "2100 1000.4 30 114 20 0 0 0 181 0 0", ["roll"]),
    ("truth.nav", 7, "2100 1000.5 30 114 20 0 0 0 0 -91 0", ["pitch"]),
    ("truth.nav", 8, "2100 1000.5 30 114 20 0 0 0 0 0 0", ["duplicate"]),
]


@pytest.mark.parametrize("file,line,text,words", LINE_CASES)
def test_bad_line_names_file_and_line(tmp_path, file, line, text, words):
    folder = _write(tmp_path / "drive")
    _edit_line(folder / file, line, text)
    expected_line = 3 if "as on line 2" in words[0] else line  # the first row sets the count
    _expect(folder, file, expected_line, *words)


@pytest.mark.parametrize("file", ["imu.txt", "gnss.txt"])
def test_missing_required_file(tmp_path, file):
    folder = _write(tmp_path / "drive")
    (folder / file).unlink()
    _expect(folder, file, None, "missing")


@pytest.mark.parametrize("file", ["imu.txt", "gnss.txt", "odo.txt", "baro.txt", "truth.nav"])
def test_empty_file(tmp_path, file):
    folder = _write(tmp_path / "drive")
    (folder / file).write_text("# only a comment\n\n")
    _expect(folder, file, None, "no data rows")


def test_undecodable_bytes(tmp_path):
    folder = _write(tmp_path / "drive")
    raw = (folder / "gnss.txt").read_bytes().split(b"\n")
    raw[2] = b"\xff\xfe\x80garbage"
    (folder / "gnss.txt").write_bytes(b"\n".join(raw))
    _expect(folder, "gnss.txt", 3, "undecodable")


def test_binary_garbage(tmp_path):
    folder = _write(tmp_path / "drive")
    (folder / "gnss.txt").write_bytes(b"1 2 3\n" + bytes(range(256)) * 4)
    _expect(folder, "gnss.txt", 2, "binary")


def test_binary_garbage_in_imu_txt_is_taken_as_binary_imu_and_refused_by_size(tmp_path):
    folder = _write(tmp_path / "drive")
    (folder / "imu.txt").write_bytes(b"1 2 3\n" + bytes(range(256)) * 4)  # 1030 bytes
    _expect(folder, "imu.txt", None, "binary", "1030 bytes", "not a multiple of 56")


@pytest.mark.parametrize("jump,words", [(0.05, "gap before this sample"), (-0.006, "too close")])
def test_imu_gap_or_crowding_names_line(tmp_path, jump, words):
    imu = _imu()
    imu[100:, 0] += jump
    folder = _write(tmp_path / "drive", imu=imu)
    _expect(folder, "imu.txt", 102, words)


def test_single_imu_sample(tmp_path):
    folder = tmp_path / "drive"
    write_drive(folder, imu=_imu(1), gnss=_gnss()[:1])
    _expect(folder, "imu.txt", 2, "at least 2")


def test_missing_folder(tmp_path):
    with pytest.raises(NavjaxError, match="not found"):
        read_drive(tmp_path / "nope")


TOML_CASES = [
    ("[imu\nrate_hz = 100\n", None, "invalid TOML"),
    ("[imu]\nrate_hz = 'fast'\n", "imu.rate_hz", "finite number"),
    ("[imu]\nrate_hz = -5.0\n", "imu.rate_hz", "> 0"),
    ("[imu]\nrate_hz = 10.0\n", "imu.rate_hz", "disagrees"),
    ("imu = 5\n", "imu", "table"),
    ("[gnss]\nlever_arm_m = [1.0, 2.0]\n", "gnss.lever_arm_m", "3 numbers"),
    ("[gnss]\nlever_arm_m = [1.0, 'a', 2.0]\n", "gnss.lever_arm_m", "finite number"),
    ("[odometer]\nkind = 'wheel'\n", "odometer.kind", "one of"),
    ("[odometer]\nkind = 'pulses'\n", "odometer.pulse_factor", "required"),
    ("[alignment]\nstatic_s = -1\n", "alignment.static_s", ">= 0"),
    ("[drive]\nsensors = 3\n", "drive.sensors", "string"),
]


@pytest.mark.parametrize("text,field,words", TOML_CASES)
def test_bad_drive_toml_names_field(tmp_path, text, field, words):
    folder = _write(tmp_path / "drive")
    (folder / "drive.toml").write_text(text)
    with pytest.raises(NavjaxError) as info:
        read_drive(folder)
    message = str(info.value)
    assert "drive.toml" in message and words.lower() in message.lower(), message
    assert info.value.field == field
    if field is not None:
        assert field in message


def test_toml_syntax_error_has_line(tmp_path):
    folder = _write(tmp_path / "drive")
    (folder / "drive.toml").write_text("[imu]\nrate_hz = 100\n[gnss\n")
    with pytest.raises(NavjaxError) as info:
        read_drive(folder)
    assert info.value.line == 3


def test_undecodable_drive_toml(tmp_path):
    folder = _write(tmp_path / "drive")
    (folder / "drive.toml").write_bytes(b"[imu]\nrate_hz = \xff\n")
    with pytest.raises(NavjaxError, match="drive.toml"):
        read_drive(folder)


@pytest.mark.parametrize("kwargs,words", [
    ({"imu": np.zeros((3, 6))}, "imu.txt table must be"),
    ({"gnss": np.zeros((3, 8))}, "gnss.txt table must be"),
    ({"imu": [[1, 2, "x", 4, 5, 6, 7]]}, "cannot convert"),
    ({"odo": np.array([[1.0, np.nan]])}, "NaN"),
    ({"imu": np.zeros((0, 7))}, "no rows"),
    ({"config": {"imu": {"rate_hz": object()}}}, "TOML"),
])
def test_write_rejects_bad_tables(tmp_path, kwargs, words):
    with pytest.raises(NavjaxError, match=words):
        _write(tmp_path / "drive", **kwargs)
    assert not (tmp_path / "drive").exists()


# ------------------------------------------------------------------------------------------ atomic


def _interrupt_after(monkeypatch, calls_before_failure):
    real = drive_module._write_file
    calls = []

    def flaky(path, text):
        if len(calls) == calls_before_failure:
            raise KeyboardInterrupt("simulated interruption")
        calls.append(path)
        real(path, text)

    monkeypatch.setattr(drive_module, "_write_file", flaky)


def test_interrupted_write_leaves_no_folder(tmp_path, monkeypatch):
    _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        _write(tmp_path / "drive")
    assert list(tmp_path.iterdir()) == []


def test_interrupted_overwrite_keeps_old_folder(tmp_path, monkeypatch):
    folder = _write(tmp_path / "drive")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    _interrupt_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        _write(folder, imu=_imu(50))
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["drive"]


def test_overwrite_replaces_whole_folder(tmp_path):
    folder = _write(tmp_path / "drive")
    write_drive(folder, imu=_imu(), gnss=_gnss())
    assert sorted(p.name for p in folder.iterdir()) == ["gnss.txt", "imu.txt"]


# ------------------------------------------------------------------------------------------- speed


def test_hour_of_50hz_imu_round_trips_exactly(tmp_path):
    """A full-size file (speed is measured in benchmarks/, not here)."""
    n = 180_000
    rng = np.random.default_rng(0)
    t = 4e5 + 0.02 * np.arange(n)
    imu = np.column_stack([t, rng.normal(0, 1e-4, (n, 3)), rng.normal(0, 1e-3, (n, 3))])
    gnss = np.column_stack([t[::50], np.full((n // 50, 3), [30.0, 114.0, 10.0]), np.ones((n // 50, 3))])
    write_drive(tmp_path / "drive", imu=imu, gnss=gnss)
    got = read_table(tmp_path / "drive" / "imu.txt", 7, name="imu.txt")
    np.testing.assert_array_equal(got, imu)
    assert math.isclose(read_drive(tmp_path / "drive").config["imu"]["rate_hz"], 50.0)


# ------------------------------------------------------------------ gnss.txt in KF-GINS's column order


def _kfgins_reader(path):
    """A gnss.txt reader written to KF-GINS's column order (src/fileio/gnssfileloader.h; docs/formats.md):
    ``t lat lon h`` then, in a 13-value row, ``vN vE vD`` (5-7), the position σ (8-10) and the
    velocity σ (11-13); in a 7-value row the position σ is 5-7.  Comment lines skipped."""
    rows = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            rows.append([float(x) for x in line.replace(",", " ").split()])
    out = []
    for r in rows:
        if len(r) == 7:
            out.append({"t": r[0], "blh": r[1:4], "std": r[4:7], "vel": None, "vstd": None})
        else:
            out.append({"t": r[0], "blh": r[1:4], "vel": r[4:7], "std": r[7:10], "vstd": r[10:13]})
    return out


def _moving_fixes(m=20, v=(8.0, 3.0, -0.4), dt=1.0):
    """13-column KF-GINS-order fixes of a car moving at constant NED velocity ``v``: positions that agree
    with the velocity, and position, velocity and σ values all different, so a swap shows."""
    t = T0 + 0.5 + dt * np.arange(m)
    lat0, lon0, R = 30.0, 114.0, 6.371e6
    n, e, d = (np.outer(np.arange(m) * dt, v)).T
    lat = lat0 + np.degrees(n / R)
    lon = lon0 + np.degrees(e / (R * np.cos(np.radians(lat0))))
    vel = np.tile(v, (m, 1)) + 0.01 * np.arange(m)[:, None]
    sig = np.tile([1.2, 1.3, 2.5], (m, 1))
    vsig = np.tile([0.05, 0.06, 0.09], (m, 1))
    return np.column_stack([t, lat, lon, 50.0 - d, vel, sig, vsig])


def _slow_imu(seconds=25.0):
    n = int(seconds / DT) + 1
    return np.column_stack([T0 + DT * np.arange(n), np.zeros((n, 3)), np.tile([0.0, 0.0, -9.81 * DT], (n, 1))])


def test_kfgins_order_file_gives_navjax_the_right_velocity_and_sigma(tmp_path):
    """A file written by hand in KF-GINS's order (not through navjax's writer) with known velocities."""
    folder = tmp_path / "drive"
    folder.mkdir()
    g = _moving_fixes()
    (folder / "gnss.txt").write_text("\n".join(" ".join(repr(x) for x in row) for row in g.tolist()) + "\n")
    np.savetxt(folder / "imu.txt", _slow_imu(), fmt="%.6f")
    d = read_drive(folder).drive
    assert d.gnss_mask.sum() == len(g) and d.gnss_vel_mask.sum() == len(g)
    np.testing.assert_array_equal(d.gnss_vel[d.gnss_mask], g[:, 4:7])
    np.testing.assert_array_equal(d.gnss_pos_sigma[d.gnss_mask], g[:, 7:10])
    np.testing.assert_array_equal(d.gnss_vel_sigma[d.gnss_mask], g[:, 10:13])
    assert d.gnss_vel[d.gnss_mask][0].tolist() == [8.0, 3.0, -0.4]


def test_navjax_13_column_file_reads_back_in_kfgins_order(tmp_path):
    """Round trip: navjax writes, a KF-GINS-order reader reads the same velocities and sigmas."""
    t = T0 + 0.5 + np.arange(10.0)
    vel = np.column_stack([np.linspace(-3, 9, 10), np.linspace(4, -2, 10), np.full(10, 0.25)])
    sig = np.column_stack([np.full(10, 1.1), np.full(10, 1.7), np.linspace(2.0, 3.0, 10)])
    vsig = np.column_stack([np.full(10, 0.04), np.full(10, 0.05), np.full(10, 0.11)])
    table = drive_module.gnss_table(t, np.full(10, 30.0), np.full(10, 114.0), np.full(10, 20.0), sig, vel, vsig)
    write_drive(tmp_path / "d", imu=_slow_imu(12.0), gnss=table)
    fixes = _kfgins_reader(tmp_path / "d" / "gnss.txt")
    np.testing.assert_array_equal([f["vel"] for f in fixes], vel)
    np.testing.assert_array_equal([f["std"] for f in fixes], sig)
    np.testing.assert_array_equal([f["vstd"] for f in fixes], vsig)
    header = (tmp_path / "d" / "gnss.txt").read_text().splitlines()[0]
    assert header.index("vN") < header.index("sN") < header.index("sVN")


def test_seven_column_layout_is_unchanged(tmp_path):
    """7 columns: t lat lon h σN σE σD, the same in KF-GINS and navjax (no velocity)."""
    table = drive_module.gnss_table(T0 + 0.5 + np.arange(5.0), np.full(5, 30.0), np.full(5, 114.0), np.full(5, 20.0),
                                    np.tile([1.1, 1.7, 2.9], (5, 1)))
    assert table.shape == (5, 7) and table[0, 4:7].tolist() == [1.1, 1.7, 2.9]
    write_drive(tmp_path / "d", imu=_slow_imu(6.0), gnss=table)
    assert [f["std"] for f in _kfgins_reader(tmp_path / "d" / "gnss.txt")] == [[1.1, 1.7, 2.9]] * 5
    d = read_drive(tmp_path / "d").drive
    np.testing.assert_array_equal(d.gnss_pos_sigma[d.gnss_mask], table[:, 4:7])
    assert not d.gnss_vel_mask.any()


def test_old_navjax_order_with_its_header_is_refused_with_the_fix(tmp_path):
    folder = tmp_path / "drive"
    write_drive(folder, imu=_slow_imu(), gnss=_moving_fixes())
    g = _moving_fixes()
    old = np.column_stack([g[:, :4], g[:, 7:10], g[:, 4:7], g[:, 10:13]])
    text = "# " + drive_module.OLD_GNSS_HEADER_13 + "\n" + "\n".join(" ".join(map(repr, r)) for r in old.tolist())
    (folder / "gnss.txt").write_text(text + "\n")
    message = _expect(folder, "gnss.txt", 1, "old order", "KF-GINS", "awk")
    # the awk command in the message turns the old file into the right one
    import shutil
    import subprocess

    awk = shutil.which("awk")
    if awk:
        prog = message.split("awk '")[1].split("'")[0]
        fixed = subprocess.run([awk, prog, str(folder / "gnss.txt")], capture_output=True, text=True, check=True)
        (folder / "gnss.txt").write_text(fixed.stdout)
        d = read_drive(folder).drive
        np.testing.assert_array_equal(d.gnss_vel[d.gnss_mask], g[:, 4:7])
        np.testing.assert_array_equal(d.gnss_pos_sigma[d.gnss_mask], g[:, 7:10])


@pytest.mark.parametrize("dt", [1.0, 0.1])
def test_swapped_velocity_and_sigma_without_header_are_refused(tmp_path, dt):
    """No header to tell: the velocity columns disagree with the positions, the sigma columns agree."""
    folder = tmp_path / "drive"
    g = _moving_fixes(m=200 if dt < 1 else 20, dt=dt)
    g[:, 6] = 0.4  # vN, vE, vD all > 0 (like sigmas): the case where only the positions can tell
    old = np.column_stack([g[:, :4], g[:, 7:10], g[:, 4:7], g[:, 10:13]])
    write_drive(folder, imu=_slow_imu(), gnss=g)
    np.savetxt(folder / "gnss.txt", old, fmt="%.12f")
    _expect(folder, "gnss.txt", None, "look swapped", "columns 5-6")
    np.savetxt(folder / "gnss.txt", g, fmt="%.12f")  # the right order, velocity all > 0 too: accepted
    d = read_drive(folder).drive
    np.testing.assert_allclose(d.gnss_vel[d.gnss_mask], g[:, 4:7], rtol=1e-12)


# ------------------------------------------------------------------------- i2Nav binary IMU files


def _bin_folder(tmp_path, imu=None, name="imu.bin"):
    """A valid folder whose IMU is binary, under ``name``."""
    folder = _write(tmp_path / "drive")
    (folder / "imu.txt").unlink()
    np.ascontiguousarray(_imu() if imu is None else imu, dtype="<f8").tofile(folder / name)
    return folder


@pytest.mark.parametrize("name", ["imu.bin", "imu.txt"])
def test_binary_imu_reads_bit_identical_to_its_text_twin(tmp_path, name):
    text = read_drive(_write(tmp_path / "text"))
    got = read_drive(_bin_folder(tmp_path, name=name))
    for field, value in text.drive._asdict().items():
        np.testing.assert_array_equal(getattr(got.drive, field), value, err_msg=field)
    assert got.counts["imu_format"] == "binary" and got.counts["imu_file"] == name
    assert text.counts["imu_format"] == "text"
    assert got.config["imu"]["rate_hz"] == text.config["imu"]["rate_hz"]


def test_write_drive_imu_binary_is_56_bytes_a_sample(tmp_path):
    write_drive(tmp_path / "d", imu=_imu(), gnss=_gnss(), imu_binary=True)
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["gnss.txt", "imu.bin"]
    raw = (tmp_path / "d" / "imu.bin").read_bytes()
    assert len(raw) == 56 * N
    np.testing.assert_array_equal(np.frombuffer(raw, "<f8").reshape(N, 7), _imu())


def test_binary_imu_size_not_a_multiple_of_56(tmp_path):
    folder = _bin_folder(tmp_path)
    with open(folder / "imu.bin", "ab") as f:
        f.write(b"\x00" * 20)
    _expect(folder, "imu.bin", None, f"{56 * N + 20} bytes", "not a multiple of 56", f"{N} whole samples", "20 bytes")


def test_binary_imu_of_8_columns_gets_a_hint(tmp_path):
    folder = _bin_folder(tmp_path)
    # 9 samples of 8 float64 (an odometer column): 576 bytes, a multiple of 64 and not of 56
    np.ascontiguousarray(np.column_stack([_imu(), np.ones(N)])[:9], "<f8").tofile(folder / "imu.bin")
    _expect(folder, "imu.bin", None, "not a multiple of 56", "8 columns")


def test_binary_imu_nan_names_the_sample_and_column(tmp_path):
    imu = _imu()
    imu[42, 2] = np.nan
    _expect(_bin_folder(tmp_path, imu), "imu.bin", None, "sample 43", f"byte {42 * 56}", "column 3", "dthy", "nan")


@pytest.mark.parametrize("jump,words", [(-0.01, "duplicate"), (-0.5, "backwards")])
def test_binary_imu_non_increasing_time_names_the_sample(tmp_path, jump, words):
    imu = _imu()
    imu[100:, 0] += jump
    _expect(_bin_folder(tmp_path, imu), "imu.bin", None, "sample 101", f"byte {100 * 56}", words)


def test_binary_imu_implausible_increment_names_the_sample(tmp_path):
    imu = _imu()
    imu[7, 6] = 10.0
    _expect(_bin_folder(tmp_path, imu), "imu.bin", None, "sample 8", "100 g")


def test_big_endian_binary_imu_says_so(tmp_path):
    folder = _bin_folder(tmp_path)
    np.ascontiguousarray(_imu(), dtype=">f8").tofile(folder / "imu.bin")
    _expect(folder, "imu.bin", None, "big-endian", "little-endian")


def test_both_imu_txt_and_imu_bin_is_refused(tmp_path):
    folder = _bin_folder(tmp_path)
    write_drive(tmp_path / "twin", imu=_imu(), gnss=_gnss())
    (folder / "imu.txt").write_bytes((tmp_path / "twin" / "imu.txt").read_bytes())
    with pytest.raises(NavjaxError, match="both imu.txt and imu.bin"):
        read_drive(folder)


def test_empty_binary_imu(tmp_path):
    folder = _bin_folder(tmp_path)
    (folder / "imu.bin").write_bytes(b"")
    _expect(folder, "imu.bin", None, "empty")


def test_text_imu_with_one_stray_byte_keeps_the_text_error(tmp_path):
    folder = _write(tmp_path / "drive")
    raw = (folder / "imu.txt").read_bytes().split(b"\n")
    raw[5] = b"1000.04 0 0 0 0 0 \x00"
    (folder / "imu.txt").write_bytes(b"\n".join(raw))
    _expect(folder, "imu.txt", 6, "binary", "NUL")


# ------------------------------------------------------------------------------------ fast reader


@pytest.mark.parametrize("block", [1, 2, 3, 5, 8, 13, 1 << 24])
def test_fast_reader_across_scan_blocks(tmp_path, monkeypatch, block):
    """The streaming scan finds every row's line wherever its blocks end (a BOM, comments, blank
    lines, CRLF), and the table is the exact reader's, bit for bit."""
    from navjax.io import textfiles

    text = "\ufeff# t, v\r\n1.5 2\r\n\r\n# note\r\n-3e-7\t4 # tail\r\n5 6"
    path = tmp_path / "t.txt"
    path.write_bytes(text.encode("utf-8"))
    exact = textfiles.read_exact(path, (2,), "t.txt")
    monkeypatch.setattr(textfiles, "_BLOCK", block)
    data, lines = textfiles.read_table_lines(path, 2)
    assert lines.tolist() == [2, 5, 6] == exact[1].tolist()
    assert data.tobytes() == exact[0].tobytes()


def test_fast_reader_is_used_and_names_a_bad_line(tmp_path, monkeypatch):
    """A plain table is read by numpy.loadtxt, not by the exact reader; a non-finite value is
    named at its line by the fast path itself."""
    from navjax.io import textfiles

    path = tmp_path / "t.txt"
    path.write_text("# t v\n" + "".join(f"{k} {k / 3!r}\n" for k in range(1000)) + "1000 inf\n")

    def refuse(*args):
        raise AssertionError("the exact reader ran")

    monkeypatch.setattr(textfiles, "read_exact", refuse)
    with pytest.raises(NavjaxError, match=r"t\.txt:1002: non-finite value inf in column 2"):
        textfiles.read_table_lines(path, 2)
    path.write_text("# t v\n" + "".join(f"{k} {k / 3!r}\n" for k in range(1000)))
    data, lines = textfiles.read_table_lines(path, 2)
    assert data.shape == (1000, 2) and lines[0] == 2 and lines[-1] == 1001 and data[3, 1] == 1.0
