"""The gyro scale taught by a slow low-pass of the accelerometer (gyr_scale_lp_tau,
esekf.kernel.scale_teach).

Truth is the simulator's: a gyro reading (1 + k) times the rate, turning while linear
accelerations come and go. The reference for the inclination is the same filter on the
same log with the scale error taken out of the gyro samples (w_m / (1 + k)): learning the
scale should leave little of the harm the error does. The low-pass's sensitivity to the
scale, which the update relies on, is checked against a finite difference of the kernel's
own predict.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from step_api import step_attitudes

from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.kernel import layout as L
from esekf.metrics import error_angles_deg
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate

K_TRUE = (0.02, -0.015, 0.025)  # a consumer MEMS gyro's scale errors
SLOW = {"use_mag": False, "gyr_scale_sigma": 0.02, "gyr_scale_lp_tau": 10.0}


@pytest.fixture(scope="module")
def sim_turns():
    cfg = SimConfig(duration_s=90.0, rate_hz=200.0, seed=11, gyr_scale_error=K_TRUE, max_rate=3.0,
                    lin_acc_episodes=6, lin_acc_amplitude=3.0)  # fmt: skip
    return simulate(cfg)


def _without_scale_error(sim):
    log = sim.log
    gyr = log.gyr_b / (1.0 + np.asarray(K_TRUE))
    return replace(log, gyr_b=gyr)


def _incl_rms(q, sim, lo_s: float = 30.0) -> float:
    _, _, inc = error_angles_deg(q, sim.q_wb)
    t = (sim.log.t_ns - sim.log.t_ns[0]) * 1e-9
    return float(np.sqrt(np.nanmean(inc[t >= lo_s] ** 2)))


def test_the_scale_is_learned_through_linear_accelerations(sim_turns):
    r = run_filter(sim_turns.log, FilterConfig().with_overrides(**SLOW))
    s_true = 1.0 / (1.0 + np.array(K_TRUE)) - 1.0
    # a fifth of the error left on every axis after 90 s of turns
    assert np.all(np.abs(r.gyr_scale - s_true) < 0.2 * np.abs(s_true)), r.gyr_scale


def test_learning_the_scale_removes_most_of_the_harm_its_error_does(sim_turns):
    """Inclination after the first 30 s: the filter without scale states suffers the whole
    error (a 2 % scale turns 3 rad/s turns into 0.06 rad/s of drift); learning the scale
    must leave at most a sixth of the excess over the filter on the error-free gyro."""
    base = FilterConfig().with_overrides(use_mag=False, gyr_scale_sigma=0.0)
    learned = _incl_rms(run_filter(sim_turns.log, base.with_overrides(**SLOW)).q_wb, sim_turns)
    unlearned = _incl_rms(run_filter(sim_turns.log, base).q_wb, sim_turns)
    perfect = _incl_rms(run_filter(_without_scale_error(sim_turns), base).q_wb, sim_turns)
    assert unlearned > 3.0 * perfect  # the error does harm here, or the test says nothing
    assert learned - perfect < (unlearned - perfect) / 6.0, (learned, unlearned, perfect)


def test_the_sensitivity_is_the_finite_difference_of_the_predict(sim_turns):
    """D = d m / d s: two filters whose scale estimates differ by eps on one axis, run with
    the updates off, carry low-passes that differ by eps times D's column."""
    log = sim_turns.log
    cfg = FilterConfig().with_overrides(**SLOW, acc_gate=1e-12, acc_gate_timeout=1e9)
    eps = 1e-6
    fs = [Eskf(cfg) for _ in range(2)]
    n0 = 6 * 200
    for i in range(n0 + 400):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        for j, f in enumerate(fs):
            if i == n0:
                f._aux[L.A_GS] += j * eps  # the scale's estimate, x axis
                f._aux[L.A_GSL_D1 : L.A_GSL_D1 + 9] = 0.0
                f._aux[L.A_GSL_D2 : L.A_GSL_D2 + 9] = 0.0
            f.step(dt, log.gyr_b[i], log.acc_b[i], None)
    a0, a1 = fs[0]._aux, fs[1]._aux
    fd = (a1[L.A_GSL2 : L.A_GSL2 + 3] - a0[L.A_GSL2 : L.A_GSL2 + 3]) / eps
    col = a0[L.A_GSL_D2 : L.A_GSL_D2 + 9].reshape(3, 3)[:, 0]
    assert np.linalg.norm(col) > 1e-3  # the body turned: the sensitivity is not trivially zero
    np.testing.assert_allclose(fd, col, rtol=2e-3, atol=1e-5 * np.linalg.norm(col))


def test_step_api_gives_the_whole_log_run(sim_turns):
    cfg = FilterConfig().with_overrides(**SLOW)
    np.testing.assert_array_equal(step_attitudes(sim_turns.log, cfg), run_filter(sim_turns.log, cfg).q_wb)


def _p9(f: Eskf) -> np.ndarray:
    """The covariance of [dtheta, db, ds] from P and the scale's aux blocks."""
    a = f._aux
    P = np.zeros((9, 9))
    P[:6, :6] = f._P
    tk, bk = a[L.A_P_TK : L.A_P_TK + 9].reshape(3, 3), a[L.A_P_BK : L.A_P_BK + 9].reshape(3, 3)
    P[:3, 6:], P[3:6, 6:], P[6:, 6:] = tk, bk, a[L.A_P_KK : L.A_P_KK + 9].reshape(3, 3)
    P[6:, :3], P[6:, 3:6] = tk.T, bk.T
    return P


def test_covariance_stays_symmetric_positive_definite(sim_turns):
    log = sim_turns.log
    f = Eskf(FilterConfig().with_overrides(**SLOW))
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, log.gyr_b[i], log.acc_b[i], None)
        if i % 500 == 499:
            P = _p9(f)
            np.testing.assert_array_equal(P[6:, 6:], P[6:, 6:].T)
            assert np.all(np.linalg.eigvalsh(P) > 0.0), i
    assert np.all(np.isfinite(f.q_wb))


@pytest.mark.parametrize(("convention", "error"),
                         [("jpl", "local"), ("hamilton", "global"), ("jpl", "global")])
def test_every_convention_and_error_frame_learns_the_same_scale(sim_turns, convention, error):
    """The low-pass is turned by the body-frame transition of whichever form the filter runs
    (esekf.kernel.predict); the four forms are one filter, so they learn one scale."""
    ref = run_filter(sim_turns.log, FilterConfig().with_overrides(**SLOW))
    r = run_filter(sim_turns.log, FilterConfig().with_overrides(convention=convention, error=error, **SLOW))
    np.testing.assert_allclose(r.gyr_scale, ref.gyr_scale, rtol=1e-6, atol=1e-9)
    assert abs(_incl_rms(r.q_wb, sim_turns) - _incl_rms(ref.q_wb, sim_turns)) < 1e-6
