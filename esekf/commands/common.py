"""What several subcommands share: log-reading and configuration options, and their use.

Only the standard library is imported at the top (``esekf --help`` must stay fast).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from esekf.config import FilterConfig
    from esekf.log import ImuLog
    from esekf.readers import ReadOptions

__all__ = [
    "BadInput",
    "add_config_arguments",
    "add_read_arguments",
    "command_line",
    "config_header",
    "effective_config",
    "positive_int",
    "read_one",
    "read_options",
    "refuse_overwriting",
    "sensor_calibration",
    "warn",
]


class BadInput(Exception):
    """Bad input that is not a log (a configuration file, an output path, an option value).

    The command line prints the message and exits with code 1, without a traceback.
    """


def positive_int(text: str) -> int:
    """argparse type: a whole number of at least 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def warn(message: str) -> None:
    """A note on stderr (repairs made, outputs skipped), never mixed into stdout."""
    print(f"esekf: {message}", file=sys.stderr)


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed, quoted so that it can be pasted back into a shell."""
    args = sys.argv[1:] if argv is None else argv
    return shlex.join(["esekf", *args])


def refuse_overwriting(outputs: list[tuple[str, str | Path]], inputs: list[str | Path | None]) -> None:
    """Refuse, before any work, outputs that are one of the inputs or are named twice.

    ``outputs``: (how the command line names it, path), e.g. ("--out", "est.csv"); a CSV's
    sidecar is one of them. ``inputs``: the logs and the --config file (None: not given).
    """
    from esekf.writers.atomic import clashing_output, same_file

    given = [Path(p) for p in inputs if p is not None]
    for k, (what, out) in enumerate(outputs):
        inp = clashing_output(out, given)
        if inp is not None:
            raise BadInput(
                f"{what} {out}: writing it would overwrite the input {inp}; choose another file name"
            )
        for other_what, other in outputs[:k]:
            if same_file(out, other):
                raise BadInput(
                    f"{what} {out}: the same file as {other_what} {other}; choose another file name"
                )


# -- reading logs ----------------------------------------------------------------------------
def add_read_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("reading the log")
    g.add_argument(
        "--topic",
        "--imu-topic",
        dest="topic",
        metavar="T",
        help="IMU topic (default: detected; several are an error that lists them)",
    )
    g.add_argument("--mag-topic", metavar="T", help="magnetometer topic (default: detected)")
    g.add_argument(
        "--truth-topic",
        metavar="T",
        help="ground-truth topic (default: the one topic named or framed as a reference, e.g. mocap, "
        "vicon, ground_truth; '' reads none)",
    )
    g.add_argument(
        "--stamp",
        choices=("header", "log"),
        default="header",
        help="timestamps from the messages' header.stamp or the recorder's log time (default: header)",
    )
    g.add_argument(
        "--repair",
        action="store_true",
        help="drop NaN/inf samples and repeated or backward timestamps instead of refusing the log "
        "(every drop is reported)",
    )
    g.add_argument(
        "--allow-gaps", action="store_true", help="accept time gaps longer than 5 nominal sample periods"
    )
    g.add_argument("--allow-irregular", action="store_true", help="accept mixed rates or heavy jitter")
    g.add_argument(
        "--no-unit-check",
        action="store_true",
        help="skip the plausibility check of the units (deg/s gyro, g accelerometer) and take the "
        "magnetometer as it is",
    )
    g.add_argument(
        "--mag-unit",
        choices=("uT", "nT", "mG", "G", "T", "au"),
        help="the magnetometer's unit (default: guessed from the field's norm, and said); au: "
        "normalised, kept as it is",
    )


def read_options(args: argparse.Namespace) -> ReadOptions:
    from esekf.log import LogPolicy
    from esekf.readers import ReadOptions

    policy = LogPolicy(
        allow_gaps=args.allow_gaps,
        allow_irregular=args.allow_irregular,
        check_units=not args.no_unit_check,
    )
    return ReadOptions(
        imu_topic=args.topic,
        mag_topic=args.mag_topic,
        truth_topic=args.truth_topic,
        stamp=args.stamp,
        repair=args.repair,
        policy=policy,
        mag_unit=args.mag_unit,
        aid_topics=tuple(getattr(args, "aid_topic", None) or ()),
    )


def read_one(path: str | Path, args: argparse.Namespace) -> ImuLog:
    """Read a log with the command's options; repairs made on request and notices go to stderr.
    A ``[sensor]`` table in ``--config`` (a sensor profile) is removed from the samples."""
    from esekf.progress import Activity
    from esekf.readers import read_log

    with Activity(f"reading {Path(path).name}", enabled=not getattr(args, "quiet", False)):
        log = read_log(path, read_options(args))
    for r in log.repairs:
        warn(f"{path}: repaired: {r}")
    for n in log.notices:
        warn(f"{path}: notice: {n}")
    for n in log.remarks:
        warn(f"{path}: {n}")
    sensor = sensor_calibration(args)
    return log if sensor is None else sensor.apply(log)


def sensor_calibration(args: argparse.Namespace):
    """The ``[sensor]`` table of ``--config``, or None."""
    path = getattr(args, "config", None)
    if not path:
        return None
    from esekf.sensor import load_sensor

    try:
        return load_sensor(path)
    except ValueError as e:
        raise BadInput(f"bad configuration: {e}") from None


# -- configuration ---------------------------------------------------------------------------
def add_config_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("filter configuration (flags override the file)")
    g.add_argument(
        "--config",
        metavar="FILE.toml|PROFILE",
        help="filter parameters, a [filter] table (start from `esekf config --default`), and a "
        "[sensor] table of a sensor profile (`esekf calibrate`); or a shipped profile's name "
        "(broad: tuned on BROAD's trials)",
    )
    g.add_argument("--convention", choices=("hamilton", "jpl"), help="quaternion convention of the filter")
    g.add_argument(
        "--error", choices=("local", "global"), help="error-state definition (body or world frame)"
    )
    g.add_argument(
        "--6d",
        dest="six_d",
        action="store_true",
        help="ignore the magnetometer (no heading reference); errors then remove one constant "
        "heading offset, as BROAD scores 6D filters",
    )


def effective_config(args: argparse.Namespace) -> FilterConfig:
    """The configuration file (or the defaults) with the flags applied."""
    from esekf.config import FilterConfig, load_config

    try:
        cfg = load_config(args.config) if args.config else FilterConfig()
        return cfg.with_overrides(
            convention=args.convention,
            error=args.error,
            use_mag=False if args.six_d else None,
        )
    except ValueError as e:
        raise BadInput(f"bad configuration: {e}") from None


def config_header(argv: list[str] | None, logs: list[str] | None = None) -> str:
    """The comment block written above the TOML in every output, so a run can be redone."""
    from esekf import __version__

    lines = [
        f"Effective filter configuration, written by esekf {__version__}",
        f"command: {command_line(argv)}",
    ]
    for path in logs or ():
        lines.append(f"log: {Path(path).resolve()}")
    return "\n".join(lines)


def add_aid_arguments(p: argparse.ArgumentParser, help_text: str, *, settings: bool = True) -> None:
    """``--aid-topic T`` (repeatable), in its own group; ``settings``: the command reads the
    [aid] tables of --config."""
    title = "aiding streams (settings: the [aid] table of --config)" if settings else "aiding streams"
    p.add_argument_group(title).add_argument(
        "--aid-topic", action="append", default=[], metavar="T", help=help_text
    )


def aid_settings(args: argparse.Namespace):
    """The [aid] settings of --config (esekf.aid_config.AidSettings); None without --aid-topic.
    Tables that no --aid-topic names are warned about."""
    if not args.aid_topic:
        return None
    from esekf.aid_config import load_aid_settings

    try:
        settings = load_aid_settings(args.config)
    except ValueError as e:
        raise BadInput(f"bad configuration: {e}") from None
    for name in settings.unused(args.aid_topic):
        warn(f"{args.config}: [aid.\"{name}\"] configures a stream that no --aid-topic names")
    return settings


def prepare_aids(log: ImuLog, settings) -> list:
    """The log's aiding streams prepared with ``settings`` (esekf.aid.AidArrays); the
    samples outside the log are said on stderr, as the log's remarks are."""
    from esekf.aid_prepare import prepare_log

    remarks: list[str] = []
    prepared = prepare_log(log, settings, remarks)
    for r in remarks:
        warn(f"{log.source}: {r}")
    return prepared


def log_aids(args: argparse.Namespace, log: ImuLog) -> tuple[list, str]:
    """The --aid-topic streams of ``log`` (read with it, see :func:`read_options`) prepared
    for the filter, and their settings as TOML for the outputs (empty without --aid-topic)."""
    settings = aid_settings(args)
    if settings is None:
        return [], ""
    return prepare_aids(log, settings), "\n" + settings.to_toml(args.aid_topic)
