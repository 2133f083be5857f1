"""The accelerometer noise learned in the filter (esekf.kernel.adapt), on the simulator.

Truth: the simulator's white accelerometer noise of std sigma (m/s^2) per axis makes the
measured gravity direction's tangent components noisy with variance (sigma / g)^2 each.
Bounds: an exponentially weighted mean with weight a per sample over N >> 1/a samples of
the mean of two squared Gaussians (variance 1 in units of the true variance) has a relative
std of sqrt(a / (2 - a)); the NIS of 2 dof, averaged over n updates, lies in
chi2(2 n) / n with the stated probability.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from step_api import step_attitudes

import quatlib
from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.kernel import layout
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate

RATE = 100.0
TAU = 20.0  # s, the estimate's time constant in these tests
SKIP_S = 10.0


def adapted(sc: SimConfig, **kw) -> FilterConfig:
    """White-noise matched filter (as test_filter_consistency's) whose accelerometer noise is
    left to be learned: a floor a tenth of the true std (1 % of its variance), raw samples, no
    gate, scale 1 (white noise is uncorrelated)."""
    base = dict(
        gyr_noise=sc.gyr_noise, gyr_rate_noise=0.0, gyr_bias_rw=sc.gyr_bias_rw,
        init_bias_sigma=sc.gyr_bias0_sigma, acc_bias_gain=1.0, mag_bias_gain=1.0,
        acc_noise=0.1 * sc.acc_noise, acc_lp_tau=0.0, acc_inflation=0.0, acc_gate=0.0, mag_gate=0.0,
        mag_noise=sc.mag_noise / sc.mag_norm, gravity=sc.gravity,
        zru_noise=sc.gyr_noise * np.sqrt(sc.rate_hz), acc_adapt_tau=TAU, acc_noise_time=0.0,
    )  # fmt: skip
    return FilterConfig(**{**base, **kw})


def estimates(log, cfg: FilterConfig, acc=None) -> np.ndarray:
    """The learned per-component direction variance after each sample (step API)."""
    f = Eskf(cfg)
    acc = log.acc_b if acc is None else acc
    out = np.empty(len(log))
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, log.gyr_b[i], acc[i], log.mag_b[i] if log.mag_new[i] else None)
        out[i] = f._aux[layout.A_ACC_EST]
    return out


def tilt_nees(sim, r, idx) -> float:
    """Mean NEES of the tilt (2 dof: the angle between the estimated and the true up, against
    the tilt covariance), as test_filter_consistency's 6D check."""
    up_est = quatlib.to_matrix(r.q_wb)[:, 2, :]
    t = np.cross(up_est, quatlib.to_matrix(sim.q_wb)[:, 2, :])
    vals = []
    for k in idx:
        u = up_est[k]
        a = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        B = np.stack([a, np.cross(u, a)], axis=1)
        v = B.T @ t[k]
        vals.append(v @ np.linalg.solve(B.T @ r.cov[k, :3, :3] @ B, v))
    return float(np.mean(vals))


@pytest.mark.parametrize("sigma", [0.05, 0.5])  # a quiet (tactical) and a noisy (phone) accelerometer
def test_estimate_converges_to_the_true_noise(sigma):
    sc = SimConfig(duration_s=60.0, rate_hz=RATE, acc_noise=sigma, seed=3)
    sim = simulate(sc)
    est = estimates(sim.log, adapted(sc))
    truth = (sigma / sc.gravity) ** 2
    a = 1.0 / (TAU * RATE)
    rel_sd = np.sqrt(a / (2.0 - a))
    # 4 sigma of the estimator's own spread, plus the clip's residual bias (below 1 %)
    assert abs(est[-1] / truth - 1.0) < 4.0 * rel_sd + 0.01, (est[-1] / truth, rel_sd)


@pytest.mark.parametrize("sigma", [0.05, 0.5])
def test_learned_noise_keeps_nis_and_nees_consistent(sigma):
    """With the noise learned, the accelerometer's NIS averages its 2 dof (from a floor 100x
    below the noise's variance) and the tilt error matches the tilt covariance (from a floor
    4x below: from further below, the first seconds' overconfident updates leave a tilt and
    bias error that P does not cover for tens of seconds)."""
    nis, nees = [], []
    runs = 4
    for seed in range(runs):
        sc = SimConfig(duration_s=40.0, rate_hz=RATE, acc_noise=sigma, seed=seed)
        sim = simulate(sc)
        r = run_filter(sim.log, adapted(sc, use_mag=False), store_cov=True)
        sel = sim.log.t_s > SKIP_S
        nis.append(r.acc_nis[r.flag("acc_used") & sel])
        r = run_filter(sim.log, adapted(sc, use_mag=False, acc_noise=0.5 * sigma), store_cov=True)
        nees.append(tilt_nees(sim, r, np.flatnonzero(sel)[::5]))
    v = np.concatenate(nis)
    lo, hi = chi2.ppf([0.005, 0.995], 2 * v.size) / v.size
    assert lo < v.mean() < hi, f"mean accelerometer NIS {v.mean():.3f} outside [{lo:.3f}, {hi:.3f}]"
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    assert lo < np.mean(nees) < hi, f"tilt NEES {np.mean(nees):.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_without_learning_the_same_floor_is_inconsistent():
    """The same too-small acc_noise without the adaptation: the NIS is far above 2 (this is
    what the learned noise corrects)."""
    sc = SimConfig(duration_s=40.0, rate_hz=RATE, acc_noise=0.5, seed=0)
    sim = simulate(sc)
    r = run_filter(sim.log, adapted(sc, acc_adapt_tau=0.0))
    sel = sim.log.t_s > SKIP_S
    assert r.acc_nis[r.flag("acc_used") & sel].mean() > 20.0


def test_a_knock_does_not_blow_the_estimate_up():
    """A 2 s burst of 30 m/s^2 shaking (about 10^6 times the noise's variance) on a quiet
    sensor: each update's contribution is clipped at ADAPT_CLIP times its predicted variance,
    so over T seconds the estimate grows at most by exp((clip - 1) T / tau) (1.35 here)."""
    sc = SimConfig(duration_s=50.0, rate_hz=RATE, acc_noise=0.02, seed=5)
    sim = simulate(sc)
    acc = sim.log.acc_b.copy()
    t = sim.log.t_s
    burst = (t >= 40.0) & (t < 42.0)
    rng = np.random.default_rng(1)
    acc[burst] += rng.normal(0.0, 30.0, (burst.sum(), 3))
    cfg = adapted(sc, acc_gate=13.8)  # the gate rejects the burst; the estimate still sees it
    est = estimates(sim.log, cfg, acc)
    before = est[np.flatnonzero(t < 40.0)[-1]]
    after = est[np.flatnonzero(burst)[-1]]
    assert after < before * np.exp(3.0 * 2.0 / TAU) * 1.05, (before, after)
    assert after > before  # it saw the burst: the bound is the clip's, not a frozen estimate


def test_step_api_matches_the_whole_log_run_with_learning():
    sc = SimConfig(duration_s=20.0, rate_hz=RATE, acc_noise=0.3, seed=2)
    sim = simulate(sc)
    cfg = replace(FilterConfig(), acc_adapt_tau=TAU)
    whole = run_filter(sim.log, cfg)
    np.testing.assert_array_equal(step_attitudes(sim.log, cfg), whole.q_wb)


def _updates_per_s(r, log) -> float:
    n = np.count_nonzero(r.flag("acc_used") | r.flag("acc_gated"))
    return n / (log.t_s[-1] - log.t_s[0])


@pytest.mark.parametrize(("rate_hz", "jitter_s", "expected_hz"), [
    (1000.0, 0.0, 100.0),  # capped at acc_rate
    (100.0, 2e-4, 100.0),  # intervals straddling 10 ms: still every sample
    (50.0, 0.0, 50.0),  # slower than the cap: every sample
])  # fmt: skip
def test_accelerometer_updates_at_acc_rate(rate_hz, jitter_s, expected_hz):
    sim = simulate(SimConfig(duration_s=20.0, rate_hz=rate_hz, stamp_jitter_s=jitter_s, seed=4))
    r = run_filter(sim.log, FilterConfig(acc_rate=100.0, use_mag=False))
    # the sample count over the log's span, less the initialising sample, within 2 %
    assert abs(_updates_per_s(r, sim.log) / expected_hz - 1.0) < 0.02, _updates_per_s(r, sim.log)
