"""Propagation: the nominal kinematics and the covariance over one gyro sample.

Gyro scale factor (gyr_scale_sigma > 0): the rate is omega = (I + diag(s)) (w_m - b), s a
per-axis correction of the gyro's scale (the diagonal of the intrinsic matrix D_w in Yang,
Geneva, Zuo and Huang, "Online IMU intrinsic calibration: is it worth it?", RSS 2020),
linear in s, so its Jacobians are exact: with u = w_m - b, d omega = diag(u) ds -
diag(1 + s) db. A gyro that reads (1 + k) times the rate has s = 1 / (1 + k) - 1, about -k.
The correction is estimated as three more error states, a random walk, their covariance
blocks in aux (see esekf.kernel.cov); it enters the attitude error's transition through
Ck = -B diag(u) beside the bias's B diag(1 + s).
"""

from __future__ import annotations

import math

from esekf.kernel import cov, scale_teach
from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel.adapt import gyr_density
from esekf.kernel.jit import kernel
from esekf.kernel.rot import compose_body, qexp, r_wb, rotmat_h, rotmat_j
from esekf.kernel.state import EYE3, VAR_MAX_BIAS, VAR_MAX_THETA, ZERO33, gyr_scale, state_q

GAP_RATE = 1.0  # rad/s, rate uncertainty assumed while no gyro data arrive (gaps)
# A step longer than this many nominal periods lost samples: the rate over the missing time
# is a guess (the mean of the step's two samples), uncertain by what the angular
# accelerations seen before it allow (_track_ang_acc)
GAP_STEP = 1.5
# s, the gyro's smoothing for its angular acceleration: a white noise density n leaves
# about n / sqrt(2 T) / T of rad/s^2 in it (0.03 at 5e-4 rad/s/sqrt(Hz))
RATE_SMOOTH_S = 0.05
ANG_ACC_S = 1.0  # s, the time over which its mean square is kept
DT_NOM_GAIN = 0.01  # weight of each step in the running nominal period


@kernel
def transition(q, th, dq, dt, p):
    """The blocks A, B of the error-state transition F = [[A, B], [0, I]] over one step.

    th = (w_m - b) dt and dq = Exp(th). Local (body-frame) error: A = R{th}^T (Hamilton's
    matrix of the increment transposed, which is JPL's matrix of it), B = -Jr(th) dt;
    Sola's eq. (270) has the first-order B = -I dt, the exact form costs little and matches
    finite differences. Global (world-frame) error (sec. 7.2.3): A = I,
    B = -R_k Jl(th) dt (= -R_k+1 Jr(th) dt).
    """
    jpl = p[L.P_JPL] > 0.5
    if p[L.P_GLOBAL] > 0.5:
        A = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        return A, m3.scale(-dt, m3.mul(r_wb(q, jpl), m3.right_jacobian(th, -1.0)))
    A = rotmat_j(dq) if jpl else m3.t(rotmat_h(dq))
    return A, m3.scale(-dt, m3.right_jacobian(th, 1.0))


@kernel
def _mul_diag(M, d):
    """M diag(d): column j of M scaled by d[j]."""
    return (M[0] * d[0], M[1] * d[1], M[2] * d[2], M[3] * d[0], M[4] * d[1], M[5] * d[2],
            M[6] * d[0], M[7] * d[1], M[8] * d[2])  # fmt: skip


@kernel
def _turn(aux, at, M):
    """aux[at : at + 3] <- M aux[at : at + 3]."""
    v = m3.mv(M, (aux[at], aux[at + 1], aux[at + 2]))
    for i in range(3):
        aux[at + i] = v[i]


@kernel
def predict_blocks(x, Pb, aux, p, gyr, dt):
    """Nominal q <- q (x) Exp((w_m - b) dt) (Hamilton; JPL: Exp (x)_J q), b <- b; and
    P <- F P F^T + Q with Q from the noise densities and this step's dt. Returns
    (flags, P, A, B, P6), F = [[A, B], [0, I]] and P6 the prior for the smoother, which
    needs F and P6 and runs on [dtheta, db] alone (the filter drops them). With the scale's
    states B is the bias's column and P6 the prior with the scale taken as known, F P F^T + Q
    on [dtheta, db]: the stored prior must be F P F^T plus a positive semi-definite part for
    the smoother's covariance to stay positive, and the scale's cross terms are not one.

    Sola (2017) sec. 5.4.1 eq. (260); F and Q: sec. 5.4.3 eqs. (269)-(271) (local), sec. 7.2
    (global); Q's blocks are the first-order integrals of the white gyro noise and the bias
    random walk over dt (including the dt^3/3 and dt^2/2 terms that couple them). A step
    that dropped samples (longer than GAP_STEP nominal periods) integrates the mean of its
    two samples (the trapezoid), and the attitude's noise gains the trapezoid's error over
    the time m no sample covers, (m^2 / 6 a)^2 with a the rms angular acceleration seen
    before (_track_ang_acc), kept in aux dt_missed_var for the accelerometer's low-pass,
    turned by the same guess (esekf.kernel.models_acc._restart_lp).
    """
    flags = 0
    g0, g1, g2 = gyr[0], gyr[1], gyr[2]
    h0, h1, h2 = aux[L.A_GYR_LAST], aux[L.A_GYR_LAST + 1], aux[L.A_GYR_LAST + 2]  # the step's start
    if not (math.isfinite(g0) and math.isfinite(g1) and math.isfinite(g2)):
        flags |= L.F_GYR_BAD
        g0, g1, g2 = aux[L.A_GYR_LAST], aux[L.A_GYR_LAST + 1], aux[L.A_GYR_LAST + 2]
    else:
        aux[L.A_GYR_LAST] = g0
        aux[L.A_GYR_LAST + 1] = g1
        aux[L.A_GYR_LAST + 2] = g2
    noise_scale = 1.0
    sat = p[L.P_GYR_SAT]
    if abs(g0) >= sat or abs(g1) >= sat or abs(g2) >= sat:
        flags |= L.F_GYR_SAT
        noise_scale = 10.0  # a clipped rate is a lower bound: trust it far less
    if not (dt > 0.0) or not math.isfinite(dt):
        aux[L.A_DT_MISSED] = 0.0
        aux[L.A_DT_MISSED_VAR] = 0.0
        return flags | L.F_DT_BAD, Pb, EYE3, ZERO33, Pb
    aux[L.A_MAG_DT] += dt
    aux[L.A_CLOCK] += dt  # the aiding streams' gate timers run on it
    ng2 = (gyr_density(aux, p) * noise_scale) ** 2  # gyr_noise, or as measured at rest
    nb2 = p[L.P_GYR_BIAS_RW] ** 2
    q_bb = nb2 * dt
    # the offset's random walk, relative to the reference field (unit-free)
    q_oo = (p[L.P_MAG_OFFSET_RW] * aux[L.A_MREF_NORM]) ** 2 * dt
    off = cov.offset_in(Pb, aux)
    # a destroyed offset block is rebuilt with the offset's prior, relative to the field
    var_off = (p[L.P_MAG_OFFSET_SIGMA] * aux[L.A_MREF_NORM]) ** 2
    sc = cov.scale_in(Pb, aux)
    q_kk = p[L.P_GYR_SCALE_RW] ** 2 * dt
    var_sc = p[L.P_GYR_SCALE_SIGMA] ** 2
    if dt > p[L.P_MAX_DT]:
        # A gap: integrating one held sample over it would invent a rotation. Keep the
        # attitude, let its uncertainty grow as if the rate were unknown at GAP_RATE.
        Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
        if off:
            Poo = m3.add_diag(Poo, q_oo)
        if sc:
            Pkk = m3.add_diag(Pkk, q_kk)
        aux[L.A_DT_MISSED] = dt
        v_gap = (GAP_RATE * dt) ** 2
        aux[L.A_DT_MISSED_VAR] = v_gap
        if not flags & L.F_GYR_BAD:
            _restart_ang_acc(aux, g0, g1, g2)
        Pb = (m3.add_diag(Ptt, v_gap), Ptb, m3.add_diag(Pbb, q_bb), Pto, Pbo, Poo,
              Ptk, Pbk, Pkk, Pok, ext)  # fmt: skip
        _, Pb = cov.guard(Pb, VAR_MAX_THETA, VAR_MAX_BIAS, off, var_off, sc, var_sc)
        return flags | L.F_DT_BAD, Pb, EYE3, ZERO33, Pb
    first = aux[L.A_DT_NOM] <= 0.0
    missed = _missed_time(aux, dt)
    aux[L.A_DT_MISSED] = missed
    if not flags & L.F_GYR_BAD:
        if missed > 0.0 or first:
            _restart_ang_acc(aux, g0, g1, g2)
        else:
            _track_ang_acc(aux, g0, g1, g2, dt)
    q_gap = 0.0
    if missed > 0.0:
        # samples were dropped: the rate between the step's two samples (trapezoid), not the
        # last one held. The trapezoid is exact for a rate that changes linearly; its error
        # over m is m^3 / 12 times the rate's second derivative, about m^2 / 12 times the
        # change of angular acceleration across the stretch, taken as twice its rms before
        g0, g1, g2 = 0.5 * (g0 + h0), 0.5 * (g1 + h1), 0.5 * (g2 + h2)
        q_gap = missed**4 / 36.0 * aux[L.A_ANG_ACC_MS]
    aux[L.A_DT_MISSED_VAR] = q_gap
    w0, w1, w2 = g0 - x[L.X_B], g1 - x[L.X_B + 1], g2 - x[L.X_B + 2]
    if sc:
        # its own path, so that the filter without the scale's states keeps its arithmetic
        # (fusions of multiplies and adds depend on the surrounding code)
        return _predict_scaled(x, Pb, aux, p, dt, flags, (w0, w1, w2), ng2, nb2, q_bb, q_oo, off, var_off,
                               q_kk, var_sc, q_gap)  # fmt: skip
    th = (w0 * dt, w1 * dt, w2 * dt)
    # white rate noise growing with |w - b|: q_tt gains (k |w - b|)^2 dt
    kr = p[L.P_GYR_RATE_NOISE]
    q_tt = (ng2 + kr * kr * (w0 * w0 + w1 * w1 + w2 * w2)) * dt + nb2 * dt * dt * dt / 3.0
    q_tt += q_gap
    dq = qexp(th[0], th[1], th[2])
    q = state_q(x)
    A, B = transition(q, th, dq, dt, p)
    if p[L.P_GLOBAL] > 0.5:
        Pb = cov.predict_world(Pb, B, q_tt, 0.5 * nb2 * dt, q_bb, q_oo, off, ZERO33, 0.0, False)  # A = I
    else:
        Pb = cov.predict(Pb, A, B, q_tt, 0.5 * nb2 * dt, q_bb, q_oo, off, ZERO33, 0.0, False)
    flags, Pb = _finish(x, Pb, aux, p, q, dq, A, flags, off, var_off, False, var_sc)
    return flags, Pb, A, B, Pb


@kernel
def _predict_scaled(x, Pb, aux, p, dt, flags, u, ng2, nb2, q_bb, q_oo, off, var_off, q_kk, var_sc, q_gap):
    """:func:`predict_blocks` from the rate on, with the scale's states: u = w_m - b."""
    k = gyr_scale(aux)
    w0, w1, w2 = k[0] * u[0], k[1] * u[1], k[2] * u[2]
    th = (w0 * dt, w1 * dt, w2 * dt)
    kr = p[L.P_GYR_RATE_NOISE]
    q_tt = (ng2 + kr * kr * (w0 * w0 + w1 * w1 + w2 * w2)) * dt + nb2 * dt * dt * dt / 3.0
    q_tt += q_gap
    dq = qexp(th[0], th[1], th[2])
    q = state_q(x)
    A, B = transition(q, th, dq, dt, p)
    # d omega = diag(u) ds - diag(1 + s) db, and B maps -d omega (see the module docstring)
    Ck = m3.scale(-1.0, _mul_diag(B, u))
    B = _mul_diag(B, k)
    if p[L.P_GLOBAL] > 0.5:
        P1 = cov.predict_world(Pb, B, q_tt, 0.5 * nb2 * dt, q_bb, q_oo, off, Ck, q_kk, True)  # A = I
    else:
        P1 = cov.predict(Pb, A, B, q_tt, 0.5 * nb2 * dt, q_bb, q_oo, off, Ck, q_kk, True)
    # the smoother's prior, the scale taken as known (the filter's own step drops it)
    P6 = cov.predict(Pb, A, B, q_tt, 0.5 * nb2 * dt, q_bb, q_oo, off, Ck, q_kk, False)
    if p[L.P_GYR_SCALE_LP_TAU] > 0.0:
        # the low-pass that teaches the scale turns with the body, as the accelerometer's (_finish)
        scale_teach.transport(aux, m3.t(rotmat_h(dq)) if p[L.P_GLOBAL] > 0.5 else A, u, dt)
    flags, P1 = _finish(x, P1, aux, p, q, dq, A, flags, off, var_off, True, var_sc)
    return flags, P1, A, B, P6


@kernel
def _track_ang_acc(aux, g0, g1, g2, dt):
    """The gyro (a finite sample) smoothed over RATE_SMOOTH_S (one stage) and the running
    mean square, over ANG_ACC_S, of the smoothed rate's derivative (w - w_s) /
    RATE_SMOOTH_S: the angular accelerations the body shows, with the gyro's white noise
    averaged out of them."""
    a = min(1.0, dt * (1.0 / RATE_SMOOTH_S))
    ms = 0.0
    for i, g in enumerate((g0, g1, g2)):
        d = g - aux[L.A_GYR_SMOOTH + i]
        aux[L.A_GYR_SMOOTH + i] += a * d
        ms += d * d
    ms *= 1.0 / (RATE_SMOOTH_S * RATE_SMOOTH_S)
    aux[L.A_ANG_ACC_MS] += min(1.0, dt * (1.0 / ANG_ACC_S)) * (ms - aux[L.A_ANG_ACC_MS])


@kernel
def _restart_ang_acc(aux, g0, g1, g2):
    """The smoothing restarted from this (finite) sample: the first, or the first after a
    stretch no sample covered; the mean square keeps what was seen before."""
    aux[L.A_GYR_SMOOTH] = g0
    aux[L.A_GYR_SMOOTH + 1] = g1
    aux[L.A_GYR_SMOOTH + 2] = g2


@kernel
def _missed_time(aux, dt):
    """The part of a step (s) that no sample covers: dt less the nominal period where the
    step is longer than GAP_STEP periods (samples were dropped), else 0.

    Every step moves the nominal period (aux dt_nom) by DT_NOM_GAIN of its difference from
    it, the step clipped to within GAP_STEP of it: one dropped stretch hardly moves it, and a
    recorder that changes its rate (or a first step that was not a regular one) is followed
    within a few hundred steps.
    """
    tn = aux[L.A_DT_NOM]
    if tn <= 0.0:
        aux[L.A_DT_NOM] = dt
        return 0.0
    hi = GAP_STEP * tn
    aux[L.A_DT_NOM] = tn + DT_NOM_GAIN * (min(max(dt, tn / GAP_STEP), hi) - tn)
    return dt - tn if dt > hi else 0.0


@kernel
def _finish(x, Pb, aux, p, q, dq, A, flags, off, var_off, sc, var_sc):
    """The nominal attitude turned by dq, the accelerometer's low-pass turned with the body,
    and the covariance guarded; returns (flags, P)."""
    jpl = p[L.P_JPL] > 0.5
    q = compose_body(q, dq, jpl)
    for i in range(4):
        x[L.X_Q + i] = q[i]
    if p[L.P_ACC_LP_TAU] > 0.0:
        # The accelerometer's low-pass is a world-fixed average kept in the body frame: the
        # body turned by Exp(th), so the average's body coordinates turn by R{th}^T, which is
        # the local error's A (the global error's A is I: then formed here).
        Rt = m3.t(rotmat_h(dq)) if p[L.P_GLOBAL] > 0.5 else A
        _turn(aux, L.A_ALPI, Rt)
        if p[L.P_ACC_LP_ORDER] > 1.5:
            _turn(aux, L.A_ALPI2, Rt)
    changed, Pb = cov.guard(Pb, VAR_MAX_THETA, VAR_MAX_BIAS, off, var_off, sc, var_sc)
    if changed:
        flags |= L.F_COV_CLAMPED
    return flags, Pb
