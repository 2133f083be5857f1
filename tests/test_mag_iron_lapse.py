"""The hard-iron fit's trust lapsing after the offset was applied (esekf.kernel.hardiron,
iron_correct's state 3).

A hard iron is fixed to the board: once the motion has shown it, a fit whose precision
lapses (a magnetic disturbance in its moments, the horizontal field shrinking under a
steep dip) leaves the raw field as biased as before. Truth is the simulator's known
attitude.
"""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.metrics import heading_difference
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def steep_dip_iron():
    """A quiet gyro, an offset of one Earth field with soft iron over a steep dip (74 deg:
    the horizontal field is a quarter of the norm), and a disturbance a few seconds after
    the motion has shown the offset: the fit's precision lapses and returns within it."""
    cfg = SimConfig(
        duration_s=60.0, rate_hz=1000.0, seed=17, rest_start_s=3.9, rest_end_s=1.0,
        rest_breaks=1, max_rate=4.0, rate_bandwidth_hz=0.425, gyr_noise=7.4e-6,
        gyr_bias_rw=5.3e-7, gyr_bias0_sigma=3e-4, gyr_scale_error=(-1e-4, 6e-5, -8e-5),
        acc_noise=0.0128, lin_acc_episodes=2, lin_acc_amplitude=2.16, mag_norm=53.3,
        mag_dip_deg=73.6, mag_noise=0.21, mag_disturbances=2,
        mag_hard_iron_ut=(-13.9, -46.5, -16.0),
        mag_soft_iron=(-0.055, -0.094, 0.074, 0.044, 0.039, -0.067), mag_unit="G",
        stamp_jitter_s=1.9e-4,
    )  # fmt: skip
    sim = simulate(cfg)
    return sim, run_filter(sim.log, FilterConfig())


def test_once_applied_the_offset_stays_applied(steep_dip_iron):
    """Every magnetometer update after the first one corrected by the fit is corrected:
    the raw field, biased by a whole Earth field, never comes back."""
    _, r = steep_dip_iron
    iron = r.flag("mag_iron")
    assert iron.any()
    looked = r.flag("mag_used") | r.flag("mag_gated") | r.flag("mag_disturbed")
    after = looked & (np.arange(len(r)) > np.flatnonzero(iron)[0])
    assert np.all(iron[after])


def test_the_heading_survives_a_lapse_of_the_fits_trust(steep_dip_iron):
    """After the offset is applied the heading stays within the corrected field's reach of
    the truth, through the disturbance and the fit's lapse (the raw field's heading error
    here is anything, up to 180 deg)."""
    sim, r = steep_dip_iron
    log = sim.log
    first = np.flatnonzero(r.flag("mag_iron"))[0]
    gt = log.truth_at_samples()
    known = np.all(np.isfinite(gt), axis=1)
    e = np.abs(np.degrees(heading_difference(r.q_wb[known], gt[known])))
    after = np.flatnonzero(known) > first + int(2.0 * log.rate_hz)
    assert np.max(e[after]) < 30.0
