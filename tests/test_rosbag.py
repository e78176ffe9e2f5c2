"""ROS bags into drive folders (navjax/io/rosbag.py, docs/formats.md).

A short simulated drive is written with rosbags' own writers as a ROS 1 bag, a ROS 2 sqlite3 bag
and a ROS 2 mcap bag (IMU as FLU rates, NavSatFix with an ENU covariance, Odometry or
TwistStamped, FluidPressure; UNIX stamps of GPS week 2300), converted back with
``navjax convert rosbag`` and compared with the tables it came from; a filter run on the converted
folder is compared with a run on the original.  Bad bags: one line naming the bag and the topic,
exit 2, nothing written.
"""

import navjax  # noqa: F401  (x64)

import json
import sys

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from navjax import cli as navcli
from navjax.io import read_drive, write_drive

NS = 1_000_000_000
WEEK = 2300  # 2024-02-04
LEAP = 18  # GPS - UTC since 2017
UNIX_GPS_EPOCH_S = 315964800  # 1980-01-06 in UNIX seconds
RECEIVE_LAG_NS = 2_500_000  # the bag's receive time is 2.5 ms after header.stamp
STATIC_S = 60.0
DURATION_S = 180.0
TOPICS = {"imu": "/imu/data", "gnss": "/gps/fix", "odom": "/odom", "baro": "/pressure"}
STORES = {"ros1": Stores.ROS1_NOETIC, "sqlite3": Stores.ROS2_HUMBLE, "mcap": Stores.ROS2_HUMBLE}


def _stamp_ns(t_sow: np.ndarray) -> np.ndarray:
    """UNIX nanoseconds of GPS seconds of week ``WEEK`` (whole nanoseconds, as a bag holds them)."""
    return np.round(np.asarray(t_sow) * NS).astype(np.int64) + (UNIX_GPS_EPOCH_S + WEEK * 604800 - LEAP) * NS


def _tables(folder) -> dict:
    """The simulated folder's tables; gnss as 7 columns with sigma E != sigma N (the ENU swap shows)."""
    load = lambda name: np.loadtxt(folder.path / name, ndmin=2)  # noqa: E731
    gnss13 = load("gnss.txt")
    sig = gnss13[:, 7:10] * np.array([1.0, 1.25, 1.0])
    gnss = np.column_stack([gnss13[:, :4], sig])
    return {"imu": load("imu.txt"), "gnss": gnss, "odo": load("odo.txt"), "baro": load("baro.txt")}


def _rates(imu: np.ndarray) -> np.ndarray:
    """Rates (n, 6) in FLU whose integral over the bag's nanosecond intervals is the FRD increments."""
    d = np.diff(_stamp_ns(imu[:, 0])) / NS
    dt = np.concatenate([d[:1], d])[:, None]
    flu = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    return imu[:, 1:7] / dt * flu


# ------------------------------------------------------------------------------ writing bags


class _Msgs:
    """Message objects of one typestore (ROS 1 headers have a ``seq``)."""

    def __init__(self, store):
        self.store, self.T = store, store.types

    def header(self, ns: int, frame: str):
        T = self.T
        stamp = T["builtin_interfaces/msg/Time"](sec=int(ns // NS), nanosec=int(ns % NS))
        if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec(self, x, y, z):
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def imu(self, ns, r):
        T, z9 = self.T, np.zeros(9)
        q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        return T["sensor_msgs/msg/Imu"](header=self.header(ns, "base_link"), orientation=q,
                                        orientation_covariance=np.r_[-1.0, np.zeros(8)],
                                        angular_velocity=self.vec(*r[:3]), angular_velocity_covariance=z9,
                                        linear_acceleration=self.vec(*r[3:6]), linear_acceleration_covariance=z9)

    def fix(self, ns, lat, lon, h, sig_ned, status=0, cov_type=2):
        T = self.T
        cov = np.zeros(9)
        cov[[0, 4, 8]] = np.asarray(sig_ned)[[1, 0, 2]] ** 2  # ENU: E, N, U
        st = T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
        return T["sensor_msgs/msg/NavSatFix"](header=self.header(ns, "gps"), status=st, latitude=float(lat),
                                              longitude=float(lon), altitude=float(h), position_covariance=cov,
                                              position_covariance_type=cov_type)

    def odometry(self, ns, v):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                                         w=1.0))
        twist = T["geometry_msgs/msg/Twist"](linear=self.vec(v, 0, 0), angular=self.vec(0, 0, 0))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(ns, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))

    def twist(self, ns, v):
        T = self.T
        twist = T["geometry_msgs/msg/Twist"](linear=self.vec(v, 0, 0), angular=self.vec(0, 0, 0))
        return T["geometry_msgs/msg/TwistStamped"](header=self.header(ns, "base_link"), twist=twist)

    def pressure(self, ns, p):
        return self.T["sensor_msgs/msg/FluidPressure"](header=self.header(ns, "baro"), fluid_pressure=float(p),
                                                       variance=0.0)


def _messages(kind: str, tables: dict, *, nofix_after=(), imu_edit=None, cov_type=2):
    """``[(topic, msgtype, receive ns, message)]`` of the tables, sorted by receive time.

    ``nofix_after``: GNSS rows after which a NO_FIX message (NaN position) half a second later is
    added; ``imu_edit(k, ns, rates) -> (ns, rates)`` changes IMU message ``k``.
    """
    m = _Msgs(get_typestore(STORES[kind]))
    out = []
    imu, rates = tables["imu"], _rates(tables["imu"])
    for k, (ns, r) in enumerate(zip(_stamp_ns(imu[:, 0]), rates)):
        ns_msg, r = (ns, r) if imu_edit is None else imu_edit(k, ns, r.copy())
        out.append((TOPICS["imu"], "sensor_msgs/msg/Imu", int(ns) + RECEIVE_LAG_NS, m.imu(int(ns_msg), r)))
    g = tables["gnss"]
    for k, (ns, row) in enumerate(zip(_stamp_ns(g[:, 0]), g)):
        out.append((TOPICS["gnss"], "sensor_msgs/msg/NavSatFix", int(ns) + RECEIVE_LAG_NS,
                    m.fix(int(ns), *row[1:4], row[4:7], cov_type=cov_type)))
        if k in nofix_after:
            ns2 = int(ns) + NS // 2
            out.append((TOPICS["gnss"], "sensor_msgs/msg/NavSatFix", ns2 + RECEIVE_LAG_NS,
                        m.fix(ns2, np.nan, np.nan, np.nan, [0.0, 0.0, 0.0], status=-1, cov_type=0)))
    odo_type = "nav_msgs/msg/Odometry" if kind == "ros1" else "geometry_msgs/msg/TwistStamped"
    for ns, (_, v) in zip(_stamp_ns(tables["odo"][:, 0]), tables["odo"]):
        msg = m.odometry(int(ns), v) if kind == "ros1" else m.twist(int(ns), v)
        out.append((TOPICS["odom"], odo_type, int(ns) + RECEIVE_LAG_NS, msg))
    for ns, (_, p, _) in zip(_stamp_ns(tables["baro"][:, 0]), tables["baro"]):
        out.append((TOPICS["baro"], "sensor_msgs/msg/FluidPressure", int(ns) + RECEIVE_LAG_NS, m.pressure(int(ns), p)))
    out.sort(key=lambda x: x[2])
    return out


def write_bag(path, kind: str, messages, empty_topics=()):
    """A bag of ``kind`` (ros1, sqlite3, mcap) written with rosbags' writers; returns the path."""
    store = get_typestore(STORES[kind])
    if kind == "ros1":
        path = path.with_suffix(".bag")
        writer, serialize = Writer1(path), store.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer2(path, version=9, storage_plugin=plugin), store.serialize_cdr
    with writer:
        conns = {}
        for topic, msgtype in empty_topics:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype, ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], ns, serialize(msg, msgtype))
    return path


def convert(bag, out, *extra, topics=TOPICS):
    argv = ["convert", "rosbag", str(bag), "--out", str(out), "--imu", topics["imu"], "--gnss", topics["gnss"]]
    for key in ("odom", "baro"):
        if topics.get(key):
            argv += [f"--{key}", topics[key]]
    return navcli.main(argv + list(extra))


# ------------------------------------------------------------------------------ round trip


@pytest.fixture(scope="module")
def drive(simulated_folder):
    """A 3-minute campus drive with the paper sensors: its bags carry no GNSS velocity (a
    NavSatFix has none), so the start-up takes the heading from a fitted track of fixes."""
    folder = simulated_folder(DURATION_S, 3)
    return folder, _tables(folder)


@pytest.fixture(scope="module")
def expected(drive, tmp_path_factory):
    """The original tables as a drive folder (7-column gnss, no truth), as the bag would give it."""
    folder, tables = drive
    path = tmp_path_factory.mktemp("expected") / "drive"
    config = {"gnss": {"lever_arm_m": folder.config["gnss"]["lever_arm_m"]}, "alignment": {"static_s": STATIC_S}}
    write_drive(path, config=config, **tables)
    return read_drive(path)


NOFIX_AFTER = (10, 50, 90)


@pytest.fixture(scope="module")
def converted(drive, tmp_path_factory):
    """The drive through each kind of bag and back: ``{kind: (folder, report)}``."""
    _, tables = drive
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for kind in STORES:
        bag = write_bag(root / kind, kind, _messages(kind, tables, nofix_after=NOFIX_AFTER))
        report = root / f"{kind}.json"
        assert convert(bag, root / f"{kind}_drive", "--static-s", str(STATIC_S), "--report", str(report)) == 0
        out[kind] = (read_drive(root / f"{kind}_drive"), json.loads(report.read_text()))
    return out


# Tolerances.  The bag holds whole nanoseconds: a time comes back within 0.5 ns of its float64
# original (plus the float64 spacing of seconds of week, 1.2e-10 s): atol 1e-9 s.  The IMU rates
# were made as increment / dt with dt from those nanosecond stamps, and the adapter multiplies by dt
# again, its dt the difference of float64 seconds since the first stamp (spacing 2.8e-14 s over
# 180 s, against 0.02 s): rate*dt returns the increment to about 1e-12 (measured 9e-13), rtol 1e-11.
# Everything else is copied as float64 (the FLU -> FRD sign flips and sqrt(sigma^2) are exact).
T_ATOL = 1e-9
IMU_RTOL = 1e-11


@pytest.mark.parametrize("kind", list(STORES))
def test_bag_round_trip_gives_the_original_tables(kind, drive, converted):
    _, tables = drive
    folder, report = converted[kind]
    p = folder.path
    imu, gnss = np.loadtxt(p / "imu.txt"), np.loadtxt(p / "gnss.txt")
    odo, baro = np.loadtxt(p / "odo.txt"), np.loadtxt(p / "baro.txt")
    np.testing.assert_allclose(imu[:, 0], tables["imu"][:, 0], rtol=0, atol=T_ATOL)
    np.testing.assert_allclose(imu[:, 1:], tables["imu"][:, 1:], rtol=IMU_RTOL, atol=0)
    assert gnss.shape == tables["gnss"].shape  # 7 columns; the NO_FIX messages dropped
    np.testing.assert_allclose(gnss[:, 0], tables["gnss"][:, 0], rtol=0, atol=T_ATOL)
    np.testing.assert_array_equal(gnss[:, 1:], tables["gnss"][:, 1:])
    for got, want in ((odo, tables["odo"]), (baro, tables["baro"])):
        np.testing.assert_allclose(got[:, 0], want[:, 0], rtol=0, atol=T_ATOL)
        np.testing.assert_array_equal(got[:, 1:], want[:, 1:])
    c = report["counts"]
    assert c["gnss"]["messages"] == len(tables["gnss"]) + len(NOFIX_AFTER)
    assert c["gnss"]["dropped_no_fix"] == len(NOFIX_AFTER) and c["gnss"]["sigma_given"] == 0
    assert c["imu"]["messages"] == len(tables["imu"]) and c["odom"]["messages"] == len(tables["odo"])
    assert report["storage"] == {"ros1": "ros1", "sqlite3": "ros2 sqlite3", "mcap": "ros2 mcap"}[kind]
    source = folder.config["source"]
    assert source["imu_axes"] == "x,-y,-z" and "FLU" in source["imu"] and f"week {WEEK}" in source["time"]
    assert folder.config["alignment"]["static_s"] == STATIC_S
    assert folder.counts == read_drive(p).counts


def test_filter_on_the_converted_drive_matches_the_original(drive, expected, converted):
    """The same run (all sensors, a 30-s outage while driving) on both folders.  The inputs differ
    by the rounding above (increments 1e-12 relative, times 1e-13 s); the filter carries such
    differences through as differences of the same relative order (measured: 1e-12 m in height,
    2e-13 m/s, 1e-13 in the log-likelihood), so the bounds below are 1000x that: anything the
    conversion got wrong (an axis, a sigma, a stamp, a dropped message) moves them by far more."""
    folder, _ = converted["ros1"]
    t0 = float(expected.drive.t[0])
    outage = [(t0 + 120.0, t0 + 150.0)]
    a = navjax.run(expected, "paper", "full", outages=outage)
    b = navjax.run(folder, "paper", "full", outages=outage)
    assert a.trajectory.t.shape == b.trajectory.t.shape
    np.testing.assert_allclose(b.trajectory.t, a.trajectory.t, rtol=0, atol=T_ATOL)
    np.testing.assert_allclose(b.trajectory.lla[:, :2], a.trajectory.lla[:, :2], rtol=0, atol=1e-15)  # 6 nm
    np.testing.assert_allclose(b.trajectory.lla[:, 2], a.trajectory.lla[:, 2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.trajectory.v_n, a.trajectory.v_n, rtol=0, atol=1e-10)
    (oa,), (ob,) = a.outages, b.outages
    assert oa["valid"] and ob["valid"] and oa["horizontal_error_m"] > 0.1  # an outage with drift to compare
    for key, value in oa.items():
        if isinstance(value, float):
            assert ob[key] == pytest.approx(value, rel=0, abs=1e-9), key
    assert b.summary["log_likelihood"] == pytest.approx(a.summary["log_likelihood"], rel=1e-11)


def test_receive_time_gps_base_and_frame_options(drive, tmp_path):
    _, tables = drive
    small = {k: v[v[:, 0] <= 10.0] for k, v in tables.items()}
    bag = write_bag(tmp_path / "b", "mcap", _messages("mcap", small))
    out = tmp_path / "d"
    assert convert(bag, out, "--stamp", "receive", "--time-base", "gps", "--imu-frame", "frd") == 0
    imu = np.loadtxt(out / "imu.txt")
    want = small["imu"][:, 0] + WEEK * 604800.0 + RECEIVE_LAG_NS / NS
    np.testing.assert_allclose(imu[:, 0], want, rtol=0, atol=1e-6)  # 1.4e9 s: float64 spacing 2.4e-7 s
    # --imu-frame frd keeps the FLU signs of the message: y and z come back negated
    flip = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    np.testing.assert_allclose(imu[:, 1:] * flip, small["imu"][:, 1:], rtol=1e-6)
    assert "week" not in read_drive(out).config["source"]["time"]
    # a wrong leap second count shifts every time by the difference: the first IMU stamp (0.02 s of
    # week 2300) moves into week 2299, whose seconds of week the whole drive then takes
    out2 = tmp_path / "d2"
    assert convert(bag, out2, "--leap-seconds", "17") == 0
    want = small["imu"][:, 0] - 1.0 + 604800.0
    np.testing.assert_allclose(np.loadtxt(out2 / "imu.txt")[:, 0], want, rtol=0, atol=T_ATOL)
    assert "week 2299" in read_drive(out2).config["source"]["time"]


# ------------------------------------------------------------------------------ bad bags


@pytest.fixture(scope="module")
def small(drive):
    _, tables = drive
    return {k: v[v[:, 0] <= 8.0] for k, v in tables.items()}


def _fails(capsys, bag, out, *extra, topics=TOPICS) -> str:
    assert convert(bag, out, *extra, topics=topics) == 2
    err = capsys.readouterr().err
    assert err.startswith("navjax: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists() and not list(out.parent.glob(f"*{out.name}.convert*"))
    return err.strip()


def test_missing_topic_lists_the_bags_topics(small, tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "ros1", _messages("ros1", small))
    err = _fails(capsys, bag, tmp_path / "d", topics={**TOPICS, "gnss": "/fix"})
    assert err == (f"navjax: error: {bag} field '--gnss': no topic '/fix' in the bag (its topics: /gps/fix "
                   "[sensor_msgs/msg/NavSatFix], /imu/data [sensor_msgs/msg/Imu], /odom [nav_msgs/msg/Odometry], "
                   "/pressure [sensor_msgs/msg/FluidPressure])")


def test_wrong_message_type(small, tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "sqlite3", _messages("sqlite3", small))
    err = _fails(capsys, bag, tmp_path / "d", topics={**TOPICS, "baro": "/imu/data"})
    assert err == (f"navjax: error: {bag} field '--baro': topic '/imu/data' has type sensor_msgs/msg/Imu; --baro "
                   "needs sensor_msgs/msg/FluidPressure")


def test_topic_without_messages(small, tmp_path, capsys):
    msgs = [m for m in _messages("mcap", small) if m[0] != TOPICS["odom"]]
    bag = write_bag(tmp_path / "b", "mcap", msgs, empty_topics=[(TOPICS["odom"], "geometry_msgs/msg/TwistStamped")])
    err = _fails(capsys, bag, tmp_path / "d")
    assert err == f"navjax: error: {bag} field '--odom': topic '/odom' has no messages"


@pytest.mark.parametrize("kind", ["ros1", "mcap", "sqlite3"])
def test_truncated_or_garbage_bag(small, tmp_path, capsys, kind):
    bag = write_bag(tmp_path / "b", kind, _messages(kind, small))
    data = bag if kind == "ros1" else next(bag.glob("*.mcap" if kind == "mcap" else "*.db3"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    err = _fails(capsys, bag, tmp_path / "d")
    assert err.startswith(f"navjax: error: {bag}") and "cannot read the bag" in err
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(bytes(range(256)) * 8)
    err = _fails(capsys, garbage, tmp_path / "d")
    assert err.startswith(f"navjax: error: {garbage}: cannot read the bag (")


def test_non_finite_value_names_the_message(small, tmp_path, capsys):
    def nan_at_7(k, ns, r):
        if k == 7:
            r[1] = np.nan
        return ns, r

    bag = write_bag(tmp_path / "b", "ros1", _messages("ros1", small, imu_edit=nan_at_7))
    err = _fails(capsys, bag, tmp_path / "d")
    assert err == (f"navjax: error: {bag} field '--imu': non-finite angular_velocity.y nan at message index 7 "
                   "of '/imu/data'")


def test_non_increasing_stamps_name_the_message(small, tmp_path, capsys):
    t = small["imu"][:, 0]

    def repeat_4(k, ns, r):
        return (ns - (_stamp_ns(t[5:6])[0] - _stamp_ns(t[4:5])[0]) if k == 5 else ns), r

    bag = write_bag(tmp_path / "b", "sqlite3", _messages("sqlite3", small, imu_edit=repeat_4))
    err = _fails(capsys, bag, tmp_path / "d")
    t4 = float(np.round(t[4] * NS) / NS)
    assert err == (f"navjax: error: {bag} field '--imu': time of '/imu/data' (sow) {t4!r} is not after the "
                   f"previous {t4!r} (duplicate time) at index 5")


def test_unknown_covariance_needs_gnss_sigma(small, tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "mcap", _messages("mcap", small, cov_type=0))
    err = _fails(capsys, bag, tmp_path / "d")
    assert err == (f"navjax: error: {bag} field '--gnss': position_covariance_type is UNKNOWN (0) at message "
                   "index 0 of '/gps/fix': give --gnss-sigma N,E,D [m]")
    out = tmp_path / "d"
    assert convert(bag, out, "--gnss-sigma", "2,3,5", "--report", str(tmp_path / "r.json")) == 0
    gnss = np.loadtxt(out / "gnss.txt")
    np.testing.assert_array_equal(gnss[:, 4:7], np.tile([2.0, 3.0, 5.0], (len(gnss), 1)))
    assert json.loads((tmp_path / "r.json").read_text())["counts"]["gnss"]["sigma_given"] == len(gnss)


def test_bad_paths_and_options(small, tmp_path, capsys):
    bag = write_bag(tmp_path / "b", "sqlite3", _messages("sqlite3", small))
    err = _fails(capsys, bag, tmp_path / "d", "--typestore", "ros2_humbel")
    assert err.startswith("navjax: error: field '--typestore': unknown typestore 'ros2_humbel' (known: latest, ")
    db3 = next(bag.glob("*.db3"))  # the file inside the bag folder stands for the folder
    assert convert(db3, tmp_path / "d") == 0 and read_drive(tmp_path / "d").counts["imu"] == len(small["imu"])
    (bag / "metadata.yaml").unlink()
    err = _fails(capsys, bag, tmp_path / "e")
    assert err == f"navjax: error: {bag}: a folder that is not a ROS 2 bag (no metadata.yaml)"
    err = _fails(capsys, db3, tmp_path / "e")
    assert err == f"navjax: error: {db3}: a ROS 2 bag is a folder with metadata.yaml; this file has none beside it"


def test_without_rosbags_the_error_says_how_to_install(small, tmp_path, capsys, monkeypatch):
    bag = write_bag(tmp_path / "b", "ros1", _messages("ros1", small))
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # import fails as if not installed
    err = _fails(capsys, bag, tmp_path / "d")
    assert err == "navjax: error: field 'rosbag': reading ROS bags needs the rosbags package: pip install 'navjax[ros]'"
