#!/usr/bin/env python3
"""What each part of one 9D sample costs: the kernel's parts run in loops of their own.

One compiled loop runs the step's parts up to a chosen stage (mode): 0 predict of the nominal
state and the covariance, 1 plus the rest detector / zero-rate update, 2 plus the
accelerometer update, 3 plus the magnetometer update (the whole step but aiding), 4 the
whole step with the per-sample output writes of esekf.kernel.loop.run_log. The differences
between stages are the parts' costs, for the defaults and for the gyro scale's states (which
run the general code); configuration variants (no accelerometer low-pass, imu_delay,
mag_delay, no hard-iron fit, JPL, global error) are timed the same way. Interleaved rounds,
CPU time, median per stage.

    python scripts/profile_kernel.py [--samples N] [--repeat R]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_speed import load_data

from esekf.config import FilterConfig
from esekf.kernel import cov, extend
from esekf.kernel import layout as L
from esekf.kernel.loop import new_state, run_log, time_steps
from esekf.kernel.models_acc import acc_blocks
from esekf.kernel.models_mag import mag_blocks, record_offset
from esekf.kernel.models_rest import rest_blocks
from esekf.kernel.predict import predict_blocks
from esekf.kernel.state import clear_record, normalize_state
from esekf.kernel.step import initialize, reported_q


@njit(_nrt=False, error_model="numpy", fastmath={"contract"})
def _stages(mode, ext, dt, gyr, acc, mag, p, x, P, aux, rec, q_out):
    n = dt.shape[0]
    for i in range(n):
        g = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        a = (acc[i, 0], acc[i, 1], acc[i, 2])
        m = (mag[i, 0], mag[i, 1], mag[i, 2])
        clear_record(rec)
        if aux[L.A_INIT] < 0.5:
            initialize(x, P, aux, p, g, a, m, True)
            continue
        # ext: as esekf.kernel.loop.run_log decides it once per run (False: the plain filter)
        f, Pb, _, _, _ = predict_blocks(x, cov.load(P, aux, ext), aux, p, g, dt[i])
        if mode >= 1 and f & (L.F_GYR_BAD | L.F_DT_BAD) == 0:
            f, Pb = rest_blocks(x, Pb, aux, rec, p, g, a, dt[i])
        if mode >= 2:
            f, Pb = acc_blocks(x, Pb, aux, rec, p, a, dt[i])
        if mode >= 3:
            f, Pb = mag_blocks(x, Pb, aux, rec, p, m)
        cov.store(P, aux, Pb)
        normalize_state(x)
        record_offset(aux, rec, p)
        q = reported_q(x, aux, p)
        q_out[i, 0] = q[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    log = load_data(args.samples)
    n = len(log)
    dt = time_steps(log.t_ns)
    g, a, m = log.gyr_b, log.acc_b, log.mag_b
    mn = np.ones(n, np.bool_)
    base = FilterConfig()
    configs = {
        "default": base,
        "acc_lp_tau 0": base.with_overrides(acc_lp_tau=0.0),
        "imu_delay 5 ms": base.with_overrides(imu_delay=0.005),
        "mag_delay 5 ms": base.with_overrides(mag_delay=0.005),
        "no hard-iron fit": base.with_overrides(mag_iron_tau=0.0),
        "JPL": base.with_overrides(convention="jpl"),
        "global error": base.with_overrides(error="global"),
    }

    def stage(cfg, mode):
        p = cfg.to_params()
        x, P, aux, rec = new_state(p)
        q = np.empty((n, 4))
        if mode < 4:
            ext = extend.may_extend(p, aux)
            return lambda: _stages(mode, ext, dt, g, a, m, p, x, P, aux, rec, q)
        b, var, recs = np.empty((n, 3)), np.empty((n, L.N_ERR)), np.empty((n, L.N_REC))
        fl, c = np.empty(n, np.uint32), np.empty((0, L.N_ERR, L.N_ERR))
        from esekf.kernel.loop import no_aids

        na = no_aids()
        return lambda: run_log(dt, g, a, m, mn, p, x, P, aux, rec, q, b, var, recs, fl, c, *na)

    names = ["predict", "+ rest", "+ acc", "+ mag", "run_log"]
    # the gyro scale's states, taught by the slow low-pass: the general code throughout
    scaled = base.with_overrides(gyr_scale_sigma=0.001, gyr_scale_lp_tau=10.0)
    cases = {("default", names[k]): (base, k) for k in range(5)}
    cases.update({("gyr scale states", names[k]): (scaled, k) for k in range(5)})
    for name, cfg in configs.items():
        if name != "default":
            cases[(name, "run_log")] = (cfg, 4)
    # each case restarts from a fresh state so every round filters the same samples
    times: dict[tuple[str, str], list[float]] = {k: [] for k in cases}
    for cfg, mode in cases.values():
        stage(cfg, mode)()  # compile, warm
    for _ in range(args.repeat):
        for k, (cfg, mode) in cases.items():
            fn = stage(cfg, mode)
            t0 = time.process_time()
            fn()
            times[k].append(time.process_time() - t0)
    med = {k: float(np.median(v)) / n * 1e9 for k, v in times.items()}
    print(f"{n} samples, {args.repeat} rounds, CPU time, load {os.getloadavg()[0]:.1f}; ns/sample")
    for variant in ("default", "gyr scale states"):
        print(f"  {variant}:")
        prev = 0.0
        for s in names:
            t = med[(variant, s)]
            print(f"    {s:12s} {t:7.1f}  (part {t - prev:6.1f})")
            prev = t
    ref = med[("default", "run_log")]
    for name in configs:
        if name != "default":
            t = med[(name, "run_log")]
            print(f"  {name:16s} run_log {t:7.1f}  ({t - ref:+6.1f} vs default)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
