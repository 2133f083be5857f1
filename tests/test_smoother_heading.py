"""The smoothed heading: the forward filter's slow part, the smoother's fast part
(esekf.smoother_heading). On real BROAD data and the bundled sample the default smoother
is no worse than the forward filter in total, heading and inclination; on the simulator
with an uncalibrated magnetometer no worse on average; the blend itself against an
independent implementation."""

from __future__ import annotations

import numpy as np
import pytest

import quatlib
from esekf.config import FilterConfig, load_config
from esekf.metrics import score
from esekf.paths import sample_log
from esekf.readers import read_log
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.smoother import smooth
from esekf.smoother_heading import heading_correction, lowpass_both_ways, with_forward_heading


def _no_worse(log, config, six_d=False):
    gt, mask = log.truth_at_samples(), log.score_mask
    f = score(run_filter(log, config).q_wb, gt, mask, six_d=six_d)
    s = score(smooth(log, config).q_wb, gt, mask, six_d=six_d)
    for what in ("total", "heading", "inclination"):
        assert getattr(s, what) <= getattr(f, what), (what, f, s)
    return f, s


@pytest.mark.parametrize("profile", [None, "broad"])
def test_smoother_never_loses_to_the_filter_on_the_sample(profile):
    """Issue 13 item 6: the first thing a user tries. The sample's field points degrees off
    the ground truth's north in motion and close to it at rest; the smoother's heading
    followed that field over the whole log (3.30 against the filter's 2.63 deg total)."""
    config = FilterConfig() if profile is None else load_config(profile)
    _no_worse(read_log(sample_log()), config)


@pytest.mark.parametrize("profile", [None, "broad"])
def test_smoother_never_loses_to_the_filter_on_broad_trial_01(broad_dir, profile):
    log = read_log(broad_dir / "01_undisturbed_slow_rotation_A.mat")
    config = FilterConfig() if profile is None else load_config(profile)
    _no_worse(log, config)
    _no_worse(log, config.with_overrides(use_mag=False), six_d=True)


def test_smoother_no_worse_on_average_with_an_uncalibrated_magnetometer():
    """The simulator's truth north is the field's own: soft iron makes the measured field's
    heading depend on the orientation, and the gyro has scale errors. Over several seeds the
    default smoother's mean total and inclination are no worse than the filter's. Its
    heading's slow part is the filter's, so its mean heading error stays within a tenth of
    the filter's (here the field's average over all orientations is north, and the RTS
    heading, heading_tau=None, would be better: esekf.smoother_heading says why the default
    does not follow it)."""
    f_all, s_all = [], []
    for seed in range(4):
        sim = simulate(
            SimConfig(
                duration_s=60.0, rate_hz=100.0, seed=seed, rest_start_s=10.0, rest_end_s=10.0,
                mag_soft_iron=(0.06, -0.04, 0.03, 0.03, -0.02, 0.03), gyr_scale_error=(0.003, -0.002, 0.004),
            )
        )  # fmt: skip
        f = score(run_filter(sim.log).q_wb, sim.q_wb, sim.moving)
        s = score(smooth(sim.log).q_wb, sim.q_wb, sim.moving)
        f_all.append((f.total, f.heading, f.inclination))
        s_all.append((s.total, s.heading, s.inclination))
    f_mean, s_mean = np.mean(f_all, axis=0), np.mean(s_all, axis=0)
    assert s_mean[0] <= f_mean[0] and s_mean[2] <= f_mean[2], (f_mean, s_mean)
    assert s_mean[1] <= 1.1 * f_mean[1], (f_mean, s_mean)


def _lowpass_loop(x, a):
    y = np.array(x, dtype=np.float64)
    for i in range(1, len(y)):
        y[i] = y[i - 1] + a * (y[i] - y[i - 1])
    for i in range(len(y) - 2, -1, -1):
        y[i] = y[i + 1] + a * (y[i] - y[i + 1])
    return y


def test_lowpass_both_ways_is_the_two_recursions():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=500))
    for a in (0.01, 0.3, 1.0):
        np.testing.assert_allclose(lowpass_both_ways(x, a), _lowpass_loop(x, a), rtol=0, atol=1e-9)
    const = np.full(50, 2.5)
    np.testing.assert_allclose(lowpass_both_ways(const, 0.05), const, atol=1e-12)  # no transient


def test_with_forward_heading_keeps_the_fast_part_and_the_inclination():
    """q_s = Rz(delta) q_f with delta a slow ramp plus a fast wiggle: tau = 0 gives back
    q_f's heading exactly; a tau between the two time scales keeps the wiggle and removes
    most of the ramp; the inclination (where world up lies in the body) never moves."""
    rng = np.random.default_rng(1)
    n = 6000
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000  # 100 Hz
    t = t_ns * 1e-9
    q_f = quatlib.normalize(rng.normal(size=(n, 4)))
    slow = 0.05 * t / t[-1]
    fast = 0.01 * np.sin(2 * np.pi * 2.0 * t)  # 2 Hz
    delta = slow + fast
    rz = np.stack([np.cos(delta / 2), 0 * delta, 0 * delta, np.sin(delta / 2)], axis=1)
    q_s = quatlib.product(rz, q_f)
    np.testing.assert_allclose(heading_correction(q_s, q_f), delta, atol=1e-12)
    up = np.array([0.0, 0.0, 1.0])

    def body_up(q):
        return quatlib.rotate(quatlib.conjugate(q), up)

    back = with_forward_heading(q_s, heading_correction(q_s, q_f), t_ns, 0.0)
    assert np.abs(heading_correction(back, q_f)).max() < 1e-12
    np.testing.assert_allclose(body_up(back), body_up(q_s), atol=1e-12)
    out = with_forward_heading(q_s, heading_correction(q_s, q_f), t_ns, 5.0)
    left = heading_correction(out, q_f)
    np.testing.assert_allclose(body_up(out), body_up(q_s), atol=1e-12)
    mid = slice(n // 4, 3 * n // 4)  # away from the ends, where a ramp's low-pass lags
    assert np.abs(left[mid] - fast[mid]).max() < 0.1 * np.abs(fast).max() + 0.02 * slow.max()
    assert np.abs(left[mid]).max() < 0.5 * slow.max()


def test_heading_variance_is_the_world_vertical_component():
    """A local (body-frame) attitude covariance turned into the world frame with scipy's
    rotation matrix gives the same heading variance as the global form's third axis; and the
    heading of attitudes drawn from that covariance spreads by it (20000 draws: the sample
    variance is within 5 %, about 7 of its standard errors)."""
    from scipy.spatial.transform import Rotation

    from esekf.smoother_heading import heading_variance

    rng = np.random.default_rng(5)
    n = 50
    q = quatlib.normalize(rng.normal(size=(n, 4)))
    L = rng.normal(size=(n, 6, 6)) * 0.01
    P = L @ np.transpose(L, (0, 2, 1)) + 1e-6 * np.eye(6)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy is scalar-last
    P_w = P.copy()
    P_w[:, 0:3, 0:3] = R @ P[:, 0:3, 0:3] @ np.transpose(R, (0, 2, 1))
    np.testing.assert_allclose(heading_variance(q, P, False), heading_variance(q, P_w, True), rtol=1e-10)
    k = 20000
    draws = rng.multivariate_normal(np.zeros(3), P[0, 0:3, 0:3], size=k)
    q_pert = Rotation.from_quat(np.tile(q[0, [1, 2, 3, 0]], (k, 1))) * Rotation.from_rotvec(draws)
    q_pert = q_pert.as_quat()[:, [3, 0, 1, 2]]
    spread = np.var(heading_correction(q_pert, np.tile(q[0], (k, 1))))
    assert abs(spread / heading_variance(q[:1], P[:1], False)[0] - 1.0) < 0.05


def test_forward_weight_discounts_only_a_grown_variance():
    """The prior's large variance at the start keeps weight 1; an episode over which the
    variance grows tenfold above its typical value gets weight 1/10 at its peak."""
    from esekf.smoother_heading import forward_weight

    typical = 1e-4
    v = np.full(1000, typical)
    v[:50] = np.geomspace(1.0, typical, 50)  # the start: the prior coming down
    v[500:600] = typical * np.concatenate([np.linspace(1, 10, 50), np.linspace(10, 1, 50)])
    w = forward_weight(v)
    assert np.all(w[:50] == 1.0)
    assert np.all(w[100:500] == 1.0) and np.all(w[600:] == 1.0)
    assert w[549] == pytest.approx(0.1, rel=0.02)
    assert np.all(w[500:600] <= 1.0) and np.all(w[500:600] > 0.0)
    np.testing.assert_array_equal(forward_weight(np.full(10, np.nan)), np.ones(10))


def test_smoother_bridges_a_refused_magnetometer_on_broad(broad_dir, monkeypatch):
    """BROAD trial 32 has a magnet attached to the sensor for much of the trial: the forward
    filter refuses the field and coasts on the gyro, its heading variance growing. There the
    forward filter's slow heading is worth less, and the smoothed heading leans on the
    smoother, which has the field from both sides: it beats the blend that keeps the forward
    heading's slow part regardless (weight 1) by a fifth or more."""
    import esekf.smoother as smoother_mod

    log = read_log(broad_dir / "32_disturbed_attached_magnet_1cm.mat")
    gt, mask = log.truth_at_samples(), log.score_mask
    weighted = score(smooth(log).q_wb, gt, mask)
    monkeypatch.setattr(smoother_mod, "forward_weight", lambda v: np.ones(len(v)))
    unweighted = score(smooth(log).q_wb, gt, mask)
    assert weighted.heading < 0.8 * unweighted.heading, (weighted, unweighted)


def test_with_forward_heading_in_blocks_and_in_place(monkeypatch):
    """Block by block (here 7 samples a block) and written into q itself, the result is the
    whole-array one."""
    import esekf.smoother_heading as sh

    rng = np.random.default_rng(2)
    n = 100
    q = quatlib.normalize(rng.normal(size=(n, 4)))
    delta = 0.1 * np.cumsum(rng.normal(size=n))
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    whole = sh.with_forward_heading(q, delta, t_ns, 0.2)
    monkeypatch.setattr(sh, "_BLOCK", 7)
    q2 = q.copy()
    assert sh.with_forward_heading(q2, delta, t_ns, 0.2, out=q2) is q2
    np.testing.assert_array_equal(q2, whole)
