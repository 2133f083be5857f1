"""`esekf evaluate --aid-topic`: every log's run uses its aiding stream, and the figures say so."""

from __future__ import annotations

import json
from pathlib import Path

from cli_logs import run_cli

from esekf.aid_config import load_aid_settings
from esekf.simulate import SimConfig, simulate
from esekf.writers.ros2_log import write_ros2_log

# A 6D run of an uncalibrated gyro (3 % scale error): its heading drifts unless the aid holds it.
SIM = SimConfig(duration_s=40.0, rate_hz=100.0, seed=4, gyr_scale_error=(0.03, 0.03, 0.03),
                aid_rate_hz=10.0, aid_noise_deg=1.0, aid_yaw_offset_deg=20.0)


def test_evaluate_uses_the_aid_of_each_log(tmp_path: Path):
    sim = simulate(SIM)
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    cfg = tmp_path / "c.toml"
    # the scale error as rate noise, not replaced by the noise at rest (see test_aid_replay)
    cfg.write_text('[filter]\ngyr_noise = 0.01\ngyr_noise_at_rest = false\n\n[aid]\nnoise_deg = 1.5\n')
    base = ["evaluate", log, log, "--6d", "--config", cfg, "--json", "-q"]
    free = run_cli(base, tmp_path)
    aided = run_cli([*base, "--aid-topic", "/vision/pose"], tmp_path)
    assert free.returncode == 0 and aided.returncode == 0, free.stderr + aided.stderr
    f, a = json.loads(free.stdout), json.loads(aided.stdout)
    assert "aids" not in f["logs"][0]
    assert f["mean"]["heading_deg"] > 3.0
    # held to about the aid's own 1 deg (its first second aligns the heading)
    assert a["mean"]["heading_deg"] < min(2.0, f["mean"]["heading_deg"] / 2)
    for row in a["logs"]:
        (s,) = row["aids"]
        assert s["name"] == "/vision/pose" and s["measurements"] == len(sim.aid)
        assert s["used"] > 0.9 * len(sim.aid)
    # the configuration written with the figures holds the aid settings used
    written = tmp_path / "written.toml"
    written.write_text(a["config_toml"])
    assert load_aid_settings(written).default.noise_deg == 1.5
    text = run_cli(["evaluate", log, "--6d", "--config", cfg, "--aid-topic", "/vision/pose", "-q"], tmp_path)
    assert text.returncode == 0, text.stderr
    assert f"aid  sim: /vision/pose: {len(sim.aid)} measurements" in text.stdout
