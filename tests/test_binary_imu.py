"""An i2Nav binary IMU file (imu.bin) runs exactly like its text twin (issue 15, item 2)."""

import navjax  # noqa: F401  (x64)

import json

import numpy as np

from navjax.cli import main


def test_simulated_drive_in_imu_bin_runs_like_its_text_twin(tmp_path):
    for fmt in ("txt", "bin"):
        assert main(["simulate", "--duration", "120", "--seed", "3", "--imu-format", fmt,
                     "--out", str(tmp_path / fmt)]) == 0
    assert (tmp_path / "bin" / "imu.bin").stat().st_size == 56 * 6000
    assert not (tmp_path / "bin" / "imu.txt").exists()
    runs = {}
    for fmt in ("txt", "bin"):
        assert main(["run", str(tmp_path / fmt), "--outage", "+80:100", "--out", str(tmp_path / f"run_{fmt}"),
                     "--report", str(tmp_path / f"{fmt}.json")]) == 0
        runs[fmt] = np.load(tmp_path / f"run_{fmt}" / "trajectory.npz")
    assert set(runs["txt"].files) == set(runs["bin"].files)
    for key in runs["txt"].files:
        a, b = runs["txt"][key], runs["bin"][key]
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, err_msg=key)
        else:
            np.testing.assert_array_equal(b, a, err_msg=key)
    reports = {fmt: json.loads((tmp_path / f"{fmt}.json").read_text()) for fmt in ("txt", "bin")}
    assert abs(reports["bin"]["log_likelihood"] - reports["txt"]["log_likelihood"]) <= 1e-12 * abs(
        reports["txt"]["log_likelihood"])
    # the report says how the start was found (the simulator writes [alignment] static_s)
    assert reports["bin"]["start"]["standstill_from"] == "drive.toml [alignment] static_s"
    assert reports["bin"]["start"]["standstill"]["static_s"] == 60.0
