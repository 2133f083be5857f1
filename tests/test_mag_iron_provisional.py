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


@pytest.mark.parametrize("trial", ["10", "11", "14", "15", "32", "33", "35", "36"])
def test_a_calibrated_sensor_gets_no_provisional_offset(broad_dir, trial):
    """BROAD's calibrated magnetometer where a provisional trust would be wrong.
    Slow translations (10, 11, 14, 15): the body hardly turns, so the sphere through the
    few directions seen is small, its centre 5-13 radii away (LARGE_MAX). Attached magnets
    (32-36): for a minute a magnet fixed to the body, whose field also distorts the Earth's
    (the fitted sphere's radius is a third of the field's); its samples leave the fit's
    sphere when it is attached and again and again while it is on, so the fit never stays
    on them for QUIET_TIME. No offset is applied: the run is the one without the fit."""
    from esekf.readers import read_log

    log = read_log(next(broad_dir.glob(f"{trial}_*.mat")))
    on = run_filter(log, FilterConfig())
    assert not on.flag("mag_iron").any()
    np.testing.assert_array_equal(on.q_wb, run_filter(log, FilterConfig(mag_iron_tau=0.0)).q_wb)


@pytest.mark.parametrize("name", ["consumer-200hz", "robot-100hz-tesla"])
def test_the_fits_stated_uncertainty_is_not_overconfident(name):
    """The provisional trust reads the fit's covariance: over independent logs (seeds) the
    offset's error normalised by it, e^T S^-1 e (3 dof), must not average above the chi-square
    bound. These sensors' soft iron (4 and 10 %) makes the residuals direction-dependent,
    the case CORR_TIME is sized for."""
    from scipy.stats import chi2

    from esekf.kernel import layout as L
    from esekf.kernel.hardiron import iron_feed, iron_solution
    from esekf.simulate import MAG_UNITS

    p = FilterConfig().to_params()
    seeds = range(8)
    nees = []
    for seed in seeds:
        sim = simulate_sensor(name, 60.0, seed)
        log, c = sim.log, sim.config
        true = np.asarray(c.mag_hard_iron_ut) * MAG_UNITS[c.mag_unit]
        aux = np.zeros(L.N_AUX)
        t = (log.t_ns - log.t_ns[0]) * 1e-9
        for i in np.flatnonzero(log.mag_new):
            iron_feed(aux, p, tuple(log.mag_b[i]), t[i] - t[i - 1] if i else 0.0)
        ok, b, _, Sb, _, _ = iron_solution(aux)
        assert ok
        s = aux[L.A_HI_SCALE]
        e = np.asarray(b) * s - true
        nees.append(float(e @ np.linalg.solve(np.reshape(Sb, (3, 3)) * s * s, e)))
    n = len(nees)
    assert np.mean(nees) < chi2.ppf(0.995, 3 * n) / n, nees
