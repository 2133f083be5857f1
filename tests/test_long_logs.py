"""Memory on long logs: what reading and writing hold grows with the samples only as the
design allows.

Each bound is on the slope of tracemalloc's peak between two lengths of the same recording
(bytes per sample), so the interpreter, the libraries and the chunks in flight (constants)
drop out. The bounds come from what each step must hold, not from a measurement:

- reading an MCAP returns the log's arrays (``final`` bytes per sample) and may hold, on
  top, at most one more copy of them while it decodes and checks (the decoded topics'
  own times and columns, then one whole-log temporary at a time): peak <= 2 x final;
- writing a log as MCAP (``esekf convert``) needs no copy of the IMU or reference data
  (it encodes a window of log time at a time); it gathers the fresh magnetometer samples
  (their times and field, 32 bytes each): peak <= final / 2;
- writing estimates as CSV needs no copy of its columns (it formats a chunk of rows at a
  time): peak <= a quarter of the columns' bytes.
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from esekf.log import GroundTruth, ImuLog
from esekf.readers import read_log
from esekf.writers import csv_writer
from esekf.writers.ros2_log import Ros2McapWriter, write_ros2_log
from tests.cli_logs import motion

RATE_HZ = 285.0
SHORT, LONG = 8_000, 24_000
# Small chunks, windows and CSV blocks, so that the short log already has many of each and
# what they hold (a constant of the design) is the same at both lengths.
CHUNK = 32 << 10
WINDOW = 512


def _log(n: int) -> ImuLog:
    """A recording of n samples with a magnetometer and a reference at the IMU's rate (as
    the long-log benchmark's simulated hours have), and a movement mask."""
    m = motion(n, rate_hz=RATE_HZ, seed=n)
    return ImuLog(
        t_ns=m.t_ns, gyr_b=m.gyr, acc_b=m.acc, mag_b=m.mag, mag_new=np.ones(n, bool),
        truth=GroundTruth(m.t_ns, m.q_rb, "world"), score_mask=m.movement.astype(bool), name=f"n{n}",
    )


def _final_bytes(log: ImuLog) -> int:
    arrays = [log.t_ns, log.gyr_b, log.acc_b, log.mag_b, log.mag_new, log.score_mask]
    assert log.truth is not None
    return sum(a.nbytes for a in arrays if a is not None) + log.truth.t_ns.nbytes + log.truth.q_rb_wxyz.nbytes


def _peak(fn: Callable[[], object]) -> tuple[int, object]:
    """tracemalloc's peak above what was allocated before ``fn`` ran, and its result."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        out = fn()
        return tracemalloc.get_traced_memory()[1] - before, out
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[int, tuple[ImuLog, Path]]:
    d = tmp_path_factory.mktemp("long")
    out = {}
    for n in (SHORT, LONG):
        log = _log(n)
        out[n] = (log, write_ros2_log(log, d / f"n{n}.mcap", chunk_size=CHUNK))
    return out


def test_reading_an_mcap_holds_at_most_one_more_copy_of_the_log(logs) -> None:
    peaks, finals = {}, {}
    for n, (log, path) in logs.items():
        peaks[n], got = _peak(lambda path=path: read_log(path))
        finals[n] = _final_bytes(got)
        assert len(got) == n and np.array_equal(got.gyr_b, log.gyr_b)  # the same log back
        assert got.truth is not None and len(got.truth) == n
    slope = (peaks[LONG] - peaks[SHORT]) / (LONG - SHORT)
    final = (finals[LONG] - finals[SHORT]) / (LONG - SHORT)
    print(f"reading: {slope:.0f} B per sample, the log keeps {final:.0f}")
    assert slope <= 2.0 * final, f"reading peaks at {slope:.0f} B per sample, the log keeps {final:.0f}"


def test_writing_an_mcap_needs_no_copy_of_the_log(logs, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(Ros2McapWriter, "WINDOW", WINDOW)
    peaks, finals = {}, {}
    for n, (log, _) in logs.items():
        out = tmp_path / f"w{n}.mcap"
        peaks[n], _ = _peak(lambda log=log, out=out: write_ros2_log(log, out, chunk_size=CHUNK))
        finals[n] = _final_bytes(log)
    back = read_log(out)  # the last one, in full
    assert np.array_equal(back.t_ns, log.t_ns) and np.array_equal(back.acc_b, log.acc_b)
    slope = (peaks[LONG] - peaks[SHORT]) / (LONG - SHORT)
    final = (finals[LONG] - finals[SHORT]) / (LONG - SHORT)
    print(f"writing: {slope:.0f} B per sample, the log holds {final:.0f}")
    assert slope <= 0.5 * final, f"writing peaks at {slope:.0f} B per sample, the log holds {final:.0f}"


def test_writing_estimates_as_csv_needs_no_copy_of_the_columns(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(csv_writer, "_CHUNK_ROWS", WINDOW)
    peaks, inputs = {}, {}
    for n in (SHORT, LONG):
        rng = np.random.default_rng(n)
        t = np.arange(n) / RATE_HZ
        q = rng.normal(size=(n, 4))
        cols = {f"c{j}": rng.normal(size=n) for j in range(10)}
        cols["flags"] = rng.integers(0, 1 << 20, n).astype(np.uint32)
        inputs[n] = t.nbytes + q.nbytes + sum(c.nbytes for c in cols.values())
        out = tmp_path / f"e{n}.csv"
        write = csv_writer.write_estimates_csv
        peaks[n], _ = _peak(lambda t=t, q=q, cols=cols, out=out, write=write: write(out, t, q, cols))
        with out.open() as f:
            assert sum(1 for _ in f) == n + 1
    slope = (peaks[LONG] - peaks[SHORT]) / (LONG - SHORT)
    given = (inputs[LONG] - inputs[SHORT]) / (LONG - SHORT)
    print(f"csv: {slope:.0f} B per row, the columns hold {given:.0f}")
    assert slope <= 0.25 * given, f"writing peaks at {slope:.0f} B per row, the columns hold {given:.0f}"


# -- what a replay holds after reading ---------------------------------------------------------
# The bytes per sample each field of Results must hold (float64 unless said): the attitude (4),
# bias (3), sigmas (6), flags (uint32), the accelerometer's innovation (2), NIS and sigma, the
# magnetometer's innovation (2), NIS, norm and dip deviations; the offset and its sigma (3 + 3)
# only with the offset's states or the hard-iron fit.
RESULTS_BYTES = 8 * (4 + 3 + 6) + 4 + 8 * (2 + 1 + 1) + 8 * (2 + 1 + 1 + 1)
OFFSET_BYTES = 8 * (3 + 3)


def _slope(peaks: dict[int, int]) -> float:
    return (peaks[LONG] - peaks[SHORT]) / (LONG - SHORT)


@pytest.mark.parametrize("offset", [False, True], ids=["no-offset-states", "offset-states"])
def test_a_run_holds_its_results_and_the_time_steps_only(logs, offset, monkeypatch) -> None:
    from esekf import run
    from esekf.config import FilterConfig
    from esekf.run import run_filter

    monkeypatch.setattr(run, "CHUNK", WINDOW)  # the record rows' scratch: a constant
    # the offset's fields are held with its states or with the hard-iron fit (the default)
    config = FilterConfig(mag_offset_sigma=0.5) if offset else FilterConfig(mag_iron_tau=0.0)
    run_filter(logs[SHORT][0].slice(0, 100), config)  # the compiled loop, loaded
    peaks = {}
    for n, (log, _) in logs.items():
        peaks[n], res = _peak(lambda log=log: run_filter(log, config))
        assert len(res) == n
    must = RESULTS_BYTES + (OFFSET_BYTES if offset else 0) + 8  # + the time steps, float64
    print(f"run: {_slope(peaks):.0f} B per sample, the results need {must - 8}")
    assert _slope(peaks) <= must + 4, f"a run peaks at {_slope(peaks):.0f} B per sample, {must} needed"


def test_ground_truth_at_the_imu_stamps_is_not_copied(logs) -> None:
    log = logs[SHORT][0]
    assert log.truth is not None and log.truth.t_ns is log.t_ns  # one array of stamps
    q = log.truth_at_samples()
    assert np.shares_memory(q, log.truth.q_rb_wxyz) and np.array_equal(q, log.truth.q_rb_wxyz)
    with pytest.raises(ValueError):  # a view the caller cannot spoil the log through
        q[0, 0] = 2.0


def test_replay_writes_its_csv_without_whole_log_temporaries(logs, tmp_path: Path, monkeypatch) -> None:
    from esekf.commands.replay import _write_estimates
    from esekf.run import run_filter

    monkeypatch.setattr(csv_writer, "_CHUNK_ROWS", WINDOW)
    peaks = {}
    for n, (log, _) in logs.items():
        res = run_filter(log)
        out = tmp_path / f"r{n}.csv"
        peaks[n], _ = _peak(lambda log=log, res=res, out=out: _write_estimates(out, log, res, "x = 1\n"))
        back = csv_writer.read_estimates_csv(out)
        assert np.array_equal(back["t_s"], res.t_ns * 1e-9) and np.array_equal(back["flags"], res.flags)
    print(f"replay csv: {_slope(peaks):.1f} B per sample")
    assert _slope(peaks) <= 2.0, f"writing the CSV holds {_slope(peaks):.1f} B per sample"


def test_csv_seconds_from_nanoseconds_are_the_whole_log_conversion(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(csv_writer, "_CHUNK_ROWS", 7)
    t_ns = np.cumsum(np.random.default_rng(3).integers(1, 10**9, 50)) + 1_700_000_000 * 10**9
    q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 1))
    a = csv_writer.write_estimates_csv(tmp_path / "a.csv", t_ns * 1e-9, q)
    b = csv_writer.write_estimates_csv(tmp_path / "b.csv", t_ns, q, t_scale=1e-9)
    assert a.read_bytes() == b.read_bytes()


def _series_bytes(series) -> int:
    return sum(s.t_ns.nbytes + s.values.nbytes for s in series)


def test_rerun_series_hold_what_they_send_and_a_mask(logs, monkeypatch) -> None:
    ro = pytest.importorskip("esekf.rerun_out")
    from esekf.run import run_filter

    monkeypatch.setattr(ro, "BLOCK", WINDOW, raising=False)
    k = 16
    peaks, sent = {}, {}
    for n, (log, _) in logs.items():
        res = run_filter(log)
        peaks[n], series = _peak(lambda log=log, res=res: ro.build_series(log, res, decimate=k))
        sent[n] = _series_bytes(series)
    kept = _slope(sent)
    # Beyond what it sends: while the drawn rows are computed (Euler and error angles), at
    # most one more copy of them; per sample of the log, one mask (bool) and one flag word
    # (uint32) at a time, and the ground truth's validity (bool).
    print(f"series: {_slope(peaks):.1f} B per sample, sending {kept:.1f}")
    got = _slope(peaks)
    assert got <= 2 * kept + 6 + 2, f"the series peak at {got:.1f} B per sample, send {kept:.1f}"


def test_the_blueprint_looks_at_the_drawn_samples_only(logs) -> None:
    ro = pytest.importorskip("esekf.rerun_out")
    from esekf.run import run_filter

    k = 16
    peaks = {}
    for n, (log, _) in logs.items():
        res = run_filter(log)
        peaks[n], _ = _peak(lambda log=log, res=res: ro.build_blueprint(log, res, decimate=k))
    # the bias view's range: the drawn samples' bias and band, a few (n / k, 3) arrays
    assert _slope(peaks) <= 6 * 24 / k + 2, f"the blueprint peaks at {_slope(peaks):.1f} B per sample"


@pytest.mark.parametrize("k", [1, 3, 16, 1000])
def test_thinned_events_are_those_of_the_whole_log_at_once(logs, k, monkeypatch) -> None:
    ro = pytest.importorskip("esekf.rerun_out")
    from esekf.run import run_filter

    monkeypatch.setattr(ro, "BLOCK", 100)
    log = logs[SHORT][0]
    res = run_filter(log)
    for names, key in ((("acc_used", "acc_gated", "acc_forced"), res.acc_nis),
                       (("mag_used", "mag_gated", "mag_forced"), res.mag_nis)):  # fmt: skip
        whole = np.zeros(len(res), bool)
        for name in names:
            whole |= res.flag(name)
        want = ro._max_pooled(np.flatnonzero(whole), key, k)
        got = ro._tried(res, names, key, k)
        assert want.size > 0 and np.array_equal(got, want)
