"""The i2Nav OB_GINS IMU file (with the odometer as an 8th column, or binary) into a drive folder.

OB_GINS (Tang et al., i2Nav group, Wuhan University) reads IMU text files of 7 columns, the
KF-GINS ``imu.txt`` format, or 8 columns::

    t [GPS s]  dθx dθy dθz [rad]  dvx dvy dvz [m/s]  v_odo [m/s]

increments over the sample ending at ``t`` in the FRD body frame, and the 8th column the wheel
(odometer) *speed* in m/s: OB_GINS's ``ImuFileLoader`` multiplies it by the sample interval to get
the distance increment.  A binary IMU file (``.bin``, seven little-endian float64 per sample, as
i2Nav's awesome-gins-datasets ship them; :mod:`navjax.io.binary`) is read too.  This adapter splits such a file into ``imu.txt`` (the first 7 columns,
unchanged) and ``odo.txt`` (``t v``, optionally the mean over blocks of ``odo_average`` samples,
time-tagged at the block's last sample).  The GNSS file (``t lat lon h σN σE σD``, 7 columns, or
13 with velocity in KF-GINS's order ``t lat lon h vN vE vD σN σE σD σvN σvE σvD``, as in the i2Nav
datasets) and an optional reference ``.nav`` (11 columns) are the
drive-folder formats already and are copied after validation.

:func:`read_imu_file` is also used by the NMEA adapter for its ``--imu`` file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io import binary
from navjax.io.adapters import check_increasing, drop_outside, imu_span, quiet_numpy, write_converted
from navjax.io.textfiles import read_table_lines


def read_imu_file(path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """An ``imu.txt``-format (7 columns) or OB_GINS (8 columns) IMU file, or an i2Nav binary IMU
    file (7 little-endian float64 per sample, :mod:`navjax.io.binary`).

    Returns:
        ``(imu (n, 7), odo_speed (n,) or None, lines (n,))``, times checked strictly increasing
        (``lines``: the sample numbers of a binary file).
    """
    path = Path(path)
    if path.suffix == ".bin" or binary.looks_binary(path):
        data = binary.read_imu_binary(path)
        if len(data) < 2:
            raise NavjaxError("need at least 2 IMU samples", path=path)
        check_increasing(data[:, 0], path, field="t")
        return data, None, np.arange(1, len(data) + 1)
    data, lines = read_table_lines(path, (7, 8), name=path.name)
    if len(data) < 2:
        raise NavjaxError("need at least 2 IMU rows", path=path, line=int(lines[0]))
    check_increasing(data[:, 0], path, lines=lines, field="t")
    odo = data[:, 7].copy() if data.shape[1] == 8 else None
    return data[:, :7].copy(), odo, lines


def odo_table(t: np.ndarray, speed: np.ndarray, average: int = 1) -> np.ndarray:
    """``odo.txt`` rows from the per-IMU-sample speed: every sample, or block means of ``average``."""
    if isinstance(average, bool) or not isinstance(average, int) or average < 1:
        raise NavjaxError(f"must be a positive integer, got {average!r}", field="--odo-average")
    n = (len(t) // average) * average
    if average == 1:
        return np.column_stack([t, speed])
    if n == 0:
        raise NavjaxError(f"fewer IMU samples ({len(t)}) than --odo-average {average}", field="--odo-average")
    with np.errstate(all="ignore"):
        mean = speed[:n].reshape(-1, average).mean(axis=1)
    return np.column_stack([t[average - 1:n:average], mean])


def _read_table(path, ncols, what: str) -> np.ndarray:
    path = Path(path)
    data, lines = read_table_lines(path, ncols, name=path.name)
    check_increasing(data[:, 1 if what == "truth" else 0], path, lines=lines, field="sow" if what == "truth" else "t")
    return data


@quiet_numpy
def convert_obgins(imu_path, out, *, gnss_path, truth_path=None, odo_average: int = 1,
                   lever_arm=(0.0, 0.0, 0.0), odometer: bool = True) -> dict:
    """Convert an OB_GINS IMU file (+ its GNSS file, optional reference) into a drive folder.

    Args:
        imu_path: the IMU file, 7 or 8 columns (the 8th the odometer speed [m/s]).
        out: the drive folder to write (atomically).
        gnss_path: the GNSS file (7 or 13 columns, drive-folder ``gnss.txt`` format).
        truth_path: optional reference (11 columns, ``truth.nav`` format).
        odo_average: write the mean speed of every ``odo_average`` IMU samples (1: every sample).
        lever_arm: GNSS antenna in body FRD [m] (OB_GINS's ``antlever``).
        odometer: write ``odo.txt`` from the 8th column (False: ignore it).

    Returns:
        a summary dict with the counts and the drive reader's counts.
    """
    imu_path = Path(imu_path)
    imu, speed, _ = read_imu_file(imu_path)
    gnss = _read_table(gnss_path, (7, 13), "gnss")
    truth = _read_table(truth_path, 11, "truth") if truth_path is not None else None
    span = imu_span(imu[:, 0])
    gnss, gnss_out = drop_outside(gnss, span)
    if not len(gnss):
        raise NavjaxError(f"no GNSS row inside the IMU time span ({span[0]!r}, {span[1]!r}] s", path=gnss_path)
    odo = odo_table(imu[:, 0], speed, odo_average) if (speed is not None and odometer) else None
    counts = {"imu_rows": len(imu), "gnss_rows": len(gnss) + gnss_out, "gnss_dropped_outside_imu": gnss_out,
              "odo_rows": 0 if odo is None else len(odo), "truth_rows": 0 if truth is None else len(truth)}
    dt = float(np.median(np.diff(imu[:, 0])))
    source = {
        "format": "obgins",
        "imu_file": str(imu_path),
        "gnss_file": str(gnss_path),
        "truth_file": None if truth_path is None else str(truth_path),
        "imu": ("i2Nav binary IMU file (7 little-endian float64 per sample), FRD increments, copied unchanged"
                if imu_path.suffix == ".bin" or binary.looks_binary(imu_path) else
                "OB_GINS IMU text file, FRD increments, copied unchanged (first 7 columns)"),
        "odometer": ("none (7-column IMU file)" if speed is None else
                     "8th IMU column, wheel speed [m/s] (OB_GINS multiplies it by dt)"
                     + (f", mean of every {odo_average} samples" if odo_average > 1 else ", every sample")
                     if odometer else "8th column ignored"),
        "lever_arm": "given" if any(lever_arm) else "unknown: [0, 0, 0]",
        "counts": counts,
    }
    config = {"imu": {"rate_hz": float(f"{1.0 / dt:.9g}")}, "gnss": {"lever_arm_m": list(lever_arm)}, "source": source}
    drive_counts = write_converted(out, imu_path, imu=imu, gnss=gnss, odo=odo, truth=truth, config=config)
    return {"format": "obgins", "out": str(out), "counts": counts, "drive_counts": drive_counts}
