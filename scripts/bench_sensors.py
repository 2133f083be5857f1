#!/usr/bin/env python3
"""The filter's defaults on sensors unlike BROAD's, against vqf, in one run.

Each simulated sensor of esekf.sim_sensors (rates 50-1000 Hz, tactical to phone noise,
uncalibrated magnetometers in five units, recorder timing faults), several seeds each, and
optionally the BROAD development trials. Every filter gets the same samples: the log as
``--repair`` reads it (repeated stamps dropped, gaps kept). esekf runs with a configuration
(default: FilterConfig(), or --config FILE or a profile name, several times to compare
configurations in one run), vqf's ``VQF`` with its defaults at the nominal
rate (it needs a fixed sample time). Scores are BROAD's metric (esekf.metrics): 9D total
error with the absolute heading, 6D inclination; ratios below 1 mean esekf is better.

The "magnetometer unit" column is the unit esekf's reader would assume from the field's
norm (it converts known units to microtesla; the filter itself needs only the direction).

    python scripts/bench_sensors.py [--seeds 3] [--duration 120] [--broad-trials 19]
                                    [--sensors a,b] [--config FILE.toml|broad ...] [--calibrate]
                                    [--drawn N [--first-drawn K]] [--json OUT]

``--drawn N`` adds N sensors drawn at random from physical ranges (esekf.sim_population),
one log each, and a table of the per-log ratios over them: sensors no one tuned on.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import peers

from esekf.calibrate import calibrate
from esekf.config import FilterConfig, load_config
from esekf.log import ImuLog
from esekf.metrics import score
from esekf.run import run_filter
from esekf.sensor import SensorCalibration
from esekf.sim_population import drawn_sensor
from esekf.sim_sensors import SENSORS, simulate_sensor
from esekf.simulate import simulate
from esekf.validate import guess_mag_unit


def assumed_unit(log: ImuLog) -> str:
    """The magnetometer unit read_log would assume for the log (and convert from)."""
    unit, med = guess_mag_unit(log.mag_b, log.mag_new)
    return f"{unit} (median {med:.3g})"


def one_log(
    log: ImuLog, configs: list[FilterConfig], sensor: SensorCalibration | None = None
) -> list[dict[str, float]]:
    """9D total and 6D inclination of esekf (per configuration) and vqf on one log; inf where
    a filter failed. With a sensor calibration, both filters get the calibrated samples."""
    if sensor is not None:
        log = sensor.apply(log)
    gt = log.truth_at_samples()
    mask = log.score_mask
    rate = log.rate_hz
    v9 = score(peers.vqf(log.gyr_b, log.acc_b, log.mag_b, rate), gt, mask).total
    v6 = score(peers.vqf(log.gyr_b, log.acc_b, None, rate), gt, mask, six_d=True).inclination
    outs = []
    for config in configs:
        out: dict[str, float] = {}
        r9 = run_filter(log, config)
        r6 = run_filter(log, config.with_overrides(use_mag=False))
        for key, q in (("esekf_9d", r9.q_wb), ("esekf_6d", r6.q_wb)):
            if not np.all(np.isfinite(q)):
                out[key] = float("inf")
        out.setdefault("esekf_9d", score(r9.q_wb, gt, mask).total)
        out.setdefault("esekf_6d", score(r6.q_wb, gt, mask, six_d=True).inclination)
        outs.append({**out, "vqf_9d": v9, "vqf_6d": v6})
    return outs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed .. first-seed + seeds - 1 (another range: logs not tuned on)")
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per simulated log")
    ap.add_argument("--sensors", default=",".join(SENSORS), help="comma-separated names")
    ap.add_argument("--broad-trials", type=int, default=19, help="BROAD trials to add (0: none)")
    ap.add_argument(
        "--config", action="append", help="esekf configuration, a file or a profile name (default: "
        "FilterConfig()); given several times, each gets its rows beside the same vqf figures",
    )
    ap.add_argument(
        "--drawn", type=int, default=0, help="also this many sensors drawn at random from physical "
        "ranges (esekf.sim_population; one log each; sensors nobody tuned on)",
    )
    ap.add_argument("--first-drawn", type=int, default=0, help="seed of the first drawn sensor")
    ap.add_argument("--json", type=Path, help="write the per-log figures here")
    ap.add_argument(
        "--calibrate", action="store_true",
        help="also run each sensor as `esekf calibrate` on another log of it, then --config, would "
        "(both filters get the calibrated samples; esekf also the [filter] figures)",
    )
    args = ap.parse_args(argv)
    names = args.config or [None]
    configs = [load_config(c) if c else FilterConfig() for c in names]
    # with several configurations, each row says which one it is
    tags = [f" [{Path(c).stem if c else 'defaults'}]" for c in names] if len(names) > 1 else [""]
    rows: dict[str, dict] = {}

    def add(name: str, units: str, per_log: list[list[dict]]) -> None:
        for k, tag in enumerate(tags):
            rows[name + tag] = {"units": units, "logs": [p[k] for p in per_log]}

    for name in [s for s in args.sensors.split(",") if s]:
        per = []
        units = "ok"
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        for seed in seeds:
            log = simulate_sensor(name, args.duration, seed).log
            units = assumed_unit(log)
            per.append(one_log(log, configs))
        add(name, units, per)
        if args.calibrate:
            cal = calibrate([simulate_sensor(name, args.duration, 1000).log])
            cfgs = [c.with_overrides(**cal.filter) for c in configs]
            per = [one_log(simulate_sensor(name, args.duration, seed).log, cfgs, cal.sensor)
                   for seed in seeds]
            add(f"{name}, calibrated", units, per)
        print(f"{name}: done", file=sys.stderr, flush=True)
    drawn: list[str] = []
    for seed in range(args.first_drawn, args.first_drawn + args.drawn):
        name, sim_cfg = drawn_sensor(seed, args.duration)
        log = simulate(sim_cfg).log
        add(name, assumed_unit(log), [one_log(log, configs)])
        drawn.append(name)
        print(f"{name}: done", file=sys.stderr, flush=True)
    if args.broad_trials > 0:
        import broad_common as bc

        from esekf.readers import read_log

        try:
            files = bc.trial_files()[: args.broad_trials]
        except SystemExit as e:
            print(f"BROAD skipped: {e}", file=sys.stderr)
            files = []
        if files:
            per = [one_log(read_log(f), configs) for f in files]
            add(f"BROAD ({len(files)} trials)", "uT (real data)", per)

    def mean(logs: list[dict], k: str) -> float:
        return float(np.mean([d[k] for d in logs]))

    print("| sensor | logs | magnetometer unit | esekf 9D | vqf 9D | ratio "
          "| esekf 6D incl. | vqf 6D incl. | ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        L = r["logs"]
        e9, v9, e6, v6 = (mean(L, k) for k in ("esekf_9d", "vqf_9d", "esekf_6d", "vqf_6d"))
        print(f"| {name} | {len(L)} | {r['units']} | {e9:.2f} | {v9:.2f} | {e9 / v9:.2f}x "
              f"| {e6:.2f} | {v6:.2f} | {e6 / v6:.2f}x |")
    if drawn:
        print()
        print("| drawn sensors | configuration | 9D: median ratio | logs <= 0.9x | worst "
              "| 6D: median ratio | logs <= 0.9x | worst |")
        print("|---|---|---|---|---|---|---|---|")
        for tag in tags:
            logs = [rows[n + tag]["logs"][0] for n in drawn]
            cells = []
            for e, v in (("esekf_9d", "vqf_9d"), ("esekf_6d", "vqf_6d")):
                rat = np.array([d[e] / d[v] for d in logs])
                cells += [f"{np.median(rat):.2f}x", f"{int(np.sum(rat <= 0.9))} / {len(rat)}",
                          f"{np.max(rat):.2f}x"]
            print(f"| {len(drawn)} | {tag.strip(' []') or 'defaults'} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
