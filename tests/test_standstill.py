"""Standstill at the start without GNSS velocity: from the IMU and the odometer (issue 15, item 3;
navjax/standstill.py, docs/standstill.md)."""

import navjax  # noqa: F401  (x64)

import math
from pathlib import Path

import numpy as np
import pytest

from navjax import standstill, startup
from navjax.io import read_drive, write_drive
from navjax.io.drive import GNSS_POS_SIGMA

KINGSTON = Path("/work/shared/data/kingston2008/2008-06-23_Downtown_Kingston")
if not KINGSTON.exists():  # the shared folder beside the repository
    KINGSTON = Path(__file__).resolve().parents[2] / "shared/data/kingston2008/2008-06-23_Downtown_Kingston"
needs_kingston = pytest.mark.skipif(not KINGSTON.exists(), reason="Kingston data not present")
NO_STATIC = {"alignment": {}}


def _without_velocity(drive, odometer=True):
    d = drive._replace(gnss_vel_mask=np.zeros_like(drive.gnss_vel_mask))
    return d if odometer else d._replace(odo_mask=np.zeros_like(drive.odo_mask))


@pytest.fixture(scope="module")
def kingston7(tmp_path_factory):
    """The Kingston drive as `navjax convert kingston` writes it, then with 7-column GNSS and no
    [alignment] static_s (the case of issue 15)."""
    from navjax.io import kingston

    root = tmp_path_factory.mktemp("kingston")
    kingston.convert_kingston(KINGSTON.parent, root / "k13")
    src = read_drive(root / "k13")
    files = {name: np.loadtxt(root / "k13" / name) for name in ("imu.txt", "gnss.txt", "odo.txt")}
    g = files["gnss.txt"]
    config = {k: v for k, v in src.config.items() if k in ("imu", "gnss", "odometer")}
    write_drive(root / "k7", imu=files["imu.txt"], gnss=np.column_stack([g[:, :4], g[:, GNSS_POS_SIGMA[13]]]),
                odo=files["odo.txt"], config=config)
    return read_drive(root / "k7"), src


@needs_kingston
def test_kingston_with_7_column_gnss_finds_its_526_s_standstill(kingston7):
    folder, src = kingston7
    assert not folder.drive.gnss_vel_mask.any() and folder.config["alignment"]["static_s"] is None
    assert src.config["alignment"]["static_s"] == 526.0  # the converter's value, from the reference
    info = startup.initialize(folder)
    assert not info.moving_start
    assert abs(info.static_s - 526.0) <= 2.0, info.standstill
    assert info.standstill["source"] == "IMU and odometer"
    assert info.standstill["ended_by"] in ("IMU", "odometer")
    # the reference's roll and pitch at the start, within the leveling's accuracy
    ref = src.truth.rpy[np.searchsorted(src.truth.t, folder.drive.t[0] + 100.0)]
    assert np.degrees(np.abs(info.rpy0[:2] - ref[:2])).max() < 0.5


@needs_kingston
@pytest.mark.parametrize("odometer", [False, True])
def test_kingston_imu_alone_and_odometer_alone_each_see_the_start(kingston7, odometer):
    folder, _ = kingston7
    d = _without_velocity(folder.drive, odometer=odometer)
    i_end, info = startup.static_end(d, NO_STATIC)
    assert abs(info["static_s"] - 526.0) <= 2.0, info
    assert info["imu"]["t"] - d.t[0] == pytest.approx(527.0, abs=1.5)
    if odometer:
        assert info["odometer"]["t"] - d.t[0] == pytest.approx(527.5, abs=1.0)
    else:
        assert info["source"] == "IMU" and info["odometer"] == {"present": False, "t": None}


@pytest.mark.parametrize("odometer", [False, True])
def test_simulated_drive_standstill_without_gnss_velocity(simulated_folder, odometer):
    folder = simulated_folder(150, 0)
    true_static = folder.config["alignment"]["static_s"]
    d = _without_velocity(folder.drive, odometer)
    i_end, info = startup.static_end(d, NO_STATIC)
    assert i_end > 0 and abs(info["static_s"] - true_static) <= 2.0, info
    assert info["static_s"] <= true_static  # ends before the car moves, never after


def test_a_drive_that_starts_rolling_is_a_moving_start(simulated_folder):
    """Cut 100 s in, the car rolls at constant speed: the IMU cannot see it, the GNSS positions can."""
    d = simulated_folder(150, 0).drive
    k = int(np.searchsorted(d.t, d.t[0] + 100.0))
    cut = type(d)(*[x[k:] for x in _without_velocity(d, odometer=False)])
    i_end, info = startup.static_end(cut, NO_STATIC)
    assert i_end == -1 and info["static_s"] == 0.0
    assert "no standstill" in info["source"]


def _still_imu(seconds, rate=100.0, gyro_sd=0.0, accel_sd=0.0, seed=0):
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    dt = 1.0 / rate
    t = 1000.0 + dt * np.arange(1, n + 1)
    w = rng.normal(0.0, gyro_sd, (n, 3))
    f = np.tile([0.0, 0.0, -9.80665], (n, 1)) + rng.normal(0.0, accel_sd, (n, 3))
    return t, w * dt, f * dt


def test_imu_thresholds_acceleration_step_is_found_at_its_time():
    t, dth, dv = _still_imu(30.0, gyro_sd=math.radians(0.2), accel_sd=0.02)
    start = 20.0
    dv[t - t[0] >= start, 0] += 0.2 * 0.01  # a creeping launch, 0.2 m/s^2 forward
    m = standstill.imu_motion(t, dth, dv)
    assert m["test"] == "specific-force change"
    assert start - 1.0 <= m["t"] - t[0] <= start  # a window at most 1 s long sees it, never before it begins


def test_imu_disturbance_below_thresholds_is_no_motion():
    """A passenger getting in: a 0.5 deg/s, 0.1 m/s^2 wobble for 2 s, and a 0.3 deg tilt after."""
    t, dth, dv = _still_imu(30.0, gyro_sd=math.radians(0.05), accel_sd=0.005)
    s = (t - t[0] > 10.0) & (t - t[0] < 12.0)
    ph = 2 * np.pi * 2.0 * (t[s] - t[0])
    dth[s, 0] += math.radians(0.5) * math.sqrt(2) * np.sin(ph) * 0.01
    dv[s, 1] += 0.1 * math.sqrt(2) * np.sin(ph) * 0.01
    dv[t - t[0] >= 12.0, 0] += 9.80665 * math.sin(math.radians(0.3)) * 0.01
    assert standstill.imu_motion(t, dth, dv)["t"] is None


def test_noisier_imu_raises_its_own_thresholds():
    """White gyro noise of 1.5 deg/s per sample (a consumer IMU at high rate) is not motion."""
    t, dth, dv = _still_imu(30.0, rate=400.0, gyro_sd=math.radians(1.5), accel_sd=0.15)
    m = standstill.imu_motion(t, dth, dv)
    assert m["t"] is None
    assert m["gyro_std_threshold_deg_s"] > 4.0 * 1.4 and m["accel_std_threshold_m_s2"] > 4.0 * 0.14


@needs_kingston
def test_run_report_says_how_the_start_was_found(kingston7, tmp_path):
    import json

    from navjax.cli import main

    folder, _ = kingston7
    assert main(["run", str(folder.path), "--config", "gnss_ins_odo", "--report", str(tmp_path / "r.json")]) == 0
    start = json.loads((tmp_path / "r.json").read_text())["start"]
    assert start["standstill_from"] == "IMU and odometer" and not start["moving_start"]
    assert abs(start["static_s"] - 526.0) <= 2.0
    assert start["standstill"]["ended_by"] in ("IMU", "odometer") and start["standstill"]["imu"]["test"]
