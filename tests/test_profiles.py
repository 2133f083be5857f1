"""Shipped sensor profiles: loaded by name, a file of that name first, unknown names refused.

The BROAD profile holds the values tuned on BROAD's development trials (the defaults of
earlier versions): its figures on a real trial and on the bundled sample are those the
README and docs/benchmarks.md report for it.
"""

from __future__ import annotations

from dataclasses import fields

import pytest
from cli_logs import SAMPLE, run_cli

import esekf
from esekf.config import PROFILES_DIR, FilterConfig, load_config, profile_names
from esekf.metrics import score
from esekf.run import run_filter


def test_every_shipped_profile_loads_and_says_something():
    names = profile_names()
    assert "broad" in names
    for name in names:
        cfg = load_config(name)
        # a profile that equals the defaults would be a name for nothing
        assert cfg != FilterConfig(), name
        assert (PROFILES_DIR / f"{name}.toml").read_text().startswith("#"), "a profile says what it is"


def test_broad_profile_is_the_lagged_sensor_and_the_defaults_are_not():
    """BROAD's lags belong to its profile; the generic defaults assume none."""
    broad = esekf.load_config("broad")
    assert 0.011 < broad.mag_delay < 0.015  # as `esekf info` measures on BROAD (test_mag_delay)
    assert 0.0 < broad.imu_delay < 0.004  # 0.7 samples at 286 Hz
    assert FilterConfig().imu_delay == 0.0 and FilterConfig().mag_delay == 0.0


def test_a_file_of_the_profiles_name_wins(tmp_path, monkeypatch):
    (tmp_path / "broad").write_text("[filter]\nacc_noise = 0.25\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config("broad")
    assert cfg.acc_noise == 0.25
    others = [f.name for f in fields(cfg) if f.name != "acc_noise"]
    assert all(getattr(cfg, k) == getattr(FilterConfig(), k) for k in others)


def test_an_unknown_profile_is_one_line_naming_the_profiles(tmp_path):
    msg = r"brod: no such configuration file, nor a shipped profile \(profiles: .*broad"
    with pytest.raises(ValueError, match=msg):
        load_config("brod")
    proc = run_cli(["config", "--config", "brod"], cwd=tmp_path)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "brod" in lines[0] and "broad" in lines[0], proc.stderr


def test_broad_profile_figures_on_a_real_trial(broad_trial):
    """Trial 01's 60 s slice with the profile: the figures of the tuned configuration."""
    gt, mask = broad_trial.truth_at_samples(), broad_trial.score_mask
    cfg = load_config("broad")
    s9 = score(run_filter(broad_trial, cfg).q_wb, gt, mask)
    s6 = score(run_filter(broad_trial, cfg.with_overrides(use_mag=False)).q_wb, gt, mask, six_d=True)
    assert s9.total == pytest.approx(2.3788, abs=5e-4)
    assert s6.inclination == pytest.approx(0.4236, abs=5e-4)


@pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")
def test_broad_profile_replays_the_sample_as_documented(tmp_path):
    proc = run_cli(["replay", SAMPLE, "--config", "broad", "--rerun", "none"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "errors     total 1.822, heading 1.704, inclination 0.644 deg" in proc.stdout, proc.stdout
