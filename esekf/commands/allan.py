"""esekf allan: Allan deviation of a static log and the noise parameters read off it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from esekf.commands.common import (
    BadInput,
    add_config_arguments,
    add_read_arguments,
    config_header,
    effective_config,
    read_one,
    refuse_overwriting,
    warn,
)
from esekf.writers.atomic import atomic_output, atomic_outputs

HELP = "Allan deviation of a static log; gyro/accelerometer noise read off it, as filter parameters"
DESCRIPTION = """\
Compute the overlapping Allan deviation of the gyro and accelerometer over a static part of
LOG, read off each axis's white-noise density, bias instability and random walk, print
them, plot the curves, and write the gyro's figures as the filter's noise parameters
(gyr_noise, gyr_bias_rw, zru_noise) in a TOML file --config reads. The accelerometer's
figures are printed but acc_noise is kept: in motion it must also cover linear
acceleration, which a static log cannot show. The longer the log, the longer the
correlation times it can see (bias instability needs minutes, random walk more).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="a log, static over the chosen span")
    add_read_arguments(p)
    add_config_arguments(p)
    g = p.add_argument_group("analysis")
    g.add_argument(
        "--start", type=float, default=0.0, metavar="S", help="start of the span, s from the log's start"
    )
    g.add_argument(
        "--duration", type=float, default=None, metavar="S", help="length of the span (default: to the end)"
    )
    g.add_argument(
        "--out", metavar="NOISE.toml", help="write the configuration with the fitted noise parameters"
    )
    g.add_argument("--plot", metavar="FILE.png", help="Allan deviation plot (default: next to --out)")


def _warn_short_span(path: str, res) -> None:
    """Name the figures read at taus the span is too short for (and gyr_bias_rw if it is one)."""
    import numpy as np

    from esekf.allan import SPAN_PER_TAU

    figures = res.short_span_figures()
    if not figures:
        return
    # gyr_bias_rw comes from the gyro's random walk where one is seen, else its bias instability.
    source = "random walk" if any(np.isfinite(f.random_walk) for f in res.gyr) else "bias instability"
    feeds = any(f.startswith("gyro") and source in f for f in figures)
    warn(
        f"{path}: the span ({res.duration_s:.1f} s) is too short for "
        + ", ".join(figures)
        + f": a figure read at tau needs about {SPAN_PER_TAU:g} tau of log, so these are unreliable"
        + ("; so is gyr_bias_rw, which is written from them" if feeds else "")
    )


def run(args: argparse.Namespace) -> int:
    from esekf.allan import analyse, plot

    if args.out and not args.out.endswith(".toml"):
        args._subparser.error(f"--out {args.out}: the file name must end in .toml")
    png = Path(args.plot) if args.plot else Path(args.out).with_suffix(".png") if args.out else None
    refuse_overwriting(
        [*([("--out", Path(args.out))] if args.out else []), *([("--plot", png)] if png else [])],
        [args.log, args.config],
    )
    log = read_one(args.log, args)
    try:
        res = analyse(log, args.start, args.duration)
    except ValueError as e:
        raise BadInput(str(e)) from None
    cfg = res.config(effective_config(args))
    report = res.report()
    print(report)
    _warn_short_span(args.log, res)
    print(
        f"filter: gyr_noise {cfg.gyr_noise:.3g} rad/s/sqrt(Hz), gyr_bias_rw {cfg.gyr_bias_rw:.3g} "
        f"rad/s^2/sqrt(Hz), zru_noise {cfg.zru_noise:.3g} rad/s"
    )
    if args.out:
        with atomic_outputs([args.out, png]) as (tmp, tmp_png):
            tmp.write_text(cfg.to_toml(config_header(args._argv, [args.log]) + "\n" + report))
            plot(res, tmp_png)
        print(f"wrote {args.out} and {png}")
    else:
        if png:
            with atomic_output(png) as tmp_png:
                plot(res, tmp_png)
        sys.stdout.write(cfg.to_toml())
    return 0
