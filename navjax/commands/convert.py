"""``navjax convert FORMAT SRC --out DIR``: real formats into a drive folder (docs/formats.md).

Formats::

    navjax convert kingston SRC --out DIR [--msl-offset M] [--vel-sigma N,E,D] [--min-sats 4]
                                          [--integration rect|trapezoid]
                                          [--synthetic-baro [--baro-noise-m 0.5] [--baro-drift-m-per-h 1]
                                           [--baro-rw-m-per-sqrt-h 0] [--seed 0]]
    navjax convert nmea LOG --imu IMUFILE --out DIR [--date YYYY-MM-DD] [--leap-seconds N]
                                          [--uere-h 2.5] [--uere-v 2.5] [--vel-sigma 0.3] ...
    navjax convert csv FILE... --sensor imu|gnss|odo|baro --map FIELD=COL,... (one pair per FILE)
    navjax convert csv MAP.toml --out DIR
    navjax convert obgins IMUFILE --gnss GNSSFILE [--truth NAV] --out DIR [--odo-average N]
    navjax convert rosbag BAG --imu TOPIC --gnss TOPIC [--odom TOPIC] [--baro TOPIC] --out DIR
                                          [--imu-frame flu|frd | --imu-axes x,-y,-z] [--stamp header|receive]
                                          [--time-base sow|gps] [--leap-seconds N] [--gnss-sigma N,E,D]
                                          [--temperature K] [--typestore ros2_humble] [--static-s S]
      (BAG: a ROS 1 .bag file or a ROS 2 bag folder, sqlite3 or mcap; needs pip install 'navjax[ros]')

Each writes the folder atomically (nothing half-written on an interrupt or an error), records the
source, every conversion and the drop counts in ``drive.toml [source]``, prints a summary and,
with ``--report FILE``, writes it as JSON.  Bad input: one line ``navjax: error: ...``, exit 2.
"""

from __future__ import annotations

import argparse
import datetime as dt
import functools
import time
from pathlib import Path

from navjax.errors import NavjaxError

FORMATS = ("kingston", "nmea", "csv", "obgins", "rosbag")


def _vector(text: str, field: str) -> list[float]:
    from navjax.io.adapters import parse_vector

    return parse_vector(text, 3, field)


def _date(text: str | None):
    if text is None:
        return None
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise NavjaxError(f"must be a date YYYY-MM-DD, got {text!r}", field="--date") from None


def _one_source(fmt: str, src) -> Path:
    if len(src) != 1:
        raise NavjaxError(f"{fmt} takes one source, got {len(src)}", field="SRC")
    return src[0]


def _kingston(src, out, *, msl_offset=None, vel_sigma="0.1,0.1,0.15", min_sats=4, integration="rect",
              synthetic_baro=False, baro_noise_m=0.5, baro_drift_m_per_h=1.0, baro_rw_m_per_sqrt_h=0.0,
              seed=0) -> dict:
    from navjax.io.kingston import convert_kingston

    baro = None
    if synthetic_baro:
        baro = {"noise_m": baro_noise_m, "drift_m_per_h": baro_drift_m_per_h,
                "rw_m_per_sqrt_h": baro_rw_m_per_sqrt_h, "seed": seed}
    return convert_kingston(_one_source("kingston", src), out, msl_offset=msl_offset,
                            vel_sigma=_vector(vel_sigma, "--vel-sigma"), min_sats=min_sats,
                            integration=integration, baro=baro)


def _nmea(src, out, *, imu=None, date=None, leap_seconds=None, time_base="sow", uere_h=2.5, uere_v=2.5,
          vdop_ratio=1.5, vel_sigma=0.3, vel_sigma_down=1.0, min_sats=4, geoid_sep=0.0, velocity="auto",
          lever_arm="0,0,0", odo_average=1) -> dict:
    from navjax.io.nmea import convert_nmea

    return convert_nmea(_one_source("nmea", src), out, imu_path=imu, date=_date(date),
                        leap=leap_seconds, lever_arm=_vector(lever_arm, "--lever-arm"),
                        odo_average=odo_average, uere_h=uere_h, uere_v=uere_v,
                        vdop_ratio=vdop_ratio, vel_sigma=vel_sigma, vel_sigma_down=vel_sigma_down,
                        min_sats=min_sats, geoid_sep=geoid_sep, time_base=time_base,
                        velocity=velocity)


def _csv(src, out, *, sensor=None, map=None, delimiter=None, no_header=False, time_scale=None, time_offset=None,
         skip_nonfinite=False, imu_kind=None, angle_units=None, accel_units=None, imu_axes=None, latlon_units=None,
         gnss_sigma=None, gnss_vel_sigma=None, pressure_units=None, temperature_units=None, temperature=None,
         lever_arm="0,0,0") -> dict:
    from navjax.io import csvmap

    entries = []
    files = [p for p in src if p.suffix.lower() != ".toml"]
    for p in src:
        if p.suffix.lower() == ".toml":
            entries += csvmap.load_map_file(p)
    sensors, maps = sensor or [], map or []
    if len(sensors) != len(files) or len(maps) != len(files):
        raise NavjaxError(f"give one --sensor and one --map per CSV file ({len(files)} files, {len(sensors)} "
                          f"--sensor, {len(maps)} --map), or a TOML map file", field="--sensor")
    options = {"delimiter": delimiter, "header": not no_header, "time_scale": time_scale,
               "time_offset_s": time_offset, "skip_nonfinite": skip_nonfinite, "kind": imu_kind,
               "angle_units": angle_units, "accel_units": accel_units, "axes": imu_axes,
               "latlon_units": latlon_units, "pressure_units": pressure_units,
               "temperature_units": temperature_units, "temperature": temperature,
               "sigma_m": gnss_sigma, "vel_sigma_m_s": gnss_vel_sigma}
    options = {k: v for k, v in options.items() if v is not None}
    for path, name, spec in zip(files, sensors, maps):
        entries.append((path, name, csvmap.parse_map(spec, name), options))
    if not entries:
        raise NavjaxError("no CSV file given", field="SRC")
    return csvmap.convert_csv(entries, out, lever_arm=_vector(lever_arm, "--lever-arm"))


def _obgins(src, out, *, gnss=None, truth=None, odo_average=1, no_odo=False, lever_arm="0,0,0") -> dict:
    from navjax.io.obgins import convert_obgins

    if gnss is None:
        raise NavjaxError("OB_GINS conversion needs the GNSS file: give --gnss FILE", field="--gnss")
    return convert_obgins(_one_source("obgins", src), out, gnss_path=gnss, truth_path=truth,
                          odo_average=odo_average, lever_arm=_vector(lever_arm, "--lever-arm"),
                          odometer=not no_odo)


def _rosbag(src, out, *, imu, gnss, odom=None, baro=None, imu_frame="flu", imu_axes=None, stamp="header",
            time_base="sow", leap_seconds=None, integration="rect", gnss_sigma=None, temperature=None,
            pressure_units="Pa", typestore="ros2_humble", static_s=None, lever_arm="0,0,0") -> dict:
    from navjax.io.rosbag import convert_rosbag

    sigma = None if gnss_sigma is None else _vector(gnss_sigma, "--gnss-sigma")
    return convert_rosbag(_one_source("rosbag", src), out, imu=imu, gnss=gnss, odom=odom,
                          baro=baro, stamp=stamp, time_base=time_base, leap=leap_seconds,
                          axes=imu_axes if imu_axes is not None else imu_frame,
                          integration=integration, sigma_m=sigma, temperature=temperature,
                          pressure_units=pressure_units, typestore=typestore,
                          lever_arm=_vector(lever_arm, "--lever-arm"), static_s=static_s)


CONVERTERS = {"kingston": _kingston, "nmea": _nmea, "csv": _csv, "obgins": _obgins, "rosbag": _rosbag}


def cmd_convert(fmt: str, *, src, out: Path, report: Path | None = None, **options) -> int:
    """``navjax convert FMT SRC... --out DIR``: run one conversion (``options``: the format's own,
    the keyword arguments of its function in CONVERTERS); print a summary; write the JSON
    ``report`` if asked."""
    from navjax.commands.common import check_outputs
    from navjax.io.adapters import check_out

    check_outputs(files={"report": report}, folders={"out": out})
    check_out(out)  # replaced whole: only a drive folder may be there
    from navjax import timing

    start = time.perf_counter()
    with timing.stage("convert"):  # reading the sources, checking and writing the drive folder
        summary = CONVERTERS[fmt](src, out, **options)
    rep = {"command": "convert", **summary, "sources": [str(p) for p in src],
           "wall_s": time.perf_counter() - start}
    if report:
        from navjax.report import write_report

        write_report(report, rep, timing.current())
    print(_summary_line(rep))
    return 0


def _summary_line(r: dict) -> str:
    c = r["drive_counts"]
    parts = [f"wrote {r['out']} ({r['format']}): {c['imu']} IMU samples, {c['gnss']} GNSS fixes"]
    if c.get("odo"):
        parts.append(f"{c['odo']} odometer")
    if c.get("baro"):
        parts.append(f"{c['baro']} barometer" + (" (SYNTHESIZED)" if r["format"] == "kingston2008" else ""))
    if c.get("truth"):
        parts.append(f"{c['truth']} reference")
    k = r.get("counts", {})
    if r["format"] == "kingston2008":
        parts.append(f"dropped {k['gnss_dropped_few_satellites']} epochs with no_of_GPS < 4, "
                     f"{k['gnss_dropped_outside_imu']} outside the IMU span; MSL offset "
                     f"{r['msl_to_ellipsoid_offset_m']:.2f} m; standstill {r['static_s']} s")
    elif r["format"] == "nmea":
        parts.append(f"{k['lines']} lines: {k['checksum_failed']} bad checksums, {k['parse_failed']} unparseable, "
                     f"{k['not_nmea']} not NMEA, {k['bad_field']} bad fields skipped")
    elif r["format"] == "rosbag":
        def dropped(v):
            d = [f"{v[key]} {what}" for key, what in (("dropped_no_fix", "NO_FIX"),
                                                      ("dropped_outside_imu", "outside the IMU span")) if v.get(key)]
            return f" ({', '.join(d)} dropped)" if d else ""

        parts.append(f"{r['storage']}: " + "; ".join(f"{v['topic']} {v['messages']} messages{dropped(v)}"
                                                     for v in k.values()))
    return ", ".join(parts) + f" in {r['wall_s']:.1f} s"


def _common(p) -> None:
    p.add_argument("src", type=Path, nargs="+", metavar="SRC", help="source file or folder")
    p.add_argument("--out", type=Path, required=True, help="drive folder to write (replaced whole)")
    p.add_argument("--report", type=Path, help="JSON report")


def add_parser(sub) -> None:
    """Register ``convert`` (with one sub-parser per format) on an argparse subparsers object."""
    p = sub.add_parser("convert", help="convert Kingston .mat, NMEA, CSV, OB_GINS files or ROS bags into a "
                       "drive folder",
                       description="Convert real formats into a drive folder (written atomically; the source, "
                                   "conversions and drop counts go into drive.toml [source]).",
                       epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    fmt = p.add_subparsers(dest="format", required=True, metavar="FORMAT")

    k = fmt.add_parser("kingston", help="the Kingston 2008 downtown drive (.mat files)")
    _common(k)
    k.add_argument("--msl-offset", type=float, help="MSL - ellipsoidal height [m] (default: median BGP - INS)")
    k.add_argument("--vel-sigma", default="0.1,0.1,0.15", help="GPS velocity sigma N,E,D [m/s]")
    k.add_argument("--min-sats", type=int, default=4, help="drop epochs with fewer GPS satellites")
    k.add_argument("--integration", choices=["rect", "trapezoid"], default="rect",
                   help="rates to increments over (t[i-1], t[i]]: x[i] dt or the trapezoid rule")
    k.add_argument("--synthetic-baro", action="store_true",
                   help="write a baro.txt SYNTHESIZED from the reference height (this drive has no barometer)")
    k.add_argument("--baro-noise-m", type=float, default=0.5, help="white height noise of the synthetic baro [m]")
    k.add_argument("--baro-drift-m-per-h", type=float, default=1.0, help="linear weather drift [m/h]")
    k.add_argument("--baro-rw-m-per-sqrt-h", type=float, default=0.0, help="random-walk drift [m/sqrt(h)]")
    k.add_argument("--seed", type=int, default=0, help="seed of the synthetic baro noise")

    n = fmt.add_parser("nmea", help="an NMEA 0183 log (GGA/RMC/VTG/GSA) plus an IMU file")
    _common(n)
    n.add_argument("--imu", type=Path, help="IMU file: imu.txt format (7 columns) or OB_GINS (8, with odometer)")
    n.add_argument("--date", help="UTC date YYYY-MM-DD of the first fix if the log has no RMC/ZDA date")
    n.add_argument("--leap-seconds", type=int, help="GPS - UTC [s] (default: the table by date, 18 since 2017)")
    n.add_argument("--time-base", choices=["sow", "gps"], default="sow",
                   help="GPS seconds of week (default) or since 1980-01-06; must match the IMU file")
    n.add_argument("--uere-h", type=float, default=2.5, help="sigmaN = sigmaE = HDOP * this [m]")
    n.add_argument("--uere-v", type=float, default=2.5, help="sigmaD = VDOP * this [m]")
    n.add_argument("--vdop-ratio", type=float, default=1.5, help="VDOP = this * HDOP where there is no GSA")
    n.add_argument("--vel-sigma", type=float, default=0.3, help="horizontal velocity sigma [m/s]")
    n.add_argument("--vel-sigma-down", type=float, default=1.0, help="sigma of the vD = 0 assumption [m/s]")
    n.add_argument("--min-sats", type=int, default=4, help="drop fixes with fewer satellites")
    n.add_argument("--geoid-sep", type=float, default=0.0, help="geoid separation [m] where GGA has none")
    n.add_argument("--velocity", choices=["auto", "none"], default="auto", help="write velocity columns")
    n.add_argument("--lever-arm", default="0,0,0", help="GNSS antenna in body FRD x,y,z [m]")
    n.add_argument("--odo-average", type=int, default=1, help="OB_GINS IMU file: average the speed over N samples")

    c = fmt.add_parser("csv", help="plain CSV files with a column map (or a TOML map file)")
    _common(c)
    c.add_argument("--sensor", action="append", choices=["imu", "gnss", "odo", "baro"],
                   help="the sensor of each CSV file, in order")
    c.add_argument("--map", action="append", metavar="FIELD=COL,...",
                   help="column map of each CSV file, in order (imu: t gx gy gz ax ay az; gnss: t lat lon h "
                        "[sn se sd] [vn ve vd [svn sve svd]]; odo: t v; baro: t p [T])")
    c.add_argument("--delimiter", help="',' ';' '\\t' or 'whitespace' (default: guessed)")
    c.add_argument("--no-header", action="store_true", help="no header row: columns are numbered from 1")
    c.add_argument("--time-scale", type=float, help="seconds per time unit (default 1; 0.001 for ms)")
    c.add_argument("--time-offset", type=float, help="seconds added to every time (default 0)")
    c.add_argument("--skip-nonfinite", action="store_true", help="drop rows holding NaN/inf (default: error)")
    c.add_argument("--imu-kind", choices=["rate", "increment"], help="IMU columns are rates (default) or increments")
    c.add_argument("--angle-units", choices=["rad", "deg"], help="gyro columns in rad (default) or deg")
    c.add_argument("--accel-units", choices=["m/s2", "m/s", "g"], help="accelerometer in SI (default) or g")
    c.add_argument("--imu-axes", help="FRD x,y,z from the source axes, e.g. 'y,x,-z' (default x,y,z)")
    c.add_argument("--latlon-units", choices=["deg", "rad"], help="lat/lon in deg (default) or rad")
    c.add_argument("--gnss-sigma", help="constant position sigma N,E,D [m] if no sigma columns")
    c.add_argument("--gnss-vel-sigma", help="constant velocity sigma N,E,D [m/s] if no sigma columns")
    c.add_argument("--pressure-units", choices=["Pa", "hPa", "mbar", "kPa"], help="default Pa")
    c.add_argument("--temperature-units", choices=["K", "C"], help="default K")
    c.add_argument("--temperature", type=float, help="constant temperature [K] if no T column (default 293.15)")
    c.add_argument("--lever-arm", default="0,0,0", help="GNSS antenna in body FRD x,y,z [m]")

    o = fmt.add_parser("obgins", help="an OB_GINS IMU file (8th column: odometer speed) and its GNSS file")
    _common(o)
    o.add_argument("--gnss", type=Path, help="GNSS file: t lat lon h sN sE sD, or 13 columns in KF-GINS's order "
                   "t lat lon h vN vE vD sN sE sD sVN sVE sVD")
    o.add_argument("--truth", type=Path, help="reference .nav file (11 columns)")
    o.add_argument("--odo-average", type=int, default=1, help="average the odometer speed over N IMU samples")
    o.add_argument("--no-odo", action="store_true", help="ignore the 8th column")
    o.add_argument("--lever-arm", default="0,0,0", help="GNSS antenna in body FRD x,y,z [m]")

    r = fmt.add_parser("rosbag", help="a ROS 1 .bag or ROS 2 bag (sqlite3 .db3 or .mcap): Imu, NavSatFix, "
                       "TwistStamped/Odometry, FluidPressure topics (pip install 'navjax[ros]')")
    _common(r)
    r.add_argument("--imu", required=True, metavar="TOPIC", help="sensor_msgs/msg/Imu topic (rates)")
    r.add_argument("--gnss", required=True, metavar="TOPIC", help="sensor_msgs/msg/NavSatFix topic")
    r.add_argument("--odom", metavar="TOPIC", help="geometry_msgs/msg/TwistStamped or nav_msgs/msg/Odometry topic "
                   "(forward speed linear.x -> odo.txt)")
    r.add_argument("--baro", metavar="TOPIC", help="sensor_msgs/msg/FluidPressure topic -> baro.txt")
    r.add_argument("--imu-frame", choices=["flu", "frd"], default="flu",
                   help="the Imu message's body axes: ROS REP-103 FLU (default; FRD = x,-y,-z) or FRD")
    r.add_argument("--imu-axes", help="instead of --imu-frame: FRD x,y,z from the message axes, e.g. 'y,x,-z'")
    r.add_argument("--stamp", choices=["header", "receive"], default="header",
                   help="time of a message: header.stamp (default) or the bag's receive time")
    r.add_argument("--time-base", choices=["sow", "gps"], default="sow",
                   help="GPS seconds of week of the first IMU stamp (default) or since 1980-01-06")
    r.add_argument("--leap-seconds", type=int, help="GPS - UTC [s] (default: the table by date, 18 since 2017)")
    r.add_argument("--integration", choices=["rect", "trapezoid"], default="rect",
                   help="rates to increments over (t[i-1], t[i]]: x[i] dt or the trapezoid rule")
    r.add_argument("--gnss-sigma", help="position sigma N,E,D [m] for fixes whose covariance type is UNKNOWN")
    r.add_argument("--temperature", type=float, help="baro.txt temperature [K] (default 293.15)")
    r.add_argument("--pressure-units", choices=["Pa", "hPa", "mbar", "kPa"], default="Pa",
                   help="of fluid_pressure (Pa by the message definition)")
    r.add_argument("--typestore", default="ros2_humble",
                   help="rosbags typestore for bags without message definitions (default ros2_humble)")
    r.add_argument("--static-s", type=float, help="standstill at the start [s] (drive.toml [alignment])")
    r.add_argument("--lever-arm", default="0,0,0", help="GNSS antenna in body FRD x,y,z [m]")

    for name, q in zip(FORMATS, (k, n, c, o, r)):
        q.set_defaults(func=functools.partial(cmd_convert, name))


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser with only ``convert`` (for tests and scripts)."""
    parser = argparse.ArgumentParser(prog="navjax")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser
