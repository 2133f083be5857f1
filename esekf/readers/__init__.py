"""Log readers: every format ends as one validated :class:`esekf.log.ImuLog`.

:func:`read_log` picks the reader from the file's content (magic bytes) and name.
Each reader takes the same options; options that do not apply to a format are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from esekf.errors import LogError
from esekf.log import ImuLog, LogPolicy

__all__ = ["ReadOptions", "detect_format", "read_log"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class ReadOptions:
    """What to read and how strictly.

    imu_topic / mag_topic: None means detect (a single candidate is taken; several are an
    error listing them). truth_topic: None means the one topic that is plausibly a reference,
    if any (see :mod:`esekf.readers.reference`; on doubt none, with a notice in
    ``ImuLog.notices``); "" means do not read ground truth; a name always wins.
    stamp: "header" (the message's header.stamp) or "log" (the recorder's log time).
    repair: drop NaN/inf samples and bad timestamps instead of refusing them (reported).
    """

    imu_topic: str | None = None
    mag_topic: str | None = None
    truth_topic: str | None = None
    stamp: str = "header"
    repair: bool = False
    policy: LogPolicy = field(default_factory=LogPolicy)


def detect_format(path: Path) -> str:
    """One of "mcap", "bag", "db3", "rosbag2-dir", "broad-mat", "broad-hdf5", "euroc-dir", "csv"."""
    if path.is_dir():
        if (path / "metadata.yaml").exists() or any(path.glob("*.db3")) or any(path.glob("*.mcap")):
            return "rosbag2-dir"
        if (path / "imu0" / "data.csv").exists() or (path / "mav0" / "imu0" / "data.csv").exists():
            return "euroc-dir"
        raise LogError("folder is neither a ROS 2 bag nor an EuRoC/ASL dataset", path=str(path))
    if not path.exists():
        raise LogError("no such file", path=str(path))
    with path.open("rb") as f:
        head = f.read(16)
    if not head:
        raise LogError("file is empty", path=str(path))
    suffix = path.suffix.lower()
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(b"#ROSBAG V2.0"):
        return "bag"
    if head.startswith(b"SQLite format 3"):
        return "db3"
    if head.startswith(b"MATLAB 5.0") or suffix == ".mat":
        return "broad-mat"
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "broad-hdf5"
    if suffix == ".csv":
        return "csv"
    if suffix == ".mcap":
        raise LogError("not an MCAP file (bad magic bytes)", path=str(path))
    raise LogError(
        f"unrecognised log format (suffix {suffix or 'none'}, first bytes {head[:8]!r}); "
        "supported: MCAP, ROS 1 .bag, ROS 2 .db3 or bag folder, BROAD .mat/.hdf5, CSV, EuRoC folder",
        path=str(path),
    )


def read_log(path: str | Path, options: ReadOptions | None = None, **kw) -> ImuLog:
    """Read any supported log. Keyword arguments override fields of ``options``."""
    from dataclasses import replace

    options = replace(options or ReadOptions(), **kw)
    path = Path(path)
    fmt = detect_format(path)
    try:
        if fmt == "mcap":
            from esekf.readers.mcap_reader import read_mcap

            return read_mcap(path, options)
        if fmt in ("bag", "db3", "rosbag2-dir"):
            from esekf.readers.bags import read_bag

            return read_bag(path, options)
        if fmt in ("broad-mat", "broad-hdf5"):
            from esekf.readers.broad import read_broad

            return read_broad(path, options)
        if fmt == "euroc-dir":
            from esekf.readers.csv_logs import read_euroc

            return read_euroc(path, options)
        from esekf.readers.csv_logs import read_csv

        return read_csv(path, options)
    except LogError as e:
        raise e.located(path=str(path)) from None
