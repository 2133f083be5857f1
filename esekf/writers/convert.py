"""Any supported log to an MCAP file of ROS 2 messages."""

from __future__ import annotations

from pathlib import Path

from esekf.log import ImuLog
from esekf.readers import ReadOptions, read_log
from esekf.writers.atomic import clashing_output
from esekf.writers.ros2_log import write_ros2_log

__all__ = ["convert"]


def convert(
    in_path: str | Path, out_path: str | Path, options: ReadOptions | None = None, **write_kw
) -> ImuLog:
    """Read ``in_path`` with :func:`esekf.readers.read_log` and write it with
    :func:`esekf.writers.ros2_log.write_ros2_log` (``write_kw``: topics, compression).

    Returns the log as read, so the caller can report what was converted (and any repairs).
    Refuses to overwrite the input (or a file in an input folder).
    """
    in_path, out_path = Path(in_path), Path(out_path)
    if clashing_output(out_path, [in_path]) is not None:
        raise ValueError(f"{out_path}: the output would overwrite the input {in_path}")
    log = read_log(in_path, options)
    write_ros2_log(log, out_path, **write_kw)
    return log
