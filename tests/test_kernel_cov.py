"""The kernel's blockwise covariance predict against the dense F P F^T + Q in plain numpy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from esekf.kernel import cov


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
    Pb = cov.load(P)
    out = np.zeros((6, 6))
    cov.store(out, cov.predict(Pb, _t(A), _t(B), q_tt, q_tb, q_bb))
    np.testing.assert_allclose(out, expect, rtol=1e-12, atol=1e-14)
