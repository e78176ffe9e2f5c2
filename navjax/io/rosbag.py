"""ROS bags (ROS 1 ``.bag``; ROS 2 sqlite3 ``.db3`` or ``.mcap``) into a drive folder (docs/formats.md).

Read with ``rosbags.highlevel.AnyReader`` (the optional dependency ``pip install 'navjax[ros]'``).
A bag's own message definitions are used where it carries them (ROS 1 always, ROS 2 mcap
usually); otherwise the typestore ``typestore`` (default ``ros2_humble``).  A ROS 2 bag is its
folder (with ``metadata.yaml``); a ``.db3``/``.mcap`` file inside one stands for the folder.

Topics and fields (one topic per sensor; ``imu`` and ``gnss`` required)::

    imu   sensor_msgs/msg/Imu            angular_velocity [rad/s], linear_acceleration [m/s^2]
    gnss  sensor_msgs/msg/NavSatFix      latitude longitude [deg], altitude [m, WGS-84 ellipsoid],
                                         position_covariance (row-major 3x3, ENU) [m^2]
    odom  geometry_msgs/msg/TwistStamped twist.linear.x [m/s]; or nav_msgs/msg/Odometry twist.twist.linear.x
    baro  sensor_msgs/msg/FluidPressure  fluid_pressure [Pa]

Conventions:

- Time: ``header.stamp`` (``stamp="receive"``: the bag's receive time), UNIX nanoseconds, taken to
  GPS time in integer nanoseconds with the leap seconds of :mod:`navjax.io.nmea` (the table by each
  stamp's UTC date, or ``leap``); the time column is GPS seconds of the week of the first IMU
  sample (``time_base="sow"``, as ``navjax convert nmea``) or since 1980-01-06 (``"gps"``).  Every
  sensor shares that base.
- IMU: REP-103 body frames are FLU (x forward, y left, z up); FRD = ``(x, -y, -z)`` (``axes``: the
  csv adapter's signed permutation, :func:`navjax.io.csvmap.axes_matrix`).  Rates become increments
  over ``(t[i-1], t[i]]`` with :func:`navjax.io.adapters.increments` (the csv adapter's rule), the
  interval taken from the nanosecond stamps.
- GNSS: σE = sqrt(c[0]), σN = sqrt(c[4]), σD = σU = sqrt(c[8]); ``position_covariance_type == 0``
  (UNKNOWN) needs ``sigma_m`` (N, E, D) or is an error; fixes with ``status.status < 0`` (NO_FIX)
  are dropped and counted.  No velocity (7-column ``gnss.txt``).
- Errors: one-line :class:`NavjaxError` naming the bag, the topic (``field``) and the message's
  0-based index on its topic where one is at fault.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.adapters import check_increasing, drop_outside, imu_span, increments, quiet_numpy, write_converted
from navjax.io.csvmap import DEFAULTS as CSV_DEFAULTS
from navjax.io.csvmap import PRESSURE_UNITS, axes_matrix
from navjax.io.drive import gnss_table
from navjax.io.nmea import GPS_EPOCH, WEEK, leap_seconds

TYPES = {
    "imu": ("sensor_msgs/msg/Imu",),
    "gnss": ("sensor_msgs/msg/NavSatFix",),
    "odom": ("geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry"),
    "baro": ("sensor_msgs/msg/FluidPressure",),
}
OPTIONS = {"imu": "--imu", "gnss": "--gnss", "odom": "--odom", "baro": "--baro"}
FRAMES = {"flu": "x,-y,-z", "frd": "x,y,z"}  # FRD x,y,z from the message's axes
NS = 1_000_000_000
DAY_NS = 86400 * NS
WEEK_NS = int(WEEK) * NS
UNIX_TO_GPS_NS = (GPS_EPOCH - dt.datetime(1970, 1, 1)).days * DAY_NS  # 315964800 s
INSTALL = "reading ROS bags needs the rosbags package: pip install 'navjax[ros]'"
# the values taken from each message (in this order), for the error messages
FIELDS = {
    "imu": ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
            "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z"),
    "gnss": ("status.status", "latitude", "longitude", "altitude", "position_covariance[0]",
             "position_covariance[4]", "position_covariance[8]", "position_covariance_type"),
    "odom": ("linear.x",),
    "baro": ("fluid_pressure",),
}


# ------------------------------------------------------------------------------ the bag


def _rosbags():
    """``(AnyReader, get_typestore, Stores)``, or the one-line install hint."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise NavjaxError(INSTALL, field="rosbag") from None
    return AnyReader, get_typestore, Stores


def bag_path(path) -> Path:
    """What AnyReader opens: a ROS 1 ``.bag`` file or a ROS 2 folder (a file inside one stands for it)."""
    path = Path(path)
    if not path.exists():
        raise NavjaxError("bag not found", path=path)
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        if not (path.parent / "metadata.yaml").is_file():
            raise NavjaxError("a ROS 2 bag is a folder with metadata.yaml; this file has none beside it",
                              path=path)
        return path.parent
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise NavjaxError("a folder that is not a ROS 2 bag (no metadata.yaml)", path=path)
    if path.is_file() and path.suffix != ".bag":
        raise NavjaxError("not a ROS bag: a ROS 1 .bag file or a ROS 2 folder (.db3/.mcap and metadata.yaml)",
                          path=path)
    return path


def storage(path: Path) -> str:
    """``"ros1"``, ``"ros2 mcap"`` or ``"ros2 sqlite3"`` (from :func:`bag_path`'s answer)."""
    if path.is_file():
        return "ros1"
    return "ros2 mcap" if any(path.glob("*.mcap")) else "ros2 sqlite3"


def _typestore(name: str):
    _, get_typestore, Stores = _rosbags()
    names = {s.name.lower(): s for s in Stores if s.name != "EMPTY"}
    if name not in names:
        raise NavjaxError(f"unknown typestore {name!r} (known: {', '.join(names)})", field="--typestore")
    return get_typestore(names[name])


def _connections(reader, bag, topics: dict) -> dict:
    """``{sensor: connections}`` for each asked topic, its type checked."""
    have = reader.topics
    listing = ", ".join(f"{name} [{info.msgtype}]" for name, info in sorted(have.items())) or "none"
    out = {}
    for sensor, topic in topics.items():
        if topic not in have:
            raise NavjaxError(f"no topic {topic!r} in the bag (its topics: {listing})", path=bag,
                              field=OPTIONS[sensor])
        info = have[topic]
        if info.msgtype not in TYPES[sensor]:
            raise NavjaxError(f"topic {topic!r} has type {info.msgtype}; {OPTIONS[sensor]} needs "
                              f"{' or '.join(TYPES[sensor])}", path=bag, field=OPTIONS[sensor])
        if not info.msgcount:
            raise NavjaxError(f"topic {topic!r} has no messages", path=bag, field=OPTIONS[sensor])
        out[sensor] = info.connections
    return out


def _header_ns(msg) -> int:
    return int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)


def _values(sensor: str, msg, msgtype: str) -> tuple:
    """The float values of one message, in the order of :data:`FIELDS`."""
    if sensor == "imu":
        w, a = msg.angular_velocity, msg.linear_acceleration
        return w.x, w.y, w.z, a.x, a.y, a.z
    if sensor == "gnss":
        c = msg.position_covariance
        return (msg.status.status, msg.latitude, msg.longitude, msg.altitude, c[0], c[4], c[8],
                msg.position_covariance_type)
    if sensor == "odom":
        twist = msg.twist.twist if msgtype == "nav_msgs/msg/Odometry" else msg.twist
        return (twist.linear.x,)
    return (msg.fluid_pressure,)


def read_bag(path, topics: dict, *, typestore: str = "ros2_humble", stamp: str = "header") -> tuple[dict, dict]:
    """The asked topics of a bag as ``{sensor: (stamps [UNIX ns] (n,) int64, values (n, k) float64)}``.

    Args:
        path: the bag (see :func:`bag_path`).
        topics: ``{sensor: topic}`` for sensors of :data:`TYPES`.
        typestore: the rosbags typestore for bags without their own definitions.
        stamp: ``"header"`` (``header.stamp``) or ``"receive"`` (the bag's receive time).

    Returns:
        the tables and ``{sensor: message type}``.
    """
    AnyReader, _, _ = _rosbags()
    if stamp not in ("header", "receive"):
        raise NavjaxError(f"must be 'header' or 'receive', got {stamp!r}", field="--stamp")
    store = _typestore(typestore)
    where = bag_path(path)
    rows = {s: ([], []) for s in topics}
    index, current = dict.fromkeys(topics, 0), None  # the message being read, for the error
    try:
        with AnyReader([where], default_typestore=store) as reader:
            conns = _connections(reader, path, topics)
            types = {s: c[0].msgtype for s, c in conns.items()}
            sensor_of = {id(c): s for s, cs in conns.items() for c in cs}
            for conn, receive_ns, raw in reader.messages(connections=[c for cs in conns.values() for c in cs]):
                sensor = current = sensor_of[id(conn)]
                msg = reader.deserialize(raw, conn.msgtype)
                rows[sensor][0].append(receive_ns if stamp == "receive" else _header_ns(msg))
                rows[sensor][1].append(_values(sensor, msg, conn.msgtype))
                index[sensor] += 1
                current = None
    except NavjaxError:
        raise
    except Exception as exc:  # rosbags' reader, serde and storage errors on a damaged bag  # noqa: BLE001
        what = f"{type(exc).__name__}: {exc}".strip().rstrip(":")
        at = (f" at message index {index[current]} of {topics[current]!r}" if current is not None else "")
        raise NavjaxError(f"cannot read the bag{at} ({what})", path=path,
                          field=None if current is None else OPTIONS[current]) from None
    tables = {s: (np.array(t, dtype=np.int64), np.array(v, dtype=np.float64).reshape(len(t), -1))
              for s, (t, v) in rows.items()}
    return tables, types


# ------------------------------------------------------------------------------ time


def gps_ns(unix_ns: np.ndarray, leap: int | None = None) -> np.ndarray:
    """UNIX nanoseconds as nanoseconds since the GPS epoch: + leap seconds (the table by UTC date)."""
    unix_ns = np.asarray(unix_ns, dtype=np.int64)
    if leap is None:
        days = unix_ns // DAY_NS
        first = dt.date(1970, 1, 1)
        table = {d: leap_seconds(first + dt.timedelta(days=int(d))) for d in np.unique(days)}
        leaps = np.array([table[d] for d in days], dtype=np.int64)
    else:
        leaps = np.full(unix_ns.shape, int(leap), dtype=np.int64)
    return unix_ns - UNIX_TO_GPS_NS + leaps * NS


def seconds(gps: np.ndarray, time_base: str, week: int) -> np.ndarray:
    """GPS nanoseconds as float64 seconds of week ``week`` (``sow``) or since the GPS epoch (``gps``)."""
    if time_base == "sow":
        return (gps - week * WEEK_NS).astype(np.float64) / NS
    if time_base == "gps":
        return gps.astype(np.float64) / NS
    raise NavjaxError(f"must be 'sow' or 'gps', got {time_base!r}", field="--time-base")


# ------------------------------------------------------------------------------ the tables


def _check_finite(values: np.ndarray, sensor: str, bag, topic: str, index=None) -> None:
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        k, j = (int(x) for x in bad[0])
        k_msg = k if index is None else int(index[k])
        raise NavjaxError(f"non-finite {FIELDS[sensor][j]} {float(values[k, j])!r} at message index {k_msg} of "
                          f"{topic!r}", path=bag, field=OPTIONS[sensor])


def imu_rows(t: np.ndarray, ns: np.ndarray, values: np.ndarray, axes: str, rule: str = "rect") -> np.ndarray:
    """``imu.txt`` rows: rates in the message axes to FRD (``axes``), integrated over (t[i-1], t[i]]."""
    M = axes_matrix(axes, "--imu-axes")
    rel = (ns - ns[0]).astype(np.float64) / NS  # intervals from the nanosecond stamps
    gyro, acc = values[:, :3] @ M.T, values[:, 3:6] @ M.T
    return np.column_stack([t, increments(rel, gyro, rule), increments(rel, acc, rule)])


def gnss_rows(t: np.ndarray, values: np.ndarray, bag, topic: str, sigma_m=None) -> tuple[np.ndarray, dict]:
    """``gnss.txt`` rows (7 columns) of the fixes; NO_FIX dropped; σ from the ENU covariance."""
    fix = values[:, 0] >= 0
    index = np.flatnonzero(fix)
    v = values[fix]
    counts = {"dropped_no_fix": int(np.count_nonzero(~fix)), "sigma_given": 0}
    if not len(v):
        raise NavjaxError(f"every message of {topic!r} is NO_FIX (status < 0)", path=bag, field="--gnss")
    unknown = v[:, 7] == 0
    checked = v.copy()
    checked[unknown, 4:7] = 1.0  # an UNKNOWN covariance is not used
    _check_finite(checked, "gnss", bag, topic, index)
    if unknown.any() and sigma_m is None:
        k = int(index[np.flatnonzero(unknown)[0]])
        raise NavjaxError(f"position_covariance_type is UNKNOWN (0) at message index {k} of {topic!r}: give "
                          "--gnss-sigma N,E,D [m]", path=bag, field="--gnss")
    with np.errstate(invalid="ignore"):
        sig = np.sqrt(v[:, [5, 4, 6]])  # ENU c[4], c[0], c[8] -> N, E, D
    if unknown.any():
        sig[unknown] = np.asarray(sigma_m, dtype=np.float64)
        counts["sigma_given"] = int(np.count_nonzero(unknown))
    bad = np.flatnonzero(~(sig > 0).all(axis=1))
    if bad.size:
        raise NavjaxError(f"position_covariance diagonal must be > 0 (got {v[bad[0], 4:7].tolist()}) at message "
                          f"index {int(index[bad[0]])} of {topic!r}", path=bag, field="--gnss")
    return gnss_table(t[fix], v[:, 1], v[:, 2], v[:, 3], sig), counts


def _times(tables: dict, bag, topics: dict, leap, time_base: str) -> tuple[dict, int]:
    """``{sensor: seconds}`` in one time base (week of the first IMU stamp), each strictly increasing."""
    gps = {s: gps_ns(ns, leap) for s, (ns, _) in tables.items()}
    week = int(gps["imu"][0] // WEEK_NS)
    out = {}
    for sensor, g in gps.items():
        out[sensor] = seconds(g, time_base, week)
        check_increasing(out[sensor], bag, field=OPTIONS[sensor], what=f"time of {topics[sensor]!r} ({time_base})")
    return out, week


@quiet_numpy
def convert_rosbag(path, out, *, imu: str, gnss: str, odom: str | None = None, baro: str | None = None,
                   stamp: str = "header", time_base: str = "sow", leap: int | None = None, axes: str = "flu",
                   integration: str = "rect", sigma_m=None, temperature: float | None = None,
                   pressure_units: str = "Pa", typestore: str = "ros2_humble", lever_arm=(0.0, 0.0, 0.0),
                   static_s: float | None = None) -> dict:
    """Convert the topics of a ROS bag into a drive folder (module doc for the conventions).

    Args:
        path: the bag; out: the drive folder to write (atomically).
        imu, gnss, odom, baro: the topics (``odom`` and ``baro`` optional).
        stamp: ``"header"`` or ``"receive"``; time_base: ``"sow"`` or ``"gps"``; leap: GPS - UTC [s]
            (None: the table by date).
        axes: ``"flu"``, ``"frd"`` or a signed permutation ``"x,-y,-z"`` (FRD from the message axes).
        integration: ``"rect"`` or ``"trapezoid"`` (:func:`navjax.io.adapters.increments`).
        sigma_m: σN, σE, σD [m] for fixes whose covariance type is UNKNOWN.
        temperature: baro.txt temperature [K] (default the csv adapter's 293.15 K).
        pressure_units: of ``fluid_pressure`` (Pa by the message definition).
        typestore: rosbags typestore name for bags without definitions.
        lever_arm: GNSS antenna in body FRD [m]; static_s: the standstill at the start [s] (drive.toml).

    Returns:
        a summary dict: counts per topic and drops, and the drive reader's counts.
    """
    topics = {s: t for s, t in (("imu", imu), ("gnss", gnss), ("odom", odom), ("baro", baro)) if t is not None}
    if pressure_units not in PRESSURE_UNITS:
        raise NavjaxError(f"must be one of {tuple(PRESSURE_UNITS)}, got {pressure_units!r}", field="--pressure-units")
    spec = FRAMES.get(axes, axes)
    axes_matrix(spec, "--imu-axes")
    if sigma_m is not None and not min(sigma_m) > 0:
        raise NavjaxError("sigmas must be > 0", field="--gnss-sigma")
    if static_s is not None and not static_s >= 0:
        raise NavjaxError(f"must be >= 0, got {static_s!r}", field="--static-s")
    temperature = CSV_DEFAULTS["temperature"] if temperature is None else float(temperature)
    raw, types = read_bag(path, topics, typestore=typestore, stamp=stamp)
    if len(raw["imu"][0]) < 2:
        raise NavjaxError(f"topic {imu!r} has {len(raw['imu'][0])} message; need at least 2", path=path, field="--imu")
    t, week = _times(raw, path, topics, leap, time_base)
    for sensor in ("imu", "odom", "baro"):
        if sensor in raw:
            _check_finite(raw[sensor][1], sensor, path, topics[sensor])
    imu_t = imu_rows(t["imu"], raw["imu"][0], raw["imu"][1], spec, integration)
    gnss_t, gnss_counts = gnss_rows(t["gnss"], raw["gnss"][1], path, gnss, sigma_m)
    tables = {"gnss": gnss_t}
    if "odom" in raw:
        tables["odo"] = np.column_stack([t["odom"], raw["odom"][1][:, 0]])
    if "baro" in raw:
        p = raw["baro"][1][:, 0] * PRESSURE_UNITS[pressure_units]
        tables["baro"] = np.column_stack([t["baro"], p, np.full_like(p, temperature)])
    span = imu_span(imu_t[:, 0])
    counts = {"imu": {"topic": imu, "type": types["imu"], "messages": len(imu_t)},
              "gnss": {"topic": gnss, "type": types["gnss"], "messages": len(raw["gnss"][0]), **gnss_counts}}
    for sensor, key in (("gnss", "gnss"), ("odom", "odo"), ("baro", "baro")):
        if key in tables:
            tables[key], dropped = drop_outside(tables[key], span)
            counts.setdefault(sensor, {"topic": topics[sensor], "type": types[sensor],
                                       "messages": len(raw[sensor][0])})
            counts[sensor].update(dropped_outside_imu=dropped, written=len(tables[key]))
    if not len(tables["gnss"]):
        raise NavjaxError(f"no fix of {gnss!r} inside the IMU time span ({span[0]!r}, {span[1]!r}] s "
                          f"({time_base} time base, GPS week {week}): check --stamp", path=path, field="--gnss")
    source = _source(path, topics, types, counts, spec, axes, stamp, time_base, leap, week, integration,
                     pressure_units, temperature, sigma_m, lever_arm)
    config = {"imu": {"rate_hz": float(f"{1.0 / float(np.median(np.diff(imu_t[:, 0]))):.9g}")},
              "gnss": {"lever_arm_m": [float(x) for x in lever_arm]}, "source": source}
    if static_s is not None:
        config["alignment"] = {"static_s": float(static_s)}
    drive_counts = write_converted(out, path, imu=imu_t, config=config, **tables)
    return {"format": "rosbag", "out": str(out), "storage": source["storage"], "counts": counts,
            "drive_counts": drive_counts}


def _source(path, topics, types, counts, spec, axes, stamp, time_base, leap, week, integration,
            pressure_units, temperature, sigma_m, lever_arm) -> dict:
    """drive.toml ``[source]``: what was read and how it was converted."""
    frame = {"flu": " (ROS REP-103 FLU)", "frd": " (already FRD)"}.get(axes, "")
    source = {
        "format": "rosbag",
        "bag": str(path),
        "storage": storage(bag_path(path)),
        "topics": {s: f"{topics[s]} [{types[s]}]" for s in topics},
        "imu": f"rates to increments ({integration}) over (t[i-1], t[i]]; FRD x,y,z = message {spec}{frame}",
        "imu_axes": spec,
        "gnss": "lat lon [deg], altitude (WGS-84 ellipsoid); sN = sqrt(c[4]), sE = sqrt(c[0]), sD = sqrt(c[8]) "
                "of the ENU position_covariance"
                + (f"; {list(sigma_m)} m where its type is UNKNOWN" if sigma_m is not None else "")
                + "; NO_FIX (status < 0) dropped",
        "time": (f"{'header.stamp' if stamp == 'header' else 'bag receive time'} (UNIX) + leap seconds "
                 f"({'the table by UTC date' if leap is None else leap}); "
                 + (f"GPS seconds of week {week}" if time_base == "sow" else "GPS seconds since 1980-01-06")),
        "lever_arm": "given" if any(lever_arm) else "unknown: [0, 0, 0]",
        "counts": counts,
    }
    if "odom" in topics:
        source["odometer"] = f"{'twist.twist' if types['odom'].endswith('Odometry') else 'twist'}.linear.x [m/s]"
    if "baro" in topics:
        source["baro"] = f"fluid_pressure [{pressure_units}]; constant temperature {temperature:g} K"
    return source
