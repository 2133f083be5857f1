"""Offline smoothing: the forward ESKF, a backward Rauch-Tung-Striebel pass on the error
state (on SO(3)), and a backward-in-time filter fused with the forward one.

RTS. Forward, each sample keeps its prior (after predict) and posterior (after the updates)
nominal state and covariance, and the transition F into it. Backward, from the last sample:

    C_k      = P_k|k F_k+1^T P_k+1|k^-1
    e_k+1    = x_s,k+1 (-) x_k+1|k           (the smoothed state relative to the prior)
    x_s,k    = x_k|k (+) C_k e_k+1
    P_s,k    = P_k|k + C_k (P_s,k+1 - P_k+1|k) C_k^T

with (+)/(-) the filter's own error definition (local: q (x) Exp(dtheta); global:
Exp(dtheta) (x) q). Rauch, Tung, Striebel, AIAA J. 3(8), 1965; on manifolds as in Sola
(2017) sec. 6 (the error state is Euclidean, the nominal is not).

Two-filter. The same compiled filter runs over the time-reversed log (gyro negated and
shifted by one sample, so that each step integrates the interval it ends, backwards), and
its estimate at each sample is fused with the forward one by their covariances:

    d   = x_b (-) x_f,   K = P_f (P_f + P_b)^-1,   x = x_f (+) K d,   P = (I - K) P_f

(Fraser and Potter, IEEE TAC 14(4), 1969, in information-free form), for the attitude and
the bias each on its own block (see :func:`_fuse` for why not jointly). The backward
filter's gyro bias is minus the forward one; without a magnetometer its heading is
arbitrary and is first turned (about the vertical, which the filter cannot see) onto the
forward heading at the last sample.

Why both, and how they are combined. The figures below are the 19 BROAD development
trials with the shipped defaults (docs/benchmarks.md), mean RMSE in degrees.
- Heading: the magnetometer's disturbance defences learn the field reference from the start
  of the log, the backward filter from the end. It has been seen holding a few degrees of
  heading error with a tenth of a degree of sigma (trial 01), which the fusion then trusts.
  So RTS gives the heading (9D heading 1.39, two-filter 1.46).
- Inclination: the two-filter fusion is the better one (6D 0.41 against RTS's 0.46, and in
  every group), but the two errors differ from trial to trial, and their mean is better
  still on the whole, though only just: 6D 0.407 against 0.413. (With the configuration
  before the second-order low-pass, the two were about equal, 0.44 and 0.46, and their
  mean was 0.41.)
- Hence ``method="average"`` (the default): the inclination of the geodesic midpoint of
  the RTS and the two-filter attitudes, with the RTS heading (the midpoint turned about
  the world vertical onto the RTS heading; that turn leaves the inclination unchanged).
  9D total 1.479 against RTS 1.51 and two-filter 1.54. ``"combined"`` keeps the two-filter
  inclination with the RTS heading instead, and is within 0.01 of ``"average"`` (1.480).
- The reported attitude is carried over ``imu_delay`` once, after smoothing, by the rate of
  the interval the delay reaches into (the next sample's gyro).
- A correction to what this module said before ``imu_delay`` existed: there the two-filter
  inclination was far better than RTS's (0.54 against 0.62), and I put that down to the
  low-passed accelerometer's coloured noise, which RTS assumes white. Most of the gap was
  BROAD's IMU lagging its reference by about 0.7 samples, which costs RTS more than the
  fusion: the backward filter's estimates lag the reference less (6D, the output shift
  that scores best is half a sample for it, 0.75 for the forward filter). With the lag
  compensated, RTS gained 0.18 and the fusion 0.08.

Memory: at most about 1.7 kB per sample (six 6x6 matrices), so a 1M-sample log needs 1.7 GB.
"""

from __future__ import annotations

import time

import numpy as np

import quatlib
from esekf.config import FilterConfig
from esekf.imu_delay import carried
from esekf.kernel import layout
from esekf.kernel.jit import compiled
from esekf.log import ImuLog
from esekf.results import Results, from_kernel

__all__ = ["smooth"]


@compiled(inline="always")
def _qmul(a, b):
    return np.array(
        [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ]
    )


@compiled(inline="always")
def _exp(v):
    a = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if a < 1e-8:
        s = 0.5 - a * a / 48.0
        c = 1.0 - a * a / 8.0
    else:
        s = np.sin(0.5 * a) / a
        c = np.cos(0.5 * a)
    return np.array([c, s * v[0], s * v[1], s * v[2]])


@compiled(inline="always")
def _log(q):
    if q[0] < 0.0:
        q = -q
    n = np.sqrt(q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    if n < 1e-12:
        f = 2.0 / q[0]
    else:
        f = 2.0 * np.arctan2(n, q[0]) / n
    return np.array([f * q[1], f * q[2], f * q[3]])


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
def _backward(q_post, b_post, P_post, x_prior, P_prior, F, global_error, q_s, b_s, P_s):
    """RTS backward pass (see the module docstring); quaternions Hamilton q_wb."""
    n = q_post.shape[0]
    q_s[n - 1] = q_post[n - 1]
    b_s[n - 1] = b_post[n - 1]
    P_s[n - 1] = P_post[n - 1]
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
        qp = x_prior[k + 1, 0:4]
        conj = np.array([qp[0], -qp[1], -qp[2], -qp[3]])
        if global_error:
            e[0:3] = _log(_qmul(q_s[k + 1], conj))
        else:
            e[0:3] = _log(_qmul(conj, q_s[k + 1]))
        for i in range(3):
            e[3 + i] = b_s[k + 1, i] - x_prior[k + 1, 4 + i]
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += Ct[j, i] * e[j]
            d[i] = s
        dq = _exp(d[0:3])
        q = _qmul(dq, q_post[k]) if global_error else _qmul(q_post[k], dq)
        q_s[k] = q / np.sqrt(np.sum(q * q))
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
def _rotmat(q):
    """R_wb of a Hamilton q_wb."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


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
def _fuse(q_f, b_f, P_f, q_b, b_b, P_b, global_error, q_s, b_s, P_s):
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
        R = _rotmat(qf)
        Rb = _rotmat(q_b[k])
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
                            sf += R[i, a] * P_f[k, a, c] * R[j, c]
                            sb += Rb[i, a] * P_b[k, a, c] * Rb[j, c]
                    Af[i, j] = sf
                    Ab[i, j] = sb
        d[:] = _log(_qmul(q_b[k], np.array([qf[0], -qf[1], -qf[2], -qf[3]])))
        K[:, :] = 0.0
        _block_gain(Af, Ab, d, 0, 2, L, Kt, dx, K)
        _block_gain(Af, Ab, d, 2, 3, L, Kt, dx, K)
        _joseph(Af, Ab, K, T, Pw)
        q = _qmul(_exp(dx), qf)
        q_s[k] = q / np.sqrt(np.sum(q * q))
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
                            s += R[a, i] * Pw[a, c] * R[c, j]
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
def _with_heading_of(q_tilt, q_heading, out):
    """q_tilt turned about the world vertical by the twist of q_heading (x) q_tilt^-1:
    the inclination of q_tilt, the heading of q_heading (Hamilton q_wb)."""
    for k in range(q_tilt.shape[0]):
        a = q_tilt[k]
        e = _qmul(q_heading[k], np.array([a[0], -a[1], -a[2], -a[3]]))
        # swing-twist about z: the twist keeps the scalar and z parts
        n = np.sqrt(e[0] * e[0] + e[3] * e[3])
        if n < 1e-12:
            out[k] = a  # a half-turn about a horizontal axis: no twist is defined
            continue
        t = np.array([e[0] / n, 0.0, 0.0, e[3] / n])
        q = _qmul(t, a)
        out[k] = q / np.sqrt(np.sum(q * q))


METHODS = ("average", "combined", "rts", "two-filter")


def _reversed(t_ns, gyr, acc, mag, mag_new):
    """The log backwards in time, with increasing timestamps t[-1] - t[::-1] + t[0]: the
    step into reversed sample j (forward sample i = n-1-j, from i+1) integrates -gyr[i+1]
    over dt[i+1]."""
    g_r = np.empty_like(gyr)
    g_r[1:] = -gyr[::-1][:-1]
    g_r[0] = -gyr[-1]
    c = np.ascontiguousarray
    m_r = None if mag is None else c(mag[::-1])
    mn_r = None if mag_new is None else c(mag_new[::-1])
    return t_ns[-1] - t_ns[::-1] + t_ns[0], c(g_r), c(acc[::-1]), m_r, mn_r


def _backward_filter(log: ImuLog, config: FilterConfig):
    """The filter over the reversed log, returned in forward order with the bias (and its
    cross-covariance) in the forward sign."""
    from esekf.run import run_arrays

    mag, mag_new = (log.mag_b, log.mag_new) if config.use_mag else (None, None)
    t_r, g_r, a_r, m_r, mn_r = _reversed(log.t_ns, log.gyr_b, log.acc_b, mag, mag_new)
    # a field that lags the gyro forwards is ahead of it backwards
    # the state itself, not the reported attitude: smooth() carries the fused result over
    # imu_delay once, forwards
    back = config.with_overrides(mag_delay=-config.mag_delay, imu_delay=0.0)
    r = run_arrays(t_r, g_r, a_r, m_r, mn_r, back, store_cov=True)
    cov = r.cov[::-1].copy()
    cov[:, 0:3, 3:6] *= -1.0
    cov[:, 3:6, 0:3] *= -1.0
    return np.ascontiguousarray(r.q_wb[::-1]), np.ascontiguousarray(-r.bias[::-1]), cov


def _align_heading(q_f_last, q_b, P_b, global_error):
    """Turn the backward trajectory about the world vertical onto the forward heading at the
    last sample (6D: the backward filter's heading is arbitrary and unobservable)."""
    e = quatlib.product(q_f_last, quatlib.conjugate(q_b[-1]))
    turn = quatlib.Exp(np.array([0.0, 0.0, 2.0 * np.arctan2(e[3], e[0])]))
    q_b = quatlib.product(turn, q_b)
    if global_error:
        # a world-frame error turns with the world: Rz P Rz^T on the attitude rows/columns
        T = np.eye(6)
        T[0:3, 0:3] = quatlib.to_matrix(turn)
        P_b = T @ P_b @ T.T
    return np.ascontiguousarray(q_b), P_b


def smooth(log: ImuLog, config: FilterConfig | None = None, *, method: str = "average") -> Results:
    """Smoothed attitude, bias and sigma per sample over a whole log (see the module
    docstring). method: ``"average"`` (default: the mean inclination of RTS and the
    two-filter fusion, with the RTS heading and bias), ``"combined"`` (the two-filter
    inclination with the RTS heading and bias), ``"rts"`` or ``"two-filter"``. sigma: the
    attitude's from the fused two-filter covariance (RTS's for ``"rts"``; for ``"average"``
    the mean of the two variances, a bound on the midpoint's whatever the two errors'
    correlation), the bias's from the method that gave the bias. The innovations and flags
    are the forward pass's."""
    from esekf.kernel.loop import new_state, run_log_recording, time_steps

    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    config = config or FilterConfig()
    if not log.has_mag and config.use_mag:
        config = config.with_overrides(use_mag=False)
    n = len(log)
    p = config.to_params()
    global_error = config.error == "global"
    x, P, aux, rec = new_state(p)
    dt = time_steps(log.t_ns)
    mag = log.mag_b if config.use_mag else np.zeros((0, 3))
    mag_new = log.mag_new if config.use_mag else np.zeros(0, dtype=np.bool_)
    q = np.empty((n, 4))
    b = np.empty((n, 3))
    recs = np.empty((n, layout.N_REC))
    flags = np.empty(n, dtype=np.uint32)
    P_post = np.empty((n, 6, 6))
    x_prior = np.empty((n, 7))
    P_prior = np.empty((n, 6, 6))
    F = np.empty((n, 6, 6))
    start = time.perf_counter()
    run_log_recording(
        dt, log.gyr_b, log.acc_b, mag, mag_new, p, x, P, aux, rec, q, b, recs, flags, P_post, x_prior,
        P_prior, F,
    )
    # The JPL state q_bw holds the numbers of the Hamilton q_wb: both passes work on those.
    if method != "two-filter":
        q_r = np.empty_like(q)
        b_r = np.empty_like(b)
        P_r = np.empty_like(P_post)
        _backward(q, b, P_post, x_prior, P_prior, F, global_error, q_r, b_r, P_r)
    del F, x_prior
    if method == "rts":
        q_s, b_s, P_s = q_r, b_r, P_r
    else:
        q_b, b_b, P_b = _backward_filter(log, config)
        if not config.use_mag:
            q_b, P_b = _align_heading(q[-1], q_b, P_b, global_error)
        q_s = np.empty_like(q)
        b_s = np.empty_like(b)
        P_s = P_prior  # free once the RTS pass is done: reuse its memory
        _fuse(q, b, P_post, q_b, b_b, P_b, global_error, q_s, b_s, P_s)
    var = np.einsum("nii->ni", P_s).copy()  # einsum gives a view of the diagonals
    if method == "average":
        # the geodesic midpoint; (P_a + P_b) / 2 bounds the midpoint's variance whatever
        # the two errors' correlation, since ((s_a + s_b) / 2)^2 <= (s_a^2 + s_b^2) / 2
        e = quatlib.Log(quatlib.product(quatlib.conjugate(q_r), q_s))
        mid = quatlib.normalize(quatlib.product(q_r, quatlib.Exp(0.5 * e)))
        _with_heading_of(mid, q_r, q_s)  # the RTS heading, as for "combined"
        var[:, 0:3] = 0.5 * (var[:, 0:3] + np.einsum("nii->ni", P_r[:, 0:3, 0:3]))
    elif method == "combined":
        _with_heading_of(q_s.copy(), q_r, q_s)
    if method in ("average", "combined"):
        # the bias (and its sigma) from RTS: better than the fused one on simulated truth
        b_s = b_r
        var[:, 3:6] = np.einsum("nii->ni", P_r[:, 3:6, 3:6])
    q_s = carried(q_s, b_s, log.gyr_b, config.imu_delay, offline=True)
    return from_kernel(
        log.t_ns,
        q_s,
        b_s,
        var,
        flags,
        recs,
        config,
        P_s[-1].copy(),
        elapsed_s=time.perf_counter() - start,
        meta={"smoothed": method},
    )
