"""The gyro scale's defences on real data (BROAD): what is not the gyro must not become scale.

BROAD's gyro is a real MEMS gyro; its rotation trials, where the accelerometer sees little
but gravity, agree on a scale correction under 1 % per axis. Two trials are built to
mislead it: a translation trial (linear accelerations of several m/s^2 that the
accelerometer's model cannot tell from tilt) and an attached magnet (a field that turns
with the body). Without the defences (the tree before them, 9D) the scale ran to 10 % and
-11 % on them; the magnetometer still teaches the scale, so a magnet on the body is held
only by the bound (gyr_scale_max).
"""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.readers import read_log
from esekf.run import run_filter

PHYSICAL = 0.015  # a MEMS gyro's scale error is about 0.1-1 %; BROAD's rotation trials agree


def _final_scale(path, cfg: FilterConfig) -> np.ndarray:
    return run_filter(read_log(path), cfg).gyr_scale


@pytest.mark.parametrize(
    ("trial", "use_mag"),
    [("10_undisturbed_slow_translation_A.mat", False), ("15_undisturbed_fast_translation_A.mat", False)],
)
def test_scale_stays_physical_on_misleading_trials(broad_dir, trial, use_mag):
    """Linear acceleration: the accelerometer's gates make its updates there Schmidt updates
    of the scale (with the gates off the first trial's scale ends at 2.9 %)."""
    s = _final_scale(broad_dir / trial, FilterConfig(use_mag=use_mag, gyr_scale_sigma=0.01))
    assert np.all(np.abs(s) < PHYSICAL), s


def test_bound_holds_the_estimate_when_the_gates_are_off(broad_dir):
    """With the accelerometer's gates off, the translation trial drives the scale beyond
    1 %; the bound gyr_scale_max = 0.01 holds it."""
    path = broad_dir / "10_undisturbed_slow_translation_A.mat"
    off = {"use_mag": False, "gyr_scale_sigma": 0.01, "gyr_scale_acc_dev": 0.0, "gyr_scale_rate": 0.0}
    free = _final_scale(path, FilterConfig(**off, gyr_scale_max=0.0))
    held = _final_scale(path, FilterConfig(**off, gyr_scale_max=0.01))
    assert np.max(np.abs(free)) > 0.015, free  # the input does trigger the bound
    assert np.all(np.abs(held) <= 0.01), held
