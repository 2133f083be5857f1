"""esekf evaluate: errors against ground truth, per log and their mean."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from esekf.commands.common import (
    add_aid_arguments,
    add_config_arguments,
    add_read_arguments,
    config_header,
    effective_config,
    log_aids,
    read_one,
)

HELP = "run the filter over logs with ground truth; BROAD errors per log and their mean"
DESCRIPTION = """\
Run the filter over each LOG and score it as the BROAD benchmark does: the RMSE of the
total, heading and inclination error (degrees) over the log's movement mask where the
ground truth is valid (6D runs: after removing one constant heading offset per log), and
the plain mean over the logs. Every LOG must have ground truth.

--lag also measures how long the IMU lags the ground truth (its own filtering and the
clock offset between the two recorders): the imu_delay that minimises the mean error over
the logs, from -10 to +20 ms (the state does not depend on it, so no extra filter runs).

With --aid-topic T (repeatable), every run uses that aiding stream of each log, with the
[aid] tables of --config (as `esekf replay --aid-topic`); a line per log and stream says
what the filter made of it (measurements used, gated, forced, mean NIS).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="logs with ground truth")
    add_read_arguments(p)
    add_aid_arguments(
        p,
        "an aiding stream of every LOG the runs use, as `esekf replay --aid-topic` reads it; "
        "may be repeated",
    )
    add_config_arguments(p)
    p.add_argument(
        "--lag", action="store_true", help="also find the IMU's lag against the truth (the imu_delay to set)"
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:

    from esekf.aid_summary import aid_line
    from esekf.compiled import load
    from esekf.errors import LogError
    from esekf.progress import Progress
    from esekf.run import run_filter
    from esekf.summary import evaluate_run, summarize

    config = effective_config(args)
    rows = []
    aid_lines: list[str] = []
    state_runs = []
    aid_toml = ""
    load(enabled=not args.quiet, config=config)
    with Progress("evaluate", enabled=not args.quiet) as bar:
        for k, path in enumerate(args.logs):
            log = read_one(path, args)
            if log.truth is None:
                raise LogError("the log has no ground truth to evaluate against", path=str(path))
            aids, aid_toml = log_aids(args, log)
            results = run_filter(log, config, aids=aids)
            if args.lag:
                # the state itself: every candidate delay's report follows from it
                at_zero = config.with_overrides(imu_delay=0.0)
                state = run_filter(log, at_zero, aids=aids) if config.imu_delay else results
                state_runs.append((log, state))
            sc = evaluate_run(log, results)
            if sc is None:
                raise LogError("no valid ground truth inside the log's score mask", path=str(path))
            s = summarize(log, results, sc)
            rows.append(
                {
                    "log": str(path),
                    "name": log.name,
                    **sc.as_dict(),
                    "rejections": s.rejections,
                    "duration_s": log.duration_s,
                    **({"aids": [a.as_dict() for a in s.aids]} if args.aid_topic else {}),
                }
            )
            aid_lines += [f"{log.name}: {aid_line(a).removeprefix('aid').lstrip()}" for a in s.aids]
            bar(k + 1, len(args.logs))
    keys = ("total_deg", "heading_deg", "inclination_deg")
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys}
    mode = "6D" if not config.use_mag else "9D"
    lag = None
    if args.lag:
        from esekf.imu_delay import estimate_imu_delay

        lag = estimate_imu_delay(state_runs, six_d=not config.use_mag)
    if args.json:
        out = {
            "mode": mode,
            "logs": rows,
            "mean": {**mean, "logs": len(rows)},
            **({"imu_delay": asdict(lag)} if lag else {}),
            "config": config.to_dict(),
            "config_toml": config.to_toml(config_header(args._argv, args.logs)) + aid_toml,
        }
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    w = max(12, *(len(r["name"]) for r in rows))
    print(f"{'log':<{w}}  {'samples':>8}  {'total':>7}  {'heading':>7}  {'incl.':>7}   RMSE, deg ({mode})")
    for r in rows:
        print(
            f"{r['name']:<{w}}  {r['samples']:>8}  {r['total_deg']:>7.3f}  {r['heading_deg']:>7.3f}  "
            f"{r['inclination_deg']:>7.3f}"
        )
    print(
        f"{'mean of ' + str(len(rows)):<{w}}  {'':>8}  {mean['total_deg']:>7.3f}  "
        f"{mean['heading_deg']:>7.3f}  {mean['inclination_deg']:>7.3f}"
    )
    for line in aid_lines:
        print(f"aid  {line}")
    if lag:
        print(
            f"IMU lag behind the truth: {lag.seconds * 1e3:.1f} ms over {lag.logs} log(s) (mean {lag.what} "
            f"{lag.error_deg:.3f} deg there, {lag.error_at_zero_deg:.3f} with none): "
            f"set imu_delay = {lag.seconds:.4f}"
        )
    return 0
