"""navjax.io.crop: a drive cut to a time span, and the --span option of run and fit."""

import navjax  # noqa: F401  (x64)

import dataclasses

import numpy as np
import pytest

from navjax.cli import build_parser, main
from navjax.errors import NavjaxError
from navjax.io import read_drive, write_drive
from navjax.io.crop import apply_span, crop, parse_span

T0 = 1000.0
N = 3001  # 300 s at 10 Hz


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("crop") / "drive"
    t = T0 + 0.1 * np.arange(N)
    imu = np.column_stack([t, np.zeros((N, 3)), np.zeros((N, 2)), np.full(N, -0.980665)])
    tg = T0 + np.arange(0.0, 300.0, 1.0) + 0.05  # 300 fixes, between IMU samples
    gnss = np.column_stack([tg, np.full(len(tg), 44.2), np.full(len(tg), -76.5), np.full(len(tg), 80.0),
                            np.ones((len(tg), 3))])
    odo = np.column_stack([tg[::2], np.zeros(len(tg[::2]))])
    truth = np.column_stack([np.full(301, 1485), T0 + np.arange(301.0), np.full(301, 44.2), np.full(301, -76.5),
                             np.full(301, 80.0), np.zeros((301, 6))])
    write_drive(path, imu=imu, gnss=gnss, odo=odo, truth=truth,
                config={"imu": {"rate_hz": 10.0}, "alignment": {"static_s": 20.0}})
    return read_drive(path)


def test_parse_span():
    assert parse_span("100:200") == (100.0, 200.0)
    assert parse_span(":1500") == (None, 1500.0)
    assert parse_span("1500:") == (1500.0, None)
    assert parse_span(":") == (None, None)


@pytest.mark.parametrize("text", ["100", "a:b", "1:2:3", "200:100", "5:5", "-5:10", "nan:", ":inf"])
def test_parse_span_errors_are_one_line(text):
    with pytest.raises(NavjaxError) as e:
        parse_span(text)
    assert "\n" not in str(e.value) and "--span" in str(e.value)


def test_crop_keeps_rows_in_span(folder):
    c = crop(folder, 100.0, 200.0)
    d = c.drive
    assert d.t[0] == pytest.approx(T0 + 100.0) and d.t[-1] == pytest.approx(T0 + 200.0)
    assert len(d.t) == 1001 and all(len(getattr(d, f)) == 1001 for f in d._fields)
    # the fixes aligned to the kept samples, with their dt unchanged
    assert c.counts["gnss"] == int(d.gnss_mask.sum()) == 100
    assert np.allclose(d.gnss_dt[d.gnss_mask], 0.05)
    assert c.counts["odo"] == int(d.odo_mask.sum()) == 50
    assert c.counts["imu"] == 1001 and c.counts["imu_dropped_span"] == N - 1001
    assert c.counts["gnss_dropped_span"] == 200
    assert c.truth.t[0] == T0 + 100.0 and c.truth.t[-1] == T0 + 200.0 and len(c.truth.lla) == 101
    assert c.counts["truth"] == 101
    assert c.config["alignment"]["static_s"] is None  # span starts mid-drive
    assert c.config["imu"] == folder.config["imu"]
    assert folder.config["alignment"]["static_s"] == 20.0  # the original is untouched
    assert len(folder.drive.t) == N


def test_crop_open_ends(folder):
    head = crop(folder, None, 150.0)
    assert head.drive.t[0] == folder.drive.t[0] and head.drive.t[-1] == pytest.approx(T0 + 150.0)
    assert head.config["alignment"]["static_s"] == 20.0  # still starts at the drive start
    tail = apply_span(folder, "150:")
    assert tail.drive.t[-1] == folder.drive.t[-1] and tail.drive.t[0] == pytest.approx(T0 + 150.0)
    assert apply_span(folder, None) is folder


def test_crop_keeps_the_whole_drives_gnss_sigma_reference(folder):
    """The DOP factor's unit is the median reported sigma of the drive as recorded, so a span
    with worse fixes gets factors > 1 (and fitted sigmas mean the same on every span)."""
    from navjax.epochs import make_epochs
    from navjax.io.drive import gnss_sigma_reference

    d = folder.drive
    worse = d.gnss_pos_sigma.copy()
    worse[d.t >= T0 + 150.0] *= 3.0  # the second half reports 3x the sigma
    f = dataclasses.replace(folder, drive=d._replace(gnss_pos_sigma=worse))
    ref = gnss_sigma_reference(f.drive)
    tail = crop(f, 200.0, None)
    np.testing.assert_array_equal(tail.gnss_sigma_ref[0], ref[0])
    assert crop(tail, 10.0, None).gnss_sigma_ref is tail.gnss_sigma_ref  # a crop of a crop too
    ep = make_epochs(tail.drive, 0, 10, None, tail.gnss_sigma_ref)
    has = ep.gnss_idx >= 0
    np.testing.assert_allclose(ref[0], 2.0)  # half the fixes report 1 m, half 3 m
    np.testing.assert_allclose(ep.gnss_scale[has], 1.5)
    # without the reference, the span would be normalized by its own median (factor 1)
    np.testing.assert_allclose(make_epochs(tail.drive, 0, 10).gnss_scale[has], 1.0)


def test_crop_too_short_or_no_gnss(folder, tmp_path):
    with pytest.raises(NavjaxError, match="at least 60 s") as e:
        crop(folder, 250.0, 290.0)
    assert "\n" not in str(e.value)
    with pytest.raises(NavjaxError, match="at least 60 s"):
        crop(folder, 400.0, None)
    d = folder.drive
    t = d.t
    imu = np.column_stack([t, d.dtheta, d.dvel])
    gnss = np.column_stack([T0 + np.array([10.05, 20.05]), np.full(2, 44.2), np.full(2, -76.5), np.full(2, 80.0),
                            np.ones((2, 3))])
    write_drive(tmp_path / "sparse", imu=imu, gnss=gnss)
    with pytest.raises(NavjaxError, match="no GNSS fix"):
        crop(read_drive(tmp_path / "sparse"), 100.0, None)


@pytest.mark.parametrize("command", ["run", "fit"])
def test_cli_accepts_span(command, folder, tmp_path, capsys):
    extra = ["--out", str(tmp_path / "p.toml")] if command == "fit" else []
    args = build_parser().parse_args([command, str(folder.path), "--span", ":1500", *extra])
    assert args.span == ":1500"
    # the span is applied right after reading: a bad one fails before any filtering, in one line
    rc = main([command, str(folder.path), "--span", "250:290", "--config", "gnss_ins", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and "at least 60 s" in err and err.count("\n") == 1
    rc = main([command, str(folder.path), "--span", "x:", "--config", "gnss_ins", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and "--span" in err and err.count("\n") == 1
