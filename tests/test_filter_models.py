"""The filter's Jacobians against finite differences of the nominal model, and its update
against filterpy's Kalman update given the same H, R and P.

The nominal models here are written with quatlib (independent of the kernel's own
arithmetic): propagation q <- q (x) Exp((w - b) dt), b <- b; the gravity direction
R_wb^T e_z; the magnetic heading atan2 of the field rotated into the world frame.
"""

from __future__ import annotations

import numpy as np
import pytest

import quatlib
from esekf.config import FilterConfig
from esekf.kernel import cov, models_acc, models_mag, predict, state

RNG = np.random.default_rng(7)
EPS = 1e-6


def _params(**kw) -> np.ndarray:
    return FilterConfig(**kw).to_params()


def _perturb(q, dtheta, error):
    return (
        quatlib.product(q, quatlib.Exp(dtheta))
        if error == "local"
        else quatlib.product(quatlib.Exp(dtheta), q)
    )


def _diff(q_a, q_b, error):
    """q_b (-) q_a: the error rotation taking q_a to q_b in the error's frame."""
    if error == "local":
        return quatlib.Log(quatlib.product(quatlib.conjugate(q_a), q_b))
    return quatlib.Log(quatlib.product(q_b, quatlib.conjugate(q_a)))


def _mat(t9) -> np.ndarray:
    return np.array(t9, dtype=float).reshape(3, 3)


@pytest.mark.parametrize("error", ["local", "global"])
@pytest.mark.parametrize("rate", [0.0, 1e-7, 0.5, 6.0])
def test_transition_matches_finite_differences(error, rate):
    q = quatlib.normalize(RNG.standard_normal(4))
    b = RNG.normal(0, 0.02, 3)
    w = RNG.standard_normal(3)
    w = w / np.linalg.norm(w) * rate + b
    dt = 0.01
    p = _params(error=error)

    def f(q_, b_):
        return quatlib.product(q_, quatlib.Exp((w - b_) * dt)), b_

    th = tuple((w - b) * dt)
    dq = tuple(quatlib.Exp(np.array(th)))
    A, B = predict.transition(tuple(q), th, dq, dt, p)
    F = np.eye(6)
    F[:3, :3] = _mat(A)
    F[:3, 3:] = _mat(B)

    q1, _b1 = f(q, b)
    F_fd = np.zeros((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = EPS
        qp, bp = f(_perturb(q, d[:3], error), b + d[3:])
        qm, bm = f(_perturb(q, -d[:3], error), b - d[3:])
        F_fd[:3, j] = (_diff(q1, qp, error) - _diff(q1, qm, error)) / (2 * EPS)
        F_fd[3:, j] = (bp - bm) / (2 * EPS)
    np.testing.assert_allclose(F, F_fd, atol=1e-8)


@pytest.mark.parametrize("convention", ["hamilton", "jpl"])
def test_transition_is_the_same_physics_in_both_conventions(convention):
    q = quatlib.normalize(RNG.standard_normal(4))
    th = tuple(RNG.normal(0, 0.05, 3))
    dq = tuple(quatlib.Exp(np.array(th)))
    A_h, B_h = predict.transition(tuple(q), th, dq, 0.01, _params())
    A_j, B_j = predict.transition(
        tuple(quatlib.hamilton_wb_to_jpl_bw(q)), th, dq, 0.01, _params(convention=convention)
    )
    np.testing.assert_allclose(A_h, A_j, atol=1e-15)
    np.testing.assert_allclose(B_h, B_j, atol=1e-15)


def _tangent(h):
    e, f = models_acc._tangent_basis(*h)
    return np.array(e), np.array(f)


@pytest.mark.parametrize("error", ["local", "global"])
def test_gravity_jacobian_matches_finite_differences(error):
    q = quatlib.normalize(RNG.standard_normal(4))
    R = quatlib.to_matrix(q)
    p = _params(error=error)
    z = R.T @ np.array([0.0, 0.0, 1.0])  # measurement equal to the prediction
    y1, y2, h1, h2 = models_acc.gravity_model(tuple(R.ravel()), p, tuple(z))
    assert abs(y1) < 1e-15 and abs(y2) < 1e-15
    e, f = _tangent(tuple(R[2]))

    def pred(qq):
        h = quatlib.to_matrix(qq).T @ np.array([0.0, 0.0, 1.0])
        return np.array([e @ h, f @ h])

    H_fd = np.zeros((2, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = EPS
        H_fd[:, j] = (pred(_perturb(q, d, error)) - pred(_perturb(q, -d, error))) / (2 * EPS)
    np.testing.assert_allclose(np.array([h1, h2]), H_fd, atol=1e-9)


@pytest.mark.parametrize("error", ["local", "global"])
def test_field_direction_jacobian_matches_finite_differences(error):
    q = quatlib.normalize(RNG.standard_normal(4))
    R = quatlib.to_matrix(q)
    p = _params(error=error, mag_mode="vector")
    dip = np.radians(65.0)
    r_w = np.array([0.0, np.cos(dip), -np.sin(dip)])
    z = R.T @ r_w
    _y1, _y2, h1, h2 = models_acc.direction_model(tuple(R.ravel()), p, tuple(z), tuple(r_w))
    e, f = _tangent(tuple(R.T @ r_w))

    def pred(qq):
        h = quatlib.to_matrix(qq).T @ r_w
        return np.array([e @ h, f @ h])

    H_fd = np.zeros((2, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = EPS
        H_fd[:, j] = (pred(_perturb(q, d, error)) - pred(_perturb(q, -d, error))) / (2 * EPS)
    np.testing.assert_allclose(np.array([h1, h2]), H_fd, atol=1e-9)


@pytest.mark.parametrize("error", ["local", "global"])
def test_heading_jacobian_matches_finite_differences(error):
    """The heading row observes rotation about world up exactly, and nothing else.

    Along up, the residual atan2(m_w,x, m_w,y) falls by exactly the rotation angle (so the
    kernel's row, which enters as y = H dx_true, is +1 there). Across up the true residual
    also moves (tilting a dipped field turns its horizontal projection by ~tan(dip) per
    radian about north); the heading update deliberately leaves tilt to the accelerometer,
    so its row is zero there, and that coupling is part of the heading noise.
    """
    from esekf.kernel.rot import r_wb

    q = quatlib.normalize(RNG.standard_normal(4))
    dip = np.radians(60.0)
    m_b = quatlib.to_matrix(q).T @ np.array([0.1, np.cos(dip), -np.sin(dip)])  # a bit off north

    def psi(qq):
        mw = quatlib.to_matrix(qq) @ m_b
        return np.arctan2(mw[0], mw[1])

    R = r_wb(tuple(q), False)
    H = np.array(state.up_axis(R, _params(error=error)))
    up = np.array(R[6:9]) if error == "local" else np.array([0.0, 0.0, 1.0])  # world up in the error frame
    d_up = (psi(_perturb(q, EPS * up, error)) - psi(_perturb(q, -EPS * up, error))) / (2 * EPS)
    assert H @ up == pytest.approx(-d_up, abs=1e-8)
    assert d_up == pytest.approx(-1.0, abs=1e-8)
    tilt = np.cross(up, RNG.standard_normal(3))
    assert abs(H @ tilt) < 1e-15


# -- the update against filterpy ---------------------------------------------------------------


def _spd(n: int) -> np.ndarray:
    A = RNG.standard_normal((n, n))
    return A @ A.T * 1e-3 + np.eye(n) * 1e-4


BLOCKS9 = ((0, 0), (0, 3), (3, 3), (0, 6), (3, 6), (6, 6))  # corners of Ptt, Ptb, Pbb, Pto, Pbo, Poo
# the gyro scale's blocks after them: Ptk, Pbk, Pkk, Pok (esekf.kernel.cov)
BLOCKS12 = (*BLOCKS9, (0, 9), (3, 9), (9, 9), (6, 9))


def _blocks(P):
    """The kernel's blocks of a 6x6 P (no offset states) or a 9x9 one (with them); the
    scale's blocks zero."""
    z = (0.0,) * 9
    if P.shape[0] == 6:
        return (tuple(P[:3, :3].ravel()), tuple(P[:3, 3:].ravel()), tuple(P[3:, 3:].ravel()), z, z, z,
                z, z, z, z, True)  # fmt: skip
    return (*(tuple(P[a : a + 3, b : b + 3].ravel()) for a, b in BLOCKS9), z, z, z, z, True)


def _full9(Pb) -> np.ndarray:
    assert not np.any(Pb[6:10]), "the scale's blocks must stay zero without its states"
    P = np.zeros((9, 9))
    for blk, (a, b) in zip(Pb[:6], BLOCKS9, strict=True):
        P[a : a + 3, b : b + 3] = _mat(blk)
        P[b : b + 3, a : a + 3] = _mat(blk).T
    return P


def _full(Pb) -> np.ndarray:
    P = np.zeros((6, 6))
    P[:3, :3] = _mat(Pb[0])
    P[:3, 3:] = _mat(Pb[1])
    P[3:, :3] = _mat(Pb[1]).T
    P[3:, 3:] = _mat(Pb[2])
    return P


def _filterpy_update(P, H, y, R):
    from filterpy.kalman import KalmanFilter

    n = P.shape[0]
    kf = KalmanFilter(dim_x=n, dim_z=H.shape[0])
    kf.x = np.zeros((n, 1))
    kf.P = P.copy()
    kf.update(np.asarray(y, dtype=float).reshape(-1, 1), R=R, H=H)
    return kf.x.ravel(), kf.P


@pytest.mark.parametrize("trial", range(5))
def test_two_row_attitude_update_equals_filterpy(trial):
    P = _spd(6)
    h1, h2 = tuple(RNG.standard_normal(3)), tuple(RNG.standard_normal(3))
    y = RNG.normal(0, 0.01, 2)
    r = 1e-4
    s11, s12, s22 = cov.theta_stats2(_blocks(P), h1, h2, r)
    Pb, dx = cov.theta_update2(
        _blocks(P), h1, h2, y[0], y[1], s11, s12, s22, (0.0, 0.0, 1.0), 0, (0.0, 0.0, 1.0), 0, 1.0
    )
    H = np.zeros((2, 6))
    H[0, :3], H[1, :3] = h1, h2
    x_ref, P_ref = _filterpy_update(P, H, y, r * np.eye(2))
    np.testing.assert_allclose(dx, x_ref, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(_full(Pb), P_ref, rtol=1e-9, atol=1e-16)
    assert cov.nis2(s11, s12, s22, y[0], y[1]) == pytest.approx(
        y @ np.linalg.solve(H @ P @ H.T + r * np.eye(2), y)
    )


def test_one_row_attitude_update_equals_filterpy():
    P = _spd(6)
    h = tuple(RNG.standard_normal(3))
    y, r = 0.02, 3e-4
    s = cov.theta_stats1(_blocks(P), h, r)
    Pb, dx = cov.theta_update1(_blocks(P), h, y, s, (0.0, 0.0, 1.0), 0, (0.0, 0.0, 1.0), 0, 1.0)
    H = np.zeros((1, 6))
    H[0, :3] = h
    x_ref, P_ref = _filterpy_update(P, H, [y], np.array([[r]]))
    np.testing.assert_allclose(dx, x_ref, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(_full(Pb), P_ref, rtol=1e-9, atol=1e-16)


@pytest.mark.parametrize("on_bias", [True, False])
def test_whole_block_update_equals_filterpy(on_bias):
    """H = [0, I] (the zero-rate update) and H = [I, 0] (an absolute attitude, the aid)."""
    from esekf.kernel import update

    P = _spd(6)
    y = tuple(RNG.normal(0, 1e-3, 3))
    r = 4e-4
    kind = update.IDENT_BIAS if on_bias else update.IDENT_THETA
    nis, _, _, _, _, S, Si = update._stats(_blocks(P), kind, y, y, y, r)
    Pb, dx = cov.ident_update(_blocks(P), on_bias, y, S, Si)
    H = np.hstack([np.zeros((3, 3)), np.eye(3)] if on_bias else [np.eye(3), np.zeros((3, 3))])
    x_ref, P_ref = _filterpy_update(P, H, y, r * np.eye(3))
    np.testing.assert_allclose(dx, x_ref, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(_full(Pb), P_ref, rtol=1e-9, atol=1e-16)
    assert nis == pytest.approx(np.array(y) @ np.linalg.solve(H @ P @ H.T + r * np.eye(3), y))


@pytest.mark.parametrize(("mode", "cb"), [(1, 1.0), (2, 1.0), (1, 0.3), (2, 0.0)])
def test_projected_gain_gets_the_joseph_covariance(mode, cb):
    """With the gain projected (heading/tilt decoupling, attitude and bias rows each along
    their own axis) and its bias rows scaled by cb, P is what the Joseph form gives for that
    gain: (I - K H) P (I - K H)^T + K R K^T, computed here with plain numpy."""
    P = _spd(6)
    h1, h2 = tuple(RNG.standard_normal(3)), tuple(RNG.standard_normal(3))
    u = quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:]
    y = RNG.normal(0, 0.01, 2)
    r = 2e-4
    s11, s12, s22 = cov.theta_stats2(_blocks(P), h1, h2, r)
    ub = quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:]
    Pb, dx = cov.theta_update2(
        _blocks(P), h1, h2, y[0], y[1], s11, s12, s22, tuple(u), mode, tuple(ub), mode, cb
    )
    H = np.zeros((2, 6))
    H[0, :3], H[1, :3] = h1, h2
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(2))
    proj = np.eye(3) - np.outer(u, u) if mode == 1 else np.outer(u, u)
    proj_b = np.eye(3) - np.outer(ub, ub) if mode == 1 else np.outer(ub, ub)
    K[:3] = proj @ K[:3]
    K[3:] = cb * proj_b @ K[3:]
    I_KH = np.eye(6) - K @ H
    P_ref = I_KH @ P @ I_KH.T + K @ (r * np.eye(2)) @ K.T
    np.testing.assert_allclose(_full(Pb), P_ref, rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(dx, K @ y, rtol=1e-10, atol=1e-16)
    if mode == 1:
        assert abs(np.dot(dx[:3], u)) < 1e-15  # no correction about u
    else:
        assert np.linalg.norm(np.cross(dx[:3], u)) < 1e-15  # correction only about u


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.05, 0.0999, 0.1001, 0.7, 2.5])
def test_undelay_turns_the_field_by_the_rate_over_the_delay(angle):
    """m_now = Exp(-(w - b) delay) m, against quatlib's exact rotation, on both sides of
    the series branch (0.1 rad)."""
    from esekf.kernel.layout import A_GYR_LAST, N_AUX, N_X, X_B

    rng = np.random.default_rng(7)
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    delay = 0.013
    bias = np.array([0.01, -0.02, 0.005])
    x = np.zeros(N_X)
    x[X_B : X_B + 3] = bias
    aux = np.zeros(N_AUX)
    aux[A_GYR_LAST : A_GYR_LAST + 3] = bias + axis * angle / delay
    m = np.array([12.0, -30.0, 25.0])
    got = np.array(models_mag._undelay((m[0], m[1], m[2]), x, aux, delay))
    want = quatlib.rotate(quatlib.Exp(-axis * angle), m)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.linalg.norm(m))
    # a negative delay (the smoother's backward pass) turns the other way
    back = np.array(models_mag._undelay((got[0], got[1], got[2]), x, aux, -delay))
    np.testing.assert_allclose(back, m, rtol=0, atol=1e-9 * np.linalg.norm(m))


@pytest.mark.parametrize("kind", ["rows1", "rows2", "theta", "bias"])
def test_update_with_offset_states_equals_filterpy(kind):
    """The generic update of all blocks (with the magnetometer offset's states) against
    filterpy's dense 9-state update, for each kind of measurement; the offset parts of the
    rows are nonzero for the ROWS kinds, as the magnetometer's are."""
    from esekf.kernel import update

    P = _spd(9)
    h1, h2 = tuple(RNG.standard_normal(3)), tuple(RNG.standard_normal(3))
    o1, o2 = tuple(RNG.standard_normal(3) * 0.02), tuple(RNG.standard_normal(3) * 0.02)
    r = 3e-4
    kinds = {"rows1": update.ROWS1, "rows2": update.ROWS2, "theta": update.IDENT_THETA}
    k = kinds.get(kind, update.IDENT_BIAS)
    m = {"rows1": 1, "rows2": 2}.get(kind, 3)
    y = tuple(RNG.normal(0, 0.01, m)) + (0.0,) * (3 - m)
    H = np.zeros((m, 9))
    if kind == "theta":
        H[:, :3] = np.eye(3)
    elif kind == "bias":
        H[:, 3:6] = np.eye(3)
    else:
        H[0, :3], H[0, 6:] = h1, o1
        if m == 2:
            H[1, :3], H[1, 6:] = h2, o2
    rows = update._rows(k, h1, h2, o1, o2)
    nis, S, Si, M = update._stats_full(_blocks(P), rows, y, r)
    Pb, dx = cov.full_update(_blocks(P), M, y, S, Si, update.NO_GAIN)
    x_ref, P_ref = _filterpy_update(P, H, y[:m], r * np.eye(m))
    np.testing.assert_allclose(dx[:9], x_ref, rtol=1e-9, atol=1e-16)
    assert not np.any(dx[9:])  # no scale states: no scale correction
    np.testing.assert_allclose(_full9(Pb), P_ref, rtol=1e-9, atol=1e-16)
    assert nis == pytest.approx(np.array(y[:m]) @ np.linalg.solve(H @ P @ H.T + r * np.eye(m), y[:m]))


@pytest.mark.parametrize(("mode", "cb"), [(1, 1.0), (2, 0.3)])
def test_projected_gain_with_offset_states_gets_the_joseph_covariance(mode, cb):
    """As test_projected_gain_gets_the_joseph_covariance, on the 9-state update: the
    attitude and bias rows of K projected (bias scaled), the offset's rows optimal."""
    from esekf.kernel import update

    P = _spd(9)
    h1, h2 = tuple(RNG.standard_normal(3)), tuple(RNG.standard_normal(3))
    o1, o2 = tuple(RNG.standard_normal(3) * 0.02), tuple(RNG.standard_normal(3) * 0.02)
    u = quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:]
    ub = quatlib.normalize(np.r_[0.0, RNG.standard_normal(3)])[1:]
    y = (*RNG.normal(0, 0.01, 2), 0.0)
    r = 2e-4
    rows = update._rows(update.ROWS2, h1, h2, o1, o2)
    _, S, Si, M = update._stats_full(_blocks(P), rows, y, r)
    Pb, dx = cov.full_update(_blocks(P), M, y, S, Si, (tuple(u), mode, tuple(ub), mode, cb))
    H = np.zeros((2, 9))
    H[0, :3], H[0, 6:], H[1, :3], H[1, 6:] = h1, o1, h2, o2
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(2))
    proj = np.eye(3) - np.outer(u, u) if mode == 1 else np.outer(u, u)
    proj_b = np.eye(3) - np.outer(ub, ub) if mode == 1 else np.outer(ub, ub)
    K[:3] = proj @ K[:3]
    K[3:6] = cb * proj_b @ K[3:6]
    I_KH = np.eye(9) - K @ H
    P_ref = I_KH @ P @ I_KH.T + K @ (r * np.eye(2)) @ K.T
    np.testing.assert_allclose(_full9(Pb), P_ref, rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(dx[:9], K @ np.array(y[:2]), rtol=1e-10, atol=1e-16)
