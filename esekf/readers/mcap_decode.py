"""Decoding through the official decoders, for what the fixed-layout path does not take.

- ROS 2 CDR: ``mcap_ros2`` (messages whose layout is not fixed, another encapsulation, or
  a size that differs from what the schema gives);
- ROS 1: ``mcap_ros1``;
- JSON (with a JSON schema, or none): ``json``;
- protobuf: ``mcap_protobuf``.

JSON and protobuf have no standard IMU message, so a schema is accepted when it has the
ROS field names: ``angular_velocity`` and ``linear_acceleration`` objects with x, y, z
(an IMU), or ``magnetic_field`` (a magnetometer, in tesla as in ROS); the stamp is taken
from ``header.stamp`` {sec, nanosec | nsec} or ``timestamp`` {sec, nsec | seconds, nanos}
when present, the frame from ``header.frame_id`` or ``frame_id``.
"""

from __future__ import annotations

import io
import json
import logging
import re
import warnings
from collections.abc import Callable, Sequence
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from typing import Any

from mcap.records import Channel, Schema

from esekf.errors import LogError
from esekf.readers.mcap_topics import FieldMap

__all__ = ["FallbackDecoder", "classify_schema", "quiet", "schema_problem"]

Tree = dict[str, "Tree | None"]

_STAMPS = (
    ("header.stamp.sec", "header.stamp.nanosec"),
    ("header.stamp.sec", "header.stamp.nsec"),
    ("header.stamp.seconds", "header.stamp.nanos"),
    ("timestamp.sec", "timestamp.nsec"),
    ("timestamp.sec", "timestamp.nanosec"),
    ("timestamp.seconds", "timestamp.nanos"),
)
_FRAMES = ("header.frame_id", "frame_id")


def _has(tree: Tree, path: str) -> bool:
    node: Any = tree
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def _classify_tree(tree: Tree) -> FieldMap | None:
    def vec(name: str) -> bool:
        return all(_has(tree, f"{name}.{c}") for c in "xyz")

    if vec("angular_velocity") and vec("linear_acceleration"):
        kind = "imu"
        columns = {
            "gyr": tuple(f"angular_velocity.{c}" for c in "xyz"),
            "acc": tuple(f"linear_acceleration.{c}" for c in "xyz"),
        }
    elif vec("magnetic_field"):
        kind = "mag"
        columns = {"mag": tuple(f"magnetic_field.{c}" for c in "xyz")}
    else:
        return None
    stamp = next((s for s in _STAMPS if _has(tree, s[0]) and _has(tree, s[1])), None)
    frame = next((f for f in _FRAMES if _has(tree, f)), None)
    return FieldMap(kind, columns, stamp, frame)


def _json_schema_tree(node: Any, depth: int = 0) -> Tree | None:
    if depth > 16 or not isinstance(node, dict):
        return None
    props = node.get("properties")
    if not isinstance(props, dict):
        return None
    return {k: _json_schema_tree(v, depth + 1) for k, v in props.items()}


def _json_value_tree(node: Any, depth: int = 0) -> Tree | None:
    if depth > 16 or not isinstance(node, dict):
        return None
    return {k: _json_value_tree(v, depth + 1) for k, v in node.items()}


def _proto_descriptor(schema: Schema):
    from google.protobuf import descriptor_pb2, descriptor_pool

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending = {fd.name: fd for fd in fds.file}
    added: set[str] = set()
    while pending:
        ready = [n for n, fd in pending.items() if all(d in added or d not in pending for d in fd.dependency)]
        if not ready:
            raise ValueError("circular imports in the FileDescriptorSet")
        for n in ready:
            pool.Add(pending.pop(n))
            added.add(n)
    return pool.FindMessageTypeByName(schema.name)


def _proto_tree(desc, depth: int = 0) -> Tree | None:
    if depth > 16:
        return None
    return {
        f.name: (_proto_tree(f.message_type, depth + 1) if f.message_type is not None else None)
        for f in desc.fields
    }


def classify_schema(
    family: str, schema: Schema | None, first_message: Callable[[], bytes | None]
) -> tuple[FieldMap | None, tuple[str, ...]]:
    """What a JSON or protobuf topic holds, from its schema (or its first message if schemaless)."""
    try:
        with quiet():
            return _classify(family, schema, first_message)
    except Exception as e:
        return None, (f"schema not understood: {_one_line(e)}",)


def _classify(
    family: str, schema: Schema | None, first_message: Callable[[], bytes | None]
) -> tuple[FieldMap | None, tuple[str, ...]]:
    if family == "json":
        if schema is not None and schema.encoding == "jsonschema":
            tree = _json_schema_tree(json.loads(schema.data))
            return (_classify_tree(tree) if tree else None), ()
        data = first_message()
        if data is None:
            return None, ()
        tree = _json_value_tree(json.loads(data))
        return (_classify_tree(tree) if tree else None), ("classified by its first message (no schema)",)
    if family == "protobuf" and schema is not None:
        return _classify_tree(_proto_tree(_proto_descriptor(schema)) or {}), ()
    return None, ()


@contextmanager
def quiet():
    """Keep what a library prints, logs or warns off the terminal: esekf says it in one line.

    The ROS 2 parser bundled with mcap_ros2 prints each bad schema line to stderr before
    raising; the exception carries the same text.
    """
    sink = io.StringIO()
    with warnings.catch_warnings(), redirect_stderr(sink), redirect_stdout(sink):
        warnings.simplefilter("ignore")
        logging.disable(logging.CRITICAL)
        try:
            yield
        finally:
            logging.disable(logging.NOTSET)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def schema_problem(family: str, schema: Schema) -> str | None:
    """What is wrong with a ROS schema's text, in esekf's words (None: nothing found)."""
    from esekf.readers.cdr_imu import ros_schema_problem

    if family not in ("ros2", "ros1"):
        return None
    return ros_schema_problem(family, schema.name, schema.data.decode("utf-8", errors="replace"))


_PART = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


def _getter(path: str) -> list[tuple[str, int | None]]:
    steps = []
    for part in path.split("."):
        m = _PART.match(part)
        if m is None:
            raise ValueError(f"bad field path {path!r}")
        steps.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    return steps


def _get(obj: Any, steps: list[tuple[str, int | None]]) -> Any:
    for name, idx in steps:
        obj = obj[name] if isinstance(obj, dict) else getattr(obj, name)
        if idx is not None:
            obj = obj[idx]
    return obj


class FallbackDecoder:
    """Per-message decoding of one channel through the official decoder for its encoding."""

    def __init__(self, family: str, schema: Schema | None, channel: Channel, path: str) -> None:
        self.family = family
        self.topic = channel.topic
        self.path = path
        name = schema.name if schema else "(no schema)"
        self.name = {"ros2": "mcap_ros2", "ros1": "mcap_ros1", "protobuf": "mcap_protobuf", "json": "json"}[
            family
        ]
        try:
            with quiet():
                if family == "ros2":
                    from mcap_ros2.decoder import DecoderFactory

                    self._decode = DecoderFactory().decoder_for(channel.message_encoding, schema)
                elif family == "ros1":
                    from mcap_ros1.decoder import DecoderFactory as Ros1Factory

                    self._decode = Ros1Factory().decoder_for(channel.message_encoding, schema)
                elif family == "protobuf":
                    from mcap_protobuf.decoder import DecoderFactory as ProtoFactory

                    self._decode = ProtoFactory().decoder_for(channel.message_encoding, schema)
                else:
                    self._decode = json.loads
        except ImportError as e:
            raise LogError(
                f"decoding {name} messages needs {e.name}, which is not installed",
                path=path,
                topic=self.topic,
                hint="pip install 'esekf[ros]'",
            ) from None
        except Exception as e:
            problem = schema_problem(family, schema) if schema is not None else None
            raise LogError(
                f"cannot parse the schema {name}: {problem or _one_line(e)}", path=path, topic=self.topic
            ) from None
        if self._decode is None:
            raise LogError(f"unsupported schema {name} on topic {self.topic}", path=path, topic=self.topic)
        # The official ROS decoders parse parts of a schema only when a message needs them:
        # a definition that is missing shows first as a message that cannot be decoded.
        self._schema_name = name
        self._schema_problem = schema_problem(family, schema) if schema is not None else None

    def decode(self, datas: Sequence[bytes], paths: Sequence[str], first_index: int) -> dict[str, list]:
        """Field values per path for each message; ``first_index`` numbers them in errors."""
        getters = [(p, _getter(p)) for p in paths]
        out: dict[str, list] = {p: [] for p in paths}
        for k, data in enumerate(datas):
            try:
                msg = self._decode(data)
            except Exception as e:
                if self._schema_problem:
                    raise LogError(
                        f"cannot parse the schema {self._schema_name}: {self._schema_problem}",
                        path=self.path,
                        topic=self.topic,
                    ) from None
                raise LogError(
                    f"message cannot be decoded ({self.name}: {type(e).__name__}: {_one_line(e)})",
                    path=self.path,
                    topic=self.topic,
                    index=first_index + k,
                ) from None
            for p, steps in getters:
                try:
                    out[p].append(_get(msg, steps))
                except (KeyError, AttributeError, IndexError, TypeError):
                    raise LogError(
                        f"message has no field {p}", path=self.path, topic=self.topic, index=first_index + k
                    ) from None
        return out
