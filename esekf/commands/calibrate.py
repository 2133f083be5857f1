"""esekf calibrate: a sensor profile read off logs without ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from esekf.commands.common import (
    BadInput,
    add_read_arguments,
    command_line,
    read_one,
    refuse_overwriting,
    warn,
)
from esekf.writers.atomic import atomic_output

HELP = "a sensor profile for --config, read off its logs (no ground truth needed)"
DESCRIPTION = """\
Read off one or more logs of the same sensor what needs no ground truth, and write it as a
sensor profile that `esekf replay --config PROFILE.toml` (and every other command) takes:

  [filter]  gyr_noise and zru_noise from the rests (and gyr_bias_rw when a rest lasts a
            minute or more: Allan deviation), mag_delay when the magnetometer's lag shows,
            gyr_rate_noise when the stamps are jittered about an even sampling
  [sensor]  the magnetometer's hard and soft iron (an ellipsoid fit; removed from the field
            before the filter), and the gyro bias at rest (written commented out: a turn-on
            bias rarely repeats between power-ups; uncomment it where it does)

It also prints the sample rate and the timing quality. The magnetometer fit needs the
sensor turned through many orientations; with too few it fits the hard iron only, or
nothing, and says so. Logs in any magnetometer unit work: the profile keeps the log's unit.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="logs of one sensor")
    add_read_arguments(p)
    p.add_argument("--out", metavar="PROFILE.toml", help="write the profile (default: print it)")


def run(args: argparse.Namespace) -> int:
    from esekf.calibrate import calibrate

    if args.out and not args.out.endswith(".toml"):
        args._subparser.error(f"--out {args.out}: the file name must end in .toml")
    if args.out:
        refuse_overwriting([("--out", Path(args.out))], list(args.logs))
    args.config = None  # the raw samples are what is calibrated
    logs = [read_one(path, args) for path in args.logs]
    try:
        cal = calibrate(logs)
    except ValueError as e:
        raise BadInput(str(e)) from None
    for line in cal.report:
        print(line)
    for line in cal.notes:
        warn(line)
    header = [f"Sensor profile written by {command_line(args._argv)}"]
    header += [f"log: {Path(p).resolve()}" for p in args.logs]
    header += cal.report
    text = "\n".join(f"# {h}" for h in header) + "\n\n[filter]\n"
    text += "".join(f"{k} = {float(v)!r}\n" for k, v in cal.filter.items())
    lines = cal.sensor.to_toml().splitlines()
    if all(b == b for b in cal.gyr_bias_at_rest):  # measured (not nan)
        bias = ", ".join(f"{b!r}" for b in cal.gyr_bias_at_rest)
        lines[1] = (f"# gyr_bias = [{bias}]  # rad/s at rest in these logs; uncomment it if the "
                    "bias repeats between power-ups")
    else:
        lines.pop(1)
    text += "\n" + "\n".join(lines) + "\n"
    if args.out:
        with atomic_output(args.out) as tmp:
            tmp.write_text(text)
        print(f"wrote {args.out}; use it with --config {args.out}")
    else:
        print(text, end="")
    return 0
