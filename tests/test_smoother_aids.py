"""The smoother with aiding streams: the forward pass applies them (so RTS smooths what they
measured) and the time-reversed filter applies them backwards. Judged against the
simulator's truth: better than without the aid, no worse than the aided forward filter,
across the aid's gaps from both sides; segment by segment as over the whole log; and
`esekf replay --aid-topic X --smooth` end to end on a real MCAP file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from cli_logs import run_cli

from esekf.aid_config import AidConfig
from esekf.aid_prepare import prepare
from esekf.config import FilterConfig
from esekf.metrics import score
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.smoother import METHODS, smooth
from esekf.writers.ros2_log import write_ros2_log

# A 3 % gyro scale error turns a free heading away by 3 % of every turn; the aid, at 10 Hz
# with 1 deg of noise, has two 4 s gaps and its world is turned 40 deg (estimated).
SIM = SimConfig(duration_s=60.0, rate_hz=100.0, seed=2, gyr_scale_error=(0.03, 0.03, 0.03),
                aid_rate_hz=10.0, aid_noise_deg=1.0, aid_gaps=2, aid_gap_s=4.0, aid_yaw_offset_deg=40.0)
# the scale error told to the filter as rate noise, not replaced by the noise at rest (see test_aid_replay)
GYR = {"gyr_noise": 1e-2, "gyr_noise_at_rest": False}


@pytest.fixture(scope="module")
def sim():
    return simulate(SIM)


@pytest.fixture(scope="module")
def aid(sim):
    return prepare(sim.aid, AidConfig(noise_deg=1.0), sim.log.t_ns)


def _score(r, sim, six_d):
    return score(r.q_wb, sim.log.truth_at_samples(), sim.log.score_mask, six_d=six_d)


@pytest.mark.parametrize("use_mag", [False, True])
def test_the_aid_makes_the_smoother_better_and_it_stays_no_worse_than_the_filter(sim, aid, use_mag):
    cfg = FilterConfig(use_mag=use_mag, **GYR)
    six_d = not use_mag
    free = _score(smooth(sim.log, cfg, aids=()), sim, six_d)
    aided = _score(smooth(sim.log, cfg, aids=[aid]), sim, six_d)
    forward = _score(run_filter(sim.log, cfg, aids=[aid]), sim, six_d)
    # the aid holds the heading the scale error turns away
    assert aided.heading < free.heading / 2 and aided.total < free.total / 2, (free, aided)
    for what in ("total", "heading", "inclination"):
        assert getattr(aided, what) <= getattr(forward, what), (what, forward, aided)


@pytest.mark.parametrize("use_mag", [False, True])
def test_the_time_reversed_filter_applies_the_aid_too(sim, aid, use_mag):
    """"two-filter" fuses the forward filter with the time-reversed one alone. Two
    independent estimates of equal quality fuse to 1/sqrt(2) of either's error; a reversed
    filter that left the aid out would drift in heading by the scale error and add little
    to the aided forward one (about 0.8 to 1.0 of its heading error here)."""
    cfg = FilterConfig(use_mag=use_mag, **GYR)
    six_d = not use_mag
    forward = _score(run_filter(sim.log, cfg, aids=[aid]), sim, six_d)
    fused = _score(smooth(sim.log, cfg, method="two-filter", aids=[aid]), sim, six_d)
    assert fused.heading < forward.heading / np.sqrt(2.0), (forward, fused)


def test_the_smoother_bridges_the_aids_gaps_from_both_sides(sim, aid):
    """Inside a gap the forward filter coasts on the gyro from the gap's start; the smoother
    also has the measurement at its end: its error inside the gaps is the smaller."""
    cfg = FilterConfig(use_mag=False, **GYR)
    t = sim.log.t_ns
    at = t[aid.idx]
    gaps = np.zeros(len(t), dtype=bool)
    for k in np.flatnonzero(np.diff(at) > 1e9):  # the 4 s gaps (10 Hz otherwise)
        gaps |= (t > at[k]) & (t < at[k + 1])
    assert gaps.sum() > 1.5 * SIM.aid_gap_s * SIM.rate_hz  # the gaps found (they may overlap)
    gt = sim.log.truth_at_samples()
    # 6D: the world's heading is the aid's, turned; one heading offset over the gaps removed
    f = score(run_filter(sim.log, cfg, aids=[aid]).q_wb, gt, gaps, six_d=True)
    s = score(smooth(sim.log, cfg, aids=[aid]).q_wb, gt, gaps, six_d=True)
    assert s.total < 0.7 * f.total, (f, s)


@pytest.mark.parametrize("method", METHODS)
def test_segments_with_aids_give_the_whole_log_result(sim, aid, method):
    """The backward sweep re-runs the forward filter per segment from checkpoints, the aid
    streams' gate and alignment state included, and hands the reversed filter each
    segment's measurements backwards: any segment length gives the whole-log result."""
    cfg = FilterConfig(use_mag=False, **GYR)
    whole = smooth(sim.log, cfg, method=method, aids=[aid], segment=len(sim.log))
    part = smooth(sim.log, cfg, method=method, aids=[aid], segment=997)
    for name in ("q_wb", "bias", "sigma"):
        np.testing.assert_allclose(getattr(part, name), getattr(whole, name), rtol=0, atol=1e-12)
    (a,), (b,) = whole.aids, part.aids
    assert np.array_equal(a.nis, b.nis, equal_nan=True) and np.array_equal(a.used, b.used)
    # and the forward pass's aid results are the forward filter's
    (f,) = run_filter(sim.log, cfg, aids=[aid]).aids
    np.testing.assert_allclose(a.nis, f.nis, rtol=0, atol=1e-9)
    assert np.array_equal(a.used, f.used) and a.used.mean() > 0.9


def _summary(out: str) -> tuple[float, float]:
    m = re.search(r"^errors +total ([\d.]+), heading ([\d.]+)", out, flags=re.MULTILINE)
    assert m is not None, out
    return float(m.group(1)), float(m.group(2))


def test_replay_smooth_with_an_aid_topic(sim, tmp_path: Path):
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    cfg = tmp_path / "gyro.toml"
    cfg.write_text(f"[filter]\ngyr_noise = {GYR['gyr_noise']}\ngyr_noise_at_rest = false\n")
    base = ["replay", log, "--6d", "--config", cfg, "--rerun", "none", "--smooth"]
    free = run_cli(base, cwd=tmp_path)
    assert free.returncode == 0, free.stderr
    aided = run_cli([*base, "--aid-topic", "/vision/pose", "--out", tmp_path / "est.csv"], cwd=tmp_path)
    assert aided.returncode == 0, aided.stderr
    forward = run_cli([*base[:-1], "--aid-topic", "/vision/pose"], cwd=tmp_path)
    assert forward.returncode == 0, forward.stderr
    assert "smoothed" in aided.stdout
    line = next(ln for ln in aided.stdout.splitlines() if ln.startswith("aid "))
    assert f"/vision/pose: {len(sim.aid)} measurements" in line
    assert _summary(aided.stdout)[1] < _summary(free.stdout)[1] / 2
    assert _summary(aided.stdout)[0] <= _summary(forward.stdout)[0]
    assert "[aid]" in (tmp_path / "est.csv.config.toml").read_text()
