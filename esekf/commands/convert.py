"""esekf convert: any supported log to an MCAP file of standard ROS 2 messages."""

from __future__ import annotations

import argparse
from pathlib import Path

from esekf.commands.common import BadInput, add_read_arguments, read_options, refuse_overwriting, warn

HELP = "convert any supported log to an MCAP of ROS 2 messages (IMU, magnetic field, ground truth)"
DESCRIPTION = """\
Read IN with the same readers and checks as `esekf replay` and write OUT, an MCAP file of
ROS 2 messages: sensor_msgs/msg/Imu on /imu, sensor_msgs/msg/MagneticField (tesla) on /mag,
geometry_msgs/msg/QuaternionStamped ground truth on /ground_truth and the movement mask as
std_msgs/msg/Bool on /movement, which Foxglove, rosbags and mcap-ros2-support open.
OUT appears whole or not at all (an interrupted run leaves what was there before); OUT
may not be IN.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="IN", help="the log to convert")
    p.add_argument("output", metavar="OUT", help="the MCAP file to write (.mcap)")
    add_read_arguments(p)
    p.add_argument(
        "--compression",
        choices=("zstd", "lz4", "none"),
        default="zstd",
        help="chunk compression (default zstd)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")


def run(args: argparse.Namespace) -> int:
    from esekf.progress import Activity
    from esekf.writers.convert import convert

    out = Path(args.output)
    if out.suffix.lower() != ".mcap":
        args._subparser.error(f"OUT {out}: the output file name must end in .mcap")
    refuse_overwriting([("OUT", out)], [args.input])
    try:
        with Activity(f"converting {Path(args.input).name}", enabled=not args.quiet):
            log = convert(args.input, out, read_options(args), compression=args.compression)
    except ValueError as e:
        from esekf.errors import LogError

        if isinstance(e, LogError):
            raise
        raise BadInput(str(e)) from None
    for r in log.repairs:
        warn(f"{args.input}: repaired: {r}")
    for n in log.notices:
        warn(f"{args.input}: notice: {n}")
    for n in log.remarks:
        warn(f"{args.input}: {n}")
    if not args.quiet:
        parts = [f"{len(log)} IMU samples ({log.duration_s:.2f} s at {log.rate_hz:.2f} Hz)"]
        if log.has_mag:
            import numpy as np

            parts.append(f"{int(np.count_nonzero(log.mag_new))} magnetometer samples")
        if log.truth is not None:
            parts.append(f"{len(log.truth)} ground-truth samples")
        if log.score_mask is not None:
            parts.append("the movement mask")
        print(f"wrote {out}: " + ", ".join(parts))
    return 0
