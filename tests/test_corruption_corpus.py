"""A seeded corruption corpus of the bundled sample: every damaged variant either reads with
the same data as the intact file, or ends in the project's one-line LogError, or reads
fewer samples with a notice; never another exception, a hang, or fewer samples silently.

The base files are cut from the sample (a few seconds of every topic, the messages' bytes
as recorded) and rewritten with the mcap Writer in small chunks, so that a few hundred
variants read in about a minute: one file with its summary and indexes (zstd), one without
any summary (lz4, read by a linear scan). Variants: bit flips (anywhere, and in the bytes
outside chunk payloads, where no CRC guards), truncations, zeroed ranges, duplicated
chunks, huge record lengths, and edited Statistics, ChunkIndex and MessageIndex records
(with the summary CRC recomputed or zeroed, as a writer that skips it leaves it).
Most variants are read in this process; a handful go through the command line for the
exit code and the one line on stderr.
"""

from __future__ import annotations

import collections
import io
import signal
import struct
import zlib

import numpy as np
import pytest
from cli_logs import SAMPLE, run_cli
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from esekf.errors import LogError
from esekf.readers import read_log

pytestmark = pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")

SEED = 20261217
WINDOW_S = (40.0, 46.0)  # of the sample's log time: rest and motion, every topic
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_DATA_END, OP_FOOTER = 0x0F, 0x02
TIME_LIMIT_S = 20  # per variant: far above a read of the base file, so only a hang hits it


def _records(raw) -> list[tuple[int, int, int]]:
    out, pos = [], 8
    while pos + 9 <= len(raw) - 8:
        op, ln = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        out.append((op, pos, pos + 9 + ln))
        pos += 9 + ln
    return out


def _cut_sample(summary: bool) -> bytes:
    """The sample's messages in WINDOW_S, rewritten with the mcap Writer in small chunks."""
    with SAMPLE.open("rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        t0 = s.statistics.message_start_time
        lo, hi = (t0 + int(w * 1e9) for w in WINDOW_S)
        msgs = list(r.iter_messages(starting_at=lo, ending_before=hi))
        # /movement changes rarely: its latest value before the window starts it.
        first = [m for _, ch, m in r.iter_messages(topics=["/movement"], ending_before=lo)][-1:]
    buf = io.BytesIO()
    kw = (
        {"compression": CompressionType.ZSTD, "chunk_size": 48 * 1024}
        if summary
        else {
            "compression": CompressionType.LZ4,
            "chunk_size": 64 * 1024,
            "index_types": IndexType.NONE,
            "use_statistics": False,
            "use_summary_offsets": False,
            "repeat_channels": False,
            "repeat_schemas": False,
        }
    )
    w = Writer(buf, **kw)
    w.start(profile="ros2", library="esekf corruption corpus")
    ids = {}
    for sid, sc in sorted(s.schemas.items()):
        ids[("s", sid)] = w.register_schema(sc.name, sc.encoding, sc.data)
    for cid, ch in sorted(s.channels.items()):
        ids[cid] = w.register_channel(ch.topic, ch.message_encoding, ids[("s", ch.schema_id)], ch.metadata)
    move = next(c for c, ch in s.channels.items() if ch.topic == "/movement")
    for m in first:
        w.add_message(ids[move], log_time=lo, publish_time=lo, sequence=m.sequence, data=m.data)
    for _, ch, m in msgs:
        w.add_message(
            ids[ch.id], log_time=m.log_time, publish_time=m.publish_time, sequence=m.sequence, data=m.data
        )
    w.finish()
    return buf.getvalue()


def _fix_summary_crc(v: bytearray, zero: bool = False) -> bytearray:
    fpos = len(v) - 8 - 29
    start = struct.unpack_from("<Q", v, fpos + 9)[0]
    crc = 0 if zero else zlib.crc32(v[start : fpos + 9 + 16])
    struct.pack_into("<I", v, fpos + 9 + 16, crc)
    return v


def _variants(raw: bytes, summary: bool, rng: np.random.Generator):
    """(name, bytes) of the damaged variants of one base file."""
    recs = _records(raw)
    n = len(raw)
    chunks = [(s, e) for op, s, e in recs if op == OP_CHUNK]
    # Bytes no CRC guards: everything but the chunks' compressed payloads.
    exposed = []
    for op, s, e in recs:
        if op == OP_CHUNK:
            hdr = s + 9 + 8 + 8 + 8 + 4
            clen = struct.unpack_from("<I", raw, hdr)[0]
            exposed += range(s, hdr + 4 + clen + 8)
        else:
            exposed += range(s, e)
    exposed = np.array(exposed + list(range(n - 8, n)))
    out = []

    def flip(at: int, bit: int):
        v = bytearray(raw)
        v[at] ^= 1 << bit
        return v

    for _ in range(50):
        at = int(rng.integers(0, n))
        out.append((f"flip@{at}", flip(at, int(rng.integers(8)))))
    for _ in range(80 if summary else 40):
        at = int(rng.choice(exposed))
        out.append((f"flip-exposed@{at}", flip(at, int(rng.integers(8)))))
    for _ in range(25):
        cut = int(rng.integers(8, n))
        out.append((f"cut@{cut}", raw[:cut]))
    for op, _, e in [recs[i] for i in rng.choice(len(recs), size=min(15, len(recs)), replace=False)]:
        out.append((f"cut-after-op{op:02x}@{e}", raw[:e]))
    for _ in range(25):
        a = int(rng.integers(8, n))
        b = min(n, a + int(rng.integers(1, 4096)))
        v = bytearray(raw)
        v[a:b] = bytes(b - a)
        out.append((f"zero@{a}-{b}", v))
    for _ in range(25):
        op, s, e = recs[int(rng.integers(len(recs)))]
        v = bytearray(raw)
        big = [2**63 - 1, 2**64 - 1, 2**40, n, n - s, 0][int(rng.integers(6))]
        struct.pack_into("<Q", v, s + 1, big)
        out.append((f"length-op{op:02x}@{s}={big}", v))
    for s, e in [chunks[i] for i in rng.choice(len(chunks), size=min(5, len(chunks)), replace=False)]:
        if summary:
            # A copy of the chunk (and its indexes) before DataEnd: no index names it.
            idx_end = next(st for op, st, _ in recs if st >= e and op != OP_MESSAGE_INDEX)
            de = next(st for op, st, _ in recs if op == OP_DATA_END)
            v = bytearray(raw[:de] + raw[s:idx_end] + raw[de:])
            shift = idx_end - s
            fpos = len(v) - 8 - 29
            for k in (0, 8):
                val = struct.unpack_from("<Q", v, fpos + 9 + k)[0]
                struct.pack_into("<Q", v, fpos + 9 + k, val + shift if val else 0)
            # The summary offsets point into the summary, which moved as a whole.
            so = struct.unpack_from("<Q", v, fpos + 9 + 8)[0]
            pos = so
            while so and pos < fpos:
                op, ln = v[pos], struct.unpack_from("<Q", v, pos + 1)[0]
                if op == 0x0E:
                    struct.pack_into("<Q", v, pos + 10, struct.unpack_from("<Q", v, pos + 10)[0] + shift)
                pos += 9 + ln
            out.append((f"dup-chunk@{s}", _fix_summary_crc(v)))
        else:
            out.append((f"dup-chunk@{s}", raw[:e] + raw[s:e] + raw[e:]))
    if summary:
        out += _summary_edits(raw, recs, rng)
    return out


def _summary_edits(raw: bytes, recs, rng):
    out = []
    stats = next(s for op, s, _ in recs if op == OP_STATISTICS)
    map_at = stats + 9 + 8 + 2 + 4 * 4 + 8 + 8 + 4
    n_map = struct.unpack_from("<I", raw, map_at - 4)[0] // 10
    for _ in range(20):
        v = bytearray(raw)
        k = int(rng.integers(n_map))
        cid, cnt = struct.unpack_from("<HQ", v, map_at + 10 * k)
        new = [0, 1, cnt - 1, cnt + 1, 10**9, 2**62, 2**64 - 1][int(rng.integers(7))]
        struct.pack_into("<HQ", v, map_at + 10 * k, cid, new)
        zero = bool(rng.integers(2))
        out.append((f"stats-ch{cid}={new}-crc{'0' if zero else '='}", _fix_summary_crc(v, zero)))
    cidx = [s for op, s, _ in recs if op == OP_CHUNK_INDEX]
    for _ in range(20):
        v = bytearray(raw)
        s = cidx[int(rng.integers(len(cidx)))]
        # ChunkIndex: start, end time, chunk offset, chunk length, map length, map ...
        field = str(rng.choice(["offset", "length", "map-offset", "map-channel"]))
        if field == "offset":
            at, size = s + 9 + 16, 8
        elif field == "length":
            at, size = s + 9 + 24, 8
        else:
            k = int(rng.integers(struct.unpack_from("<I", v, s + 9 + 32)[0] // 10))
            at = s + 9 + 36 + 10 * k + (2 if field == "map-offset" else 0)
            size = 8 if field == "map-offset" else 2
        old = int.from_bytes(v[at : at + size], "little")
        new = [0, old + 1, old - 1, old + 10**6, 2 ** (8 * size) - 1][int(rng.integers(5))] % 2 ** (8 * size)
        v[at : at + size] = new.to_bytes(size, "little")
        out.append((f"chunkindex-{field}@{s}={new}", _fix_summary_crc(v, bool(rng.integers(2)))))
    midx = [(s, e) for op, s, e in recs if op == OP_MESSAGE_INDEX]
    for _ in range(30):
        s, e = midx[int(rng.integers(len(midx)))]
        v = bytearray(raw)
        n = struct.unpack_from("<I", v, s + 11)[0] // 16
        kind = str(rng.choice(["count", "offset", "swap", "drop"]))
        if kind == "count" or n < 2:
            struct.pack_into("<I", v, s + 11, int(rng.choice([0, 16 * (n - 1), 16 * (n + 1), 2**32 - 1])))
        elif kind == "offset":
            k = int(rng.integers(n))
            struct.pack_into("<Q", v, s + 15 + 16 * k + 8, int(rng.integers(0, 2**20)))
        elif kind == "swap":
            i, j = sorted(int(x) for x in rng.choice(n, size=2, replace=False))
            a, b = s + 15 + 16 * i + 8, s + 15 + 16 * j + 8
            v[a : a + 8], v[b : b + 8] = raw[b : b + 8], raw[a : a + 8]
            if raw[a : a + 8] == raw[b : b + 8]:
                continue
        else:
            k = int(rng.integers(n))
            body = raw[s + 15 : e]
            v[s + 15 : e] = body[: 16 * k] + body[16 * (k + 1) :] + body[-16:]
            struct.pack_into("<I", v, s + 11, 16 * (n - 1))
        out.append((f"msgindex-{kind}@{s}", v))
    return out


def _signature(log) -> tuple:
    return (
        log.t_ns,
        log.gyr_b,
        log.acc_b,
        log.mag_b,
        log.mag_new,
        None if log.truth is None else log.truth.t_ns,
        None if log.truth is None else log.truth.q_rb_wxyz,
        log.score_mask,
    )


def _same(a: tuple, b: tuple) -> bool:
    return all(
        (x is None and y is None)
        or (x is not None and y is not None and x.shape == y.shape and np.array_equal(x, y, equal_nan=True))
        for x, y in zip(a, b, strict=True)
    )


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def _classify(path, intact: tuple, **kw) -> tuple[str, str]:
    """(outcome, detail) of reading one variant."""
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT_S)
    try:
        log = read_log(path, **kw)
    except LogError as e:
        text = str(e)
        if "\n" in text:
            return "BAD multi-line error", text
        return "error", text
    except _Hang:
        return "BAD hang", f"no answer in {TIME_LIMIT_S} s"
    except Exception as e:  # the failure this corpus hunts
        return "BAD exception", f"{type(e).__name__}: {e}"
    finally:
        signal.alarm(0)
    said = tuple(log.notices) + tuple(log.remarks) + tuple(str(r) for r in log.repairs)
    got = _signature(log)
    if _same(got, intact):
        return ("same, with a notice" if said else "same"), "; ".join(said)
    if len(log) < len(intact[0]) and said:
        return "fewer, with a notice", f"{len(log)} of {len(intact[0])}: {said[0]}"
    return "BAD " + ("fewer silently" if len(log) < len(intact[0]) else "other data"), (
        f"{len(log)} of {len(intact[0])} samples; notices: {said}"
    )


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("corpus")
    rng = np.random.default_rng(SEED)
    bases = {}
    for name, summary in (("indexed", True), ("scanned", False)):
        raw = _cut_sample(summary)
        path = d / f"{name}.mcap"
        path.write_bytes(raw)
        log = read_log(path)
        assert log.notices == () and len(log) > 1000, (name, log.notices)
        bases[name] = (raw, _signature(log), _variants(raw, summary, rng))
    return d, bases


def test_every_variant_reads_the_same_or_says_why(corpus):
    d, bases = corpus
    outcomes: collections.Counter = collections.Counter()
    bad = []
    total = 0
    for name, (_, intact, variants) in bases.items():
        for vname, data in variants:
            total += 1
            path = d / "variant.mcap"
            path.write_bytes(bytes(data))
            outcome, detail = _classify(path, intact)
            if outcome == "error" and "--repair" in detail:
                # Refused as cut off: with --repair what is there is read, and said.
                outcomes[f"{name}: error naming --repair"] += 1
                outcome, detail = _classify(path, intact, repair=True)
                outcome = f"with --repair: {outcome}"
            outcomes[f"{name}: {outcome}"] += 1
            if "BAD" in outcome:
                bad.append(f"{name} {vname}: {outcome}: {detail}")
    report = "\n".join(f"  {k}: {v}" for k, v in sorted(outcomes.items()))
    print(f"\ncorruption corpus: {total} variants\n{report}")
    assert not bad, f"{len(bad)} of {total} variants misbehave:\n" + "\n".join(bad[:20])
    assert total >= 300


def test_a_few_variants_through_the_command_line(corpus, tmp_path):
    """Exit code 1 with one line on stderr, or exit code 0 (with the notice on stderr)."""
    _, bases = corpus
    raw = bases["indexed"][0]
    recs = _records(raw)
    chunk = [s for op, s, _ in recs if op == OP_CHUNK][1]
    midx = next(s for op, s, _ in recs if op == OP_MESSAGE_INDEX)
    zeroed = bytearray(raw)
    struct.pack_into("<I", zeroed, midx + 11, 0)
    crc = bytearray(raw)
    crc[chunk + 60] ^= 0x10
    cases = {
        "cut.mcap": (raw[: chunk + 100], 1, "truncated"),
        "crc.mcap": (crc, 1, "the file is corrupt"),
        "index.mcap": (zeroed, 0, "the message indexes of the chunk"),
        "unfinished.mcap": (raw[:chunk], 0, "unfinished recording"),
    }
    for fname, (data, code, needle) in cases.items():
        path = tmp_path / fname
        path.write_bytes(bytes(data))
        for cmd in (["info", path], ["replay", path, "--rerun", "none", "-q"]):
            p = run_cli(cmd, cwd=tmp_path)
            assert p.returncode == code, (cmd, p.returncode, p.stderr)
            assert "Traceback" not in p.stderr + p.stdout, (cmd, p.stderr)
            if code == 1:
                assert len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr
            elif cmd[0] == "info":  # the notice in the description, and no "check ok"
                assert f"notice     {needle}" in p.stdout and "check      ok" not in p.stdout, p.stdout
            else:  # said on stderr even with -q
                assert f"notice: {needle}" in p.stderr, p.stderr
