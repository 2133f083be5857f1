"""The MCAP container: records, chunks, indexes and CRCs, and where each channel's messages lie.

:class:`McapFile` opens a file, checks it (magic, record lengths, chunk CRCs, summary
CRC) and finds its schemas and channels, from the summary section when there is one and
by a linear scan of the records otherwise. :meth:`McapFile.batches` then yields, chunk
by chunk, a buffer and the offsets of the Message records of the asked-for channels in
it, read from the chunk's MessageIndex records where the file has them.

Nothing the file states about itself is trusted blindly, since only the chunks and the
summary carry CRCs: the message indexes of a chunk must account for every Message record
in it (checked the first time the chunk is read; a chunk whose indexes do not is read by
scanning its records instead, and :attr:`McapFile.notices` says so), counts only presize
arrays when the indexes bound them, and lengths are checked against what contains them.

Damage is a :class:`esekf.errors.LogError` naming the file and the byte offset: a file
that ends inside a record is truncated (a file that ends between records is an unfinished
recording, and is read: :attr:`McapFile.unfinished` says why), a chunk whose CRC does not
match is corrupt.
"""

from __future__ import annotations

import mmap
import os
import struct
import threading
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import TypeVar

import numpy as np
from mcap.records import Channel, Schema

from esekf.errors import LogError

__all__ = ["MAGIC", "Batch", "McapFile"]

T = TypeVar("T")

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 0x07, 0x08, 0x0B, 0x0F
_OP_NAMES = {
    0x01: "Header",
    0x02: "Footer",
    0x03: "Schema",
    0x04: "Channel",
    0x05: "Message",
    0x06: "Chunk",
    0x07: "MessageIndex",
    0x08: "ChunkIndex",
    0x09: "Attachment",
    0x0A: "AttachmentIndex",
    0x0B: "Statistics",
    0x0C: "Metadata",
    0x0D: "MetadataIndex",
    0x0E: "SummaryOffset",
    0x0F: "DataEnd",
}
# Summary-section records: in the data section (before DataEnd) they are damage.
_SUMMARY_OPS = frozenset({0x08, 0x0A, 0x0B, 0x0D, 0x0E})
_REC = struct.Struct("<BQ")
_FOOTER_SIZE = 9 + 20
# Message record header: opcode, length, channel id, sequence, log time, publish time.
MESSAGE_HEAD = np.dtype(
    {
        "names": ["op", "length", "channel", "log_time"],
        "formats": ["u1", "<u8", "<u2", "<u8"],
        "offsets": [0, 1, 9, 15],
        "itemsize": 31,
    }
)


def _opname(op: int) -> str:
    return _OP_NAMES.get(op, f"unknown (opcode 0x{op:02x})")


class _Bad(Exception):
    """A record field that runs past its record; turned into a LogError by the caller."""


class _Cursor:
    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf, pos: int, end: int) -> None:
        self.buf, self.pos, self.end = buf, pos, end

    def take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise _Bad()
        self.pos = p + n
        return p

    def u16(self) -> int:
        return struct.unpack_from("<H", self.buf, self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.buf, self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from("<Q", self.buf, self.take(8))[0]

    def raw(self, n: int) -> bytes:
        p = self.take(n)
        return bytes(self.buf[p : p + n])

    def text(self) -> str:
        return self.raw(self.u32()).decode("utf-8", errors="replace")

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        end = self.pos + n
        if end > self.end:
            raise _Bad()
        out = {}
        while self.pos < end:
            k = self.text()
            out[k] = self.text()
        if self.pos != end:
            raise _Bad()
        return out


@dataclass
class _Chunk:
    offset: int  # file offset of the Chunk record
    compression: str = ""
    data_start: int = 0
    data_len: int = 0
    uncompressed_size: int = 0
    crc: int = 0
    message_index: dict[int, int] | None = None  # channel id -> file offset of its MessageIndex
    scanned: dict[int, np.ndarray] | None = None  # channel id -> record offsets (linear scan)
    verified: bool = False  # its message indexes were found to list every message in it


@dataclass
class _Loose:
    """Message records outside chunks, between two chunks (or at the ends)."""

    start: int
    end: int
    offsets: dict[int, list[int]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Batch:
    """Message records of some channels lying in one buffer.

    ``buf``: the decompressed chunk (or a copy of the loose records); ``head``: the
    Message record headers (opcode, length, channel, log_time) at ``rec_pos``, in file
    order; ``where``: the chunk's file offset, for messages.
    """

    buf: bytes
    rec_pos: np.ndarray
    head: np.ndarray
    where: str

    @property
    def data_pos(self) -> np.ndarray:
        return self.rec_pos + 31

    @property
    def data_len(self) -> np.ndarray:
        return self.head["length"].astype(np.int64) - 22


class McapFile:
    """An opened, checked MCAP file. Use as a context manager (it maps the file)."""

    def __init__(self, path: str | Path, *, salvage: bool = False) -> None:
        self.path = str(path)
        self.salvage = salvage  # read the complete records of a truncated file
        self.salvaged: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] | None = None
        # Per-channel counts of the Statistics record: what the writer says it wrote.
        self.stated: dict[int, int] | None = None
        # Why the file is incomplete (no footer, or cut inside a record), None when whole.
        self.unfinished: str | None = None
        self._index_problems: dict[int, str] = {}  # chunk offset -> what is wrong with its index
        self._skipped: str | None = None  # records the linear scan could not use
        self._map_problems: list[int] = []  # chunks whose chunk index misplaces their indexes
        self.profile = ""
        self.library = ""
        self.index_note = ""
        self._segments: list[_Chunk | _Loose] = []
        self._local = threading.local()  # one zstd decompressor per thread
        # chunk offset -> its decompressed bytes, kept by first_message for the pass that
        # reads the topics next (the first chunk, which the truth's choice looks into)
        self._kept: dict[int, bytes] = {}
        try:
            self._file = open(path, "rb")
        except OSError as e:
            raise LogError(f"cannot open: {e.strerror or e}", path=self.path) from None
        try:
            self.size = Path(path).stat().st_size
            if self.size == 0:
                raise LogError("file is empty", path=self.path)
            self._mm = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
            self._open()
        except BaseException:
            self.close()
            raise

    # -- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        self._kept = {}
        mm = getattr(self, "_mm", None)
        if mm is not None:
            try:
                mm.close()
            except BufferError:  # a view is still alive; the GC closes it later
                pass
            self._mm = None
        self._file.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _error(self, problem: str, hint: str | None = None) -> LogError:
        return LogError(problem, path=self.path, hint=hint)

    # -- structure --------------------------------------------------------------------
    def _open(self) -> None:
        mm = self._mm
        if self.size < 8 or mm[:8] != MAGIC:
            raise self._error("not an MCAP file (bad magic bytes)")
        if self.size < 17:
            raise self._truncated(8, "the Header record")
        op, ln = _REC.unpack_from(mm, 8)
        if op != OP_HEADER:
            raise self._error(f"the first record is {_opname(op)}, not a Header: not a valid MCAP file")
        if 17 + ln > self.size:
            raise self._truncated(8, f"the Header record at byte 8 ({9 + ln} bytes)")
        try:
            c = _Cursor(mm, 17, 17 + ln)
            self.profile, self.library = c.text(), c.text()
        except _Bad:
            raise self._error("the Header record is malformed") from None
        if not self._read_summary():
            self._linear_scan()

    def _truncated(self, at: int, what: str) -> LogError:
        return self._error(
            f"truncated at byte {self.size}: the file ends inside {what}",
            hint=f"the recording was cut off; the records before byte {at} are complete: "
            "pass --repair to read those",
        )

    def _read_summary(self) -> bool:
        """Schemas, channels, statistics and chunk indexes from the summary; False if absent."""
        mm, size = self._mm, self.size
        fpos = size - 8 - _FOOTER_SIZE
        if fpos < 17 or mm[size - 8 : size] != MAGIC:
            return False
        op, ln = _REC.unpack_from(mm, fpos)
        if op != OP_FOOTER or ln != 20:
            return False
        summary_start, _summary_offsets, summary_crc = struct.unpack_from("<QQI", mm, fpos + 9)
        if summary_start == 0:
            self.index_note = "no summary section: read by a linear scan"
            return False
        if not 17 <= summary_start <= fpos:
            raise self._error(f"the footer points the summary at byte {summary_start}, outside the file")
        if summary_crc:
            got = zlib.crc32(mm[summary_start : fpos + 9 + 16])
            if got != summary_crc:
                raise self._error(
                    f"summary section CRC mismatch (stored 0x{summary_crc:08x}, computed 0x{got:08x}): "
                    "the file is corrupt"
                )
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        counts = None
        chunks: list[_Chunk] = []
        pos = summary_start
        while pos < fpos:
            if pos + 9 > fpos:
                raise self._error(f"malformed summary section at byte {pos}")
            op, ln = _REC.unpack_from(mm, pos)
            end = pos + 9 + ln
            if end > fpos:
                raise self._error(f"the {_opname(op)} record at byte {pos} runs past the summary section")
            c = _Cursor(mm, pos + 9, end)
            try:
                if op == OP_SCHEMA:
                    s = _read_schema(c)
                    schemas[s.id] = s
                elif op == OP_CHANNEL:
                    ch = _read_channel(c)
                    channels[ch.id] = ch
                elif op == OP_STATISTICS:
                    counts = self._statistics(c)
                elif op == OP_CHUNK_INDEX:
                    chunks.append(self._chunk_index(c))
            except _Bad:
                raise self._error(f"the {_opname(op)} record at byte {pos} is malformed") from None
            pos = end
        referenced = {cid for k in chunks for cid in (k.message_index or {})} | set(counts or {})
        if not chunks:
            # Messages outside chunks: only a scan finds them.
            self.index_note = "summary without chunk indexes: read by a linear scan"
            return False
        if (
            not channels
            or referenced - set(channels)
            or any(ch.schema_id and ch.schema_id not in schemas for ch in channels.values())
        ):
            # The writer did not repeat every channel and schema in the summary.
            self.index_note = "summary without all channels and schemas: read by a linear scan"
            return False
        # A chunk listed twice holds its messages once.
        chunks = list({k.offset: k for k in sorted(chunks, key=lambda k: k.offset)}.values())
        for k in chunks:
            self._check_chunk_record(k)
            self._find_message_indexes(k)
        self.schemas, self.channels = schemas, channels
        self._segments = list(chunks)
        self.stated = counts
        if all(k.message_index is not None for k in chunks):
            # What the indexes list (checked against each chunk as it is read) rather than the
            # Statistics record: a count of 0 there would hide a topic that has messages.
            counts = self._indexed_counts(chunks) or counts
        self.counts = counts
        indexed = all(k.message_index is not None for k in chunks)
        self.index_note = (
            "summary and message indexes" if indexed else "summary; chunks scanned (no message indexes)"
        )
        return True

    def _find_message_indexes(self, k: _Chunk) -> None:
        """Take the chunk's MessageIndex records from the file, right after the chunk.

        The chunk index's map of them is not covered by the chunk's CRC; when it names other
        records than those that follow the chunk, the records in the file win (and the chunk
        is checked against them when it is read).
        """
        mm, size = self._mm, self.size
        _, ln = _REC.unpack_from(mm, k.offset)
        pos = k.offset + 9 + ln
        found: dict[int, int] = {}
        while pos + 15 <= size and mm[pos] == OP_MESSAGE_INDEX:
            _, ln = _REC.unpack_from(mm, pos)
            cid = struct.unpack_from("<H", mm, pos + 9)[0]
            found.setdefault(cid, pos)
            pos += 9 + ln
        listed = k.message_index or {}
        if found and found != listed:
            if listed:
                self._map_problems.append(k.offset)
            # A record the map names but the walk missed (its header damaged) is kept: reading
            # the chunk then finds it wrong and scans the chunk.
            k.message_index = {**listed, **found}

    def _indexed_counts(self, chunks: list[_Chunk]) -> dict[int, int] | None:
        """Per-channel entry counts of the message indexes (None where one is unreadable)."""
        counts: dict[int, int] = {}
        for k in chunks:
            for cid, off in (k.message_index or {}).items():
                try:
                    n = self._index_entries(off, cid, k)[0]
                except LogError:
                    return None
                counts[cid] = counts.get(cid, 0) + n
        return counts

    def expected_count(self, channel_ids: Iterable[int]) -> int | None:
        """How many messages of these channels the chunks' indexes (or scans) list, if all do.

        Each index entry takes 16 bytes of the file, so the result is bounded by the file's
        size whatever the file claims; meant for presizing arrays, not as the truth.
        """
        want = set(channel_ids)
        total = 0
        for seg in self._segments:
            if isinstance(seg, _Loose):
                total += sum(len(seg.offsets.get(c, ())) for c in want)
            elif seg.scanned is not None:
                total += sum(seg.scanned[c].size for c in want if c in seg.scanned)
            elif seg.message_index is not None:
                for cid in want & set(seg.message_index):
                    try:
                        total += self._index_entries(seg.message_index[cid], cid, seg)[0]
                    except LogError:
                        return None
            else:
                return None
        return total

    @property
    def notices(self) -> list[str]:
        """Where the reading had to depart from what the file says: records the linear scan
        skipped, chunk indexes that misplace message indexes, chunks whose message indexes were
        bypassed (empty for a sound file)."""
        out = [self._skipped] if self._skipped else []
        if self._map_problems:
            at = ", ".join(str(o) for o in self._map_problems[:3])
            more = f" and {len(self._map_problems) - 3} more" if len(self._map_problems) > 3 else ""
            out.append(
                f"the summary's chunk index of the chunk(s) at byte {at}{more} names other message "
                "index records than follow the chunk: those that follow it were used"
            )
        items = sorted(self._index_problems.items())
        if len(items) == 1:
            off, why = items[0]
            out.append(
                f"the message indexes of the chunk at byte {off} do not match it ({why}): "
                "that chunk was read by scanning its records"
            )
        elif items:
            first = "; ".join(f"at byte {off}: {why}" for off, why in items[:3])
            more = f"; and {len(items) - 3} more" if len(items) > 3 else ""
            out.append(
                f"the message indexes of {len(items)} chunks do not match them ({first}{more}): "
                "those chunks were read by scanning their records"
            )
        return out

    def _statistics(self, c: _Cursor) -> dict[int, int]:
        c.take(8 + 2 + 4 * 4 + 8 + 8)
        n = c.u32()
        end = c.pos + n
        c.take(n)
        out = {}
        for p in range(end - n, end - 9, 10):
            cid, cnt = struct.unpack_from("<HQ", c.buf, p)
            out[cid] = cnt
        return out

    def _chunk_index(self, c: _Cursor) -> _Chunk:
        c.take(16)
        start = c.u64()
        c.take(8)
        n = c.u32()
        p = c.take(n)
        offsets = {}
        for q in range(p, p + n - 9, 10):
            cid, off = struct.unpack_from("<HQ", c.buf, q)
            offsets[cid] = off
        c.take(8)
        k = _Chunk(offset=start)
        k.compression = c.text()
        # An empty map means the writer wrote no message indexes: scan the chunk.
        k.message_index = offsets or None
        return k

    def _check_chunk_record(self, k: _Chunk) -> None:
        mm, size = self._mm, self.size
        if k.offset + 9 > size or mm[k.offset] != OP_CHUNK:
            raise self._error(
                f"the summary points at a chunk at byte {k.offset}, but there is none there: "
                "the summary is corrupt"
            )
        _, ln = _REC.unpack_from(mm, k.offset)
        self._parse_chunk(k, k.offset + 9, k.offset + 9 + ln, indexed=True)

    def _parse_chunk(self, k: _Chunk, start: int, end: int, *, indexed: bool = False) -> None:
        if end > self.size and indexed:
            # The file has its footer: not cut off, the record's length is wrong.
            raise self._error(
                f"the Chunk record at byte {k.offset} is {end - k.offset} bytes long, past the end "
                f"of the file ({self.size} bytes): the file is corrupt"
            )
        if end > self.size:
            raise self._truncated(k.offset, f"the Chunk record at byte {k.offset}")
        c = _Cursor(self._mm, start, end)
        try:
            c.take(16)
            k.uncompressed_size = c.u64()
            k.crc = c.u32()
            k.compression = c.text()
            k.data_len = c.u64()
            k.data_start = c.take(k.data_len)
        except _Bad:
            raise self._error(
                f"the Chunk record at byte {k.offset} is malformed: the file is corrupt"
            ) from None

    def _index_entries(self, off: int, cid: int, k: _Chunk) -> tuple[int, int]:
        """(entry count, byte offset of the entries) of a MessageIndex record."""
        mm = self._mm
        if off + 15 > self.size or mm[off] != OP_MESSAGE_INDEX:
            raise self._error(
                f"the message index of channel {cid} for the chunk at byte {k.offset} "
                f"is missing at byte {off}: the file is corrupt"
            )
        _, ln, ch, n = struct.unpack_from("<BQHI", mm, off)
        if ch != cid or off + 15 + n > self.size or 6 + n > ln:
            raise self._error(f"the message index at byte {off} is malformed: the file is corrupt")
        return n // 16, off + 15

    def _linear_scan(self) -> None:
        mm, size = self._mm, self.size
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        segments: list[_Chunk | _Loose] = []
        loose: _Loose | None = None
        data_end = None
        skipped: list[tuple[int, int, int]] = []  # (opcode, offset, length) of records passed over
        pos = 8
        closed = False
        while pos < size:
            cut = None
            if pos + 9 > size:
                cut = f"the record header at byte {pos}"
            else:
                op, ln = _REC.unpack_from(mm, pos)
                end = pos + 9 + ln
                if end > size:
                    cut = f"the {_opname(op)} record at byte {pos} ({9 + ln} bytes)"
            if cut is not None:
                if not self.salvage:
                    raise self._truncated(pos, cut)
                self.unfinished = f"the file is truncated at byte {size}, inside {cut}"
                self.salvaged = f"{self.unfinished}: read the records before it"
                break
            c = _Cursor(mm, pos + 9, end)
            if op not in _OP_NAMES or (op in _SUMMARY_OPS and data_end is None) or not _well_formed(op, c):
                # Readers skip records they do not know; a damaged opcode looks like one, and
                # may have been a chunk: say so.
                skipped.append((op, pos, 9 + ln))
                pos = end
                continue
            try:
                if op == OP_SCHEMA:
                    s = _read_schema(c)
                    schemas[s.id] = s
                elif op == OP_CHANNEL:
                    ch = _read_channel(c)
                    channels[ch.id] = ch
                elif op == OP_MESSAGE:
                    if ln < 22:
                        raise _Bad()
                    cid = struct.unpack_from("<H", mm, pos + 9)[0]
                    if loose is None:
                        loose = _Loose(pos, end)
                        segments.append(loose)
                    loose.end = end
                    loose.offsets.setdefault(cid, []).append(pos)
                    counts[cid] = counts.get(cid, 0) + 1
                elif op == OP_CHUNK:
                    loose = None
                    k = _Chunk(offset=pos)
                    self._parse_chunk(k, pos + 9, end)
                    data = self._decompress(k)
                    found, inner_schemas, inner_channels = _scan_chunk(data, k.offset, self.path)
                    schemas.update(inner_schemas)
                    channels.update(inner_channels)
                    k.scanned = {cid: np.asarray(v, np.int64) for cid, v in found.items()}
                    for cid, v in found.items():
                        counts[cid] = counts.get(cid, 0) + len(v)
                    segments.append(k)
                elif op == OP_DATA_END:
                    data_end = (pos, c.u32())
                elif op == OP_STATISTICS:
                    # A summary section cut off before its footer still says what was written.
                    self.stated = self._statistics(c)
                elif op == OP_FOOTER:
                    if end + 8 > size and self.salvage:
                        self.unfinished = f"the file is truncated at byte {size}, inside the closing magic"
                        self.salvaged = self.unfinished
                        break
                    if end + 8 > size:
                        raise self._truncated(end, "the closing magic")
                    if mm[end : end + 8] != MAGIC:
                        raise self._error(f"bad closing magic at byte {end}: not a valid MCAP file")
                    closed = True
                    break
            except _Bad:
                raise self._error(
                    f"the {_opname(op)} record at byte {pos} is malformed: the file is corrupt"
                ) from None
            pos = end
        if data_end is not None and data_end[1]:
            got = zlib.crc32(mm[: data_end[0]])
            if got != data_end[1]:
                raise self._error(
                    f"data section CRC mismatch (stored 0x{data_end[1]:08x}, computed "
                    f"0x{got:08x}): the file is corrupt"
                )
        for ch in channels.values():
            if ch.schema_id and ch.schema_id not in schemas:
                raise self._error(
                    f"channel {ch.id} ({ch.topic}) refers to schema {ch.schema_id}, "
                    "which the file does not define"
                )
        self.schemas, self.channels, self.counts = schemas, channels, counts
        self._segments = segments
        if skipped:
            op, at, ln = skipped[0]
            what = "no known type" if op not in _OP_NAMES else f"a misplaced or malformed {_OP_NAMES[op]}"
            self._skipped = (
                f"{len(skipped)} record(s) of the data section were skipped, the first at byte {at} "
                f"({ln} bytes, opcode 0x{op:02x}: {what}); any messages they held are missing"
            )
        note = self.index_note or "no summary: read by a linear scan"
        if self.salvaged:
            note = f"{self.salvaged} (linear scan)"
        elif not closed:
            self.unfinished = "the file has no footer/summary"
            note = (
                f"no footer (an unfinished recording?): read by a linear scan up to byte {pos}, "
                "where the records end"
            )
        self.index_note = note

    # -- chunks -----------------------------------------------------------------------
    def _release(self, start: int, length: int) -> None:
        """Let the pages of bytes [start, start + length) of the map go (the data is copied
        out): read once, a long log's file would otherwise stay resident as it is read."""
        mm = self._mm
        if mm is None or length <= 0 or not hasattr(mm, "madvise"):
            return
        first = start - start % mmap.PAGESIZE
        try:
            mm.madvise(mmap.MADV_DONTNEED, first, min(start + length, self.size) - first)
        except (OSError, ValueError, AttributeError):  # an advice only: never fatal
            pass

    def _decompress(self, k: _Chunk) -> bytes:
        raw = self._mm[k.data_start : k.data_start + k.data_len]
        self._release(k.data_start, k.data_len)
        where = f"the chunk at byte {k.offset}"
        try:
            if k.compression == "":
                data = raw
            elif k.compression == "zstd":
                import zstandard

                dctx = getattr(self._local, "zstd", None)
                if dctx is None:
                    dctx = self._local.zstd = zstandard.ZstdDecompressor()
                # The record's size is unchecked: a frame that states its own must agree
                # before anything that large is allocated.
                said = zstandard.frame_content_size(raw)
                if said >= 0 and said != k.uncompressed_size:
                    raise self._error(
                        f"{where} says {k.uncompressed_size} bytes uncompressed, its zstd frame "
                        f"{said}: the file is corrupt"
                    )
                data = dctx.decompress(raw, max_output_size=k.uncompressed_size)
            elif k.compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(raw)
            else:
                raise self._error(f"{where} uses compression {k.compression!r}; supported: zstd, lz4, none")
        except LogError:
            raise
        except ImportError as e:
            raise self._error(
                f"{where} is {k.compression}-compressed and {e.name} is not installed"
            ) from None
        except Exception as e:
            raise self._error(
                f"{where} does not decompress ({k.compression}: {e}): the file is corrupt"
            ) from None
        if len(data) != k.uncompressed_size:
            raise self._error(
                f"{where} decompresses to {len(data)} bytes, its record says "
                f"{k.uncompressed_size}: the file is corrupt"
            )
        if k.crc:
            got = zlib.crc32(data)
            if got != k.crc:
                raise self._error(
                    f"CRC mismatch in {where} (stored 0x{k.crc:08x}, computed 0x{got:08x}): "
                    "the file is corrupt"
                )
        return data

    # -- messages ---------------------------------------------------------------------
    def _wanted(self, seg: _Chunk | _Loose, want: list[int]) -> bool:
        if isinstance(seg, _Loose):
            return any(c in seg.offsets for c in want)
        if seg.scanned is not None:
            return any(c in seg.scanned for c in want)
        if seg.message_index is not None:
            return any(c in seg.message_index for c in want)
        return True

    def _load(self, seg: _Chunk | _Loose, want: list[int]) -> Batch | None:
        """The segment's buffer and the wanted Message records in it (None if there are none)."""
        want_arr = np.asarray(want, np.uint16)
        if isinstance(seg, _Loose):
            pos = [p for cid in want for p in seg.offsets.get(cid, ())]
            buf = self._mm[seg.start : seg.end]
            self._release(seg.start, seg.end - seg.start)
            rec = np.sort(np.asarray(pos, np.int64)) - seg.start
            return self._batch(buf, rec, want_arr, f"the messages at bytes {seg.start}-{seg.end}")
        where = f"the chunk at byte {seg.offset}"
        data = self._kept.pop(seg.offset, None)
        if data is None:
            data = self._decompress(seg)
        rec = None
        checked = False
        if seg.scanned is None and seg.message_index is not None:
            listed = self._checked_index(seg, data, want)
            if listed is not None:
                parts = [listed[c] for c in want if c in listed]
                rec = np.concatenate(parts) if parts else np.zeros(0, np.int64)
                if rec.size > 1 and np.any(rec[1:] < rec[:-1]):
                    rec.sort()
                checked = True
        if rec is None:
            if seg.scanned is None:
                found, _, _ = _scan_chunk(data, seg.offset, self.path)
                # Keep where each channel's messages are: reading the next topic skips the
                # scan (and chunks without any of its messages).
                seg.scanned = {c: np.asarray(v, np.int64) for c, v in found.items()}
            parts = [seg.scanned[c] for c in want if c in seg.scanned]
            if not parts:
                return None
            rec = np.sort(np.concatenate(parts))
        if rec.size == 0:
            return None
        return self._batch(data, rec, want_arr, where, checked=checked)


    def _checked_index(self, seg: _Chunk, data: bytes, want: list[int]) -> dict[int, np.ndarray] | None:
        """Record offsets per channel from the chunk's message indexes, or None when they do
        not list exactly the chunk's Message records (checked on the chunk's first read;
        such a chunk is scanned from then on, and the reason kept for :attr:`notices`)."""
        index = seg.message_index or {}
        try:
            if seg.verified:
                return {c: self._index_offsets(seg, c) for c in want if c in index}
            listed = {c: self._index_offsets(seg, c) for c in index}
            why = _index_mismatch(data, listed)
        except LogError as e:
            why = e.problem.removesuffix(": the file is corrupt")
        if why is None:
            seg.verified = True
            return listed
        self._index_problems[seg.offset] = why
        return None

    def _index_offsets(self, seg: _Chunk, cid: int) -> np.ndarray:
        n, at = self._index_entries(seg.message_index[cid], cid, seg)  # type: ignore[index]
        entries = self._mm[at : at + 16 * n]
        self._release(at, 16 * n)
        return np.frombuffer(entries, "<u8").reshape(n, 2)[:, 1].astype(np.int64)

    def map_batches(
        self, channel_ids: Iterable[int], fn: Callable[[Batch], T], *, threads: int | None = None
    ) -> Iterator[T]:
        """``fn`` of each :class:`Batch` of ``channel_ids``' messages, in file order.

        Chunks are decompressed, checked and handed to ``fn`` on worker threads
        (decompression, CRCs and numpy gathers release the GIL); results come back in
        file order, at most a few chunks ahead of the consumer.
        """
        want = sorted(set(channel_ids))
        segs = [s for s in self._segments if want and self._wanted(s, want)]
        if threads is None:
            threads = min(4, os.cpu_count() or 1)

        def job(seg):
            b = self._load(seg, want)
            return None if b is None else (fn(b),)

        if threads <= 1 or len(segs) <= 1:
            for seg in segs:
                r = job(seg)
                if r is not None:
                    yield r[0]
            return
        ex = ThreadPoolExecutor(threads, thread_name_prefix="mcap")
        try:
            pending: deque = deque()
            it = iter(segs)
            for seg in islice(it, 2 * threads):
                pending.append(ex.submit(job, seg))
            while pending:
                r = pending.popleft().result()
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(ex.submit(job, nxt))
                if r is not None:
                    yield r[0]
        finally:
            ex.shutdown(wait=True, cancel_futures=True)

    def batches(self, channel_ids: Iterable[int]) -> Iterator[Batch]:
        """The :class:`Batch` es of ``channel_ids``' messages, chunk by chunk in file order."""
        return self.map_batches(channel_ids, lambda b: b, threads=1)

    def first_message(self, channel_id: int) -> bytes | None:
        """The serialized data of the channel's first message in file order, or None. Its
        chunk's bytes are kept for the next read of that chunk (one chunk at a time)."""
        for seg in self._segments:
            if not self._wanted(seg, [channel_id]):
                continue
            b = self._load(seg, [channel_id])
            if b is None:
                continue
            if isinstance(seg, _Chunk):
                self._kept = {seg.offset: b.buf}
            d, n = int(b.data_pos[0]), int(b.data_len[0])
            return bytes(b.buf[d : d + n])
        return None

    def _batch(
        self, buf: bytes, rec: np.ndarray, want: np.ndarray, where: str, *, checked: bool = False
    ) -> Batch:
        """The Batch of records ``rec``; ``checked``: already found to be whole Message records
        of the wanted channels (by :func:`_index_mismatch`), so not checked again."""
        n = len(buf)
        if rec.size and (rec[0] < 0 or rec[-1] + 31 > n):
            raise self._error(f"a message index points outside {where}: the file is corrupt")
        stride = int(rec[1] - rec[0]) if rec.size > 1 else 0
        if rec.size > 1 and stride >= 31 and bool(np.all(np.diff(rec) == stride)):
            # Evenly spaced records (one channel, one size): a view, no copy.
            head = np.ndarray((rec.size,), MESSAGE_HEAD, buffer=buf, offset=int(rec[0]), strides=(stride,))
        else:
            head = np.ndarray((max(n - 30, 0),), MESSAGE_HEAD, buffer=buf, strides=(1,))[rec]
        if checked:
            return Batch(buf, rec, head, where)
        length = head["length"]
        chan = head["channel"]
        other = (chan != want[0]) if want.size == 1 else ~np.isin(chan, want)
        bad = (head["op"] != OP_MESSAGE) | (length < 22) | (length > np.uint64(n)) | other
        if not bad.any():
            bad = rec + 9 + length.astype(np.int64) > n
        if bad.any():
            k = int(np.argmax(bad))
            raise self._error(
                f"the message index points at byte {int(rec[k])} of {where}, where there "
                "is no message of the channel: the file is corrupt"
            )
        return Batch(buf, rec, head, where)


def _well_formed(op: int, c: _Cursor) -> bool:
    """Whether a MessageIndex, Metadata or Attachment record (which the reader passes over)
    fills its record exactly, as a record whose opcode was damaged would not."""
    start = c.pos
    try:
        if op == OP_MESSAGE_INDEX:
            c.u16()
            c.take(c.u32())
        elif op == 0x0C:  # Metadata
            c.text()
            c.str_map()
        elif op == 0x09:  # Attachment
            c.take(16)
            c.text()
            c.text()
            c.take(c.u64())
            c.take(4)
        else:
            return True
        return c.pos == c.end
    except _Bad:
        return False
    finally:
        c.pos = start


def _read_schema(c: _Cursor) -> Schema:
    sid = c.u16()
    name, encoding = c.text(), c.text()
    data = c.raw(c.u32())
    return Schema(id=sid, name=name, encoding=encoding, data=data)


def _read_channel(c: _Cursor) -> Channel:
    cid, sid = c.u16(), c.u16()
    topic, enc = c.text(), c.text()
    return Channel(id=cid, topic=topic, message_encoding=enc, metadata=c.str_map(), schema_id=sid)


def _index_mismatch(data: bytes, listed: dict[int, np.ndarray]) -> str | None:
    """What is wrong with message indexes ``listed`` (channel -> record offsets) of the
    decompressed chunk ``data``, or None when they list exactly its Message records.

    The listed records must tile the chunk, apart from the records between them, which
    are walked and must not be messages: a message no index lists is found that way.
    """
    n = len(data)
    cids = list(listed)
    rec = np.concatenate([listed[c] for c in cids]) if cids else np.zeros(0, np.int64)
    if rec.size == 0:
        return _messages_in(data, 0, n)
    owner = (
        np.uint16(cids[0])
        if len(cids) == 1
        else np.concatenate([np.full(listed[c].size, c, np.uint16) for c in cids])
    )
    if rec.size > 1 and np.any(rec[1:] <= rec[:-1]):
        order = np.argsort(rec, kind="stable")  # sorted runs, one per channel: cheap
        rec = rec[order]
        owner = owner if np.ndim(owner) == 0 else owner[order]
        if np.any(rec[1:] == rec[:-1]):
            return f"a message at offset {int(rec[np.argmax(rec[1:] == rec[:-1])])} is listed twice"
    if rec[0] < 0 or rec[-1] + 31 > n:
        return "an entry points outside the chunk"
    step = int(rec[1] - rec[0]) if rec.size > 1 else 0
    if rec.size > 1 and step >= 31 and bool(np.all(rec[1:] - rec[:-1] == step)):
        # Evenly spaced records (one channel, one size): views, no gather.
        head = np.ndarray((rec.size,), MESSAGE_HEAD, buffer=data, offset=int(rec[0]), strides=(step,))
        op, length, chan = head["op"], head["length"], head["channel"]
    else:
        op = np.frombuffer(data, np.uint8)[rec]
        length = np.ndarray((n - 8,), "<u8", buffer=data, strides=(1,))[rec + 1]
        chan = np.ndarray((n - 10,), "<u2", buffer=data, strides=(1,))[rec + 9]
    bad = (op != OP_MESSAGE) | (chan != owner) | (length < 22) | (length > np.uint64(n))
    if bad.any():
        k = int(np.argmax(bad))
        cid = int(np.broadcast_to(owner, rec.shape)[k])
        return f"the entry for offset {int(rec[k])} points at no message of channel {cid}"
    ends = rec + 9 + length.astype(np.int64)
    if ends[-1] > n or np.any(ends[:-1] > rec[1:]):
        return "entries point at overlapping records"
    gaps = np.flatnonzero(ends[:-1] != rec[1:])
    regions = [(0, int(rec[0]))] + [(int(ends[i]), int(rec[i + 1])) for i in gaps] + [(int(ends[-1]), n)]
    for a, b in regions:
        why = _messages_in(data, a, b)
        if why is not None:
            return why
    return None


def _messages_in(data: bytes, a: int, b: int) -> str | None:
    """Why the records in ``data[a:b]`` are not a run of whole non-message records, or None."""
    pos = a
    while pos < b:
        if pos + 9 > b:
            return f"the records at offset {pos} do not line up"
        op, ln = _REC.unpack_from(data, pos)
        if op == OP_MESSAGE:
            cid = struct.unpack_from("<H", data, pos + 9)[0] if pos + 11 <= b else -1
            return f"a message of channel {cid} at offset {pos} is in no index"
        pos += 9 + ln
    return None if pos == b else f"the records at offset {a} do not line up"


def _scan_chunk(data: bytes, offset: int, path: str):
    """Schemas, channels and Message record offsets (per channel) inside a chunk."""
    found: dict[int, list[int]] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    n = len(data)
    pos = 0
    unpack = _REC.unpack_from
    unpack_cid = struct.Struct("<H").unpack_from
    while pos < n:
        if pos + 9 > n:
            break
        op, ln = unpack(data, pos)
        end = pos + 9 + ln
        if end > n:
            break
        if op == OP_MESSAGE:
            if ln < 22:
                break
            cid = unpack_cid(data, pos + 9)[0]
            lst = found.get(cid)
            if lst is None:
                found[cid] = lst = []
            lst.append(pos)
        elif op in (OP_SCHEMA, OP_CHANNEL):
            c = _Cursor(data, pos + 9, end)
            try:
                if op == OP_SCHEMA:
                    s = _read_schema(c)
                    schemas[s.id] = s
                else:
                    ch = _read_channel(c)
                    channels[ch.id] = ch
            except _Bad:
                break
        pos = end
    if pos != n:
        raise LogError(
            f"the records inside the chunk at byte {offset} are malformed at offset {pos}: "
            "the file is corrupt",
            path=path,
        )
    return found, schemas, channels
