"""The error reset, through the injection: after x <- x (+) dx_hat the covariance must be the
one of the same true error re-expressed around the new nominal state.

The true state is x_hat (+) dx with dx ~ N(dx_hat, P) (the update's mean and covariance).
After the injection the new error is dx+ = x_true (-) x_new, an exact function of dx
(quatlib's Exp and Log in the error's own frame: body for the local error, world for the
global one); its Jacobian at dx_hat, by central differences, is the reset G, and the
covariance after the reset must be G P G^T. The first-order G of Sola (2017) sec. 6.3 and
7.3.3 (I -/+ [dtheta/2]x) agrees with it to O(|dtheta|^2); the other sign is O(|dtheta|) off.
"""

from __future__ import annotations

import numpy as np
import pytest

import quatlib
from esekf.config import FilterConfig
from esekf.kernel import models_acc, update
from esekf.kernel.layout import N_X, X_B, X_Q

EPS = 1e-6


def _blocks(P):
    """The kernel's blocks of P, without the magnetometer offset's or the gyro scale's states
    (zero blocks), as a run that may carry them (the general code) holds them."""
    z = (0.0,) * 9
    return (tuple(P[:3, :3].ravel()), tuple(P[:3, 3:].ravel()), tuple(P[3:, 3:].ravel()), z, z, z, z, z, z, z,
            True)  # fmt: skip


def _full(Pb) -> np.ndarray:
    P = np.zeros((6, 6))
    P[:3, :3] = np.reshape(Pb[0], (3, 3))
    P[:3, 3:] = np.reshape(Pb[1], (3, 3))
    P[3:, :3] = P[:3, 3:].T
    P[3:, 3:] = np.reshape(Pb[2], (3, 3))
    return P


def _hamilton_wb(x, convention) -> np.ndarray:
    q = np.array(x[X_Q : X_Q + 4])
    return quatlib.jpl_bw_to_hamilton_wb(q) if convention == "jpl" else q


def _true(q_wb, dtheta, error):
    e = quatlib.Exp(dtheta)
    return quatlib.product(q_wb, e) if error == "local" else quatlib.product(e, q_wb)


def _err(q_nominal, q_true, error):
    """q_true (-) q_nominal in the error's frame."""
    if error == "local":
        return quatlib.Log(quatlib.product(quatlib.conjugate(q_nominal), q_true))
    return quatlib.Log(quatlib.product(q_true, quatlib.conjugate(q_nominal)))


@pytest.mark.parametrize("convention", ["hamilton", "jpl"])
@pytest.mark.parametrize("error", ["local", "global"])
@pytest.mark.parametrize("size", [0.02, 0.2])
def test_covariance_after_injection_is_the_reparametrised_error(error, convention, size):
    rng = np.random.default_rng(11)
    p = FilterConfig(error=error, convention=convention).to_params()
    q_wb = quatlib.normalize(rng.standard_normal(4))
    bias = rng.normal(0.0, 0.01, 3)
    x = np.zeros(N_X)
    x[X_Q : X_Q + 4] = quatlib.hamilton_wb_to_jpl_bw(q_wb) if convention == "jpl" else q_wb
    x[X_B : X_B + 3] = bias
    A = rng.standard_normal((6, 6))
    P = A @ A.T * 1e-3 + np.eye(6) * 1e-4
    d = rng.standard_normal(3)
    dx_hat = np.r_[size * d / np.linalg.norm(d), rng.normal(0.0, 1e-3, 3)]

    P_after = _full(update.inject(x, _blocks(P), tuple(dx_hat), p))
    q_new = _hamilton_wb(x, convention)
    # the injection: the nominal moved by dx_hat in the error's own frame
    assert quatlib.angle_between(q_new, _true(q_wb, dx_hat[:3], error)) < 1e-12
    np.testing.assert_allclose(x[X_B : X_B + 3], bias + dx_hat[3:], rtol=0, atol=1e-15)

    # G: the new error as a function of the old one, by central differences at dx_hat
    G = np.eye(6)
    for j in range(3):
        h = np.zeros(3)
        h[j] = EPS
        G[:3, j] = (
            _err(q_new, _true(q_wb, dx_hat[:3] + h, error), error)
            - _err(q_new, _true(q_wb, dx_hat[:3] - h, error), error)
        ) / (2 * EPS)
    want = G @ P @ G.T
    # first order in |dtheta|: the neglected terms are below |dtheta|^2 / 2 of P; the wrong sign
    # would be |dtheta| off
    tol = (size**2 / 2 + 1e-7) * np.abs(P).max()
    np.testing.assert_allclose(P_after, want, rtol=0, atol=tol)
    # and the test tells the signs apart at this size: the other frame's G is far off
    other = 1.0 if error == "local" else -1.0
    G_other = np.eye(6)
    G_other[:3, :3] += other * 0.5 * quatlib.skew(dx_hat[:3])
    assert np.abs(G_other @ P @ G_other.T - want).max() > 3 * tol


@pytest.mark.parametrize("error", ["local", "global"])
def test_reset_sign_matters_through_a_real_update(error):
    """A full accelerometer update in the step API: the posterior covariance must equal the
    prior's Joseph update followed by the reparametrisation above (the measured error is
    large on purpose, so the reset's first-order term is visible)."""
    from esekf.filter import Eskf

    cfg = FilterConfig(error=error, acc_lp_tau=0.0, acc_gate=0.0, acc_inflation=0.0, init_tilt_sigma=0.3)
    f = Eskf(cfg)
    acc0 = np.array([0.0, 0.0, 9.81])
    f.initialize(np.zeros(3), acc0, None)
    q0, P0 = f.q_wb, f.covariance
    tilt = quatlib.Exp(np.array([0.25, -0.15, 0.0]))
    q_meas = quatlib.product(tilt, q0)  # the body is tilted by 0.29 rad in the world
    flags = f.update_acc(quatlib.rotate(quatlib.conjugate(q_meas), acc0), 0.01)
    assert "acc_used" in Eskf.flag_names(flags)
    q1 = f.q_wb
    dtheta = _err(q0, q1, error)
    assert np.linalg.norm(dtheta) > 0.05  # a large correction
    # the Kalman update's covariance before the reset, written out with numpy: the
    # decoupled gain projected off world up, bias rows scaled by acc_bias_gain (Joseph form)
    R = quatlib.to_matrix(q0)
    up = R[2] if error == "local" else np.array([0.0, 0.0, 1.0])  # world up in the error frame
    h = R.T @ np.array([0.0, 0.0, 1.0])
    e, ff = (np.array(v) for v in models_acc._tangent_basis(*h))
    if error == "local":
        H3 = np.stack([np.cross(e, h), np.cross(ff, h)])
    else:
        H3 = np.stack([np.cross(R @ e, [0, 0, 1.0]), np.cross(R @ ff, [0, 0, 1.0])])
    H = np.hstack([H3, np.zeros((2, 3))])
    r = (cfg.acc_noise / cfg.gravity) ** 2
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + r * np.eye(2))
    K[:3] = (np.eye(3) - np.outer(up, up)) @ K[:3]
    K[3:] *= cfg.acc_bias_gain
    I_KH = np.eye(6) - K @ H
    P_upd = I_KH @ P0 @ I_KH.T + K @ (r * np.eye(2)) @ K.T
    G = np.eye(6)
    for j in range(3):
        d = np.zeros(3)
        d[j] = EPS
        G[:3, j] = (
            _err(q1, _true(q0, dtheta + d, error), error) - _err(q1, _true(q0, dtheta - d, error), error)
        ) / (2 * EPS)
    want = G @ P_upd @ G.T
    got = f.covariance
    scale = np.abs(P_upd).max()
    np.testing.assert_allclose(got, want, rtol=0, atol=(np.linalg.norm(dtheta) ** 2 / 2 + 1e-9) * scale)
