"""The magnetometer's hard-iron offset as error states (FilterConfig.mag_offset_sigma).

Truth is the simulator's: its magnetometer reports the field plus a known body-fixed
offset. The offset's Jacobian rows are checked against finite differences of the
residual they linearise.
"""

from __future__ import annotations

import numpy as np
import pytest
from step_api import step_attitudes

from esekf.config import FilterConfig
from esekf.kernel import layout as L
from esekf.kernel.models_mag import field_rows
from esekf.kernel.rot import r_wb
from esekf.metrics import error_angles_deg
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from quatlib import from_rotvec

HARD_IRON = (30.0, -20.0, 15.0)  # uT, against a 45 uT field: the raw heading is far off
ON = {"mag_offset_sigma": 1.0, "mag_offset_rw": 0.002}
NO_IRON = {"mag_iron_tau": 0.0}  # no hard-iron handling at all (the online fit is on by default)


@pytest.fixture(scope="module")
def sim_iron():
    return simulate(SimConfig(duration_s=120.0, seed=1, mag_hard_iron_ut=HARD_IRON))


@pytest.fixture(scope="module")
def sim_clean():
    return simulate(SimConfig(duration_s=120.0, seed=1))


def _heading_rms(r, sim, lo: float, hi: float) -> float:
    _, h, _ = error_angles_deg(r.q_wb, sim.q_wb)
    n = h.shape[0]
    return float(np.sqrt(np.nanmean(h[int(lo * n) : int(hi * n)] ** 2)))


@pytest.mark.parametrize("mode", ["heading", "vector"])
def test_offset_converges_to_the_truth_within_three_sigma(sim_iron, mode):
    r = run_filter(sim_iron.log, FilterConfig(mag_mode=mode, **ON))
    err = r.mag_offset[-1] - np.array(HARD_IRON)
    sig = r.mag_offset_sigma[-1]
    assert np.all(sig > 0) and np.all(sig < 0.1 * 45.0)  # learned, and says so
    assert np.all(np.abs(err) < 3.0 * sig), (r.mag_offset[-1], sig)
    # it starts knowing nothing: the prior is the configured fraction of the first field
    assert np.all(r.mag_offset_sigma[5] > 0.5 * 45.0)


@pytest.mark.parametrize("mode", ["heading", "vector"])
def test_heading_with_the_offset_states_beats_the_run_without(sim_iron, mode):
    off = run_filter(sim_iron.log, FilterConfig(mag_mode=mode, **NO_IRON))
    on = run_filter(sim_iron.log, FilterConfig(mag_mode=mode, **ON))
    # without the states the offset turns the heading by tens of degrees for good
    assert _heading_rms(off, sim_iron, 0.5, 1.0) > 20.0
    assert _heading_rms(on, sim_iron, 0.5, 1.0) < 0.2 * _heading_rms(off, sim_iron, 0.5, 1.0)
    assert _heading_rms(on, sim_iron, 0.9, 1.0) < 3.0
    # and never worse on the way there: the heading is not corrupted while it converges
    for k in range(10):
        lo, hi = k / 10, (k + 1) / 10
        assert _heading_rms(on, sim_iron, lo, hi) < _heading_rms(off, sim_iron, lo, hi) + 1.0


def test_states_do_not_hurt_a_calibrated_magnetometer(sim_clean):
    off = run_filter(sim_clean.log, FilterConfig())
    on = run_filter(sim_clean.log, FilterConfig(**ON))
    _, _, i_off = error_angles_deg(off.q_wb, sim_clean.q_wb)
    _, h_on, i_on = error_angles_deg(on.q_wb, sim_clean.q_wb)
    assert np.sqrt(np.mean(h_on**2)) < 1.0  # bounded (the clean run: a few hundredths)
    assert np.sqrt(np.mean(i_on**2)) < 2.0 * np.sqrt(np.mean(i_off**2)) + 0.05
    assert np.all(np.abs(on.mag_offset[-1]) < 3.0 * on.mag_offset_sigma[-1] + 0.05)


def test_off_records_nothing_and_ignores_the_random_walk(sim_iron):
    """mag_offset_sigma = 0: no offset states; their random walk alone changes nothing."""
    # the online hard-iron fit off too: it fills the same record fields
    a = run_filter(sim_iron.log, FilterConfig(mag_iron_tau=0.0), store_cov=True)
    b = run_filter(sim_iron.log, FilterConfig(mag_iron_tau=0.0, mag_offset_rw=0.01), store_cov=True)
    assert np.array_equal(a.q_wb, b.q_wb) and np.array_equal(a.cov, b.cov)
    assert not np.any(a.mag_offset) and not np.any(a.mag_offset_sigma)
    assert a.cov.shape[1:] == (6, 6)


def test_step_api_gives_the_whole_log_run_with_offset_states(sim_iron):
    log = sim_iron.log.slice(0, 4000)
    cfg = FilterConfig(**ON)
    whole = run_filter(log, cfg)
    np.testing.assert_array_equal(step_attitudes(log, cfg), whole.q_wb)
    assert np.any(whole.mag_offset[-1] != 0.0)


def _q(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return from_rotvec(rng.normal(size=3))


def _residual(R, p, m, d, vector):
    nm = float(np.linalg.norm(m))
    mw = tuple(np.asarray(R).reshape(3, 3) @ m)
    return field_rows(R, p, tuple(m), nm, mw, d, vector, True)


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_offset_rows_match_finite_differences(vector, seed):
    """H_o = d(residual)/d(corrected field): the residual of m_c + eps e_i, differenced."""
    p = FilterConfig(mag_mode="vector" if vector else "heading", **ON).to_params()
    q = _q(seed)
    R = r_wb(tuple(q), False)
    d = 1.1
    rng = np.random.default_rng(10 + seed)
    field_w = np.array([0.0, np.cos(d), -np.sin(d)]) * 45.0
    m = np.asarray(R).reshape(3, 3).T @ field_w + rng.normal(size=3) * 5.0
    ok, kind, _, _, _, _, ho1, ho2 = _residual(R, p, m, d, vector)
    assert ok
    eps = 1e-5
    fd = np.zeros((2, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        yp = _residual(R, p, m + e, d, vector)[2]
        ym = _residual(R, p, m - e, d, vector)[2]
        fd[:, i] = (np.array(yp[:2]) - np.array(ym[:2])) / (2 * eps)
    np.testing.assert_allclose(np.array(ho1), fd[0], rtol=1e-6, atol=1e-9)
    if vector:
        np.testing.assert_allclose(np.array(ho2), fd[1], rtol=1e-6, atol=1e-9)
    else:
        assert not np.any(ho2) and not np.any(fd[1])
    assert kind == (2 if vector else 1)


def test_layout_keeps_the_error_state_and_records_the_offset():
    assert L.N_ERR == 6 and L.N_X == 7
    assert L.R_MAG_OFFSET_VAR == L.R_MAG_OFFSET + 3


def test_summary_and_rerun_show_the_offset_with_its_sigma(sim_iron):
    from esekf.rerun_out import build_series
    from esekf.summary import format_summary, summarize

    log = sim_iron.log.slice(0, 6000)
    on = run_filter(log, FilterConfig(**ON))
    s = summarize(log, on)
    assert s.mag_offset == tuple(on.mag_offset[-1]) and s.mag_offset_sigma == tuple(on.mag_offset_sigma[-1])
    assert s.as_dict()["final_mag_offset_sigma"] == list(on.mag_offset_sigma[-1])
    line = [x for x in format_summary(log, on, s, []).splitlines() if x.startswith("mag offset")]
    assert len(line) == 1 and f"{on.mag_offset[-1, 0]:+.3g}" in line[0]
    series = {x.entity: x for x in build_series(log, on)}
    o = series["/mag/offset"].values
    assert o.shape == (len(log), 9)
    np.testing.assert_allclose(o[:, 3:6] - o[:, 0:3], 3.0 * on.mag_offset_sigma)
    off = run_filter(log, FilterConfig(mag_iron_tau=0.0))  # neither the states nor the fit
    assert summarize(log, off).mag_offset is None
    assert "/mag/offset" not in {x.entity for x in build_series(log, off)}


# -- learning only while the motion makes the offset observable (mag_offset_coverage) ------
GATED = {**ON, "mag_offset_coverage": 0.05}


@pytest.fixture(scope="module")
def sim_still():
    # rest from start to end: the attitude never changes, so the offset is not observable
    return simulate(SimConfig(duration_s=40.0, seed=1, rest_start_s=20.0, rest_end_s=20.0,
                              mag_hard_iron_ut=HARD_IRON))  # fmt: skip


def test_no_rotation_no_learning(sim_still):
    """At a fixed attitude an offset and a heading error give the same field: without the
    gate the filter splits the residual between them (here it puts tens of uT into the
    offset, none of it the truth); with it the offset is held at its prior estimate."""
    assert sim_still.moving.mean() < 0.01
    free = run_filter(sim_still.log, FilterConfig(**ON))
    held = run_filter(sim_still.log, FilterConfig(**GATED))
    assert np.linalg.norm(free.mag_offset[-1]) > 10.0  # the defence is needed here
    np.testing.assert_array_equal(held.mag_offset, 0.0)
    # not learned, and not claimed to be: its std only grew from the prior
    assert np.all(held.mag_offset_sigma[-1] >= held.mag_offset_sigma[len(held) // 10])


def test_with_rotation_the_gated_offset_converges_to_the_truth(sim_iron):
    """Once the body has turned, the gated filter learns the simulator's offset: within 5 %
    of the field's norm (45 uT) at the end, learning having started only after the first
    motion (the simulator rests 5 s first)."""
    r = run_filter(sim_iron.log, FilterConfig(**GATED))
    first = np.flatnonzero(np.any(r.mag_offset != 0.0, axis=1))[0]
    assert sim_iron.log.t_s[first] > sim_iron.config.rest_start_s
    assert np.all(np.abs(r.mag_offset[-1] - np.array(HARD_IRON)) < 0.05 * 45.0), r.mag_offset[-1]


def test_gate_off_is_the_ungated_filter(sim_iron):
    """mag_offset_coverage = 0 learns from the first sample: bit for bit the filter before
    the gate existed (its default)."""
    a = run_filter(sim_iron.log, FilterConfig(**ON))
    b = run_filter(sim_iron.log, FilterConfig(**ON, mag_offset_coverage=0.0))
    np.testing.assert_array_equal(a.q_wb, b.q_wb)
