"""Bad MCAP input, each case read through read_log: a LogError naming the file (and the
topic and sample where they apply), never a traceback from deep inside, never garbage."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer
from mcap_ros2.writer import Writer as Ros2Writer

from esekf.errors import LogError
from esekf.readers import read_log
from esekf.readers.cdr_imu import encode_fixed, flatten_ros2
from esekf.readers.mcap_reader import read_mcap
from esekf.writers.ros2_schemas import schema_text

IMU = "sensor_msgs/msg/Imu"
MAG = "sensor_msgs/msg/MagneticField"
N = 400
PERIOD = 5_000_000
T0 = 10**12


def _motion(n=N, seed=0):
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * PERIOD
    gyr = 0.02 * rng.normal(size=(n, 3))
    acc = np.array([0.1, -0.2, 9.8]) + 0.05 * rng.normal(size=(n, 3))
    return t, gyr, acc


def _imu_msgs(t, gyr, acc):
    return [
        {
            "header": {"stamp": {"sec": int(tk) // 10**9, "nanosec": int(tk) % 10**9}, "frame_id": "imu"},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": dict(zip("xyz", map(float, g), strict=True)),
            "linear_acceleration": dict(zip("xyz", map(float, a), strict=True)),
        }
        for tk, g, a in zip(t, gyr, acc, strict=True)
    ]


def write_imu(path, t, gyr, acc, *, log_time=None, mag=None, **kw) -> bytes:
    buf = io.BytesIO()
    w = Ros2Writer(buf, **kw)
    s = w.register_msgdef(IMU, schema_text(IMU))
    sm = w.register_msgdef(MAG, schema_text(MAG)) if mag is not None else None
    lt = t if log_time is None else log_time
    for k, m in enumerate(_imu_msgs(t, gyr, acc)):
        w.write_message("/imu", s, m, log_time=int(lt[k]))
        if mag is not None and k % 2 == 0:
            w.write_message(
                "/mag",
                sm,
                {
                    "header": {"stamp": {"sec": int(t[k]) // 10**9, "nanosec": int(t[k]) % 10**9}},
                    "magnetic_field": dict(zip("xyz", map(float, mag[k // 2]), strict=True)),
                },
                log_time=int(lt[k]),
            )
    w.finish()
    path.write_bytes(buf.getvalue())
    return buf.getvalue()


def _records(raw: bytes):
    """(opcode, start, end) of each top-level record, walked independently of our reader."""
    out, pos = [], 8
    while pos < len(raw) - 8:
        op, ln = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        out.append((op, pos, pos + 9 + ln))
        pos += 9 + ln
    return out


def test_truncated_files_say_where(tmp_path):
    t, gyr, acc = _motion()
    raw = write_imu(tmp_path / "whole.mcap", t, gyr, acc, chunk_size=4096)
    recs = _records(raw)
    bounds = {8} | {end for _, _, end in recs}
    chunks = [(s, e) for op, s, e in recs if op == 0x06]
    summary = next(s for op, s, _ in recs if op == 0x08)  # first chunk index
    cuts = [
        12,
        chunks[0][0] + 100,
        chunks[len(chunks) // 2][0] + 5,
        chunks[-1][1] - 1,
        summary + 3,
        len(raw) - 20,
        len(raw) - 3,
    ]
    assert not bounds & set(cuts)
    for cut in cuts:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(raw[:cut])
        with pytest.raises(LogError) as e:
            read_log(path)
        assert str(path) in str(e.value)
        assert f"truncated at byte {cut}" in str(e.value), str(e.value)
        assert "repair" in str(e.value)
    # On request, the complete records before the cut are read, and the cut reported.
    cut = chunks[len(chunks) // 2][0] + 5
    path = tmp_path / "salvage.mcap"
    path.write_bytes(raw[:cut])
    log = read_log(path, repair=True)
    assert 0 < len(log) < N
    assert np.array_equal(log.t_ns, t[: len(log)]) and np.array_equal(log.gyr_b, gyr[: len(log)])
    assert f"truncated at byte {cut}" in str(log.repairs[0])


def test_only_the_magic(tmp_path):
    path = tmp_path / "magic.mcap"
    path.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(LogError, match="truncated at byte 8"):
        read_log(path)


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
def test_corrupt_chunk_names_its_offset(tmp_path, compression):
    t, gyr, acc = _motion()
    raw = bytearray(write_imu(tmp_path / "ok.mcap", t, gyr, acc, chunk_size=8192, compression=compression))
    _op, start, end = [r for r in _records(bytes(raw)) if r[0] == 0x06][1]
    mid = (start + end) // 2
    raw[mid : mid + 4] = bytes(b ^ 0x5A for b in raw[mid : mid + 4])
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(raw))
    with pytest.raises(LogError) as e:
        read_log(path)
    text = str(e.value)
    assert str(path) in text and f"the chunk at byte {start}" in text and "corrupt" in text
    if compression == CompressionType.NONE:
        assert "CRC mismatch" in text


def test_corrupt_summary_is_refused(tmp_path):
    t, gyr, acc = _motion()
    raw = bytearray(write_imu(tmp_path / "ok.mcap", t, gyr, acc, chunk_size=8192))
    _op, start, _end = next(r for r in _records(bytes(raw)) if r[0] == 0x08)
    raw[start + 20] ^= 0xFF  # inside the first chunk index
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(raw))
    with pytest.raises(LogError, match="summary section CRC mismatch"):
        read_log(path)


def test_empty_and_non_mcap_files(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for reader in (read_log, read_mcap):
        with pytest.raises(LogError, match="file is empty") as e:
            reader(empty)
        assert str(empty) in str(e.value)
    text = tmp_path / "notes.mcap"
    text.write_text("time,gx,gy,gz\n0,1,2,3\n")
    for reader in (read_log, read_mcap):
        with pytest.raises(LogError, match="not an MCAP file") as e:
            reader(text)
        assert str(text) in str(e.value)


def test_bad_first_record(tmp_path):
    path = tmp_path / "weird.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + b"\x05" + (4).to_bytes(8, "little") + b"abcd" + b"\x00" * 40)
    with pytest.raises(LogError, match="the first record is Message, not a Header"):
        read_log(path)


@pytest.mark.parametrize("what", ["gyro-nan", "acc-inf"])
def test_nan_and_inf_samples(tmp_path, what):
    t, gyr, acc = _motion()
    if what == "gyro-nan":
        gyr[37, 1] = np.nan
    else:
        acc[211, 2] = np.inf
    k = 37 if what == "gyro-nan" else 211
    path = tmp_path / "nan.mcap"
    write_imu(path, t, gyr, acc)
    with pytest.raises(LogError) as e:
        read_log(path)
    assert e.value.index == k and e.value.topic == "/imu" and e.value.path == str(path)
    assert "NaN or inf" in str(e.value) and "repair" in str(e.value)
    log = read_log(path, repair=True)
    assert len(log) == N - 1 and k in log.repairs[0].indices
    assert t[k] not in log.t_ns


def test_nan_magnetometer_names_the_mag_topic(tmp_path):
    t, gyr, acc = _motion()
    mag = np.tile([20e-6, 0.0, -40e-6], (N // 2, 1))
    mag[10] = np.nan
    path = tmp_path / "magnan.mcap"
    write_imu(path, t, gyr, acc, mag=mag)
    with pytest.raises(LogError) as e:
        read_log(path)
    assert e.value.topic == "/mag" and e.value.index == 10
    log = read_log(path, repair=True)
    assert "dropped 1 magnetometer message(s)" in str(log.repairs[0])
    assert np.isfinite(log.mag_b).all() and log.mag_new.sum() == N // 2 - 1


@pytest.mark.parametrize(
    "kind,match,index",
    [
        ("backwards", "goes backwards", 100),
        ("repeat", "repeats", 100),
        ("jump", "jump", 100),
    ],
)
def test_timestamps_that_go_backwards_repeat_or_jump(tmp_path, kind, match, index):
    t, gyr, acc = _motion()
    if kind == "backwards":
        t[100] = t[99] - 1_000_000
    elif kind == "repeat":
        t[100] = t[99]
    else:
        t[100:] += 40 * PERIOD
    path = tmp_path / f"{kind}.mcap"
    write_imu(path, t, gyr, acc, log_time=np.sort(t))
    with pytest.raises(LogError, match=match) as e:
        read_log(path)
    assert e.value.index == index and e.value.topic == "/imu" and str(path) in str(e.value)
    log = read_log(path, repair=True)
    assert log.repairs, "repairs must be reported"
    assert np.all(np.diff(log.t_ns) > 0)


def test_mixed_rates(tmp_path):
    t, gyr, acc = _motion()
    t = T0 + np.cumsum(np.where(np.arange(N) % 2, PERIOD, 2 * PERIOD)).astype(np.int64)
    path = tmp_path / "mixed.mcap"
    write_imu(path, t, gyr, acc)
    with pytest.raises(LogError, match="irregular sampling") as e:
        read_log(path)
    assert e.value.topic == "/imu" and str(path) in str(e.value)


def test_implausible_units(tmp_path):
    t, gyr, acc = _motion()
    # A gyro logged in deg/s during a brisk turn.
    fast = gyr.copy()
    fast[:, 2] += 3.0 * np.sin(np.arange(N) / 30.0)
    path = tmp_path / "deg.mcap"
    write_imu(path, t, np.degrees(fast), acc)
    with pytest.raises(LogError, match="deg/s") as e:
        read_log(path)
    assert e.value.topic == "/imu" and str(path) in str(e.value)
    path = tmp_path / "g.mcap"
    write_imu(path, t, gyr, acc / 9.80665)
    with pytest.raises(LogError, match="units of g"):
        read_log(path)
    # Microtesla written into sensor_msgs/MagneticField (which is in tesla).
    path = tmp_path / "ut.mcap"
    write_imu(path, t, gyr, acc, mag=np.tile([20.0, 0.0, -40.0], (N // 2, 1)))
    with pytest.raises(LogError, match="looks like microtesla") as e:
        read_log(path)
    assert e.value.topic == "/mag"


def test_unfilled_header_stamps(tmp_path):
    t, gyr, acc = _motion()
    path = tmp_path / "zero.mcap"
    write_imu(path, np.zeros(N, np.int64), gyr, acc, log_time=t)
    with pytest.raises(LogError, match="every header stamp is 0") as e:
        read_log(path)
    assert "--stamp log" in str(e.value) and "stamp='log'" not in str(e.value)
    assert np.array_equal(read_log(path, stamp="log").t_ns, t)


def test_undecodable_message_names_its_index(tmp_path):
    t, gyr, acc = _motion()
    layout = flatten_ros2(IMU, schema_text(IMU))
    values = {"header.stamp.sec": t // 10**9, "header.stamp.nanosec": t % 10**9}
    for j, c in enumerate("xyz"):
        values[f"angular_velocity.{c}"] = gyr[:, j]
        values[f"linear_acceleration.{c}"] = acc[:, j]
    data, size = encode_fixed(layout, N, values, {"header.frame_id": "imu"})
    path = tmp_path / "short.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8192)
        w.start(profile="ros2")
        sid = w.register_schema(IMU, "ros2msg", schema_text(IMU).encode())
        cid = w.register_channel("/imu", "cdr", sid)
        for k in range(N):
            msg = data[k * size : (k + 1) * size]
            w.add_message(cid, log_time=int(t[k]), publish_time=int(t[k]), data=msg[:60] if k == 250 else msg)
        w.finish()
    with pytest.raises(LogError) as e:
        read_log(path)
    assert e.value.index == 250 and e.value.topic == "/imu" and "cannot be decoded" in str(e.value)
