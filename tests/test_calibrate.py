"""esekf calibrate: magnetometer hard/soft iron, rest, noise, against the simulator's truth."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest
from cli_logs import run_cli, write_log_csv
from scipy.spatial.transform import Rotation

from esekf.calibrate import calibrate, find_rest, fit_magnetometer
from esekf.sensor import SensorCalibration, load_sensor
from esekf.sim_sensors import sensor_config
from esekf.simulate import MAG_UNITS, SimConfig, simulate


def _true_field_body(sim) -> np.ndarray:
    c = sim.config
    dip = np.radians(c.mag_dip_deg)
    m_w = np.array([0.0, np.cos(dip), -np.sin(dip)])
    return Rotation.from_quat(sim.q_wb[:, [1, 2, 3, 0]]).inv().apply(m_w)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


CONSUMER = replace(sensor_config("consumer-200hz", 60.0, 3), stamp_jitter_s=0.0)


def test_hard_and_soft_iron_are_recovered_despite_a_disturbance():
    sim = simulate(CONSUMER)  # 5 s of a 20 uT disturbance in 60 s
    assert sim.mag_disturbed.any()
    fit = fit_magnetometer(sim.log.mag_b)
    assert fit.kind == "ellipsoid"
    # the centre to within a few noise stds of the field (0.6 uT per sample, thousands of samples)
    np.testing.assert_allclose(fit.hard_iron, CONSUMER.mag_hard_iron_ut, atol=1.5)
    cal = (sim.log.mag_b - fit.hard_iron) @ fit.soft_iron.T
    ok = ~sim.mag_disturbed
    err = _angle_deg(cal[ok], _true_field_body(sim)[ok])
    raw = _angle_deg(sim.log.mag_b[ok], _true_field_body(sim)[ok])
    # the noise alone turns the direction by about 0.6 / 45 rad = 0.8 deg per sample
    assert np.median(err) < 1.5 < 20 < np.median(raw)
    # the disturbed samples are the ones left out of the fit
    assert fit.used < sim.log.mag_b.shape[0]


@pytest.mark.parametrize("unit", ["G", "T", "au", "mG"])
def test_the_fit_does_not_depend_on_the_unit(unit):
    ut = fit_magnetometer(simulate(CONSUMER).log.mag_b)
    other = fit_magnetometer(simulate(replace(CONSUMER, mag_unit=unit)).log.mag_b)
    scale = 1.0 / CONSUMER.mag_norm if unit == "au" else MAG_UNITS[unit]
    np.testing.assert_allclose(other.hard_iron, ut.hard_iron * scale, rtol=1e-6, atol=1e-9 * scale)
    np.testing.assert_allclose(other.soft_iron, ut.soft_iron, atol=1e-6)


def test_too_little_turning_is_said_not_guessed():
    sim = simulate(SimConfig(duration_s=30.0, max_rate=0.03, mag_hard_iron_ut=(30.0, 0.0, 0.0)))
    fit = fit_magnetometer(sim.log.mag_b)
    assert fit.kind == "none"
    assert "turn the sensor" in fit.note
    np.testing.assert_array_equal(fit.hard_iron, 0.0)


def test_a_turn_about_one_axis_fits_the_offset_in_its_plane_only():
    yaw = np.linspace(0.0, 4 * np.pi, 4000)
    dip = np.radians(60.0)
    m_w = 45.0 * np.array([0.0, np.cos(dip), -np.sin(dip)])
    m_b = Rotation.from_euler("z", yaw[:, None]).inv().apply(m_w)
    h = np.array([20.0, -10.0, 15.0])
    rng = np.random.default_rng(0)
    fit = fit_magnetometer(m_b + h + rng.normal(0.0, 0.3, m_b.shape))
    assert fit.kind == "circle"
    assert "not observable" in fit.note
    np.testing.assert_allclose(fit.hard_iron[:2], h[:2], atol=0.2)
    assert abs(fit.hard_iron[2]) < 0.05  # left at 0 along the (estimated) axis of the turn


def test_rest_is_found_inside_the_true_rest_and_not_in_motion():
    sim = simulate(CONSUMER)
    rests = find_rest(sim.log)
    assert rests, "the 5 s rests at both ends were not found"
    for s, e in rests:
        assert not sim.moving[s:e].any()
        assert (e - s) / sim.log.rate_hz >= 2.0
    assert sum(e - s for s, e in rests) / sim.log.rate_hz > 6.0
    moving = simulate(replace(CONSUMER, rest_start_s=0.0, rest_end_s=0.0, rest_breaks=0))
    assert find_rest(moving.log) == []
    cal = calibrate([moving.log])
    assert any("no rest found" in n for n in cal.notes)
    assert "gyr_noise" not in cal.filter


def test_bias_and_noise_at_rest_match_the_simulated_sensor():
    sim = simulate(CONSUMER)
    cal = calibrate([sim.log])
    rests = find_rest(sim.log)
    n = sum(e - s for s, e in rests)
    at_rest = np.concatenate([np.arange(s, e) for s, e in rests])
    true_bias = sim.bias[at_rest].mean(axis=0)
    per_sample = CONSUMER.gyr_noise * np.sqrt(CONSUMER.rate_hz)
    # the mean of n white samples: 5 standard errors
    np.testing.assert_allclose(cal.gyr_bias_at_rest, true_bias, atol=5 * per_sample / np.sqrt(n))
    assert cal.sensor.gyr_bias == (0.0, 0.0, 0.0)  # left to the filter
    assert cal.filter["gyr_noise"] == pytest.approx(CONSUMER.gyr_noise, rel=0.1)


def test_sensor_calibration_applies_its_definition():
    sim = simulate(replace(CONSUMER, duration_s=5.0))
    W = ((1.02, 0.01, 0.0), (0.01, 0.98, -0.02), (0.0, -0.02, 1.0))
    cal = SensorCalibration(gyr_bias=(0.01, -0.02, 0.03), mag_hard_iron=(5.0, -6.0, 7.0), mag_soft_iron=W)
    out = cal.apply(sim.log)
    np.testing.assert_allclose(out.gyr_b, sim.log.gyr_b - [0.01, -0.02, 0.03])
    expect = np.array([np.array(W) @ (m - [5.0, -6.0, 7.0]) for m in sim.log.mag_b])
    np.testing.assert_allclose(out.mag_b, expect, rtol=1e-12)
    assert SensorCalibration().apply(sim.log) is sim.log
    assert SensorCalibration.from_dict(tomllib.loads(cal.to_toml())["sensor"]) == cal


def test_bad_sensor_tables_are_refused(tmp_path):
    with pytest.raises(ValueError, match="singular"):
        SensorCalibration(mag_soft_iron=((1, 0, 0), (0, 1, 0), (0, 0, 0)))
    p = tmp_path / "p.toml"
    p.write_text("[sensor]\nmag_hard_iron = [1, 2]\n")
    with pytest.raises(ValueError, match="mag_hard_iron: expected three"):
        load_sensor(p)
    p.write_text("[sensor]\nhard_iron = [1, 2, 3]\n")
    with pytest.raises(ValueError, match="unknown \\[sensor\\] key"):
        load_sensor(p)


def _total_error(stdout: str) -> float:
    line = next(x for x in stdout.splitlines() if x.startswith("errors"))
    return float(line.split()[2].rstrip(","))


def test_calibrate_then_replay_with_the_profile_fixes_an_uncalibrated_magnetometer(tmp_path):
    """A profile read off one log of a sensor with a hard iron the size of the Earth's field
    lets the filter find the heading on another log of the same sensor."""
    a = write_log_csv(tmp_path / "a.csv", simulate(CONSUMER).log)
    b = write_log_csv(tmp_path / "b.csv", simulate(replace(CONSUMER, seed=4)).log)
    p = run_cli(["calibrate", a, "--out", "sensor.toml"], cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "ellipsoid fit" in p.stdout
    profile = tomllib.loads((tmp_path / "sensor.toml").read_text())
    assert set(profile) == {"filter", "sensor"}
    # the raw field as it comes, without the filter's own online hard-iron fit
    (tmp_path / "no_fit.toml").write_text("[filter]\nmag_iron_tau = 0.0\n")
    raw = run_cli(["replay", b, "--rerun", "none", "--config", "no_fit.toml"], cwd=tmp_path, timeout=600)
    cal = run_cli(["replay", b, "--rerun", "none", "--config", "sensor.toml"], cwd=tmp_path, timeout=600)
    assert raw.returncode == 0 and cal.returncode == 0, raw.stderr + cal.stderr
    # uncalibrated, the field's direction is off by tens of degrees (see the first test)
    e_raw, e_cal = _total_error(raw.stdout), _total_error(cal.stdout)
    assert e_cal < 5.0 and e_raw > 3 * e_cal, (e_raw, e_cal)


def test_info_suggests_calibrate_for_an_uncalibrated_magnetometer_only(tmp_path):
    bad = write_log_csv(tmp_path / "bad.csv", simulate(CONSUMER).log)
    clean = replace(CONSUMER, mag_hard_iron_ut=(0.0, 0.0, 0.0), mag_soft_iron=(0.0,) * 6)
    good = write_log_csv(tmp_path / "good.csv", simulate(clean).log)
    p = run_cli(["info", bad], cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    line = next(x for x in p.stdout.splitlines() if x.startswith("mag cal"))
    assert "looks uncalibrated" in line and "esekf calibrate" in line
    p = run_cli(["info", good], cwd=tmp_path, timeout=600)
    line = next(x for x in p.stdout.splitlines() if x.startswith("mag cal"))
    assert "looks calibrated" in line, line


def _stamps(n: int, period_s: float, seed: int, stamp_std: float = 0.0,
            period_std: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.full(n, period_s) + rng.normal(0.0, period_std, n))
    return np.round((t + rng.normal(0.0, stamp_std, n)) * 1e9).astype(np.int64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stamp_jitter_is_told_from_truly_irregular_periods(seed):
    from esekf.calibrate import stamp_jitter

    # stamps jittered about an even 200 Hz: the error's std is recovered
    j = stamp_jitter(_stamps(20000, 0.005, seed, stamp_std=3e-4))
    assert j == pytest.approx(3e-4, rel=0.1)
    # the same spread of periods, from periods that truly vary with exact stamps: nothing to
    # add to the rate noise (the integration uses the right period)
    assert stamp_jitter(_stamps(20000, 0.005, seed, period_std=3e-4 * np.sqrt(2))) == 0.0
    assert stamp_jitter(_stamps(20000, 0.005, seed)) == 0.0


def test_calibrate_adds_the_stamp_jitter_to_the_rate_noise():
    from esekf.config import FilterConfig

    even = calibrate([simulate(CONSUMER).log])
    assert "gyr_rate_noise" not in even.filter
    jittered = simulate(replace(CONSUMER, stamp_jitter_s=5e-4))
    cal = calibrate([jittered.log])
    term = 5e-4 * np.sqrt(CONSUMER.rate_hz)
    want = np.hypot(FilterConfig().gyr_rate_noise, term)
    assert cal.filter["gyr_rate_noise"] == pytest.approx(want, rel=0.15)
    assert any("stamps jittered" in line for line in cal.report)
