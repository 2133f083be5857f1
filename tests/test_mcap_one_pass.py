"""An MCAP log's topics are read in one pass: each chunk is decompressed once, not once per
topic (the IMU, magnetometer, reference and movement topics share every chunk), and what is
read is what reading each topic on its own gives."""

from __future__ import annotations

from collections import Counter

import numpy as np

from esekf.log import GroundTruth, ImuLog
from esekf.readers import mcap_reader, read_log
from esekf.readers.mcap_records import McapFile
from esekf.readers.mcap_topics import list_topics
from esekf.writers.ros2_log import write_ros2_log
from tests.cli_logs import motion


def _log(n: int) -> ImuLog:
    m = motion(n, rate_hz=200.0, seed=5)
    return ImuLog(
        t_ns=m.t_ns, gyr_b=m.gyr, acc_b=m.acc, mag_b=m.mag, mag_new=np.ones(n, bool),
        truth=GroundTruth(m.t_ns, m.q_rb, "world"), score_mask=m.movement.astype(bool), name="one_pass",
    )  # fmt: skip


def test_each_chunk_is_decompressed_once(tmp_path, monkeypatch):
    path = write_ros2_log(_log(6000), tmp_path / "log.mcap", chunk_size=64 << 10)
    seen: Counter[int] = Counter()
    decompress = McapFile._decompress

    def counted(self, k):
        seen[k.offset] += 1
        return decompress(self, k)

    monkeypatch.setattr(McapFile, "_decompress", counted)
    log = read_log(path)
    assert len(seen) > 5  # many chunks, each holding messages of every topic
    # the reference's choice reads the first message of each candidate (in the first chunk):
    # that chunk's bytes are kept for the pass over the topics, not decompressed again
    assert all(c == 1 for c in seen.values()), seen
    assert log.truth is not None and log.has_mag and log.score_mask is not None

    # the same as each topic read on its own
    with McapFile(path) as mf:
        infos = [t for t in list_topics(mf) if t.fields is not None]
        together = mcap_reader.read_topics(mf, infos, str(path))
        for info, got in zip(infos, together, strict=True):
            alone = mcap_reader.read_topic(mf, info, str(path))
            assert got.topic == alone.topic and np.array_equal(got.log_time, alone.log_time)
            assert got.columns.keys() == alone.columns.keys()
            for name in got.columns:
                assert np.array_equal(got.columns[name], alone.columns[name])
