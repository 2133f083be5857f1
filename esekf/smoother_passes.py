"""The smoother's compiled passes (esekf.smoother): the RTS backward pass, the two-filter
fusion and the heading swap of the smoothed attitude.

Apart from esekf.smoother so that a smoothed run with the native library (esekf.native),
which holds these passes, imports no numba.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel.jit import compiled
from esekf.kernel.rot import boxminus, boxplus, difference, qmul_h, qnormalize, rotmat_h

__all__ = ["backward", "fuse", "with_heading_of"]


@compiled(inline="always")
def _spd_solve(S, B, L, X):
    """X = S^-1 B for a symmetric positive definite S (Cholesky, in place into L and X;
    no allocation: LAPACK's per-call overhead dominated the 6x6 solves)."""
    m = S.shape[0]
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = np.sqrt(max(s, 1e-300))
        L[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for c in range(B.shape[1]):
        for i in range(m):  # forward: L y = b
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):  # back: L^T x = y
            s = X[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]


@compiled(inline="always")
def _matmul(A, B, out):
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@compiled()
def backward(q_post, b_post, P_post, x_prior, P_prior, F, global_error, q_s, b_s, P_s):
    """RTS backward pass (see the module docstring) over rows n-2 .. 0, from the smoothed
    row n-1 the caller has set (the posterior at the log's end, or the first row of the
    segment after); quaternions Hamilton q_wb."""
    n = q_s.shape[0]
    e = np.empty(6)
    d = np.empty(6)
    L = np.zeros((6, 6))
    Ct = np.empty((6, 6))
    FP = np.empty((6, 6))
    D = np.empty((6, 6))
    CD = np.empty((6, 6))
    M = np.empty((6, 6))
    for k in range(n - 2, -1, -1):
        Pp = P_prior[k + 1]
        # C^T = Pp^-1 F P_k|k (all symmetric but F), by a Cholesky solve
        _matmul(F[k + 1], P_post[k], FP)
        _spd_solve(Pp, FP, L, Ct)
        e[0:3] = boxminus(q_s[k + 1], x_prior[k + 1, 0:4], global_error, False)
        for i in range(3):
            e[3 + i] = b_s[k + 1, i] - x_prior[k + 1, 4 + i]
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += Ct[j, i] * e[j]
            d[i] = s
        q_s[k] = qnormalize(boxplus(q_post[k], d[0:3], global_error, False))
        for i in range(3):
            b_s[k, i] = b_post[k, i] + d[3 + i]
        # P_s,k = P_k|k + C (P_s,k+1 - P_k+1|k) C^T
        for i in range(6):
            for j in range(6):
                D[i, j] = P_s[k + 1, i, j] - Pp[i, j]
        _matmul(Ct.T, D, CD)
        _matmul(CD, Ct, M)
        for i in range(6):
            for j in range(6):
                P_s[k, i, j] = P_post[k, i, j] + 0.5 * (M[i, j] + M[j, i])


@compiled(inline="always")
def _block_gain(Af, Ab, d, lo, hi, L, Kt, dx, K):
    """The fusion gain of the components lo:hi alone, K = Af (Af + Ab)^-1 on that block,
    into K[lo:hi, lo:hi], and dx[lo:hi] = K d."""
    m = hi - lo
    S = np.empty((m, m))
    A = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            A[i, j] = 0.5 * (Af[lo + i, lo + j] + Af[lo + j, lo + i])
            S[i, j] = A[i, j] + 0.5 * (Ab[lo + i, lo + j] + Ab[lo + j, lo + i])
    _spd_solve(S, A, L, Kt)  # K^T = S^-1 Af (both symmetric)
    for i in range(m):
        s = 0.0
        for j in range(m):
            K[lo + i, lo + j] = Kt[j, i]
            s += Kt[j, i] * d[lo + j]
        dx[lo + i] = s


@compiled(inline="always")
def _joseph(Af, Ab, K, T, P):
    """P = (I - K) Af (I - K)^T + K Ab K^T: the covariance of the fused estimate for any
    gain K, the two estimates independent (3x3; T is work space)."""
    for i in range(3):
        for j in range(3):
            T[i, j] = (1.0 if i == j else 0.0) - K[i, j]
    for i in range(3):
        for j in range(i, 3):
            s = 0.0
            for a in range(3):
                for c in range(3):
                    s += T[i, a] * Af[a, c] * T[j, c] + K[i, a] * Ab[a, c] * K[j, c]
            P[i, j] = s
            P[j, i] = s


@compiled()
def fuse(q_f, b_f, P_f, q_b, b_b, P_b, global_error, q_s, b_s, P_s):
    """Two-filter fusion per sample (see the module docstring); the backward arrays are in
    forward time order with the bias already in the forward sign.

    The gains are decoupled, as the filter's own updates are: the tilt (world x, y), the
    heading (world z) and the bias are fused each on its own block, and the covariance of
    the result follows in Joseph form. The forward and backward covariances are both
    overconfident in places (on simulated truth, tilt sigmas of 0.03 degrees against
    1-degree errors, correlated 0.7 with the heading), and a joint gain turned such a tilt
    disagreement into a 100-degree heading jump.
    """
    n = q_f.shape[0]
    d = np.empty(3)
    dx = np.empty(3)
    L = np.zeros((3, 3))
    Kt = np.empty((3, 3))
    K = np.zeros((3, 3))
    T = np.empty((3, 3))
    Pw = np.empty((3, 3))
    Af = np.empty((3, 3))
    Ab = np.empty((3, 3))
    for k in range(n):
        qf = q_f[k]
        # world-frame attitude errors: local error covariances turn by R_wb
        R = rotmat_h(qf)  # row-major R_wb
        Rb = rotmat_h(q_b[k])
        for i in range(3):
            for j in range(3):
                if global_error:
                    Af[i, j] = P_f[k, i, j]
                    Ab[i, j] = P_b[k, i, j]
                else:
                    sf = 0.0
                    sb = 0.0
                    for a in range(3):
                        for c in range(3):
                            sf += R[3 * i + a] * P_f[k, a, c] * R[3 * j + c]
                            sb += Rb[3 * i + a] * P_b[k, a, c] * Rb[3 * j + c]
                    Af[i, j] = sf
                    Ab[i, j] = sb
        d[:] = boxminus(q_b[k], qf, True, False)
        K[:, :] = 0.0
        _block_gain(Af, Ab, d, 0, 2, L, Kt, dx, K)
        _block_gain(Af, Ab, d, 2, 3, L, Kt, dx, K)
        _joseph(Af, Ab, K, T, Pw)
        q_s[k] = qnormalize(boxplus(qf, dx, True, False))
        for i in range(6):
            for j in range(6):
                P_s[k, i, j] = 0.0
        for i in range(3):
            for j in range(3):
                if global_error:
                    P_s[k, i, j] = Pw[i, j]
                else:
                    s = 0.0
                    for a in range(3):
                        for c in range(3):
                            s += R[3 * a + i] * Pw[a, c] * R[3 * c + j]
                    P_s[k, i, j] = s
        # the bias: its own 3x3 block
        for i in range(3):
            d[i] = b_b[k, i] - b_f[k, i]
            for j in range(3):
                Af[i, j] = P_f[k, 3 + i, 3 + j]
                Ab[i, j] = P_b[k, 3 + i, 3 + j]
        K[:, :] = 0.0
        _block_gain(Af, Ab, d, 0, 3, L, Kt, dx, K)
        _joseph(Af, Ab, K, T, Pw)
        for i in range(3):
            b_s[k, i] = b_f[k, i] + dx[i]
            for j in range(3):
                P_s[k, 3 + i, 3 + j] = Pw[i, j]


@compiled()
def with_heading_of(q_tilt, q_heading, out):
    """q_tilt turned about the world vertical by the twist of q_heading (x) q_tilt^-1:
    the inclination of q_tilt, the heading of q_heading (Hamilton q_wb)."""
    for k in range(q_tilt.shape[0]):
        a = q_tilt[k]
        e = difference(q_heading[k], a, True, False)
        # swing-twist about z: the twist keeps the scalar and z parts
        n = np.sqrt(e[0] * e[0] + e[3] * e[3])
        if n < 1e-12:
            out[k] = a  # a half-turn about a horizontal axis: no twist is defined
            continue
        out[k] = qnormalize(qmul_h((e[0] / n, 0.0, 0.0, e[3] / n), a))
