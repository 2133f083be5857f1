"""The gyro's scale-factor correction as error states (FilterConfig.gyr_scale_sigma).

Truth is the simulator's: its gyro reads w_m = (1 + k) w + b + n with a known per-axis k,
so the filter's correction s (omega = (1 + s)(w_m - b)) should reach 1 / (1 + k) - 1. The
transition's scale column is checked against finite differences of the nominal kinematics,
the blockwise predict and update against dense products and filterpy.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2
from step_api import step_attitudes
from test_filter_consistency import error_state, matched

import quatlib
from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.kernel import cov, update
from esekf.kernel import layout as L
from esekf.kernel.predict import predict_blocks
from esekf.metrics import error_angles_deg
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate

K_TRUE = (0.02, -0.015, 0.025)  # the simulated gyro's scale errors: a consumer MEMS gyro's
S_TRUE = 1.0 / (1.0 + np.array(K_TRUE)) - 1.0  # the correction that undoes them
# the estimator itself: its defences against what is not the gyro (gyr_scale_acc_dev,
# gyr_scale_rate; tests/test_gyr_scale_guard.py) off, so that it learns from every update
ON = {"gyr_scale_sigma": 0.02, "gyr_scale_acc_dev": 0.0, "gyr_scale_rate": 0.0}
RNG = np.random.default_rng(7)


def _sim(**kw) -> SimConfig:
    base = {"duration_s": 120.0, "seed": 3, "gyr_scale_error": K_TRUE, "max_rate": 4.0}
    return SimConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def sim_scale():
    return simulate(_sim())


def _stepped(log, cfg: FilterConfig) -> Eskf:
    f = Eskf(cfg)
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, log.gyr_b[i], log.acc_b[i], log.mag_b[i] if log.mag_new[i] else None)
    return f


def _scale(f: Eskf) -> tuple[np.ndarray, np.ndarray]:
    """The filter's scale estimate and its covariance (3 x 3)."""
    a = f._aux
    return a[L.A_GS : L.A_GS + 3].copy(), a[L.A_P_KK : L.A_P_KK + 9].reshape(3, 3).copy()


def _full12(P6: np.ndarray, aux: np.ndarray) -> np.ndarray:
    """The whole covariance of [dtheta, db, do, ds] from P and the aux blocks."""
    P = np.zeros((12, 12))
    P[:6, :6] = P6
    for at, (a, b) in ((L.A_P_TO, (0, 6)), (L.A_P_BO, (3, 6)), (L.A_P_OO, (6, 6)), (L.A_P_TK, (0, 9)),
                       (L.A_P_BK, (3, 9)), (L.A_P_KK, (9, 9)), (L.A_P_OK, (6, 9))):  # fmt: skip
        blk = aux[at : at + 9].reshape(3, 3)
        P[a : a + 3, b : b + 3] = blk
        P[b : b + 3, a : a + 3] = blk.T
    return P


def _incl_rms(r, sim, lo: float = 0.25) -> float:
    _, _, inc = error_angles_deg(r.q_wb, sim.q_wb)
    return float(np.sqrt(np.nanmean(inc[int(lo * inc.shape[0]) :] ** 2)))


# -- the maths --------------------------------------------------------------------------------


def _t(a) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(a).reshape(-1))


@pytest.mark.parametrize("error", ["local", "global"])
@pytest.mark.parametrize("convention", ["hamilton", "jpl"])
def test_transition_scale_and_bias_columns_match_finite_differences(error, convention):
    """The attitude error after one predict against the scale (and bias) error before it:
    the columns the kernel puts into P (Ptk = Ck Pkk for a P with only Pkk) and the B it
    returns, against central differences of the nominal kinematics
    q+ = q (x) Exp((1 + s) (w_m - b) dt)."""
    cfg = FilterConfig(error=error, convention=convention, gyr_scale_sigma=0.02, gyr_noise=1e-9,
                       gyr_rate_noise=0.0, gyr_bias_rw=0.0)  # fmt: skip
    p = cfg.to_params()
    q0 = quatlib.normalize(RNG.standard_normal(4))
    b = RNG.normal(0.0, 0.02, 3)
    s = RNG.normal(0.0, 0.03, 3)
    gyr = RNG.normal(0.0, 3.0, 3)
    dt = 0.02

    def step_q(b_, s_):
        """Hamilton q_wb after the step for the true bias b_ and correction s_."""
        return quatlib.product(q0, quatlib.Exp((1.0 + s_) * (gyr - b_) * dt))

    def err(q_true, q_hat):
        if error == "local":
            return quatlib.Log(quatlib.product(quatlib.conjugate(q_hat), q_true))
        return quatlib.Log(quatlib.product(q_true, quatlib.conjugate(q_hat)))

    x = np.zeros(L.N_X)
    x[L.X_Q : L.X_Q + 4] = q0  # a JPL q_bw holds the same four numbers as the Hamilton q_wb
    x[L.X_B : L.X_B + 3] = b
    aux = np.zeros(L.N_AUX)
    aux[L.A_GS : L.A_GS + 3] = s
    aux[L.A_GS_INIT] = 1.0
    v = 1e-4
    aux[L.A_P_KK : L.A_P_KK + 9] = (v * np.eye(3)).ravel()
    P = np.zeros((6, 6))
    _, Pb, _, B, _ = predict_blocks(x, cov.load(P, aux, True), aux, p, _t(gyr), dt)
    Ck = np.reshape(Pb[6], (3, 3)) / v
    q_hat = step_q(b, s)
    h = 1e-6
    num_k = np.zeros((3, 3))
    num_b = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num_k[:, j] = (err(step_q(b, s + e), q_hat) - err(step_q(b, s - e), q_hat)) / (2 * h)
        num_b[:, j] = (err(step_q(b + e, s), q_hat) - err(step_q(b - e, s), q_hat)) / (2 * h)
    np.testing.assert_allclose(Ck, num_k, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.reshape(B, (3, 3)), num_b, rtol=1e-6, atol=1e-9)


def _spd(n: int) -> np.ndarray:
    A = RNG.standard_normal((n, n))
    return A @ A.T + 0.1 * np.eye(n)


BLOCKS = ((0, 0), (0, 3), (3, 3), (0, 6), (3, 6), (6, 6), (0, 9), (3, 9), (9, 9), (6, 9))


def _blocks(P: np.ndarray) -> tuple:
    return (*(_t(P[a : a + 3, b : b + 3]) for a, b in BLOCKS), True)  # True: the general code


def _dense(Pb) -> np.ndarray:
    P = np.zeros((12, 12))
    for blk, (a, b) in zip(Pb[:10], BLOCKS, strict=True):
        P[a : a + 3, b : b + 3] = np.reshape(blk, (3, 3))
        P[b : b + 3, a : a + 3] = np.reshape(blk, (3, 3)).T
    return P


@pytest.mark.parametrize("world", [False, True])
@pytest.mark.parametrize("off", [False, True])
def test_predict_with_scale_states_is_the_dense_product(world, off):
    """F P F^T + Q on all twelve states, F = [[A, B, 0, Ck], [0, I, 0, 0], [0, 0, I, 0],
    [0, 0, 0, I]], with and without the offset's states (their blocks zero without)."""
    for _ in range(20):
        P = _spd(12)
        if not off:
            P[6:9, :] = 0.0
            P[:, 6:9] = 0.0
        A = np.eye(3) if world else np.linalg.qr(RNG.standard_normal((3, 3)))[0]
        B = 0.01 * RNG.standard_normal((3, 3))
        Ck = 0.01 * RNG.standard_normal((3, 3))
        q_tt, q_tb, q_bb, q_oo, q_kk = 1e-4, 3e-5, 1e-6, 1e-3 if off else 0.0, 2e-7
        Z, I3 = np.zeros((3, 3)), np.eye(3)
        F = np.block([[A, B, Z, Ck], [Z, I3, Z, Z], [Z, Z, I3, Z], [Z, Z, Z, I3]])
        Q = np.zeros((12, 12))
        Q[:3, :3], Q[3:6, 3:6], Q[6:9, 6:9], Q[9:, 9:] = q_tt * I3, q_bb * I3, q_oo * I3, q_kk * I3
        Q[:3, 3:6], Q[3:6, :3] = q_tb * B, q_tb * B.T
        expect = F @ P @ F.T + Q
        if world:
            got = cov.predict_world(_blocks(P), _t(B), q_tt, q_tb, q_bb, q_oo, off, _t(Ck), q_kk, True)
        else:
            got = cov.predict(_blocks(P), _t(A), _t(B), q_tt, q_tb, q_bb, q_oo, off, _t(Ck), q_kk, True)
        np.testing.assert_allclose(_dense(got), expect, rtol=1e-11, atol=1e-13)
        assert np.array_equal(np.reshape(got[0], (3, 3)), np.reshape(got[0], (3, 3)).T)


def _measurement(kind: int, m: int):
    """A random 12-state P, one measurement of the given kind with m rows (offset parts as
    the magnetometer's; none on the scale), its innovation padded to three, its noise r,
    the kernel's rows and the dense H."""
    P = _spd(12) * 1e-3
    h1, h2 = _t(RNG.standard_normal(3)), _t(RNG.standard_normal(3))
    o1, o2 = _t(RNG.standard_normal(3) * 0.02), _t(RNG.standard_normal(3) * 0.02)
    y = _t(RNG.normal(0.0, 0.01, m)) + (0.0,) * (3 - m)
    rows = update._rows(kind, h1, h2, o1, o2)
    H = np.zeros((m, 12))
    for i in range(m):
        H[i, :3], H[i, 3:6], H[i, 6:9] = rows[i]
    return P, y, 2e-4, rows, H


def test_update_with_scale_states_is_filterpy():
    """The generic update's Joseph form and dx on all twelve states (no measurement row
    touches the scale) against filterpy's KalmanFilter.update."""
    from filterpy.kalman import KalmanFilter

    for kind in (update.ROWS1, update.ROWS2, update.IDENT_THETA, update.IDENT_BIAS):
        m = {update.ROWS1: 1, update.ROWS2: 2}.get(kind, 3)
        P, y, r, rows, H = _measurement(kind, m)
        nis, S, Si, M = update._stats_full(_blocks(P), rows, y, r)
        Pb, dx = cov.full_update(_blocks(P), M, y, S, Si, update.NO_GAIN)
        kf = KalmanFilter(dim_x=12, dim_z=m)
        kf.x = np.zeros((12, 1))
        kf.P = P.copy()
        kf.update(np.array(y[:m]).reshape(-1, 1), R=r * np.eye(m), H=H)
        np.testing.assert_allclose(dx, kf.x.ravel(), rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(_dense(Pb), kf.P, rtol=1e-9, atol=1e-15)
        assert nis == pytest.approx(np.array(y[:m]) @ np.linalg.solve(H @ P @ H.T + r * np.eye(m), y[:m]))


def test_schmidt_update_of_the_scale_is_the_dense_joseph_form():
    """ck = 0 (a measurement that may not teach the scale): the gain's scale rows zeroed,
    P by the dense Joseph form (I - K H) P (I - K H)^T + K R K^T for that gain; the scale's
    estimate and its own covariance untouched, its correlations moved."""
    P = _spd(12) * 1e-3
    h1, h2 = _t(RNG.standard_normal(3)), _t(RNG.standard_normal(3))
    o1, o2 = _t(RNG.standard_normal(3) * 0.02), _t(RNG.standard_normal(3) * 0.02)
    y, r = (0.01, -0.004, 0.0), 2e-4
    rows = update._rows(update.ROWS2, h1, h2, o1, o2)
    H = np.zeros((2, 12))
    for i in range(2):
        H[i, :3], H[i, 3:6], H[i, 6:9] = rows[i]
    _, S, Si, M = update._stats_full(_blocks(P), rows, y, r)
    Pb, dx = cov.full_update(_blocks(P), M, y, S, Si, update.NO_GAIN, 0.0)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(2))
    K[9:] = 0.0
    IKH = np.eye(12) - K @ H
    np.testing.assert_allclose(_dense(Pb), IKH @ P @ IKH.T + r * K @ K.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(dx, K @ np.array(y[:2]), rtol=1e-9, atol=1e-15)
    assert np.all(np.array(dx[9:]) == 0.0)
    np.testing.assert_array_equal(_dense(Pb)[9:, 9:], P[9:, 9:])
    assert not np.allclose(_dense(Pb)[:3, 9:], P[:3, 9:])


@pytest.mark.parametrize("kind", [update.ROWS1, update.ROWS2])
@pytest.mark.parametrize(("mode", "cb", "ck"), [(0, 1.0, 1.0), (1, 1.0, 0.0), (2, 0.3, 0.5)])
def test_the_rows_update_is_the_dense_joseph_form_for_its_gain(kind, mode, cb, ck):
    """cov.rows_update (one or two rows, as outer-product pairs per block) against the dense
    Joseph form (I - K H) P (I - K H)^T + K R K^T on all twelve states for the gain it
    uses: the attitude rows projected about u (mode), the bias rows projected about ub and
    scaled by cb, the offset's optimal, the scale's optimal times ck; and against
    cov.full_update, the generic update of the same gain."""
    m = 1 if kind == update.ROWS1 else 2
    P, y, r, rows, H = _measurement(kind, m)
    u = _t(quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:])
    ub = _t(quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:])
    _, S, Si, M = update._stats_full(_blocks(P), rows, y, r)
    gain = (u, mode, ub, mode, cb)
    Pb, dx = cov.rows_update(_blocks(P), M, y, S, m, gain, ck)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(m))
    proj = {0: np.eye(3), 1: np.eye(3) - np.outer(u, u), 2: np.outer(u, u)}[mode]
    proj_b = {0: np.eye(3), 1: np.eye(3) - np.outer(ub, ub), 2: np.outer(ub, ub)}[mode]
    K[:3], K[3:6], K[9:] = proj @ K[:3], cb * proj_b @ K[3:6], ck * K[9:]
    IKH = np.eye(12) - K @ H
    np.testing.assert_allclose(_dense(Pb), IKH @ P @ IKH.T + r * K @ K.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(dx, K @ np.array(y[:m]), rtol=1e-9, atol=1e-15)
    for blk in (0, 2, 5, 8):
        assert np.array_equal(np.reshape(Pb[blk], (3, 3)), np.reshape(Pb[blk], (3, 3)).T)
    Pf, dxf = cov.full_update(_blocks(P), M, y, S, Si, gain, ck)
    np.testing.assert_allclose(_dense(Pb), _dense(Pf), rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(dx, dxf, rtol=1e-10, atol=1e-16)


@pytest.mark.parametrize("kind", [update.ROWS1, update.ROWS2])
def test_the_rows_update_without_extra_states_is_the_attitude_blocks_update(kind):
    """rows_update and the 6-state filter's theta_update1 / theta_update2, kept apart for
    speed, give the same [dtheta, db] update when the extra states' blocks are zero (a
    projected and scaled gain, as the decoupled magnetometer's)."""
    P = _spd(12) * 1e-3
    P[6:, :] = P[:, 6:] = 0.0
    m = 1 if kind == update.ROWS1 else 2
    h1, h2 = _t(RNG.standard_normal(3)), _t(RNG.standard_normal(3))
    y = _t(RNG.normal(0.0, 0.01, m)) + (0.0,) * (3 - m)
    r = 2e-4
    u = _t(quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:])
    gain = (u, 2, u, 2, 0.5)
    rows = update._rows(kind, h1, h2, update.Z3, update.Z3)
    _, S, _, M = update._stats_full(_blocks(P), rows, y, r, m)
    Pr, dxr = cov.rows_update(_blocks(P), M, y, S, m, gain)
    Pb = _blocks(P)
    if m == 1:
        Pt, dxt = cov.theta_update1(Pb, h1, y[0], cov.theta_stats1(Pb, h1, r), *gain)
    else:
        Pt, dxt = cov.theta_update2(Pb, h1, h2, y[0], y[1], *cov.theta_stats2(Pb, h1, h2, r), *gain)
    np.testing.assert_allclose(_dense(Pr), _dense(Pt), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(dxr[:6], dxt, rtol=1e-12, atol=1e-18)
    assert not np.any(dxr[6:])


def test_reset_turns_the_scale_cross_block():
    """G P G^T: the reset turns the attitude rows of the scale's cross block too."""
    P = _spd(12)
    dx = _t(RNG.normal(0.0, 0.05, 12))
    hx, hy, hz = (-0.5 * v for v in dx[:3])
    G = np.eye(12)
    G[:3, :3] = [[1.0, -hz, hy], [hz, 1.0, -hx], [-hy, hx, 1.0]]
    np.testing.assert_allclose(_dense(cov.reset(_blocks(P), dx, -1.0)), G @ P @ G.T, rtol=1e-12, atol=1e-14)


# -- on the simulator --------------------------------------------------------------------------


@pytest.mark.parametrize("use_mag", [False, True])
def test_scale_converges_to_the_truth_within_three_sigma(sim_scale, use_mag):
    f = _stepped(sim_scale.log, FilterConfig(use_mag=use_mag, **ON))
    s, Pk = _scale(f)
    sd = np.sqrt(np.diag(Pk))
    assert np.all(np.abs(s - S_TRUE) < 3.0 * sd), (s, S_TRUE, sd)
    # and it learned: the uncertainty well below the prior's, the estimate near the truth
    assert np.all(sd < 0.25 * ON["gyr_scale_sigma"]), sd
    assert np.all(np.abs(s - S_TRUE) < 0.25 * np.abs(S_TRUE)), (s, S_TRUE)


@pytest.mark.parametrize("use_mag", [False, True])
def test_scale_states_improve_the_inclination(sim_scale, use_mag):
    off = _incl_rms(run_filter(sim_scale.log, FilterConfig(use_mag=use_mag)), sim_scale)
    on = _incl_rms(run_filter(sim_scale.log, FilterConfig(use_mag=use_mag, **ON)), sim_scale)
    assert on < 0.8 * off, (on, off)


def test_no_rotation_no_learning():
    """At rest the scale is unobservable: the estimate stays at its prior mean and std (to
    1 % of the std: until the rest has learned the bias, w_m - b is the bias error, about
    0.01 rad/s here, through which the scale couples weakly)."""
    sim = simulate(_sim(duration_s=30.0, rest_start_s=30.0, rest_end_s=0.0))
    f = _stepped(sim.log, FilterConfig(use_mag=False, **ON))
    s, Pk = _scale(f)
    sd = np.sqrt(np.diag(Pk))
    assert np.all(np.abs(s) < 1e-2 * ON["gyr_scale_sigma"]), s
    assert np.all(sd > 0.999 * ON["gyr_scale_sigma"]), sd


def test_nees_consistent_with_scale_states():
    """Monte Carlo on the simulator with scale errors drawn from the prior and the filter's
    noise matched (test_filter_consistency.matched): the 6-dof NEES of [dtheta, db] over time
    and the 3-dof NEES of the final scale inside their chi-square 95 % bounds."""
    runs, sigma = 10, 0.02
    per_run, final = [], []
    for seed in range(runs):
        k = tuple(np.random.default_rng(100 + seed).normal(0.0, sigma, 3))
        sc = SimConfig(duration_s=60.0, rate_hz=100.0, seed=seed, gyr_scale_error=k, max_rate=3.0)
        sim = simulate(sc)
        # the truths are drawn from the Gaussian prior: no physical bound on the estimate
        cfg = matched(sc, mag_mode="vector", decouple=False, gyr_scale_sigma=sigma, gyr_scale_acc_dev=0.0,
                      gyr_scale_rate=0.0, gyr_scale_max=0.0)  # fmt: skip
        r = run_filter(sim.log, cfg, store_cov=True)
        sel = sim.log.t_s > 10.0
        e = error_state(sim, cfg, r)[sel]
        per_run.append(np.einsum("ni,ni->n", e, np.linalg.solve(r.cov[sel], e[..., None])[..., 0]))
        f = _stepped(sim.log, cfg)
        s, Pk = _scale(f)
        d = s - (1.0 / (1.0 + np.array(k)) - 1.0)
        final.append(d @ np.linalg.solve(Pk, d))
    a = np.mean(per_run, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    assert lo < a.mean() < hi, (a.mean(), lo, hi)
    assert np.mean((a > lo) & (a < hi)) >= 0.9
    lo3, hi3 = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    assert lo3 < np.mean(final) < hi3, (np.mean(final), lo3, hi3)


def test_covariance_stays_symmetric_positive_definite_and_finite(sim_scale):
    """With both the scale's and the offset's states, P over all twelve states at intervals."""
    sim = simulate(_sim(duration_s=40.0, mag_hard_iron_ut=(30.0, -20.0, 15.0)))
    log = sim.log
    f = Eskf(FilterConfig(mag_mode="vector", mag_offset_sigma=1.0, **ON))
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, log.gyr_b[i], log.acc_b[i], log.mag_b[i] if log.mag_new[i] else None)
        if i % 500 == 499:
            P = _full12(f._P, f._aux)
            assert np.all(np.isfinite(P)) and np.all(np.isfinite(f.q_wb))
            assert np.array_equal(P, P.T)
            assert np.linalg.eigvalsh(P).min() > 0.0
    assert np.all(np.isfinite(f._aux[L.A_GS : L.A_GS + 3]))


def test_step_api_gives_the_whole_log_run(sim_scale):
    cfg = FilterConfig(gyr_scale_rw=1e-4, imu_delay=0.003, **ON)
    whole = run_filter(sim_scale.log, cfg, aids=())
    np.testing.assert_array_equal(step_attitudes(sim_scale.log, cfg), whole.q_wb)


def test_off_is_the_filter_without_the_states(sim_scale):
    """gyr_scale_sigma = 0: no scale states, whatever the random walk says, bit for bit."""
    base = run_filter(sim_scale.log, FilterConfig())
    off = run_filter(sim_scale.log, FilterConfig(gyr_scale_rw=0.01))
    assert np.array_equal(base.q_wb, off.q_wb)
    f = _stepped(sim_scale.log, FilterConfig(gyr_scale_rw=0.01))
    assert not np.any(f._aux[L.A_GS : L.A_P_OK + 9])


@pytest.mark.parametrize("source", ["sim", "broad"])
def test_smoother_with_scale_states_keeps_a_positive_covariance(sim_scale, source, request):
    """The smoother runs on [dtheta, db] with the scale taken as known: the prior it is given
    must be F P F^T plus a positive part, or its covariance goes negative (it did on BROAD's
    trial 01: NaN sigmas). Its sigmas finite and positive; on the simulated scale error it
    keeps what the states give (the smoother without them errs by degrees)."""
    from esekf.smoother import smooth

    if source == "sim":
        log, cfg = sim_scale.log, FilterConfig(**ON)
    else:  # the whole trial: its first 60 s alone stayed positive before the fix
        from esekf.readers import read_log

        log = read_log(request.getfixturevalue("broad_dir") / "01_undisturbed_slow_rotation_A.mat")
        cfg = FilterConfig(gyr_scale_sigma=0.01)
    with np.errstate(invalid="raise"):
        s = smooth(log, cfg)
    assert np.all(np.isfinite(s.sigma)) and np.all(s.sigma > 0.0)
    if source == "sim":
        without = _incl_rms(smooth(log, FilterConfig()), sim_scale)
        assert _incl_rms(s, sim_scale) < 0.2 * without
