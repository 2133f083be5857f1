"""The tuner: it improves a poor configuration against ground truth, reports cross-validated
scores, and lets two worker processes share one SQLite study."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from esekf.config import FilterConfig, load_config
from esekf.simulate import SimConfig, simulate
from esekf.tune import evaluate, make_folds, plot, tune


@pytest.fixture(scope="module")
def logs():
    return [
        simulate(
            SimConfig(
                duration_s=25.0, rate_hz=100.0, seed=s, gyr_noise=1e-4, gyr_bias_rw=1e-5, lin_acc_episodes=1
            )
        ).log
        for s in range(3)
    ]


def test_folds_partition_the_logs():
    f = make_folds([f"log{i}" for i in range(7)], 3)
    assert sorted(i for fold in f for i in fold) == list(range(7))
    assert all(len(fold) >= 2 for fold in f)


def test_combined_objectives_add_the_9d_total_and_the_6d_inclination(logs):
    """combined = 9D total + 6D inclination, balanced = 9D total + 3 x 6D inclination, per
    log, each scored as BROAD scores it (the 6D run without the magnetometer)."""
    from esekf.metrics import score
    from esekf.run import run_filter

    c = FilterConfig(gyr_noise=1e-4, gyr_bias_rw=1e-5, gyr_rate_noise=0.0, mag_delay=0.0)
    total = [score(run_filter(g, c).q_wb, g.truth_at_samples(), g.score_mask).total for g in logs]
    c6 = c.with_overrides(use_mag=False)
    incl = [
        score(run_filter(g, c6).q_wb, g.truth_at_samples(), g.score_mask, six_d=True).inclination
        for g in logs
    ]
    np.testing.assert_allclose(evaluate(logs, [c], "combined")[0], np.add(total, incl), rtol=1e-12)
    np.testing.assert_allclose(
        evaluate(logs, [c], "balanced")[0], np.add(total, np.multiply(3.0, incl)), rtol=1e-12
    )


def test_tuning_improves_a_poor_configuration(logs, tmp_path):
    # the simulated gyro (no magnetometer lag), but an accelerometer trusted through linear
    # acceleration
    poor = FilterConfig(
        gyr_noise=1e-4, gyr_bias_rw=1e-5, gyr_rate_noise=0.0, mag_delay=0.0, acc_noise=0.01, mag_noise=0.5
    )
    res = tune(logs, n_trials=16, params=["acc_noise", "mag_noise"], base=poor, folds=3, batch=8, seed=1)
    assert res.value < 0.8 * res.baseline
    # the written value is what evaluate() gives the written configuration
    assert res.value == pytest.approx(evaluate(logs, [res.config]).mean())
    assert len(res.folds) == 3 and all(np.isfinite(f.held_out_value) and f.train_value > 0 for f in res.folds)
    assert {n for f in res.folds for n in f.held_out} == {log.name for log in logs}
    assert len(res.history) == 16
    out = tmp_path / "best.toml"
    out.write_text(res.config.to_toml())
    assert load_config(out) == res.config
    png = plot(res, tmp_path / "tune.png")
    assert png.stat().st_size > 10_000


def test_two_workers_share_one_sqlite_study(logs, tmp_path):
    import optuna

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    res = tune(
        logs[:2],
        n_trials=12,
        params=["acc_noise"],
        base=FilterConfig(acc_noise=0.6),
        folds=0,
        storage=storage,
        study_name="shared",
        jobs=2,
        batch=2,
        seed=3,
    )
    study = optuna.load_study(study_name="shared", storage=storage)
    finished = [t for t in study.trials if t.state.is_finished()]
    assert len(finished) >= 12
    pids = {t.user_attrs.get("worker_pid") for t in finished}
    assert len(pids) == 2, f"expected two worker processes in the study, got {pids}"
    # The written configuration is the study's best trial, whichever worker ran it, and its
    # value is what that trial scored (no folds: the final study is on exactly these logs).
    values = [t.value for t in finished]
    assert res.value == pytest.approx(min(values), rel=1e-12)
    assert res.config.acc_noise == study.best_params["acc_noise"]
    # the starting configuration is the first trial, scored as the baseline
    first = min(finished, key=lambda t: t.number)
    assert first.params == {"acc_noise": 0.6}
    assert first.value == pytest.approx(res.baseline, rel=1e-12)


def test_bad_requests_are_clear_errors(logs):
    with pytest.raises(ValueError, match="cannot tune"):
        tune(logs, n_trials=2, params=["convention"])
    with pytest.raises(ValueError, match="objective"):
        tune(logs, n_trials=2, objective="speed")
    no_truth = simulate(SimConfig(duration_s=5.0)).log
    no_truth = type(no_truth)(t_ns=no_truth.t_ns, gyr_b=no_truth.gyr_b, acc_b=no_truth.acc_b, name="bare")
    with pytest.raises(ValueError, match="no ground truth"):
        tune([no_truth], n_trials=2)


def test_a_searched_gyro_noise_is_the_one_the_filter_uses():
    """With gyr_noise_at_rest on, the density measured at the simulator's rests
    replaces gyr_noise in the process noise after the first rest, so the search could not
    tell its trial values apart. The tuner's configurations keep the searched value: after
    the whole log (two rests), the density the filter assumes is the searched one; with the
    measurement left on it is the measured one, near the simulator's true noise instead."""
    from esekf.filter import Eskf
    from esekf.kernel.adapt import gyr_density
    from esekf.tune import _config_from

    base = FilterConfig(use_mag=False, gyr_noise_at_rest=True)
    true_density = 2e-4
    log = simulate(SimConfig(duration_s=20.0, rate_hz=100.0, gyr_noise=true_density, seed=3)).log

    def assumed(cfg: FilterConfig) -> float:
        f = Eskf(cfg)
        for i in range(len(log)):
            dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
            f.step(dt, log.gyr_b[i], log.acc_b[i], None)
        return float(gyr_density(f._aux, f._p))

    for searched in (5e-5, 2e-3):
        assert assumed(_config_from(base, {"gyr_noise": searched})) == searched
        measured = assumed(replace(base, gyr_noise=searched))
        assert abs(measured / true_density - 1.0) < 0.2  # the rests' thousands of dof: ~2 %
    assert _config_from(base, {"acc_noise": 1.0}).gyr_noise_at_rest  # untouched otherwise
