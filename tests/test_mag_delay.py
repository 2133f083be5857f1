"""The magnetometer delay: estimated from a log without ground truth, and compensated by
the filter (mag_delay), on a simulator whose magnetometer lags by a known time, and on the
real BROAD data."""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.mag_delay import estimate_mag_delay
from esekf.metrics import score
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.smoother import smooth

FAST = {"duration_s": 80.0, "rate_hz": 250.0, "max_rate": 5.0, "rate_bandwidth_hz": 1.0}


@pytest.fixture(scope="module")
def lagging():
    return simulate(SimConfig(seed=11, mag_delay_s=0.03, **FAST))


@pytest.mark.parametrize("delay_s", [0.0, 0.006, 0.016])
def test_estimate_recovers_the_simulated_delay(delay_s):
    sim = simulate(SimConfig(seed=3, mag_delay_s=delay_s, **FAST))
    d = estimate_mag_delay(sim.log)
    assert abs(d.seconds - delay_s) < 0.001, d
    assert d.used_s > 20.0


def test_compensation_removes_the_heading_error_of_a_late_magnetometer(lagging):
    gt, mask = lagging.q_wb, lagging.moving
    config = FilterConfig(gyr_noise=2e-4, gyr_bias_rw=2e-5)
    runs = {d: run_filter(lagging.log, config.with_overrides(mag_delay=d)) for d in (0.0, 0.03, 0.06)}
    late, fixed, double = (score(runs[d].q_wb, gt, mask) for d in (0.0, 0.03, 0.06))
    assert fixed.heading < 0.7 * late.heading, (late, fixed)
    # compensating twice the delay is as wrong as none: the sign and the size are right
    assert double.heading > late.heading
    # the dip the filter sees stops moving with the turns, so the clean field is used again

    def dip_rms(r):
        used = mask & r.flag("mag_used")
        return float(np.sqrt(np.mean(r.mag_dip_dev[used] ** 2)))

    assert dip_rms(runs[0.03]) < 0.5 * dip_rms(runs[0.0])
    assert runs[0.03].flag("mag_used")[mask].mean() > 0.95 > 0.6 > runs[0.0].flag("mag_used")[mask].mean()


def test_smoother_compensates_in_both_directions(lagging):
    """The backward pass sees the field ahead of the gyro: the delay turns sign there (were
    it compensated the forward way, the backward filter would see twice the lag)."""
    gt, mask = lagging.q_wb, lagging.moving
    config = FilterConfig(gyr_noise=2e-4, gyr_bias_rw=2e-5)
    for method in ("rts", "two-filter", "combined"):
        late = score(smooth(lagging.log, config, method=method).q_wb, gt, mask)
        comp = config.with_overrides(mag_delay=0.03)
        fixed = score(smooth(lagging.log, comp, method=method).q_wb, gt, mask)
        assert fixed.heading < 0.8 * late.heading, (method, late, fixed)


def test_no_magnetometer_or_no_turning_is_a_clear_error():
    still = simulate(SimConfig(seed=2, duration_s=20.0, max_rate=0.05))
    with pytest.raises(ValueError, match="turning"):
        estimate_mag_delay(still.log)
    from dataclasses import replace

    no_mag = replace(still.log, mag_b=None, mag_new=None)
    with pytest.raises(ValueError, match="no magnetometer"):
        estimate_mag_delay(no_mag)


def test_broad_magnetometer_lags_by_about_13_ms(broad_dir):
    """Two clean BROAD trials, slow and fast: the same sensor, the same lag."""
    from esekf.readers import read_log

    for name in ("02_undisturbed_slow_rotation_B", "06_undisturbed_fast_rotation_A"):
        d = estimate_mag_delay(read_log(broad_dir / f"{name}.mat"))
        assert 0.011 < d.seconds < 0.015, (name, d)
