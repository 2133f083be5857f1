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
    ``ImuLog.remarks``); "" means do not read ground truth; a name always wins.
    stamp: "header" (the message's header.stamp) or "log" (the recorder's log time).
    repair: drop NaN/inf samples and bad timestamps instead of refusing them (reported).
    mag_unit: what the magnetometer's numbers are in; known units are converted to
    microtesla, normalised ones ("au") kept (the filter needs only the field's direction and
    relative norm). None guesses it (esekf.validate.guess_mag_unit) unless the units check
    is off, which takes the numbers as microtesla.
    aid_topics: the aiding streams to read into ``ImuLog.aids`` (topics, or CSV column
    prefixes; see :mod:`esekf.aid_read`), in this order.
    """

    imu_topic: str | None = None
    mag_topic: str | None = None
    truth_topic: str | None = None
    stamp: str = "header"
    repair: bool = False
    policy: LogPolicy = field(default_factory=LogPolicy)
    # the magnetometer's unit (a key of esekf.validate.MAG_UNITS_UT); None: guessed from the
    # field's norm and said in ImuLog.remarks
    mag_unit: str | None = None
    aid_topics: tuple[str, ...] = ()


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
    log = _mag_in_microtesla(_read(path, fmt, options), options)
    if not options.aid_topics:
        return log
    from esekf.aid_read import read_aids

    read = read_aids(path, options.aid_topics, options)
    return replace(log, aids=read.streams, repairs=(*log.repairs, *read.repairs))


def _mag_in_microtesla(log: ImuLog, options: ReadOptions) -> ImuLog:
    """The log with its magnetometer in microtesla where its unit is known (see ReadOptions)."""
    from dataclasses import replace

    from esekf.validate import MAG_UNIT_NAMES, MAG_UNIT_TESLA, MAG_UNITS_UT, guess_mag_unit

    if not log.has_mag:
        return log
    prov = dict(log.provenance or {})
    from_tesla = prov.get("mag_unit") == MAG_UNIT_TESLA  # a ROS reader converted it already
    if options.mag_unit is not None:
        if options.mag_unit not in MAG_UNITS_UT:
            known = ", ".join(MAG_UNITS_UT)
            raise LogError(f"unknown magnetometer unit {options.mag_unit!r}; known: {known}")
        unit, said = options.mag_unit, f"read as {MAG_UNIT_NAMES[options.mag_unit]} (--mag-unit)"
    elif from_tesla or not options.policy.check_units:
        return log
    else:
        unit, med = guess_mag_unit(log.mag_b, log.mag_new)
        if unit == "uT":
            return log
        said = (f"magnetometer: a median field norm of {med:.3g} looks like {MAG_UNIT_NAMES[unit]}; "
                "read as such (--mag-unit overrides)")
    per_ut = MAG_UNITS_UT[unit]
    if per_ut is None:
        scale = 1e-6 if from_tesla else 1.0  # undo the reader's tesla -> microtesla
        said += "; kept as is: the filter uses only the field's direction and relative norm"
        prov["mag_unit"] = "normalised (au)"
    else:
        scale = per_ut / 1e6 if from_tesla else per_ut
        if unit != "uT":
            said += ", converted to microtesla"
        prov["mag_unit"] = f"{MAG_UNIT_NAMES[unit]}, converted to microtesla"
    if options.mag_unit is not None:
        said = f"magnetometer {said}"
    return replace(log, mag_b=log.mag_b * scale, provenance=prov, remarks=(*log.remarks, said))


def _read(path: Path, fmt: str, options: ReadOptions) -> ImuLog:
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
