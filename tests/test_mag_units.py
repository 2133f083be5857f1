"""The filter does not depend on the magnetometer's unit: only on the field's direction and
its norm relative to a reference it learns."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from cli_logs import write_log_csv

import quatlib
from esekf.config import FilterConfig
from esekf.run import run_filter
from esekf.simulate import MAG_UNITS, SimConfig, simulate

SIM = SimConfig(duration_s=30.0, rate_hz=100.0, seed=5, mag_disturbances=1, lin_acc_episodes=1)


@pytest.mark.parametrize("unit", sorted(set(MAG_UNITS) - {"uT"}))
def test_the_same_field_in_another_unit_gives_the_same_attitude(unit):
    ref = run_filter(simulate(SIM).log, FilterConfig())
    other_log = simulate(replace(SIM, mag_unit=unit)).log
    assert not np.allclose(other_log.mag_b, simulate(SIM).log.mag_b)
    other = run_filter(other_log, FilterConfig())
    # the unit only rescales the field: what is left is rounding
    angle = np.degrees(quatlib.angle_between(ref.q_wb, other.q_wb))
    assert angle.max() < 1e-6
    np.testing.assert_array_equal(ref.flags, other.flags)


@pytest.mark.parametrize(
    ("unit", "norm"), [("T", 48e-6), ("G", 0.48), ("au", 1.0), ("uT", 48.0), ("mG", 480.0), ("nT", 48e3)]
)
def test_the_unit_guess_from_the_earths_field(unit, norm):
    from esekf.validate import guess_mag_unit

    rng = np.random.default_rng(0)
    v = rng.standard_normal((500, 3))
    mag = norm * v / np.linalg.norm(v, axis=1, keepdims=True)
    assert guess_mag_unit(mag)[0] == unit


@pytest.mark.parametrize(("unit", "to_ut"), [("G", 100.0), ("au", 1.0), ("nT", 1e-3)])
def test_read_log_names_the_unit_it_assumed_and_converts_known_ones(tmp_path, unit, to_ut):
    from esekf.readers import read_log

    sim = simulate(replace(SIM, mag_unit=unit, duration_s=5.0))
    path = write_log_csv(tmp_path / "m.csv", sim.log, truth=False)
    log = read_log(path)
    np.testing.assert_allclose(log.mag_b, sim.log.mag_b * to_ut, rtol=1e-12)
    assert any("looks like" in n and "--mag-unit overrides" in n for n in log.remarks), log.remarks
    # an explicit unit wins over the guess
    forced = read_log(path, mag_unit="uT")
    np.testing.assert_allclose(forced.mag_b, sim.log.mag_b, rtol=1e-12)
    assert any("read as microtesla (--mag-unit)" in n for n in forced.remarks)
    # a log in microtesla is read as it is, without a notice
    ut = simulate(replace(SIM, duration_s=5.0)).log
    plain = read_log(write_log_csv(tmp_path / "ut.csv", ut, truth=False))
    assert plain.remarks == ()
