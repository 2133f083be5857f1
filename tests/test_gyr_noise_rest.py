"""The gyro's white noise measured at rest (gyr_noise_at_rest, esekf.kernel.adapt), on the
simulator.

Truth: the simulator's gyro noise is white with density N (per-sample std N / sqrt(dt)). At
rest, the spread of n samples about their block's mean is N^2 / dt * chi2(n - 1) per axis,
so the pooled density^2 over D degrees of freedom has a relative std of sqrt(2 / D) (its
square root half that). NEES bound: the tilt NEES (2 dof) averaged over M runs inside the
two-sided 95 % interval of chi2(2 M) / M.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2
from test_acc_adapt import tilt_nees
from test_filter_consistency import matched

from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.kernel import layout
from esekf.kernel.adapt import GYR_NOISE_MIN_DOF
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate


def learned(log, cfg: FilterConfig, gyr=None) -> tuple[np.ndarray, float]:
    """The density the process noise used after each sample (step API), and the degrees of
    freedom behind the final one."""
    f = Eskf(cfg)
    gyr = log.gyr_b if gyr is None else gyr
    out = np.empty(len(log))
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, gyr[i], log.acc_b[i], None)
        a = f._aux
        out[i] = np.sqrt(a[layout.A_GN_SS] / a[layout.A_GN_DOF]) if a[layout.A_GN_DOF] else np.nan
    return out, float(f._aux[layout.A_GN_DOF])


# a tactical gyro at 1 kHz (170x below the default gyr_noise) and a consumer one at 100 Hz (a
# noisier one rarely holds still within rest_gyr long enough to be seen at rest)
@pytest.mark.parametrize("density, rate", [(3e-6, 1000.0), (3e-4, 100.0)])
def test_measured_density_converges_to_the_true_noise(density, rate):
    sc = SimConfig(duration_s=20.0, rate_hz=rate, gyr_noise=density, seed=4)
    sim = simulate(sc)
    est, dof = learned(sim.log, FilterConfig(use_mag=False, gyr_noise_at_rest=True))
    assert dof >= 4 * GYR_NOISE_MIN_DOF  # both rests (start and end) were measured
    rel_sd = 0.5 * np.sqrt(2.0 / dof)
    assert abs(est[-1] / density - 1.0) < 4.0 * rel_sd, (est[-1] / density, rel_sd)


def test_slow_turn_at_rest_does_not_read_as_noise():
    """A constant 0.05 rad/s turn (below rest_max_rate: the rest detector takes it as rest)
    about a sensor otherwise at rest: the block means take the rate, so the measured noise
    stays the gyro's, not the turn's (about the first sample of each block the turn alone
    would read as 0.05 * 0.1 s / sqrt(12) / sqrt(dt) = 1.4e-2 rad/s per sample: 25x the noise)."""
    sc = SimConfig(duration_s=20.0, rate_hz=100.0, gyr_noise=2e-4, seed=6)
    sim = simulate(sc)
    gyr = sim.log.gyr_b.copy()
    t = sim.log.t_s
    still = t < 4.5  # inside the first rest: the true rate there is zero
    gyr[still, 2] += 0.05  # the filter sees a slow turn that the rest detector accepts
    est, dof = learned(sim.log, FilterConfig(use_mag=False, gyr_noise_at_rest=True), gyr)
    at = np.flatnonzero(still)[-1]
    assert np.isfinite(est[at])
    rel_sd = 0.5 * np.sqrt(2.0 / dof)
    assert abs(est[at] / 2e-4 - 1.0) < 4.0 * 0.5 * np.sqrt(2.0 / GYR_NOISE_MIN_DOF), est[at]
    assert abs(est[-1] / 2e-4 - 1.0) < 4.0 * rel_sd, est[-1]


def test_a_burst_at_rest_ends_the_rest_and_is_not_measured():
    """A 0.5 s shake of 1 rad/s in the middle of the final rest: the rest detector ends the
    rest, so the block in progress is dropped and the measured noise stays within its bound
    (taken in, the shake's variance would be 10^4 times the gyro's)."""
    sc = SimConfig(duration_s=25.0, rate_hz=200.0, gyr_noise=2e-4, seed=7)
    sim = simulate(sc)
    gyr = sim.log.gyr_b.copy()
    t = sim.log.t_s
    burst = (t >= 22.0) & (t < 22.5)
    gyr[burst] += np.random.default_rng(2).normal(0.0, 1.0, (burst.sum(), 3))
    est, dof = learned(sim.log, FilterConfig(use_mag=False, gyr_noise_at_rest=True), gyr)
    assert np.all(np.isfinite(est[t > 5.0]))
    assert abs(est[-1] / 2e-4 - 1.0) < 4.0 * 0.5 * np.sqrt(2.0 / dof), est[-1]


RUNS = 6
SKIP_S = 10.0


def tilt_anees(prior: float, at_rest: bool) -> float:
    """Mean tilt NEES (2 dof) over RUNS runs of a white-noise matched filter (as
    test_filter_consistency's) whose gyr_noise is the prior."""
    out = []
    for seed in range(RUNS):
        sc = SimConfig(duration_s=40.0, rate_hz=100.0, gyr_noise=5e-4, seed=seed)
        sim = simulate(sc)
        cfg = matched(sc, use_mag=False, gyr_noise_at_rest=at_rest).with_overrides(gyr_noise=prior)
        r = run_filter(sim.log, cfg, store_cov=True)
        out.append(tilt_nees(sim, r, np.flatnonzero(sim.log.t_s > SKIP_S)[::5]))
    return float(np.mean(out))


def test_measured_noise_keeps_nees_consistent_from_a_wrong_prior():
    """gyr_noise a twentieth of the simulator's: measured at rest, the tilt error matches the
    tilt covariance; with gyr_noise alone the filter is far too confident."""
    lo, hi = chi2.ppf([0.025, 0.975], 2 * RUNS) / RUNS
    m = tilt_anees(5e-4 / 20, True)
    assert lo < m < hi, f"tilt ANEES {m:.2f} outside [{lo:.2f}, {hi:.2f}]"
    m = tilt_anees(5e-4 / 20, False)
    assert m > hi, f"tilt ANEES {m:.2f} without the measurement: expected above {hi:.2f}"


def test_off_the_filter_is_the_one_without_it():
    sc = SimConfig(duration_s=20.0, rate_hz=100.0, gyr_noise=3e-4, seed=1)
    sim = simulate(sc)
    base = FilterConfig(use_mag=False, gyr_noise_at_rest=False)
    a = run_filter(sim.log, base)
    b = run_filter(sim.log, base.with_overrides(gyr_noise_min=1e-3))  # only used when on
    assert np.array_equal(a.q_wb, b.q_wb)
    c = run_filter(sim.log, base.with_overrides(gyr_noise_at_rest=True))
    assert not np.array_equal(a.q_wb, c.q_wb)
