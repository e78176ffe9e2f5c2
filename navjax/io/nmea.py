"""NMEA 0183 logs (GGA, RMC, VTG, GSA, ZDA) into the ``gnss.txt`` of a drive folder.

Every line is checked with ``pynmea2.parse(line, check=True)``: a sentence whose checksum is
wrong or missing, one that does not parse, or a line that is not NMEA text (binary garbage) is
counted and skipped, never fatal; the counts (and the first offending line numbers) go into
``drive.toml [source]`` and the command's report.  Fields are then read from the sentence's raw
fields with strict checks (pynmea2's lazy accessors silently return the raw string on a bad
value); a sentence with a malformed field is counted as ``bad_field`` and skipped.

Epochs.  GGA, RMC and ZDA carry the UTC time of day; the untimed VTG and GSA belong to the epoch
of the last timed sentence before them (or the next one if none came yet).  The date comes from
RMC (or ZDA) and is carried across epochs, with midnight rollovers; with no date in the log it is
``date`` (``--date``).  GPS time = UTC + leap seconds (table below by date, or ``leap_seconds``);
the time column is GPS seconds of the week of the first fix, continuous across a week rollover
(``time_base="sow"``, the i2Nav/KF-GINS convention), or seconds since the GPS epoch 1980-01-06
(``"gps"``).  The IMU file must use the same time base.

Each epoch needs a GGA with fix quality > 0, a position and a height: ``h = altitude +
geoid separation`` (GGA fields 9 and 11; if the separation is empty, ``geoid_sep`` is added and
counted), at least ``min_sats`` satellites (if given), and an HDOP (GSA's, else GGA's).  σN = σE =
HDOP * ``uere_h``, σD = VDOP * ``uere_v`` (GSA's VDOP; without one, ``vdop_ratio`` * HDOP, counted).
Velocity: RMC (status A) speed over ground and true course, else VTG: ``vN = s cos(course), vE =
s sin(course), vD = 0`` with σ ``vel_sigma`` horizontally and the larger ``vel_sigma_down``
vertically (NMEA has no vertical velocity).  ``gnss.txt`` (KF-GINS's column order, docs/formats.md)
gets 13 columns when every kept epoch has
a velocity; when most (>= half) do, the others are dropped and counted; otherwise it gets 7.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.adapters import drop_outside, imu_span, quiet_numpy, write_converted
from navjax.io.drive import GNSS_POS_SIGMA, GNSS_VEL, gnss_table
from navjax.io.obgins import odo_table, read_imu_file

KNOT = 1852.0 / 3600.0  # m/s
KMH = 1.0 / 3.6  # m/s
WEEK = 604800.0  # s
GPS_EPOCH = dt.datetime(1980, 1, 6)
LEAP_SECONDS = (  # (first UTC day, GPS - UTC [s]) from IERS Bulletin C; 18 s since 2017-01-01
    (dt.date(1981, 7, 1), 1), (dt.date(1982, 7, 1), 2), (dt.date(1983, 7, 1), 3), (dt.date(1985, 7, 1), 4),
    (dt.date(1988, 1, 1), 5), (dt.date(1990, 1, 1), 6), (dt.date(1991, 1, 1), 7), (dt.date(1992, 7, 1), 8),
    (dt.date(1993, 7, 1), 9), (dt.date(1994, 7, 1), 10), (dt.date(1996, 1, 1), 11), (dt.date(1997, 7, 1), 12),
    (dt.date(1999, 1, 1), 13), (dt.date(2006, 1, 1), 14), (dt.date(2009, 1, 1), 15), (dt.date(2012, 7, 1), 16),
    (dt.date(2015, 7, 1), 17), (dt.date(2017, 1, 1), 18),
)
DEFAULTS = {"uere_h": 2.5, "uere_v": 2.5, "vdop_ratio": 1.5, "vel_sigma": 0.3, "vel_sigma_down": 1.0,
            "min_sats": 4, "geoid_sep": 0.0, "time_base": "sow", "velocity": "auto"}
MAX_BAD_LINES_LISTED = 10
MAX_DOP = 1000.0  # larger values are malformed fields (99.99 is the usual "no fix")
MAX_HEIGHT = 1e5  # m
MAX_GEOID_SEP = 200.0  # m
MAX_KNOTS = 2000.0


def leap_seconds(day: dt.date) -> int:
    """GPS - UTC [s] on a UTC date (0 before 1981-07-01)."""
    value = 0
    for start, leap in LEAP_SECONDS:
        if day >= start:
            value = leap
    return value


def gps_seconds(day: dt.date, tod: float, leap: int | None = None) -> float:
    """Seconds since the GPS epoch of UTC ``day`` + ``tod`` seconds (leap seconds from the table)."""
    days = (day - GPS_EPOCH.date()).days
    return days * 86400.0 + tod + (leap_seconds(day) if leap is None else leap)


# ------------------------------------------------------------------------------ field parsing


def _tod(s: str) -> float:
    """``hhmmss[.sss]`` as seconds of the day."""
    if len(s) < 6 or not s[:6].isdigit() or (len(s) > 6 and (s[6] != "." or not s[7:].isdigit())):
        raise ValueError(s)
    h, m, sec = int(s[:2]), int(s[2:4]), float(s[4:])
    if h > 23 or m > 59 or sec >= 61.0:
        raise ValueError(s)
    return h * 3600.0 + m * 60.0 + sec


def _date(s: str) -> dt.date:
    """``ddmmyy`` (years 80-99 are 19xx, 00-79 are 20xx)."""
    if len(s) != 6 or not s.isdigit():
        raise ValueError(s)
    yy = int(s[4:])
    return dt.date(1900 + yy if yy >= 80 else 2000 + yy, int(s[2:4]), int(s[:2]))


def _num(s: str) -> float | None:
    """A plain decimal number, None if empty; NaN/inf/hex rejected."""
    if s == "":
        return None
    if not all(c in "0123456789.+-eE" for c in s):
        raise ValueError(s)
    x = float(s)
    if not math.isfinite(x):
        raise ValueError(s)
    return x


def _angle(value: str, hemi: str, limit: float) -> float | None:
    """``(d)ddmm.mmmm`` with N/S/E/W as signed degrees; None if empty."""
    if value == "" and hemi == "":
        return None
    x = _num(value)
    if x is None or x < 0 or hemi not in ("N", "S", "E", "W"):
        raise ValueError(value)
    deg = math.floor(x / 100.0)
    minutes = x - 100.0 * deg
    if minutes >= 60.0 or deg + minutes / 60.0 > limit:
        raise ValueError(value)
    return (deg + minutes / 60.0) * (-1.0 if hemi in ("S", "W") else 1.0)


def _limited(x: float | None, lo: float, hi: float) -> float | None:
    """``x`` if None or within ``[lo, hi]``; else ValueError (a malformed field)."""
    if x is not None and not lo <= x <= hi:
        raise ValueError(x)
    return x


def _get(data: list, i: int) -> str:
    return data[i].strip() if i < len(data) else ""


@dataclass
class _Epoch:
    tod: float
    line: int
    date: dt.date | None = None
    gga: dict | None = None
    vel: tuple | None = None  # (speed m/s, course deg or None) from RMC
    vtg: tuple | None = None
    dop: tuple | None = None  # (pdop, hdop, vdop) from GSA


@dataclass
class _Counts:
    lines: int = 0
    sentences: dict = field(default_factory=dict)
    checksum_failed: int = 0
    parse_failed: int = 0
    not_nmea: int = 0
    bad_field: int = 0
    ignored: int = 0
    bad_lines: list = field(default_factory=list)

    def bad(self, kind: str, line: int) -> None:
        setattr(self, kind, getattr(self, kind) + 1)
        if len(self.bad_lines) < MAX_BAD_LINES_LISTED:
            self.bad_lines.append(line)


def _sentences(path: Path, counts: _Counts):
    """``(line, type, fields)`` of every checksum-valid sentence of a supported type."""
    import pynmea2

    if not path.is_file():
        raise NavjaxError("NMEA log not found (or not a file)", path=path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise NavjaxError(f"cannot read NMEA log: {exc.strerror}", path=path) from None
    for n, line in enumerate(raw.splitlines(), 1):  # LF, CR LF, or a bare CR (old loggers)
        line = line.strip()
        if not line:
            continue
        counts.lines += 1
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            counts.bad("not_nmea", n)
            continue
        start = min((i for i in (text.find("$"), text.find("!")) if i >= 0), default=-1)
        if start < 0 or not text.isprintable():
            counts.bad("not_nmea", n)
            continue
        try:
            msg = pynmea2.parse(text[start:], check=True)
        except pynmea2.ChecksumError:
            counts.bad("checksum_failed", n)
            continue
        except pynmea2.SentenceTypeError:
            counts.ignored += 1  # checksum fine, a type pynmea2 does not know
            continue
        except Exception:  # pynmea2.ParseError and anything odd  # noqa: BLE001
            counts.bad("parse_failed", n)
            continue
        kind = getattr(msg, "sentence_type", None)
        if kind not in ("GGA", "RMC", "VTG", "GSA", "ZDA"):
            counts.ignored += 1
            continue
        counts.sentences[kind] = counts.sentences.get(kind, 0) + 1
        yield n, kind, [str(x) for x in msg.data]


def _fields(kind: str, d: list) -> dict:
    """The fields used of one sentence (ValueError on a malformed one)."""
    if kind == "GGA":
        return {"tod": _tod(_get(d, 0)), "lat": _angle(_get(d, 1), _get(d, 2), 90.0),
                "lon": _angle(_get(d, 3), _get(d, 4), 180.0), "quality": _limited(_num(_get(d, 5)), 0, 9),
                "sats": _limited(_num(_get(d, 6)), 0, 999), "hdop": _limited(_num(_get(d, 7)), 0, MAX_DOP),
                "alt": _limited(_num(_get(d, 8)), -MAX_HEIGHT, MAX_HEIGHT),
                "sep": _limited(_num(_get(d, 10)), -MAX_GEOID_SEP, MAX_GEOID_SEP)}
    if kind == "RMC":
        date = _get(d, 8)
        valid = _get(d, 1) == "A" and _get(d, 11)[:1] not in ("N",)
        return {"tod": _tod(_get(d, 0)), "valid": valid, "speed": _limited(_num(_get(d, 6)), 0, MAX_KNOTS),
                "course": _limited(_num(_get(d, 7)), -360.0, 360.0), "date": _date(date) if date else None}
    if kind == "VTG":
        if _get(d, 1) == "T" or _get(d, 5) == "N" or len(d) >= 8:  # NMEA 2.3+: value, unit pairs
            course, knots, kmh, mode = _num(_get(d, 0)), _num(_get(d, 4)), _num(_get(d, 6)), _get(d, 8)
        else:  # the old form: true, magnetic, knots, km/h
            course, knots, kmh, mode = _num(_get(d, 0)), _num(_get(d, 2)), _num(_get(d, 3)), ""
        speed = knots * KNOT if knots is not None else (kmh * KMH if kmh is not None else None)
        return {"speed_m_s": _limited(speed, 0.0, MAX_KNOTS * KNOT), "course": _limited(course, -360.0, 360.0),
                "valid": mode[:1] != "N"}
    if kind == "GSA":
        return {k: _limited(_num(_get(d, i)), 0.0, MAX_DOP) for k, i in (("pdop", 14), ("hdop", 15), ("vdop", 16))}
    day, month, year = _num(_get(d, 1)), _num(_get(d, 2)), _num(_get(d, 3))
    date = None if None in (day, month, year) else dt.date(int(year), int(month), int(day))
    return {"tod": _tod(_get(d, 0)), "date": date}


def _epochs(path: Path, counts: _Counts) -> list[_Epoch]:
    """Group sentences into epochs by the time of the last timed sentence."""
    epochs: list[_Epoch] = []
    current, pending = None, []
    for n, kind, data in _sentences(path, counts):
        try:
            f = _fields(kind, data)
        except (ValueError, OverflowError):
            counts.bad("bad_field", n)
            continue
        if "tod" in f:
            if current is None or abs(f["tod"] - current.tod) > 1e-3:
                current = _Epoch(tod=f["tod"], line=n)
                epochs.append(current)
                for k, g in pending:
                    _attach(current, k, g)
                pending = []
            _attach(current, kind, f)
        elif current is None:
            pending.append((kind, f))
        else:
            _attach(current, kind, f)
    return epochs


def _has_fix(gga: dict) -> bool:
    return bool(gga["quality"]) and gga["lat"] is not None and gga["lon"] is not None


def _attach(e: _Epoch, kind: str, f: dict) -> None:
    # the epoch's first GGA, unless a later one at the same time has the fix it lacks (a receiver
    # that sends an empty GGA, then the real one: the fix is not dropped)
    if kind == "GGA" and (e.gga is None or (not _has_fix(e.gga) and _has_fix(f))):
        e.gga = f
    elif kind == "RMC":
        if f["date"] is not None:
            e.date = f["date"]
        if f["valid"] and f["speed"] is not None:
            e.vel = (f["speed"] * KNOT, f["course"])
    elif kind == "ZDA" and f["date"] is not None and e.date is None:
        e.date = f["date"]
    elif kind == "VTG" and f["valid"] and f["speed_m_s"] is not None:
        e.vtg = (f["speed_m_s"], f["course"])
    elif kind == "GSA":
        e.dop = (f["pdop"], f["hdop"], f["vdop"])


def _assign_dates(epochs: list[_Epoch], date: dt.date | None, path: Path) -> list[dt.date]:
    """A UTC date for every epoch: carried forward and back from dated ones, with midnight rollovers."""
    first = next((k for k, e in enumerate(epochs) if e.date is not None), None)
    if first is None:
        if date is None:
            raise NavjaxError("no date in the NMEA log (no RMC or ZDA date): give --date YYYY-MM-DD", path=path)
        # the given date is the first fix's: a timed sentence without a fix before it (a receiver's
        # empty GGA, a stray line) does not move it across a midnight
        first = next((k for k, e in enumerate(epochs) if e.gga is not None and _has_fix(e.gga)), 0)
        epochs[first].date = date
    out = [None] * len(epochs)
    out[first] = epochs[first].date
    day = dt.timedelta(days=1)
    try:
        for k in range(first + 1, len(epochs)):
            d = epochs[k].date or out[k - 1]
            if epochs[k].date is None and epochs[k].tod < epochs[k - 1].tod - 43200.0:
                d = d + day
            out[k] = d
        for k in range(first - 1, -1, -1):
            d = out[k + 1]
            if epochs[k].tod > epochs[k + 1].tod + 43200.0:
                d = d - day
            out[k] = d
    except OverflowError:
        raise NavjaxError(f"date out of range near line {epochs[k].line}", path=path, line=epochs[k].line) from None
    return out


@quiet_numpy
def read_nmea(path, *, date: dt.date | None = None, leap: int | None = None, **options) -> tuple[np.ndarray, dict]:
    """An NMEA log as ``gnss.txt`` rows (7 or 13 columns) and the counts; see the module doc.

    Args:
        path: the log (text, one sentence a line; other text on a line before ``$`` is ignored).
        date: the UTC date of the first fix (the first epoch with a GGA fix; of the first epoch if
            none has one) when the log has no RMC/ZDA date.
        leap: GPS - UTC [s]; None: the table by date.
        options: ``uere_h, uere_v, vdop_ratio, vel_sigma, vel_sigma_down, min_sats, geoid_sep,
            time_base ('sow' | 'gps'), velocity ('auto' | 'none')`` (defaults in :data:`DEFAULTS`).

    Raises:
        NavjaxError: missing/unreadable file, no usable fix, no date, bad options.
    """
    path = Path(path)
    o = {**DEFAULTS, **{k: v for k, v in options.items() if v is not None}}
    _check_options(o)
    counts = _Counts()
    epochs = _epochs(path, counts)
    summary = {"lines": counts.lines, "sentences": dict(sorted(counts.sentences.items())),
               "checksum_failed": counts.checksum_failed, "parse_failed": counts.parse_failed,
               "not_nmea": counts.not_nmea, "bad_field": counts.bad_field, "ignored_sentences": counts.ignored,
               "first_bad_lines": counts.bad_lines, "epochs": len(epochs)}
    if not epochs:
        raise NavjaxError(f"no timed NMEA sentence (GGA/RMC/ZDA) in the log ({_describe(summary)})", path=path)
    days = _assign_dates(epochs, date, path)
    rows, drops = [], dict.fromkeys(("no_gga", "invalid_fix", "no_position", "few_satellites", "no_dop",
                                     "duplicate_time"), 0)
    notes = {"vdop_from_hdop": 0, "no_geoid_separation": 0}
    seen = set()
    for e, day in zip(epochs, days):
        row = _row(e, day, o, leap, drops, notes)
        if row is None:
            continue
        if row[0] in seen:
            drops["duplicate_time"] += 1
            continue
        seen.add(row[0])
        rows.append(row)
    summary.update({f"dropped_{k}": v for k, v in drops.items()}, **notes)
    if not rows:
        raise NavjaxError(f"no usable GNSS fix in the NMEA log ({_describe(summary)})", path=path)
    rows.sort(key=lambda r: r[0])
    week0 = math.floor(rows[0][0] / WEEK)
    raw = np.array([r[:7] + (r[7] if r[7] is not None else [math.nan] * 6) for r in rows])
    # KF-GINS's order: velocity (raw columns 7-9) before the position sigma (raw 4-6)
    table = gnss_table(raw[:, 0], raw[:, 1], raw[:, 2], raw[:, 3], raw[:, 4:7], raw[:, 7:10], raw[:, 10:13])
    if o["time_base"] == "sow":
        table[:, 0] -= week0 * WEEK
    table, summary = _velocity_columns(table, o["velocity"], summary)
    summary.update({"gps_week": week0, "time_base": o["time_base"], "fixes": len(table),
                    "leap_seconds": sorted({leap_seconds(d) if leap is None else leap for d in days}),
                    "first_utc": f"{days[0].isoformat()}T{_hms(epochs[0].tod)}Z"})
    return table, summary


def _hms(tod: float) -> str:
    h, rem = divmod(tod, 3600.0)
    m, s = divmod(rem, 60.0)
    return f"{int(h):02d}:{int(m):02d}:{s:06.3f}"


def _describe(s: dict) -> str:
    return (f"{s['lines']} lines, {s['checksum_failed']} bad checksums, {s['parse_failed']} unparseable, "
            f"{s['not_nmea']} not NMEA, {s['bad_field']} with bad fields, {s['epochs']} epochs")


def _check_options(o: dict) -> None:
    for key in ("uere_h", "uere_v", "vdop_ratio", "vel_sigma", "vel_sigma_down"):
        v = o[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise NavjaxError(f"must be a number > 0, got {v!r}", field=f"--{key.replace('_', '-')}")
    if not isinstance(o["geoid_sep"], (int, float)) or not math.isfinite(o["geoid_sep"]):
        raise NavjaxError(f"must be a finite number, got {o['geoid_sep']!r}", field="--geoid-sep")
    if not isinstance(o["min_sats"], int) or o["min_sats"] < 0:
        raise NavjaxError(f"must be an integer >= 0, got {o['min_sats']!r}", field="--min-sats")
    if o["time_base"] not in ("sow", "gps"):
        raise NavjaxError(f"must be 'sow' or 'gps', got {o['time_base']!r}", field="--time-base")
    if o["velocity"] not in ("auto", "none"):
        raise NavjaxError(f"must be 'auto' or 'none', got {o['velocity']!r}", field="--velocity")


def _row(e: _Epoch, day: dt.date, o: dict, leap, drops: dict, notes: dict):
    """``[t, lat, lon, h, sN, sE, sD] + ([vN vE vD sVN sVE sVD] or None)`` of one epoch, or None."""
    g = e.gga
    if g is None:
        drops["no_gga"] += 1
        return None
    if not g["quality"] or g["quality"] <= 0:
        drops["invalid_fix"] += 1
        return None
    if g["lat"] is None or g["lon"] is None or g["alt"] is None:
        drops["no_position"] += 1
        return None
    if g["sats"] is not None and g["sats"] < o["min_sats"]:
        drops["few_satellites"] += 1
        return None
    gsa = e.dop or (None, None, None)
    hdop = gsa[1] if gsa[1] is not None and gsa[1] > 0 else g["hdop"]
    if hdop is None or not hdop > 0:
        drops["no_dop"] += 1
        return None
    vdop = gsa[2] if gsa[2] is not None and gsa[2] > 0 else None
    if vdop is None:
        vdop = o["vdop_ratio"] * hdop
        notes["vdop_from_hdop"] += 1
    sep = g["sep"]
    if sep is None:
        sep = o["geoid_sep"]
        notes["no_geoid_separation"] += 1
    t = gps_seconds(day, g["tod"], leap)
    row = [t, g["lat"], g["lon"], g["alt"] + sep, hdop * o["uere_h"], hdop * o["uere_h"], vdop * o["uere_v"]]
    vel = None
    for speed, course in filter(None, (e.vel, e.vtg)):
        if course is None and speed < 0.05:
            course = 0.0
        if course is not None:
            c = math.radians(course)
            vel = [speed * math.cos(c), speed * math.sin(c), 0.0, o["vel_sigma"], o["vel_sigma"], o["vel_sigma_down"]]
            break
    return row + [vel]


def _velocity_columns(table: np.ndarray, mode: str, summary: dict) -> tuple[np.ndarray, dict]:
    """The 13-column table (NaN velocity where an epoch has none) as 13 or 7 columns (module doc)."""
    has = np.isfinite(table[:, GNSS_VEL.start])
    summary = {**summary, "dropped_no_velocity": 0, "velocity_written": False}
    if mode == "none" or not has.any() or 2 * np.count_nonzero(has) < len(has):
        return gnss_table(table[:, 0], table[:, 1], table[:, 2], table[:, 3], table[:, GNSS_POS_SIGMA[13]]), summary
    summary.update(dropped_no_velocity=int(np.count_nonzero(~has)), velocity_written=True)
    return table[has], summary


@quiet_numpy
def convert_nmea(path, out, *, imu_path, date=None, leap=None, lever_arm=(0.0, 0.0, 0.0), odo_average: int = 1,
                 **options) -> dict:
    """Convert an NMEA log plus an IMU file (imu.txt format, or OB_GINS with odometer) into a drive folder.

    Args:
        path: the NMEA log.
        out: the drive folder to write (atomically).
        imu_path: the IMU file (7 columns, or 8 with the odometer speed); required: NMEA has no IMU.
        date, leap, options: see :func:`read_nmea`.
        lever_arm: GNSS antenna in body FRD [m].
        odo_average: for an 8-column IMU file, average the speed over this many samples.
    """
    path = Path(path)
    if imu_path is None:
        raise NavjaxError("an NMEA log has no IMU: give --imu FILE (imu.txt format, 7 columns, or OB_GINS, 8)",
                          path=path, field="--imu")
    imu, speed, _ = read_imu_file(imu_path)
    gnss, summary = read_nmea(path, date=date, leap=leap, **options)
    span = imu_span(imu[:, 0])
    first, last = float(gnss[0, 0]), float(gnss[-1, 0])
    gnss, summary["dropped_outside_imu"] = drop_outside(gnss, span)
    if not len(gnss):
        raise NavjaxError(f"no NMEA fix inside the IMU time span ({span[0]!r}, {span[1]!r}] s: the fixes span "
                          f"[{first!r}, {last!r}] s ({summary['time_base']} time base, GPS week "
                          f"{summary['gps_week']}); check the IMU file's times, --time-base and --leap-seconds",
                          path=path)
    odo = odo_table(imu[:, 0], speed, odo_average) if speed is not None else None
    summary["written"] = len(gnss)
    o = {**DEFAULTS, **{k: v for k, v in options.items() if v is not None}}
    source = {
        "format": "nmea",
        "file": str(path),
        "imu_file": str(imu_path),
        "sentences_used": "GGA (position, fix quality, satellites, HDOP), RMC/VTG (speed, course), GSA (DOPs), "
                          "RMC/ZDA (date); checksums verified with pynmea2",
        "height": "h = GGA altitude + geoid separation",
        "sigma": f"sN = sE = HDOP * {o['uere_h']:g} m, sD = VDOP * {o['uere_v']:g} m "
                 f"(VDOP = {o['vdop_ratio']:g} * HDOP where no GSA)",
        "uere_h_m": o["uere_h"], "uere_v_m": o["uere_v"],
        "velocity": (f"speed and course: vN = s cos(c), vE = s sin(c), vD = 0; sigma {o['vel_sigma']:g} m/s "
                     f"horizontal, {o['vel_sigma_down']:g} m/s down" if summary["velocity_written"] else "not written"),
        "time": f"UTC date+time + leap seconds {summary['leap_seconds']}; "
                + ("GPS seconds of week (from the week of the first fix)" if o["time_base"] == "sow"
                   else "GPS seconds since 1980-01-06"),
        "min_satellites": o["min_sats"],
        "odometer": "8th IMU column (OB_GINS), m/s" if odo is not None else "none",
        "lever_arm": "given" if any(lever_arm) else "unknown: [0, 0, 0]",
        "counts": summary,
    }
    dt_imu = float(np.median(np.diff(imu[:, 0])))
    config = {"imu": {"rate_hz": float(f"{1.0 / dt_imu:.9g}")}, "gnss": {"lever_arm_m": list(lever_arm)},
              "source": source}
    drive_counts = write_converted(out, path, imu=imu, gnss=gnss, odo=odo, config=config)
    return {"format": "nmea", "out": str(out), "counts": summary, "drive_counts": drive_counts}
