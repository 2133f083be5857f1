"""The filter does not depend on the magnetometer's unit: only on the field's direction and
its norm relative to a reference it learns."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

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
