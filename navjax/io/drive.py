"""The drive folder (docs/formats.md): read it onto the IMU time grid, and write it.

Files (whitespace- or comma-separated text, ``#`` comments; see :mod:`navjax.io.textfiles`)::

    imu.txt    t dθx dθy dθz [rad] dvx dvy dvz [m/s]          required, FRD increments ending at t
    imu.bin    the same 7 columns as little-endian float64, 56 bytes a sample (i2Nav's binary
               IMU files, :mod:`navjax.io.binary`); instead of imu.txt, or as an imu.txt that is binary
    gnss.txt   t lat lon [deg] h [m] σN σE σD [m]             required, 7 columns, or 13 in KF-GINS's
               t lat lon h vN vE vD [m/s] σN σE σD σvN σvE σvD  order (velocity before the sigmas)
    odo.txt    t v [m/s]  (or t pulses, with [odometer] kind = "pulses")
    baro.txt   t pressure [Pa] temperature [K]
    truth.nav  week sow lat lon [deg] h [m] vN vE vD [m/s] roll pitch yaw [deg]
    drive.toml see :mod:`navjax.io.driveconfig`

Alignment: a measurement at time ``tm`` goes to the IMU sample ``i`` with ``t[i-1] < tm <= t[i]``
(for ``i = 0``: ``t[0] - (t[1] - t[0]) < tm <= t[0]``), with ``dt = t[i] - tm >= 0``.  When several
fall in one interval the last is kept; those dropped, and those outside the IMU span, are counted.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navjax.errors import NavjaxError
from navjax.io import binary
from navjax.io.atomic import atomic_dir
from navjax.io.driveconfig import CONFIG_FILE, config_toml, read_config
from navjax.io.tablecache import read_table_cached
from navjax.io.textfiles import table_blocks

G0 = 9.80665
MAX_SPECIFIC_FORCE = 100.0 * G0  # m/s^2
MAX_RATE = math.radians(10000.0)  # rad/s
MAX_ABS_TIME = 1e10  # s
MAX_ABS_HEIGHT = 1e5  # m
MAX_ODO_SPEED = 100.0  # m/s
PRESSURE_RANGE = (1e4, 2e5)  # Pa
TEMPERATURE_RANGE = (150.0, 400.0)  # K
DT_RANGE = (0.5, 2.0)  # times the median IMU dt

IMU_BINARY = "imu.bin"
FILES = {  # file name: (allowed column counts, header line)
    "imu.txt": ((7,), "t dthx dthy dthz [rad] dvx dvy dvz [m/s]  (FRD increments ending at t, GPS s)"),
    "gnss.txt": ((7, 13), "t lat lon [deg] h [m] sN sE sD [m]"),  # the 13-column header: GNSS_HEADER_13
    "odo.txt": ((2,), "t v [m/s] (or pulse count since the previous row)"),
    "baro.txt": ((3,), "t pressure [Pa] temperature [K]"),
    "truth.nav": ((11,), "week sow lat lon [deg] h [m] vN vE vD [m/s] roll pitch yaw [deg]"),
}


# gnss.txt columns in KF-GINS's order (docs/formats.md; KF-GINS src/fileio/gnssfileloader.h): 7 columns
# t lat lon h σN σE σD, 13 columns t lat lon h vN vE vD σN σE σD σvN σvE σvD, so the position sigma is
# columns 5-7 of a 7-column row and 8-10 of a 13-column one.  0-based slices:
GNSS_POS_SIGMA = {7: slice(4, 7), 13: slice(7, 10)}
GNSS_VEL = slice(4, 7)
GNSS_VEL_SIGMA = slice(10, 13)
GNSS_HEADER_13 = "t lat lon [deg] h [m] vN vE vD [m/s] sN sE sD [m] sVN sVE sVD [m/s]  (KF-GINS order)"
# the header navjax wrote before it took KF-GINS's order (velocity after the position sigma)
OLD_GNSS_HEADER_13 = "t lat lon [deg] h [m] sN sE sD [m] (vN vE vD sVN sVE sVD [m/s])"
_OLD_ORDER_FIX = "awk '/^#/{next}{print $1,$2,$3,$4,$8,$9,$10,$5,$6,$7,$11,$12,$13}'"


def gnss_table(t, lat_deg, lon_deg, h, pos_sigma, vel=None, vel_sigma=None) -> np.ndarray:
    """Rows of ``gnss.txt`` in KF-GINS's column order: ``(M, 7)``, or ``(M, 13)`` with velocity.

    Every writer (the simulator, the converters) builds its table here, so the order is in one place.

    Args:
        t: ``(M,)`` GPS s; lat_deg, lon_deg: ``(M,)`` deg; h: ``(M,)`` ellipsoidal height [m].
        pos_sigma: ``(M, 3)`` σN σE σD [m].
        vel, vel_sigma: ``(M, 3)`` vN vE vD and their σ [m/s], both or neither.
    """
    parts = [np.asarray(t, np.float64), np.asarray(lat_deg, np.float64), np.asarray(lon_deg, np.float64),
             np.asarray(h, np.float64)]
    sigma = np.asarray(pos_sigma, np.float64)
    if (vel is None) != (vel_sigma is None):
        raise NavjaxError("GNSS velocity and its sigma go together", field="gnss")
    if vel is None:
        return np.column_stack(parts + [sigma])
    return np.column_stack(parts + [np.asarray(vel, np.float64), sigma, np.asarray(vel_sigma, np.float64)])


class Drive(NamedTuple):
    """A drive on the IMU time grid, ``N`` samples; every array float64 or bool."""

    t: np.ndarray  # (N,) GPS s, end time of each IMU increment
    dtheta: np.ndarray  # (N, 3) rad
    dvel: np.ndarray  # (N, 3) m/s
    gnss_mask: np.ndarray  # (N,) bool, a position fix in (t[i-1], t[i]]
    gnss_dt: np.ndarray  # (N,) s, t[i] - t_fix >= 0 (0 where no fix)
    gnss_lla: np.ndarray  # (N, 3) rad, rad, m (0 where no fix)
    gnss_pos_sigma: np.ndarray  # (N, 3) σN σE σD [m]
    gnss_vel_mask: np.ndarray  # (N,) bool, the fix also has NED velocity
    gnss_vel: np.ndarray  # (N, 3) m/s
    gnss_vel_sigma: np.ndarray  # (N, 3) m/s
    odo_mask: np.ndarray  # (N,) bool
    odo_dt: np.ndarray  # (N,) s
    odo_speed: np.ndarray  # (N,) m/s forward
    baro_mask: np.ndarray  # (N,) bool
    baro_dt: np.ndarray  # (N,) s
    baro_pressure: np.ndarray  # (N,) Pa
    baro_temperature: np.ndarray  # (N,) K


class Truth(NamedTuple):
    """Reference trajectory from ``truth.nav``, ``M`` rows."""

    t: np.ndarray  # (M,) GPS s (the file's seconds of week)
    lla: np.ndarray  # (M, 3) rad, rad, m
    v_n: np.ndarray  # (M, 3) NED m/s
    rpy: np.ndarray  # (M, 3) rad, roll pitch yaw
    week: np.ndarray | None = None  # (M,) GPS week as in the file


@dataclass(frozen=True)
class DriveFolder:
    """Everything read from a drive folder."""

    path: Path
    drive: Drive
    truth: Truth | None
    config: dict  # drive.toml with defaults filled (see navjax.io.driveconfig)
    counts: dict  # rows used, rows in file, rows dropped per sensor
    # the unit of the GNSS DOP factor: median reported (position, velocity) sigma, (3,) each, of
    # the drive as recorded (a cropped span keeps it); None: taken from ``drive``
    gnss_sigma_ref: tuple | None = None
    # a drive made in memory (from_arrays): the tables and drive.toml dict it was made from, the
    # keyword arguments of write_drive (navjax.write_drive writes them); None when read or cropped
    tables: dict | None = None


# what a run reads of the drive once it is prepared (the epochs hold the rest): the report's GNSS
# fixes and the drive's time span (navjax.summary, navjax.protocols, navjax.plots)
AFTER_PREPARE = ("t", "gnss_mask", "gnss_dt", "gnss_lla")


def fixes_only(folder: DriveFolder) -> DriveFolder:
    """The folder with only the per-sample arrays of AFTER_PREPARE (the others None), for a
    command that has prepared the drive (navjax.runner.prepare) and now runs it: a 10-h drive at
    50 Hz frees 0.3 GB of per-sample sensor arrays before the filter's compile, whose working
    set comes on top (docs/formats.md).  Not for another prepare."""
    d = folder.drive
    slim = Drive(**{f: (getattr(d, f) if f in AFTER_PREPARE else None) for f in Drive._fields})
    return dataclasses.replace(folder, drive=slim, tables=None)


def gnss_sigma_reference(drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """Median reported GNSS position and velocity sigma (N, E, D) over the drive's fixes (ones
    where it has none): the filter's DOP factor is the reported sigma over this."""
    sig = drive.gnss_pos_sigma[drive.gnss_mask]
    vsig = drive.gnss_vel_sigma[drive.gnss_mask & drive.gnss_vel_mask]
    pos = np.median(sig, axis=0) if sig.size else np.ones(3)
    vel = np.median(vsig, axis=0) if vsig.size else np.ones(3)
    return pos, vel


class _Table(NamedTuple):
    """A validated table with the 1-based line number of each row, for messages; a binary file
    (``binary``) is named by sample and byte offset instead."""

    data: np.ndarray
    lines: np.ndarray
    path: Path
    binary: bool = False


# ----------------------------------------------------------------------------------------- reading


def read_drive(path) -> DriveFolder:
    """Read and validate a drive folder and align every sensor onto the IMU time grid.

    Args:
        path: the folder; ``imu.txt`` and ``gnss.txt`` are required.

    Returns:
        :class:`DriveFolder` with the aligned :class:`Drive`, the optional :class:`Truth`, the
        config with defaults filled, and the counts of rows used and dropped.

    Raises:
        NavjaxError: naming the file, line or drive.toml field at fault.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise NavjaxError("drive folder not found (or not a folder)", path=folder)
    return _assemble(_Files(folder), read_config(folder))


def from_arrays(*, imu, gnss, odo=None, baro=None, truth=None, config=None, name: str = "memory") -> DriveFolder:
    """A :class:`DriveFolder` from the per-sensor tables of a drive folder, in memory: the same
    tables (file units) and drive.toml dict as :func:`write_drive` takes, validated and aligned
    exactly as :func:`read_drive` reads them back from the folder written.  ``path`` is
    ``<name>``, for messages (a row's "line" is its 1-based index)."""
    from navjax.io.driveconfig import normalize_config

    folder = Path(f"<{name}>")
    tables = {"imu.txt": imu, "gnss.txt": gnss, "odo.txt": odo, "baro.txt": baro, "truth.nav": truth}
    raw = _without_none(config or {})
    made = _assemble(_Arrays(folder, tables), normalize_config(raw, folder / CONFIG_FILE))
    kept = {"imu": imu, "gnss": gnss, "odo": odo, "baro": baro, "truth": truth, "config": config}
    return dataclasses.replace(made, tables={k: v for k, v in kept.items() if v is not None})


def _without_none(x):
    if isinstance(x, dict):
        return {k: _without_none(v) for k, v in x.items() if v is not None}
    return x


def _assemble(src, config: dict) -> DriveFolder:
    """Read each sensor's table from ``src`` (:class:`_Files` or :class:`_Arrays`), check it and
    align it onto the IMU grid."""
    folder = src.folder
    with np.errstate(all="ignore"):
        imu, median_dt = _read_imu(src)
        config = _with_rate(config, median_dt, folder / CONFIG_FILE)
        t = imu.data[:, 0]
        gnss, counts_g = _align_gnss(t, _read_gnss(src))
        odo, counts_o = _align_scalar(t, _read_odo(src, config), "odo", ("odo_speed",))
        baro, counts_b = _align_scalar(t, _read_baro(src), "baro", ("baro_pressure", "baro_temperature"))
        truth = _read_truth(src)
    drive = Drive(t=t.copy(), dtheta=imu.data[:, 1:4].copy(), dvel=imu.data[:, 4:7].copy(), **gnss, **odo, **baro)
    counts = {"imu": len(t), "imu_file": imu.path.name, "imu_format": "binary" if imu.binary else "text",
              **counts_g, **counts_o, **counts_b, "truth": 0 if truth is None else len(truth.t),
              "cached_files": src.cached}
    return DriveFolder(path=folder, drive=drive, truth=truth, config=config, counts=counts)


class _Files:
    """The tables of a drive folder on disk."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.cached = []  # the files whose tables came from the cache (navjax.io.tablecache)

    def load(self, name: str, *, required: bool) -> _Table | None:
        """Read one sensor file (None if optional and absent)."""
        path = self.folder / name
        if not path.exists() and not required:
            return None
        if not path.exists():
            raise NavjaxError(f"missing required file {name}", path=path)
        data, lines, cached = read_table_cached(path, FILES[name][0], name=name)
        if cached:
            self.cached.append(name)
        return _Table(data, lines, path)

    def load_imu(self) -> _Table:
        """imu.txt (text, or binary as i2Nav ships it) or imu.bin, read but not yet checked."""
        text, raw = self.folder / "imu.txt", self.folder / IMU_BINARY
        if text.exists() and raw.exists():
            raise NavjaxError(f"both imu.txt and {IMU_BINARY}: a drive has one IMU file, remove the other",
                              path=self.folder)
        path = raw if raw.exists() else text
        if raw.exists() or binary.looks_binary(text):
            data = binary.read_imu_binary(path)
            return _Table(data, np.arange(1, len(data) + 1), path, binary=True)
        if not text.exists():
            raise NavjaxError(f"missing required file imu.txt (or {IMU_BINARY})", path=text)
        return self.load("imu.txt", required=True)

    @staticmethod
    def header(table: _Table) -> str:
        """The file's first line (a header comment, or the first row)."""
        with open(table.path, "rb") as f:
            return f.readline(4096).decode("utf-8", "replace").lstrip("\ufeff").strip()


class _Arrays:
    """The tables of a drive held in memory (:func:`from_arrays`): a row's "line" is its index + 1."""

    def __init__(self, folder: Path, tables: dict):
        self.folder, self.tables, self.cached = folder, tables, []

    def load(self, name: str, *, required: bool) -> _Table | None:
        data = _as_table(self.tables.get(name), name, required=required)
        if data is None:
            return None
        return _Table(data, np.arange(1, len(data) + 1), self.folder / name)

    def load_imu(self) -> _Table:
        return self.load("imu.txt", required=True)

    @staticmethod
    def header(table: _Table) -> str:
        return ""


def _require(table: _Table, ok: np.ndarray, message) -> None:
    """Raise at the first row where ``ok`` is False; ``message(k)`` describes row ``k``."""
    bad = np.flatnonzero(~np.asarray(ok))
    if bad.size:
        k = int(bad[0])
        if table.binary:
            raise NavjaxError(f"{binary.where(k)}: {message(k)}{binary.endian_hint(table.data)}", path=table.path)
        raise NavjaxError(message(k), path=table.path, line=int(table.lines[k]))


def _check_time(table: _Table, col: int = 0) -> np.ndarray:
    """Times in column ``col``: finite magnitude below 1e10 s and strictly increasing."""
    t = table.data[:, col]
    _require(table, np.abs(t) <= MAX_ABS_TIME,
             lambda k: f"time {float(t[k])!r} s is implausible (|t| > 1e10 s)")
    ok = np.concatenate([[True], np.diff(t) > 0])
    row = "sample" if table.binary else "row"
    _require(table, ok, lambda k: f"time {float(t[k])!r} is not after the previous {row}'s {float(t[k - 1])!r} "
             + ("(duplicate time)" if t[k] == t[k - 1] else "(time goes backwards)"))
    return t


def _check_range(table: _Table, col: int, lo: float, hi: float, what: str) -> None:
    """Column ``col`` within ``[lo, hi]``."""
    x = table.data[:, col]
    _require(table, (x >= lo) & (x <= hi),
             lambda k: f"{what} {float(x[k])!r} outside [{lo:g}, {hi:g}] (column {col + 1})")


def _check_positive(table: _Table, cols, what: str) -> None:
    """Columns ``cols`` strictly positive (standard deviations)."""
    x = table.data[:, cols]
    ok = (x > 0).all(axis=1)
    _require(table, ok,
             lambda k: f"{what} must be > 0, got {x[k].tolist()} (columns {cols[0] + 1}-{cols[-1] + 1})")


def _check_geodetic(table: _Table, col: int) -> None:
    """lat, lon [deg], h [m] starting at column ``col``."""
    _check_range(table, col, -90.0, 90.0, "latitude [deg]")
    _check_range(table, col + 1, -360.0, 360.0, "longitude [deg]")
    _check_range(table, col + 2, -MAX_ABS_HEIGHT, MAX_ABS_HEIGHT, "height [m]")


def _read_imu(src) -> tuple[_Table, float]:
    """imu.txt or imu.bin and its median dt: times, sample spacing, increments below 100 g and
    10000 deg/s."""
    table = src.load_imu()
    if len(table.data) < 2:
        raise NavjaxError("need at least 2 IMU samples", path=table.path,
                          line=None if table.binary else int(table.lines[0]))
    t = _check_time(table)
    dt = np.diff(t)
    med = float(np.median(dt))
    lo, hi = DT_RANGE[0] * med, DT_RANGE[1] * med
    ok = np.concatenate([[True], (dt >= lo) & (dt <= hi)])
    _require(table, ok, lambda k: f"IMU dt {float(dt[k - 1])!r} s outside [0.5, 2] x median dt {med!r} s "
             + ("(gap before this sample)" if dt[k - 1] > hi else "(samples too close)"))
    dt_row = np.concatenate([dt[:1], dt])
    rate = np.linalg.norm(table.data[:, 1:4], axis=1)
    _require(table, rate <= MAX_RATE * dt_row,
             lambda k: f"|dtheta| {float(rate[k])!r} rad in {float(dt_row[k])!r} s implies > 10000 deg/s "
             "(are the units rad?)")
    force = np.linalg.norm(table.data[:, 4:7], axis=1)
    _require(table, force <= MAX_SPECIFIC_FORCE * dt_row,
             lambda k: f"|dvel| {float(force[k])!r} m/s in {float(dt_row[k])!r} s implies > 100 g "
             "(are the units m/s?)")
    return table, med


def _with_rate(config: dict, median_dt: float, path: Path) -> dict:
    """The config with ``imu.rate_hz`` from the timestamps if absent; a given one must agree."""
    rate = config["imu"].get("rate_hz")
    if rate is not None and not DT_RANGE[0] <= rate * median_dt <= DT_RANGE[1]:
        raise NavjaxError(f"{rate!r} Hz disagrees with the IMU timestamps ({1.0 / median_dt:.6g} Hz)",
                          path=path, field="imu.rate_hz")
    return {**config, "imu": {**config["imu"], "rate_hz": rate if rate is not None else 1.0 / median_dt}}


def _read_gnss(src) -> _Table:
    """gnss.txt (KF-GINS's column order): times, geodetic ranges, positive standard deviations, and
    a 13-column file in navjax's old order (velocity after the position sigma) refused by name."""
    table = src.load("gnss.txt", required=True)
    width = table.data.shape[1]
    if width == 13:
        _refuse_old_order(table, src.header(table))
    _check_time(table)
    _check_geodetic(table, 1)
    sig = GNSS_POS_SIGMA[width]
    _check_positive(table, list(range(sig.start, sig.stop)), "position sigma [m]")
    if width == 13:
        _check_positive(table, list(range(GNSS_VEL_SIGMA.start, GNSS_VEL_SIGMA.stop)), "velocity sigma [m/s]")
        _check_velocity_columns(table)
    return table


def _refuse_old_order(table: _Table, first: str) -> None:
    """A 13-column gnss.txt whose header (``first``, its first line) says it is in navjax's old
    order (velocity after sigma)."""
    if first.lstrip("#").strip() == OLD_GNSS_HEADER_13:
        raise NavjaxError(
            "13 columns in navjax's old order (t lat lon h sN sE sD vN vE vD ...; its header says so); gnss.txt "
            "now takes KF-GINS's order t lat lon h vN vE vD sN sE sD sVN sVE sVD: reorder it with "
            f"{_OLD_ORDER_FIX} (docs/formats.md)", path=table.path, line=1)


def _check_velocity_columns(table: _Table) -> None:
    """Refuse a 13-column file whose velocity and position sigma are swapped (navjax's old order, or
    a file written the other way): columns 5-7 are all > 0, as sigmas are and the velocity of a car
    that turns and climbs never is, and they disagree with the positions' own speed while columns
    8-9 agree with it.  The speed from the differences of successive fixes (about 1 s, at most 2 s
    apart) is compared with the mean velocity of the two: a right file differs by the fix noise
    over dt, a swapped one by the speed itself (docs/formats.md)."""
    d = table.data
    if len(d) < 3 or not (d[:, GNSS_VEL] > 0).all():
        return
    step = float(np.median(np.diff(d[:, 0])))
    if step > 0:  # fixes about 1 s apart: at 10 Hz the noise over 0.1 s would hide the speed
        d = d[:: max(1, int(round(1.0 / step)))]
    dt = np.diff(d[:, 0])
    lat = np.radians(d[:, 1])
    dn = np.diff(lat) * 6.371e6
    de = np.diff(np.radians(d[:, 2])) * 6.371e6 * np.cos(lat[1:])
    ok = (dt > 0) & (dt <= 2.0)
    if np.count_nonzero(ok) < 2:
        return
    ds = np.column_stack([dn, de])[ok] / dt[ok, None]
    mid = lambda c: 0.5 * (d[1:, c] + d[:-1, c])[ok]  # noqa: E731
    resid = lambda cols: float(np.median(np.hypot(mid(cols[0]) - ds[:, 0], mid(cols[1]) - ds[:, 1])))  # noqa: E731
    as_read, swapped = resid((4, 5)), resid((7, 8))
    if as_read > 1.0 and swapped < 0.3 * as_read:
        raise NavjaxError(
            f"columns 5-6 (vN vE in KF-GINS's order) disagree with the positions' own speed by {as_read:.3g} m/s "
            f"(median), columns 8-9 agree to {swapped:.3g} m/s: the velocity and the position sigma look swapped "
            f"(navjax's old order t lat lon h sN sE sD vN vE vD ...?); reorder with {_OLD_ORDER_FIX} "
            "(docs/formats.md)", path=table.path)


def _read_odo(src, config: dict) -> tuple[np.ndarray, np.ndarray, int] | None:
    """odo.txt as (t, speed, rows in file); pulses become N * pulse_factor / dt (first row dropped)."""
    table = src.load("odo.txt", required=False)
    if table is None:
        return None
    t = _check_time(table)
    rows = len(t)
    if config["odometer"]["kind"] == "pulses":
        speed = np.concatenate([[0.0], table.data[1:, 1] * config["odometer"]["pulse_factor"] / np.diff(t)])
        what = "odometer speed (from pulses) [m/s]"
    else:
        speed = table.data[:, 1]
        what = "odometer speed [m/s]"
    _require(table, np.abs(speed) <= MAX_ODO_SPEED,
             lambda k: f"|{what}| {float(speed[k])!r} > {MAX_ODO_SPEED:g}")
    first = 1 if config["odometer"]["kind"] == "pulses" else 0
    return t[first:], speed[first:, None], rows


def _read_baro(src) -> tuple[np.ndarray, np.ndarray, int] | None:
    """baro.txt as (t, [pressure, temperature], rows in file)."""
    table = src.load("baro.txt", required=False)
    if table is None:
        return None
    t = _check_time(table)
    _check_range(table, 1, *PRESSURE_RANGE, "pressure [Pa]")
    _check_range(table, 2, *TEMPERATURE_RANGE, "temperature [K]")
    return t, table.data[:, 1:3], len(t)


def _read_truth(src) -> Truth | None:
    """truth.nav: times (seconds of week), geodetic and attitude ranges; angles to radians."""
    table = src.load("truth.nav", required=False)
    if table is None:
        return None
    t = _check_time(table, 1)
    _check_geodetic(table, 2)
    _check_range(table, 8, -180.0, 180.0, "roll [deg]")
    _check_range(table, 9, -90.0, 90.0, "pitch [deg]")
    _check_range(table, 10, -360.0, 360.0, "yaw [deg]")
    d = table.data
    lla = np.column_stack([np.radians(d[:, 2]), np.radians(d[:, 3]), d[:, 4]])
    return Truth(t=t.copy(), lla=lla, v_n=d[:, 5:8].copy(), rpy=np.radians(d[:, 8:11]), week=d[:, 0].copy())


# --------------------------------------------------------------------------------------- alignment


def align(t: np.ndarray, tm: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Map increasing measurement times ``tm`` onto the IMU grid ``t``.

    Returns:
        ``(keep, idx, n_outside, n_same)``: indices into ``tm`` of the measurements kept, the IMU
        sample of each (``t[idx-1] < tm <= t[idx]``), how many fell outside the IMU span, and how
        many were dropped because a later one fell in the same interval.
    """
    dt0 = t[1] - t[0]
    inside = np.flatnonzero((tm > t[0] - dt0) & (tm <= t[-1]))
    idx = np.searchsorted(t, tm[inside], side="left")
    last = np.append(idx[1:] != idx[:-1], True) if idx.size else np.zeros(0, bool)
    return inside[last], idx[last], len(tm) - inside.size, int(inside.size - np.count_nonzero(last))


def _scatter(n: int, idx: np.ndarray, values: np.ndarray) -> np.ndarray:
    """An ``(n, ...)`` zero array with ``values`` at rows ``idx``."""
    out = np.zeros((n,) + values.shape[1:], dtype=np.float64)
    out[idx] = values
    return out


def _mask(n: int, idx: np.ndarray) -> np.ndarray:
    out = np.zeros(n, dtype=bool)
    out[idx] = True
    return out


def _align_gnss(t: np.ndarray, table: _Table) -> tuple[dict, dict]:
    """GNSS fixes on the IMU grid: Drive fields and counts."""
    d = table.data
    keep, idx, outside, same = align(t, d[:, 0])
    n, k = len(t), d[keep]
    lla = np.column_stack([np.radians(k[:, 1]), np.radians(k[:, 2]), k[:, 3]])
    has_vel = d.shape[1] == 13
    fields = {
        "gnss_mask": _mask(n, idx),
        "gnss_dt": _scatter(n, idx, t[idx] - k[:, 0]),
        "gnss_lla": _scatter(n, idx, lla),
        "gnss_pos_sigma": _scatter(n, idx, k[:, GNSS_POS_SIGMA[d.shape[1]]]),
        "gnss_vel_mask": _mask(n, idx if has_vel else idx[:0]),
        "gnss_vel": _scatter(n, idx, k[:, GNSS_VEL]) if has_vel else np.zeros((n, 3)),
        "gnss_vel_sigma": _scatter(n, idx, k[:, GNSS_VEL_SIGMA]) if has_vel else np.zeros((n, 3)),
    }
    before = int(np.count_nonzero(d[:, 0] <= t[0] - (t[1] - t[0])))
    counts = {"gnss": len(idx), "gnss_rows": len(d), "gnss_vel": len(idx) if has_vel else 0,
              "gnss_dropped_same_sample": same, "gnss_dropped_outside": outside,
              "gnss_dropped_before_imu": before, "gnss_dropped_after_imu": outside - before}
    if len(d):
        counts["gnss_t_range"] = [float(d[0, 0]), float(d[-1, 0])]
    return fields, counts


def _align_scalar(t: np.ndarray, read, prefix: str, names: tuple[str, ...]) -> tuple[dict, dict]:
    """A scalar-valued sensor ``(tm, values (m, len(names)), rows)`` or None on the IMU grid."""
    n = len(t)
    if read is None:
        fields = {f"{prefix}_mask": np.zeros(n, bool), f"{prefix}_dt": np.zeros(n)}
        fields.update({name: np.zeros(n) for name in names})
        return fields, {prefix: 0, f"{prefix}_rows": 0, f"{prefix}_dropped_same_sample": 0,
                        f"{prefix}_dropped_outside": 0}
    tm, values, rows = read
    keep, idx, outside, same = align(t, tm)
    fields = {f"{prefix}_mask": _mask(n, idx), f"{prefix}_dt": _scatter(n, idx, t[idx] - tm[keep])}
    fields.update({name: _scatter(n, idx, values[keep, j]) for j, name in enumerate(names)})
    counts = {prefix: len(idx), f"{prefix}_rows": rows, f"{prefix}_dropped_same_sample": same,
              f"{prefix}_dropped_outside": outside}
    if prefix == "odo" and rows != len(tm):
        counts["odo_dropped_first_pulse"] = rows - len(tm)
    return fields, counts


# ----------------------------------------------------------------------------------------- writing


def write_drive(path, *, imu, gnss, odo=None, baro=None, truth=None, config=None, imu_binary: bool = False) -> None:
    """Write a drive folder atomically from raw per-sensor arrays in file units.

    Args:
        path: the folder; replaced whole on success, untouched if the write is interrupted.
        imu: ``(N, 7)``; gnss: ``(M, 7)`` or ``(M, 13)`` in KF-GINS's order (:func:`gnss_table`); odo: ``(K, 2)``; baro: ``(L, 3)``;
            truth: ``(T, 11)`` -- the file columns (degrees for lat/lon/angles).  Optional
            tables that are None or have no rows are not written.
        config: a dict written as drive.toml (None values dropped), or None for no drive.toml.
        imu_binary: write the IMU as ``imu.bin`` (seven little-endian float64 per sample,
            :mod:`navjax.io.binary`) instead of ``imu.txt``.

    Numbers are written with ``repr`` (shortest exact) or as their float64 bits, so a round trip
    is lossless.
    """
    given = {"imu.txt": imu, "gnss.txt": gnss, "odo.txt": odo, "baro.txt": baro, "truth.nav": truth}
    texts = {}
    for name, data in given.items():
        array = _as_table(data, name, required=name in ("imu.txt", "gnss.txt"))
        if array is not None:
            header = GNSS_HEADER_13 if name == "gnss.txt" and array.shape[1] == 13 else FILES[name][1]
            texts[name] = table_blocks(array, header)  # written block by block, never one string
    if config is not None:
        texts[CONFIG_FILE] = config_toml(config)
    raw = {}
    if imu_binary:
        del texts["imu.txt"]
        raw[IMU_BINARY] = _as_table(imu, "imu.txt", required=True)
    with atomic_dir(path) as tmp:
        for name, table in raw.items():
            binary.write_imu_binary(tmp / name, table)
        for name, text in texts.items():
            _write_file(tmp / name, text)


def _as_table(data, name: str, *, required: bool) -> np.ndarray | None:
    """Check a table to write: 2-D float, an allowed column count, finite; None if absent/empty."""
    field = name.split(".")[0]
    if data is None:
        if required:
            raise NavjaxError(f"{name} is required", field=field)
        return None
    try:
        array = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise NavjaxError(f"cannot convert the {name} table to numbers", field=field) from None
    if array.ndim != 2 or array.shape[1] not in FILES[name][0]:
        raise NavjaxError(f"{name} table must be (n, {' or '.join(map(str, FILES[name][0]))}), "
                          f"got shape {array.shape}", field=field)
    if not np.isfinite(array).all():
        raise NavjaxError(f"{name} table holds NaN or inf", field=field)
    if len(array) == 0:
        if required:
            raise NavjaxError(f"{name} table has no rows", field=field)
        return None
    return array


def _write_file(path: Path, text) -> None:
    """Write one file of the folder: a string, or its text in blocks (a separate function so tests
    can interrupt it)."""
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.writelines([text] if isinstance(text, str) else text)
