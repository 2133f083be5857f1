"""Steps that dropped samples (a recorder losing a stretch of the log): the attitude's
uncertainty grows by what the trapezoid over the stretch can have missed
(esekf.kernel.predict), so the filter's stated covariance covers the error it made across
the stretch, without being far wider than it, and the
accelerometer puts the tilt right within seconds; regular, jittered stamps and a recorder
that changes its rate are not taken for dropped samples.

Truth is the simulator's (its recorder drops a stretch of true samples; the log keeps the
stamps of the rest).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from test_filter_consistency import matched

import quatlib
from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.kernel import layout as L
from esekf.kernel.predict import GAP_RATE
from esekf.metrics import error_angles_deg
from esekf.run import run_arrays
from esekf.simulate import SimConfig, simulate

# fast, hand-held motion at 200 Hz; DROP_S of it at DROP_AT_S is lost
MOVING = SimConfig(duration_s=20.0, rate_hz=200.0, rest_start_s=2.0, rest_end_s=0.0, max_rate=4.0,
                   rate_bandwidth_hz=1.0)  # fmt: skip
DROP_AT_S, DROP_S = 12.0, 0.3
RUNS = 12


def _dropped(sim, cfg: FilterConfig, blind_after: bool = False, **kw):
    """The filter over the simulated log less DROP_S of samples from DROP_AT_S, the truth of
    the samples it got and the index k of the first one after the stretch. blind_after: its
    accelerometer and magnetometer samples at k are NaN (skipped), so that row k holds the
    prediction across the stretch."""
    log = sim.log
    t = log.t_s
    keep = ~((t >= DROP_AT_S) & (t < DROP_AT_S + DROP_S))
    k = int(np.searchsorted(t[keep], DROP_AT_S))
    acc, mag = log.acc_b[keep], log.mag_b[keep]
    if blind_after:
        acc, mag = acc.copy(), mag.copy()
        acc[k] = mag[k] = np.nan
    m = (mag, log.mag_new[keep]) if cfg.use_mag else (None, None)
    r = run_arrays(log.t_ns[keep], log.gyr_b[keep], acc, *m, cfg, **kw)
    return r, sim.q_wb[keep], k


def test_the_covariance_covers_the_rotation_the_dropped_samples_took():
    """NEES of the attitude predicted across the stretch, over RUNS logs: within the
    chi-square bound of 3 RUNS degrees of freedom (9D, so that the heading is known up to
    the stretch; the filter's noise model is the simulator's, so that only the missing
    samples can make it over-confident)."""
    nees = []
    for seed in range(RUNS):
        sc = replace(MOVING, seed=seed)
        r, q_true, k = _dropped(simulate(sc), matched(sc), blind_after=True, store_cov=True)
        assert r.flag("acc_bad")[k] and not r.flag("acc_used")[k]
        e = quatlib.Log(quatlib.product(quatlib.conjugate(r.q_wb[k]), q_true[k]))
        nees.append(float(e @ np.linalg.solve(r.cov[k, :3, :3], e)))
    assert np.mean(nees) < chi2.ppf(0.999, 3 * RUNS) / RUNS, nees


def test_over_a_slow_turn_the_covariance_is_not_far_wider_than_the_error():
    """The same stretch lost in a slow turn (1.2 rad/s at most, 0.35 Hz): the trapezoid
    then errs by a few degrees, and the variance added for the stretch follows the angular
    accelerations seen before it. The NEES must stay above a quarter of the chi-square lower
    bound (the std at most about twice too wide); a fixed rate uncertainty of 1 rad/s over
    the stretch (17 deg) would put it near 0.1."""
    slow = replace(MOVING, max_rate=1.2, rate_bandwidth_hz=0.35)
    nees = []
    for seed in range(RUNS):
        sc = replace(slow, seed=seed)
        r, q_true, k = _dropped(simulate(sc), matched(sc), blind_after=True, store_cov=True)
        e = quatlib.Log(quatlib.product(quatlib.conjugate(r.q_wb[k]), q_true[k]))
        nees.append(float(e @ np.linalg.solve(r.cov[k, :3, :3], e)))
    lo, hi = chi2.ppf([0.001, 0.999], 3 * RUNS) / RUNS
    assert lo / 4.0 < np.mean(nees) < hi, (np.mean(nees), nees)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_tilt_is_right_again_within_seconds_of_the_dropped_stretch(seed):
    """With the defaults: the inclination error 2-5 s after the stretch is back within 1.5 deg
    (the accelerometer's correction, once the filter knows it is unsure)."""
    r, q_true, k = _dropped(simulate(replace(MOVING, seed=seed)), FilterConfig(use_mag=False))
    t = r.t_s
    after = (t > t[k] + 2.0) & (t < t[k] + 5.0)
    incl = error_angles_deg(r.q_wb, q_true)[2]
    assert np.sqrt(np.mean(incl[after] ** 2)) < 1.5


def _nominal_after(t_ns: np.ndarray, gyr: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """The filter's nominal period after each sample, stepped through the step API."""
    f = Eskf(FilterConfig(use_mag=False))
    out = np.empty(t_ns.shape[0])
    for i in range(t_ns.shape[0]):
        f.step((t_ns[i] - t_ns[i - 1]) * 1e-9 if i else 0.0, gyr[i], acc[i], None)
        out[i] = f._aux[L.A_DT_NOM]
    return out


def test_jittered_stamps_and_a_change_of_rate_are_not_dropped_samples():
    log = simulate(SimConfig(duration_s=20.0, rate_hz=200.0, stamp_jitter_s=0.1 / 200.0, seed=4)).log
    tn = _nominal_after(log.t_ns, log.gyr_b, log.acc_b)
    # stamps jittered by a tenth of the period: the nominal period stays the recorder's
    np.testing.assert_allclose(tn[200:], 1.0 / 200.0, rtol=0.02)
    log = simulate(SimConfig(duration_s=20.0, rate_hz=200.0, seed=4)).log
    # the same samples, the second half recorded at half the rate: followed within seconds
    half = log.t_ns.shape[0] // 2
    keep = np.r_[np.arange(half), np.arange(half, log.t_ns.shape[0], 2)]
    tn2 = _nominal_after(log.t_ns[keep], log.gyr_b[keep], log.acc_b[keep])
    t2 = (log.t_ns[keep] - log.t_ns[0]) * 1e-9
    np.testing.assert_allclose(tn2[t2 > t2[half] + 5.0], 1.0 / 100.0, rtol=0.02)


def _low_pass_after_a_lost_stretch(rate_of_t, lost_s: float) -> np.ndarray:
    """The accelerometer's low-pass (body frame, its output stage) after the first sample
    that follows lost_s of samples no gyro sample covered, at 200 Hz, 6D. Gravity lies along
    body z throughout (the turn is about z) and only that first sample holds a linear
    acceleration of 3 m/s^2 along body x."""
    f = Eskf(FilterConfig(use_mag=False))
    dt = 1.0 / 200.0
    g = np.array([0.0, 0.0, 9.81])
    for i in range(2000):
        f.step(dt if i else 0.0, rate_of_t(i * dt), g, None)
    t = 2000 * dt + lost_s
    f.step(dt + lost_s, rate_of_t(t), g + np.array([3.0, 0.0, 0.0]), None)
    return f._aux[L.A_ALPI2 : L.A_ALPI2 + 3].copy()


def test_after_a_stretch_lost_in_a_steady_turn_the_low_pass_keeps_its_average():
    """A constant rate: the trapezoid across the stretch is exact and the angular
    accelerations seen before it are nil, so the low-pass, turned across it, is as good as
    before; the raw sample after the stretch gets no more than its usual weight (the
    two-stage low-pass's first step moves the output by far less than a tenth of it)."""
    lp = _low_pass_after_a_lost_stretch(lambda t: np.array([0.0, 0.0, 0.5]), 0.3)
    assert abs(lp[0]) < 0.1, lp
    np.testing.assert_allclose(lp[2], 9.81, atol=0.01)


def test_after_a_stretch_lost_in_fast_changing_turns_or_a_gap_the_low_pass_restarts():
    """The rate swinging by 4 rad/s at 2 Hz: the guessed turn across 0.3 s is poor, and the
    low-pass takes nearly all of the raw sample (at least nine tenths of its acceleration).
    Across a gap longer than max_dt the attitude is kept, not turned, and taken as unsure by
    GAP_RATE over the gap: the raw sample's weight is that variance's share, g^2 v / (g^2 v +
    acc_noise^2), and the sample stands for no time of its own beyond it."""
    swing = lambda t: np.array([4.0 * np.sin(2 * np.pi * 2.0 * t), 0.0, 0.0])  # noqa: E731
    lp = _low_pass_after_a_lost_stretch(swing, 0.3)
    assert lp[0] > 2.7, lp
    lp = _low_pass_after_a_lost_stretch(lambda t: np.array([0.0, 0.0, 0.5]), 0.6)
    v = (GAP_RATE * (0.6 + 1.0 / 200.0)) ** 2 * 9.81**2
    w = v / (v + FilterConfig().acc_noise ** 2)
    np.testing.assert_allclose(lp, [3.0 * w, 0.0, 9.81], rtol=1e-9)


# slow hand-held motion, one linear acceleration of 4 m/s^2 (0.4 g) for 2 s
ACCELERATED = SimConfig(duration_s=30.0, rate_hz=200.0, rest_start_s=2.0, rest_end_s=0.0, max_rate=1.2,
                        rate_bandwidth_hz=0.35, lin_acc_episodes=1, lin_acc_amplitude=4.0)  # fmt: skip


STILL_TAKEN_FOR_TILT = pytest.mark.xfail(
    strict=True,
    reason="known defect: after the stretch the filter, rightly unsure of its tilt, takes the "
    "acceleration its low-pass already held before the stretch for tilt, 3-8 deg over the next "
    "second; see docs/benchmarks.md",
)


@pytest.mark.parametrize(
    "seed", [pytest.param(0, marks=STILL_TAKEN_FOR_TILT), pytest.param(1, marks=STILL_TAKEN_FOR_TILT), 2,
             pytest.param(3, marks=STILL_TAKEN_FOR_TILT)],
)  # fmt: skip
def test_a_stretch_dropped_during_a_linear_acceleration_leaves_the_tilt_alone(seed):
    """DROP_S of samples lost while the body accelerates hardest. The step across them
    integrates the trapezoid of its two samples, which over a slow turn errs by 1-2 deg; the
    one raw sample after the stretch holds the acceleration, a tilt of atan(4 / 9.81) = 22
    deg, and the low-pass, turned across the stretch by that good guess, takes little of it.
    6D, with the defaults: over the second after the stretch the inclination error must stay
    within 3 deg of the same filter's on the whole log."""
    sim = simulate(replace(ACCELERATED, seed=seed))
    t = sim.log.t_s
    peak = float(t[np.argmax(np.linalg.norm(sim.lin_acc_w, axis=1))])
    keep = ~((t >= peak - DROP_S / 2) & (t < peak + DROP_S / 2))
    k = int(np.argmax(~keep))  # the first sample lost: the kept rows from t[k] on follow the stretch
    cfg = FilterConfig(use_mag=False)
    log = sim.log
    whole = run_arrays(log.t_ns, log.gyr_b, log.acc_b, None, None, cfg)
    cut = run_arrays(log.t_ns[keep], log.gyr_b[keep], log.acc_b[keep], None, None, cfg)
    after = (t[keep] >= t[k]) & (t[keep] < t[k] + 1.0)
    incl_cut = error_angles_deg(cut.q_wb, sim.q_wb[keep])[2][after]
    sel = (t >= t[k]) & (t < t[k] + 1.0)
    incl_whole = error_angles_deg(whole.q_wb, sim.q_wb)[2][sel]
    assert incl_cut.max() < incl_whole.max() + 3.0, (incl_cut.max(), incl_whole.max())
