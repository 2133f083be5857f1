"""Aiding streams end to end, through the kernel: a simulated log with a known aid, run from
Python and through `esekf replay --aid-topic`, judged against the simulator's truth.

These need the kernel's aiding model (``run_filter(log, config, aids=...)`` and
``Results.aids``, one esekf.aid.AidResults per stream).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from cli_logs import read_rrd, rrd_scalars, rrd_times, run_cli, write_log_csv

from esekf.aid_config import AidConfig
from esekf.aid_prepare import prepare
from esekf.config import FilterConfig
from esekf.metrics import score
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.writers.ros2_log import write_ros2_log

# An uncalibrated gyro (3 % scale factor error) turns a 6D run's heading away by about 3 %
# of every turn about the vertical; the aid at 10 Hz with 1 deg of noise, with two 4 s gaps,
# in a world turned 40 deg.
SIM = SimConfig(duration_s=60.0, rate_hz=100.0, seed=2, gyr_scale_error=(0.03, 0.03, 0.03),
                aid_rate_hz=10.0, aid_noise_deg=1.0, aid_gaps=2, aid_gap_s=4.0, aid_yaw_offset_deg=40.0)
# The filter is told of the scale error as rate noise (3 % of this motion's rates, white at
# 100 Hz, is of this order); with the generic gyro noise it would trust its integration over
# the aid, whose innovations it would then gate as outliers. The noise measured at rest
# (gyr_noise_at_rest) is the gyro's white noise alone and would replace it: off.
GYR = {"gyr_noise": 1e-2, "gyr_noise_at_rest": False}
CFG_6D = FilterConfig(use_mag=False, **GYR)


@pytest.fixture(scope="module")
def sim():
    return simulate(SIM)


def _heading_rmse(results, sim, six_d: bool) -> float:
    return score(results.q_wb, sim.log.truth_at_samples(), sim.log.score_mask, six_d=six_d).heading


def test_a_6d_run_follows_the_aid_instead_of_drifting(sim):
    cfg = CFG_6D
    aid = prepare(sim.aid, AidConfig(noise_deg=1.0), sim.log.t_ns)
    free = run_filter(sim.log, cfg)
    aided = run_filter(sim.log, cfg, aids=[aid])
    drift = _heading_rmse(free, sim, six_d=True)
    held = _heading_rmse(aided, sim, six_d=True)
    assert drift > 3.0  # without the aid the heading wanders off
    # with it, the heading wanders only over the gaps (two of 4 s at a 3 % scale error)
    assert held < 2.5 and held < drift / 3
    (r,) = aided.aids
    assert r.name == "/vision/pose" and len(r) == len(aid)
    assert np.array_equal(r.idx, aid.idx)
    # noise as configured: the NIS of the measurements used averages about its 3 dof (the
    # gyro's unmodelled scale error between two measurements adds a little)
    assert r.used.sum() > 0.95 * len(r)
    assert 2.0 < float(np.mean(r.nis[r.used])) < 6.0


def test_without_heading_alignment_the_aid_world_is_the_filter_world(sim):
    from dataclasses import replace

    s = simulate(replace(SIM, aid_yaw_offset_deg=0.0))
    aid = prepare(s.aid, AidConfig(align_heading=False), s.log.t_ns)
    res = run_filter(s.log, CFG_6D, aids=[aid])
    (r,) = res.aids
    assert r.yaw_offset_rad == 0.0
    # A 6D filter starts with an arbitrary heading, far from the aid's: the first measurements
    # are gated until the stream's timeout forces one in; from then on the heading is the
    # truth's own (no offset removed).
    t_aid = s.log.t_s[r.idx]
    t_forced, t_gated = t_aid[r.forced], t_aid[r.gated]
    timeout = AidConfig().gate_timeout_s
    assert t_gated.size > 0 and t_forced.size > 0
    # forced at the first measurement once the gating has lasted the timeout (10 Hz stream)
    assert timeout <= t_forced[0] - t_gated[0] <= timeout + 2.5 / SIM.aid_rate_hz
    after = s.log.score_mask & (s.log.t_s > t_forced[0] + 1.0)
    assert score(res.q_wb, s.log.truth_at_samples(), after).heading < 2.5


def test_the_estimated_heading_offset_is_the_aid_worlds(sim):
    # 9D: the filter's world is the truth's (the simulated field points north), so the
    # heading of the filter's world in the aid's world is the simulated -40 deg
    aid = prepare(sim.aid, AidConfig(), sim.log.t_ns)
    res = run_filter(sim.log, FilterConfig(**GYR), aids=[aid])
    assert abs(np.degrees(res.aids[0].yaw_offset_rad) - (-40.0)) < 3.0


def test_a_heading_only_aid_leaves_the_tilt_to_the_accelerometer(sim):
    aid = prepare(sim.aid, AidConfig(heading_only=True), sim.log.t_ns)
    res = run_filter(sim.log, CFG_6D, aids=[aid])
    (r,) = res.aids
    assert np.all(r.innov[r.used][:, :2] == 0.0)  # a heading stream fills only the vertical
    drift = _heading_rmse(run_filter(sim.log, CFG_6D), sim, six_d=True)
    assert _heading_rmse(res, sim, six_d=True) < min(3.0, drift / 2)


def _summary_heading(out: str) -> float:
    m = re.search(r"^errors +total [\d.]+, heading ([\d.]+)", out, flags=re.MULTILINE)
    assert m is not None, out
    return float(m.group(1))


def test_replay_with_an_aid_topic(sim, tmp_path: Path):
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    cfg = tmp_path / "gyro.toml"
    cfg.write_text(f"[filter]\ngyr_noise = {GYR['gyr_noise']}\ngyr_noise_at_rest = false\n")
    base = ["replay", log, "--6d", "--config", cfg, "--rerun", "none"]
    free = run_cli(base, cwd=tmp_path)
    assert free.returncode == 0, free.stderr
    aided = run_cli([*base[:-2], "--aid-topic", "/vision/pose", "--rerun", "save", tmp_path / "run.rrd",
                     "--out", tmp_path / "est.csv"], cwd=tmp_path)
    assert aided.returncode == 0, aided.stderr
    line = next(ln for ln in aided.stdout.splitlines() if ln.startswith("aid "))
    assert f"/vision/pose: {len(sim.aid)} measurements" in line
    assert _summary_heading(aided.stdout) < _summary_heading(free.stdout) / 3
    assert "[aid]" in (tmp_path / "est.csv.config.toml").read_text()
    rrd = read_rrd(tmp_path / "run.rrd")
    nis = rrd["/aid/vision_pose/nis"]
    assert rrd_times(nis).size > 0.95 * len(sim.aid)
    at = sim.log.t_ns[prepare(sim.aid, AidConfig(), sim.log.t_ns).idx]
    assert set(rrd_times(nis).tolist()) <= set(at.tolist())
    assert rrd_scalars(rrd["/aid/vision_pose/innov"]).shape[1] == 3
    # the aid's attitude is drawn in the filter's world, beside the estimate
    aid_yaw = rrd["/attitude/yaw/aid/vision_pose"]
    est_yaw = rrd["/attitude/yaw/estimate"]
    est = dict(zip(rrd_times(est_yaw).tolist(), rrd_scalars(est_yaw)[:, 0].tolist(), strict=True))
    pairs = [(y, est[t]) for t, y in zip(rrd_times(aid_yaw).tolist(), rrd_scalars(aid_yaw)[:, 0], strict=True)
             if t in est and np.isfinite(y) and np.isfinite(est[t])]
    assert len(pairs) > 0.9 * len(sim.aid)
    d = np.array([(a - e + 180.0) % 360.0 - 180.0 for a, e in pairs])
    assert np.median(np.abs(d)) < 3.0


def test_replay_with_aid_columns_of_a_csv(sim, tmp_path: Path):
    log = write_log_csv(tmp_path / "sim.csv", sim.log, aids=[sim.aid])
    cfg = tmp_path / "gyro.toml"
    cfg.write_text(f"[filter]\ngyr_noise = {GYR['gyr_noise']}\ngyr_noise_at_rest = false\n")
    p = run_cli(["replay", log, "--6d", "--config", cfg, "--aid-topic", "vision_pose", "--rerun", "none"],
                cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert f"vision_pose: {len(sim.aid)} measurements" in p.stdout
    assert _summary_heading(p.stdout) < 2.5


def test_a_table_for_a_stream_not_read_is_warned_about(sim, tmp_path: Path):
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    cfg = tmp_path / "c.toml"
    cfg.write_text('[aid."/vison/pose"]\nnoise_deg = 2.0\n')
    p = run_cli(["replay", log, "--aid-topic", "/vision/pose", "--config", cfg, "--rerun", "none", "-q"],
                cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert '[aid."/vison/pose"] configures a stream that no --aid-topic names' in p.stderr
