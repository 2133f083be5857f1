#!/usr/bin/env python3
"""Whole-log speed of two source trees of the package, A against B, on the same data.

Two versions of the package cannot share one interpreter: each tree gets a warm worker
process of its own (PYTHONPATH set to the tree, one thread), and this parent drives them in
interleaved rounds, A B A B ..., each case timed in CPU time inside the worker. Reported per
case: the median of the per-round ratios time(A) / time(B) (above 1: B is faster), with the
range and the load; and both against vqf's VQF.updateBatch of the same round (run by A's
worker; vqf is the same in both).

    python scripts/bench_ab.py TREE_A TREE_B [--samples N] [--repeat R] [--config FILE.toml]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parent

WORKER = r"""
import json, os, sys, time
import esekf.config, esekf.run  # this tree's package, before bench_speed puts its own first
sys.path.insert(0, {scripts!r})
import numpy as np
from bench_speed import load_data
import peers
from esekf.config import FilterConfig, load_config
from esekf.run import run_arrays
log = load_data({n})
g, a, m, t, rate = log.gyr_b, log.acc_b, log.mag_b, log.t_ns, log.rate_hz
c9 = load_config({config!r}) if {config!r} else FilterConfig()
c6 = c9.with_overrides(use_mag=False)
cases = {{
    "9D": lambda: run_arrays(t, g, a, m, None, c9),
    "6D": lambda: run_arrays(t, g, a, None, None, c6),
    "9D JPL": lambda: run_arrays(t, g, a, m, None, c9.with_overrides(convention="jpl")),
    "9D global": lambda: run_arrays(t, g, a, m, None, c9.with_overrides(error="global")),
    "vqf 9D": lambda: peers.vqf(g, a, m, rate),
    "vqf 6D": lambda: peers.vqf(g, a, None, rate),
}}
for f in cases.values():
    f()
print("ready", esekf.__file__, flush=True)
for line in sys.stdin:
    name = line.strip()
    t0 = time.process_time()
    cases[name]()
    print(json.dumps(time.process_time() - t0), flush=True)
"""


def start(tree: Path, n: int, config: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER.format(scripts=str(SCRIPTS), n=n, config=config)],
        cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline().strip()
    if line != f"ready {tree / 'esekf' / '__init__.py'}":
        raise SystemExit(f"bench_ab: the worker for {tree} did not start ({line!r})")
    return proc


def ask(proc: subprocess.Popen, case: str) -> float:
    proc.stdin.write(case + "\n")
    proc.stdin.flush()
    return float(json.loads(proc.stdout.readline()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tree_a", type=Path)
    ap.add_argument("tree_b", type=Path)
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--config", default="", help="both trees run this configuration (a TOML file or a "
                    "profile name; its 6D case without the magnetometer) instead of the defaults")
    args = ap.parse_args(argv)
    cfg = str(Path(args.config).resolve()) if args.config and Path(args.config).exists() else args.config
    A = start(args.tree_a.resolve(), args.samples, cfg)
    B = start(args.tree_b.resolve(), args.samples, cfg)
    cases = ("9D", "6D", "9D JPL", "9D global")
    ratio: dict[str, list[float]] = {c: [] for c in cases}
    vs_vqf: dict[str, list[float]] = {f"{w} {c}": [] for w in "AB" for c in cases}
    load0 = os.getloadavg()[0]
    for r in range(args.repeat):
        v9, v6 = ask(A, "vqf 9D"), ask(A, "vqf 6D")
        for c in cases:
            # alternate which tree goes first, so neither always runs on a warmer cache
            ta, tb = (ask(A, c), ask(B, c)) if r % 2 == 0 else tuple(reversed((ask(B, c), ask(A, c))))
            ratio[c].append(ta / tb)
            v = v6 if c == "6D" else v9
            vs_vqf[f"A {c}"].append(v / ta)
            vs_vqf[f"B {c}"].append(v / tb)
        print(f"round {r + 1}/{args.repeat}", file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    for p in (A, B):
        p.stdin.close()
        p.wait()
    print(f"{args.samples} samples, {args.repeat} interleaved rounds, CPU time, one thread; "
          f"load {load0:.1f} -> {load1:.1f} on {os.cpu_count()} CPUs"
          + (f"; configuration {args.config}" if args.config else ""))  # fmt: skip
    print(f"{'case':10s} {'A/B time':>9s} {'(min..max)':>13s} {'A vs vqf':>9s} {'B vs vqf':>9s}")
    for c in cases:
        r = np.array(ratio[c])
        print(
            f"{c:10s} {np.median(r):8.3f}x ({r.min():.2f}..{r.max():.2f}) "
            f"{np.median(vs_vqf['A ' + c]):8.2f}x {np.median(vs_vqf['B ' + c]):8.2f}x"
        )
    print("A/B time above 1: B is faster. 'vs vqf': vqf's time / the filter's (above 1: faster "
          "than vqf; 6D against vqf 6D, the rest against vqf 9D).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
