"""Sensors drawn at random from physical ranges (esekf.sim_population): reproducible, inside
the ranges their docstring states, covering every grade, rate and unit, and none of them
makes the filter emit NaN or lose its covariance's positive definiteness."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import binom

from esekf.config import FilterConfig
from esekf.run import run_filter
from esekf.sim_population import GRADES, MAG_UNITS, RATES_HZ, drawn_sensor
from esekf.simulate import simulate

DRAWS = [drawn_sensor(s)[1] for s in range(400)]


def test_a_seed_always_gives_the_same_sensor_and_different_seeds_differ():
    assert drawn_sensor(7) == drawn_sensor(7)
    assert len({c.gyr_noise for c in DRAWS}) == len(DRAWS)
    a, b = simulate(replace(DRAWS[3], duration_s=2.0)), simulate(replace(DRAWS[3], duration_s=2.0))
    np.testing.assert_array_equal(a.log.gyr_b, b.log.gyr_b)


def _grade_of(c) -> list[str]:
    """The grades whose gyro ranges hold the draw (the ranges overlap, so possibly several)."""
    return [g for g, (gn, gw, gb, _, _) in GRADES.items()
            if gn[0] <= c.gyr_noise <= gn[1] and gw[0] <= c.gyr_bias_rw <= gw[1]
            and gb[0] <= c.gyr_bias0_sigma <= gb[1]]  # fmt: skip


def test_every_draw_lies_inside_the_stated_ranges():
    for c in DRAWS:
        grades = _grade_of(c)
        assert grades, c
        scale = np.abs(c.gyr_scale_error)
        assert any(0.5 * GRADES[g][3][0] <= scale.min() and scale.max() <= GRADES[g][3][1] for g in grades)
        acc_density = c.acc_noise / (1e-6 * 9.81 * np.sqrt(c.rate_hz))  # ug/sqrt(Hz)
        assert any(GRADES[g][4][0] * (1 - 1e-9) <= acc_density <= 5.0 * GRADES[g][4][1] for g in grades)
        assert 25.0 <= c.mag_norm <= 65.0 and -75.0 <= c.mag_dip_deg <= 75.0
        h = np.linalg.norm(c.mag_hard_iron_ut) / c.mag_norm
        assert h == 0.0 or 0.1 - 1e-12 <= h <= 2.0 + 1e-12
        assert np.all(np.abs(c.mag_soft_iron) <= 0.1)
        assert c.stamp_jitter_s <= 0.2 / c.rate_hz


def test_draws_cover_every_grade_rate_and_unit_and_a_quarter_are_calibrated():
    names = [drawn_sensor(s)[0] for s in range(len(DRAWS))]
    for g in GRADES:
        assert any(f" {g} " in n for n in names), g
    assert {c.rate_hz for c in DRAWS} == set(RATES_HZ)
    assert {c.mag_unit for c in DRAWS} == set(MAG_UNITS)
    calibrated = sum(np.linalg.norm(c.mag_hard_iron_ut) == 0.0 for c in DRAWS)
    lo, hi = binom.ppf([5e-4, 1 - 5e-4], len(DRAWS), 0.25)
    assert lo <= calibrated <= hi
    assert sum(c.recorder_faults for c in DRAWS) > len(DRAWS) // 2


@pytest.mark.parametrize("seed", range(6))
def test_the_filter_stays_finite_and_positive_definite_on_drawn_sensors(seed):
    _, c = drawn_sensor(seed, duration_s=15.0)
    log = simulate(c).log
    for cfg in (FilterConfig(), FilterConfig(use_mag=False)):
        r = run_filter(log, cfg)
        assert np.all(np.isfinite(r.q_wb)) and np.all(np.isfinite(r.sigma))
        assert np.all(r.sigma > 0.0)
        P = r.final_P
        np.testing.assert_allclose(P, P.T, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(P) > 0.0)
