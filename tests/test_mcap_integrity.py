"""The MCAP reader never drops data quietly: unfinished recordings, message indexes that
disagree with their chunks, chunks out of time order and untrusted counts, each built from
real MCAP files (the bundled sample, or files written with the mcap Writer) damaged
byte-wise, and checked against the official mcap reader."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from cli_logs import SAMPLE
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, IndexType, Writer

from esekf.cli import main
from esekf.errors import LogError
from esekf.readers import read_log
from esekf.readers.cdr_imu import encode_fixed, flatten_ros2
from esekf.writers.ros2_schemas import schema_text

needs_sample = pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")
IMU = "sensor_msgs/msg/Imu"
OP_CHUNK, OP_MESSAGE_INDEX, OP_STATISTICS, OP_FOOTER = 0x06, 0x07, 0x0B, 0x02


def records(raw: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level record, walked independently of our reader."""
    out, pos = [], 8
    while pos < len(raw) - 8:
        op, ln = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        out.append((op, pos, pos + 9 + ln))
        pos += 9 + ln
    return out


def official_imu_times(raw: bytes, *, seeking: bool = True) -> np.ndarray:
    """Log times of the /imu messages as the official reader gives them (log-time order)."""
    if seeking:
        it = make_reader(io.BytesIO(raw)).iter_messages(topics=["/imu"], log_time_order=True)
        return np.array([m.log_time for _, _, m in it], np.int64)
    out = []
    try:  # a file without its footer: read to where the records end
        for _, _, m in NonSeekingReader(io.BytesIO(raw)).iter_messages(topics=["/imu"], log_time_order=False):
            out.append(m.log_time)
    except EndOfFile:
        pass
    return np.array(out, np.int64)


def resummed(raw: bytearray) -> bytearray:
    """The file with its summary CRC recomputed (after an edit of the summary section)."""
    fpos = len(raw) - 8 - 29
    summary_start = struct.unpack_from("<Q", raw, fpos + 9)[0]
    struct.pack_into("<I", raw, fpos + 9 + 16, zlib.crc32(raw[summary_start : fpos + 9 + 16]))
    return raw


@pytest.fixture(scope="module")
def sample():
    raw = SAMPLE.read_bytes()
    return raw, read_log(SAMPLE)


def _same(a, b) -> bool:
    return (
        np.array_equal(a.t_ns, b.t_ns)
        and np.array_equal(a.gyr_b, b.gyr_b)
        and np.array_equal(a.acc_b, b.acc_b)
        and np.array_equal(a.mag_b, b.mag_b)
        and np.array_equal(a.truth.q_rb_wxyz, b.truth.q_rb_wxyz, equal_nan=True)
    )


# -- item 3: an unfinished recording is read, and said to be one -------------------------------
@needs_sample
def test_unfinished_recording_is_read_and_reported(tmp_path, sample, capsys):
    raw, whole = sample
    recs = records(raw)
    # After the first chunk and its message indexes: a recorder stopped between records.
    cut = [e for op, _, e in recs if op == OP_MESSAGE_INDEX][3]
    path = tmp_path / "unfinished.mcap"
    path.write_bytes(raw[:cut])
    log = read_log(path)
    expected = official_imu_times(raw[:cut], seeking=False)
    assert 0 < len(log) == expected.size < len(whole)
    assert np.array_equal(log.gyr_b, whole.gyr_b[: len(log)])
    (notice,) = log.notices
    assert notice.startswith("unfinished recording: ") and "the file has no footer/summary" in notice
    assert f"({len(log)} on /imu)" in notice

    rc = main(["replay", str(path), "--rerun", "none"])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "notice     unfinished recording: " in out and f"({len(log)} on /imu)" in out
    assert "unfinished recording" in err  # also said at once, on stderr
    rc = main(["info", str(path)])
    out, _ = capsys.readouterr()
    assert "notice     unfinished recording" in out
    assert "check      ok" not in out


@needs_sample
def test_cut_inside_the_summary_says_what_the_statistics_promised(tmp_path, sample):
    raw, whole = sample
    stats_end = next(e for op, _, e in records(raw) if op == OP_STATISTICS)
    path = tmp_path / "cut_summary.mcap"
    path.write_bytes(raw[:stats_end])
    log = read_log(path)
    assert _same(log, whole)  # the data section is whole
    (notice,) = log.notices
    assert f"({len(whole)} on /imu; its statistics promised {len(whole)})" in notice


@needs_sample
def test_cut_inside_a_record_is_refused_or_recovered_with_a_notice(tmp_path, sample):
    raw, _ = sample
    chunk = [(s, e) for op, s, e in records(raw) if op == OP_CHUNK][2]
    path = tmp_path / "cut_mid.mcap"
    path.write_bytes(raw[: chunk[0] + 1000])
    with pytest.raises(LogError, match=f"truncated at byte {chunk[0] + 1000}.*--repair"):
        read_log(path)
    log = read_log(path, repair=True)
    assert len(log) == official_imu_times(raw[: chunk[0]], seeking=False).size
    assert any(n.startswith("unfinished recording: ") and "truncated" in n for n in log.notices)


@needs_sample
def test_the_intact_sample_has_no_notices(sample):
    _, whole = sample
    assert whole.notices == ()


# -- item 4: message indexes are checked against the chunks ------------------------------------
def _imu_index_records(raw: bytes) -> list[int]:
    return [
        s
        for op, s, _ in records(raw)
        if op == OP_MESSAGE_INDEX and struct.unpack_from("<H", raw, s + 9)[0] == 1
    ]


@needs_sample
@pytest.mark.parametrize("damage", ["entries-length-0", "one-entry-short", "entry-dropped", "record-zeroed"])
def test_a_wrong_message_index_loses_no_message(tmp_path, sample, damage):
    raw, whole = sample
    v = bytearray(raw)
    at = _imu_index_records(raw)[0]
    n = struct.unpack_from("<I", v, at + 11)[0]
    if damage == "entries-length-0":
        struct.pack_into("<I", v, at + 11, 0)
    elif damage == "one-entry-short":
        struct.pack_into("<I", v, at + 11, n - 16)
    elif damage == "entry-dropped":  # a middle entry removed, the rest moved up, the length kept right
        k = at + 15 + 16 * (n // 32)
        v[k : at + 15 + n - 16] = v[k + 16 : at + 15 + n]
        v[at + 15 + n - 16 : at + 15 + n] = v[at + 15 + n - 32 : at + 15 + n - 16]  # last one twice
        struct.pack_into("<I", v, at + 11, n - 16)
    else:
        v[at : at + 15] = bytes(15)
    path = tmp_path / f"{damage}.mcap"
    path.write_bytes(v)
    if damage == "entries-length-0":  # the official reader does not use message indexes: once is enough
        assert official_imu_times(bytes(v)).size == len(whole)
    log = read_log(path)
    assert _same(log, whole), f"{len(log)} of {len(whole)} samples"
    assert any("message indexes of the chunk at byte" in n and "scanning" in n for n in log.notices)


@needs_sample
def test_a_message_index_pointing_at_another_channel_is_not_followed(tmp_path, sample):
    """Entries swapped between the IMU's and the magnetometer's index of one chunk."""
    raw, whole = sample
    recs = records(raw)
    imu = _imu_index_records(raw)[1]
    mag = next(s for op, s, _ in recs if op == OP_MESSAGE_INDEX and s > imu)
    v = bytearray(raw)
    v[imu + 15 + 8 : imu + 15 + 16], v[mag + 15 + 8 : mag + 15 + 16] = (
        raw[mag + 15 + 8 : mag + 15 + 16],
        raw[imu + 15 + 8 : imu + 15 + 16],
    )
    path = tmp_path / "swapped.mcap"
    path.write_bytes(v)
    log = read_log(path)
    assert _same(log, whole)
    assert log.notices


# -- item 5: chunks out of log-time order ------------------------------------------------------
def _encoded(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 5_000_000
    gyr = 0.02 * rng.normal(size=(n, 3))
    acc = np.array([0.1, -0.2, 9.8]) + 0.05 * rng.normal(size=(n, 3))
    layout = flatten_ros2(IMU, schema_text(IMU))
    values = {
        "header.stamp.sec": t // 10**9,
        "header.stamp.nanosec": t % 10**9,
        "orientation_covariance[0]": np.full(n, -1.0),
    }
    for j, c in enumerate("xyz"):
        values[f"angular_velocity.{c}"] = gyr[:, j]
        values[f"linear_acceleration.{c}"] = acc[:, j]
    data, size = encode_fixed(layout, n, values, {"header.frame_id": "imu"})
    return t, gyr, [data[k * size : (k + 1) * size] for k in range(n)]


@pytest.mark.parametrize("order", ["halves-swapped", "chunks-interleaved"])
def test_chunks_out_of_time_order_are_read_in_time_order(tmp_path, order):
    n = 3000
    t, gyr, datas = _encoded(n)
    if order == "halves-swapped":  # the later half written first
        seq = np.r_[np.arange(n // 2, n), np.arange(n // 2)]
    else:  # blocks of 300 in a shuffled order: chunks whose time ranges overlap
        seq = np.concatenate(np.random.default_rng(1).permutation(np.arange(n).reshape(10, 300)))
        seq[150:450] = np.sort(seq[150:450])  # and a chunk that straddles two blocks
    path = tmp_path / f"{order}.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8192, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(IMU, "ros2msg", schema_text(IMU).encode())
        cid = w.register_channel("/imu", "cdr", sid)
        for k in seq.tolist():
            w.add_message(cid, log_time=int(t[k]), publish_time=int(t[k]), data=datas[k])
        w.finish()
    raw = path.read_bytes()
    official = official_imu_times(raw)
    assert np.array_equal(official, t)  # the official reader gives them in time order
    log = read_log(path)
    assert np.array_equal(log.t_ns, official) and np.array_equal(log.gyr_b, gyr)
    assert log.notices == ()


# -- item 6: counts in the file are untrusted --------------------------------------------------
@needs_sample
@pytest.mark.parametrize("crc,count", [("zero", 999_999_999), ("recomputed", 2**62)])
def test_a_huge_statistics_count_sizes_nothing(tmp_path, sample, crc, count):
    raw, whole = sample
    at = next(s for op, s, _ in records(raw) if op == OP_STATISTICS)
    v = bytearray(raw)
    # Statistics: message_count, schema, channel, attachment, metadata, chunk counts, start,
    # end, then the map of (channel id, count).
    map_at = at + 9 + 8 + 2 + 4 * 4 + 8 + 8 + 4
    assert struct.unpack_from("<HQ", v, map_at) == (1, len(whole))
    struct.pack_into("<HQ", v, map_at, 1, count)
    if crc == "zero":
        struct.pack_into("<I", v, len(v) - 8 - 4, 0)
    else:
        resummed(v)
    path = tmp_path / f"stats_{crc}.mcap"
    path.write_bytes(v)
    log = read_log(path)
    assert _same(log, whole)
    assert any(f"counts {count} messages on /imu, the file holds {len(whole)}" in n for n in log.notices)


@needs_sample
def test_a_chunk_listed_twice_in_the_summary_is_read_once(tmp_path, sample):
    raw, whole = sample
    recs = records(raw)
    s, e = next((s, e) for op, s, e in recs if op == 0x08)
    v = bytearray(raw[:s] + raw[s:e] + raw[s:])
    # The footer's summary offset section start moved by the inserted record: fix it.
    fpos = len(v) - 8 - 29
    sos = struct.unpack_from("<Q", v, fpos + 9 + 8)[0]
    if sos:
        struct.pack_into("<Q", v, fpos + 9 + 8, sos + (e - s))
    resummed(v)
    path = tmp_path / "listed_twice.mcap"
    path.write_bytes(v)
    assert _same(read_log(path), whole)


@pytest.mark.parametrize("opcode", [0x16, 0x86, 0x07, 0x0C, 0x0B])
def test_a_chunk_whose_opcode_is_damaged_is_not_skipped_silently(tmp_path, opcode):
    """Without a summary the records are walked, and unknown ones skipped as the
    specification says; a chunk whose opcode byte was damaged is one of those."""
    n = 2000
    t, gyr, datas = _encoded(n)
    buf = io.BytesIO()
    w = Writer(
        buf,
        chunk_size=8192,
        compression=CompressionType.LZ4,
        index_types=IndexType.NONE,
        use_statistics=False,
        use_summary_offsets=False,
        repeat_channels=False,
        repeat_schemas=False,
    )
    w.start(profile="ros2", library="test")
    sid = w.register_schema(IMU, "ros2msg", schema_text(IMU).encode())
    cid = w.register_channel("/imu", "cdr", sid)
    for k in range(n):
        w.add_message(cid, log_time=int(t[k]), publish_time=int(t[k]), data=datas[k])
    w.finish()
    v = bytearray(buf.getvalue())
    last = [s for op, s, _ in records(bytes(v)) if op == OP_CHUNK][-1]
    v[last] = opcode
    path = tmp_path / "opcode.mcap"
    path.write_bytes(v)
    log = read_log(path)
    assert len(log) < n and np.array_equal(log.gyr_b, gyr[: len(log)])
    (notice,) = log.notices
    assert f"skipped, the first at byte {last}" in notice and "messages they held are missing" in notice
