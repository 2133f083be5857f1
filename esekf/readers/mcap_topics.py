"""Which topics of an MCAP file hold the IMU, the magnetometer and the ground truth.

Every topic is classified by its schema: ROS 2 (``ros2msg`` + CDR) and ROS 1
(``ros1msg`` + ``ros1``) by message type, JSON and protobuf by the fields their schema
declares (see :mod:`esekf.readers.mcap_decode`). A topic the user names must exist and be
of a usable kind; otherwise a topic is detected when it is the only candidate, and several
candidates are an error that lists them with their message counts. Ground truth, being
optional, is chosen by the reader among the candidates (:mod:`esekf.readers.reference`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from esekf.errors import LogError
from esekf.readers.mcap_records import McapFile

__all__ = ["ROS_TYPES", "FieldMap", "TopicChoice", "TopicInfo", "choose_topics", "list_topics"]

MOVEMENT_TOPIC = "/movement"


@dataclass(frozen=True)
class FieldMap:
    """What a message type gives: its kind and, per output column, the field paths.

    ``stamp``: paths of (seconds, nanoseconds) of the message's own timestamp, or None when
    it has none (the log time is then the only time). ``frame``: path of the frame id.
    """

    kind: str  # "imu", "mag", "truth" or "flag"
    columns: dict[str, tuple[str, ...]]
    stamp: tuple[str, str] | None = None
    frame: str | None = None

    @property
    def paths(self) -> list[str]:
        out = [p for cols in self.columns.values() for p in cols]
        if self.stamp:
            out += list(self.stamp)
        if self.frame:
            out.append(self.frame)
        return out


def _vec(p: str) -> tuple[str, ...]:
    return (f"{p}.x", f"{p}.y", f"{p}.z")


def _quat(p: str) -> tuple[str, ...]:
    return (f"{p}.x", f"{p}.y", f"{p}.z", f"{p}.w")


# Message types by "package/Name" (ROS 2 names lose their "/msg/"), without the stamp.
ROS_TYPES: dict[str, tuple[str, dict[str, tuple[str, ...]], bool]] = {
    "sensor_msgs/Imu": (
        "imu",
        {
            "gyr": _vec("angular_velocity"),
            "acc": _vec("linear_acceleration"),
            "ori_cov0": ("orientation_covariance[0]",),
        },
        True,
    ),
    "sensor_msgs/MagneticField": ("mag", {"mag": _vec("magnetic_field")}, True),
    "geometry_msgs/QuaternionStamped": ("truth", {"q_xyzw": _quat("quaternion")}, True),
    "geometry_msgs/PoseStamped": ("truth", {"q_xyzw": _quat("pose.orientation")}, True),
    "geometry_msgs/PoseWithCovarianceStamped": ("truth", {"q_xyzw": _quat("pose.pose.orientation")}, True),
    "geometry_msgs/TransformStamped": ("truth", {"q_xyzw": _quat("transform.rotation")}, True),
    "nav_msgs/Odometry": ("truth", {"q_xyzw": _quat("pose.pose.orientation")}, True),
    "std_msgs/Bool": ("flag", {"flag": ("data",)}, False),
    "std_msgs/UInt8": ("flag", {"flag": ("data",)}, False),
}
_ROS_STAMP = {
    "ros2": ("header.stamp.sec", "header.stamp.nanosec"),
    "ros1": ("header.stamp.secs", "header.stamp.nsecs"),
}
_KIND_WORDS = {"imu": "IMU", "mag": "magnetometer", "truth": "ground-truth orientation", "flag": "flag"}
SUPPORTED = {
    "imu": "sensor_msgs/msg/Imu (ROS 2 CDR), sensor_msgs/Imu (ROS 1), or JSON / protobuf messages "
    "with angular_velocity and linear_acceleration {x, y, z}",
    "mag": "sensor_msgs/msg/MagneticField (ROS 2 CDR or ROS 1), or JSON / protobuf messages with "
    "magnetic_field {x, y, z} in tesla",
    "truth": "geometry_msgs/msg/QuaternionStamped, PoseStamped, PoseWithCovarianceStamped, "
    "TransformStamped or nav_msgs/msg/Odometry (ROS 2 CDR or ROS 1)",
}


def ros_type_key(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else name


@dataclass(frozen=True)
class TopicInfo:
    """One topic: its channels, schema, message count and what it holds (None: unusable)."""

    topic: str
    channel_ids: tuple[int, ...]
    schema_name: str
    schema_encoding: str
    message_encoding: str
    count: int | None
    family: str | None = None  # "ros2", "ros1", "json", "protobuf"
    fields: FieldMap | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def kind(self) -> str | None:
        return self.fields.kind if self.fields else None

    def describe(self) -> str:
        count = "message count unknown" if self.count is None else f"{self.count} messages"
        enc = "/".join(e for e in (self.schema_encoding, self.message_encoding) if e)
        return f"{self.topic} ({self.schema_name or 'no schema'}, {enc or 'no encoding'}, {count})"


def _family(schema_encoding: str, message_encoding: str) -> str | None:
    if message_encoding == "cdr" and schema_encoding == "ros2msg":
        return "ros2"
    if message_encoding == "ros1" and schema_encoding == "ros1msg":
        return "ros1"
    if message_encoding == "json" and schema_encoding in ("jsonschema", ""):
        return "json"
    if message_encoding == "protobuf" and schema_encoding == "protobuf":
        return "protobuf"
    return None


def _imu_columns(family: str, sname: str, mf: McapFile, cid: int, columns: dict) -> tuple[dict, tuple]:
    """The IMU columns this schema has: some converters strip the covariances, which are
    only used to count the messages that carry an orientation."""
    from esekf.readers.cdr_imu import top_field_names

    schema = mf.schemas.get(mf.channels[cid].schema_id)
    text = schema.data.decode("utf-8", errors="replace") if schema else ""
    names = top_field_names(sname, text)
    if names is None or "orientation_covariance" in names:
        return columns, ()
    return (
        {k: v for k, v in columns.items() if k != "ori_cov0"},
        ("the schema has no orientation_covariance: orientations in the messages are not counted",),
    )


def list_topics(mf: McapFile) -> list[TopicInfo]:
    """All topics of the file, classified, in order of first channel id."""
    groups: dict[tuple, list[int]] = {}
    for cid in sorted(mf.channels):
        ch = mf.channels[cid]
        schema = mf.schemas.get(ch.schema_id) if ch.schema_id else None
        key = (
            ch.topic,
            schema.name if schema else "",
            schema.encoding if schema else "",
            ch.message_encoding,
            schema.data if schema else b"",
        )
        groups.setdefault(key, []).append(cid)
    out = []
    for (topic, sname, senc, menc, _), cids in groups.items():
        count = None if mf.counts is None else sum(mf.counts.get(c, 0) for c in cids)
        family = _family(senc, menc)
        fields = None
        notes: tuple[str, ...] = ()
        if family in ("ros2", "ros1"):
            entry = ROS_TYPES.get(ros_type_key(sname))
            if entry is not None:
                kind, columns, has_header = entry
                if kind == "imu":
                    columns, notes = _imu_columns(family, sname, mf, cids[0], columns)
                if kind != "flag" or topic == MOVEMENT_TOPIC:
                    fields = FieldMap(
                        kind,
                        columns,
                        _ROS_STAMP[family] if has_header else None,
                        "header.frame_id" if has_header else None,
                    )
        elif family in ("json", "protobuf"):
            from esekf.readers.mcap_decode import classify_schema

            schema = mf.schemas.get(mf.channels[cids[0]].schema_id)
            fields, notes = classify_schema(family, schema, lambda c=cids[0]: mf.first_message(c))
        out.append(TopicInfo(topic, tuple(cids), sname, senc, menc, count, family, fields, notes))
    return out


@dataclass(frozen=True)
class TopicChoice:
    """The topics to read. ``truth`` is set only when named; otherwise the reader decides
    among ``truth_candidates`` (see :mod:`esekf.readers.reference`)."""

    imu: TopicInfo
    mag: TopicInfo | None
    truth: TopicInfo | None
    movement: TopicInfo | None
    truth_candidates: tuple[TopicInfo, ...] = ()


def _unsupported(t: TopicInfo) -> str:
    senc = t.schema_encoding or "no schema encoding"
    menc = t.message_encoding or "no message encoding"
    return f"unsupported schema {t.schema_name or '(none)'} ({senc}, {menc}) on topic {t.topic}"


def _listing(topics: list[TopicInfo]) -> str:
    return "; ".join(t.describe() for t in topics) if topics else "none"


def _pick(
    topics: list[TopicInfo], kind: str, asked: str | None, path: str, required: bool
) -> TopicInfo | None:
    option = {"imu": "imu_topic", "mag": "mag_topic", "truth": "truth_topic"}[kind]
    flag = "--" + option.replace("_", "-")
    words = _KIND_WORDS[kind]
    if asked == "":
        if required:
            raise LogError("an IMU topic is needed; an empty name was given", path=path)
        return None
    if asked is not None:
        named = [t for t in topics if t.topic == asked]
        if not named:
            raise LogError(
                f"topic {asked} is not in the file; it has: {_listing(topics)}", path=path, topic=asked
            )
        usable = [t for t in named if t.kind == kind]
        if not usable:
            t = named[0]
            if t.kind is None:
                raise LogError(
                    _unsupported(t),
                    path=path,
                    topic=asked,
                    hint=f"supported for the {words}: {SUPPORTED[kind]}",
                )
            raise LogError(
                f"topic {asked} holds {t.schema_name} messages, not {words} messages",
                path=path,
                topic=asked,
                hint=f"supported: {SUPPORTED[kind]}",
            )
        if len(usable) > 1:
            raise LogError(
                f"topic {asked} has channels of several types: {_listing(usable)}", path=path, topic=asked
            )
        t = usable[0]
        if t.count == 0:
            raise LogError("the topic has no messages", path=path, topic=asked)
        return t
    found = [t for t in topics if t.kind == kind and t.count != 0]
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        raise LogError(
            f"{len(found)} {words} topics: {_listing(found)}; choose one",
            path=path,
            hint=f"pass {option}= / {flag}" + ("" if required else ", or an empty name for none"),
        )
    if not required:
        return None
    looks = [
        t for t in topics if t.kind is None and ("imu" in t.schema_name.lower() or "imu" in t.topic.lower())
    ]
    if looks:
        t = looks[0]
        raise LogError(
            _unsupported(t),
            path=path,
            topic=t.topic,
            hint=f"supported for the IMU: {SUPPORTED['imu']}",
        )
    raise LogError(
        f"no IMU topic in the file; it has: {_listing(topics)}",
        path=path,
        hint=f"supported: {SUPPORTED['imu']}",
    )


def choose_topics(topics: list[TopicInfo], options, path: str) -> TopicChoice:
    """The topics to read, by ``options.imu_topic`` / ``mag_topic`` / ``truth_topic``."""
    imu = _pick(topics, "imu", options.imu_topic, path, required=True)
    assert imu is not None
    mag = _pick(topics, "mag", options.mag_topic, path, required=False)
    truth = None
    candidates: tuple[TopicInfo, ...] = ()
    if options.truth_topic is None:
        candidates = tuple(t for t in topics if t.kind == "truth" and t.count != 0)
    else:
        truth = _pick(topics, "truth", options.truth_topic, path, required=False)
    movement = next(
        (t for t in topics if t.kind == "flag" and t.topic == MOVEMENT_TOPIC and t.count != 0), None
    )
    return TopicChoice(imu, mag, truth, movement, candidates)
