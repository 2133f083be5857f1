"""The tuner's cross-validation: a fold's study never sees its held-out logs, and the figures
it reports are what the fold's configuration gives on the logs they name."""

from __future__ import annotations

import numpy as np
import pytest

import esekf.tune as tune_module
from esekf.config import FilterConfig
from esekf.simulate import SimConfig, simulate
from esekf.tune import evaluate, make_folds, tune

BASE = FilterConfig(
    gyr_noise=1e-4, gyr_bias_rw=1e-5, gyr_rate_noise=0.0, mag_delay=0.0, imu_delay=0.0, acc_noise=0.05
)


@pytest.fixture(scope="module")
def logs():
    return [
        simulate(
            SimConfig(
                duration_s=12.0, rate_hz=100.0, seed=s, gyr_noise=1e-4, gyr_bias_rw=1e-5, lin_acc_episodes=1
            )
        ).log
        for s in range(4)
    ]


@pytest.fixture(scope="module")
def instrumented(logs):
    """One cross-validated tuning run, with every evaluation it makes recorded: which logs,
    how many configurations."""
    calls: list[tuple[tuple[str, ...], int]] = []
    real = tune_module.evaluate

    def recording(logs_, configs, *a, **kw):
        calls.append((tuple(log.name for log in logs_), len(configs)))
        return real(logs_, configs, *a, **kw)

    mp = pytest.MonkeyPatch()
    mp.setattr(tune_module, "evaluate", recording)
    try:
        res = tune(logs, n_trials=6, params=["acc_noise"], base=BASE, folds=2, batch=3, seed=2)
    finally:
        mp.undo()
    return res, calls


def test_each_fold_trains_only_on_its_training_logs(logs, instrumented):
    """The calls come in order: each fold's study (its training logs only), then that fold's
    best configuration and the starting one on its held-out logs, then the final study on all
    logs."""
    res, calls = instrumented
    names = [log.name for log in logs]
    folds = make_folds(names, 2)
    i = 0
    for f, held in enumerate(folds):
        held_names = tuple(names[j] for j in held)
        train_names = tuple(names[j] for j in range(len(names)) if j not in held)
        assert res.folds[f].held_out == held_names
        study_calls = []
        while calls[i][0] != held_names:
            study_calls.append(calls[i])
            i += 1
        assert study_calls, f"fold {f}: no training evaluations before the held-out one"
        for logs_seen, _ in study_calls:
            assert logs_seen == train_names, f"fold {f} trained on {logs_seen}, held out {held_names}"
        assert sum(k for _, k in study_calls) == 6  # all the fold's trials, on those logs
        # the fold's configuration and the starting one, scored held out
        assert calls[i] == (held_names, 2)
        i += 1
    # what is left is the final study and the written configuration, on every log
    assert calls[i:] and all(logs_seen == tuple(names) for logs_seen, _ in calls[i:])


def test_fold_figures_are_the_fold_configuration_on_the_logs_they_name(logs, instrumented):
    """train_value is the fold's best on its training logs, held_out_value the same
    configuration on the held-out ones: recomputed here from scratch. Training on all logs
    (the held-out ones included) gives a train_value that is the mean over all of them."""
    res, _ = instrumented
    by_name = {log.name: log for log in logs}
    for f in res.folds:
        held = [by_name[n] for n in f.held_out]
        train = [log for log in logs if log.name not in f.held_out]
        assert len(train) == 2 and len(held) == 2
        train_value = float(evaluate(train, [f.config]).mean())
        all_value = float(evaluate(logs, [f.config]).mean())
        # the logs differ enough that the two means cannot be confused
        assert abs(train_value - all_value) > 1e-3 * train_value
        assert f.train_value == pytest.approx(train_value, rel=1e-12)
        assert f.held_out_value == pytest.approx(float(evaluate(held, [f.config]).mean()), rel=1e-12)
        assert np.isfinite(f.held_out_value)
