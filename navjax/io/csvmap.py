"""Plain CSV into a drive folder through a column map, and the helpers every adapter shares.

One CSV file holds one sensor.  Its columns are named by a header row (or numbered from 1 with
``header = false``); a *column map* says which column is which canonical field::

    imu    t gx gy gz ax ay az        angular rate or increment; specific force or velocity increment
    gnss   t lat lon h [sn se sd] [vn ve vd [svn sve svd]]
    odo    t v                        forward speed [m/s]
    baro   t p [T]                    pressure, temperature (constant ``temperature`` if unmapped)

On the command line (options apply to every file)::

    navjax convert csv imu.csv gnss.csv --sensor imu --map t=time,gx=wx,gy=wy,gz=wz,ax=fx,ay=fy,az=fz \\
        --sensor gnss --map t=time,lat=lat,lon=lon,h=alt,sn=sn,se=se,sd=sd --out DRIVE

or with a map file (TOML; ``file`` paths are relative to the map file)::

    navjax convert csv map.toml --out DRIVE

    [csv]                         # defaults for every file below
    delimiter = ","               # "," ";" "\\t" "whitespace"; default: guessed from the first row
    header = true
    time_scale = 1.0              # seconds per time unit (0.001 for ms)
    [csv.imu]
    file = "imu.csv"
    map = "t=time,gx=wx,gy=wy,gz=wz,ax=fx,ay=fy,az=fz"   # or an inline table {t = "time", ...}
    kind = "rate"                 # "rate" (rad/s, m/s^2) or "increment" (rad, m/s)
    angle_units = "deg"           # "rad" or "deg" (gyro columns)
    accel_units = "m/s2"          # "m/s2" (or "m/s" for increments) or "g" (g, or g*s for increments)
    axes = "x,y,z"                # FRD x,y,z from the source axes, e.g. "y,x,-z" for right-forward-up
    [csv.gnss]
    file = "gnss.csv"
    map = {t = "time", lat = "lat", lon = "lon", h = "alt"}
    latlon_units = "deg"
    sigma_m = [1.5, 1.5, 3.0]     # when sn se sd are not mapped
    vel_sigma_m_s = [0.1, 0.1, 0.2]   # when vn ve vd are mapped without svn sve svd

Rates become increments over ``(t[i-1], t[i]]`` ending at ``t[i]``: ``x[i] * (t[i] - t[i-1])``
(rectangle rule on the sample at the end of the interval; the first sample uses the second
interval).  Every bad input raises :class:`navjax.errors.NavjaxError` naming the CSV file, line
and column: a missing column, a wrong column count, a non-number, NaN/inf (unless
``skip_nonfinite``), a duplicate or backwards time.

The helpers every adapter shares are in :mod:`navjax.io.adapters`.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.adapters import (check_increasing, drop_outside, imu_span, increments, parse_vector, quiet_numpy,
                                write_converted)
from navjax.io.drive import G0, gnss_table
from navjax.io.textfiles import read_text

SENSORS = ("imu", "gnss", "odo", "baro")
REQUIRED = {"imu": ("t", "gx", "gy", "gz", "ax", "ay", "az"), "gnss": ("t", "lat", "lon", "h"),
            "odo": ("t", "v"), "baro": ("t", "p")}
OPTIONAL = {"imu": (), "gnss": ("sn", "se", "sd", "vn", "ve", "vd", "svn", "sve", "svd"), "odo": (),
            "baro": ("T",)}
PRESSURE_UNITS = {"Pa": 1.0, "hPa": 100.0, "mbar": 100.0, "kPa": 1000.0}
DELIMITERS = {",": ",", ";": ";", "\\t": "\t", "\t": "\t", "tab": "\t", "whitespace": None, "space": None}
DEFAULTS = {
    "delimiter": None, "header": True, "time_scale": 1.0, "time_offset_s": 0.0, "skip_nonfinite": False,
    "kind": "rate", "angle_units": "rad", "accel_units": "m/s2", "axes": "x,y,z",
    "latlon_units": "deg", "sigma_m": None, "vel_sigma_m_s": None,
    "pressure_units": "Pa", "temperature_units": "K", "temperature": 293.15,
}


# ------------------------------------------------------------------------------ column maps


def parse_map(spec, sensor: str, *, field: str = "--map") -> dict[str, str]:
    """``"t=time,lat=latitude"`` (or a dict) as ``{canonical field: source column}``, checked."""
    if sensor not in SENSORS:
        raise NavjaxError(f"sensor must be one of {SENSORS}, got {sensor!r}", field="--sensor")
    if isinstance(spec, dict):
        pairs = list(spec.items())
    elif isinstance(spec, str):
        pairs = []
        for item in filter(None, (s.strip() for s in spec.split(","))):
            key, sep, value = item.partition("=")
            if not sep or not key.strip() or not value.strip():
                raise NavjaxError(f"map entries are FIELD=COLUMN, got {item!r}", field=field)
            pairs.append((key.strip(), value.strip()))
    else:
        raise NavjaxError(f"map must be a string FIELD=COLUMN,... or a table, got {spec!r}", field=field)
    known = REQUIRED[sensor] + OPTIONAL[sensor]
    mapping = {}
    for key, value in pairs:
        if key not in known:
            raise NavjaxError(f"unknown {sensor} field {key!r} (known: {' '.join(known)})", field=field)
        if not isinstance(value, (str, int)) or isinstance(value, bool):
            raise NavjaxError(f"column for {key!r} must be a name or a 1-based number, got {value!r}", field=field)
        mapping[key] = str(value)
    missing = [k for k in REQUIRED[sensor] if k not in mapping]
    if missing:
        raise NavjaxError(f"{sensor} map lacks {' '.join(missing)} (needs {' '.join(REQUIRED[sensor])})", field=field)
    groups = (("sn", "se", "sd"), ("vn", "ve", "vd"), ("svn", "sve", "svd"))
    for group in groups if sensor == "gnss" else ():
        given = [k for k in group if k in mapping]
        if given and len(given) != 3:
            raise NavjaxError(f"gnss map must give all of {' '.join(group)} or none", field=field)
    if sensor == "gnss" and "svn" in mapping and "vn" not in mapping:
        raise NavjaxError("gnss map gives velocity sigmas without vn ve vd", field=field)
    return mapping


def _options(raw: dict, where: str) -> dict:
    """File options with defaults, type-checked."""
    opts = {**DEFAULTS, **raw}
    unknown = sorted(set(raw) - set(DEFAULTS) - {"file", "map"})
    if unknown:
        raise NavjaxError(f"unknown CSV option {unknown[0]!r}", field=where)
    choices = {"kind": ("rate", "increment"), "angle_units": ("rad", "deg"), "accel_units": ("m/s2", "m/s", "g"),
               "latlon_units": ("deg", "rad"), "pressure_units": tuple(PRESSURE_UNITS),
               "temperature_units": ("K", "C")}
    for key, allowed in choices.items():
        if opts[key] not in allowed:
            raise NavjaxError(f"must be one of {allowed}, got {opts[key]!r}", field=f"{where}.{key}")
    if opts["delimiter"] is not None and opts["delimiter"] not in DELIMITERS:
        raise NavjaxError(f"must be one of {tuple(DELIMITERS)}, got {opts['delimiter']!r}", field=f"{where}.delimiter")
    for key in ("time_scale", "time_offset_s", "temperature"):
        value = opts[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise NavjaxError(f"must be a finite number, got {value!r}", field=f"{where}.{key}")
    if not opts["time_scale"] > 0:
        raise NavjaxError("must be > 0", field=f"{where}.time_scale")
    for key in ("header", "skip_nonfinite"):
        if not isinstance(opts[key], bool):
            raise NavjaxError(f"must be true or false, got {opts[key]!r}", field=f"{where}.{key}")
    opts["axes_matrix"] = axes_matrix(opts["axes"], f"{where}.axes")
    for key in ("sigma_m", "vel_sigma_m_s"):
        if opts[key] is not None:
            opts[key] = parse_vector(opts[key], 3, f"{where}.{key}")
            if min(opts[key]) <= 0:
                raise NavjaxError("sigmas must be > 0", field=f"{where}.{key}")
    return opts


def axes_matrix(spec, field: str) -> np.ndarray:
    """``"y,x,-z"``: FRD x = source y, FRD y = source x, FRD z = -source z, as a signed permutation
    (``frd = M @ source``; also the ROS bag adapter's ``--imu-axes``)."""
    parts = [p.strip() for p in str(spec).split(",")]
    M = np.zeros((3, 3))
    seen = set()
    for row, part in enumerate(parts if len(parts) == 3 else []):
        sign, name = (-1.0, part[1:]) if part.startswith("-") else (1.0, part.lstrip("+"))
        if name not in ("x", "y", "z") or name in seen:
            break
        seen.add(name)
        M[row, "xyz".index(name)] = sign
    if len(seen) != 3:
        raise NavjaxError(f"axes must be a signed permutation of x,y,z such as 'y,x,-z', got {spec!r}", field=field)
    return M


# ------------------------------------------------------------------------------ reading a CSV


def read_columns(path, mapping: dict[str, str], *, delimiter=None, header=True, skip_nonfinite=False):
    """The mapped columns of a CSV file as float arrays, with the 1-based line of every row.

    Returns:
        ``(columns, lines, dropped)``: ``{field: (n,) float64}``, ``(n,)`` line numbers and the
        count of rows dropped for NaN/inf (only with ``skip_nonfinite``).
    """
    path = Path(path)
    text = read_text(path, path.name).replace("\r\n", "\n").replace("\r", "\n")
    rows = [(n, line) for n, line in enumerate(text.split("\n"), 1)
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise NavjaxError("CSV file has no rows (empty file)", path=path)
    delim = DELIMITERS[delimiter] if delimiter is not None else _guess_delimiter(rows[0][1])
    split = _splitter(delim)
    width, index, body = None, {}, rows
    if header:
        line0, names = rows[0][0], [c.strip() for c in split(rows[0][1])]
        width, body = len(names), rows[1:]
        index = {name: i for i, name in enumerate(names)}
    cols = {}
    for key, col in mapping.items():
        if col in index:
            cols[key] = index[col]
        elif col.isdigit() and int(col) >= 1 and (width is None or int(col) <= width):
            cols[key] = int(col) - 1
        else:
            raise NavjaxError(f"no column {col!r} for {key!r} in the header", path=path,
                              line=line0 if header else None, field=key)
    if not body:
        raise NavjaxError("CSV file has a header but no data rows", path=path)
    out = np.empty((len(body), len(cols)))
    lines = np.empty(len(body), dtype=np.int64)
    need = max(cols.values()) + 1
    for r, (n, line) in enumerate(body):
        try:
            fields = split(line)
        except csv.Error as exc:
            raise NavjaxError(f"malformed CSV row: {exc}", path=path, line=n) from None
        if width is None:
            width = len(fields)
        if len(fields) != width or len(fields) < need:
            raise NavjaxError(f"expected {width} columns, got {len(fields)}", path=path, line=n)
        for j, (key, c) in enumerate(cols.items()):
            token = fields[c].strip()
            try:
                if "_" in token:  # float() accepts 1_000; a table should not
                    raise ValueError(token)
                out[r, j] = float(token)
            except ValueError:
                shown = token if len(token) <= 40 else token[:40] + "..."
                raise NavjaxError(f"{shown!r} is not a number", path=path, line=n, field=key) from None
        lines[r] = n
    finite = np.isfinite(out).all(axis=1)
    dropped = 0
    if not finite.all():
        if not skip_nonfinite:
            k = int(np.flatnonzero(~finite)[0])
            j = int(np.flatnonzero(~np.isfinite(out[k]))[0])
            raise NavjaxError(f"non-finite value {float(out[k, j])!r} (use skip_nonfinite to drop such rows)",
                              path=path, line=int(lines[k]), field=list(cols)[j])
        dropped = int(np.count_nonzero(~finite))
        out, lines = out[finite], lines[finite]
        if not len(out):
            raise NavjaxError("every row holds NaN or inf", path=path)
    return {key: out[:, j] for j, key in enumerate(cols)}, lines, dropped


def _splitter(delim):
    """A row splitter: whitespace, a plain split, or the csv module where a row holds quotes."""
    if delim is None:
        return str.split

    def split(line: str) -> list[str]:
        if '"' in line:
            return next(csv.reader(io.StringIO(line), delimiter=delim))
        return line.split(delim)

    return split


def _guess_delimiter(first: str):
    for d in (",", ";", "\t"):
        if d in first:
            return d
    return None


# ------------------------------------------------------------------------------ one sensor table


def sensor_table(path, sensor: str, mapping: dict, opts: dict) -> tuple[np.ndarray, dict]:
    """One CSV file as the drive-folder table of ``sensor`` (file units) and its counts."""
    cols, lines, dropped = read_columns(path, mapping, delimiter=opts["delimiter"], header=opts["header"],
                                        skip_nonfinite=opts["skip_nonfinite"])
    with np.errstate(all="ignore"):
        t = cols["t"] * opts["time_scale"] + opts["time_offset_s"]
        check_increasing(t, path, lines=lines, field="t")
        table = _sensor_columns(sensor, t, cols, opts, path, lines)
    bad = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad.size:
        raise NavjaxError("conversion overflows (NaN or inf after unit conversion)", path=path,
                          line=int(lines[bad[0]]))
    return table, {"rows": len(t), "dropped_nonfinite": dropped}


def _sensor_columns(sensor, t, cols, opts, path, lines) -> np.ndarray:
    if sensor == "imu":
        table = _imu_table(t, cols, opts, path, lines)
    elif sensor == "gnss":
        table = _gnss_table(t, cols, opts, path, lines)
    elif sensor == "odo":
        table = np.column_stack([t, cols["v"]])
    else:
        p = cols["p"] * PRESSURE_UNITS[opts["pressure_units"]]
        temp = cols["T"] if "T" in cols else np.full_like(t, opts["temperature"])
        temp = temp + (273.15 if opts["temperature_units"] == "C" and "T" in cols else 0.0)
        table = np.column_stack([t, p, temp])
    return table


def _imu_table(t, cols, opts, path, lines) -> np.ndarray:
    if len(t) < 2:
        raise NavjaxError("need at least 2 IMU rows", path=path, line=int(lines[0]))
    gyro = np.column_stack([cols["gx"], cols["gy"], cols["gz"]]) @ opts["axes_matrix"].T
    acc = np.column_stack([cols["ax"], cols["ay"], cols["az"]]) @ opts["axes_matrix"].T
    if opts["angle_units"] == "deg":
        gyro = np.radians(gyro)
    if opts["accel_units"] == "g":
        acc = acc * G0
    if opts["kind"] == "rate":
        gyro, acc = increments(t, gyro), increments(t, acc)
    return np.column_stack([t, gyro, acc])


def _gnss_table(t, cols, opts, path, lines) -> np.ndarray:
    lat, lon = cols["lat"], cols["lon"]
    if opts["latlon_units"] == "rad":
        lat, lon = np.degrees(lat), np.degrees(lon)
    n = len(t)
    if "sn" in cols:
        sig = np.column_stack([cols["sn"], cols["se"], cols["sd"]])
    elif opts["sigma_m"] is not None:
        sig = np.tile(opts["sigma_m"], (n, 1))
    else:
        raise NavjaxError("gnss needs sigma columns (sn se sd) or the sigma_m option (--gnss-sigma)",
                          path=path, field="sigma_m")
    bad = np.flatnonzero(~(sig > 0).all(axis=1))
    if bad.size:
        raise NavjaxError("position sigma must be > 0", path=path, line=int(lines[bad[0]]), field="sn se sd")
    vel = vsig = None
    if "vn" in cols:
        vel = np.column_stack([cols["vn"], cols["ve"], cols["vd"]])
        if "svn" in cols:
            vsig = np.column_stack([cols["svn"], cols["sve"], cols["svd"]])
        elif opts["vel_sigma_m_s"] is not None:
            vsig = np.tile(opts["vel_sigma_m_s"], (n, 1))
        else:
            raise NavjaxError("gnss velocity needs sigma columns (svn sve svd) or vel_sigma_m_s (--gnss-vel-sigma)",
                              path=path, field="vel_sigma_m_s")
        bad = np.flatnonzero(~(vsig > 0).all(axis=1))
        if bad.size:
            raise NavjaxError("velocity sigma must be > 0", path=path, line=int(lines[bad[0]]), field="svn sve svd")
    table = gnss_table(t, lat, lon, cols["h"], sig, vel, vsig)
    for col, lim, name in ((1, 90.0, "lat"), (2, 360.0, "lon")):
        bad = np.flatnonzero(np.abs(table[:, col]) > lim)
        if bad.size:
            raise NavjaxError(f"{name} {float(table[bad[0], col])!r} deg out of range (check latlon_units)",
                              path=path, line=int(lines[bad[0]]), field=name)
    return table


# ------------------------------------------------------------------------------ the conversion


def load_map_file(path) -> list[tuple[Path, str, dict, dict]]:
    """A TOML map file as ``[(csv path, sensor, mapping, raw options)]``."""
    path = Path(path)
    if not path.is_file():
        raise NavjaxError("map file not found", path=path)
    try:
        raw = tomllib.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise NavjaxError(f"invalid TOML map file: {exc}", path=path) from None
    table = raw.get("csv")
    if not isinstance(table, dict):
        raise NavjaxError("map file needs a [csv] table with [csv.imu], [csv.gnss], ...", path=path, field="csv")
    common = {k: v for k, v in table.items() if not isinstance(v, dict)}
    entries = []
    for sensor, sub in table.items():
        if not isinstance(sub, dict):
            continue
        if sensor not in SENSORS:
            raise NavjaxError(f"unknown sensor table (known: {' '.join(SENSORS)})", path=path, field=f"csv.{sensor}")
        if not isinstance(sub.get("file"), str):
            raise NavjaxError("needs file = \"...\"", path=path, field=f"csv.{sensor}.file")
        if "map" not in sub:
            raise NavjaxError("needs map = \"t=...,...\" or a table", path=path, field=f"csv.{sensor}.map")
        mapping = parse_map(sub["map"], sensor, field=f"csv.{sensor}.map")
        options = {**common, **{k: v for k, v in sub.items() if k not in ("file", "map")}}
        entries.append((path.parent / sub["file"], sensor, mapping, options))
    return entries


@quiet_numpy
def convert_csv(entries, out, *, lever_arm=(0.0, 0.0, 0.0)) -> dict:
    """Convert CSV files into a drive folder.

    Args:
        entries: ``[(csv path, sensor, mapping, options)]`` (see :func:`parse_map`, :data:`DEFAULTS`);
            one file per sensor, ``imu`` and ``gnss`` required.
        out: the drive folder to write (atomically).
        lever_arm: GNSS antenna in body FRD [m].

    Returns:
        a summary dict: the sources, counts per sensor and the drive reader's counts.
    """
    tables, counts, sources = {}, {}, {}
    for path, sensor, mapping, raw in entries:
        if sensor in tables:
            raise NavjaxError(f"two files for sensor {sensor!r}", path=path, field="--sensor")
        opts = _options(raw, f"csv.{sensor}")
        tables[sensor], counts[sensor] = sensor_table(path, sensor, mapping, opts)
        sources[sensor] = {"file": str(path), "map": ",".join(f"{k}={v}" for k, v in mapping.items()),
                           **{k: v for k, v in opts.items() if k in _RELEVANT[sensor] and v is not None}}
    for sensor in ("imu", "gnss"):
        if sensor not in tables:
            raise NavjaxError(f"no CSV file for the required sensor {sensor!r}", field="--sensor")
    span = imu_span(tables["imu"][:, 0])
    for sensor in ("gnss", "odo", "baro"):
        if sensor in tables:
            tables[sensor], counts[sensor]["dropped_outside_imu"] = drop_outside(tables[sensor], span)
    if not len(tables["gnss"]):
        raise NavjaxError(f"no GNSS row inside the IMU time span ({span[0]!r}, {span[1]!r}] s: check the time "
                          "columns and time_scale/time_offset_s", path=entries[0][0])
    imu_path = next(p for p, s, _, _ in entries if s == "imu")
    dt = float(np.median(np.diff(tables["imu"][:, 0])))
    config = {"imu": {"rate_hz": float(f"{1.0 / dt:.9g}")}, "gnss": {"lever_arm_m": list(lever_arm)},
              "source": {"format": "csv", "conversion": "column map; rates integrated as x[i]*(t[i]-t[i-1]) "
                         "over (t[i-1], t[i]]", **{s: sources[s] for s in sources},
                         "counts": counts}}
    drive_counts = write_converted(out, imu_path, imu=tables["imu"], gnss=tables["gnss"], odo=tables.get("odo"),
                                   baro=tables.get("baro"), config=config)
    return {"format": "csv", "out": str(out), "sources": sources, "counts": counts, "drive_counts": drive_counts}


_RELEVANT = {
    "imu": ("kind", "angle_units", "accel_units", "axes", "time_scale", "time_offset_s"),
    "gnss": ("latlon_units", "sigma_m", "vel_sigma_m_s", "time_scale", "time_offset_s"),
    "odo": ("time_scale", "time_offset_s"),
    "baro": ("pressure_units", "temperature_units", "temperature", "time_scale", "time_offset_s"),
}
