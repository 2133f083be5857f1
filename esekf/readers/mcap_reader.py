"""MCAP logs in: ROS 2 / ROS 1 / JSON / protobuf IMU messages to one :class:`ImuLog`.

The IMU topic (and the magnetometer and ``/movement`` topics where present) is chosen by
:mod:`esekf.readers.mcap_topics`, the ground truth (optional) by
:mod:`esekf.readers.mcap_truth`; messages are located chunk by chunk through
the file's indexes (:mod:`esekf.readers.mcap_records`), decoded with numpy where their
layout is fixed (:mod:`esekf.readers.cdr_imu`) and through the official decoders
otherwise (:mod:`esekf.readers.mcap_decode`). Each topic's messages are taken in log-time
order, ties in file order, as the official reader's ``log_time_order=True`` gives them (the
specification lets chunks lie in any order); a header stamp that goes backwards is still
seen (and refused by :class:`ImuLog`), not sorted away.

What the file says it holds is checked against what was read: a file without its footer
(an unfinished recording), message indexes that had to be bypassed, or a count that
differs from the Statistics record's become ``notices`` on the log, which every command
prints.

Units: ``sensor_msgs/MagneticField`` is in tesla and is converted to microtesla here. The
magnetometer usually has its own rate; it is put on the IMU timeline the way ImuLog wants
it: each IMU sample carries the latest magnetometer sample at or before its stamp, and
``mag_new`` is True on the IMU sample where a fresh one first applies (rows before the
first magnetometer sample repeat that sample, with ``mag_new`` False).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from esekf.errors import LogError, Repair
from esekf.log import ImuLog, make_log
from esekf.readers import ReadOptions
from esekf.readers.align import align_mag
from esekf.readers.cdr_imu import FixedLayout, decode_fixed, flatten_ros1, flatten_ros2
from esekf.readers.mcap_decode import FallbackDecoder
from esekf.readers.mcap_records import Batch, McapFile
from esekf.readers.mcap_topics import TopicInfo, choose_topics, list_topics
from esekf.readers.mcap_truth import choose_truth, read_truth
from esekf.validate import MAG_UNIT_TESLA, check_tesla, find_bad_stamps

__all__ = ["TopicData", "read_mcap", "read_topic"]

_NS = 1_000_000_000


@dataclass
class TopicData:
    """One topic's messages as arrays, in file order."""

    topic: str
    log_time: np.ndarray  # int64 ns
    stamp_ns: np.ndarray | None  # int64 ns from the message's own stamp
    columns: dict[str, np.ndarray]  # per FieldMap column, (n, k) float64
    frame_ids: list[str]  # distinct frame ids, in order of first appearance
    n_fast: int = 0
    n_slow: int = 0
    decoders: set[str] = field(default_factory=set)
    counted: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.log_time.shape[0])

    def times(self, stamp: str) -> np.ndarray:
        return self.stamp_ns if (stamp == "header" and self.stamp_ns is not None) else self.log_time


def _layout(info: TopicInfo, mf: McapFile, cid: int, paths: list[str]) -> FixedLayout | None:
    ch = mf.channels[cid]
    schema = mf.schemas.get(ch.schema_id)
    if schema is None or info.family not in ("ros2", "ros1"):
        return None
    text = schema.data.decode("utf-8", errors="replace")
    layout = flatten_ros2(schema.name, text) if info.family == "ros2" else flatten_ros1(schema.name, text)
    if layout is None:
        return None
    codes = dict(layout.fields)
    frame = info.fields.frame if info.fields else None
    if any(p not in codes or (codes[p] == "str") != (p == frame) for p in paths):
        return None  # not the standard definition: the official decoder decides
    return layout


# Columns that are only counted (how many messages carry an orientation), not kept.
_COUNTED = {"ori_cov0": -1.0}


@dataclass
class _Part:
    """One batch decoded: per-column values in the batch's order."""

    log_time: np.ndarray
    stamp_ns: np.ndarray | None
    columns: dict[str, list[np.ndarray]]  # per column, one 1-D array per path
    frames: list[str]
    frame_idx: np.ndarray | None  # None: every message names frames[0]
    counted: dict[str, int]
    n_fast: int
    n_slow: int
    decoders: set[str]


class _Columns:
    """Output arrays that grow as batches arrive (sized from the message count when known)."""

    def __init__(self, fm, capacity: int) -> None:
        cap = max(capacity, 16)
        self.n = 0
        self.arrays: dict[str, np.ndarray] = {
            "log_time": np.empty(cap, np.int64),
            "frame": np.empty(cap, np.int32),
        }
        if fm.stamp:
            self.arrays["stamp"] = np.empty(cap, np.int64)
        for name, ps in fm.columns.items():
            if name not in _COUNTED:
                self.arrays["c:" + name] = np.empty((cap, len(ps)), np.float64)

    def append(self, part: _Part, frame_map: np.ndarray) -> None:
        m = part.log_time.shape[0]
        cap = self.arrays["log_time"].shape[0]
        if self.n + m > cap:
            cap = max(2 * cap, self.n + m)
            for key, arr in self.arrays.items():
                grown = np.empty((cap, *arr.shape[1:]), arr.dtype)
                grown[: self.n] = arr[: self.n]
                self.arrays[key] = grown
        sl = slice(self.n, self.n + m)
        a = self.arrays
        a["log_time"][sl] = part.log_time
        a["frame"][sl] = (
            frame_map[part.frame_idx]
            if part.frame_idx is not None
            else (frame_map[0] if frame_map.size else 0)
        )
        if part.stamp_ns is not None:
            a["stamp"][sl] = part.stamp_ns
        for name, cols in part.columns.items():
            target = a["c:" + name]
            for j, col in enumerate(cols):
                target[sl, j] = col
        self.n += m

    def get(self, key: str) -> np.ndarray:
        return self.arrays[key][: self.n]


def read_topic(mf: McapFile, info: TopicInfo, path: str, *, threads: int | None = None) -> TopicData:
    """Decode every message of ``info``'s channels into the columns of its FieldMap.

    Columns in ``_COUNTED`` are reduced to a count (in ``TopicData.counted``).
    """
    got = read_topics(mf, [info], path, threads=threads)[0]
    if isinstance(got, LogError):
        raise got
    return got


def read_topics(
    mf: McapFile, infos: list[TopicInfo], path: str, *, threads: int | None = None
) -> list[TopicData | LogError]:
    """:func:`read_topic` of each of infos in one pass over the file, so that each chunk is
    decompressed and checked once, not once per topic; for each, its TopicData or the
    LogError that stopped its decoding (the other topics go on). Errors of the file itself
    (a corrupt chunk) are raised."""
    readers: list[_TopicReader | LogError] = []
    for info in infos:
        try:
            readers.append(_TopicReader(mf, info, path))
        except LogError as e:
            readers.append(e)
    live = [r for r in readers if isinstance(r, _TopicReader)]
    want = sorted({c for r in live for c in r.info.channel_ids})

    def job(batch: Batch) -> list[_Part | LogError | None]:
        if len(live) == 1:
            subs: list[Batch | None] = [batch]
        else:
            chan = batch.head["channel"]
            subs = []
            for r in live:
                sel = np.isin(chan, r.info.channel_ids)
                if not sel.any():
                    subs.append(None)
                else:
                    subs.append(
                        batch
                        if sel.all()
                        else Batch(batch.buf, batch.rec_pos[sel], batch.head[sel], batch.where)
                    )
        parts: list[_Part | LogError | None] = []
        for r, sub in zip(live, subs, strict=True):
            try:
                parts.append(None if sub is None else r.decode(sub))
            except LogError as e:
                parts.append(e)
        return parts

    if live:
        for parts in mf.map_batches(want, job, threads=threads):
            for r, part in zip(live, parts, strict=True):
                if part is not None and r.error is None:
                    r.add(part)
    return [r if isinstance(r, LogError) else r.result() for r in readers]


class _TopicReader:
    """One topic's decoding (:meth:`decode`, on any thread) and its columns as the batches'
    parts arrive in file order (:meth:`add`; then :meth:`result`)."""

    def __init__(self, mf: McapFile, info: TopicInfo, path: str) -> None:
        self.info = info
        self.path = path
        self.error: LogError | None = None
        self.decode, self._fm = _decoder(mf, info, path)
        fm = self._fm
        # Presized from the indexes, never from the Statistics record, whose counts are unchecked.
        self.out = _Columns(fm, mf.expected_count(info.channel_ids) or 4096)
        self.frame_ids: list[str] = []
        self.frame_index: dict[str, int] = {}
        self.n_fast = self.n_slow = 0
        self.used: set[str] = set()
        self.counted: dict[str, int] = {}

    def add(self, part: _Part | LogError) -> None:
        info, out = self.info, self.out
        if isinstance(part, LogError):
            e = part
            if e.index is not None and e.topic == info.topic:
                e = LogError(e.problem, path=self.path, topic=info.topic, index=out.n + e.index, hint=e.hint)
            self.error = e
            return
        remap = np.empty(len(part.frames), np.int64)
        for j, s in enumerate(part.frames):
            if s not in self.frame_index:
                self.frame_index[s] = len(self.frame_ids)
                self.frame_ids.append(s)
            remap[j] = self.frame_index[s]
        out.append(part, remap)
        self.n_fast += part.n_fast
        self.n_slow += part.n_slow
        self.used |= part.decoders
        for k, v in part.counted.items():
            self.counted[k] = self.counted.get(k, 0) + v

    def result(self) -> TopicData | LogError:
        if self.error is not None:
            return self.error
        fm, out, info, frame_ids = self._fm, self.out, self.info, self.frame_ids
        _log_time_order(out)
        frame_order = frame_ids
        if len(frame_ids) > 1:
            # Distinct frame ids in order of first appearance in the topic.
            first = np.unique(out.get("frame"), return_index=True)
            frame_order = [frame_ids[i] for i in first[0][np.argsort(first[1])]]
        cols = {name: out.get("c:" + name) for name in fm.columns if name not in _COUNTED}
        return TopicData(
            info.topic,
            out.get("log_time"),
            out.get("stamp") if fm.stamp else None,
            cols,
            frame_order,
            self.n_fast,
            self.n_slow,
            self.used,
            self.counted,
        )


def _decoder(mf: McapFile, info: TopicInfo, path: str):
    """The topic's batch decoder (a batch of its channels' messages -> _Part) and FieldMap."""
    fm = info.fields
    assert fm is not None
    paths = fm.paths
    numeric = [p for p in paths if p != fm.frame]
    stamp_paths = set(fm.stamp or ())
    single = len(info.channel_ids) == 1
    layouts = {cid: _layout(info, mf, cid, paths) for cid in info.channel_ids}
    fallbacks: dict[int, FallbackDecoder] = {}
    lock = threading.Lock()

    def fallback(cid: int, datas: list[bytes], rest: np.ndarray):
        # The official decoders are pure Python: one thread at a time is all they can use.
        with lock:
            dec = fallbacks.get(cid)
            if dec is None:
                ch = mf.channels[cid]
                dec = fallbacks[cid] = FallbackDecoder(
                    info.family or "", mf.schemas.get(ch.schema_id), ch, path
                )
            vals: dict[str, list] = {p: [] for p in paths}
            for j, data in zip(rest.tolist(), datas, strict=True):
                v = dec.decode([data], paths, j)  # j: the message's index in this batch
                for p in paths:
                    vals[p].append(v[p][0])
            return vals, dec.name

    def finish(batch, values, frames, fidx, n_fast, n_slow, used) -> _Part:
        stamp = None
        if fm.stamp:
            stamp = values[fm.stamp[0]].astype(np.int64) * _NS + values[fm.stamp[1]].astype(np.int64)
        columns, counted = {}, {}
        for name, ps in fm.columns.items():
            if name in _COUNTED:
                counted[name] = int(np.count_nonzero(values[ps[0]] != _COUNTED[name]))
            else:
                columns[name] = [values[p] for p in ps]
        return _Part(
            batch.head["log_time"].astype(np.int64),
            stamp,
            columns,
            frames,
            fidx if len(frames) > 1 else None,
            counted,
            n_fast,
            n_slow,
            used,
        )

    def decode(batch) -> _Part:
        m = batch.rec_pos.shape[0]
        dpos, dlen = batch.data_pos, batch.data_len
        values: dict[str, np.ndarray] | None = None
        frames: list[str] = []
        fidx = np.zeros(m, np.int64)
        n_fast = n_slow = 0
        used: set[str] = set()
        chan = batch.head["channel"]
        for cid in info.channel_ids:
            sel = None if single else np.flatnonzero(chan == cid)
            if sel is not None and sel.size == 0:
                continue
            layout = layouts[cid]
            rest = np.arange(m) if sel is None else sel
            if layout is not None:
                res = decode_fixed(
                    batch.buf,
                    dpos if sel is None else dpos[sel],
                    dlen if sel is None else dlen[sel],
                    layout,
                    paths,
                )
                if sel is None and res.ok.all():
                    frame_idx = None
                    if fm.frame:
                        frames, inv = res.strings[fm.frame]
                        frame_idx = inv if len(frames) > 1 else None
                    return finish(batch, res.values, list(frames), frame_idx, m, 0, {"numpy fixed-layout"})
                got = rest[res.ok]
                if values is None:
                    values = {p: np.empty(m, np.int64 if p in stamp_paths else np.float64) for p in numeric}
                for p in numeric:
                    values[p][got] = res.values[p]
                if fm.frame:
                    uniq, inv = res.strings[fm.frame]
                    fidx[got] = np.arange(len(frames), len(frames) + len(uniq))[inv] if uniq else 0
                    frames += uniq
                rest = rest[~res.ok]
                n_fast += int(got.size)
                if got.size:
                    used.add("numpy fixed-layout")
            if rest.size:
                if values is None:
                    values = {p: np.empty(m, np.int64 if p in stamp_paths else np.float64) for p in numeric}
                datas = [
                    batch.buf[d : d + n]
                    for d, n in zip(dpos[rest].tolist(), dlen[rest].tolist(), strict=True)
                ]
                vals, name = fallback(cid, datas, rest)
                for p in numeric:
                    try:
                        values[p][rest] = np.asarray(vals[p], dtype=values[p].dtype)
                    except (TypeError, ValueError, OverflowError):
                        k = next(j for j, v in enumerate(vals[p]) if not isinstance(v, (int, float)))
                        raise LogError(
                            f"field {p} is not a number ({vals[p][k]!r})",
                            path=path,
                            topic=info.topic,
                            index=int(rest[k]),
                        ) from None
                if fm.frame:
                    names = [str(s) for s in vals[fm.frame]]
                    fidx[rest] = np.arange(len(frames), len(frames) + len(names))
                    frames += names
                n_slow += int(rest.size)
                used.add(name)
        assert values is not None
        return finish(batch, values, frames, fidx, n_fast, n_slow, used)

    return decode, fm


def _log_time_order(out: _Columns) -> None:
    """Put the rows in log-time order, stably (a no-op for the usual file in time order)."""
    lt = out.get("log_time")
    if lt.size < 2 or bool(np.all(lt[1:] >= lt[:-1])):
        return
    order = np.argsort(lt, kind="stable")
    for key, arr in out.arrays.items():
        out.arrays[key] = arr[: out.n][order]


def _completeness(mf: McapFile, topics: list[tuple[TopicInfo, TopicData]]) -> list[str]:
    """Notices where the file is incomplete or its counts disagree with what was read."""
    notices = []
    if mf.unfinished:
        total = sum(mf.counts.values()) if mf.counts else 0
        imu_info, imu = topics[0]
        promised = ""
        if mf.stated and all(c in mf.stated for c in imu_info.channel_ids):
            promised = f"; its statistics promised {sum(mf.stated[c] for c in imu_info.channel_ids)}"
        notices.append(
            f"unfinished recording: {total} messages recovered ({len(imu)} on {imu.topic}{promised}), "
            + mf.unfinished
        )
    notices += mf.notices
    if mf.stated is not None and not mf.unfinished:
        for info, data in topics:
            if not all(c in mf.stated for c in info.channel_ids):
                continue
            said = sum(mf.stated[c] for c in info.channel_ids)
            if said != len(data):
                notices.append(
                    f"the file's Statistics record counts {said} messages on {info.topic}, "
                    f"the file holds {len(data)}"
                )
    return notices


def _times(data: TopicData, options: ReadOptions, notes: dict[str, str], path: str) -> np.ndarray:
    if options.stamp == "header" and data.stamp_ns is None:
        notes[f"stamp {data.topic}"] = "its messages have no header stamp: log time used"
    t = data.times(options.stamp)
    if options.stamp == "header" and data.stamp_ns is not None and t.size > 1 and np.all(t == t[0]):
        raise LogError(
            f"every header stamp is {int(t[0])} ns: the publisher did not fill them",
            path=path,
            topic=data.topic,
            hint="read log times instead: --stamp log",
        )
    return t


def _drop_bad(
    t: np.ndarray,
    values: np.ndarray,
    what: str,
    topic: str,
    path: str,
    repair: bool,
    repairs: list[Repair],
    check_finite: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Refuse (or, on request, drop) NaN/inf rows and stamps out of order in a side topic."""
    if check_finite:
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            idx = np.flatnonzero(bad)
            if not repair:
                raise LogError(
                    f"{what} holds NaN or inf ({idx.size} message(s))",
                    path=path,
                    topic=topic,
                    index=int(idx[0]),
                    hint="pass --repair to drop such samples",
                )
            repairs.append(
                Repair(
                    f"dropped {idx.size} {what} message(s) with NaN or inf on {topic}",
                    tuple(idx[:100].tolist()),
                )
            )
            t, values = t[~bad], values[~bad]
    bad_t = find_bad_stamps(t)
    if bad_t.any():
        idx = np.flatnonzero(bad_t)
        if not repair:
            k = int(idx[0])
            how = "repeats" if t[k] == t[k - 1] else "goes backwards"
            raise LogError(
                f"{what} timestamp {how} ({int(t[k])} ns after {int(t[k - 1])} ns)",
                path=path,
                topic=topic,
                index=k,
                hint="pass --repair to drop such samples",
            )
        repairs.append(
            Repair(
                f"dropped {idx.size} {what} message(s) on {topic} whose timestamp repeats or goes backwards",
                tuple(idx[:100].tolist()),
            )
        )
        t, values = t[~bad_t], values[~bad_t]
    return t, values


def _latest(t_side: np.ndarray, t_imu: np.ndarray) -> np.ndarray:
    """Index of the latest side sample at or before each IMU time (-1: none yet)."""
    return np.searchsorted(t_side, t_imu, side="right") - 1


def read_mcap(path: str | Path, options: ReadOptions | None = None) -> ImuLog:
    """Read an MCAP log (see the module docstring) into a validated :class:`ImuLog`."""
    options = options or ReadOptions()
    path = Path(path)
    src = str(path)
    if options.stamp not in ("header", "log"):
        raise LogError(f"unknown stamp option {options.stamp!r} (header or log)", path=src)
    notes: dict[str, str] = {}
    repairs: list[Repair] = []
    with McapFile(path, salvage=options.repair) as mf:
        if mf.salvaged:
            repairs.append(Repair(mf.salvaged))
        topics = list_topics(mf)
        choice = choose_topics(topics, options, src)
        notes["format"] = f"MCAP, profile {mf.profile or '(none)'}, written by {mf.library or '(unknown)'}"
        notes["index"] = mf.index_note
        # The topics in one pass over the file; each one's errors are raised where it was read.
        truth_choice = choose_truth(mf, choice)
        wanted = [choice.imu, *(i for i in (choice.mag, truth_choice[0], choice.movement) if i is not None)]
        infos = [i for k, i in enumerate(wanted) if all(i is not j for j in wanted[:k])]
        decoded = read_topics(mf, infos, src)

        def read_once(mf: McapFile, info: TopicInfo, src: str) -> TopicData:
            got = next((d for i, d in zip(infos, decoded, strict=True) if i is info), None)
            if got is None:
                return read_topic(mf, info, src)
            if isinstance(got, LogError):
                raise got
            return got

        imu = read_once(mf, choice.imu, src)
        mag = read_once(mf, choice.mag, src) if choice.mag else None
        truth = read_truth(
            mf,
            choice,
            read_once,
            lambda d: _times(d, options, notes, src),
            imu.times(options.stamp),
            options.repair,
            repairs,
            src,
            chosen=truth_choice,
        )
        movement = read_once(mf, choice.movement, src) if choice.movement else None
        decoded.clear()  # what is not kept (a truth left out) goes now
        read = [(choice.imu, imu)] + [
            (i, d)
            for i, d in ((choice.mag, mag), (truth.topic, truth.data), (choice.movement, movement))
            if i and d is not None
        ]
        notices = _completeness(mf, read)
        # Only the ground truth itself is kept: its decoded messages were for the counts.
        del read
        truth = replace(truth, data=None)

    if len(imu) == 0:
        raise LogError("the topic has no messages", path=src, topic=imu.topic)
    t = _times(imu, options, notes, src)
    notes["imu_topic"] = choice.imu.describe()
    if choice.imu.notes:
        notes["imu_schema"] = "; ".join(choice.imu.notes)
    notes["imu_decoder"] = f"{imu.n_fast} messages by the numpy fixed-layout decoder, {imu.n_slow} by " + (
        ", ".join(sorted(imu.decoders - {"numpy fixed-layout"})) or "the official decoder"
    )
    notes["stamp"] = (
        "header stamps" if options.stamp == "header" and imu.stamp_ns is not None else "log times"
    )
    frame = imu.frame_ids[0] if imu.frame_ids else "imu"
    if len(imu.frame_ids) > 1:
        notes["frame_ids"] = f"the IMU messages name {len(imu.frame_ids)} frames: {', '.join(imu.frame_ids)}"
    if "ori_cov0" in imu.counted:
        has = imu.counted["ori_cov0"]
        if has:
            notes["orientation"] = (
                f"{has} of {len(imu)} IMU messages carry an orientation "
                "(orientation_covariance[0] != -1); it is the driver's estimate, "
                "not ground truth, and is ignored"
            )

    mag_b = mag_new = None
    if mag is not None and len(mag):
        raw = mag.columns["mag"]
        if options.policy.check_units and options.mag_unit is None:
            check_tesla(raw, path=src, topic=mag.topic)
        tm, vm = _drop_bad(
            _times(mag, options, notes, src), raw, "magnetometer", mag.topic, src, options.repair, repairs
        )
        if tm.size:
            mag_b, mag_new = align_mag(t, tm, vm)
            mag_b *= 1e6  # a copy already: no whole-log temporary for the unit
            used = np.count_nonzero(mag_new)
            rate = 1e9 / float(np.median(np.diff(tm))) if tm.size > 1 else float("nan")
            notes["mag_topic"] = choice.mag.describe() if choice.mag else mag.topic
            notes["mag_unit"] = MAG_UNIT_TESLA
            notes["mag"] = (
                f"{tm.size} samples (about {rate:.4g} Hz), tesla converted to microtesla; each IMU "
                f"sample takes the latest one at or before its stamp ({used} used, "
                f"{tm.size - used} superseded or after the last IMU sample)"
            )
        del raw, tm, vm  # the magnetometer's own messages, now on the IMU timeline
    mag = None

    if truth.topic is not None:
        notes["truth_topic"] = truth.topic.describe()
    if truth.why:
        notes["truth"] = truth.why

    mask = None
    if movement is not None and len(movement):
        tl, flag = _drop_bad(
            movement.log_time,
            movement.columns["flag"],
            "movement",
            movement.topic,
            src,
            options.repair,
            repairs,
        )
        j = _latest(tl, imu.log_time)
        mask = np.where(j >= 0, flag[np.maximum(j, 0), 0] != 0, False)
        notes["movement_topic"] = f"{movement.topic}: score mask, latest value at or before each IMU message"
    movement = None
    gyr, acc, imu_topic = imu.columns["gyr"], imu.columns["acc"], imu.topic
    del imu  # its log times, where the header stamps are the times

    return make_log(
        t,
        gyr,
        acc,
        mag_b,
        mag_new=mag_new,
        repair=options.repair,
        policy=options.policy,
        truth=truth.truth,
        score_mask=mask,
        frame_id=frame,
        name=path.stem,
        source=src,
        topic=imu_topic,
        provenance=notes,
        repairs=tuple(repairs),
        notices=tuple(notices),
        remarks=(truth.notice,) if truth.notice else (),
    )
