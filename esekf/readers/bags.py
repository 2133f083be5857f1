"""Reader for ROS bags through rosbags: ROS 1 ``.bag``, ROS 2 ``.db3`` and bag folders.

IMU from ``sensor_msgs/Imu``; magnetometer from ``sensor_msgs/MagneticField`` (tesla,
converted to microtesla and put on the IMU timeline by :func:`esekf.readers.align.align_mag`);
ground truth from ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
``QuaternionStamped``, ``TransformStamped`` or ``nav_msgs/Odometry`` (the orientation of the
child/body frame in the header's frame, taken as sensor-to-reference). The IMU and
magnetometer topics are detected when there is exactly one candidate; ground truth, being
optional, only from a topic that is plausibly a reference (:mod:`esekf.readers.reference`),
else the IMU is read without it and a notice says why. ``truth_topic=""`` (or
``mag_topic=""``) means none.
Stamps are the header's or the recorder's log time, by ``ReadOptions.stamp``.

Messages of the types read here are decoded with numpy by the project's one fixed-layout
decoder (:mod:`esekf.readers.cdr_imu`, the MCAP reader's too), from the type's standard
definition; messages that do not fit that layout (another definition in the bag) go
through rosbags' deserializer.
The orientation topics can also be read as aiding streams (:func:`read_bag_aids`).
"""

from __future__ import annotations

import tempfile
from contextlib import ExitStack
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from esekf.aid import AidStream
from esekf.errors import LogError, Repair
from esekf.log import ImuLog, make_log
from esekf.readers import ReadOptions
from esekf.readers.align import align_mag
from esekf.readers.cdr_imu import FixedLayout, decode_fixed, flatten_ros1, flatten_ros2
from esekf.readers.reference import (
    Candidate,
    TruthPick,
    chosen_truth,
    ground_truth,
    not_used,
    pick_truth,
)
from esekf.validate import MAG_UNIT_TESLA, check_tesla, find_bad_stamps

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

__all__ = ["IMU_TYPE", "MAG_TYPE", "TRUTH_TYPES", "bag_aid_candidates", "read_bag", "read_bag_aids"]

IMU_TYPE = "sensor_msgs/msg/Imu"
MAG_TYPE = "sensor_msgs/msg/MagneticField"
TRUTH_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/QuaternionStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
# float64 fields after the header, for the types decoded with numpy.
_N_FLOATS = {
    IMU_TYPE: 4 + 9 + 3 + 9 + 3 + 9,
    MAG_TYPE: 3 + 9,
    "geometry_msgs/msg/PoseStamped": 3 + 4,
    "geometry_msgs/msg/PoseWithCovarianceStamped": 3 + 4 + 36,
    "geometry_msgs/msg/QuaternionStamped": 4,
}
# Types with a string after the header: only the orientation is read (as x, y, z, w).
_ORIENTATION_ONLY = {
    "geometry_msgs/msg/TransformStamped": "transform.rotation",
    "nav_msgs/msg/Odometry": "pose.pose.orientation",
}
ROS1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3"


@dataclass
class _Topic:
    name: str
    msgtype: str | None
    count: int
    connections: list[object]


def read_bag(path: str | Path, options: ReadOptions | None = None) -> ImuLog:
    """Read a ROS 1 or ROS 2 bag into a validated :class:`ImuLog`."""
    path = Path(path)
    options = options or ReadOptions()
    src = str(path)
    if options.stamp not in ("header", "log"):
        raise LogError(f"stamp must be 'header' or 'log', got {options.stamp!r}", path=src)
    with ExitStack() as stack:
        reader, is_ros1, topics = _open(path, stack)
        imu = _choose(topics, options.imu_topic, (IMU_TYPE,), "IMU", src, required=True)
        mag = _choose(topics, options.mag_topic, (MAG_TYPE,), "magnetometer", src)
        pick: TruthPick | None = None
        if options.truth_topic is None:
            truth, pick = _auto_truth(reader, topics)
        else:
            truth = _choose(topics, options.truth_topic, TRUTH_TYPES, "ground-truth", src)
        assert imu is not None
        wanted = [t for t in (imu, mag, truth) if t is not None]

        raws, log_ns = _messages(reader, wanted, src)

        ros2 = not is_ros1
        decoded = {}
        truth_doubt = None
        for t in wanted:
            try:
                if not raws[t.name]:
                    raise LogError("the topic holds no messages", path=src, topic=t.name)
                assert t.msgtype is not None
                decoded[t.name] = _decode(reader, raws[t.name], t.msgtype, ros2, src, t.name)
            except LogError as e:
                if t is not truth or pick is None:
                    raise
                truth_doubt = e.problem  # ground truth is optional: an automatic pick is let go
        frame_id = _frame_id(reader, raws[imu.name][0], IMU_TYPE, src, imu.name)
        truth_frame = ""
        if truth is not None and truth_doubt is None:
            try:
                truth_frame = _frame_id(reader, raws[truth.name][0], truth.msgtype, src, truth.name)
            except LogError as e:
                if pick is None:
                    raise
                truth_doubt = e.problem

    def stamps(topic: _Topic) -> np.ndarray:
        if options.stamp == "log":
            return np.asarray(log_ns[topic.name], dtype=np.int64)
        t = decoded[topic.name][0]
        if not t.any():
            raise LogError("every header stamp is zero", path=src, topic=topic.name,
                           hint="use the recorder's log time: --stamp log")
        return t

    t_imu = stamps(imu)
    f = decoded[imu.name][1]
    gyr, acc = f[:, 13:16], f[:, 25:28]
    repairs: list[Repair] = []

    mag_b = mag_new = None
    if mag is not None:
        t_mag = stamps(mag)
        if options.policy.check_units and options.mag_unit is None:
            check_tesla(decoded[mag.name][1][:, 0:3], path=src, topic=mag.name)
        m_ut = decoded[mag.name][1][:, 0:3] * 1e6  # tesla -> microtesla
        t_mag, m_ut = _clean_mag(t_mag, m_ut, options.repair, repairs, src, mag.name)
        if t_mag[-1] < t_imu.min() or t_mag[0] > t_imu.max():
            raise LogError(
                f"magnetometer stamps ({t_mag[0]} .. {t_mag[-1]} ns) do not overlap the IMU's "
                f"({t_imu.min()} .. {t_imu.max()} ns)", path=src, topic=mag.name,
                hint="the topics use different clocks? try --stamp log, or --mag-topic ''",
            )
        mag_b, mag_new = align_mag(t_imu, t_mag, m_ut)

    gt = None
    why = pick.why if pick is not None else None
    notice = pick.notice if pick is not None else None
    if truth is not None:
        try:
            if truth_doubt is not None:
                raise LogError(truth_doubt)
            t_gt = stamps(truth)
            floats = decoded[truth.name][1]
            # Poses carry the position first; the other types yield just x, y, z, w.
            q = (floats[:, 3:7] if floats.shape[1] > 4 else floats[:, 0:4])[:, [3, 0, 1, 2]]
            frame = truth_frame or "reference"
            if pick is None:
                gt = ground_truth(t_gt, q, frame, options.repair, repairs, src, truth.name)
            else:  # mended under --repair before it is judged, as the MCAP reader does
                gt = chosen_truth(t_gt, q, frame, t_imu, options.repair, repairs, src, truth.name)
        except LogError as e:
            if pick is None:
                raise
            why = f"{truth.name} ({truth.msgtype}): {e.problem}"
            notice = not_used([truth.name], why)

    provenance = {
        "format": "ROS 1 bag" if is_ros1 else "ROS 2 bag",
        "imu_topic": imu.name,
        "stamp": options.stamp,
    }
    if mag is not None:
        provenance["mag_topic"] = mag.name
        provenance["mag_unit"] = MAG_UNIT_TESLA
    if gt is not None and truth is not None:
        provenance["truth_topic"] = truth.name
    if why is not None:
        provenance["truth"] = why
    return make_log(
        t_imu, gyr, acc, mag_b,
        mag_new=mag_new,
        repair=options.repair,
        policy=options.policy,
        truth=gt,
        frame_id=frame_id or "imu",
        name=path.stem if path.is_file() else path.name,
        source=src,
        topic=imu.name,
        repairs=repairs,
        provenance=provenance,
        remarks=(notice,) if notice else (),
    )


# -- aiding streams -----------------------------------------------------------------------

def read_bag_aids(
    path: Path, names: list[str] | tuple[str, ...], options: ReadOptions, repairs: list[Repair]
) -> list[AidStream]:
    """The aiding streams ``names`` (orientation topics, see :mod:`esekf.aid_read`) of a bag."""
    from esekf.aid_read import aid_stream

    src = str(path)
    out = []
    with ExitStack() as stack:
        reader, is_ros1, topics = _open(path, stack)
        wanted = []
        for n in names:
            if n not in topics:
                have = _describe(list(topics.values()))
                raise LogError(f"aiding topic {n} is not in the bag; it has: {have}", path=src, topic=n)
            t = topics[n]
            if t.msgtype not in TRUTH_TYPES:
                raise LogError(f"topic {n} holds {t.msgtype} messages, not an orientation", path=src, topic=n,
                               hint="supported for aiding: " + ", ".join(TRUTH_TYPES))
            if t.count == 0:
                raise LogError("the aiding topic has no messages", path=src, topic=n)
            wanted.append(t)
        raws, log_ns = _messages(reader, wanted, src)
        for t in wanted:
            assert t.msgtype is not None
            stamp, floats = _decode(reader, raws[t.name], t.msgtype, not is_ros1, src, t.name)
            times = np.asarray(log_ns[t.name], np.int64) if options.stamp == "log" else stamp
            q = (floats[:, 3:7] if floats.shape[1] > 4 else floats[:, 0:4])[:, [3, 0, 1, 2]]
            frame = _frame_id(reader, raws[t.name][0], t.msgtype, src, t.name)
            out.append(aid_stream(t.name, times, q_wxyz=q, frame_id=frame, src=src, repair=options.repair,
                                  repairs=repairs))
    return out


def bag_aid_candidates(path: Path) -> list:
    """The orientation topics of the bag (those ``--aid-topic`` reads)."""
    from esekf.aid_read import AidCandidate

    with ExitStack() as stack:
        _, _, topics = _open(path, stack)
        return [AidCandidate(t.name, t.msgtype or "", t.count) for t in topics.values()
                if t.msgtype in TRUTH_TYPES and t.count > 0]


# -- opening ------------------------------------------------------------------------------

def _open(path: Path, stack: ExitStack) -> tuple[AnyReader, bool, dict[str, _Topic]]:
    """The opened reader (closed with ``stack``), whether the bag is ROS 1, and its topics."""
    from rosbags.highlevel import AnyReader

    src = str(path)
    bag_path, is_ros1 = _readable_path(path, stack)
    try:
        reader = AnyReader([bag_path])
        reader.open()
    except FileNotFoundError:
        raise LogError("no such file or folder", path=src) from None
    except Exception as e:  # rosbags, sqlite3 and struct errors alike on a damaged bag
        raise LogError(
            f"cannot open the bag ({type(e).__name__}: {e})", path=src,
            hint="the bag is truncated or corrupt"
            + (" (a ROS 1 bag may need `rosbag reindex`)" if is_ros1 else ""),
        ) from None
    stack.callback(reader.close)
    topics = {
        name: _Topic(name, info.msgtype, info.msgcount, list(info.connections))
        for name, info in reader.topics.items()
    }
    return reader, is_ros1, topics


def _messages(reader: AnyReader, wanted: list[_Topic], src: str) -> tuple[dict[str, list[bytes]],
                                                                         dict[str, list[int]]]:
    """Raw messages and log times of the ``wanted`` topics, in the bag's order."""
    raws: dict[str, list[bytes]] = {t.name: [] for t in wanted}
    log_ns: dict[str, list[int]] = {t.name: [] for t in wanted}
    conn_topic = {id(c): t.name for t in wanted for c in t.connections}
    try:
        for conn, t_log, raw in reader.messages(connections=[c for t in wanted for c in t.connections]):
            name = conn_topic[id(conn)]
            raws[name].append(bytes(raw))
            log_ns[name].append(t_log)
    except Exception as e:
        raise LogError(
            f"cannot read the bag's messages ({type(e).__name__}: {e})", path=src,
            hint="the bag is truncated or corrupt",
        ) from None
    return raws, log_ns



def _readable_path(path: Path, stack: ExitStack) -> tuple[Path, bool]:
    """The path to hand rosbags, and whether it is ROS 1.

    rosbags picks the bag version by the file name's suffix; a bag named otherwise is
    linked under the right suffix in a temporary folder.
    """
    if path.is_dir():
        return path, False
    if not path.exists():
        raise LogError("no such file or folder", path=str(path))
    with path.open("rb") as f:
        head = f.read(16)
    if not head:
        raise LogError("file is empty", path=str(path))
    if head.startswith(ROS1_MAGIC):
        suffix, is_ros1 = ".bag", True
    elif head.startswith(SQLITE_MAGIC):
        suffix, is_ros1 = ".db3", False
    else:
        raise LogError(
            f"not a ROS bag (first bytes {head[:12]!r}); expected a ROS 1 .bag, a ROS 2 .db3 or a bag folder",
            path=str(path),
        )
    if path.suffix == suffix:
        return path, is_ros1
    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="esekf-bag-")))
    link = tmp / (path.stem + suffix)
    link.symlink_to(path.resolve())
    return link, is_ros1


def _describe(topics: list[_Topic]) -> str:
    return ", ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in topics) if topics else "no topics"


def _choose(
    topics: dict[str, _Topic], wanted: str | None, types: tuple[str, ...], what: str, src: str,
    required: bool = False,
) -> _Topic | None:
    option = {"IMU": "imu_topic", "magnetometer": "mag_topic", "ground-truth": "truth_topic"}[what]
    hint = f"pass {option}= / --{option.replace('_', '-')}"
    if not required:
        hint += ", or an empty name for none"
    kinds = " or ".join(types)
    if wanted == "":
        if required:
            raise LogError("an IMU topic is needed; an empty name was given", path=src)
        return None
    if wanted is not None:
        if wanted not in topics:
            raise LogError(f"topic {wanted} is not in the bag; it has: {_describe(list(topics.values()))}",
                           path=src, topic=wanted)
        t = topics[wanted]
        if t.msgtype not in types:
            raise LogError(f"the topic holds {t.msgtype} messages, not {kinds}", path=src, topic=wanted)
        if t.count == 0:
            raise LogError("the topic has no messages", path=src, topic=wanted)
        return t
    candidates = [t for t in topics.values() if t.msgtype in types and t.count > 0]
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise LogError(f"several {what} topics: {_describe(candidates)}; choose one", path=src, hint=hint)
    if not required:
        return None
    raise LogError(f"no {kinds} topic in the bag; it has: {_describe(list(topics.values()))}", path=src)


def _auto_truth(reader: AnyReader, topics: dict[str, _Topic]) -> tuple[_Topic | None, TruthPick | None]:
    """The one plausible reference among the ground-truth topics (see esekf.readers.reference)."""
    found = [t for t in topics.values() if t.msgtype in TRUTH_TYPES and t.count > 0]
    if not found:
        return None, None
    cands = [Candidate(t.name, t.msgtype or "", t.count, _first_frames(reader, t)) for t in found]
    pick = pick_truth(cands)
    return (found[cands.index(pick.chosen)] if pick.chosen is not None else None), pick


def _first_frames(reader: AnyReader, topic: _Topic) -> tuple[str, ...]:
    """Header and child frame ids of the topic's first message; () when it cannot be read."""
    try:
        for _, _, raw in reader.messages(connections=topic.connections):
            msg = reader.deserialize(raw, topic.msgtype)
            frames = (msg.header.frame_id, getattr(msg, "child_frame_id", ""))
            return tuple(str(f) for f in frames if f)
    except Exception:  # a damaged message: the frames are unknown, which is a doubt too
        return ()
    return ()


# -- decoding -----------------------------------------------------------------------------

def _decode(reader: AnyReader, raws: list[bytes], msgtype: str, ros2: bool, src: str,
            topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(header stamps int64 ns, float fields (N, K)) for one topic's messages.

    The numpy fixed-layout decoder takes the messages that fit the standard definition;
    the rest (another definition in the bag, say) go through rosbags' deserializer.
    """
    if msgtype not in _N_FLOATS and msgtype not in _ORIENTATION_ONLY:
        return _decode_slow(reader, raws, msgtype, src, topic)
    t_ns, floats, ok = _decode_fixed(raws, msgtype, ros2)
    if not ok.all():
        rest = np.flatnonzero(~ok)
        try:
            t_rest, f_rest = _decode_slow(reader, [raws[i] for i in rest.tolist()], msgtype, src, topic)
        except LogError as e:
            raise LogError(e.problem, path=e.path, topic=e.topic, hint=e.hint,
                           index=None if e.index is None else int(rest[e.index])) from None
        t_ns[rest], floats[rest] = t_rest, f_rest
    return t_ns, floats


@cache
def _standard_layout(msgtype: str, ros2: bool) -> tuple[FixedLayout, tuple[str, str], tuple[str, ...]]:
    """The standard definition of ``msgtype``: its layout, the paths of its header stamp
    (seconds, nanoseconds) and of the float64 fields read (the order of :func:`_fields`)."""
    from rosbags.typesys import Stores, get_typestore

    if ros2:
        text = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(msgtype, ros_version=2)[0]
        layout = flatten_ros2(msgtype, text)
        stamp = ("header.stamp.sec", "header.stamp.nanosec")
    else:
        text = get_typestore(Stores.ROS1_NOETIC).generate_msgdef(msgtype, ros_version=1)[0]
        layout = flatten_ros1(msgtype, text)
        stamp = ("header.stamp.secs", "header.stamp.nsecs")
    assert layout is not None
    if msgtype in _ORIENTATION_ONLY:
        floats = tuple(f"{_ORIENTATION_ONLY[msgtype]}.{c}" for c in "xyzw")
    else:
        floats = tuple(p for p, code in layout.fields if code == "f8")
        assert len(floats) == _N_FLOATS[msgtype]
    return layout, stamp, floats


def _decode_fixed(
    raws: list[bytes], msgtype: str, ros2: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Header stamp and float64 fields of messages of a fixed-layout type, decoded by
    :func:`esekf.readers.cdr_imu.decode_fixed` with the type's standard definition.

    Returns (t_ns, floats, ok): only rows ``ok`` are filled; the others do not fit that
    layout and the caller deserializes them.
    """
    layout, stamp, paths = _standard_layout(msgtype, ros2)
    n_floats = len(paths)
    n = len(raws)
    sizes = np.fromiter((len(r) for r in raws), np.int64, n)
    pos = np.zeros(n, np.int64)
    np.cumsum(sizes[:-1], out=pos[1:])
    res = decode_fixed(b"".join(raws), pos, sizes, layout, [*stamp, *paths])
    t_ns = np.zeros(n, np.int64)
    floats = np.zeros((n, n_floats), np.float64)
    ok = res.ok
    if ok.any():
        sec, nsec = (res.values[p].astype(np.int64) for p in stamp)
        t_ns[ok] = sec * 1_000_000_000 + nsec
        for j, p in enumerate(paths):
            floats[ok, j] = res.values[p]
    return t_ns, floats, ok


def _decode_slow(
    reader: AnyReader, raws: list[bytes], msgtype: str, src: str, topic: str
) -> tuple[np.ndarray, np.ndarray]:
    n = len(raws)
    t_ns = np.empty(n, np.int64)
    width = _N_FLOATS.get(msgtype, 4)
    floats = np.empty((n, width), np.float64)
    for i, raw in enumerate(raws):
        try:
            msg = reader.deserialize(raw, msgtype)
        except Exception as e:
            raise LogError(f"cannot decode message ({type(e).__name__}: {e})", path=src, topic=topic,
                           index=i) from None
        try:
            stamp = msg.header.stamp
            t_ns[i] = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
            floats[i] = _fields(msg, msgtype)
        except AttributeError as e:
            raise LogError(f"the message has no field {e.name} (the bag's definition of {msgtype} "
                           "lacks it)", path=src, topic=topic, index=i) from None
    return t_ns, floats


def _xyz(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _xyzw(q: Any) -> list[float]:
    return [q.x, q.y, q.z, q.w]


def _cov(msg: Any, name: str) -> list[float]:
    # Some converters strip the covariances from the definition; they are not used here.
    v = getattr(msg, name, None)
    return [float("nan")] * 9 if v is None else list(v)


def _fields(msg: Any, msgtype: str) -> list[float]:
    """The same float layout the fast path yields; for Transform/Odometry just xyzw."""
    if msgtype == IMU_TYPE:
        return [*_xyzw(msg.orientation), *_cov(msg, "orientation_covariance"), *_xyz(msg.angular_velocity),
                *_cov(msg, "angular_velocity_covariance"), *_xyz(msg.linear_acceleration),
                *_cov(msg, "linear_acceleration_covariance")]
    if msgtype == MAG_TYPE:
        return [*_xyz(msg.magnetic_field), *msg.magnetic_field_covariance]
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return [*_xyz(msg.pose.position), *_xyzw(msg.pose.orientation)]
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        return [*_xyz(msg.pose.pose.position), *_xyzw(msg.pose.pose.orientation), *msg.pose.covariance]
    if msgtype == "geometry_msgs/msg/QuaternionStamped":
        return _xyzw(msg.quaternion)
    if msgtype == "geometry_msgs/msg/TransformStamped":
        return _xyzw(msg.transform.rotation)
    if msgtype == "nav_msgs/msg/Odometry":
        return _xyzw(msg.pose.pose.orientation)
    raise AssertionError(msgtype)


def _frame_id(reader: AnyReader, raw: bytes, msgtype: str, src: str, topic: str) -> str:
    try:
        return str(reader.deserialize(raw, msgtype).header.frame_id)
    except Exception as e:
        raise LogError(f"cannot decode message ({type(e).__name__}: {e})", path=src, topic=topic,
                       index=0) from None


# -- cleaning -----------------------------------------------------------------------------

def _clean_mag(t: np.ndarray, m: np.ndarray, repair: bool, repairs: list[Repair], src: str,
               topic: str) -> tuple[np.ndarray, np.ndarray]:
    bad_v = ~np.all(np.isfinite(m), axis=1)
    if bad_v.any() and not repair:
        k = int(np.argmax(bad_v))
        raise LogError(f"magnetic field holds NaN or inf ({int(bad_v.sum())} message(s))", path=src,
                       topic=topic, index=k, hint="pass --repair to drop such samples")
    keep = ~bad_v
    bad_t = np.zeros_like(keep)
    bad_t[keep] = find_bad_stamps(t[keep])
    if bad_t.any() and not repair:
        k = int(np.argmax(bad_t))
        raise LogError("magnetometer timestamp repeats or goes backwards", path=src, topic=topic, index=k,
                       hint="pass --repair to drop such samples")
    drop = bad_v | bad_t
    if drop.any():
        idx = np.flatnonzero(drop)
        repairs.append(Repair(f"dropped {idx.size} magnetometer sample(s) on {topic} with NaN/inf values "
                              "or out-of-order stamps", tuple(idx[:100].tolist())))
    if not (~drop).any():
        raise LogError("no usable magnetometer samples", path=src, topic=topic)
    return t[~drop], m[~drop]
