"""esekf replay: a log through the filter into Rerun, CSV or MCAP, with a short summary."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from esekf.commands.common import (
    BadInput,
    add_aid_arguments,
    add_config_arguments,
    add_read_arguments,
    aid_settings,
    command_line,
    config_header,
    effective_config,
    log_aids,
    positive_int,
    read_one,
    refuse_overwriting,
    warn,
)
from esekf.writers.atomic import atomic_output

HELP = "run the filter over a log; save or stream it to Rerun, write CSV/MCAP estimates"
DESCRIPTION = """\
Run the attitude filter over LOG (any format `esekf info` reads: MCAP, ROS 1 .bag, ROS 2
.db3 or bag folder, BROAD .mat/.hdf5, CSV, EuRoC folder; default: the bundled sample) and
print a short summary: duration, samples, rate, rejected samples, the final gyro bias with
its 1-sigma, and BROAD's errors (RMSE of total, heading and inclination error over the
log's movement mask where ground truth is valid) when the log has ground truth.

With --aid-topic T (repeatable), an absolute orientation from another source (motion
capture, a visual pose, a GNSS heading) aids the filter; its noise, gate, time offset and
frame alignment come from the [aid] tables of --config, and the summary gives a line per
stream (measurements used, gated, forced, mean NIS, innovation, heading offset).

By default the run is saved as ./<log name>.rrd, which `rerun FILE.rrd` opens. The
effective configuration goes into every output (the .rrd's /config, the MCAP's metadata
"esekf.config", the CSV's sidecar FILE.csv.config.toml), with the command that made it.
Outputs appear whole or not at all: a run that fails or is interrupted leaves what was
there before. An output that is one of the inputs (the log, --config) is refused.
"""
EPILOG = """\
CSV columns: t_s,qw,qx,qy,qz (seconds; Hamilton, scalar first, sensor to reference), then
bias_x,bias_y,bias_z (rad/s), sigma_th_x..z (rad) and sigma_b_x..z (rad/s) (1-sigma in the
filter's error frame), flags (bitmask, see the sidecar), acc_nis, mag_nis (0 where the update
did not run). One row per IMU sample.
"""

# Above this many samples the dense Rerun series are thinned (about 36 bytes per row and
# entity in the .rrd: 100k samples make ~20 MB; an hour at 400 Hz unthinned would be ~1 GB).
AUTO_DECIMATE_ABOVE = 100_000
RERUN_MODES = {"save": (0, 1), "spawn": (0, 0), "connect": (0, 1), "none": (0, 0)}


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a speed factor (a number), got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"the speed must be positive, got {text}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", nargs="?", metavar="LOG", help="the log to replay (default: the bundled sample)")
    add_read_arguments(p)
    add_aid_arguments(
        p,
        "an aiding stream of absolute orientation (a PoseStamped, QuaternionStamped, "
        "PoseWithCovarianceStamped, TransformStamped or Odometry topic; in a CSV, the prefix P "
        "of columns P_qw..P_qz or P_heading); may be repeated; `esekf info LOG` lists candidates",
    )
    add_config_arguments(p)
    g = p.add_argument_group("outputs")
    g.add_argument(
        "--rerun",
        nargs="+",
        metavar=("MODE", "PATH|URL"),
        default=None,
        help="where the Rerun recording goes: 'save PATH' (default: save ./<log name>.rrd), "
        "'spawn' (a new viewer; needs a display), 'connect [URL]' (a running viewer, "
        "default rerun+http://127.0.0.1:9876/proxy), or 'none'",
    )
    g.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="FILE.csv|FILE.mcap",
        help="write the estimates to a CSV or MCAP file (may be given twice)",
    )
    g.add_argument(
        "--foxglove",
        action="store_true",
        help="MCAP output: also write Foxglove FrameTransform and PoseInFrame topics",
    )
    g.add_argument(
        "--realtime",
        nargs="?",
        const=1.0,
        type=_speed,
        metavar="SPEED",
        help="stream to Rerun paced at the log's rate times SPEED (default 1), as if live",
    )
    g.add_argument(
        "--decimate",
        type=positive_int,
        default=None,
        metavar="K",
        help="Rerun: keep every K-th sample of the dense series (raw sensors, attitude, errors, "
        "bias); of the NIS and innovations, the largest of each K; a flag set on any of K samples "
        f"shows on all K (default: all samples up to {AUTO_DECIMATE_ABOVE} per series, K chosen "
        "beyond to stay below that)",
    )
    g.add_argument(
        "--smooth",
        action="store_true",
        help="offline: the forward filter, then a backward Rauch-Tung-Striebel pass on the error "
        "state (every estimate then uses the whole log, future samples included)",
    )
    g.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration (TOML) and exit without running",
    )
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")


def _rerun_target(args: argparse.Namespace) -> tuple[str, str | None]:
    """(mode, target) from --rerun; a LOG swallowed by --rerun's list is given back."""
    tokens = list(args.rerun or ["save"])
    mode = tokens[0]
    if mode not in RERUN_MODES:
        args._subparser.error(
            f"--rerun: unknown mode {mode!r}; expected save PATH, spawn, connect URL or none"
        )
    _, most = RERUN_MODES[mode]
    # `--rerun save LOG` / `--rerun connect LOG`: a token that is no .rrd path or URL is the LOG.
    looks_like = {"save": lambda v: v.lower().endswith(".rrd"), "connect": lambda v: "://" in v}
    if len(tokens) == 2 and args.log is None and mode in looks_like and not looks_like[mode](tokens[1]):
        args.log = tokens.pop()
    extra = tokens[1 + most :]
    if extra and args.log is None and len(extra) == 1:
        args.log = extra.pop()
    if extra:
        args._subparser.error(f"--rerun {mode}: unexpected {' '.join(extra)!r}")
    return mode, (tokens[1] if len(tokens) > 1 else None)


def _default_rrd(log_name: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in log_name) or "esekf"
    return Path.cwd() / f"{safe}.rrd"


def run(args: argparse.Namespace) -> int:
    mode, target = _rerun_target(args)
    outs = [Path(o) for o in args.out]
    for o in outs:
        if o.suffix.lower() not in (".csv", ".mcap"):
            args._subparser.error(f"--out {o}: the file name must end in .csv or .mcap")
    if mode == "save" and target is not None and not target.lower().endswith(".rrd"):
        args._subparser.error(f"--rerun save {target}: the file name must end in .rrd")
    for o in [*outs, *([Path(target)] if mode == "save" and target else [])]:
        parent = o.parent if str(o.parent) else Path(".")
        if not parent.is_dir():
            raise BadInput(f"{o}: cannot write there, no such folder {parent}")
    if args.realtime is not None and mode in ("none", "save"):
        warn(f"--realtime paces a live stream; with --rerun {mode} it is ignored")
        args.realtime = None

    from esekf.paths import sample_log

    log_path = Path(args.log) if args.log is not None else sample_log()
    outputs = _outputs(outs, target if mode == "save" else None)
    refuse_overwriting(outputs, [log_path, args.config])
    config = effective_config(args)
    header = config_header(args._argv, [str(log_path)])
    if args.print_config:
        settings = aid_settings(args)
        aid_toml = "" if settings is None else "\n" + settings.to_toml(args.aid_topic)
        sys.stdout.write(config.to_toml(header) + aid_toml)
        return 0

    # Fail before the work when Rerun is missing or the viewer cannot be reached.
    if mode != "none":
        ro = _rerun_out()
    if mode in ("spawn", "connect"):
        if mode == "spawn":
            ro.check_display()
        else:
            ro.check_listening(target or ro.DEFAULT_URL)

    from esekf.compiled import load
    from esekf.progress import Activity, Progress
    from esekf.run import run_filter
    from esekf.summary import evaluate_run, format_summary, summarize

    log = read_one(log_path, args)
    aids, aid_toml = log_aids(args, log)
    csv = any(o.suffix.lower() == ".csv" for o in outs)
    load(smoother=args.smooth, csv=csv, enabled=not args.quiet, config=config)
    if args.smooth:
        from esekf.smoother import smooth

        with Progress("smooth", enabled=not args.quiet) as bar:
            results = smooth(log, config, progress=bar, aids=aids)
    else:
        # aids= only when there are some: a kernel without aiding takes runs without them
        with Progress("filter", enabled=not args.quiet) as bar:
            results = run_filter(log, config, progress=bar, aids=aids)
    # the scores feed only the printed summary and the recording's provenance
    summary = None if args.quiet and mode == "none" else summarize(log, results, evaluate_run(log, results))
    toml = config.to_toml(header) + aid_toml

    written: list[str] = []
    for o in outs:
        with Activity(f"writing {o.name}", enabled=not args.quiet):
            _write_estimates(o, log, results, toml, foxglove=args.foxglove)
        written.append(f"{o}" + (f" (+ {o}.config.toml)" if o.suffix.lower() == ".csv" else ""))

    if mode != "none":
        provenance = _provenance_md(args, log, results, summary)
        rrd = (Path(target) if target else _default_rrd(log.name)) if mode == "save" else None
        if rrd is not None and not target:
            refuse_overwriting([*outputs, ("--rerun save", rrd)], [log_path, args.config])
        decimate = args.decimate or max(1, -(-len(log) // AUTO_DECIMATE_ABOVE))
        if decimate > 1 and args.decimate is None:
            warn(
                f"Rerun: dense series keep every {decimate}th sample ({len(log)} samples; "
                "--decimate 1 keeps all)"
            )
        bp = ro.build_blueprint(log, results, decimate=decimate)
        # A saved recording goes to a temporary file, renamed once it is flushed and closed.
        with atomic_output(rrd) if rrd is not None else contextlib.nullcontext(target) as sink:
            rec = ro.open_recording(mode, None if sink is None else str(sink), bp)
            try:
                with Progress("rerun", enabled=not args.quiet) as bar:
                    ro.send_replay(
                        rec,
                        log,
                        results,
                        config_toml=toml,
                        provenance_md=provenance,
                        decimate=decimate,
                        realtime=args.realtime,
                        progress=bar,
                        aids=aids,
                    )
                rec.flush()
            finally:
                rec.disconnect()
        if rrd is not None:
            written.append(f"{rrd} (open with: rerun {rrd})")
        else:
            written.append(f"Rerun stream ({mode}{' ' + target if target else ''})")

    if not args.quiet:
        print(format_summary(log, results, summary, written))
    return 0


def _outputs(outs: list[Path], rrd: str | None) -> list[tuple[str, Path]]:
    """Every file the run writes, named as on the command line (a CSV's sidecar too)."""
    from esekf.writers.csv_writer import config_sidecar_path

    named: list[tuple[str, Path]] = []
    for o in outs:
        named.append(("--out", o))
        if o.suffix.lower() == ".csv":
            named.append((f"--out {o}: its sidecar", config_sidecar_path(o)))
    if rrd:
        named.append(("--rerun save", Path(rrd)))
    return named


def _rerun_out():
    """esekf.rerun_out, or a clear message when rerun-sdk (an optional dependency) is missing."""
    try:
        import esekf.rerun_out as ro
    except ImportError as e:
        raise BadInput(
            f"Rerun output needs rerun-sdk ({e}): pip install 'esekf[rerun]', or pass --rerun none"
        ) from None
    return ro


def _write_estimates(path: Path, log, results, toml: str, *, foxglove: bool = False) -> None:
    import numpy as np

    if path.suffix.lower() == ".csv":
        from esekf.writers.csv_writer import write_estimates_csv

        cols = {
            "bias_x": results.bias[:, 0],
            "bias_y": results.bias[:, 1],
            "bias_z": results.bias[:, 2],
            "sigma_th_x": results.sigma[:, 0],
            "sigma_th_y": results.sigma[:, 1],
            "sigma_th_z": results.sigma[:, 2],
            "sigma_b_x": results.sigma[:, 3],
            "sigma_b_y": results.sigma[:, 4],
            "sigma_b_z": results.sigma[:, 5],
            "flags": results.flags,
            "acc_nis": results.acc_nis,
            "mag_nis": results.mag_nis,
        }
        write_estimates_csv(path, results.t_ns, results.q_wb, cols, _csv_sidecar(toml), t_scale=1e-9)
        return
    from esekf.writers.mcap_writer import write_estimates_mcap

    extra = {
        "gyro_bias": results.bias,
        "gyro_bias_sigma": results.sigma[:, 3:6],
        "attitude_sigma": results.sigma[:, 0:3],
        "flags": results.flags.astype(np.float64),
        "acc_nis": results.acc_nis,
        "mag_nis": results.mag_nis,
    }
    write_estimates_mcap(
        path,
        results.t_ns,
        results.q_wb,
        frame_id=log.frame_id,
        parent_frame=log.truth.frame_id if log.truth is not None else "world",
        config_toml=toml,
        extra=extra,
        foxglove=foxglove,
    )


def _csv_sidecar(toml: str) -> str:
    """The configuration with the meaning of the CSV's flag bits, as TOML comments."""
    from esekf.results import FLAGS

    bits = ", ".join(f"{name}={bit}" for name, bit in FLAGS.items())
    return f"# flags column bits: {bits}\n" + toml


def _provenance_md(args: argparse.Namespace, log, results, summary) -> str:
    from esekf import __version__
    from esekf.aid_summary import aid_line

    lines = [
        f"# esekf {__version__} replay",
        "",
        f"- command: `{command_line(args._argv)}`",
        f"- log: `{log.source or log.name}`"
        + (f", topic `{log.topic}`" if log.topic else "")
        + f", frame `{log.frame_id}`",
        f"- {len(log)} samples, {log.duration_s:.3f} s at {log.rate_hz:.3f} Hz",
    ]
    for k, v in (log.provenance or {}).items():
        lines.append(f"- {k}: {v}")
    for r in log.repairs:
        lines.append(f"- repaired: {r}")
    for n in log.notices:
        lines.append(f"- notice: {n}")
    for n in log.remarks:
        lines.append(f"- note: {n}")
    lines += ["", "## result", ""]
    d = summary.as_dict()
    lines.append(f"- mode: {d['mode']}, {results.config.convention}/{results.config.error} error")
    lines.append(f"- rejections: {d['rejections']}")
    counts = results.counts()
    lines.append("- flag counts: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    never = [k for k, v in counts.items() if not v]
    if never:
        lines.append("- flags never set (no row in the flags view): " + ", ".join(never))
    lines.append(
        "- final bias (deg/s, 1 sigma): "
        + ", ".join(
            f"{a} {v:+.4f} ± {s:.4f}"
            for a, v, s in zip("xyz", summary.bias_dps, summary.bias_sigma_dps, strict=True)
        )
    )
    for a in summary.aids:
        lines.append(f"- {aid_line(a).replace('aid        ', 'aiding stream ', 1)}")
    if summary.scores is not None:
        sc = summary.scores
        lines.append(
            f"- RMSE vs ground truth: total {sc.total:.3f}, heading {sc.heading:.3f}, "
            f"inclination {sc.inclination:.3f} deg over {sc.n} samples"
        )
    lines += [
        "",
        "Euler angles: intrinsic z-y'-x'' (yaw, pitch, roll) of the sensor-to-reference attitude.",
        "Entities: see `esekf.rerun_out`.",
    ]
    return "\n".join(lines) + "\n"
