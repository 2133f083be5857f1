"""Any supported log, with the aiding streams asked for, to an MCAP file of ROS 2 messages
or a CSV file in the plain layout."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from esekf.aid_read import AidRead, aid_candidates
from esekf.log import ImuLog
from esekf.readers import ReadOptions, read_log
from esekf.writers.atomic import clashing_output

__all__ = ["Converted", "convert", "left_behind"]


@dataclass(frozen=True)
class Converted:
    """What was read and written: the log, and the aiding streams read (``log.aids``; their
    repairs are among ``log.repairs``)."""

    log: ImuLog
    aids: AidRead
    remarks: tuple[str, ...] = ()  # what the output could not hold and left out, said


def convert(
    in_path: str | Path,
    out_path: str | Path,
    options: ReadOptions | None = None,
    *,
    aid_topics: Sequence[str] = (),
    **write_kw,
) -> Converted:
    """Read ``in_path`` and its aiding streams ``aid_topics`` with
    :func:`esekf.readers.read_log` and write them: to an ``.mcap``
    with :func:`esekf.writers.ros2_log.write_ros2_log`, to a ``.csv`` with
    :func:`esekf.writers.csv_log.write_log_csv` (``write_kw``: the writer's options, such as
    an MCAP's topics and compression).

    A stream the output cannot hold (a heading stream in an MCAP, two aid samples on one CSV
    row) is a ValueError naming it: no stream asked for is left out. A CSV holds aid samples
    on IMU rows only: those outside the IMU log's time span are left out and said in
    ``Converted.remarks``. Refuses to overwrite the input (or a file in an input folder).
    """
    in_path, out_path = Path(in_path), Path(out_path)
    if clashing_output(out_path, [in_path]) is not None:
        raise ValueError(f"{out_path}: the output would overwrite the input {in_path}")
    suffix = out_path.suffix.lower()
    if suffix not in (".mcap", ".csv"):
        raise ValueError(f"{out_path}: the output file name must end in .mcap or .csv")
    log = read_log(in_path, replace(options or ReadOptions(), aid_topics=tuple(aid_topics)))
    aids = AidRead(log.aids)  # their repairs are the log's (log.repairs)
    remarks: list[str] = []
    if suffix == ".csv":
        from esekf.writers.csv_log import write_log_csv

        streams = tuple(_within(s, log, remarks) for s in aids.streams)
        write_log_csv(log, out_path, aids=streams, **write_kw)
    else:
        from esekf.writers.ros2_log import write_ros2_log

        for s in aids.streams:
            if s.kind != "orientation":
                raise ValueError(
                    f"{in_path}: aiding stream {s.name}: a {s.kind} stream has no ROS 2 message an MCAP "
                    "output carries (PoseStamped holds orientations); convert to .csv instead"
                )
        write_ros2_log(log, out_path, aids=aids.streams, **write_kw)
    return Converted(log, aids, tuple(remarks))


def _within(stream, log: ImuLog, remarks: list[str]):
    """The stream's samples within the IMU log's time span: a CSV holds aid samples only
    on IMU rows. The ones left out are said in ``remarks``."""
    t = np.asarray(stream.t_ns, np.int64)
    keep = (t >= log.t_ns[0]) & (t <= log.t_ns[-1])
    if keep.all():
        return stream
    remarks.append(
        f"aiding stream {stream.name}: {int((~keep).sum())} of {t.size} samples lie outside the IMU "
        "log's time span and are not in the CSV (a CSV holds aid samples on IMU rows; .mcap keeps them)"
    )
    return replace(
        stream,
        t_ns=t[keep],
        q_as_wxyz=None if stream.q_as_wxyz is None else stream.q_as_wxyz[keep],
        heading_rad=None if stream.heading_rad is None else stream.heading_rad[keep],
    )


def left_behind(in_path: str | Path, log: ImuLog, aid_topics: Sequence[str]) -> list[str]:
    """The input's would-be aiding streams (orientation topics, CSV column sets) that are not
    converted: neither asked for nor the log's ground truth."""
    truth = log.provenance.get("truth_topic", "")
    return [
        c.name
        for c in aid_candidates(in_path)
        if c.name not in aid_topics and not (truth == c.name or truth.startswith(c.name + " "))
    ]
