"""ROS bags written with rosbags' own writers (ROS 1 and ROS 2, versions 8 and 9), read back.

The messages are built as rosbags message objects and serialized by rosbags, so the
reader's numpy decoding is checked against an independent serializer (and, per message,
against rosbags' deserializer).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from esekf.errors import LogError
from esekf.readers import ReadOptions, read_log
from esekf.readers.align import align_mag
from esekf.readers.bags import _decode_fixed, _decode_slow, read_bag

rosbags = pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

T0 = 1_700_000_000_123_456_789
STORES = {1: get_typestore(Stores.ROS1_NOETIC), 2: get_typestore(Stores.ROS2_HUMBLE)}


class _Msgs:
    """Builders for the message types, for one ROS version."""

    def __init__(self, ros: int) -> None:
        self.ros = ros
        self.ts = STORES[ros]
        self.T = self.ts.types

    def header(self, t_ns: int, frame: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if self.ros == 1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec(self, v):
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q_wxyz):
        w, x, y, z = (float(c) for c in q_wxyz)
        return self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def imu(self, t_ns, frame, gyr, acc):
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(t_ns, frame), orientation=self.quat([1, 0, 0, 0]),
            orientation_covariance=np.full(9, -1.0), angular_velocity=self.vec(gyr),
            angular_velocity_covariance=np.arange(9.0), linear_acceleration=self.vec(acc),
            linear_acceleration_covariance=np.arange(9.0) + 10,
        )

    def mag(self, t_ns, frame, field_t):
        return self.T["sensor_msgs/msg/MagneticField"](
            header=self.header(t_ns, frame), magnetic_field=self.vec(field_t),
            magnetic_field_covariance=np.zeros(9),
        )

    def truth(self, msgtype, t_ns, q_wxyz):
        h = self.header(t_ns, "world")
        T = self.T
        if msgtype == "geometry_msgs/msg/PoseStamped":
            return T[msgtype](header=h, pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0), orientation=self.quat(q_wxyz)))
        if msgtype == "geometry_msgs/msg/QuaternionStamped":
            return T[msgtype](header=h, quaternion=self.quat(q_wxyz))
        if msgtype == "geometry_msgs/msg/TransformStamped":
            return T[msgtype](header=h, child_frame_id="imu_link", transform=T["geometry_msgs/msg/Transform"](
                translation=self.vec([1, 2, 3]), rotation=self.quat(q_wxyz)))
        if msgtype == "nav_msgs/msg/Odometry":
            pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0), orientation=self.quat(q_wxyz)),
                covariance=np.zeros(36))
            twist = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                linear=self.vec([0, 0, 0]), angular=self.vec([0, 0, 0])), covariance=np.zeros(36))
            return T[msgtype](header=h, child_frame_id="imu_link", pose=pose, twist=twist)
        raise AssertionError(msgtype)

    def serialize(self, msg, msgtype) -> bytes:
        if self.ros == 1:
            return bytes(self.ts.serialize_ros1(msg, msgtype))
        return bytes(self.ts.serialize_cdr(msg, msgtype))


def _data(n: int = 600, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    t = T0 + k.astype(np.int64) * 2_500_000 + rng.integers(-2000, 2000, n)  # 400 Hz with jitter
    gyr = np.column_stack([0.4 * np.sin(k / 30), 0.2 * np.cos(k / 11), 0.1 * np.sin(k / 70)])
    acc = np.array([0.1, -0.2, 9.8]) + rng.normal(scale=0.05, size=(n, 3))
    m_idx = np.arange(3, n, 8)  # 50 Hz magnetometer, starting a little after the IMU
    t_mag = t[m_idx] - 700_000
    mag_t = (np.array([18.0, 4.0, -42.0]) + rng.normal(scale=0.3, size=(m_idx.size, 3))) * 1e-6
    g_idx = np.arange(0, n, 4)
    t_gt = t[g_idx] + 100_000
    q = rng.normal(size=(g_idx.size, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {"t": t, "gyr": gyr, "acc": acc, "t_mag": t_mag, "mag_t": mag_t, "t_gt": t_gt, "q": q}


def _write_bag(path: Path, ros: int, d: dict, *, version: int = 9,
               truth_type: str = "geometry_msgs/msg/PoseStamped", imu_topics=("/imu/data",),
               mag_topic: str | None = "/imu/mag", truth_topics=("/gt/pose",),
               frames=("imu_link",), log_offset_ns: int = 0, extra=None, mcap: bool = False) -> Path:
    b = _Msgs(ros)
    plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
    writer = Writer1(path) if ros == 1 else Writer2(path, version=version, storage_plugin=plugin)
    with writer as w:
        def conn(topic, msgtype):
            return w.add_connection(topic, msgtype, typestore=b.ts)
        events = []
        for topic in imu_topics:
            c = conn(topic, "sensor_msgs/msg/Imu")
            for i in range(d["t"].size):
                frame = frames[i % len(frames)]
                msg = b.imu(int(d["t"][i]), frame, d["gyr"][i], d["acc"][i])
                events.append((int(d["t"][i]) + log_offset_ns, c, b.serialize(msg, "sensor_msgs/msg/Imu")))
        if mag_topic:
            c = conn(mag_topic, "sensor_msgs/msg/MagneticField")
            for i in range(d["t_mag"].size):
                msg = b.mag(int(d["t_mag"][i]), "imu_link", d["mag_t"][i])
                raw = b.serialize(msg, "sensor_msgs/msg/MagneticField")
                events.append((int(d["t_mag"][i]) + log_offset_ns, c, raw))
        for topic in truth_topics:
            c = conn(topic, truth_type)
            for i in range(d["t_gt"].size):
                msg = b.truth(truth_type, int(d["t_gt"][i]), d["q"][i])
                events.append((int(d["t_gt"][i]) + log_offset_ns, c, b.serialize(msg, truth_type)))
        for topic, msgtype, raws in extra or ():
            c = conn(topic, msgtype)
            for i, raw in enumerate(raws):
                events.append((T0 + i, c, raw))
        for t, c, raw in sorted(events, key=lambda e: e[0]):
            w.write(c, t, raw)
    return path


def _expected_mag(d: dict) -> tuple[np.ndarray, np.ndarray]:
    """Latest magnetometer sample at or before each IMU stamp, by a plain loop."""
    n = d["t"].size
    mag_b = np.empty((n, 3))
    new = np.zeros(n, bool)
    last = -1
    for k in range(n):
        j = last
        while j + 1 < d["t_mag"].size and d["t_mag"][j + 1] <= d["t"][k]:
            j += 1
        new[k] = j > last
        last = j
        mag_b[k] = d["mag_t"][max(j, 0)] * 1e6
    return mag_b, new


def _bag_path(tmp_path: Path, kind: str) -> tuple[Path, Path, int, int]:
    """(path to write, path to read, ROS version, rosbag2 version) for each bag kind."""
    if kind == "ros1":
        return tmp_path / "run.bag", tmp_path / "run.bag", 1, 0
    if kind in ("ros2-v8", "ros2-v9"):
        return tmp_path / "run", tmp_path / "run", 2, int(kind[-1])
    if kind == "ros2-db3":
        return tmp_path / "run", tmp_path / "run" / "run.db3", 2, 9
    if kind == "ros2-mcap-folder":
        return tmp_path / "run", tmp_path / "run", 2, 9
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["ros1", "ros2-v8", "ros2-v9", "ros2-db3", "ros2-mcap-folder"])
def test_bag_round_trip(tmp_path: Path, kind: str) -> None:
    d = _data()
    write_to, read_from, ros, version = _bag_path(tmp_path, kind)
    _write_bag(write_to, ros, d, version=version, mcap=kind.endswith("mcap-folder"))
    for log in (read_bag(read_from), read_log(read_from)):
        assert np.array_equal(log.t_ns, d["t"])
        assert np.array_equal(log.gyr_b, d["gyr"])
        assert np.array_equal(log.acc_b, d["acc"])
        mag_b, new = _expected_mag(d)
        assert np.array_equal(log.mag_b, mag_b)
        assert np.array_equal(log.mag_new, new)
        assert log.truth is not None
        assert np.array_equal(log.truth.t_ns, d["t_gt"])
        np.testing.assert_allclose(log.truth.q_rb_wxyz, d["q"], rtol=0, atol=1e-15)
        assert log.truth.frame_id == "world"
        assert log.frame_id == "imu_link"
        assert log.topic == "/imu/data"
        assert log.provenance["mag_topic"] == "/imu/mag"
        assert log.provenance["format"] == ("ROS 1 bag" if ros == 1 else "ROS 2 bag")


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize("truth_type", [
    "geometry_msgs/msg/QuaternionStamped", "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry",
])
def test_other_ground_truth_types(tmp_path: Path, ros: int, truth_type: str) -> None:
    d = _data(200)
    path = _write_bag(tmp_path / ("b.bag" if ros == 1 else "b"), ros, d, truth_type=truth_type,
                      mag_topic=None)
    log = read_bag(path)
    assert log.mag_b is None
    assert np.array_equal(log.truth.t_ns, d["t_gt"])
    np.testing.assert_allclose(log.truth.q_rb_wxyz, d["q"], rtol=0, atol=1e-15)


@pytest.mark.parametrize("ros", [1, 2])
def test_numpy_decoding_equals_rosbags_deserializer(tmp_path: Path, ros: int) -> None:
    d = _data(64)
    # frame_id lengths that give every CDR padding
    frames = ("", "a", "ab", "abc", "imu", "imu_link", "imu_link7", "base_link/imu_sensor")
    path = _write_bag(tmp_path / ("f.bag" if ros == 1 else "f"), ros, d, frames=frames, mag_topic=None,
                      truth_topics=())
    with AnyReader([path]) as reader:
        raws = [bytes(raw) for _, _, raw in reader.messages()]
        fast = _decode_fixed(raws, "sensor_msgs/msg/Imu", ros == 2)
        slow = _decode_slow(reader, raws, "sensor_msgs/msg/Imu", str(path), "/imu/data")
    assert fast[2].all()  # every message fits the standard layout
    assert np.array_equal(fast[0], slow[0])
    assert np.array_equal(fast[1], slow[1])
    f = fast[1]  # orientation xyzw, its covariance, rate, covariance, acceleration, covariance
    assert np.array_equal(f[:, 0:4], np.tile([0.0, 0.0, 0.0, 1.0], (64, 1)))
    assert np.all(f[:, 4:13] == -1.0)
    assert np.array_equal(f[:, 13:16], d["gyr"])
    assert np.array_equal(f[:, 16:25], np.tile(np.arange(9.0), (64, 1)))
    assert np.array_equal(f[:, 25:28], d["acc"])
    assert np.array_equal(f[:, 28:37], np.tile(np.arange(9.0) + 10, (64, 1)))


def test_stamp_option_header_or_log_time(tmp_path: Path) -> None:
    d = _data(300)
    path = _write_bag(tmp_path / "s.bag", 1, d, log_offset_ns=40_000_000)
    assert np.array_equal(read_bag(path).t_ns, d["t"])
    log = read_bag(path, ReadOptions(stamp="log"))
    assert np.array_equal(log.t_ns, d["t"] + 40_000_000)
    assert np.array_equal(log.truth.t_ns, d["t_gt"] + 40_000_000)
    with pytest.raises(LogError, match="stamp must be 'header' or 'log'"):
        read_bag(path, ReadOptions(stamp="receive"))


def test_zero_header_stamps_point_to_log_time(tmp_path: Path) -> None:
    d = _data(100)
    d["t"] = np.zeros_like(d["t"])
    path = _write_bag(tmp_path / "z.bag", 1, d, mag_topic=None, truth_topics=())
    with pytest.raises(LogError, match=r"topic /imu/data: every header stamp is zero \(use the recorder's"):
        read_bag(path)


# -- topic choice -----------------------------------------------------------------------------

def test_several_imu_topics_are_listed(tmp_path: Path) -> None:
    d = _data(100)
    path = _write_bag(tmp_path / "two.bag", 1, d, imu_topics=("/imu/a", "/imu/b"))
    with pytest.raises(LogError, match=r"several IMU topics: /imu/a \(sensor_msgs/msg/Imu, 100 msgs\), "
                                       r"/imu/b \(sensor_msgs/msg/Imu, 100 msgs\); choose one "
                                       r"\(pass imu_topic="):
        read_bag(path)
    log = read_bag(path, ReadOptions(imu_topic="/imu/b"))
    assert log.topic == "/imu/b"
    assert np.array_equal(log.gyr_b, d["gyr"])


def test_missing_and_wrong_type_topics(tmp_path: Path) -> None:
    d = _data(100)
    path = _write_bag(tmp_path / "t.bag", 1, d)
    with pytest.raises(LogError, match=r"topic /nope: topic /nope is not in the bag; it has: /gt/pose "
                                       r"\(geometry_msgs/msg/PoseStamped, 25 msgs\)"):
        read_bag(path, ReadOptions(imu_topic="/nope"))
    with pytest.raises(LogError, match=r"topic /gt/pose: the topic holds geometry_msgs/msg/PoseStamped "
                                       r"messages, not sensor_msgs/msg/Imu"):
        read_bag(path, ReadOptions(imu_topic="/gt/pose"))
    with pytest.raises(LogError, match=r"topic /imu/data: the topic holds sensor_msgs/msg/Imu messages, "
                                       r"not sensor_msgs/msg/MagneticField"):
        read_bag(path, ReadOptions(mag_topic="/imu/data"))
    no_imu = _write_bag(tmp_path / "n.bag", 1, d, imu_topics=(), mag_topic=None)
    with pytest.raises(LogError, match=r"no sensor_msgs/msg/Imu topic in the bag; it has: /gt/pose"):
        read_bag(no_imu)


def test_truth_topic_choice(tmp_path: Path) -> None:
    d = _data(100)
    path = _write_bag(tmp_path / "g.bag", 1, d, truth_topics=("/gt/a", "/gt/b"))
    log = read_bag(path)
    assert log.truth is None and np.array_equal(log.t_ns, d["t"])
    (notice,) = log.remarks
    assert "ground truth not read: 2 topics look like references" in notice
    assert "/gt/a" in notice and "/gt/b" in notice and "--truth-topic" in notice
    assert read_bag(path, ReadOptions(truth_topic="")).truth is None
    assert read_bag(path, ReadOptions(truth_topic="/gt/b")).provenance["truth_topic"] == "/gt/b"
    assert read_bag(path, ReadOptions(truth_topic="", mag_topic="")).mag_b is None


# -- bad bags ---------------------------------------------------------------------------------

@pytest.mark.parametrize("keep", [0.3, 0.9])
def test_truncated_ros1_bag(tmp_path: Path, keep: float) -> None:
    whole = _write_bag(tmp_path / "w.bag", 1, _data(300)).read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(whole[: int(len(whole) * keep)])
    with pytest.raises(LogError, match=r"cut\.bag: cannot (open the bag|read the bag's messages)"):
        read_log(cut)


def test_truncated_db3(tmp_path: Path) -> None:
    _write_bag(tmp_path / "w", 2, _data(300))
    whole = (tmp_path / "w" / "w.db3").read_bytes()
    cut = tmp_path / "cut.db3"
    cut.write_bytes(whole[: len(whole) // 3])
    with pytest.raises(LogError, match=r"cut\.db3: cannot (open the bag|read the bag's messages)"):
        read_log(cut)


def test_not_a_bag_and_empty_bag(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"definitely not a bag" * 10)
    with pytest.raises(LogError, match=r"junk\.bag: not a ROS bag"):
        read_bag(junk)
    empty = tmp_path / "e.bag"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match=r"e\.bag: file is empty"):
        read_bag(empty)
    nothing = _write_bag(tmp_path / "none.bag", 1, _data(10), imu_topics=(), mag_topic=None, truth_topics=())
    with pytest.raises(LogError, match="no sensor_msgs/msg/Imu topic in the bag; it has: no topics"):
        read_bag(nothing)


def test_misnamed_ros1_bag_is_read_by_content(tmp_path: Path) -> None:
    d = _data(100)
    path = _write_bag(tmp_path / "x.bag", 1, d)
    other = path.rename(tmp_path / "recording.dat")
    assert np.array_equal(read_bag(other).gyr_b, d["gyr"])


def test_wrong_payload_for_the_type_is_reported(tmp_path: Path) -> None:
    d = _data(60)
    path = _write_bag(tmp_path / "w.bag", 1, d, mag_topic=None, truth_topics=(), imu_topics=(),
                      extra=[("/imu/data", "sensor_msgs/msg/Imu", [b"\x00" * 20] * 60)])
    with pytest.raises(LogError, match=r"topic /imu/data, sample index 0: cannot decode message"):
        read_bag(path)


def test_nan_magnetometer_refused_then_dropped(tmp_path: Path) -> None:
    d = _data(300)
    d["mag_t"][5] = np.nan
    path = _write_bag(tmp_path / "m.bag", 1, d)
    with pytest.raises(LogError, match=r"topic /imu/mag, sample index 5: magnetic field holds NaN"):
        read_bag(path)
    log = read_bag(path, ReadOptions(repair=True))
    assert any("magnetometer" in r.what and r.indices == (5,) for r in log.repairs)
    assert np.all(np.isfinite(log.mag_b))


def test_magnetometer_on_another_clock(tmp_path: Path) -> None:
    d = _data(200)
    d["t_mag"] = d["t_mag"] - T0  # stamps since boot, say
    path = _write_bag(tmp_path / "c.bag", 1, d)
    with pytest.raises(LogError, match=r"magnetometer stamps .* do not overlap the IMU's"):
        read_bag(path)


def test_imu_time_jump_is_refused(tmp_path: Path) -> None:
    d = _data(300)
    d["t"][150:] += 2_000_000_000
    path = _write_bag(tmp_path / "j.bag", 1, d, mag_topic=None, truth_topics=())
    with pytest.raises(LogError, match=r"topic /imu/data, sample index 150: timestamps jump"):
        read_bag(path)


# -- align_mag --------------------------------------------------------------------------------

def test_align_mag_against_a_loop() -> None:
    rng = np.random.default_rng(5)
    t_imu = np.cumsum(rng.integers(1, 10, 500))
    t_mag = np.sort(rng.choice(np.arange(-20, t_imu[-1] + 20), 120, replace=False))
    t_mag[10] = t_mag[11]  # equal stamps: the later sample wins
    mag = rng.normal(size=(120, 3))
    mag_b, new = align_mag(t_imu, t_mag, mag)
    last_used = -1
    for k, t in enumerate(t_imu):
        j = max(i for i in range(-1, 120) if i == -1 or t_mag[i] <= t)
        assert np.array_equal(mag_b[k], mag[max(j, 0)])
        assert new[k] == (j > last_used)
        last_used = max(last_used, j)


def test_align_mag_refuses_unsorted() -> None:
    with pytest.raises(LogError, match="sample index 2: magnetometer timestamps go backwards"):
        align_mag(np.arange(10), np.array([1, 3, 2]), np.zeros((3, 3)))


# -- the same data as a bag folder and as its bare .mcap ---------------------------------------

@pytest.mark.parametrize("scale,diagnosis", [(1e4, "looks like gauss"), (1e6, "looks like microtesla")])
def test_unit_check_of_the_magnetometer_is_the_same_for_folder_and_bare_mcap(
    tmp_path: Path, scale: float, diagnosis: str
) -> None:
    from esekf.log import LogPolicy

    d = _data(300)
    d["mag_t"] = d["mag_t"] * scale  # gauss (or microtesla) stored in a field that is in tesla
    folder = _write_bag(tmp_path / "run", 2, d, mcap=True)
    (bare,) = folder.glob("*.mcap")
    problems = set()
    for path in (folder, bare):
        with pytest.raises(LogError, match=diagnosis) as e:
            read_log(path)
        assert e.value.topic == "/imu/mag"
        problems.add(e.value.problem)
    assert len(problems) == 1
    # --no-unit-check: both read, the same values (tesla * 1e6, whatever the tesla were).
    lenient = ReadOptions(policy=LogPolicy(check_units=False))
    a, b = read_log(folder, lenient), read_log(bare, lenient)
    assert np.array_equal(a.t_ns, b.t_ns)
    assert np.array_equal(a.mag_new, b.mag_new)
    np.testing.assert_allclose(a.mag_b, b.mag_b, rtol=1e-15)
    np.testing.assert_allclose(a.mag_b, _expected_mag(d)[0], rtol=1e-15)


def test_imu_definition_without_covariances(tmp_path: Path) -> None:
    # A converter that strips the covariances writes a shorter sensor_msgs/msg/Imu definition
    # into the bag and messages serialized to it (here by rosbags' own serializer).
    from rosbags.typesys import get_types_from_msg

    imu = "sensor_msgs/msg/Imu"
    text = ("std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
            "geometry_msgs/Vector3 angular_velocity\ngeometry_msgs/Vector3 linear_acceleration\n")
    ts = get_typestore(Stores.EMPTY)
    ts.register({k: v for k, v in STORES[2].fielddefs.items() if k != imu})
    ts.register(get_types_from_msg(text, imu))
    T = ts.types
    d = _data(200)
    with Writer2(tmp_path / "nc", version=9) as w:
        c = w.add_connection("/imu", imu, typestore=ts)
        assert "covariance" not in c.msgdef.data
        for i in range(d["t"].size):
            tn = int(d["t"][i])
            g, a = d["gyr"][i], d["acc"][i]
            stamp = T["builtin_interfaces/msg/Time"](sec=tn // 10**9, nanosec=tn % 10**9)
            msg = T[imu](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="imu"),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                angular_velocity=T["geometry_msgs/msg/Vector3"](x=g[0], y=g[1], z=g[2]),
                linear_acceleration=T["geometry_msgs/msg/Vector3"](x=a[0], y=a[1], z=a[2]),
            )
            w.write(c, tn, bytes(ts.serialize_cdr(msg, imu)))
    log = read_log(tmp_path / "nc")
    assert np.array_equal(log.t_ns, d["t"])
    assert np.array_equal(log.gyr_b, d["gyr"]) and np.array_equal(log.acc_b, d["acc"])


@pytest.mark.parametrize("ros", [1, 2])
def test_wheel_odometry_is_not_taken_as_ground_truth(tmp_path: Path, ros: int) -> None:
    d = _data(200)
    path = _write_bag(tmp_path / ("o.bag" if ros == 1 else "o"), ros, d, truth_type="nav_msgs/msg/Odometry",
                      truth_topics=("/odom",))
    log = read_bag(path)
    assert np.array_equal(log.t_ns, d["t"]) and np.array_equal(log.gyr_b, d["gyr"])
    assert log.truth is None
    (notice,) = log.remarks
    assert notice.startswith("ground truth not read: /odom (nav_msgs/msg/Odometry)")
    assert "--truth-topic /odom" in notice
    named = read_bag(path, ReadOptions(truth_topic="/odom"))
    assert named.truth is not None and named.remarks == ()
    np.testing.assert_allclose(named.truth.q_rb_wxyz, d["q"], rtol=0, atol=1e-15)


def test_all_zero_ground_truth_in_a_bag_is_left_out(tmp_path: Path) -> None:
    d = _data(200)
    d["q"] = np.zeros_like(d["q"])
    path = _write_bag(tmp_path / "z.bag", 1, d, truth_topics=("/vicon/body",))
    log = read_bag(path)
    assert log.truth is None and np.array_equal(log.acc_b, d["acc"])
    assert "orientations are not unit quaternions (all zero)" in log.remarks[0]
    with pytest.raises(LogError, match="ground-truth orientation is not a unit quaternion"):
        read_bag(path, ReadOptions(truth_topic="/vicon/body"))


def test_info_gives_one_diagnosis_of_the_magnetometer_unit(tmp_path: Path) -> None:
    from cli_logs import run_cli

    d = _data(300)
    d["mag_t"] = d["mag_t"] * 1e4  # gauss in a field that is in tesla
    folder = _write_bag(tmp_path / "run", 2, d, mcap=True)
    (bare,) = folder.glob("*.mcap")
    for path in (folder, bare):
        r = run_cli(["info", path], cwd=tmp_path)
        assert r.returncode == 1
        (err,) = r.stderr.splitlines()
        assert "looks like gauss" in err
        (units,) = [ln for ln in r.stdout.splitlines() if ln.startswith("units")]
        assert "looks like gauss" in units and "nanotesla" not in units, units


def test_repair_mends_an_automatically_chosen_reference_as_the_mcap_reader_does(tmp_path: Path) -> None:
    # A plausible reference (by its name) with one repeated stamp and one non-unit row: in
    # doubt it is left out, and --repair mends it first (the repeat dropped, the row
    # unknown) and then takes it, in a bag as in the bare MCAP of the same recording.
    d = _data(400)
    d["t_gt"][50] = d["t_gt"][49]
    d["q"][80] *= 2.0
    folder = _write_bag(tmp_path / "run", 2, d, truth_topics=("/vicon/body",), mcap=True)
    bare = next(folder.glob("*.mcap"))
    for path in (folder, bare):
        strict = read_log(path)
        assert strict.truth is None, path
        assert strict.remarks and "ground truth not read: /vicon/body" in strict.remarks[0]
    bag, mcap = read_log(folder, repair=True), read_log(bare, repair=True)
    for log in (bag, mcap):
        assert log.truth is not None and log.remarks == ()
        keep = np.ones(d["t_gt"].size, bool)
        keep[50] = False
        assert np.array_equal(log.truth.t_ns, d["t_gt"][keep])
        expected = d["q"][keep].copy()
        expected[79] = np.nan  # row 80 of the file, after the dropped repeat
        np.testing.assert_allclose(log.truth.q_rb_wxyz, expected, rtol=0, atol=1e-15)
        said = [str(r) for r in log.repairs]
        assert any("marked 1 ground-truth sample(s) on /vicon/body unknown" in r for r in said), said
        assert any("dropped 1 ground-truth sample(s) on /vicon/body" in r for r in said), said
    assert [str(r) for r in bag.repairs] == [str(r) for r in mcap.repairs]
