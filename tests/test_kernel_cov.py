"""The kernel's blockwise covariance predict against the dense F P F^T + Q in plain numpy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from esekf.kernel import cov
from esekf.kernel.layout import A_MO_INIT, A_P_BO, A_P_OO, A_P_TO, N_AUX


def _t(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(x) for x in a.reshape(-1))


@settings(deadline=None, max_examples=60)
@given(st.integers(0, 2**32 - 1), st.floats(1e-8, 1e-2), st.floats(-1e-4, 1e-4), st.floats(1e-10, 1e-4))
def test_predict_is_the_dense_product(seed, q_tt, q_tb, q_bb):
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((6, 6))
    P = L @ L.T + 0.1 * np.eye(6)  # SPD, with a full attitude-bias cross block
    A = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    B = 0.01 * rng.standard_normal((3, 3))
    F = np.block([[A, B], [np.zeros((3, 3)), np.eye(3)]])
    Q = np.block([[q_tt * np.eye(3), q_tb * B], [q_tb * B.T, q_bb * np.eye(3)]])
    expect = F @ P @ F.T + Q
    aux = np.zeros(N_AUX)
    Pb = cov.load(P, aux, True)
    out = np.zeros((6, 6))
    cov.store(out, aux, cov.predict(Pb, _t(A), _t(B), q_tt, q_tb, q_bb, 1.0, False, cov.ZERO9, 0.0, False))
    np.testing.assert_allclose(out, expect, rtol=1e-12, atol=1e-14)
    assert not np.any(aux)  # no offset states: their blocks stay untouched


@settings(deadline=None, max_examples=40)
@given(st.integers(0, 2**32 - 1), st.floats(1e-8, 1e-2), st.floats(-1e-4, 1e-4), st.floats(1e-10, 1e-4),
       st.booleans())  # fmt: skip
def test_predict_world_is_the_dense_product_and_predict_with_a_identity(seed, q_tt, q_tb, q_bb, off):
    """The global error's predict (A = I, its products left out) against F P F^T + Q, with
    and without the offset's states, and bit for bit what the general predict gives for A = I."""
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((9, 9))
    P = L @ L.T + 0.1 * np.eye(9)
    B = 0.01 * rng.standard_normal((3, 3))
    Z, I3 = np.zeros((3, 3)), np.eye(3)
    F = np.block([[I3, B, Z], [Z, I3, Z], [Z, Z, I3]])
    Q = np.block([[q_tt * I3, q_tb * B, Z], [q_tb * B.T, q_bb * I3, Z], [Z, Z, 1e-3 * I3]])
    expect = F @ P @ F.T + Q
    aux = np.zeros(N_AUX)
    if off:
        aux[A_P_TO : A_P_TO + 9] = P[:3, 6:].ravel()
        aux[A_P_BO : A_P_BO + 9] = P[3:6, 6:].ravel()
        aux[A_P_OO : A_P_OO + 9] = P[6:, 6:].ravel()
        aux[A_MO_INIT] = 1.0
    Pb = cov.load(P[:6, :6].copy(), aux, True)
    got = cov.predict_world(Pb, _t(B), q_tt, q_tb, q_bb, 1e-3, off, cov.ZERO9, 0.0, False)
    assert got == cov.predict(Pb, _t(I3), _t(B), q_tt, q_tb, q_bb, 1e-3, off, cov.ZERO9, 0.0, False)
    out = np.zeros((6, 6))
    cov.store(out, aux, got)
    np.testing.assert_allclose(out, expect[:6, :6], rtol=1e-12, atol=1e-14)
    if off:
        for at, want in ((A_P_TO, expect[:3, 6:]), (A_P_OO, expect[6:, 6:])):
            np.testing.assert_allclose(aux[at : at + 9].reshape(3, 3), want, rtol=1e-12, atol=1e-14)
    else:
        assert not np.any(aux)


@settings(deadline=None, max_examples=40)
@given(st.integers(0, 2**32 - 1), st.floats(1e-8, 1e-2), st.floats(-1e-4, 1e-4), st.floats(1e-10, 1e-4),
       st.floats(1e-10, 1e-2))  # fmt: skip
def test_predict_with_offset_states_is_the_dense_product(seed, q_tt, q_tb, q_bb, q_oo):
    """F = [[A, B, 0], [0, I, 0], [0, 0, I]], the offset's blocks read from and written to aux."""
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((9, 9))
    P = L @ L.T + 0.1 * np.eye(9)
    A = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    B = 0.01 * rng.standard_normal((3, 3))
    Z, I3 = np.zeros((3, 3)), np.eye(3)
    F = np.block([[A, B, Z], [Z, I3, Z], [Z, Z, I3]])
    Q = np.block([[q_tt * I3, q_tb * B, Z], [q_tb * B.T, q_bb * I3, Z], [Z, Z, q_oo * I3]])
    expect = F @ P @ F.T + Q
    aux = np.zeros(N_AUX)
    aux[A_P_TO : A_P_TO + 9] = P[:3, 6:].ravel()
    aux[A_P_BO : A_P_BO + 9] = P[3:6, 6:].ravel()
    aux[A_P_OO : A_P_OO + 9] = P[6:, 6:].ravel()
    aux[A_MO_INIT] = 1.0
    out = np.zeros((6, 6))
    Pb = cov.load(P[:6, :6].copy(), aux, True)
    cov.store(out, aux, cov.predict(Pb, _t(A), _t(B), q_tt, q_tb, q_bb, q_oo, True, cov.ZERO9, 0.0, False))
    got = np.zeros((9, 9))
    got[:6, :6] = out
    got[:3, 6:] = aux[A_P_TO : A_P_TO + 9].reshape(3, 3)
    got[3:6, 6:] = aux[A_P_BO : A_P_BO + 9].reshape(3, 3)
    got[6:, 6:] = aux[A_P_OO : A_P_OO + 9].reshape(3, 3)
    got[6:, :6] = got[:6, 6:].T
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-14)


@settings(deadline=None, max_examples=30)
@given(st.integers(0, 2**32 - 1), st.sampled_from([-1.0, 1.0]))
def test_reset_with_offset_states_is_the_dense_product(seed, sign):
    """G P G^T with G = diag(I + sign [dtheta / 2]x, I, I) on all nine states."""
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((9, 9))
    P = L @ L.T + 0.1 * np.eye(9)
    dx = tuple(rng.normal(0, 0.05, 9))
    hx, hy, hz = (0.5 * sign * v for v in dx[:3])
    G = np.eye(9)
    G[:3, :3] = [[1.0, -hz, hy], [hz, 1.0, -hx], [-hy, hx, 1.0]]
    corners = ((0, 0), (0, 3), (3, 3), (0, 6), (3, 6), (6, 6))
    Pb = (*(_t(P[a : a + 3, b : b + 3]) for a, b in corners), *(cov.ZERO9,) * 4, True)
    got = cov.reset(Pb, dx + (0.0,) * 3, sign)
    expect = G @ P @ G.T
    assert not np.any(got[6:10])  # the scale's blocks (zero without its states) stay zero
    for blk, (a, b) in zip(got[:6], corners, strict=True):
        want = expect[a : a + 3, b : b + 3]
        np.testing.assert_allclose(np.reshape(blk, (3, 3)), want, rtol=1e-12, atol=1e-14)


def test_a_destroyed_offset_block_is_rebuilt_not_dropped():
    """With the offset's states on, a NaN in their variance (only reachable through destroyed
    numbers) is rebuilt by the guard at the next predict, and the filter goes on with the
    offset's states: it never drops to the 6-state arithmetic with the NaN kept in its state,
    and never emits NaN."""
    from esekf.config import FilterConfig
    from esekf.filter import Eskf
    from esekf.kernel.layout import A_MO
    from esekf.simulate import SimConfig, simulate

    log = simulate(SimConfig(duration_s=30.0, seed=1, mag_hard_iron_ut=(30.0, -20.0, 15.0))).log
    f = Eskf(FilterConfig(mag_offset_sigma=1.0, mag_offset_rw=0.002))
    dt = np.r_[0.0, np.diff(log.t_ns) * 1e-9]

    def run(i0, i1):
        for i in range(i0, i1):
            f.step(dt[i], log.gyr_b[i], log.acc_b[i], log.mag_b[i] if log.mag_new[i] else None)

    half = len(log) // 2
    run(0, half)
    f._aux[A_P_OO] = np.nan  # the offset's x variance destroyed
    run(half, half + 1)
    P9 = np.zeros((9, 9))
    P9[:6, :6] = f.covariance
    P9[:3, 6:] = f._aux[A_P_TO : A_P_TO + 9].reshape(3, 3)
    P9[3:6, 6:] = f._aux[A_P_BO : A_P_BO + 9].reshape(3, 3)
    P9[6:, 6:] = f._aux[A_P_OO : A_P_OO + 9].reshape(3, 3)
    P9[6:, :6] = P9[:6, 6:].T
    assert np.all(np.isfinite(P9))
    assert np.linalg.eigvalsh(P9).min() > 0.0
    o_mid = f._aux[A_MO : A_MO + 3].copy()
    run(half + 1, len(log))
    # still estimated: the offset moves on, through its x component too
    assert np.all(np.isfinite(f._aux[A_MO : A_MO + 3])) and f._aux[A_MO] != o_mid[0]
    assert np.all(np.isfinite(f.q_wb)) and np.isfinite(f._aux[A_P_OO])
