#!/usr/bin/env python3
"""Planted bugs: does the test suite notice them?

Each entry below is a realistic bug (a sign, a factor, an index, a dropped term) in the code
as it stands, with the tests expected to catch it and why it matters. For each one the
script copies the tree to a temporary folder (no .git, no __pycache__), plants the bug there,
and runs only that entry's tests (``pytest -x -q``) with an empty numba cache, so nothing
compiled from the unplanted code can answer for it. Outcomes:

- killed: a listed test failed (or the planted code no longer imports);
- survived: the listed tests passed on the bug; "(no test yet)" when none of the listed
  test files exists, "(equivalent)" for entries marked as expected survivors;
- timeout: the tests ran past --timeout (counted apart, not as killed);
- stale: the original text is not in the file exactly once (the code moved on: update the
  entry, never drop it silently);
- error: pytest collected nothing or stopped for another reason.

When a capability lands, add the bugs it is likely to have here.

    python scripts/mutants.py [--only NAME[,NAME...]] [--list] [--jobs N] [--timeout S] [--markdown]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BROAD_DIR = os.environ.get("ESEKF_BROAD_DIR", str(ROOT.parent / "shared/data/broad/data_mat"))
# Not copied: version control, caches, build and benchmark leftovers.
IGNORE = shutil.ignore_patterns(
    ".git",
    "__pycache__",
    "*.nbi",
    "*.nbc",
    "*.pyc",
    ".pytest_cache",
    ".ruff_cache",
    ".benchmarks",
    "*.egg-info",
)


@dataclass(frozen=True)
class Mutant:
    """One planted bug: in ``path`` replace ``old`` (which must occur exactly once) by ``new``.

    tests: pytest node ids or files expected to fail on it; why: what the bug would cost;
    equivalent: non-empty for an expected survivor, saying why no test can tell.
    """

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]
    why: str
    equivalent: str = ""


FB = "tests/test_filter_behaviour.py"
FM = "tests/test_filter_models.py"
FC = "tests/test_filter_consistency.py"
SM = "tests/test_smoother.py"

MUTANTS: tuple[Mutant, ...] = (
    # -- quatlib ------------------------------------------------------------------------
    Mutant(
        "quatlib-product-jpl-sign",
        "quatlib/quaternion.py",
        "pw * qy - px * qz + py * qw + pz * qx,",
        "pw * qy + px * qz + py * qw - pz * qx,",
        ("tests/test_quatlib_algebra.py",),
        "Hamilton product with one row of JPL's cross-product sign: every composition is wrong.",
    ),
    Mutant(
        "quatlib-exp-full-angle",
        "quatlib/quaternion.py",
        "half = 0.5 * _norm3(phi)",
        "half = _norm3(phi)",
        ("tests/test_quatlib_so3.py", "tests/test_quatlib_algebra.py"),
        "theta instead of theta/2 in Exp: every rotation vector turns twice as far.",
    ),
    Mutant(
        "quatlib-matrix-transposed-row",
        "quatlib/conversions.py",
        "[2 * (xy + wz), ww - xx + yy - zz, 2 * (yz - wx)],",
        "[2 * (xy - wz), ww - xx + yy - zz, 2 * (yz - wx)],",
        ("tests/test_quatlib_conversions.py",),
        "one entry of R(q) transposed: the matrix is no longer a rotation.",
    ),
    # -- kernel: rotations ----------------------------------------------------------------
    Mutant(
        "kernel-qmul_h-cross-sign",
        "esekf/kernel/rot.py",
        "pw * qx + px * qw + py * qz - pz * qy,",
        "pw * qx + px * qw - py * qz + pz * qy,",
        (FB,),
        "the kernel's Hamilton product with JPL's cross term on x: the attitude drifts in turns.",
    ),
    Mutant(
        "kernel-qmul_j-as-hamilton",
        "esekf/kernel/rot.py",
        "pw * qx + qw * px - (py * qz - pz * qy),",
        "pw * qx + qw * px + (py * qz - pz * qy),",
        (f"{FB}::test_hamilton_and_jpl_give_the_same_attitude_simulated",),
        "the JPL product takes Hamilton's sign on x: JPL runs silently diverge from Hamilton.",
    ),
    Mutant(
        "kernel-qexp-full-angle",
        "esekf/kernel/rot.py",
        "        c = math.cos(0.5 * a)\n        s = math.sin(0.5 * a) / a",
        "        c = math.cos(a)\n        s = math.sin(a) / a",
        (FB, FM),
        "theta instead of theta/2 in Exp's large-angle branch (steps above 0.0117 rad): fast "
        "turns and big corrections are doubled.",
    ),
    Mutant(
        "kernel-r_wb-jpl-not-transposed",
        "esekf/kernel/rot.py",
        "return (c[0], c[3], c[6], c[1], c[4], c[7], c[2], c[5], c[8])",
        "return c",
        (f"{FB}::test_hamilton_and_jpl_give_the_same_attitude_simulated",),
        "JPL's C(q_bw) = R_bw used as R_wb: the classic Hamilton/JPL frame swap.",
    ),
    Mutant(
        "kernel-compose_world-jpl-order",
        "esekf/kernel/rot.py",
        "        return qmul_j(q, dq)\n    return qmul_h(dq, q)",
        "        return qmul_j(dq, q)\n    return qmul_h(dq, q)",
        (f"{FB}::test_hamilton_and_jpl_give_the_same_attitude_simulated",),
        "JPL global-error injection on the wrong side: a world-frame correction applied in the body.",
    ),
    # -- kernel: transition, predict, noise -----------------------------------------------
    Mutant(
        "kernel-transition-not-transposed",
        "esekf/kernel/predict.py",
        "A = rotmat_j(dq) if jpl else m3.t(rotmat_h(dq))",
        "A = rotmat_j(dq) if jpl else rotmat_h(dq)",
        (FM,),
        "the local-error transition R{th} instead of R{th}^T: covariance turns the wrong way.",
    ),
    Mutant(
        "kernel-right-jacobian-sign",
        "esekf/kernel/predict.py",
        "return A, m3.scale(-dt, m3.right_jacobian(th, 1.0))",
        "return A, m3.scale(-dt, m3.right_jacobian(th, -1.0))",
        (FM,),
        "the left Jacobian where the right one belongs in B (the bias-to-attitude coupling).",
    ),
    Mutant(
        "kernel-predict-no-bias",
        "esekf/kernel/predict.py",
        "w0, w1, w2 = g0 - x[L.X_B], g1 - x[L.X_B + 1], g2 - x[L.X_B + 2]",
        "w0, w1, w2 = g0, g1, g2",
        (f"{FB}::test_filter_tracks_the_simulated_truth_within_its_own_uncertainty", FC),
        "the estimated gyro bias is never removed from the rate that is integrated.",
    ),
    Mutant(
        "kernel-q-missing-bias-cubic",
        "esekf/kernel/predict.py",
        " + nb2 * dt * dt * dt / 3.0",
        "",
        (FC, FM),
        "the bias random walk's dt^3/3 term missing from Q's attitude block (a missing noise term).",
        equivalent="next to the gyro noise's ng^2 dt the term is nb^2 dt^3 / 3, below 1e-3 of it "
        "even at max_dt (0.5 s) with the default densities and 1e-7 at 200 Hz: no run can tell",
    ),
    Mutant(
        "kernel-q-missing-cross-block",
        "esekf/kernel/cov.py",
        "m3.axpy(q_tb, B, D)",
        "D",
        (FC, FM),
        "Q's attitude-bias cross block dropped (a missing noise term).",
        equivalent="the block, -nb^2 dt^2 / 2 per step, is nb^2 dt / (2 Pbb) of the cross-covariance "
        "B Pbb builds in the same step: below 1e-3 while the bias is known no better than 1e-4 rad/s",
    ),
    Mutant(
        "kernel-predict-drops-bias-coupling",
        "esekf/kernel/cov.py",
        "C = m3.axpy(1.0, m3.mul(B, Pbt), m3.mul(A, Ptt))",
        "C = m3.mul(A, Ptt)",
        ("tests/test_kernel_cov.py", FC, FM),
        "F P F^T without the B Pbt term: the bias uncertainty never reaches the attitude.",
    ),
    # -- kernel: updates, Joseph form, reset ----------------------------------------------
    Mutant(
        "kernel-joseph1-drops-KSK",
        "esekf/kernel/cov.py",
        "Ntt = m3.add_outer(m3.add_outer(m3.add_outer(Ptt, -1.0, kt, mt), -1.0, mt, kt), s, kt, kt)",
        "Ntt = m3.add_outer(m3.add_outer(Ptt, -1.0, kt, mt), -1.0, mt, kt)",
        (f"{FM}::test_one_row_attitude_update_equals_filterpy",),
        "the one-row Joseph update without its K S K^T term: P shrinks twice per heading update.",
    ),
    Mutant(
        "kernel-joseph2-drops-last-term",
        "esekf/kernel/cov.py",
        "    return m3.add_outer(B, 1.0, ai2, kj2)",
        "    return B",
        (f"{FM}::test_two_row_attitude_update_equals_filterpy",),
        "the two-row Joseph block loses its last K S K^T column.",
    ),
    Mutant(
        "kernel-reset-G-transposed",
        "esekf/kernel/cov.py",
        "G = (1.0, -hz, hy, hz, 1.0, -hx, -hy, hx, 1.0)",
        "G = (1.0, hz, -hy, -hz, 1.0, hx, hy, -hx, 1.0)",
        ("tests/test_reset.py",),
        "the reset Jacobian transposed (the sign of its skew part flipped).",
    ),
    Mutant(
        "kernel-gravity-global-jacobian-sign",
        "esekf/kernel/models_acc.py",
        "return y1, y2, (re[1], -re[0], 0.0), (rf[1], -rf[0], 0.0)",
        "return y1, y2, (-re[1], re[0], 0.0), (-rf[1], rf[0], 0.0)",
        (f"{FM}::test_gravity_jacobian_matches_finite_differences",),
        "the global-error gravity Jacobian negated: each update pushes the tilt away.",
    ),
    Mutant(
        "kernel-heading-variance-inverted",
        "esekf/kernel/models_mag.py",
        "(s * nm / mh) ** 2",
        "(s * mh / nm) ** 2",
        (FC, FB),
        "the heading noise shrinks instead of grows with the dip: steep fields overtrusted.",
    ),
    Mutant(
        "kernel-acc-lowpass-stage-tau",
        "esekf/kernel/models_acc.py",
        "alpha = min(1.0, 2.0 * dt / tau)",
        "alpha = min(1.0, dt / tau)",
        (FB,),
        "each of the two accelerometer low-pass stages gets tau instead of tau/2: twice the lag.",
    ),
    Mutant(
        "kernel-undelay-sign",
        "esekf/kernel/models_mag.py",
        "    px = -(aux[L.A_GYR_LAST] - x[L.X_B]) * delay\n"
        "    py = -(aux[L.A_GYR_LAST + 1] - x[L.X_B + 1]) * delay\n"
        "    pz = -(aux[L.A_GYR_LAST + 2] - x[L.X_B + 2]) * delay",
        "    px = (aux[L.A_GYR_LAST] - x[L.X_B]) * delay\n"
        "    py = (aux[L.A_GYR_LAST + 1] - x[L.X_B + 1]) * delay\n"
        "    pz = (aux[L.A_GYR_LAST + 2] - x[L.X_B + 2]) * delay",
        (f"{FM}::test_undelay_turns_the_field_by_the_rate_over_the_delay", "tests/test_mag_delay.py"),
        "the magnetometer lag compensated the wrong way: the lag doubles.",
    ),
    Mutant(
        "kernel-imu-delay-sign",
        "esekf/kernel/step.py",
        "    d = p[L.P_IMU_DELAY]\n",
        "    d = -p[L.P_IMU_DELAY]\n",
        ("tests/test_imu_delay.py",),
        "the reported attitude carried backwards over imu_delay instead of forwards.",
    ),
    # -- the nine survivors of issue 15 (h2 writes their tests) ----------------------------
    Mutant(
        "metrics-6d-offset-sign",
        "esekf/metrics.py",
        "quatlib.boxplus_left(qe, np.array([0.0, 0.0, -offset]))",
        "quatlib.boxplus_left(qe, np.array([0.0, 0.0, offset]))",
        ("tests/test_metrics.py",),
        "the 6D heading offset applied with the wrong sign: doubled instead of removed, every 6D "
        "total figure wrong.",
    ),
    Mutant(
        "tune-cv-trains-on-held-out",
        "esekf/tune.py",
        "train = [i for i in range(len(logs)) if i not in held]",
        "train = list(range(len(logs)))",
        ("tests/test_tune_cv.py",),
        "every fold tunes on the held-out logs too: every 'held out' figure is a training figure.",
    ),
    Mutant(
        "kernel-gate-timer-not-reset",
        "esekf/kernel/update.py",
        "        return 1\n    timer[slot] = 0.0\n    return 0",
        "        return 1\n    return 0",
        ("tests/test_defences.py",),
        "the NIS gate's rejection timer survives acceptances: scattered rejections add up to a "
        "forced update that is not due.",
    ),
    Mutant(
        "kernel-forced-acc-keeps-tilt-cov",
        "esekf/kernel/models_acc.py",
        "(up, p[L.P_INIT_TILT] ** 2, 0.0),  # forced: reopen the tilt",
        "(up, 0.0, 0.0),",
        ("tests/test_defences.py",),
        "a forced accelerometer update no longer reopens the tilt covariance: an overconfident "
        "filter stays locked out.",
    ),
    Mutant(
        "kernel-zru-variance-not-averaged",
        "esekf/kernel/models_rest.py",
        "p[L.P_ZRU_NOISE] ** 2 * inv, aux",
        "p[L.P_ZRU_NOISE] ** 2, aux",
        ("tests/test_defences.py",),
        "the zero-rate update's variance not divided by the samples averaged: at rest the bias "
        "is learned several times slower.",
    ),
    Mutant(
        "kernel-reset-sign-swapped",
        "esekf/kernel/update.py",
        "return cov.reset(Pb, dx, 1.0 if glob else -1.0)",
        "return cov.reset(Pb, dx, -1.0 if glob else 1.0)",
        ("tests/test_reset.py",),
        "the reset Jacobian's sign swapped between local and global error.",
    ),
    Mutant(
        "smoother-6d-global-cov-not-turned",
        "esekf/smoother.py",
        "P_b = T @ P_b @ T.T",
        "P_b = P_b",
        (SM,),
        "the 6D backward filter's world-frame covariance not turned with its heading: the "
        "fusion weights the wrong axes.",
    ),
    Mutant(
        "mcap-linear-scan-length-lax",
        "esekf/readers/mcap_records.py",
        "                if end > size:\n",
        "                if end > size + 1:\n",
        ("tests/test_mcap_read.py",),
        "a record one byte past the end of the file passes the linear scan's length check.",
    ),
    Mutant(
        "kernel-store-redundant-sym",
        "esekf/kernel/cov.py",
        "    Ptt = m3.sym(Ptt)\n    Pbb = m3.sym(Pbb)\n",
        "    Ptt = m3.sym(Ptt)\n",
        (FM, FB),
        "store() stops symmetrising the bias block.",
        equivalent="every operation that writes Pbb (predict's add_diag, the Joseph updates) "
        "already leaves it symmetric, so this symmetrisation changes nothing but, at most, the "
        "last bit after the covariance guard rescales it",
    ),
    # -- smoother -------------------------------------------------------------------------
    Mutant(
        "smoother-rts-gain-transposed",
        "esekf/smoother_passes.py",
        "s += Ct[j, i] * e[j]",
        "s += Ct[i, j] * e[j]",
        (SM,),
        "the RTS gain C^T used as C: the backward correction mixes the wrong states.",
    ),
    Mutant(
        "smoother-fusion-error-side",
        "esekf/smoother_passes.py",
        "d[:] = boxminus(q_b[k], qf, True, False)",
        "d[:] = boxminus(q_b[k], qf, False, False)",
        (SM,),
        "the two-filter difference taken in the body frame while the gains are world-frame.",
    ),
    Mutant(
        "smoother-reversed-gyro-off-by-one",
        "esekf/smoother.py",
        "    g_r[1:] = -gyr[::-1][:-1]\n    g_r[0] = -gyr[-1]\n",
        "    g_r[:] = -gyr[::-1]\n",
        (f"{SM}::test_reversed_log_integrates_backwards_exactly", SM),
        "the reversed log integrates each gyro sample over the neighbouring interval.",
    ),
    Mutant(
        "smoother-backward-bias-sign",
        "esekf/smoother.py",
        "np.ascontiguousarray(-r.bias[::-1])",
        "np.ascontiguousarray(r.bias[::-1])",
        (SM,),
        "the backward filter's bias (negated by time reversal) not turned back.",
    ),
    # -- metrics, mag delay ---------------------------------------------------------------
    Mutant(
        "metrics-inclination-half-angle",
        "esekf/metrics.py",
        "incl = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))",
        "incl = np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))",
        ("tests/test_metrics.py",),
        "theta/2 reported as the inclination error: every inclination figure halved.",
    ),
    Mutant(
        "mag-delay-parabola-factor",
        "esekf/mag_delay.py",
        "frac = 0.5 * (y0 - y2) / curv",
        "frac = (y0 - y2) / curv",
        ("tests/test_mag_delay.py::test_estimate_recovers_the_simulated_delay",),
        "the parabola's vertex misplaced: the sub-sample part of the lag doubled.",
    ),
    # -- readers: indices, units, time ----------------------------------------------------
    Mutant(
        "align-mag-strictly-before",
        "esekf/readers/align.py",
        'idx = np.searchsorted(t_mag, t_imu, side="right") - 1',
        'idx = np.searchsorted(t_mag, t_imu, side="left") - 1',
        (
            "tests/test_align.py",
            "tests/test_mcap_read.py::test_reads_imu_mag_truth_and_aligns_the_magnetometer",
            "tests/test_csv_io.py",
        ),
        "a magnetometer sample stamped exactly at an IMU sample waits one IMU step (off by one).",
    ),
    Mutant(
        "align-mag-every-row-new",
        "esekf/readers/align.py",
        "mag_new = (idx > prev_max) & ~before_first",
        "mag_new = (idx >= prev_max) & ~before_first",
        (
            "tests/test_mcap_read.py::test_reads_imu_mag_truth_and_aligns_the_magnetometer",
            "tests/test_csv_io.py",
        ),
        "a held magnetometer sample counts as fresh on every IMU row: each field is used many times.",
    ),
    Mutant(
        "mcap-chunk-header-off-by-one",
        "esekf/readers/mcap_records.py",
        "        if pos + 9 > n:\n            break",
        "        if pos + 8 > n:\n            break",
        ("tests/test_mcap_read.py", "tests/test_mcap_bad_input.py"),
        "a chunk's last partial record header is unpacked past the end of the chunk.",
    ),
    Mutant(
        "mcap-stamp-microseconds",
        "esekf/readers/mcap_reader.py",
        "_NS = 1_000_000_000",
        "_NS = 1_000_000",
        ("tests/test_mcap_read.py",),
        "header stamps' seconds scaled to microseconds (ns/us mix-up): rates off by 1000.",
    ),
    Mutant(
        "mcap-mag-gauss-factor",
        "esekf/readers/mcap_reader.py",
        "            mag_b *= 1e6",
        "            mag_b *= 1e4",
        ("tests/test_mcap_read.py",),
        "tesla read with the gauss factor: the field 100 times too weak.",
    ),
    Mutant(
        "bags-mag-millitesla",
        "esekf/readers/bags.py",
        "* 1e6  # tesla -> microtesla",
        "* 1e3  # tesla -> microtesla",
        ("tests/test_bags.py",),
        "ROS bag fields scaled to millitesla instead of microtesla.",
    ),
    Mutant(
        "csv-seconds-fraction-digits",
        "esekf/readers/csv_logs.py",
        'fp)[plain], 9, b"0")',
        'fp)[plain], 8, b"0")',
        ("tests/test_csv_io.py",),
        "decimal seconds padded to 8 fraction digits: '0.5' read as 50 ms (off by one digit).",
    ),
    Mutant(
        "broad-timestamps-microseconds",
        "esekf/readers/broad.py",
        "np.round(np.arange(n) * (1e9 / rate_hz))",
        "np.round(np.arange(n) * (1e6 / rate_hz))",
        ("tests/test_broad_reader.py",),
        "BROAD sample times in microseconds where nanoseconds are meant.",
    ),
)


# process groups of the pytest runs in flight, ended with this script (see _stop)
RUNNING: set[int] = set()


def _stop(signum, _frame) -> None:
    for pgid in list(RUNNING):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    os._exit(128 + signum)


@dataclass(frozen=True)
class Outcome:
    name: str
    status: str  # killed, survived, timeout, stale, error
    detail: str
    seconds: float


def plant(tree: Path, m: Mutant) -> str | None:
    """Plant m in the copy; the reason it cannot be planted, or None."""
    f = tree / m.path
    if not f.is_file():
        return f"{m.path} does not exist"
    text = f.read_text()
    n = text.count(m.old)
    if n != 1:
        return f"the original text occurs {n} times in {m.path} (expected once)"
    f.write_text(text.replace(m.old, m.new))
    return None


def _first_failure(output: str) -> str:
    for line in output.splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            return line.split(" - ")[0]
    return ""


def run_one(m: Mutant, timeout_s: float) -> Outcome:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{m.name}-") as tmp:
        tree = Path(tmp) / "tree"
        shutil.copytree(ROOT, tree, ignore=IGNORE)
        problem = plant(tree, m)
        if problem is not None:
            return Outcome(m.name, "stale", problem, time.perf_counter() - start)
        present = [t for t in m.tests if (tree / t.split("::")[0]).is_file()]
        missing = sorted({t.split("::")[0] for t in m.tests} - {t.split("::")[0] for t in present})
        if not present:
            return Outcome(
                m.name, "survived", "no test yet: " + ", ".join(missing), time.perf_counter() - start
            )
        cache = Path(tmp) / "numba-cache"
        cache.mkdir()
        env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache), ESEKF_BROAD_DIR=BROAD_DIR)
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *present]
        # its own process group, so that a timeout also ends the CLI runs the tests start
        proc = subprocess.Popen(
            cmd,
            cwd=tree,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        RUNNING.add(proc.pid)
        try:
            out, _ = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return Outcome(m.name, "timeout", f"over {timeout_s:.0f} s", time.perf_counter() - start)
        finally:
            RUNNING.discard(proc.pid)
        took = time.perf_counter() - start
        if proc.returncode == 0:
            note = "equivalent" if m.equivalent else ("no test yet: " + ", ".join(missing) if missing else "")
            return Outcome(m.name, "survived", note, took)
        if proc.returncode == 1:
            return Outcome(m.name, "killed", _first_failure(out), took)
        if proc.returncode == 2:  # interrupted: with the planted bug the tests do not even import
            return Outcome(m.name, "killed", "collection error: " + _first_failure(out), took)
        tail = out.strip().splitlines()[-1:] or [""]
        return Outcome(m.name, "error", f"pytest exit {proc.returncode}: {tail[0]}", took)


def markdown(outcomes: list[Outcome], by_name: dict[str, Mutant]) -> str:
    rows = ["| bug | file | tests | outcome | caught by / note |", "|---|---|---|---|---|"]
    for o in outcomes:
        m = by_name[o.name]
        tests = ", ".join(f"`{t.removeprefix('tests/')}`" for t in m.tests)
        detail = o.detail.removeprefix("FAILED ").removeprefix("tests/")
        if m.equivalent and o.status == "survived":
            detail = f"expected: {m.equivalent}"
        rows.append(f"| `{m.name}` | `{m.path}` | {tests} | {o.status} | {detail} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help="comma-separated entry names")
    ap.add_argument("--list", action="store_true", help="list the entries and exit")
    ap.add_argument("--jobs", type=int, default=1, help="mutants run at once (default 1)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant's tests (default 900)")
    ap.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    args = ap.parse_args(argv)
    by_name = {m.name: m for m in MUTANTS}
    chosen = list(MUTANTS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in by_name]
        if unknown:
            ap.error(f"unknown mutant(s): {', '.join(unknown)} (see --list)")
        chosen = [by_name[n] for n in names]
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    if args.list:
        for m in chosen:
            mark = " [expected survivor]" if m.equivalent else ""
            print(f"{m.name}{mark}\n    {m.path}: {m.why}\n    tests: {' '.join(m.tests)}")
        return 0

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    outcomes: dict[str, Outcome] = {}
    width = max(len(m.name) for m in chosen)

    def job(m: Mutant) -> Outcome:
        o = run_one(m, args.timeout)
        outcomes[m.name] = o
        print(
            f"[{len(outcomes)}/{len(chosen)}] {o.name:<{width}} {o.status:<8} {o.seconds:5.0f} s {o.detail}",
            flush=True,
        )
        return o

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        list(pool.map(job, chosen))
    ordered = [outcomes[m.name] for m in chosen]
    counts = Counter(o.status for o in ordered)
    print()
    if args.markdown:
        print(markdown(ordered, by_name))
    else:
        for o in ordered:
            print(f"{o.name:<{width}}  {o.status:<8} {o.detail}")
    print("\n" + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
