"""The tuner never hands back, without a word, a configuration that does worse on the logs
it did not see than the configuration it started from."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import pytest
from cli_logs import write_log_csv

from esekf.cli import main
from esekf.config import FilterConfig
from esekf.simulate import SimConfig, simulate
from esekf.tune import tune

# Raw accelerometer, no inflation and no gate: acc_noise alone decides how far the tilt
# follows the accelerometer.
BASE = FilterConfig(acc_lp_tau=0.0, acc_inflation=0.0, acc_gate=0.0, acc_noise=0.6, use_mag=False)


@pytest.fixture(scope="module")
def opposite_logs():
    """Two logs that want opposite ends of acc_noise: strong linear accelerations with a quiet
    gyro (trust the gyro) and a noisy, wandering gyro without linear acceleration (trust the
    accelerometer). Tuned on one, acc_noise does worse on the other than the middle does."""
    a = simulate(SimConfig(duration_s=30, rate_hz=100, seed=1, lin_acc_episodes=8, lin_acc_amplitude=8.0,
                           gyr_noise=5e-5)).log
    b = simulate(SimConfig(duration_s=30, rate_hz=100, seed=2, gyr_noise=3e-3, gyr_bias_rw=5e-4,
                           max_rate=3.0)).log
    return [replace(a, name="accelerating"), replace(b, name="noisy-gyro")]


def test_folds_report_the_starting_configuration_on_their_held_out_logs(opposite_logs):
    res = tune(opposite_logs, objective="inclination", n_trials=12, params=["acc_noise"], base=BASE,
               six_d=True, folds=2, batch=4)
    assert res.generalises is False
    assert res.held_out_value > res.held_out_baseline
    for f in res.folds:
        # each fold's figure for the starting configuration is that configuration on its logs
        from esekf.tune import evaluate

        held = [log for log in opposite_logs if log.name in f.held_out]
        assert f.held_out_baseline == pytest.approx(float(evaluate(held, [BASE], "inclination", True).mean()))
        assert f.held_out_value > f.held_out_baseline


def test_the_command_writes_the_start_when_tuning_does_not_generalise(opposite_logs, tmp_path, capsys):
    paths = [write_log_csv(tmp_path / f"{log.name}.csv", log, mag=False) for log in opposite_logs]
    cfg = tmp_path / "base.toml"
    cfg.write_text(BASE.to_toml())
    argv = [*map(str, paths), "--config", str(cfg), "--6d", "--objective", "inclination", "--trials", "12",
            "--params", "acc_noise", "--folds", "2", "--batch", "4", "-q"]
    assert main(["tune", *argv, "--out", str(tmp_path / "best.toml")]) == 0
    _, err = capsys.readouterr()
    assert "score worse on the logs they did not see" in err and "--keep-tuned" in err
    written = tomllib.loads((tmp_path / "best.toml").read_text())["filter"]
    assert written["acc_noise"] == BASE.acc_noise
    assert main(["tune", *argv, "--out", str(tmp_path / "kept.toml"), "--keep-tuned"]) == 0
    kept = tomllib.loads((tmp_path / "kept.toml").read_text())["filter"]
    assert kept["acc_noise"] != BASE.acc_noise
