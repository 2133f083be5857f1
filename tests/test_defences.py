"""The defences fire, on inputs built to trigger each, and do what they are for.

Each test takes a simulated log (known truth), adds what the defence guards against to the
sensor samples (a linear-acceleration burst, a world-fixed magnetic disturbance, a new
stable field) and checks the per-sample flags, the NIS, the covariance and the error against
the truth; where it helps, the same input with the defence switched off shows the harm the
defence prevents. The filter's noise model is the simulator's (see matched()), the defence
parameters are set explicitly: the tests do not depend on the shipped defaults.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import quatlib
from esekf.config import FilterConfig
from esekf.metrics import error_angles_deg
from esekf.run import run_arrays, run_filter
from esekf.simulate import SimConfig, simulate

SC = SimConfig(duration_s=30.0, rate_hz=100.0, seed=1, max_rate=0.5)


def matched(sc: SimConfig, **kw) -> FilterConfig:
    """The simulator's noise model, the accelerometer raw (no low-pass, no inflation), the
    accelerometer gate on, the magnetometer gate off; kw sets the defence under test."""
    base = {
        "gyr_noise": sc.gyr_noise,
        "gyr_rate_noise": 0.0,
        "gyr_bias_rw": sc.gyr_bias_rw,
        "init_bias_sigma": sc.gyr_bias0_sigma,
        "mag_delay": 0.0,
        "imu_delay": 0.0,
        "acc_bias_gain": 1.0,
        "mag_bias_gain": 1.0,
        "acc_noise": sc.acc_noise,
        "gravity": sc.gravity,
        "acc_lp_tau": 0.0,
        "acc_inflation": 0.0,
        "acc_gate": 11.1,
        "acc_gate_timeout": 3.0,
        "mag_gate": 0.0,
        "mag_noise": sc.mag_noise / sc.mag_norm,
        "mag_norm_tol": 0.1,
        "mag_dip_tol": 0.05,
        "mag_newref_time": 60.0,
        "zru_noise": sc.gyr_noise * np.sqrt(sc.rate_hz),  # per-sample gyro std
        "zru_period": 0.1,
        # what a forced update reopens
        "init_tilt_sigma": 0.05,
        "init_heading_sigma": 0.2,
        # rest detection, for the simulator's noise
        "rest_gyr": 0.021,
        "rest_acc": 0.4,
        "rest_max_rate": 0.1,
        "rest_time": 1.63,
        "rest_tau": 0.5,
    }
    base.update(kw)
    return FilterConfig(**base)


@pytest.fixture(scope="module")
def sim():
    return simulate(SC)


def _run(sim, cfg, acc=None, mag=None):
    log = sim.log
    return run_arrays(
        log.t_ns,
        log.gyr_b,
        log.acc_b if acc is None else acc,
        log.mag_b if mag is None else mag,
        None,
        cfg,
        store_cov=True,
    )


def _in_body(sim, sel, v_w):
    """A world-fixed vector in body coordinates at the selected samples (R_wb^T v)."""
    return np.einsum("nji,j->ni", quatlib.to_matrix(sim.q_wb[sel]), v_w)


def _with_lin_acc(sim, sel, a_w):
    acc = sim.log.acc_b.copy()
    acc[sel] += _in_body(sim, sel, np.asarray(a_w, dtype=float))
    return acc


def _tilt_var(r) -> np.ndarray:
    """The attitude variance across world up (the two tilt directions) per sample."""
    up = quatlib.to_matrix(r.q_wb)[:, 2, :]  # world up in body coordinates (local error)
    proj = np.eye(3)[None] - up[:, :, None] * up[:, None, :]
    return np.einsum("nij,nji->n", proj @ r.cov[:, :3, :3], proj)


# -- accelerometer ----------------------------------------------------------------------------


def test_linear_acceleration_burst_is_gated_and_does_not_drag_the_tilt(sim):
    """1.5 s of 4 m/s^2 horizontal acceleration (a 22 deg lean of the measured gravity):
    every sample of it is gated, the inclination stays where the gyro keeps it; without the
    gate the same burst tilts the estimate by degrees."""
    t = sim.log.t_s
    burst = (t >= 15.0) & (t < 16.5)
    before = (t >= 10.0) & (t < 15.0)
    acc = _with_lin_acc(sim, burst, [4.0, 0.0, 0.0])
    r = _run(sim, matched(SC), acc=acc)
    _, _, incl = error_angles_deg(r.q_wb, sim.q_wb)
    assert r.flag("acc_gated")[burst].all()
    assert not r.flag("acc_used")[burst].any() and not r.flag("acc_forced").any()
    assert r.acc_nis[burst].min() > 11.1
    # the gate is a 99.6 % test: on clean samples it rejects a fraction of a percent
    assert r.flag("acc_gated")[~burst].mean() < 0.01
    # 1.5 s of gyro alone adds gyr_noise sqrt(1.5 s) (0.014 deg) and the bias error's drift
    assert incl[burst].max() < incl[before].max() + 0.1
    ungated = _run(sim, matched(SC, acc_gate=0.0), acc=acc)
    _, _, incl_ungated = error_angles_deg(ungated.q_wb, sim.q_wb)
    assert incl_ungated[burst].max() > 5.0  # what the gate prevented
    # inflation: |a| departs from gravity, so the noise is inflated on the burst's samples
    inflated = _run(sim, matched(SC, acc_inflation=0.2), acc=acc)
    assert inflated.flag("acc_inflated")[burst].mean() > 0.95
    assert inflated.flag("acc_inflated")[~burst].mean() < 0.01


def test_rejection_that_times_out_forces_an_update_and_reopens_the_tilt(sim):
    """A 6 s burst against a 1.5 s timeout: after 1.5 s of continuous rejection one sample
    is taken anyway, and the tilt covariance is reopened (it grows a hundredfold instead of
    shrinking, as an ordinary update would make it)."""
    t = sim.log.t_s
    timeout = 1.5
    burst = (t >= 12.0) & (t < 18.0)
    r = _run(sim, matched(SC, acc_gate_timeout=timeout), acc=_with_lin_acc(sim, burst, [4.0, 0.0, 0.0]))
    forced = np.flatnonzero(r.flag("acc_forced"))
    assert forced.size >= 1
    dt = 1.0 / SC.rate_hz
    assert 12.0 + timeout - 0.5 * dt <= t[forced[0]] <= 12.0 + timeout + 1.5 * dt
    assert not r.flag("acc_forced")[t < 12.0].any()
    tv = _tilt_var(r)
    for k in forced:
        assert r.flag("acc_used")[k]
        assert tv[k] > 10.0 * tv[k - 1], (t[k], tv[k - 1], tv[k])


def test_rejection_timer_restarts_on_every_accepted_sample(sim):
    """Every other sample disturbed for 6 s, a 0.5 s timeout: each disturbed sample is
    gated, each clean one accepted, and the rejections never add up to a forced update (a
    timer that kept counting across acceptances would force one after 0.5 s of them)."""
    t = sim.log.t_s
    window = (t >= 12.0) & (t < 18.0)
    odd = window & (np.arange(len(t)) % 2 == 0)
    r = _run(sim, matched(SC, acc_gate_timeout=0.5), acc=_with_lin_acc(sim, odd, [4.0, 0.0, 0.0]))
    assert r.flag("acc_gated")[odd].all()
    assert r.flag("acc_used")[window & ~odd].mean() > 0.99
    assert not r.flag("acc_forced").any()


# -- magnetometer -----------------------------------------------------------------------------


def test_magnetic_disturbance_is_rejected_and_the_heading_kept(sim):
    """5 s of a world-fixed 15 uT field pointing east (steel nearby: it turns the measured
    north by 38 deg and the dip by 6): every sample of it is marked disturbed and none used;
    the heading stays where the gyro keeps it; with the detectors off it turns by tens of
    degrees."""
    t = sim.log.t_s
    dist = (t >= 14.0) & (t < 19.0)
    before = (t >= 9.0) & (t < 14.0)
    mag = sim.log.mag_b.copy()
    mag[dist] += _in_body(sim, dist, np.array([15.0, 0.0, 0.0]))
    r = _run(sim, matched(SC), mag=mag)
    _, head, _ = error_angles_deg(r.q_wb, sim.q_wb)
    assert r.flag("mag_disturbed")[dist].all()
    assert not r.flag("mag_disturbed")[~dist].any()
    assert not r.flag("mag_used")[dist].any() and r.flag("mag_used")[~dist][1:].all()  # [0]: init
    assert np.abs(r.mag_dip_dev[dist]).min() > 0.05
    assert head[dist].max() < head[before].max() + 0.2
    off = _run(sim, matched(SC, mag_norm_tol=10.0, mag_dip_tol=10.0), mag=mag)
    _, head_off, _ = error_angles_deg(off.q_wb, sim.q_wb)
    assert head_off[dist].max() > 10.0


def test_turned_field_is_gated_then_forced_with_the_heading_reopened(sim):
    """From t = 12 s the field is turned 30 deg about the vertical (norm and dip unchanged,
    so the disturbance detectors cannot see it): the heading NIS gate rejects it, and after
    mag_gate_timeout of continuous rejection one sample is taken with the heading variance
    reopened (it grows instead of shrinking); the filter then follows the new field."""
    t = sim.log.t_s
    timeout = 2.0
    turned = t >= 12.0
    dip = np.radians(SC.mag_dip_deg)
    turn = quatlib.Exp(np.array([0.0, 0.0, np.radians(30.0)]))
    m_w = quatlib.rotate(turn, SC.mag_norm * np.array([0.0, np.cos(dip), -np.sin(dip)]))
    mag = sim.log.mag_b.copy()
    rng = np.random.default_rng(3)
    mag[turned] = _in_body(sim, turned, m_w) + rng.normal(0.0, SC.mag_noise, (int(turned.sum()), 3))
    r = _run(sim, matched(SC, mag_gate=7.5, mag_gate_timeout=timeout), mag=mag)
    assert not r.flag("mag_disturbed")[turned].any()
    forced = np.flatnonzero(r.flag("mag_forced"))
    assert forced.size == 1
    k = forced[0]
    dt = 1.0 / SC.rate_hz
    assert 12.0 + timeout - 0.5 * dt <= t[k] <= 12.0 + timeout + 1.5 * dt
    assert r.flag("mag_gated")[turned & (t < t[k])].all()
    assert r.mag_nis[turned & (t < t[k])].min() > 7.5
    up = quatlib.to_matrix(r.q_wb)[:, 2, :]
    head_var = np.einsum("ni,nij,nj->n", up, r.cov[:, :3, :3], up)
    assert head_var[k] > 10.0 * head_var[k - 1]
    # afterwards the heading is the turned field's: 30 deg off the truth, and used
    _, head, _ = error_angles_deg(r.q_wb, sim.q_wb)
    assert abs(head[-1] - 30.0) < 1.0
    assert r.flag("mag_used")[t > t[k] + 1.0].mean() > 0.99


def test_a_new_stable_field_becomes_the_reference(sim):
    """From t = 12 s the field is 30 % stronger for good (the sensor moved to another
    place, same direction): it is marked disturbed for mag_newref_time, then taken as the new
    reference once, and from then on used again."""
    t = sim.log.t_s
    newref_time = 5.0
    new = t >= 12.0
    mag = sim.log.mag_b.copy()
    mag[new] *= 1.3
    r = _run(sim, matched(SC, mag_newref_time=newref_time), mag=mag)
    k = np.flatnonzero(r.flag("mag_newref"))
    assert k.size == 1
    dt = 1.0 / SC.rate_hz
    assert 12.0 + newref_time - dt <= t[k[0]] <= 12.0 + newref_time + 2 * dt
    assert r.flag("mag_disturbed")[new & (t < t[k[0]])].all()
    after = t > t[k[0]]
    assert r.flag("mag_used")[after].all() and not r.flag("mag_disturbed")[after].any()
    np.testing.assert_allclose(r.mag_norm_dev[after], 0.0, atol=0.05)  # against the new reference


# -- zero-rate update ---------------------------------------------------------------------------


def test_zero_rate_update_is_consistent_at_rest():
    """At rest the zero-rate update averages zru_period of gyro samples into one measurement
    whose variance is zru_noise^2 / n. The bias about world up (the one only the zero-rate
    update observes in 6D) must then be as uncertain as the filter says: its NEES (1 dof),
    averaged over 10 runs, inside the two-sided 95 % chi-square interval, and the time-average
    too. A variance not divided by n makes the filter n times too unsure of it (NEES ~ 0.2)."""
    runs = 10
    nees = []
    for seed in range(runs):
        sc = SimConfig(duration_s=30.0, rate_hz=100.0, seed=seed, rest_start_s=30.0, rest_end_s=0.0)
        sim = simulate(sc)
        cfg = matched(sc, use_mag=False, acc_gate=0.0)
        r = run_filter(sim.log, cfg, store_cov=True)
        assert r.flag("rest").mean() > 0.9 and r.flag("zru_used").sum() > 200
        sel = sim.log.t_s > 5.0
        up = quatlib.to_matrix(r.q_wb)[:, 2, :]
        e = np.einsum("ni,ni->n", sim.bias - r.bias, up)[sel]
        var = np.einsum("ni,nij,nj->n", up, r.cov[:, 3:, 3:], up)[sel]
        nees.append(e * e / var)
    a = np.mean(nees, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs) / runs
    assert lo < a.mean() < hi, f"time-averaged NEES {a.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert np.mean((a > lo) & (a < hi)) > 0.9
