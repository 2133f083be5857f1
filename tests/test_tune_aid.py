"""The tuner with aiding streams: every trial's runs use them, their settings can be searched,
and the tuned [aid] table is written and read back. Judged against a simulated aid whose
noise is known (1 deg per axis)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_logs import run_cli

from esekf.aid_config import AidConfig, AidSettings, load_aid_settings
from esekf.config import FilterConfig, load_config
from esekf.simulate import SimConfig, simulate
from esekf.tune import evaluate, tune
from esekf.writers.ros2_log import write_ros2_log

# As in test_aid_replay: a 6D run of an uncalibrated gyro (3 % scale error) whose heading only
# the aid holds; the aid at 10 Hz, 1 deg of noise, two 4 s gaps, in a world turned 40 deg.
SIM = SimConfig(duration_s=60.0, rate_hz=100.0, seed=2, gyr_scale_error=(0.03, 0.03, 0.03),
                aid_rate_hz=10.0, aid_noise_deg=1.0, aid_gaps=2, aid_gap_s=4.0, aid_yaw_offset_deg=40.0)
# the scale error as rate noise, not replaced by the noise at rest (see test_aid_replay)
BASE = FilterConfig(use_mag=False, gyr_noise=1e-2, gyr_noise_at_rest=False)


@pytest.fixture(scope="module")
def sim():
    return simulate(SIM)


def test_every_trial_uses_the_aid(sim):
    # the same configuration with and without the stream: the aid holds the 6D heading
    free, aided = evaluate([sim.log], [BASE], "heading", True)[0, 0], evaluate(
        [sim.log], [BASE], "heading", True, aids=[[sim.aid]], aid_settings=[AidSettings()]
    )[0, 0]
    assert free > 3.0 and aided < free / 3


@pytest.mark.parametrize("start_deg", [0.05, 20.0])
def test_tuning_the_aid_noise_recovers_the_simulated_noise(sim, start_deg):
    start = AidSettings(AidConfig(noise_deg=start_deg))
    res = tune([sim.log], objective="total", n_trials=16, params=["aid.noise_deg"], base=BASE, six_d=True,
               folds=0, aids=[[sim.aid]], aid_settings=start)
    assert res.aid is not None
    tuned = res.aid.default.noise_deg
    # from far too confident and far too doubtful starts, the same order as the simulated 1 deg
    assert 0.3 < tuned < 3.5, tuned
    assert res.value < res.baseline
    # only the aid's settings were searched: the filter's stay as given
    assert res.config == BASE


def test_aid_parameters_need_aiding_streams(sim):
    with pytest.raises(ValueError, match=r"aid\.noise_deg.*--aid-topic"):
        tune([sim.log], params=["aid.noise_deg"], n_trials=2, folds=0)
    with pytest.raises(ValueError, match="same streams"):
        tune([sim.log, sim.log], params=["aid.noise_deg"], n_trials=2, folds=0, aids=[[sim.aid], []])


def test_tune_cli_writes_the_tuned_aid_table_that_replay_reads(sim, tmp_path: Path):
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    start = tmp_path / "start.toml"
    # a per-stream table: the tuned value must land there, where the stream reads it
    start.write_text('[filter]\ngyr_noise = 0.01\ngyr_noise_at_rest = false\n\n'
                     '[aid."/vision/pose"]\nnoise_deg = 20.0\ngate = 16.3\n')
    out = tmp_path / "best.toml"
    r = run_cli(["tune", log, "--6d", "--config", start, "--aid-topic", "/vision/pose", "--params",
                 "aid.noise_deg", "--trials", "12", "--folds", "0", "--out", out, "-q"],
                tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    cfg, aid = load_config(out), load_aid_settings(out)
    assert cfg.gyr_noise == 0.01
    tuned = aid.for_stream("/vision/pose").noise_deg
    assert 0.3 < tuned < 3.5 and aid.default.noise_deg == tuned
    # the figure printed is what the written configuration scores with its aid settings
    value = evaluate([sim.log], [cfg.with_overrides(use_mag=False)], "total", True, aids=[[sim.aid]],
                     aid_settings=[aid])[0, 0]
    assert f"all logs: {value:.3f}" in r.stdout
    r = run_cli(["replay", log, "--6d", "--config", out, "--aid-topic", "/vision/pose", "--rerun", "none"],
                tmp_path)
    assert r.returncode == 0, r.stderr
    assert "/vision/pose" in r.stdout


def test_tune_cli_refuses_an_aid_parameter_without_a_stream(sim, tmp_path: Path):
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    r = run_cli(["tune", log, "--params", "aid.noise_deg", "--trials", "2", "--folds", "0", "-q"], tmp_path)
    assert r.returncode == 1
    assert "aid.noise_deg" in r.stderr and "--aid-topic" in r.stderr
    assert "Traceback" not in r.stderr
