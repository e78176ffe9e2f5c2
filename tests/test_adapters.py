"""Adapters into drive folders: Kingston .mat (real data), NMEA, CSV, OB_GINS; atomic writes; the CLI."""

import navjax  # noqa: F401  (x64)

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

import navjax.io.drive as drive_module
from navjax.errors import NavjaxError
from navjax.io import read_drive
from navjax.io import csvmap, kingston, nmea, obgins

KINGSTON = Path("/work/shared/data/kingston2008/2008-06-23_Downtown_Kingston")
if not KINGSTON.exists():  # the shared folder beside the repository
    KINGSTON = Path(__file__).resolve().parents[2] / "shared/data/kingston2008/2008-06-23_Downtown_Kingston"
needs_kingston = pytest.mark.skipif(not KINGSTON.exists(), reason="Kingston data not present")


def cli(argv) -> int:
    """``navjax.cli.main``: the exit code."""
    from navjax import cli as navcli

    return navcli.main(argv)


# ------------------------------------------------------------------------------------------ Kingston


@pytest.fixture(scope="module")
def kingston_drive(tmp_path_factory):
    out = tmp_path_factory.mktemp("kingston") / "drive"
    summary = kingston.convert_kingston(KINGSTON, out, baro={"noise_m": 0.5, "drift_m_per_h": 1.0,
                                                             "rw_m_per_sqrt_h": 0.2, "seed": 3})
    return summary, read_drive(out), out


@needs_kingston
def test_kingston_imu_is_10hz_frd(kingston_drive):
    summary, folder, _ = kingston_drive
    d = folder.drive
    dt = np.diff(d.t)
    assert np.allclose(dt, 0.1, atol=1e-6)
    assert folder.config["imu"]["rate_hz"] == pytest.approx(10.0)
    static = d.t < d.t[0] + summary["static_s"]
    f = d.dvel[static].mean(axis=0) / 0.1
    assert f[2] == pytest.approx(-9.80, abs=0.02)  # FRD: z down, so gravity's reaction is -g
    assert np.hypot(f[0], f[1]) < 0.1  # small mounting tilt only
    # leveling the standstill gives the reference's roll and pitch (signs and axes agree)
    pitch, roll = math.degrees(math.asin(f[0] / np.linalg.norm(f))), math.degrees(math.atan2(-f[1], -f[2]))
    ref = folder.truth.rpy[folder.truth.t < d.t[0] + summary["static_s"]].mean(axis=0)
    assert roll == pytest.approx(math.degrees(ref[0]), abs=0.1)
    assert pitch == pytest.approx(math.degrees(ref[1]), abs=0.1)
    # yaw rate: FRD z gyro against the reference heading change
    yaw = np.unwrap(folder.truth.rpy[:, 2])
    rate_ref = np.gradient(yaw, folder.truth.t)
    rate_imu = np.interp(folder.truth.t, d.t, d.dtheta[:, 2] / 0.1)
    assert np.corrcoef(rate_ref, rate_imu)[0, 1] > 0.98


@needs_kingston
def test_kingston_gnss_heights_ellipsoidal_and_outages_dropped(kingston_drive):
    summary, folder, out = kingston_drive
    d, truth = folder.drive, folder.truth
    t_fix = d.t[d.gnss_mask] - d.gnss_dt[d.gnss_mask]
    h_fix = d.gnss_lla[d.gnss_mask, 2]
    h_ref = np.interp(t_fix, truth.t, truth.lla[:, 2])
    assert abs(np.median(h_fix - h_ref)) < 1.0  # ellipsoidal: an MSL height would be 34 m off
    assert 33.0 < summary["msl_to_ellipsoid_offset_m"] < 36.0
    counts = summary["counts"]
    assert counts["gnss_dropped_few_satellites"] == 36
    assert counts["gnss_written"] == folder.counts["gnss"] == 3495
    assert folder.counts["gnss_vel"] == 3495
    config = tomllib.loads((out / "drive.toml").read_text())
    src = config["source"]
    assert src["commit"] == kingston.COMMIT and src["repository"] == kingston.REPOSITORY
    assert src["counts"]["gnss_dropped_few_satellites"] == 36
    assert src["msl_to_ellipsoid_offset_m"] == pytest.approx(summary["msl_to_ellipsoid_offset_m"])
    assert "SYNTHESIZED" in src["baro"]
    assert config["gnss"]["lever_arm_m"] == [0.0, 0.0, 0.0]
    # none of the dropped seconds is in gnss.txt
    sats = kingston._load(KINGSTON, "sats")
    low = sats["GPS_sec"][sats["no_of_GPS"] < 4]
    assert not np.isin(np.round(t_fix), low).any()
    # velocity NED: vertical velocity is small and has the sign of the reference's vD
    v_ref = np.interp(t_fix, truth.t, truth.v_n[:, 0])
    assert np.median(np.abs(d.gnss_vel[d.gnss_mask, 0] - v_ref)) < 0.1


@needs_kingston
def test_kingston_truth_odo_baro_and_standstill(kingston_drive):
    summary, folder, _ = kingston_drive
    d, truth = folder.drive, folder.truth
    assert truth is not None and len(truth.t) == 3530
    assert np.all(truth.week == kingston.GPS_WEEK)
    assert 500.0 < summary["static_s"] < 530.0  # the car stands ~528 s at the start
    assert folder.config["alignment"]["static_s"] == summary["static_s"]
    speed_ref = np.hypot(truth.v_n[:, 0], truth.v_n[:, 1])
    t_odo = d.t[d.odo_mask] - d.odo_dt[d.odo_mask]
    v_odo = d.odo_speed[d.odo_mask]
    v_ref = np.interp(t_odo, truth.t, speed_ref)
    moving = v_ref > 1.0
    scale = np.sum(v_odo[moving] * v_ref[moving]) / np.sum(v_ref[moving] ** 2)
    assert scale == pytest.approx(0.99, abs=0.01)
    assert np.median(np.abs(v_odo[moving] - v_ref[moving])) < 0.3
    # synthetic barometer: eq. 8 relative height follows the reference height within noise + drift
    from navjax.barometer import relative_height

    p, temp = d.baro_pressure[d.baro_mask], d.baro_temperature[d.baro_mask]
    t_b = d.t[d.baro_mask] - d.baro_dt[d.baro_mask]
    dh = relative_height(p, p[0], temp[0])
    h_ref = np.interp(t_b, truth.t, truth.lla[:, 2])
    err = dh - (h_ref - h_ref[0])
    assert np.all(temp == 293.15)
    assert np.std(err) < 2.0 and abs(np.median(err)) < 3.0


@needs_kingston
def test_kingston_cli_report_and_trapezoid(tmp_path, check_timings):
    out, report = tmp_path / "k", tmp_path / "r.json"
    assert cli(["convert", "kingston", str(KINGSTON), "--out", str(out), "--report", str(report),
                "--integration", "trapezoid", "--msl-offset", "34.0"]) == 0
    r = json.loads(report.read_text())
    assert r["format"] == "kingston2008" and r["msl_to_ellipsoid_offset_m"] == 34.0
    check_timings(r, ("convert", "write"))
    assert r["drive_counts"]["baro"] == 0 and not (out / "baro.txt").exists()
    src = tomllib.loads((out / "drive.toml").read_text())["source"]
    assert src["imu_increments"].startswith("(x[i-1] + x[i]) / 2") and src["msl_offset_method"] == "given"


def _kingston_copy(tmp_path) -> Path:
    """A tmp folder with links to the six Kingston files the adapter reads."""
    root = tmp_path / "kingston"
    for rel in kingston.FILES.values():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).symlink_to(KINGSTON / rel)
    return root


@needs_kingston
@pytest.mark.parametrize("key", sorted(kingston.FILES))
def test_kingston_missing_or_garbage_file_names_it(tmp_path, key):
    root = _kingston_copy(tmp_path)
    target = root / kingston.FILES[key]
    target.unlink()
    with pytest.raises(NavjaxError, match="missing Kingston file") as exc:
        kingston.convert_kingston(root, tmp_path / "out")
    assert kingston.FILES[key] in str(exc.value)
    target.write_bytes(b"MATLAB 5.0 MAT-file, garbage" + bytes(range(256)) * 4)
    with pytest.raises(NavjaxError) as exc:
        kingston.convert_kingston(root, tmp_path / "out")
    assert str(target) in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------------ IMU files


def _imu_rows(t0=100.0, n=400, rate=100.0, odo=None):
    """A level, still IMU in FRD increments (gravity reaction on -z)."""
    t = t0 + np.arange(1, n + 1) / rate
    dth = np.full((n, 3), 1e-6)
    dv = np.tile([0.0, 0.0, -9.8 / rate], (n, 1))
    cols = [t, dth, dv] + ([np.full(n, odo)] if odo is not None else [])
    return np.column_stack(cols)


def _write_rows(path, rows, header="# test\n"):
    path.write_text(header + "\n".join(" ".join(map(repr, r)) for r in rows.tolist()) + "\n")
    return path


def _gnss_rows(times):
    n = len(times)
    return np.column_stack([times, np.full(n, 30.5), np.full(n, 114.3), np.full(n, 20.0), np.full((n, 3), 1.5)])


# ------------------------------------------------------------------------------------------ NMEA


def _nmea(body: str) -> str:
    """A sentence with its checksum."""
    cs = 0
    for ch in body:
        cs ^= ord(ch)
    return f"${body}*{cs:02X}"


def _nmea_log(seconds, day="150324", bad_at=None, tail=""):
    lines = []
    for k, s in enumerate(seconds):
        hh, mm, ss = 12, 0 + s // 60, s % 60
        tod = f"{hh:02d}{mm:02d}{ss:02d}.00"
        lines.append(_nmea(f"GPRMC,{tod},A,3030.0000,N,11418.0000,E,10.0,90.0,{day},,,A"))
        lines.append(_nmea(f"GPGGA,{tod},3030.{k:04d},N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,"))
        lines.append(_nmea("GPGSA,A,3,01,02,03,04,05,06,07,08,,,,,1.8,1.0,1.5"))
        lines.append(_nmea(f"GPVTG,90.0,T,,M,10.0,N,18.5,K,A"))
    if bad_at is not None:
        good = lines[bad_at]
        lines[bad_at] = good[:-2] + ("00" if good[-2:] != "00" else "11")
    return "\n".join(lines) + "\n" + tail


def _gps_sow(date, tod):
    s = nmea.gps_seconds(date, tod)
    return s - math.floor(s / nmea.WEEK) * nmea.WEEK


def test_gps_time_and_leap_seconds():
    import datetime as dt

    assert nmea.leap_seconds(dt.date(2017, 1, 1)) == 18 and nmea.leap_seconds(dt.date(2016, 12, 31)) == 17
    assert nmea.leap_seconds(dt.date(2008, 6, 23)) == 14
    # 2008-06-23 is a Monday of GPS week 1485: 16:00:00 UTC = sow 86400 + 57600 + 14
    s = nmea.gps_seconds(dt.date(2008, 6, 23), 16 * 3600.0)
    assert math.floor(s / nmea.WEEK) == 1485 and s - 1485 * nmea.WEEK == 86400 + 57600 + 14


def test_nmea_valid_log_with_one_bad_checksum(tmp_path):
    import datetime as dt

    log = tmp_path / "log.nmea"
    log.write_text(_nmea_log(range(10), bad_at=5, tail="$GPGSV,garbage no checksum\n\x7fjunk\n"))
    sow0 = _gps_sow(dt.date(2024, 3, 15), 12 * 3600.0)
    imu = _write_rows(tmp_path / "imu.txt", _imu_rows(t0=sow0 - 1.0, n=1300))
    out = tmp_path / "drive"
    summary = nmea.convert_nmea(log, out, imu_path=imu)
    c = summary["counts"]
    assert c["checksum_failed"] == 2  # the damaged GGA and the GSV without a checksum
    assert c["not_nmea"] == 1
    assert c["first_bad_lines"][0] == 6
    assert c["sentences"]["GGA"] == 9 and c["sentences"]["RMC"] == 10
    assert c["dropped_no_gga"] == 1 and c["written"] == 9
    folder = read_drive(out)
    g = folder.drive
    assert folder.counts["gnss"] == 9 and folder.counts["gnss_vel"] == 9
    lla = g.gnss_lla[g.gnss_mask]
    assert np.degrees(lla[0, 0]) == pytest.approx(30.5, abs=1e-9)
    assert np.degrees(lla[:, 1]) == pytest.approx(114.3, abs=1e-9)
    assert lla[:, 2] == pytest.approx(10.0)  # 20 m MSL + (-10 m) geoid separation
    assert g.gnss_pos_sigma[g.gnss_mask][0] == pytest.approx([2.5, 2.5, 3.75])  # HDOP 1.0, VDOP 1.5 from GSA
    v = g.gnss_vel[g.gnss_mask][0]
    assert v == pytest.approx([0.0, 10.0 * 1852 / 3600, 0.0], abs=1e-9)  # 10 kn due east
    t_fix = g.t[g.gnss_mask] - g.gnss_dt[g.gnss_mask]
    assert t_fix[0] == pytest.approx(sow0)
    src = tomllib.loads((out / "drive.toml").read_text())["source"]
    assert src["counts"]["checksum_failed"] == 2 and src["uere_h_m"] == 2.5


def test_nmea_needs_imu_and_overlap(tmp_path):
    log = tmp_path / "log.nmea"
    log.write_text(_nmea_log(range(3)))
    with pytest.raises(NavjaxError, match="--imu"):
        nmea.convert_nmea(log, tmp_path / "d", imu_path=None)
    imu = _write_rows(tmp_path / "imu.txt", _imu_rows(t0=5.0))
    with pytest.raises(NavjaxError, match="IMU time span"):
        nmea.convert_nmea(log, tmp_path / "d", imu_path=imu)
    assert cli(["convert", "nmea", str(log), "--out", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "d").exists()


def test_nmea_without_date_needs_date_option(tmp_path):
    import datetime as dt

    lines = [_nmea(f"GPGGA,0000{s:02d}.00,3030.0000,N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,") for s in range(5)]
    log = tmp_path / "gga.nmea"
    log.write_text("\n".join(lines))
    with pytest.raises(NavjaxError, match="--date"):
        nmea.read_nmea(log)
    table, counts = nmea.read_nmea(log, date=dt.date(2024, 3, 15))
    assert table.shape == (5, 7) and counts["vdop_from_hdop"] == 5
    assert table[0, 6] == pytest.approx(1.5 * 0.9 * 2.5)


def test_nmea_midnight_rollover(tmp_path):
    import datetime as dt

    lines = [_nmea("GPRMC,235959.00,A,3030.0000,N,11418.0000,E,0.0,,150324,,,A"),
             _nmea("GPGGA,235959.00,3030.0000,N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,"),
             _nmea("GPGGA,000000.00,3030.0000,N,11418.0000,E,1,08,0.9,20.0,M,-10.0,M,,")]
    log = tmp_path / "m.nmea"
    log.write_text("\n".join(lines))
    table, _ = nmea.read_nmea(log, velocity="none")
    assert np.diff(table[:, 0]) == pytest.approx([1.0])
    assert table[0, 0] == pytest.approx(_gps_sow(dt.date(2024, 3, 15), 86399.0))


# ------------------------------------------------------------------------------------------ CSV


def test_csv_round_trip_rates_to_increments(tmp_path):
    rate, n = 50.0, 200
    t = 1000.0 + np.arange(n) / rate
    w = np.column_stack([np.full(n, 1.0), np.full(n, 2.0), np.full(n, 3.0)])  # deg/s
    f = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, 9.8)])  # right-forward-up -> FRD z = -9.8
    imu_csv = tmp_path / "imu.csv"
    rows = [",".join(repr(float(v)) for v in [t[i], *w[i], *f[i], 7.0]) for i in range(n)]
    lines = ["time,wx,wy,wz,fx,fy,fz,extra"] + rows
    imu_csv.write_text("\n".join(lines) + "\n")
    gnss_csv = tmp_path / "gnss.csv"
    tg = 1000.0 + np.arange(1, 4)
    gnss_csv.write_text("t;lat;lon;alt\n" + "\n".join(f"{float(x)!r};30.5;114.3;20.0" for x in tg) + "\n")
    odo_csv = tmp_path / "odo.csv"
    odo_csv.write_text("# comment\nms speed\n" + "\n".join(f"{x * 1000:.0f} 5.0" for x in tg) + "\n")
    out = tmp_path / "drive"
    assert cli(["convert", "csv", str(imu_csv), str(gnss_csv), "--out", str(out),
                "--sensor", "imu", "--map", "t=time,gx=wx,gy=wy,gz=wz,ax=fx,ay=fy,az=fz",
                "--sensor", "gnss", "--map", "t=t,lat=lat,lon=lon,h=alt",
                "--angle-units", "deg", "--imu-axes", "y,x,-z", "--gnss-sigma", "1,1,2"]) == 0
    folder = read_drive(out)
    d = folder.drive
    assert d.dtheta[5] == pytest.approx(np.radians([2.0, 1.0, -3.0]) / rate)
    assert d.dvel[5] == pytest.approx([0.0, 0.0, -9.8 / rate])
    assert folder.counts["gnss"] == 3 and d.gnss_pos_sigma[d.gnss_mask][0] == pytest.approx([1, 1, 2])
    # a TOML map file with the odometer in ms
    mapfile = tmp_path / "map.toml"
    mapfile.write_text(
        '[csv]\nangle_units = "deg"\n'
        '[csv.imu]\nfile = "imu.csv"\nmap = "t=time,gx=wx,gy=wy,gz=wz,ax=fx,ay=fy,az=fz"\naxes = "y,x,-z"\n'
        '[csv.gnss]\nfile = "gnss.csv"\nmap = {t = "t", lat = "lat", lon = "lon", h = "alt"}\n'
        'sigma_m = [1.0, 1.0, 2.0]\n'
        '[csv.odo]\nfile = "odo.csv"\nmap = "t=ms,v=speed"\ntime_scale = 0.001\n')
    out2 = tmp_path / "drive2"
    summary = csvmap.convert_csv(csvmap.load_map_file(mapfile), out2)
    f2 = read_drive(out2)
    assert np.array_equal(f2.drive.dtheta, d.dtheta) and f2.counts["odo"] == 3
    assert summary["drive_counts"]["odo"] == 3


def test_csv_gnss_velocity_lands_in_kfgins_columns(tmp_path):
    """A CSV with velocity and both sigmas, in its own column order, becomes a 13-column gnss.txt in
    KF-GINS's order (t lat lon h vN vE vD sN sE sD sVN sVE sVD)."""
    rows = _imu_rows(t0=10.0, n=100)
    imu_csv = _write_rows(tmp_path / "imu.txt", rows, header="")
    gnss_csv = tmp_path / "g.csv"
    gnss_csv.write_text("time,svn,sve,svd,vn,ve,vd,lat,lon,alt,sn,se,sd\n"
                        "10.5,0.05,0.06,0.07,2.5,-1.5,0.25,30.5,114.3,20.0,1.1,1.2,1.3\n"
                        "10.8,0.05,0.06,0.07,2.6,-1.4,0.2,30.5,114.3,20.0,1.1,1.2,1.3\n")
    entries = [(imu_csv, "imu", csvmap.parse_map("t=1,gx=2,gy=3,gz=4,ax=5,ay=6,az=7", "imu"),
                {"header": False, "kind": "increment"}),
               (gnss_csv, "gnss", csvmap.parse_map("t=time,lat=lat,lon=lon,h=alt,sn=sn,se=se,sd=sd,vn=vn,ve=ve,vd=vd,"
                                                   "svn=svn,sve=sve,svd=svd", "gnss"), {})]
    csvmap.convert_csv(entries, tmp_path / "d")
    written = np.loadtxt(tmp_path / "d" / "gnss.txt")
    np.testing.assert_array_equal(written[0, 4:], [2.5, -1.5, 0.25, 1.1, 1.2, 1.3, 0.05, 0.06, 0.07])
    d = read_drive(tmp_path / "d").drive
    np.testing.assert_array_equal(d.gnss_vel[d.gnss_mask], [[2.5, -1.5, 0.25], [2.6, -1.4, 0.2]])
    np.testing.assert_array_equal(d.gnss_pos_sigma[d.gnss_mask], [[1.1, 1.2, 1.3]] * 2)


def test_csv_increments_baro_and_headerless(tmp_path):
    rows = _imu_rows(t0=10.0, n=100)
    imu_csv = _write_rows(tmp_path / "imu.txt", rows, header="")
    gnss_csv = _write_rows(tmp_path / "g.txt", _gnss_rows([10.5, 10.8]), header="")
    baro_csv = tmp_path / "b.csv"
    baro_csv.write_text("t,p_hpa,tc\n10.2,1013.25,20.0\n10.6,1013.2,20.0\n")
    entries = [(imu_csv, "imu", csvmap.parse_map("t=1,gx=2,gy=3,gz=4,ax=5,ay=6,az=7", "imu"),
                {"header": False, "kind": "increment"}),
               (gnss_csv, "gnss", csvmap.parse_map("t=1,lat=2,lon=3,h=4,sn=5,se=6,sd=7", "gnss"), {"header": False}),
               (baro_csv, "baro", csvmap.parse_map("t=t,p=p_hpa,T=tc", "baro"),
                {"pressure_units": "hPa", "temperature_units": "C"})]
    out = tmp_path / "d"
    csvmap.convert_csv(entries, out)
    folder = read_drive(out)
    assert np.array_equal(folder.drive.dvel, rows[:, 4:7])
    b = folder.drive
    assert b.baro_pressure[b.baro_mask] == pytest.approx([101325.0, 101320.0])
    assert b.baro_temperature[b.baro_mask] == pytest.approx([293.15, 293.15])


def test_csv_map_errors():
    with pytest.raises(NavjaxError, match="lacks"):
        csvmap.parse_map("t=time,gx=a", "imu")
    with pytest.raises(NavjaxError, match="unknown imu field"):
        csvmap.parse_map("t=1,gx=2,gy=3,gz=4,ax=5,ay=6,az=7,q=8", "imu")
    with pytest.raises(NavjaxError, match="FIELD=COLUMN"):
        csvmap.parse_map("t", "odo")
    with pytest.raises(NavjaxError, match="all of sn se sd"):
        csvmap.parse_map("t=1,lat=2,lon=3,h=4,sn=5", "gnss")


@pytest.mark.parametrize("text, words", [
    ("[csv\n", "invalid TOML"),
    ("x = 1\n", "needs a \\[csv\\] table"),
    ("[csv.wheel]\nfile = 'a.csv'\nmap = 't=1,v=2'\n", "unknown sensor"),
    ("[csv.odo]\nmap = 't=1,v=2'\n", "needs file"),
    ("[csv.odo]\nfile = 'a.csv'\n", "needs map"),
    ("[csv.odo]\nfile = 'a.csv'\nmap = 't=1'\n", "lacks v"),
])
def test_csv_map_file_errors(tmp_path, text, words):
    path = tmp_path / "map.toml"
    path.write_text(text)
    with pytest.raises(NavjaxError, match=words):
        csvmap.load_map_file(path)


def test_csv_bad_option_names_field(tmp_path):
    (tmp_path / "a.csv").write_text("t,v\n1,2\n")
    entries = [(tmp_path / "a.csv", "odo", csvmap.parse_map("t=t,v=v", "odo"), {"kind": "banana"})]
    with pytest.raises(NavjaxError, match="csv.odo.kind"):
        csvmap.convert_csv(entries, tmp_path / "d")


# ------------------------------------------------------------------------------------------ OB_GINS


def test_obgins_round_trip_splits_odometer(tmp_path):
    rows = _imu_rows(t0=456000.0, n=600, rate=200.0, odo=3.25)
    rows[:, 7] += np.arange(600) * 1e-3
    imu = _write_rows(tmp_path / "Leador-A15.txt", rows)
    gnss = _write_rows(tmp_path / "GNSS_RTK.pos", _gnss_rows(456000.0 + np.arange(1, 4)))
    truth = tmp_path / "truth.nav"
    truth.write_text("\n".join(f"0 {456000.0 + k} 30.5 114.3 20.0 0 0 0 0.1 0.2 45.0" for k in range(4)))
    out = tmp_path / "drive"
    assert cli(["convert", "obgins", str(imu), "--gnss", str(gnss), "--truth", str(truth), "--out", str(out)]) == 0
    folder = read_drive(out)
    d = folder.drive
    assert np.array_equal(np.column_stack([d.t, d.dtheta, d.dvel]), rows[:, :7])  # lossless
    assert folder.counts["odo"] == 600 and np.array_equal(d.odo_speed, rows[:, 7])
    assert folder.counts["gnss"] == 3 and folder.truth is not None
    assert folder.config["imu"]["rate_hz"] == pytest.approx(200.0)
    out2 = tmp_path / "drive2"
    obgins.convert_obgins(imu, out2, gnss_path=gnss, odo_average=10)
    f2 = read_drive(out2)
    assert f2.counts["odo"] == 60
    assert f2.drive.odo_speed[f2.drive.odo_mask][0] == pytest.approx(rows[:10, 7].mean())


def test_nmea_with_obgins_imu_writes_odometer(tmp_path):
    import datetime as dt

    log = tmp_path / "log.nmea"
    log.write_text(_nmea_log(range(4)))
    sow0 = _gps_sow(dt.date(2024, 3, 15), 12 * 3600.0)
    imu = _write_rows(tmp_path / "imu8.txt", _imu_rows(t0=sow0 - 1.0, n=600, odo=5.0))
    out = tmp_path / "d"
    nmea.convert_nmea(log, out, imu_path=imu, odo_average=100)
    folder = read_drive(out)
    assert folder.counts["odo"] == 6 and folder.counts["gnss"] == 4


# ------------------------------------------------------------------------------------------ atomicity


def _small_obgins(tmp_path):
    imu = _write_rows(tmp_path / "imu.txt", _imu_rows(t0=0.0, n=300, odo=1.0))
    gnss = _write_rows(tmp_path / "gnss.txt", _gnss_rows([1.0, 2.0]))
    return imu, gnss


def _interrupt_second_file(monkeypatch):
    calls = []
    real = drive_module._write_file

    def boom(path, text):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(path, text)

    monkeypatch.setattr(drive_module, "_write_file", boom)


def test_interrupted_conversion_leaves_no_folder(tmp_path, monkeypatch):
    imu, gnss = _small_obgins(tmp_path)
    out = tmp_path / "out" / "drive"
    _interrupt_second_file(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        obgins.convert_obgins(imu, out, gnss_path=gnss)
    assert not out.exists()
    assert list(out.parent.iterdir()) == []  # no staging folder left behind


def test_interrupted_conversion_keeps_previous_folder(tmp_path, monkeypatch):
    imu, gnss = _small_obgins(tmp_path)
    out = tmp_path / "drive"
    obgins.convert_obgins(imu, out, gnss_path=gnss)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _interrupt_second_file(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        obgins.convert_obgins(imu, out, gnss_path=gnss, odometer=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive", "gnss.txt", "imu.txt"]


def test_refuses_to_replace_a_non_drive_folder(tmp_path):
    imu, gnss = _small_obgins(tmp_path)
    out = tmp_path / "results"
    out.mkdir()
    (out / "notes.md").write_text("mine")
    with pytest.raises(NavjaxError, match="refusing"):
        obgins.convert_obgins(imu, out, gnss_path=gnss)
    assert (out / "notes.md").read_text() == "mine"


def test_conversion_that_does_not_validate_writes_nothing(tmp_path):
    imu_rows = _imu_rows(t0=0.0, n=300)
    imu_rows[100, 0] += 5.0  # a gap, then time goes backwards: caught before writing
    imu = _write_rows(tmp_path / "imu.txt", imu_rows)
    gnss = _write_rows(tmp_path / "gnss.txt", _gnss_rows([1.0, 2.0]))
    with pytest.raises(NavjaxError, match=r"imu.txt:\d+"):
        obgins.convert_obgins(imu, tmp_path / "d", gnss_path=gnss)
    imu_rows = _imu_rows(t0=0.0, n=300)
    imu_rows[100:, 0] += 5.0  # a 5 s gap: only the drive reader objects
    _write_rows(imu, imu_rows)
    with pytest.raises(NavjaxError, match="does not validate.*gap"):
        obgins.convert_obgins(imu, tmp_path / "d", gnss_path=gnss)
    assert not (tmp_path / "d").exists()


def test_obgins_binary_imu_file_converts_losslessly(tmp_path):
    """An i2Nav .bin IMU (seven little-endian float64 per sample) converts like its text twin."""
    rows = _imu_rows(t0=456000.0, n=600, rate=200.0)[:, :7]
    np.ascontiguousarray(rows, "<f8").tofile(tmp_path / "ADIS16465.bin")
    gnss = _write_rows(tmp_path / "GNSS_RTK.pos", _gnss_rows(456000.0 + np.arange(1, 4)))
    out = tmp_path / "drive"
    assert cli(["convert", "obgins", str(tmp_path / "ADIS16465.bin"), "--gnss", str(gnss), "--out", str(out)]) == 0
    d = read_drive(out).drive
    assert np.array_equal(np.column_stack([d.t, d.dtheta, d.dvel]), rows)
    assert "binary" in (out / "drive.toml").read_text()
    with open(tmp_path / "ADIS16465.bin", "ab") as f:
        f.write(b"\x01" * 8)
    with pytest.raises(NavjaxError, match="not a multiple of 56"):
        obgins.convert_obgins(tmp_path / "ADIS16465.bin", tmp_path / "d2", gnss_path=gnss)
