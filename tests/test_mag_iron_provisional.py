"""The hard-iron fit's provisional trust (esekf.kernel.hardiron: PROVISIONAL_TOL, QUIET_TIME).

An offset far larger than its own uncertainty is applied before that uncertainty meets the
strict tolerance: left uncorrected it turns the heading by tens of degrees as the body
turns. Truth is the simulator's (its known attitude and offset) and BROAD's optical
reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.metrics import heading_difference
from esekf.run import run_filter
from esekf.sim_sensors import simulate_sensor


def _heading_rms(r, log, t, sel) -> float:
    e = np.degrees(heading_difference(r.q_wb, log.truth_at_samples()))
    return float(np.sqrt(np.nanmean(e[sel] ** 2)))


def test_the_robots_offset_is_applied_while_it_still_converges():
    """The robot of esekf.sim_sensors (seed 100): an offset twice the Earth field with 10 %
    soft iron, which the sphere does not model, over a weak horizontal field (dip 66 deg):
    the fit's uncertainty across up stays above the strict tolerance for most of a minute,
    while the raw field's heading is off by anything. The offset is applied within seconds
    of the motion and the heading then follows the corrected field."""
    sim = simulate_sensor("robot-100hz-tesla", 60.0, 100)
    log = sim.log
    t = (log.t_ns - log.t_ns[0]) * 1e-9
    on = run_filter(log, FilterConfig())
    raw = run_filter(log, FilterConfig(mag_iron_tau=0.0))
    applied = on.flag("mag_iron")
    assert applied.any()
    assert t[np.flatnonzero(applied)[0]] < sim.config.rest_start_s + 15.0
    assert applied[t > 30.0].mean() > 0.8
    late = t > 30.0
    # the raw field's heading error is tens of degrees; corrected, a fraction of it
    assert _heading_rms(raw, log, t, late) > 30.0
    assert _heading_rms(on, log, t, late) < 0.5 * _heading_rms(raw, log, t, late)


@pytest.mark.parametrize("trial", ["32", "33", "35", "36"])
def test_a_magnet_attached_to_a_calibrated_sensor_gets_no_offset(broad_dir, trial):
    """BROAD's attached-magnet trials: a calibrated magnetometer, then for a minute a magnet
    fixed to the body, whose field also distorts the Earth's (the fitted sphere's radius is
    a third of the field's). Its samples leave the fit's sphere when it is attached and
    again and again while it is on: the fit never stays on them for QUIET_TIME, so no offset
    is applied and the run is the one without the fit."""
    from esekf.readers import read_log

    log = read_log(next(broad_dir.glob(f"{trial}_*.mat")))
    on = run_filter(log, FilterConfig())
    assert not on.flag("mag_iron").any()
    np.testing.assert_array_equal(on.q_wb, run_filter(log, FilterConfig(mag_iron_tau=0.0)).q_wb)
