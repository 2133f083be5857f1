"""Start-up and end-to-end time of the command line, by phase.

Every figure comes from fresh interpreters, each command run once untimed first (so numba's
cache and Python's bytecode cache are filled: what a user sees from the second run on), then
``--runs`` times; medians are reported, wall-clock and CPU (user + system, all threads).

1. Commands end to end: the bare interpreter, ``esekf --help``, ``esekf replay LOG --rerun
   none --out x.csv`` (issue 12's warm target; its summary printed), the same with ``-q``
   (nothing printed, so nothing scored) and ``esekf replay LOG --rerun save`` (the replay
   speed against the log's duration).
2. The same ``--rerun none --out x.csv`` replay split into its phases, in the order the
   command runs them: interpreter start, the package and the command line, numpy, numba,
   the kernel's declarations, numba's once-per-process set-up, loading the compiled
   functions from numba's cache (or, where the native library is there, loading it
   instead of those four) (how many, what each costs, how many cache indexes were
   read), reading the log, the filter, the summary, writing the CSV, and the interpreter's
   exit. The Rerun SDK's import (not part of that command) is measured on its own.
3. ``--against TREE``: the warm replay of step 1, interleaved (A B A B ...) with the same
   command run from another checkout of the package (an earlier commit, say), and the median
   of the per-round CPU ratios.
4. ``--cold``: the first run after an install, with an empty ``NUMBA_CACHE_DIR`` and native
   library folder (``ESEKF_NATIVE_DIR``) and stderr on
   a pseudo-terminal (where the notices are drawn): when the first output and the compile
   notice appear, and how long the run takes.

Python's bytecode cache is used even where PYTHONDONTWRITEBYTECODE is set, since an install
compiles it. Phase timestamps are CLOCK_MONOTONIC, which both sides of a process share.

    PYTHONPATH=. python scripts/bench_cli.py [--runs 7] [--against TREE] [--cold] [LOG]
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import resource
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# What the installed `esekf` program runs, whether or not the package is installed.
CLI = [sys.executable, "-c", "from esekf.cli import entry; entry()"]
TARGET_SPEEDUP = 50.0  # issue 5: the sample replayed at >= 50x its real duration
TARGET_WARM_S = 0.6  # issue 12: warm `replay --rerun none --out x.csv`
TARGET_NOTICE_S = 5.0  # issue 12: the first run's output starts within 5 s
RERUN_ROW = "(not in this command) import rerun"


# The same for a checkout from before esekf.cli.entry existed.
CLI_ANY = [
    sys.executable, "-c",
    "import sys, esekf.cli as c; c.entry() if hasattr(c, 'entry') else sys.exit(c.main())",
]  # fmt: skip


def _env(root: Path = ROOT, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.update(extra)
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, float, float, str]:
    """(launch time, wall s, CPU s, stdout) of one run of cmd."""
    c0 = _children_cpu()
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        sys.exit(f"bench_cli: {' '.join(cmd[-6:])} failed:\n{p.stderr}")
    return t0, wall, _children_cpu() - c0, p.stdout


def timed(cmd: list[str], cwd: Path, runs: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of `runs` runs after one untimed run."""
    env = _env()
    walls, cpus = [], []
    for k in range(runs + 1):
        _, wall, cpu, _ = _run(cmd, cwd, env)
        if k:
            walls.append(wall)
            cpus.append(cpu)
    return walls, cpus


def against(tree: Path, log_path: Path, cwd: Path, runs: int) -> dict[str, tuple[list[float], list[float]]]:
    """The warm replay from this checkout and from tree, interleaved: name -> (walls, CPUs)."""
    cmd = [*CLI_ANY, "replay", str(log_path), "--rerun", "none", "--out", "x.csv"]
    sides = {"this checkout": _env(ROOT), str(tree): _env(tree)}
    out: dict[str, tuple[list[float], list[float]]] = {name: ([], []) for name in sides}
    for k in range(runs + 1):
        for name, env in sides.items():
            _, wall, cpu, _ = _run(cmd, cwd, env)
            if k:
                out[name][0].append(wall)
                out[name][1].append(cpu)
    return out


# -- the phases, in a fresh interpreter (this script with --child) ----------------------------
def _child_replay(log_path: str, out_dir: str) -> None:
    """`esekf replay LOG --rerun none --out x.csv`, phase by phase; prints JSON marks."""
    marks: list[tuple[str, float, float]] = [("start", time.monotonic(), time.process_time())]

    def mark(name: str) -> None:
        marks.append((name, time.monotonic(), time.process_time()))

    out = Path(out_dir) / "x.csv"
    argv = ["replay", log_path, "--rerun", "none", "--out", str(out)]
    from esekf.cli import build_parser

    try:
        parser = build_parser(argv[0])  # as esekf.cli.main builds it
    except TypeError:  # a checkout from before that
        parser = build_parser()
    args = parser.parse_args(argv)
    args._argv = argv
    mark("import esekf, parse the command line")
    import numpy  # noqa: F401

    mark("import numpy")
    loads: list[tuple[str, float, bool]] = []
    indexes = [0]
    try:
        from esekf import native
    except ImportError:  # a checkout from before the native library
        native = None
    if native is not None and native.library() is not None:
        mark("load the native library (esekf.native)")
    else:
        _numba_phases(mark, loads, indexes)

    from esekf.commands.common import effective_config, read_one

    log = read_one(log_path, args)
    mark("read the log")
    from esekf.run import run_filter

    config = effective_config(args)
    results = run_filter(log, config)
    mark("filter")
    from esekf.summary import evaluate_run, format_summary, summarize

    summary = summarize(log, results, evaluate_run(log, results))
    format_summary(log, results, summary, [str(out)])
    mark("summary")
    from esekf.commands.common import config_header
    from esekf.commands.replay import _write_estimates

    _write_estimates(out, log, results, config.to_toml(config_header(argv, [log_path])))
    mark("write the CSV")
    n_dispatchers = len(_dispatchers()) if "numba" in sys.modules else 0
    print(json.dumps({"marks": marks, "loads": loads, "indexes": indexes[0], "declared": n_dispatchers}))
    from esekf.cli import _exit_now

    _exit_now(0)  # the program's own exit (esekf.cli.entry)


def _numba_phases(mark, loads: list, indexes: list) -> None:
    """numba's import, the kernel's declarations, numba's set-up and the cache's loads."""
    import numba  # noqa: F401

    mark("import numba")
    import esekf.kernel.loop  # noqa: F401
    from esekf import compiled

    calls = compiled._calls(smoother=False, csv=True)
    mark("import the kernel (declarations)")
    compiled.prepare()
    mark("numba's set-up (esekf.compiled.prepare)")

    from numba.core import caching

    load_overload, load_index = caching.Cache.load_overload, caching.IndexDataCacheFile._load_index

    def counted_load(self, sig, target_context):
        t = time.monotonic()
        found = load_overload(self, sig, target_context)
        loads.append((self._name, time.monotonic() - t, found is not None))
        return found

    def counted_index(self):
        indexes[0] += 1
        return load_index(self)

    caching.Cache.load_overload = counted_load
    caching.IndexDataCacheFile._load_index = counted_index
    for f, a in calls:
        f(*a)
    caching.Cache.load_overload, caching.IndexDataCacheFile._load_index = load_overload, load_index
    mark("load the compiled filter from numba's cache")


def _dispatchers() -> list[object]:
    """The package's compiled functions declared in this process."""
    import gc

    from numba.core.dispatcher import Dispatcher

    return [
        o for o in gc.get_objects()
        if isinstance(o, Dispatcher) and getattr(o.py_func, "__module__", "").startswith("esekf.")
    ]  # fmt: skip


def _child_rerun() -> None:
    import numpy  # noqa: F401  (rerun imports it; not counted here)

    marks = [("start", time.monotonic(), time.process_time())]
    import rerun  # noqa: F401

    marks.append((RERUN_ROW, time.monotonic(), time.process_time()))
    print(json.dumps({"marks": marks}))


def phases(log_path: Path, runs: int) -> tuple[dict[str, list[tuple[float, float]]], dict]:
    """Per phase: (wall, CPU) of each run; and the cache loads of the last run."""
    table: dict[str, list[tuple[float, float]]] = {}
    last: dict = {}
    env = _env()
    with tempfile.TemporaryDirectory() as tmp:
        for kind, extra in (("replay", [str(log_path), tmp]), ("rerun", [])):
            cmd = [sys.executable, str(Path(__file__).resolve()), "--child", kind, *extra]
            for k in range(runs + 1):
                t0, wall, cpu, out = _run(cmd, Path(tmp), env)
                data = json.loads(out.strip().splitlines()[-1])
                marks = data["marks"]
                if not k:
                    continue
                rows = []
                if kind == "replay":
                    rows.append(("interpreter start", marks[0][1] - t0, marks[0][2]))
                rows += [
                    (name, t - marks[i][1], c - marks[i][2])
                    for i, (name, t, c) in enumerate(marks[1:])
                ]
                if kind == "replay":
                    rows.append(("exit", t0 + wall - marks[-1][1], cpu - marks[-1][2]))
                    rows.append(("total", wall, cpu))
                    last = data
                for name, w, c in rows:
                    table.setdefault(name, []).append((w, c))
    return table, last


# -- the first run after an install ------------------------------------------------------------
def cold(log_path: Path) -> tuple[float | None, float | None, float, str]:
    """(first output s, notice s, total s, the first output) of a replay with an empty numba
    cache, its stderr on a pseudo-terminal."""
    from esekf.compiled import NOTICE

    with tempfile.TemporaryDirectory() as tmp:
        env = _env(NUMBA_CACHE_DIR=str(Path(tmp) / "numba"), ESEKF_NATIVE_DIR=str(Path(tmp) / "native"))
        master, slave = pty.openpty()
        t0 = time.monotonic()
        cmd = [*CLI, "replay", str(log_path), "--rerun", "none", "--out", "x.csv"]
        proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=slave)
        os.close(slave)
        first = notice = None
        first_text = ""
        err = b""
        while True:
            ready, _, _ = select.select([master], [], [], 1.0)
            if not ready:
                if proc.poll() is not None:
                    break
                continue
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the terminal's other side closed: the process is done
                break
            if not chunk:
                break
            now = time.monotonic() - t0
            err += chunk
            if first is None:
                lines = chunk.decode(errors="replace").strip("\r\n ").splitlines()
                first, first_text = now, (lines or [""])[0]
            if notice is None and NOTICE.encode() in err:
                notice = now
        os.close(master)
        proc.wait()
        total = time.monotonic() - t0
        if proc.returncode != 0:
            sys.exit(f"bench_cli: the cold replay failed:\n{err.decode(errors='replace')}")
    return first, notice, total, first_text


def _med(values: list[float]) -> float:
    return statistics.median(values)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", help="log to replay (default: the bundled sample)")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--against", type=Path, metavar="TREE", help="another checkout to compare with")
    ap.add_argument("--cold", action="store_true", help="also time a first run (compiles: slow)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child_replay(*a.child[1:]) if a.child[0] == "replay" else _child_rerun()
        return
    sys.path.insert(0, str(ROOT))
    from esekf.paths import sample_log
    from esekf.readers import read_log

    log_path = Path(a.log).resolve() if a.log else sample_log()
    log = read_log(log_path)
    load = os.getloadavg()[0]
    print(
        f"log: {log_path.name}, {len(log)} samples, {log.duration_s:.2f} s at {log.rate_hz:.1f} Hz; "
        f"{os.cpu_count()} CPUs, load average {load:.1f}; medians of {a.runs} runs"
    )

    print("\ncommands end to end              wall s    CPU s")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rows = [
            ("python -c pass", [sys.executable, "-c", "pass"]),
            ("esekf --help", [*CLI, "--help"]),
            ("replay --rerun none --out x.csv", [*CLI, "replay", str(log_path), "--rerun", "none",
                                                 "--out", "x.csv"]),
            ("  the same with -q", [*CLI, "replay", str(log_path), "--rerun", "none", "--out", "x.csv",
                                    "-q"]),
            ("replay --rerun save (.rrd)", [*CLI, "replay", str(log_path), "--rerun", "save",
                                            "bench.rrd", "-q"]),
        ]  # fmt: skip
        for name, cmd in rows:
            walls, cpus = timed(cmd, d, a.runs)
            note = ""
            if name.startswith("replay --rerun none"):
                note = f"   (target <= {TARGET_WARM_S} s wall)"
            elif name.startswith("replay --rerun save"):
                note = f"   {log.duration_s / _med(walls):.0f}x real time (target >= {TARGET_SPEEDUP:.0f}x)"
            print(f"  {name:30s} {_med(walls):7.3f}  {_med(cpus):7.3f}{note}")

    table, last = phases(log_path, a.runs)
    total_cpu = _med([c for _, c in table["total"]])
    print("\nphases of replay --rerun none --out x.csv   wall ms   CPU ms   CPU share")
    for name, values in table.items():
        w, c = _med([v[0] for v in values]), _med([v[1] for v in values])
        share = "" if name in ("total", RERUN_ROW) else f"{100 * c / total_cpu:6.1f} %"
        print(f"  {name:42s} {1e3 * w:7.0f}  {1e3 * c:7.0f}   {share}")
    loads = last.get("loads", [])
    print(
        f"\nnumba's cache: {len(loads)} compiled function(s) loaded, {last.get('indexes', 0)} cache "
        f"index(es) read, {last.get('declared', 0)} compiled functions declared by the package"
    )
    for name, seconds, found in loads:
        print(f"  {name}: {1e3 * seconds:.0f} ms{'' if found else ' (not in the cache: compiled)'}")

    if a.against:
        with tempfile.TemporaryDirectory() as tmp:
            sides = against(a.against.resolve(), log_path, Path(tmp), a.runs)
        mine, theirs = (cpus for _, cpus in sides.values())
        print("\nreplay --rerun none --out x.csv, interleaved     wall s    CPU s")
        for name, (walls, cpus) in sides.items():
            print(f"  {name:44s} {_med(walls):6.3f}  {_med(cpus):7.3f}")
        ratio = _med([m / t for m, t in zip(mine, theirs, strict=True)])
        print(f"  CPU, this checkout / the other: median of per-round ratios {ratio:.2f}")

    if a.cold:
        first, notice, total, text = cold(log_path)
        print("\nfirst run (empty NUMBA_CACHE_DIR, stderr on a terminal)")
        print(f"  first output after {first:.1f} s: {text!r}" if first is not None else "  no output")
        if notice is not None:
            print(f"  compile notice after {notice:.1f} s (target <= {TARGET_NOTICE_S:.0f} s)")
        else:
            print("  no compile notice")
        print(f"  whole run {total:.1f} s")


if __name__ == "__main__":
    main()
