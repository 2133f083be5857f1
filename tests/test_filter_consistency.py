"""Consistency on the simulator: with the filter's noise matched to the simulator's, the
estimation errors must be as large as the filter says they are (NEES) and the innovations
as large as predicted (NIS), over Monte Carlo runs; and the gyro bias must be learned.

Bounds: for M runs the average NEES at one time is chi2(dof * M) / M distributed; the tests
require the time-averaged ANEES inside that two-sided 95 % interval and at least 90 % of the
times inside it (Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and
Navigation", sec. 5.4).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import quatlib
from esekf.config import FilterConfig
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate

RUNS = 10
SKIP_S = 10.0  # the first seconds hold the initial transient


def matched(sc: SimConfig, **kw) -> FilterConfig:
    """The filter configuration whose noise model is the simulator's, with the
    real-world defences (low-pass, inflation, gates) off: they exist for data the white-noise
    model does not describe. Nor does the simulator's sensor have the shipped defaults' BROAD
    traits: no IMU or magnetometer lag, no rate-proportional gyro error, and with white noise the
    Kalman gain on the bias is the right one."""
    return FilterConfig(
        gyr_noise=sc.gyr_noise,
        gyr_rate_noise=0.0,
        mag_delay=sc.mag_delay_s,
        imu_delay=sc.imu_delay_s,
        acc_bias_gain=1.0,
        mag_bias_gain=1.0,
        gyr_bias_rw=sc.gyr_bias_rw,
        init_bias_sigma=sc.gyr_bias0_sigma,
        acc_noise=sc.acc_noise,
        acc_lp_tau=0.0,
        acc_inflation=0.0,
        acc_gate=0.0,
        mag_gate=0.0,
        mag_noise=sc.mag_noise / sc.mag_norm,  # per-axis std over |m|: the direction std
        gravity=sc.gravity,
        zru_noise=sc.gyr_noise * np.sqrt(sc.rate_hz),  # per-sample gyro std
        **kw,
    )


def monte_carlo(**kw):
    out = []
    for seed in range(RUNS):
        sc = SimConfig(duration_s=60.0, rate_hz=100.0, seed=seed)
        sim = simulate(sc)
        cfg = matched(sc, **kw)
        out.append((sim, cfg, run_filter(sim.log, cfg, store_cov=True)))
    return out


def error_state(sim, cfg, r) -> np.ndarray:
    """x_true (-) x_hat in the filter's error definition (local: body frame)."""
    if cfg.error == "local":
        e_th = quatlib.Log(quatlib.product(quatlib.conjugate(r.q_wb), sim.q_wb))
    else:
        e_th = quatlib.Log(quatlib.product(sim.q_wb, quatlib.conjugate(r.q_wb)))
    return np.hstack([e_th, sim.bias - r.bias])


def anees(runs) -> np.ndarray:
    per_run = []
    for sim, cfg, r in runs:
        sel = sim.log.t_s > SKIP_S
        e = error_state(sim, cfg, r)[sel]
        per_run.append(np.einsum("ni,ni->n", e, np.linalg.solve(r.cov[sel], e[..., None])[..., 0]))
    return np.mean(per_run, axis=0)


def check_anees(a: np.ndarray, dof: int) -> None:
    lo, hi = chi2.ppf([0.025, 0.975], dof * RUNS) / RUNS
    inside = np.mean((a > lo) & (a < hi))
    assert lo < a.mean() < hi, f"time-averaged ANEES {a.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert inside >= 0.9, f"ANEES inside the 95 % bounds only {100 * inside:.0f} % of the time"


@pytest.fixture(scope="module")
def vector_runs():
    return monte_carlo(mag_mode="vector", decouple=False)


@pytest.fixture(scope="module")
def default_runs():
    return monte_carlo()


def test_nees_consistent_full_model(vector_runs):
    """The exact model (field-direction update, unprojected gains): 6-dof NEES."""
    check_anees(anees(vector_runs), 6)


@pytest.mark.parametrize("error", ["local", "global"])
def test_nees_consistent_heading_update(error):
    """The default heading-only, decoupled update stays consistent too: the tilt it ignores
    leaks into the heading residual only at second order here."""
    check_anees(anees(monte_carlo(error=error)), 6)


def test_nis_consistent(default_runs, vector_runs):
    for runs, mag_dof in ((default_runs, 1), (vector_runs, 2)):
        for sim, _, r in runs:
            sel = sim.log.t_s > SKIP_S
            for nis, used, dof in (
                (r.acc_nis, r.flag("acc_used"), 2),
                (r.mag_nis, r.flag("mag_used"), mag_dof),
            ):
                v = nis[used & sel]
                lo, hi = chi2.ppf([0.005, 0.995], dof * v.size) / v.size
                assert lo < v.mean() < hi, f"mean NIS {v.mean():.3f} outside [{lo:.3f}, {hi:.3f}] ({dof} dof)"


def test_tilt_consistent_in_6d():
    """Without a magnetometer the heading is unobservable (and arbitrary at the start);
    the tilt error, the angle between the estimated and the true up, must still match the
    tilt covariance (2 dof)."""
    per_run = []
    for sim, _cfg, r in monte_carlo(use_mag=False):
        R_est = quatlib.to_matrix(r.q_wb)
        up_est, up_true = R_est[:, 2, :], quatlib.to_matrix(sim.q_wb)[:, 2, :]  # up in body coordinates
        t = np.cross(up_est, up_true)
        vals = []
        for k in np.flatnonzero(sim.log.t_s > SKIP_S)[::5]:
            u = up_est[k]
            a = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
            a /= np.linalg.norm(a)
            B = np.stack([a, np.cross(u, a)], axis=1)
            S = B.T @ r.cov[k, :3, :3] @ B
            v = B.T @ t[k]
            vals.append(v @ np.linalg.solve(S, v))
        per_run.append(np.mean(vals))
    lo, hi = chi2.ppf([0.025, 0.975], 2 * RUNS) / RUNS
    assert lo < np.mean(per_run) < hi


def test_bias_converges_within_three_sigma(default_runs):
    for sim, _, r in default_runs:
        err = sim.bias[-1] - r.bias[-1]
        sig = r.sigma[-1, 3:]
        assert np.all(np.abs(err) < 3 * sig), f"bias error {err} vs 3 sigma {3 * sig}"
        # and it was learned: the error far below what not estimating it would leave
        b0 = sim.config.gyr_bias0_sigma
        assert np.all(sig < 0.1 * b0)
        assert np.linalg.norm(err) < 0.2 * np.sqrt(3) * b0
