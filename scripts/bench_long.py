"""Benchmark: long logs through the commands, with each command's peak memory.

Simulates a recording of --hours hours at --rate Hz (esekf.simulate, with ground truth;
written once as a ROS 2 MCAP in --dir, in pieces of an hour so that making it stays small),
then runs each command on it in a fresh process and reports its peak resident memory (the
child's own ru_maxrss from wait4, which includes the interpreter, numba and the libraries),
its wall-clock and CPU seconds (user + system, from the same wait4; on a shared machine the
wall clock depends on the load, the CPU seconds much less), and the output's size, each
also per hour of log:

- ``info``; ``convert`` to a new MCAP; ``replay`` into an .rrd, into a CSV (``--rerun
  none``), and ``replay --smooth`` (``--rerun none``).

    python scripts/bench_long.py [--hours 1] [--rate 285] [--dir /tmp/esekf-long] [--keep]
    python scripts/bench_long.py --hours 10   # 1e7 samples: 1.8 GB of MCAP, about 3 GB to make

The compiled filter is loaded once before the timed runs, so no command pays for numba's
compilation.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PIECE_S = 3600.0


def make_log(path: Path, hours: float, rate_hz: float) -> int:
    """A simulated log of ``hours`` hours: simulations of up to an hour each (motion, rests,
    linear accelerations, magnetic disturbances), one after the other on one clock. The
    attitude jumps where one ends and the next begins, which the filter takes as it comes:
    what is measured is the cost, not the accuracy."""
    import numpy as np

    from esekf.log import GroundTruth, ImuLog
    from esekf.simulate import SimConfig, simulate
    from esekf.writers.ros2_log import write_ros2_log

    total_s = hours * 3600.0
    parts, t0 = [], 0
    k = 0
    while t0 * 1e-9 < total_s - 0.5 / rate_hz:
        dur = min(PIECE_S, total_s - t0 * 1e-9)
        sim = simulate(
            SimConfig(
                duration_s=dur, rate_hz=rate_hz, seed=k, lin_acc_episodes=int(dur / 60),
                mag_disturbances=int(dur / 120), rest_breaks=int(dur / 300),
            )
        )
        log = sim.log
        parts.append((log.t_ns - log.t_ns[0] + t0, log))
        t0 += int(log.t_ns[-1] - log.t_ns[0]) + round(1e9 / rate_hz)
        k += 1
        print(f"  simulated {t0 * 1e-9 / 3600:.2f} h", file=sys.stderr)
    t = np.concatenate([p[0] for p in parts])

    def cat(f):
        return np.concatenate([f(p[1]) for p in parts])

    first = parts[0][1]
    log = ImuLog(
        t_ns=t, gyr_b=cat(lambda g: g.gyr_b), acc_b=cat(lambda g: g.acc_b), mag_b=cat(lambda g: g.mag_b),
        mag_new=cat(lambda g: g.mag_new), name=path.stem, frame_id=first.frame_id,
        truth=GroundTruth(t_ns=t, q_rb_wxyz=cat(lambda g: g.truth.q_rb_wxyz), frame_id=first.truth.frame_id),
        score_mask=cat(lambda g: g.score_mask),
    )
    write_ros2_log(log, path)
    return len(log)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def run(args: list[str], cwd: Path) -> tuple[float, float, float, int, str]:
    """One command in a fresh process: (wall seconds, CPU seconds, peak MB, exit code,
    stderr's last line)."""
    start = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "esekf", *args], cwd=cwd, env=_env(),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    err = p.stderr.read() if p.stderr else ""
    _, status, usage = os.wait4(p.pid, 0)
    seconds = time.perf_counter() - start
    p.returncode = os.waitstatus_to_exitcode(status)
    lines = err.strip().splitlines()
    cpu = usage.ru_utime + usage.ru_stime
    return seconds, cpu, usage.ru_maxrss / 1024.0, p.returncode, lines[-1] if lines else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0, help="length of the simulated log (default 1)")
    ap.add_argument("--rate", type=float, default=285.0, help="IMU rate, Hz (default 285)")
    ap.add_argument("--dir", type=Path, default=Path("/tmp/esekf-long"), help="where the files go")
    ap.add_argument("--keep", action="store_true", help="keep the outputs (the log is always kept)")
    a = ap.parse_args()
    a.dir.mkdir(parents=True, exist_ok=True)
    log = a.dir / f"sim_{a.hours:g}h_{a.rate:g}hz.mcap"
    # This process stays small: a child's peak memory starts from its parent's at the fork
    # (Linux keeps the high-water mark across exec), so the log is made and the kernels
    # loaded in children too.
    if not log.exists():
        print(f"writing {log} ...", file=sys.stderr)
        tmp = log.with_suffix(".part.mcap")
        code = f"import sys; sys.path.insert(0, {str(ROOT / 'scripts')!r}); import bench_long; "
        code += f"bench_long.make_log(__import__('pathlib').Path({str(tmp)!r}), {a.hours!r}, {a.rate!r})"
        subprocess.run([sys.executable, "-c", code], check=True, env=_env())
        tmp.rename(log)
    code = "from esekf.compiled import load; load(smoother=True)"
    subprocess.run([sys.executable, "-c", code], check=True, env=_env())
    outs = {"rrd": a.dir / "out.rrd", "csv": a.dir / "out.csv", "mcap": a.dir / "out.mcap"}
    commands = [
        ("esekf --version (the interpreter and libraries)", ["--version"], None),
        ("info", ["info", str(log)], None),
        ("convert", ["convert", "-q", str(log), str(outs["mcap"])], outs["mcap"]),
        ("replay -> .rrd", ["replay", "-q", str(log), "--rerun", "save", str(outs["rrd"])], outs["rrd"]),
        ("replay -> .csv", ["replay", "-q", str(log), "--rerun", "none", "--out", str(outs["csv"])],
         outs["csv"]),
        ("replay --smooth", ["replay", "-q", "--smooth", str(log), "--rerun", "none"], None),
    ]
    h = a.hours
    print(f"{log.name}: {log.stat().st_size / 1e6:.0f} MB, {h:g} h at {a.rate:g} Hz "
          f"({round(h * 3600 * a.rate)} samples)\n")
    print("| command | wall s | CPU s | CPU s per hour | peak MB | output MB | output MB per hour |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    worst = 0
    for name, args, out in commands:
        if out is not None and out.exists():
            out.unlink()
        s, cpu, mb, rc, last = run(args, a.dir)
        size = out.stat().st_size / 1e6 if out is not None and out.exists() else float("nan")
        size_txt = "" if out is None else f"{size:.1f}"
        per_h = "" if out is None else f"{size / h:.1f}"
        row = f"| {name} | {s:.1f} | {cpu:.1f} | {cpu / h:.1f} | {mb:.0f} | {size_txt} | {per_h} |"
        print(row, flush=True)
        if rc != 0:
            print(f"  exit {rc}: {last}", file=sys.stderr)
            worst = max(worst, 1)
    if not a.keep:
        for o in outs.values():
            o.unlink(missing_ok=True)
            Path(str(o) + ".config.toml").unlink(missing_ok=True)
    return worst


if __name__ == "__main__":
    sys.exit(main())
