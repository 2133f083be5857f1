"""The online hard-iron estimate (esekf.kernel.hardiron; FilterConfig.mag_iron_tau).

Truth is the simulator's: its magnetometer reports the Earth field plus a known body-fixed
offset. The fit is driven sample by sample as the filter drives it (raw field, time since
the last sample, the body's true up axis), and the whole filter is run on the same logs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from step_api import step_attitudes

import quatlib
from esekf.config import FilterConfig
from esekf.kernel import layout as L
from esekf.kernel.hardiron import iron_correct, iron_feed, iron_solve
from esekf.metrics import error_angles_deg
from esekf.run import run_filter
from esekf.simulate import MAG_UNITS, SimConfig, simulate

NORM = 45.0  # uT, the simulator's default Earth field
HARD_IRON = (30.0, -20.0, 15.0)  # uT: the raw heading is tens of degrees off
NO_IRON = FilterConfig(mag_iron_tau=0.0)
IRON = FilterConfig(mag_iron_tau=300.0)  # the fit on (as the defaults ship it)


def _fit(sim, cfg=None, mag=None):
    """Drive the fit over the log: per sample the state iron_correct gave (0 refused, 1 raw,
    2 corrected), and at the end the offset (field units), its covariance and the aux."""
    log = sim.log
    cfg = IRON if cfg is None else cfg
    mag = log.mag_b if mag is None else mag
    up = quatlib.to_matrix(sim.q_wb)[:, 2, :]  # world up in body coordinates
    p = cfg.to_params()
    aux = np.zeros(L.N_AUX)
    t = log.t_s
    states = np.empty(len(log), np.int64)
    for i in range(len(log)):
        m = tuple(mag[i])
        iron_feed(aux, p, m, t[i] - t[i - 1] if i else 0.0)
        states[i] = iron_correct(aux, p, m, tuple(up[i]))[0]
    ok, b, _, Sb, _, _ = iron_solve(aux, cfg.mag_iron_tau)
    assert ok
    s = aux[L.A_HI_SCALE]
    return states, np.array(b) * s, np.array(Sb).reshape(3, 3) * s * s, aux


@pytest.fixture(scope="module")
def sim_iron():
    return simulate(SimConfig(duration_s=60.0, seed=1, mag_hard_iron_ut=HARD_IRON))


def _heading_rms(r, sim, lo: float, hi: float) -> float:
    _, h, _ = error_angles_deg(r.q_wb, sim.q_wb)
    n = h.shape[0]
    return float(np.sqrt(np.nanmean(h[int(lo * n) : int(hi * n)] ** 2)))


def test_fit_converges_to_the_true_offset_within_its_own_sigma(sim_iron):
    states, b, Sb, _ = _fit(sim_iron)
    sig = np.sqrt(np.diag(Sb))
    # the motion covers the sphere well: the offset is known to a few percent of the field
    assert np.all(sig < 0.02 * NORM), sig
    assert np.all(np.abs(b - HARD_IRON) < 3.0 * sig + 0.01 * NORM), (b, sig)
    # applied once known, and from then on (the motion starts after a 5 s rest)
    t = sim_iron.log.t_s
    first = np.flatnonzero(states == 2)[0]
    assert sim_iron.config.rest_start_s < t[first] < 20.0
    assert np.all(states[first:] == 2)


def test_no_rotation_no_offset_applied():
    """At a fixed attitude the samples fill a point, not a sphere: nothing says where its
    centre is, so the raw field is used as it is (and it is steady), never 'corrected'."""
    sim = simulate(SimConfig(duration_s=40.0, seed=1, rest_start_s=20.0, rest_end_s=20.0,
                             mag_hard_iron_ut=HARD_IRON))  # fmt: skip
    assert sim.moving.mean() < 0.01
    states = _fit(sim)[0]
    assert np.all(states == 1)
    r = run_filter(sim.log, IRON)
    assert not r.flag("mag_iron").any()
    # the filter is then the one without the fit, bit for bit
    np.testing.assert_array_equal(r.q_wb, run_filter(sim.log, NO_IRON).q_wb)


def _with_magnet(sim, t0: float, t1: float, offset_ut) -> np.ndarray:
    """The log's field with a magnet carried along (a body-fixed extra offset) in [t0, t1]."""
    mag = sim.log.mag_b.copy()
    t = sim.log.t_s
    mag[(t >= t0) & (t <= t1)] += np.asarray(offset_ut)
    return mag


@pytest.mark.parametrize("hard_iron", [HARD_IRON, (10.0, -8.0, 6.0)])
def test_a_magnet_while_learning_does_not_corrupt_the_offset(sim_iron, hard_iron):
    """A magnet near the sensor for 8 s, once the offset is first applied and while the fit
    still learns, shifts the sphere by the whole field: the episode is left out whole and the
    trust kept through it (the disturbed field's horizontal part alone would drop it), so the
    fit stays on the true offset. (A magnet before the fit is trusted is weighed only sample
    by sample.)"""
    sim = sim_iron if hard_iron == HARD_IRON else simulate(
        SimConfig(duration_s=60.0, seed=1, mag_hard_iron_ut=hard_iron))
    magnet = (-25.0, 30.0, -20.0)  # uT, 1.0x the field
    states, clean, Sb, _ = _fit(sim)
    t0 = sim.log.t_s[np.flatnonzero(states == 2)[0]] + 2.0
    assert t0 + 8.0 < 40.0  # learning goes on to the end of the 60 s
    _, b, _, _ = _fit(sim, mag=_with_magnet(sim, t0, t0 + 8.0, magnet))
    # unweighted, the centre moves by several uT (the magnet's share of the samples)
    assert np.linalg.norm(b - clean) < 0.03 * NORM, (b, clean)
    assert np.all(np.abs(b - hard_iron) < 3.0 * np.sqrt(np.diag(Sb)) + 0.03 * NORM)


@pytest.mark.parametrize("unit", ["au", "G", "mG", "T"])
def test_any_unit_gives_the_same_attitude(sim_iron, unit):
    """The fit works in units of the first field's norm: the log in another unit gives the
    same run (to rounding), with the offset learned and applied."""
    scale = 1.0 / NORM if unit == "au" else MAG_UNITS[unit]
    ref = run_filter(sim_iron.log, IRON)
    log = replace(sim_iron.log, mag_b=sim_iron.log.mag_b * scale)
    r = run_filter(log, IRON)
    assert np.all(np.isfinite(r.q_wb))
    assert np.array_equal(r.flag("mag_iron"), ref.flag("mag_iron"))
    # to rounding: 2 acos(w) resolves about 1e-6 deg near zero
    np.testing.assert_allclose(error_angles_deg(r.q_wb, ref.q_wb)[0], 0.0, atol=1e-4)


def test_the_filter_with_the_fit_beats_the_biased_field(sim_iron):
    on = run_filter(sim_iron.log, IRON)
    off = run_filter(sim_iron.log, NO_IRON)
    # the biased field turns the heading by degrees for good; corrected, it is the clean
    # field's (a fraction of a degree)
    assert _heading_rms(off, sim_iron, 0.5, 1.0) > 5.0
    assert _heading_rms(on, sim_iron, 0.5, 1.0) < 0.2 * _heading_rms(off, sim_iron, 0.5, 1.0)
    assert on.flag("mag_iron").any()


def test_a_disturbance_while_learning_a_calibrated_field_applies_no_offset():
    """A calibrated magnetometer with world-fixed disturbances (20 uT for 5 s, one while the
    fit first gathers coverage): the fit's centre moves by a few uT during it, which is no
    evidence of an offset. Nothing is applied, so the run is the one without the fit."""
    sim = simulate(SimConfig(duration_s=60.0, rate_hz=200.0, seed=3, lin_acc_episodes=3,
                             mag_disturbances=2, rest_breaks=1))  # fmt: skip
    t = sim.log.t_s
    assert sim.mag_disturbed[(t > 5.0) & (t < 15.0)].any()  # while the fit first learns
    states = _fit(sim)[0]
    assert np.all(states == 1)
    on = run_filter(sim.log, IRON)
    assert not on.flag("mag_iron").any()
    np.testing.assert_array_equal(on.q_wb, run_filter(sim.log, NO_IRON).q_wb)


def test_a_calibrated_magnetometer_is_left_alone():
    """Without hard iron the fit finds no offset for sure, so it applies none: the run is the
    one without the fit."""
    sim = simulate(SimConfig(duration_s=60.0, seed=2))
    on = run_filter(sim.log, IRON)
    off = run_filter(sim.log, NO_IRON)
    assert not on.flag("mag_iron").any()
    np.testing.assert_array_equal(on.q_wb, off.q_wb)


def test_step_api_gives_the_whole_log_run_with_the_fit(sim_iron):
    log = sim_iron.log.slice(0, 4000)
    whole = run_filter(log, IRON)
    assert whole.flag("mag_iron").any()
    np.testing.assert_array_equal(step_attitudes(log, IRON), whole.q_wb)


def test_the_fit_ships_on():
    assert FilterConfig().mag_iron_tau > 0.0


def test_the_heading_comes_from_the_corrected_field_once_the_offset_is_applied():
    """The simulated consumer IMU's offset is larger than the Earth's field: the heading the
    filter took from the raw field is off by up to 180 degrees when the fit first applies the
    offset. From then on it must come from the corrected field (within a second), not wait
    for the gate's timeout while the biased heading is gated against the corrected field."""
    from esekf.metrics import heading_difference
    from esekf.sim_sensors import simulate_sensor

    sim = simulate_sensor("consumer-200hz", 60.0, 1)
    r = run_filter(sim.log, FilterConfig())
    applied = np.flatnonzero(np.any(r.mag_offset != 0.0, axis=1))
    assert applied.size > 0
    t = (sim.log.t_ns - sim.log.t_ns[0]) * 1e-9
    t0 = t[applied[0]]
    before = (t > t0 - 3.0) & (t < t0)
    after = (t > t0 + 1.0) & (t < t0 + 6.0)
    e = np.degrees(np.abs(heading_difference(r.q_wb, sim.q_wb)))
    assert np.median(e[before]) > 30.0  # the case this is about: a heading far off before
    assert np.sqrt(np.mean(e[after] ** 2)) < 10.0, (t0, np.sqrt(np.mean(e[after] ** 2)))
