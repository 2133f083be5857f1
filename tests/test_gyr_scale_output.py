"""The gyro scale-factor estimate in what a run hands back: Results.gyr_scale and the
summary's line and JSON fields.

Truth is the simulator's: its gyro reads w_m = (1 + k) w + b + n with a known per-axis k, so
the filter's correction reaches 1 / (1 + k) - 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.summary import format_summary, summarize

K_TRUE = (0.02, -0.015, 0.025)
S_TRUE = 1.0 / (1.0 + np.array(K_TRUE)) - 1.0
ON = FilterConfig(gyr_scale_sigma=0.02, gyr_scale_acc_dev=0.0, gyr_scale_rate=0.0)


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(duration_s=90.0, seed=3, gyr_scale_error=K_TRUE, max_rate=4.0))


def test_summary_line_gives_the_scale_and_its_sigma_in_percent(sim):
    r = run_filter(sim.log, ON)
    s = summarize(sim.log, r)
    assert s.gyr_scale == tuple(r.gyr_scale) and s.gyr_scale_sigma == tuple(r.gyr_scale_sigma)
    est, sg = np.array(s.gyr_scale), np.array(s.gyr_scale_sigma)
    # the summary reports the filter's estimate, which the motion made observable: the truth
    # within four of its sigmas, each sigma well below the prior's
    assert np.all(sg > 0.0) and np.all(sg < 0.5 * ON.gyr_scale_sigma)
    assert np.all(np.abs(est - S_TRUE) < 4.0 * sg)
    d = s.as_dict()
    assert d["final_gyr_scale"] == list(s.gyr_scale)
    assert d["final_gyr_scale_sigma"] == list(s.gyr_scale_sigma)
    lines = [x for x in format_summary(sim.log, r, s, []).splitlines() if x.startswith("gyr scale")]
    assert len(lines) == 1
    assert f"x {100 * est[0]:+.3f} ± {100 * sg[0]:.3f}" in lines[0] and lines[0].endswith("1 sigma)")


def test_no_scale_line_without_the_states(sim):
    r = run_filter(sim.log, FilterConfig())
    s = summarize(sim.log, r)
    assert r.gyr_scale is None and s.gyr_scale is None and s.as_dict()["final_gyr_scale"] is None
    assert not [x for x in format_summary(sim.log, r, s, []).splitlines() if x.startswith("gyr scale")]
