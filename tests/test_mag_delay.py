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


@pytest.fixture(scope="module")
def prompt():
    """The same motion, noise and truth as ``lagging`` (the delay draws nothing from the
    random generator), with a magnetometer that does not lag: what compensation must reach."""
    return simulate(SimConfig(seed=11, mag_delay_s=0.0, **FAST))


# the simulated gyro; the disturbance detectors set here, not taken from the defaults
SIM = FilterConfig(
    gyr_noise=2e-4,
    gyr_bias_rw=2e-5,
    gyr_rate_noise=0.0,
    imu_delay=0.0,
    mag_delay=0.0,
    mag_norm_tol=0.48,
    mag_dip_tol=0.068,
)


@pytest.mark.parametrize("delay_s", [0.0, 0.006, 0.016])
def test_estimate_recovers_the_simulated_delay(delay_s):
    sim = simulate(SimConfig(seed=3, mag_delay_s=delay_s, **FAST))
    d = estimate_mag_delay(sim.log)
    assert abs(d.seconds - delay_s) < 0.001, d
    assert d.used_s > 20.0


def test_compensation_removes_the_heading_error_of_a_late_magnetometer(lagging, prompt):
    """Compensating the known 30 ms lag gives what the same filter gives with a magnetometer
    that does not lag (the compensation turns the field by this sample's rate, first order
    in the rate change over the lag: a few per cent of the heading error); twice the lag is
    as wrong as none."""
    gt, mask = lagging.q_wb, lagging.moving
    np.testing.assert_array_equal(prompt.q_wb, gt)
    runs = {d: run_filter(lagging.log, SIM.with_overrides(mag_delay=d)) for d in (0.0, 0.03, 0.06)}
    ref = run_filter(prompt.log, SIM)
    late, fixed, double, best = (score(r.q_wb, gt, mask) for r in (runs[0.0], runs[0.03], runs[0.06], ref))
    assert abs(fixed.heading - best.heading) < 0.05 * best.heading, (fixed, best)
    assert late.heading > 1.5 * best.heading  # the lag matters on this motion
    # compensating twice the delay is as wrong as none: the sign and the size are right
    assert double.heading > late.heading
    # the dip the filter sees stops moving with the turns, so the clean field is used again:
    # as often as without a lag, where the uncompensated field is often taken as disturbed

    def dip_rms(r):
        used = mask & r.flag("mag_used")
        return float(np.sqrt(np.mean(r.mag_dip_dev[used] ** 2)))

    assert dip_rms(runs[0.03]) < 0.5 * dip_rms(runs[0.0])
    used = {
        k: r.flag("mag_used")[mask].mean() for k, r in (("fixed", runs[0.03]), ("ref", ref), ("no", runs[0]))
    }
    assert abs(used["fixed"] - used["ref"]) < 0.01 and used["no"] < used["ref"] - 0.1, used


def test_smoother_compensates_in_both_directions(lagging, prompt):
    """The backward pass sees the field ahead of the gyro: the delay turns sign there (were
    it compensated the forward way, the backward filter would see twice the lag). Each
    smoother with the lag compensated does what it does on the magnetometer without one."""
    gt, mask = lagging.q_wb, lagging.moving
    # the passes' own heading (heading_tau=None): the default keeps the forward filter's slow
    # heading, which would mix the forward filter's compensation into the passes'
    for method in ("rts", "two-filter", "combined"):
        late = score(smooth(lagging.log, SIM, method=method, heading_tau=None).q_wb, gt, mask)
        fixed = score(smooth(lagging.log, SIM.with_overrides(mag_delay=0.03), method=method,
                             heading_tau=None).q_wb, gt, mask)
        best = score(smooth(prompt.log, SIM, method=method, heading_tau=None).q_wb, gt, mask)
        assert abs(fixed.heading - best.heading) < 0.02 * best.heading, (method, fixed, best)
        assert late.heading > 1.5 * best.heading, (method, late, best)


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
