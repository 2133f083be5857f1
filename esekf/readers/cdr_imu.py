"""Vectorized decoding (and encoding) of fixed-layout ROS messages with numpy.

A ROS message whose definition holds only primitives, fixed-size arrays of primitives
and strings (sensor_msgs/msg/Imu, MagneticField, geometry_msgs/msg/QuaternionStamped,
PoseStamped, TransformStamped, nav_msgs/msg/Odometry, std_msgs/msg/Bool, ...) has every
field at an offset that depends only on the lengths of the strings before it. So for a
batch of messages lying in one buffer (a decompressed MCAP chunk), each field of every
message can be gathered in one numpy fancy-index over a strided, unaligned view of the
buffer, instead of walking each message in Python.

Two wire formats share the walk:

- ``cdr`` (ROS 2): a 4-byte encapsulation header (byte 1: 0 big endian, 1 little endian),
  then the fields, each aligned to its own size relative to the byte after the header;
  strings are a uint32 length that counts a trailing NUL, the bytes, the NUL.
- ``ros1``: packed little endian, no header, no alignment; strings are a uint32 length
  and the bytes, no NUL.

The results are, field by field, exactly what ``mcap_ros2``'s decoder (and
``mcap_ros1``'s) return: the schema text is parsed by the same rules, and a message that
does not fit the layout exactly (another encapsulation, a size that differs from what the
layout gives, a string that is not UTF-8) is marked not ``ok`` for the caller to hand to
the official decoder.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FixedLayout",
    "FixedResult",
    "decode_fixed",
    "encode_fixed",
    "flatten_ros1",
    "flatten_ros2",
    "ros_schema_problem",
    "top_field_names",
]

# Field type -> numpy dtype code (without byte order). "?" is read as uint8 and turned
# into bool (the decoders compare the byte with 0).
_PRIMS_ROS2 = {
    "bool": "?",
    "byte": "u1",
    "char": "i1",
    "float32": "f4",
    "float64": "f8",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "int64": "i8",
    "uint64": "u8",
}
# ROS 1 keeps the old meanings: byte is signed, char unsigned.
_PRIMS_ROS1 = {**_PRIMS_ROS2, "byte": "i1", "char": "u1"}
_SIZES = {"?": 1, "u1": 1, "i1": 1, "i2": 2, "u2": 2, "i4": 4, "u4": 4, "f4": 4, "i8": 8, "u8": 8, "f8": 8}
_MAX_DEPTH = 32


@dataclass(frozen=True)
class FixedLayout:
    """A message definition flattened to its primitive fields, in wire order.

    ``fields`` holds (path, code) pairs: code is a numpy dtype code without byte order
    (``"f8"``, ``"u4"``, ``"?"`` for bool) or ``"str"`` for a string. Paths are dotted,
    with ``[i]`` for array elements: ``header.stamp.sec``, ``orientation_covariance[0]``.
    """

    wire: str  # "cdr" or "ros1"
    fields: tuple[tuple[str, str], ...]

    def index(self, path: str) -> int:
        for i, (p, _) in enumerate(self.fields):
            if p == path:
                return i
        raise KeyError(path)

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(p for p, _ in self.fields)


# -- schema text -> layout ----------------------------------------------------------------


def _sections(schema_name: str, text: str) -> dict[str, tuple[str, list[tuple[str, str]] | None]]:
    """Concatenated message definitions by "pkg/Name": (package, [(type, name), ...])."""
    text = "\n".join(s for s in text.splitlines() if s.strip())
    defs: dict[str, tuple[str, list[tuple[str, str]] | None]] = {}
    current = schema_name
    for part in re.split(r"^={3,}$", text, flags=re.MULTILINE):
        part = part.strip()
        m = re.match(r"^MSG:\s+(\S+)$", part, flags=re.MULTILINE)
        if m:
            current = m.group(1)
            part = re.sub(r"^MSG:\s+(\S+)$", "", part, flags=re.MULTILINE)
        pkg, name = current.split("/")[0], current.split("/")[-1]
        defs[f"{pkg}/{name}"] = (pkg, _fields(part))
    return defs


def top_field_names(schema_name: str, text: str) -> set[str] | None:
    """Names of the fields of the schema's own message (not its dependencies), or None
    when the text cannot be split into definitions."""
    try:
        defs = _sections(schema_name, text)
    except Exception:
        return None
    top = schema_name.split("/")[0] + "/" + schema_name.split("/")[-1]
    fields = defs.get(top, (None, None))[1]
    return None if fields is None else {name for _, name in fields}


_FIELD_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*(?:/[A-Za-z][A-Za-z0-9_]*){0,2})(<=\d+)?(\[(?:<=)?\d*\])?$")


def ros_schema_problem(family: str, schema_name: str, text: str) -> str | None:
    """The first thing wrong with a ROS message definition, in words, or None.

    Looks at the lines of every definition the message needs: each must be ``type name``
    (or a constant), and each type a primitive, a string, or a definition the text holds.
    """
    prims = _PRIMS_ROS2 if family == "ros2" else _PRIMS_ROS1
    builtins = _ROS2_BUILTINS if family == "ros2" else _ROS1_BUILTINS
    try:
        defs = _sections(schema_name, text)
    except Exception:
        return "the text is not a list of message definitions"
    raw: dict[str, list[str]] = {}
    top = current = schema_name.split("/")[0] + "/" + schema_name.split("/")[-1]
    text = "\n".join(ln for ln in text.splitlines() if ln.strip())
    for part in re.split(r"^={3,}$", text, flags=re.MULTILINE):
        lines = part.strip().splitlines()
        if lines and lines[0].startswith("MSG:"):
            name = lines[0][4:].strip()
            current = name.split("/")[0] + "/" + name.split("/")[-1]
            lines = lines[1:]
        raw[current] = lines
    seen: set[str] = set()

    def check(key: str, where: str) -> str | None:
        if key in seen or key in builtins:
            return None
        seen.add(key)
        if key not in defs:
            return f"{where} has type {key}, which the schema text does not define"
        pkg = defs[key][0]
        for line in raw.get(key, []):
            code = line.split("#", 1)[0].replace("\t", " ").strip()
            if not code:
                continue
            type_string, _, rest = code.partition(" ")
            rest = rest.strip()
            if not rest:
                return f"line {line.strip()!r} of {key} is not a field ('type name')"
            if "=" in rest:
                continue  # a constant, as _fields reads it
            field_name = rest.split(" ", 1)[0]
            m = _TYPE.match(type_string)
            if m is None or not _FIELD_NAME.match(field_name):
                return f"line {line.strip()!r} of {key} is not a field ('type name')"
            base = m.group(1)
            if base in prims or base in ("string", "wstring") or base in builtins:
                continue
            if family == "ros1" and base in ("time", "duration"):
                continue
            parts = base.split("/")
            if len(parts) == 1:
                sub = "std_msgs/Header" if (family == "ros1" and base == "Header") else f"{pkg}/{base}"
            else:
                sub = f"{parts[0]}/{parts[-1]}"
            problem = check(sub, f"field {field_name} of {key}")
            if problem:
                return problem
        return None

    return check(top, "the message")


def _fields(part: str) -> list[tuple[str, str]] | None:
    out = []
    for line in part.replace("\t", " ").splitlines():
        k = line.find("#")
        if k >= 0:
            line = line[:k]
        line = line.strip()
        if not line:
            continue
        type_string, _, rest = line.partition(" ")
        rest = rest.lstrip()
        if not rest:
            return None
        if "=" in rest:  # a constant, not on the wire
            continue
        out.append((type_string, rest.partition(" ")[0]))
    return out


def _flatten(
    wire: str, schema_name: str, text: str, prims: Mapping[str, str], builtins: Mapping[str, list]
) -> FixedLayout | None:
    try:
        defs = _sections(schema_name, text)
    except Exception:
        return None
    top = schema_name.split("/")[0] + "/" + schema_name.split("/")[-1]
    out: list[tuple[str, str]] = []

    def walk(key: str, prefix: str, depth: int) -> bool:
        if depth > _MAX_DEPTH:
            return False
        if key in defs:
            pkg, fields = defs[key]
        elif key in builtins:
            pkg, fields = key.split("/")[0], builtins[key]
        else:
            return False
        if fields is None:
            return False
        if not fields:
            if wire != "cdr":
                return False
            # ROS 2 gives an empty message one uint8 on the wire.
            out.append((prefix + "structure_needs_at_least_one_member", "u1"))
            return True
        for type_string, name in fields:
            count = None
            base = type_string
            if base.endswith("]"):
                k = base.rfind("[")
                if k < 0:
                    return False
                size = base[k + 1 : -1]
                if not size.isdigit() or int(size) <= 0:
                    return False  # unbounded or bounded sequence: length-prefixed, not fixed
                count = int(size)
                base = base[:k]
            names = [f"{prefix}{name}"] if count is None else [f"{prefix}{name}[{i}]" for i in range(count)]
            if base in prims:
                out.extend((p, prims[base]) for p in names)
                continue
            if base == "string" or base.startswith("string<="):
                out.extend((p, "str") for p in names)
                continue
            if base in ("wstring", "time", "duration") and wire == "cdr":
                return False
            if base in builtins and "/" not in base:
                sub = base
            else:
                parts = base.split("/")
                if len(parts) == 2:
                    sub = base
                elif len(parts) == 1:
                    sub = "std_msgs/Header" if (wire == "ros1" and base == "Header") else f"{pkg}/{base}"
                else:
                    return False
            for p in names:
                if not walk(sub, p + ".", depth + 1):
                    return False
        return True

    if not walk(top, "", 0):
        return None
    return FixedLayout(wire, tuple(out))


_ROS2_BUILTINS = {
    # mcap_ros2 reads both as two uint32 unless the schema text defines them.
    "builtin_interfaces/Time": [("uint32", "sec"), ("uint32", "nanosec")],
    "builtin_interfaces/Duration": [("uint32", "sec"), ("uint32", "nanosec")],
}
_ROS1_BUILTINS = {
    "time": [("uint32", "secs"), ("uint32", "nsecs")],
    "duration": [("int32", "secs"), ("int32", "nsecs")],
}


def flatten_ros2(schema_name: str, schema_text: str) -> FixedLayout | None:
    """The fixed layout of a ``ros2msg`` definition, or None when it has none."""
    return _flatten("cdr", schema_name, schema_text, _PRIMS_ROS2, _ROS2_BUILTINS)


def flatten_ros1(schema_name: str, schema_text: str) -> FixedLayout | None:
    """The fixed layout of a ``ros1msg`` definition, or None when it has none."""
    return _flatten("ros1", schema_name, schema_text, _PRIMS_ROS1, _ROS1_BUILTINS)


# -- the walk -----------------------------------------------------------------------------


def _view(buf, code: str, count: int, order: str) -> np.ndarray:
    """Every byte offset of ``buf`` as the start of ``count`` consecutive ``code`` values."""
    dt = np.dtype(order + ("u1" if code == "?" else code))
    size = dt.itemsize
    n = len(buf) - size * count + 1
    if n <= 0:
        return np.empty((0, count), dt)
    return np.ndarray((n, count), dt, buffer=buf, strides=(1, size))


class _Pos:
    """Offset (relative to the alignment origin) as a base (int or array) plus an int."""

    __slots__ = ("base", "known", "off")

    def __init__(self) -> None:
        self.base: int | np.ndarray = 0
        self.off = 0
        self.known = 8  # largest power of two known to divide base + off

    def align(self, size: int) -> None:
        if self.known >= size:
            return
        b = self.base + self.off
        self.base = b + (-b) % size
        self.off = 0
        self.known = size

    def advance(self, size: int) -> None:
        self.off += size
        self.known = min(self.known, size & -size) if size else self.known

    def value(self):
        return self.base + self.off


def _walk(layout: FixedLayout, string_len):
    """Offsets of every field: [(base id, offset)], the bases, and the end.

    ``string_len(i, pos)`` returns the length field of string field i whose length sits at
    ``pos``: the count of bytes that follow it (in CDR, the NUL included).
    """
    cdr = layout.wire == "cdr"
    pos = _Pos()
    bases: list[int | np.ndarray] = []
    where: list[tuple[int, int]] = []

    def mark():
        if not bases or bases[-1] is not pos.base:
            bases.append(pos.base)
        return len(bases) - 1

    for i, (_, code) in enumerate(layout.fields):
        if code == "str":
            if cdr:
                pos.align(4)
            where.append((mark(), pos.off))
            raw = string_len(i, pos.value())
            pos.base = pos.value() + 4 + raw
            pos.off = 0
            pos.known = 1
            continue
        size = _SIZES[code]
        if cdr:
            pos.align(size)
        where.append((mark(), pos.off))
        pos.advance(size)
    return where, bases, pos.value()


@dataclass(frozen=True, eq=False)
class FixedResult:
    """Decoded fields of the messages that fit the layout.

    ``ok``: per input message, True where it was decoded here. ``values``: per numeric
    path, one value per ok message (native byte order). ``strings``: per string path,
    (distinct strings, index of each ok message's string in them).
    """

    ok: np.ndarray
    values: dict[str, np.ndarray]
    strings: dict[str, tuple[list[str], np.ndarray]]


class _Gather:
    """Reads fields of messages starting at ``d`` in ``buf``.

    Where the messages are evenly spaced (one topic in a chunk, constant size) a field at a
    constant offset is a zero-copy strided view of the buffer; otherwise one fancy-index.
    """

    __slots__ = ("buf", "d", "m", "stride", "uniform")

    def __init__(self, buf, d: np.ndarray) -> None:
        self.buf, self.d, self.m = buf, d, d.shape[0]
        self.stride = int(d[1] - d[0]) if self.m >= 2 else 1
        self.uniform = self.m == 1 or (self.stride > 0 and bool(np.all(np.diff(d) == self.stride)))

    def get(self, code: str, count: int, order: str, off) -> np.ndarray:
        if self.m == 0:
            return np.empty((0, count), order + ("u1" if code == "?" else code))
        if self.uniform and not isinstance(off, np.ndarray):
            dt = np.dtype(order + ("u1" if code == "?" else code))
            return np.ndarray(
                (self.m, count),
                dt,
                buffer=self.buf,
                offset=int(self.d[0]) + int(off),
                strides=(self.stride, dt.itemsize),
            )
        return _view(self.buf, code, count, order)[self.d + off]


def decode_fixed(
    buf, data_pos: np.ndarray, data_len: np.ndarray, layout: FixedLayout, wanted: Sequence[str]
) -> FixedResult:
    """Decode the ``wanted`` fields of messages lying in ``buf``.

    ``data_pos``/``data_len``: byte offset and size of each message's serialized data in
    ``buf`` (for MCAP: the Message record's data); each must lie inside ``buf``. Messages
    whose encapsulation, size or strings do not fit the layout are left out (``ok``
    False). Values may be read-only views of ``buf``.
    """
    data_pos = np.asarray(data_pos, np.int64)
    data_len = np.asarray(data_len, np.int64)
    n = data_pos.shape[0]
    ok = np.zeros(n, bool)
    values: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    strings: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    if n == 0:
        return _assemble(ok, values, strings, wanted, layout)
    if layout.wire == "cdr":
        fits = data_len >= 4
        if fits.all():
            hb = _Gather(buf, data_pos).get("u1", 2, "|", 0)
        else:
            hb = _view(buf, "u1", 2, "|")[np.where(fits, data_pos, 0)]
        le = fits & (hb[:, 0] == 0) & (hb[:, 1] == 1)
        if le.all():
            groups = [("<", None)]
        else:
            groups = [
                ("<", np.flatnonzero(le)),
                (">", np.flatnonzero(fits & (hb[:, 0] == 0) & (hb[:, 1] == 0))),
            ]
        origin = 4
    else:
        groups = [("<", None)]
        origin = 0
    for order, idx in groups:
        if idx is not None and idx.size == 0:
            continue
        d, size = (data_pos, data_len) if idx is None else (data_pos[idx], data_len[idx])
        sel, vals, strs = _decode_group(buf, d, size, layout, wanted, order, origin)
        where = sel if idx is None else idx[sel]
        ok[where] = True
        for p, v in vals.items():
            values.setdefault(p, []).append((where, v))
        for p, st in strs.items():
            strings.setdefault(p, []).append((where, st))
    return _assemble(ok, values, strings, wanted, layout)


def _decode_group(buf, d, size, layout, wanted, order, origin):
    m = d.shape[0]
    good = np.ones(m, bool)
    cdr = layout.wire == "cdr"
    str_at: dict[int, tuple] = {}
    whole = _Gather(buf, d)

    def string_len(i, rel):
        nonlocal good
        p = origin + rel
        good &= p + 4 <= size
        if good.all():
            length = whole.get("u4", 1, order, p)[:, 0].astype(np.int64)
        else:
            length = _view(buf, "u4", 1, order)[np.where(good, d + p, 0), 0].astype(np.int64)
            length = np.where(good, length, 0)
        good &= p + 4 + length <= size
        length = np.where(good, length, 0)
        if good.all() and m and length.min() == length.max():
            length = int(length[0])  # one string length: later offsets stay constant
        str_at[i] = (p + 4, np.maximum(length - 1, 0) if cdr else length)
        return length

    where, bases, end = _walk(layout, string_len)
    good &= (origin + end) == size
    if good.all():
        sel, g = np.arange(m), whole
    else:
        sel = np.flatnonzero(good)
        g = _Gather(buf, d[sel])
    want = [layout.index(p) for p in wanted]

    def offset(base_id, off):
        b = bases[base_id]
        b = b[sel] if isinstance(b, np.ndarray) and sel.size != m else b
        return origin + b + off

    values: dict[str, np.ndarray] = {}
    strings: dict[str, tuple[list[str], np.ndarray]] = {}
    numeric = sorted(i for i in set(want) if layout.fields[i][1] != "str")
    # Consecutive fields of one type with no string between them sit side by side:
    # gather each such run as one (m, k) block.
    k = 0
    while k < len(numeric):
        i0 = numeric[k]
        code = layout.fields[i0][1]
        run = [i0]
        while (
            k + len(run) < len(numeric)
            and numeric[k + len(run)] == run[-1] + 1
            and layout.fields[run[-1] + 1][1] == code
            and where[run[-1] + 1][0] == where[i0][0]
            and where[run[-1] + 1][1] == where[run[-1]][1] + _SIZES[code]
        ):
            run.append(run[-1] + 1)
        block = g.get(code, len(run), order, offset(*where[i0]))
        if code == "?":
            block = block != 0
        elif order == ">" and block.dtype.itemsize > 1:
            block = block.astype(block.dtype.newbyteorder("="))
        for j, i in enumerate(run):
            values[layout.fields[i][0]] = block[:, j]
        k += len(run)
    bad_text = np.zeros(sel.size, bool)
    for i in sorted({i for i in want if layout.fields[i][1] == "str"}):
        p, length = str_at[i]
        if isinstance(p, np.ndarray) and p.size != sel.size:
            p = p[sel]
        if isinstance(length, np.ndarray) and length.size != sel.size:
            length = length[sel]
        uniq, inv, bad = _gather_strings(g, order, p, length)
        bad_text |= bad
        strings[layout.fields[i][0]] = (uniq, inv)
    if bad_text.any():
        keep = ~bad_text
        sel = sel[keep]
        values = {p: v[keep] for p, v in values.items()}
        strings = {p: _restrict(u, inv[keep]) for p, (u, inv) in strings.items()}
    return sel, values, strings


def _restrict(uniq: list[str], inv: np.ndarray) -> tuple[list[str], np.ndarray]:
    used, new_inv = np.unique(inv, return_inverse=True)
    return [uniq[j] for j in used], new_inv.astype(np.int64).reshape(-1)


def _gather_strings(g: _Gather, order: str, rel, length):
    """Distinct strings, per-message index into them, and where the bytes are not UTF-8.

    ``rel``: offset of the string bytes from each message's start; ``length``: their count
    (each an int, or an array with one value per message).
    """
    n = g.m
    inv = np.zeros(n, np.int64)
    bad = np.zeros(n, bool)
    uniq: list[str] = []
    seen: dict[str, int] = {}
    if n == 0:
        return uniq, inv, bad
    if isinstance(length, np.ndarray):
        lo, hi = int(length.min()), int(length.max())
        lengths = [lo] if lo == hi else np.unique(length).tolist()
    else:
        lengths = [int(length)]
        lo = hi = lengths[0]
    for ln in lengths:
        if lo == hi:
            sel = None
            rows = g.get("u1", ln, "|", rel) if ln else None
        else:
            sel = np.flatnonzero(length == ln)
            start = g.d[sel] + (rel[sel] if isinstance(rel, np.ndarray) else rel)
            rows = _view(g.buf, "u1", ln, "|")[start] if ln else None
        if rows is None:
            raw_u, raw_inv = [b""], None
        elif (rows == rows[0]).all():
            raw_u, raw_inv = [rows[0].tobytes()], None
        else:
            v = np.ascontiguousarray(rows).view(f"V{ln}").reshape(-1)
            u, raw_inv = np.unique(v, return_inverse=True)
            raw_u = [x.tobytes() for x in u]
            raw_inv = raw_inv.reshape(-1)
        for j, raw in enumerate(raw_u):
            if raw_inv is None:
                members = slice(None) if sel is None else sel
            else:
                hit = np.flatnonzero(raw_inv == j)
                members = hit if sel is None else sel[hit]
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                bad[members] = True
                continue
            if text not in seen:
                seen[text] = len(uniq)
                uniq.append(text)
            inv[members] = seen[text]
    return uniq, inv, bad


def _assemble(ok, values, strings, wanted, layout) -> FixedResult:
    if (
        len(values) + len(strings) == len(set(wanted))
        and ok.all()
        and all(len(v) == 1 for v in values.values())
        and all(len(v) == 1 for v in strings.values())
    ):
        # One group, every message decoded: the gathered columns are already in order.
        return FixedResult(
            ok, {p: v[0][1] for p, v in values.items()}, {p: v[0][1] for p, v in strings.items()}
        )
    pos = np.cumsum(ok) - 1
    count = int(ok.sum())
    out_v: dict[str, np.ndarray] = {}
    out_s: dict[str, tuple[list[str], np.ndarray]] = {}
    for p in wanted:
        code = layout.fields[layout.index(p)][1]
        parts = values.get(p) if code != "str" else strings.get(p)
        if code != "str":
            dt = np.bool_ if code == "?" else np.dtype(code)
            col = np.empty(count, dt)
            for idx, v in parts or ():
                col[pos[idx]] = v
            out_v[p] = col
        else:
            uniq: list[str] = []
            seen: dict[str, int] = {}
            inv = np.zeros(count, np.int64)
            for idx, (u, iv) in parts or ():
                remap = np.empty(len(u), np.int64)
                for j, s in enumerate(u):
                    if s not in seen:
                        seen[s] = len(uniq)
                        uniq.append(s)
                    remap[j] = seen[s]
                inv[pos[idx]] = remap[iv] if len(u) else 0
            out_s[p] = (uniq, inv)
    return FixedResult(ok, out_v, out_s)


# -- encoding -----------------------------------------------------------------------------


def encode_fixed(
    layout: FixedLayout,
    n: int,
    values: Mapping[str, np.ndarray | float | int],
    strings: Mapping[str, str] | None = None,
    *,
    big_endian: bool = False,
) -> tuple[bytes, int]:
    """Serialize ``n`` messages whose strings are the same in all of them.

    Numeric fields not given are 0 (bool False). Returns the concatenated messages and the
    size of one: message k is ``data[k * size:(k + 1) * size]``.
    """
    strings = dict(strings or {})
    cdr = layout.wire == "cdr"
    order = ">" if big_endian else "<"
    if big_endian and not cdr:
        raise ValueError("ROS 1 messages are little endian")
    encoded = {p: s.encode("utf-8") for p, s in strings.items()}

    def string_len(i, _rel):
        raw = encoded.get(layout.fields[i][0], b"")
        return len(raw) + 1 if cdr else len(raw)

    where, bases, end = _walk(layout, string_len)
    origin = 4 if cdr else 0
    total = origin + int(end)
    names, formats, offsets = [], [], []
    if cdr:
        names.append("__encapsulation")
        formats.append(("u1", 4))
        offsets.append(0)
    for (path, code), (b, off) in zip(layout.fields, where, strict=True):
        o = origin + int(bases[b]) + off
        if code == "str":
            raw = encoded.get(path, b"")
            names.append(path + "#len")
            formats.append(order + "u4")
            offsets.append(o)
            if raw:
                names.append(path + "#bytes")
                formats.append(("u1", len(raw)))
                offsets.append(o + 4)
            continue
        names.append(path)
        formats.append(order + ("u1" if code == "?" else code))
        offsets.append(o)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": total})
    arr = np.zeros(n, dt)
    if cdr:
        arr["__encapsulation"] = (0, 0 if big_endian else 1, 0, 0)
    for path, code in layout.fields:
        if code == "str":
            raw = encoded.get(path, b"")
            arr[path + "#len"] = len(raw) + 1 if cdr else len(raw)
            if raw:
                arr[path + "#bytes"] = np.frombuffer(raw, np.uint8)
        elif path in values:
            v = np.asarray(values[path])
            arr[path] = (v != 0) if code == "?" else v
    for path in values:
        if path not in dt.names:
            raise KeyError(f"{path!r} is not a numeric field of the layout")
    return arr.tobytes(), total
