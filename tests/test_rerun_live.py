"""Streaming to a running Rerun viewer: the real `rerun` binary as a headless receiver
(`rerun --port P --save FILE.rrd` stores what it is sent), the realtime pacing, and the
thinning of long logs."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from cli_logs import motion, read_rrd, rrd_scalars, rrd_times, run_cli, write_csv

import esekf.rerun_out as ro
from esekf.readers import read_log
from esekf.run import run_filter


def _rerun_exe() -> str | None:
    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.exists() else shutil.which("rerun")


@pytest.fixture
def receiver(tmp_path):
    """A headless Rerun gRPC server that saves everything it receives."""
    exe = _rerun_exe()
    if exe is None:
        pytest.skip("the rerun command (rerun-sdk) is not on PATH")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "received.rrd"
    proc = subprocess.Popen(
        [exe, "--port", str(port), "--save", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                os.killpg(proc.pid, signal.SIGKILL)
                pytest.fail("the rerun receiver did not start")
            time.sleep(0.1)
    yield f"rerun+http://127.0.0.1:{port}/proxy", out, proc
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _stop(proc) -> None:
    os.killpg(proc.pid, signal.SIGINT)  # it writes what it has on Ctrl-C
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a stream saved by `rerun --save`
def test_connect_realtime_delivers_everything(tmp_path, receiver):
    url, out, proc = receiver
    m = motion(n=1000)  # 10 s at 100 Hz, streamed at 20x: half a second of pacing
    log_path = write_csv(tmp_path / "log.csv", m)
    p = run_cli(["replay", log_path, "--rerun", "connect", url, "--realtime", "20"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert f"Rerun stream (connect {url})" in p.stdout
    time.sleep(0.5)
    _stop(proc)
    got = read_rrd(out)
    log = read_log(log_path)
    res = run_filter(log)
    expected = {s.entity: s for s in ro.build_series(log, res)}
    for entity, s in expected.items():
        assert entity in got, entity
        np.testing.assert_array_equal(rrd_times(got[entity]), s.t_ns, err_msg=entity)
    q = np.array([row[0] for row in got["/world/estimate/sensor"]["temporal"]["Transform3D:quaternion"]])
    np.testing.assert_array_equal(q, res.q_wb[:, [1, 2, 3, 0]].astype(np.float32))
    np.testing.assert_array_equal(rrd_scalars(got["/imu/acc"]), log.acc_b)
    assert "TextDocument:text" in got["/config"]["static"]


def test_realtime_pacing_follows_the_log_clock(tmp_path):
    m = motion(n=3000)  # 30 s
    log = read_log(write_csv(tmp_path / "log.csv", m))
    res = run_filter(log)
    series = ro.build_series(log, res)
    rec = rr.RecordingStream("esekf-test", send_properties=False)
    rec.set_log_time_enabled(False)
    rec.save(tmp_path / "paced.rrd")
    now = [0.0]  # a clock that moves only when the sender sleeps
    sleeps: list[float] = []

    def sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt

    ro.send_series(rec, series, realtime=10.0, sleep=sleep, clock=lambda: now[0])
    rec.disconnect()
    # 30 s of log at 10x: 3 s of wall-clock in all, in 60 batches of 0.5 s of log time.
    assert now[0] == pytest.approx(log.duration_s / 10.0, abs=1e-9)
    assert len(sleeps) == 60 and np.allclose(sleeps[:-1], 0.05) and 0 < sleeps[-1] <= 0.05 + 1e-12
    got = read_rrd(tmp_path / "paced.rrd")
    for s in series:
        t = rrd_times(got[s.entity])
        np.testing.assert_array_equal(np.sort(t), s.t_ns)


def test_decimation_thins_dense_series_only(tmp_path):
    m = motion(n=2000, seed=9)
    log = read_log(write_csv(tmp_path / "log.csv", m))
    res = run_filter(log)
    full = {s.entity: s for s in ro.build_series(log, res)}
    thin = {s.entity: s for s in ro.build_series(log, res, decimate=7)}
    assert set(thin) == set(full)
    for entity in ("/imu/gyr", "/bias", "/world/estimate/sensor", "/attitude/roll/estimate", "/error"):
        np.testing.assert_array_equal(thin[entity].t_ns, full[entity].t_ns[::7])
        np.testing.assert_array_equal(thin[entity].values, full[entity].values[::7])
    # the events: each block of 7 samples keeps its largest NIS (and that sample's innovation)
    k = 7
    for kind in ("acc", "mag"):
        nis_full, nis_thin = full[f"/{kind}/nis"], thin[f"/{kind}/nis"]
        i_full = np.searchsorted(res.t_ns, nis_full.t_ns)
        i_thin = np.searchsorted(res.t_ns, nis_thin.t_ns)
        blocks = np.unique(i_full // k)
        np.testing.assert_array_equal(i_thin // k, blocks)  # one row per block with an update
        for b, v in zip(blocks, nis_thin.values[:, 0], strict=True):
            assert v == nis_full.values[i_full // k == b, 0].max()
        f_innov = full[f"/{kind}/innov"]
        innov_full = dict(zip(f_innov.t_ns, f_innov.values.tolist(), strict=True))
        thin_innov = thin[f"/{kind}/innov"]
        np.testing.assert_array_equal(thin_innov.t_ns, nis_thin.t_ns)
        assert [innov_full[t] for t in thin_innov.t_ns] == thin_innov.values.tolist()
    # a flag shows on every block of 7 samples where any of them has it
    masks = ro.flag_masks(log, res)
    n = len(res)
    for name, m in masks.items():
        if not m.any():
            continue
        s = thin[f"/flags/{name}"]
        i = np.searchsorted(res.t_ns, s.t_ns)
        on = (s.values[:, 0] % 1.0) > 0.5  # level + 0.7 while set
        drawn = on[np.searchsorted(i, np.arange(n), side="right") - 1]  # a step line
        expected = np.repeat(np.logical_or.reduceat(m, np.arange(0, n, k)), k)[:n]
        np.testing.assert_array_equal(drawn, expected)
        assert s.t_ns.size <= full[f"/flags/{name}"].t_ns.size


def test_thinned_events_keep_every_event():
    """Built to trigger the thinning: a one-sample gate in a long flag mask, a flag that
    toggles on every sample, and a lone NIS spike."""
    n, k = 100_000, 100
    lone = np.zeros(n, bool)
    lone[12_345] = True
    idx, on = ro._switches(lone, k)
    assert idx.tolist() == [0, 12_300, 12_400, n - 1] and on.tolist() == [False, True, False, False]
    toggling = np.arange(n) % 2 == 1
    idx, on = ro._switches(toggling, k)
    assert idx.tolist() == [0, n - 1] and on.all()  # 2 rows, not 100k
    nis = np.random.default_rng(1).uniform(0.0, 1.0, n)
    nis[54_321] = 50.0
    nis[777] = np.nan
    kept = ro._max_pooled(np.arange(n), nis, k)
    assert kept.size == n // k and 54_321 in kept
    assert np.all(np.diff(kept // k) == 1)
    for b in (0, 7, 543):
        block = nis[b * k : (b + 1) * k]
        assert nis[kept[b]] == np.nanmax(block)
