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
the bias each on its own block (see :func:`esekf.smoother_passes.fuse` for why not jointly). The backward
filter's gyro bias is minus the forward one; without a magnetometer its heading is
arbitrary and is first turned (about the vertical, which the filter cannot see) onto the
forward heading at the last sample.

Why both, and how they are combined (the figures behind each choice are in
docs/benchmarks.md).
- Heading: the magnetometer's disturbance defences learn the field reference from the start
  of the log, the backward filter from the end, and the backward filter can hold a few
  degrees of heading error with a small sigma, which the fusion would then trust. So the
  heading comes from RTS.
- Inclination: the two-filter fusion and RTS err differently from log to log, because RTS
  assumes white measurement noise while the low-passed accelerometer's is coloured; their
  mean is a little better than either.
- Hence ``method="average"`` (the default): the inclination of the geodesic midpoint of
  the RTS and the two-filter attitudes, with the RTS heading (the midpoint turned about
  the world vertical onto the RTS heading; that turn leaves the inclination unchanged).
  ``"combined"`` keeps the two-filter inclination with the RTS heading instead.
- The reported attitude is carried over ``imu_delay`` once, after smoothing, by the rate of
  the interval the delay reaches into (the next sample's gyro).
- Then, in 9D without aiding streams, the heading's slow part is the forward filter's
  (:mod:`esekf.smoother_heading`): RTS, like the forward filter, models the magnetometer's
  error as white, and averaging the field over the whole log spreads a real
  magnetometer's orientation-dependent error (see :mod:`esekf.field_heading`) over all of
  it; the future helps the heading at short time scales. ``heading_tau`` sets the split
  (None: the RTS heading itself).
- Aiding streams: the forward pass applies them (RTS then smooths what they measured) and
  the reversed filter applies each measurement at its own sample, backwards, with its own
  gate and alignment state (its world's yaw in the aid's is estimated at its first
  measurement, the log's last).

Memory: what the forward filter's results take (see :func:`smooth`: the backward sweep
holds the 6x6 matrices of one segment at a time, and runs the forward filter twice).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

import quatlib
from esekf.aid import AidArrays
from esekf.config import FilterConfig
from esekf.imu_delay import carried
from esekf.kernel import layout
from esekf.log import ImuLog
from esekf.metrics import heading_difference
from esekf.results import Records, Results, from_kernel
from esekf.smoother_heading import (
    HEADING_TAU,
    forward_weight,
    heading_correction,
    heading_variance,
    with_forward_heading,
)

__all__ = ["smooth"]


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


def _heading_turn(q_f_last, q_b_last):
    """The turn about the world vertical that puts the backward trajectory's heading onto
    the forward one at the last sample (6D: the backward filter's heading is arbitrary and
    unobservable)."""
    return quatlib.Exp(np.array([0.0, 0.0, float(heading_difference(q_f_last, q_b_last))]))


def _turned(turn, q_b, P_b, global_error):
    """q_b and P_b turned by ``turn`` (see :func:`_heading_turn`)."""
    q_b = quatlib.product(turn, q_b)
    if global_error:
        # a world-frame error turns with the world: Rz P Rz^T on the attitude rows/columns
        T = np.eye(6)
        T[0:3, 0:3] = quatlib.to_matrix(turn)
        P_b = T @ P_b @ T.T
    return np.ascontiguousarray(q_b), P_b


def _diag(P):
    return np.einsum("nii->ni", P).copy()  # einsum gives a view of the diagonals


SEGMENT = 1 << 15  # samples whose matrices the backward sweep holds at a time


def smooth(
    log: ImuLog,
    config: FilterConfig | None = None,
    *,
    method: str = "average",
    progress: Callable[[int, int], None] | None = None,
    segment: int = SEGMENT,
    heading_tau: float | None = HEADING_TAU,
    aids: Sequence[AidArrays] | None = None,
) -> Results:
    """Smoothed attitude, bias and sigma per sample over a whole log (see the module
    docstring). method: ``"average"`` (default: the mean inclination of RTS and the
    two-filter fusion, with the RTS heading and bias), ``"combined"`` (the two-filter
    inclination with the RTS heading and bias), ``"rts"`` or ``"two-filter"``. sigma: the
    attitude's from the fused two-filter covariance (RTS's for ``"rts"``; for ``"average"``
    the mean of the two variances, a bound on the midpoint's whatever the two errors'
    correlation), the bias's from the method that gave the bias. The innovations and flags
    are the forward pass's.

    Memory. The forward pass keeps only its state at the start of every ``segment``
    samples; the backward sweep then takes the segments last to first, runs the forward
    filter again over one from its checkpoint (the same compiled loop from the same state:
    the same numbers) to get the matrices RTS needs, and the backward filter and the fusion
    over it. So the matrices are held for one segment, and the whole log costs what the
    forward filter's results cost, whatever ``segment`` is (the results are identical).
    progress: called with (done, total) over both sweeps.

    heading_tau (s; ``"average"`` and ``"combined"`` with the magnetometer): the heading is
    the forward filter's over time scales above it and the smoothed one below
    (esekf.smoother_heading); 0: the forward heading, None: the RTS heading (as in 6D and
    with aiding streams, whose absolute heading is not the magnetometer's).

    aids: aiding streams as for esekf.run.run_filter (None: the log's own, ``()``: none).
    The forward pass applies them, so RTS smooths what they measured; the time-reversed
    filter applies each measurement at its own sample, backwards, with its own gate and
    alignment state. Results.aids holds the forward pass's (as the innovations and flags).
    """
    from esekf.kernel.arrays import new_state
    from esekf.native import entry
    from esekf.run import AidInputs, log_aids

    # the compiled passes: the native library's where it holds them (no numba import), else numba's
    run_log, run_log_recording = entry("run_log"), entry("run_log_recording")
    backward, fuse, with_heading_of = entry("smooth_backward"), entry("smooth_fuse"), entry("smooth_heading")

    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if segment < 1:
        raise ValueError(f"segment: expected at least 1 sample, got {segment}")
    if heading_tau is not None and not heading_tau >= 0.0:
        raise ValueError(f"heading_tau: expected seconds >= 0 or None, got {heading_tau!r}")
    config = config or FilterConfig()
    if not log.has_mag and config.use_mag:
        config = config.with_overrides(use_mag=False)
    n = len(log)
    ad = AidInputs(log_aids(log) if aids is None else aids, n)
    p = config.to_params()
    global_error = config.error == "global"
    t, gyr, acc = log.t_ns, log.gyr_b, log.acc_b
    mag = log.mag_b if config.use_mag else None
    mag_new = log.mag_new if config.use_mag else None
    no_mag, no_mag_new = np.zeros((0, 3)), np.zeros(0, dtype=np.bool_)
    rts, fused = method != "two-filter", method != "rts"
    # the smoothed heading's departure from the forward one, per sample (esekf.smoother_heading)
    # (9D only: the reason is the magnetometer's; in 6D the heading is the gyro's, and RTS's)
    blend = config.use_mag and not ad.aids and heading_tau is not None and method in ("average", "combined")
    delta = np.empty(n) if blend else None
    v_head = np.empty(n) if blend else None
    report = progress or (lambda done, total: None)

    def dt_into(a: int, e: int) -> np.ndarray:
        """Seconds into samples a..e-1 (0 for the first), as esekf.kernel.loop.time_steps."""
        d = np.zeros(e - a)
        lo = max(a, 1)
        d[lo - a :] = np.diff(t[lo - 1 : e]).astype(np.float64) * 1e-9
        return d

    def forward(a: int, e: int, state, aid_st, aid_out, qf, bf, recs_out, flags_out) -> None:
        m = e - a
        run_log_recording(
            dt_into(a, e), gyr[a:e], acc[a:e], no_mag if mag is None else mag[a:e],
            no_mag_new if mag is None else mag_new[a:e], p, *state, qf[:m], bf[:m], recs_out,
            flags_out, P_post[:m], x_prior[:m], P_prior[:m], F[:m], *ad.chunk(a, e, aid_st, aid_out),
        )

    def reversed_aids(a: int, e: int, aid_st, aid_out) -> tuple[np.ndarray, ...]:
        """The aiding arguments of the reversed run over samples e-1 .. a: forward sample i
        is its sample e-1-i, the measurements in reversed order."""
        j0, j1 = np.searchsorted(ad.idx, (a, e))
        c = np.ascontiguousarray
        return (c((e - 1 - ad.idx[j0:j1])[::-1]), c(ad.sid[j0:j1][::-1]), c(ad.q[j0:j1][::-1]), ad.par,
                aid_st, aid_out[: j1 - j0])  # fmt: skip

    # one segment's work space; row m holds the sample after the segment
    rows = min(segment, n) + 1
    qf, bf = np.empty((rows, 4)), np.empty((rows, 3))
    P_post, x_prior = np.empty((rows, 6, 6)), np.empty((rows, 7))
    P_prior, F = np.empty((rows, 6, 6)), np.empty((rows, 6, 6))
    q_out, b_out, var = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 6))
    records = Records.for_params(n, p)
    flags = np.empty(n, dtype=np.uint32)
    starts = list(range(0, n, segment))

    # the segment's record rows, taken into their fields (see Records) after the forward sweep
    recs_tmp, flags_tmp = np.empty((rows, layout.N_REC)), np.empty(rows, dtype=np.uint32)

    start = time.perf_counter()
    state = new_state(p)
    aid_st, aid_tmp = ad.fresh_state(), np.empty_like(ad.out)  # the re-runs' outputs: aid_tmp
    checkpoints = []
    for a in starts:
        e = min(n, a + segment)
        checkpoints.append((tuple(s.copy() for s in state), aid_st.copy()))
        forward(a, e, state, aid_st, ad.out, qf, bf, recs_tmp[: e - a], flags[a:e])
        records.store(a, recs_tmp[: e - a])
        report(e, 2 * n)

    if rts:
        q_r, b_r, P_r = np.empty((rows, 4)), np.empty((rows, 3)), np.empty((rows, 6, 6))
    if fused:
        # the filter over the reversed log: a field that lags the gyro forwards is ahead of
        # it backwards; the state itself, not the reported attitude (the result is carried
        # over imu_delay once, forwards, below)
        back = config.with_overrides(mag_delay=-config.mag_delay, imu_delay=0.0)
        p_b = back.to_params()
        state_b = new_state(p_b)
        aid_st_b = ad.fresh_state()
        qb, bb, varb = np.empty((rows, 4)), np.empty((rows, 3)), np.empty((rows, 6))
        covb = np.empty((rows, 6, 6))
        q2, b2, P2 = np.empty((rows, 4)), np.empty((rows, 3)), np.empty((rows, 6, 6))
        turn = None
    after = None  # the sample after the segment: its prior, transition and RTS estimate
    final_P = None
    for s in range(len(starts) - 1, -1, -1):
        a = starts[s]
        e = min(n, a + segment)
        m = e - a
        state_a, aid_st_a = checkpoints[s]
        forward(a, e, tuple(c.copy() for c in state_a), aid_st_a.copy(), aid_tmp, qf, bf, recs_tmp[:m],
                flags_tmp[:m])  # fmt: skip
        if rts:
            if after is None:  # the log's last sample: smoothed = filtered
                q_r[m - 1], b_r[m - 1], P_r[m - 1] = qf[m - 1], bf[m - 1], P_post[m - 1]
                k = m
            else:
                x_prior[m], P_prior[m], F[m], q_r[m], b_r[m], P_r[m] = after
                k = m + 1
            backward(qf[:k], bf[:k], P_post[:k], x_prior[:k], P_prior[:k], F[:k], global_error,
                     q_r[:k], b_r[:k], P_r[:k])
            after = tuple(v[0].copy() for v in (x_prior, P_prior, F, q_r, b_r, P_r))
        if fused:
            # samples e-1 .. a backwards: the step into forward sample i (from i+1)
            # integrates -gyr[i+1] over the interval t[i+1] - t[i] (see _reversed)
            i = np.arange(e - 1, a - 1, -1)
            i_next = np.minimum(i + 1, n - 1)
            run_log(
                (t[i_next] - t[i]).astype(np.float64) * 1e-9, -gyr[i_next], acc[i],
                no_mag if mag is None else mag[i], no_mag_new if mag is None else mag_new[i],
                p_b, *state_b, qb[:m], bb[:m], varb[:m], recs_tmp[:m], flags_tmp[:m], covb[:m],
                *reversed_aids(a, e, aid_st_b, aid_tmp),
            )
            # forward order, the bias (and its cross-covariance) in the forward sign
            q_b = np.ascontiguousarray(qb[:m][::-1])
            b_b = np.ascontiguousarray(-bb[:m][::-1])
            P_b = covb[:m][::-1].copy()
            P_b[:, 0:3, 3:6] *= -1.0
            P_b[:, 3:6, 0:3] *= -1.0
            if not config.use_mag:
                if turn is None:
                    turn = _heading_turn(qf[m - 1], q_b[-1])
                q_b, P_b = _turned(turn, q_b, P_b, global_error)
            fuse(qf[:m], bf[:m], P_post[:m], q_b, b_b, P_b, global_error, q2[:m], b2[:m], P2[:m])
        if final_P is None:
            final_P = (P2 if fused else P_r)[m - 1].copy()
        if method == "rts":
            q_s, b_s, v_s = q_r[:m], b_r[:m], _diag(P_r[:m])
        else:
            q_s, b_s, v_s = q2[:m], b2[:m], _diag(P2[:m])
        if method == "average":
            # the geodesic midpoint; (P_a + P_b) / 2 bounds the midpoint's variance whatever
            # the two errors' correlation, since ((s_a + s_b) / 2)^2 <= (s_a^2 + s_b^2) / 2
            d = quatlib.boxminus_right(q_s, q_r[:m])
            mid = quatlib.normalize(quatlib.boxplus_right(q_r[:m], 0.5 * d))
            with_heading_of(mid, q_r[:m], q_s)  # the RTS heading, as for "combined"
            v_s[:, 0:3] = 0.5 * (v_s[:, 0:3] + np.einsum("nii->ni", P_r[:m, 0:3, 0:3]))
        elif method == "combined":
            with_heading_of(q_s.copy(), q_r[:m], q_s)
        if method in ("average", "combined"):
            # the bias (and its sigma) from RTS: better than the fused one on simulated truth
            b_s = b_r[:m]
            v_s[:, 3:6] = np.einsum("nii->ni", P_r[:m, 3:6, 3:6])
        if delta is not None:
            delta[a:e] = heading_correction(q_s, qf[:m])
            v_head[a:e] = heading_variance(qf[:m], P_post[:m], global_error)
        # carried over imu_delay by the rate of the interval the delay reaches into: for a
        # lag, the next sample's gyro (see esekf.imu_delay.carried's offline form)
        d_s = config.imu_delay
        g = gyr[np.minimum(np.arange(a, e) + 1, n - 1)] if d_s > 0.0 else gyr[a:e]
        q_out[a:e] = carried(q_s, b_s, g, d_s)
        b_out[a:e] = b_s
        var[a:e] = v_s
        report(2 * n - a, 2 * n)
    if delta is not None:
        # a turn about the world vertical: it commutes with the carry over imu_delay (a
        # body-frame turn on the right)
        with_forward_heading(q_out, delta, t, heading_tau, forward_weight(v_head), out=q_out)
    return from_kernel(
        t,
        q_out,
        b_out,
        var,
        flags,
        records,
        config,
        final_P,
        elapsed_s=time.perf_counter() - start,
        meta={"smoothed": method},
        aids=ad.results(aid_st, ad.out),
    )
