#!/usr/bin/env python3
"""The smoother against the forward filter on the BROAD development trials (BROAD's metric).

Per configuration (the defaults, and the BROAD profile): the mean 9D total / heading /
inclination RMSE of the forward filter and of the default smoother, how many trials the
smoother is no worse on in each, the 6D inclination, and the wall time of each (one
process, one trial after another; the machine's load is printed with it).

    python scripts/bench_smooth.py [--trials N] [--method average]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import broad_common as bc

from esekf.config import FilterConfig, load_config
from esekf.metrics import score
from esekf.progress import Progress
from esekf.readers import read_log
from esekf.run import run_filter
from esekf.smoother import METHODS, smooth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=0, help="the first N trials only (0: all)")
    ap.add_argument("--method", default="average", choices=METHODS)
    args = ap.parse_args()
    files = bc.trial_files()[: args.trials or None]
    logs = [read_log(f) for f in files]
    warm = logs[0].slice(0, 200)  # load the compiled code outside the timings
    run_filter(warm)
    smooth(warm, method=args.method)
    for name, cfg in (("defaults", FilterConfig()), ("broad", load_config("broad"))):
        rows, wall = [], np.zeros(2)
        with Progress(f"{name}", enabled=sys.stderr.isatty()) as bar:
            for k, log in enumerate(logs):
                gt, mask = log.truth_at_samples(), log.score_mask
                row = []
                for six_d in (False, True):
                    c = cfg.with_overrides(use_mag=False) if six_d else cfg
                    t0 = time.perf_counter()
                    f = run_filter(log, c)
                    t1 = time.perf_counter()
                    s = smooth(log, c, method=args.method)
                    t2 = time.perf_counter()
                    if not six_d:
                        wall += (t1 - t0, t2 - t1)
                    for r in (f, s):
                        sc = score(r.q_wb, gt, mask, six_d=six_d)
                        row += [sc.total, sc.heading, sc.inclination]
                rows.append(row)
                bar(k + 1, len(logs))
        a = np.array(rows)  # per trial: 9D fwd t/h/i, 9D smooth t/h/i, 6D fwd t/h/i, 6D smooth t/h/i
        n = len(a)
        print(f"\n{name}: {n} trials, mean RMSE (deg); 'no worse' counts the trials")
        print("             9D total  heading  inclination   6D inclination")
        for label, o in (("forward", 0), (args.method, 3)):
            print(f"  {label:10s} {a[:, o].mean():8.3f} {a[:, o + 1].mean():8.3f} {a[:, o + 2].mean():12.3f}"
                  f" {a[:, 6 + o + 2].mean():16.3f}")  # fmt: skip
        wins = [int(np.sum(a[:, 3 + j] <= a[:, j])) for j in range(3)] + [int(np.sum(a[:, 11] <= a[:, 8]))]
        print(f"  no worse   {wins[0]:5d}/{n} {wins[1]:5d}/{n} {wins[2]:9d}/{n} {wins[3]:13d}/{n}")
        print(f"  wall time (9D): forward {wall[0]:.2f} s, smoother {wall[1]:.2f} s "
              f"({wall[1] / wall[0]:.1f}x; load {os.getloadavg()[0]:.1f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
