"""The simulator's uncalibrated sensors and faulty recorders, checked against their definition."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from esekf.sim_sensors import SENSORS, sensor_config, simulate_sensor
from esekf.simulate import MAG_UNITS, SimConfig, simulate

QUIET = SimConfig(
    duration_s=20.0, rate_hz=100.0, gyr_noise=0.0, gyr_bias_rw=0.0, acc_noise=0.0, mag_noise=0.0
)


def _field_body(sim) -> np.ndarray:
    """The true Earth field in the body frame (uT), from the truth with scipy."""
    c = sim.config
    dip = np.radians(c.mag_dip_deg)
    m_w = c.mag_norm * np.array([0.0, np.cos(dip), -np.sin(dip)])
    r = Rotation.from_quat(sim.q_wb[:, [1, 2, 3, 0]])
    return r.inv().apply(m_w)


@pytest.mark.parametrize("unit", sorted(MAG_UNITS))
def test_magnetometer_reports_soft_and_hard_iron_in_its_unit(unit):
    soft = (0.05, -0.04, 0.03, 0.02, -0.01, 0.015)
    hard = (30.0, -20.0, 10.0)
    sim = simulate(replace(QUIET, mag_unit=unit, mag_hard_iron_ut=hard, mag_soft_iron=soft))
    xx, yy, zz, xy, xz, yz = soft
    S = np.eye(3) + np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    expect_ut = _field_body(sim) @ S.T + np.array(hard)
    scale = {"uT": 1.0, "nT": 1000.0, "mG": 10.0, "G": 0.01, "T": 1e-6, "au": 1.0 / QUIET.mag_norm}[unit]
    np.testing.assert_allclose(sim.log.mag_b, expect_ut * scale, rtol=1e-9, atol=1e-12 * scale)


def test_normalised_unit_gives_the_earth_field_norm_one():
    sim = simulate(replace(QUIET, mag_unit="au"))
    np.testing.assert_allclose(np.linalg.norm(sim.log.mag_b, axis=1), 1.0, rtol=1e-9)


def test_gyro_scale_error_scales_the_true_rate():
    s = (0.01, -0.02, 0.005)
    sim = simulate(replace(QUIET, gyr_scale_error=s))
    np.testing.assert_allclose(sim.log.gyr_b, sim.rate_b * (1.0 + np.array(s)) + sim.bias, atol=1e-12)


def test_unknown_unit_is_refused():
    with pytest.raises(ValueError, match="mag_unit"):
        SimConfig(mag_unit="gauss")


def test_repeated_messages_are_dropped_and_said():
    sim = simulate(replace(QUIET, stamp_repeats=7))
    log = sim.log
    assert len(log) == round(QUIET.duration_s * QUIET.rate_hz) + 1
    assert any("dropped 7 sample(s) whose timestamp repeats" in r.what for r in log.repairs)
    assert np.all(np.diff(log.t_ns) > 0)


def test_dropped_stretches_leave_gaps_of_their_length():
    cfg = replace(QUIET, dropped=2, dropped_s=0.5)
    log = simulate(cfg).log
    dt = np.diff(log.t_ns) * 1e-9
    gaps = dt[dt > 0.1]
    assert gaps.size in (1, 2)  # two stretches may overlap into one
    assert np.all(gaps >= 0.5)
    assert len(log) <= round(cfg.duration_s * cfg.rate_hz) + 1 - 50
    assert any("gap" in r.what for r in log.repairs)


def test_stamp_jitter_has_the_configured_spread():
    cfg = replace(QUIET, stamp_jitter_s=1e-3)
    log = simulate(cfg).log
    nominal = np.arange(len(log)) * 1e9 / cfg.rate_hz
    err = (log.t_ns - nominal) * 1e-9
    # 2001 draws: the sample std lies within 10 % of the true one with overwhelming probability
    assert 0.9e-3 < err.std() < 1.1e-3
    # the truth keeps the true times: the data are regular, only their stamps are not
    assert np.all(np.diff(log.truth.t_ns) == np.diff(log.truth.t_ns)[0])


def test_no_faults_means_the_nominal_stamps_and_no_repairs():
    log = simulate(QUIET).log
    assert log.repairs == ()
    np.testing.assert_array_equal(log.t_ns, np.round(np.arange(len(log)) * 1e9 / QUIET.rate_hz))


@pytest.mark.parametrize("name", sorted(SENSORS))
def test_each_named_sensor_has_its_rate_and_unit(name):
    cfg = sensor_config(name, duration_s=10.0, seed=1)
    log = simulate_sensor(name, 10.0, 1).log
    assert abs(log.rate_hz - cfg.rate_hz) < 0.02 * cfg.rate_hz
    norm_ut = np.median(np.linalg.norm(log.mag_b, axis=1))
    scale = 1.0 / cfg.mag_norm if cfg.mag_unit == "au" else MAG_UNITS[cfg.mag_unit]
    # the reported norm lies within the field +/- the hard iron, in the sensor's unit
    h = np.linalg.norm(cfg.mag_hard_iron_ut)
    lo, hi = max(cfg.mag_norm - h, 0.0) * 0.85 * scale, (cfg.mag_norm + h) * 1.15 * scale
    assert lo <= norm_ut <= hi


def test_an_unknown_sensor_names_the_known_ones():
    with pytest.raises(ValueError, match="known: tactical"):
        sensor_config("nokia")


@pytest.mark.parametrize("name", sorted(SENSORS))
def test_the_filter_stays_finite_on_each_named_sensor(name):
    from esekf.config import FilterConfig
    from esekf.run import run_filter

    log = simulate_sensor(name, 20.0, 2).log
    res = run_filter(log, FilterConfig())
    assert np.all(np.isfinite(res.q_wb)) and np.all(np.isfinite(res.sigma))
