"""The one measurement update every model goes through.

A model supplies its innovation y (m <= 3 components, padded to three), its Jacobian by
structure and its noise R = r I; :func:`measure` does the rest: S and the NIS, the record,
the chi-square gate and its timeout (after which the sample is forced in and the covariance
reopened first), the gain, the Joseph-form covariance update, the injection into the
nominal state and the reset (Sola 2017 sec. 6.1-6.3; sec. 7.3 for the global error).

The Jacobian's structure (``kind``) picks the arithmetic, so that only the blocks a model
touches are multiplied:

- ROWS1: one row h on the attitude block, H = [h, 0] (a heading);
- ROWS2: two rows h1, h2 on the attitude block (a direction's tangent plane);
- IDENT_THETA: the attitude block itself, H = [I, 0] (an absolute attitude);
- IDENT_BIAS: the bias block itself, H = [0, I] (the zero-rate update).

A measurement with rows on both blocks would be a new kind here, not a new routine.

With the magnetometer offset's or the gyro scale's states (:func:`esekf.kernel.cov.extended`)
every kind goes through one generic update of all blocks instead (cov.full_stats, then
cov.rows_update for the ROWS kinds, cov.full_update for the others), its rows padded to
three, with the rows' offset parts ho1, ho2 (zero but for the magnetometer; no measurement
sees the scale directly): every measurement then corrects those states through their
correlations, but for an accelerometer update outside quasi-static motion: a Schmidt
(consider) update of the scale.
"""

from __future__ import annotations

from esekf.kernel import cov
from esekf.kernel import mat3 as m3
from esekf.kernel.jit import kernel
from esekf.kernel.layout import A_GS, A_GS_HOLD, A_MO, P_GLOBAL, P_GYR_SCALE_MAX, P_JPL, X_B, X_Q
from esekf.kernel.outcomes import BAD, FORCED, GATED, USED  # measure()'s outcomes
from esekf.kernel.rot import boxplus
from esekf.kernel.state import state_q

ROWS1 = 1
ROWS2 = 2
IDENT_THETA = 3
IDENT_BIAS = 4


NO_GAIN = ((0.0, 0.0, 1.0), 0, (0.0, 0.0, 1.0), 0, 1.0)
NO_REOPEN = ((0.0, 0.0, 1.0), 0.0, 0.0)
Z3 = (0.0, 0.0, 0.0)


@kernel
def gate(nis_value, threshold, timeout, timer, slot, dt):
    """0: accept, 1: reject, 2: accept although gated (it has been gated for `timeout` s).

    timer[slot] holds the time of continuous rejection; a threshold <= 0 disables the gate."""
    if not (threshold > 0.0):
        return 0
    if nis_value > threshold:
        if timer[slot] >= timeout:
            timer[slot] = 0.0
            return 2
        timer[slot] += dt
        return 1
    timer[slot] = 0.0
    return 0


@kernel
def inject(x, Pb, dx, p):
    """x <- x (+) dx and returns G P G^T (Sola sec. 6.2 eq. (283), sec. 6.3; sec. 7.3).

    The product of unit quaternions stays unit to rounding; the state is renormalised once
    per step (:func:`esekf.kernel.state.normalize_state`), not after every composition.
    """
    glob = p[P_GLOBAL] > 0.5
    q = boxplus(state_q(x), dx, glob, p[P_JPL] > 0.5)  # dtheta = dx[0:3], in the error's frame
    for i in range(4):
        x[X_Q + i] = q[i]
    for i in range(3):
        x[X_B + i] += dx[3 + i]
    return cov.reset(Pb, dx, 1.0 if glob else -1.0)


@kernel
def reopen(Pb, spec):
    """Before a forced sample: Ptt + s_tilt (I - u u^T) + s_axis u u^T, spec = (u, s_tilt,
    s_axis): more uncertainty about the axes the measurement observes."""
    u, s_tilt, s_axis = spec
    if s_tilt > 0.0:
        Pb = cov.add_tilt_var(Pb, u, s_tilt)
    if s_axis > 0.0:
        Pb = cov.add_axis_var(Pb, u, s_axis)
    return Pb


@kernel
def _stats(Pb, kind, h1, h2, y, r):
    """NIS (negative when S is not positive definite) and the parts of S the update needs."""
    s = s11 = s12 = s22 = 1.0
    S = Si = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    if kind == ROWS1:
        s = cov.theta_stats1(Pb, h1, r)
        v = y[0] * y[0] / s if s > 0.0 else -1.0
    elif kind == ROWS2:
        s11, s12, s22 = cov.theta_stats2(Pb, h1, h2, r)
        v = cov.nis2(s11, s12, s22, y[0], y[1])
    else:
        block = Pb[0] if kind == IDENT_THETA else Pb[2]
        S = m3.add_diag(block, r)
        ok, Si = cov.inv3(S)
        v = m3.dot(y, m3.mv(Si, y)) if ok else -1.0
    return v, s, s11, s12, s22, S, Si


@kernel
def _rows(kind, h1, h2, ho1, ho2):
    """H as three rows (t, b, o) for the generic update."""
    if kind == ROWS1:
        return ((h1, Z3, ho1), (Z3, Z3, Z3), (Z3, Z3, Z3))
    if kind == ROWS2:
        return ((h1, Z3, ho1), (h2, Z3, ho2), (Z3, Z3, Z3))
    e1, e2, e3 = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    if kind == IDENT_THETA:
        return ((e1, Z3, Z3), (e2, Z3, Z3), (e3, Z3, Z3))
    return ((Z3, e1, Z3), (Z3, e2, Z3), (Z3, e3, Z3))


@kernel
def _stats_full(Pb, H, y, r, m=3):
    S, M = cov.full_stats(Pb, H, r, m)
    ok, Si = cov.inv3(S)
    v = m3.dot(y, m3.mv(Si, y)) if ok else -1.0
    return v, S, Si, M


@kernel
def _record_and_gate(v, y, m, out, o_innov, o_nis, threshold, timeout, timer, t_slot, dt):
    """Write the innovation's m components and its NIS (o_innov < 0: not recorded), then
    :func:`gate` it: 0 accept, 1 reject, 2 accept although gated."""
    if o_innov >= 0:
        for i in range(m):
            out[o_innov + i] = y[i]
        out[o_nis] = v
    return gate(v, threshold, timeout, timer, t_slot, dt)


@kernel
def _measure_full(x, Pb, p, kind, y, h1, h2, r, out, o_innov, o_nis, timer, t_slot, threshold, timeout,
                  dt, reopen_spec, gain, aux, ho1, ho2):
    """:func:`measure` with the offset's or the scale's states: the same steps on all blocks."""
    m = 1 if kind == ROWS1 else (2 if kind == ROWS2 else 3)
    if m == 1:
        y = (y[0], 0.0, 0.0)
    elif m == 2:
        y = (y[0], y[1], 0.0)
    H = _rows(kind, h1, h2, ho1, ho2)
    v, S, Si, M = _stats_full(Pb, H, y, r, m)
    if v < 0.0:
        return BAD, Pb
    decision = _record_and_gate(v, y, m, out, o_innov, o_nis, threshold, timeout, timer, t_slot, dt)
    if decision == 1:
        return GATED, Pb
    outcome = USED
    if decision == 2:
        outcome = FORCED
        Pb = reopen(Pb, reopen_spec)
        v, S, Si, M = _stats_full(Pb, H, y, r, m)
        if v < 0.0:
            return BAD, Pb
    # an accelerometer update that cannot vouch for the scale (A_GS_HOLD, set by its model
    # outside quasi-static motion) is a Schmidt update of it
    if m < 3:
        # rows only on the attitude (and the offset): outer-product pairs, not matrix products
        Pb, dx = cov.rows_update(Pb, M, y, S, m, gain, 1.0 - aux[A_GS_HOLD])
    else:
        Pb, dx = cov.full_update(Pb, M, y, S, Si, gain, 1.0 - aux[A_GS_HOLD])
    cap = p[P_GYR_SCALE_MAX]
    for i in range(3):
        aux[A_MO + i] += dx[6 + i]  # zero without the offset's states (their blocks are)
        aux[A_GS + i] += dx[9 + i]  # likewise the scale's
        if cap > 0.0:
            aux[A_GS + i] = min(max(aux[A_GS + i], -cap), cap)
    return outcome, inject(x, Pb, dx, p)


@kernel
def measure(x, Pb, p, kind, y, h1, h2, r, out, o_innov, o_nis, timer, t_slot, threshold, timeout, dt,
            reopen_spec, gain, aux, ho1, ho2):
    """Apply one measurement; returns (outcome, P) with outcome BAD, GATED, USED or FORCED.

    y: 3-tuple innovation (its first m components used); h1, h2: the rows for ROWS1/ROWS2
    (ignored by the identity kinds); r: the noise variance of each component. The innovation
    and NIS are written to out[o_innov : o_innov + m] and out[o_nis] (o_innov < 0: not
    recorded). The gate's timer is timer[t_slot], advanced by dt, the time since this
    measurement's previous sample. reopen_spec: see :func:`reopen`. gain = (u, mode, ub,
    mode_b, cb): the attitude rows of the gain projected about u (mode, see
    :func:`esekf.kernel.cov.project_gain`), its bias rows about ub and scaled by cb; ROWS
    kinds only (the Joseph form keeps P right for whatever gain is used). aux: the auxiliary
    state holding the offset estimate; ho1, ho2: the offset parts of the rows h1, h2 (ROWS
    kinds; used only with the offset's states).
    """
    if cov.extended(Pb, aux):
        return _measure_full(x, Pb, p, kind, y, h1, h2, r, out, o_innov, o_nis, timer, t_slot,
                             threshold, timeout, dt, reopen_spec, gain, aux, ho1, ho2)  # fmt: skip
    v, s, s11, s12, s22, S, Si = _stats(Pb, kind, h1, h2, y, r)
    if v < 0.0:
        return BAD, Pb
    m = 1 if kind == ROWS1 else (2 if kind == ROWS2 else 3)
    decision = _record_and_gate(v, y, m, out, o_innov, o_nis, threshold, timeout, timer, t_slot, dt)
    if decision == 1:
        return GATED, Pb
    outcome = USED
    if decision == 2:
        outcome = FORCED
        Pb = reopen(Pb, reopen_spec)
        v, s, s11, s12, s22, S, Si = _stats(Pb, kind, h1, h2, y, r)
        if v < 0.0:
            return BAD, Pb
    u, mode, ub, mode_b, cb = gain
    if kind == ROWS1:
        Pb, dx = cov.theta_update1(Pb, h1, y[0], s, u, mode, ub, mode_b, cb)
    elif kind == ROWS2:
        Pb, dx = cov.theta_update2(Pb, h1, h2, y[0], y[1], s11, s12, s22, u, mode, ub, mode_b, cb)
    else:
        Pb, dx = cov.ident_update(Pb, kind == IDENT_BIAS, y, S, Si)
    return outcome, inject(x, Pb, dx, p)
