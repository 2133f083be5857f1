"""The filter's steps on plain arrays: initialise, predict, rest/zero-rate, accelerometer,
magnetometer, and the whole step that chains them.

State: ``x`` (7: q in the configured convention, gyro bias), ``P`` (6, 6) error
covariance, ``aux`` (detectors, references, timers; see layout), ``rec`` (this step's
innovations and NIS). ``p`` is the parameter vector. Each function returns flag bits.

The error state is dx = [dtheta, db]; dtheta is body-frame ("local", q_true = q (+) Exp(dtheta)
on the right in Hamilton) or world-frame ("global", on the left) per p[P_GLOBAL].
Sola (2017): nominal kinematics sec. 5.4.1 eq. (260); error kinematics sec. 5.4.2-5.4.3;
observation and update sec. 6.1; injection sec. 6.2; reset sec. 6.3; global error sec. 7.
"""

from __future__ import annotations

import math

from esekf.kernel import cov
from esekf.kernel import mat3 as m3
from esekf.kernel.jit import kernel
from esekf.kernel.layout import (
    A_ACC_REJ_T,
    A_ACC_T,
    A_ALP,
    A_ALPI,
    A_ALPI2,
    A_GLP,
    A_GYR_LAST,
    A_INIT,
    A_MAG_DT,
    A_MAG_REJ_T,
    A_MAG_T,
    A_MCAND_DIP,
    A_MCAND_NORM,
    A_MCAND_T,
    A_MREF_DIP,
    A_MREF_N,
    A_MREF_NORM,
    A_QI,
    A_REST_INIT,
    A_REST_T,
    A_ZRU_N,
    A_ZRU_SUM,
    A_ZRU_T,
    F_ACC_BAD,
    F_ACC_FORCED,
    F_ACC_GATED,
    F_ACC_INFLATED,
    F_ACC_USED,
    F_COV_CLAMPED,
    F_DT_BAD,
    F_GYR_BAD,
    F_GYR_SAT,
    F_INIT,
    F_MAG_BAD,
    F_MAG_DISTURBED,
    F_MAG_FORCED,
    F_MAG_GATED,
    F_MAG_NEWREF,
    F_MAG_NONE,
    F_MAG_USED,
    F_REST,
    F_ZRU_USED,
    N_REC,
    P_ACC_BIAS_GAIN,
    P_ACC_GATE,
    P_ACC_GATE_TIMEOUT,
    P_ACC_INFLATION,
    P_ACC_LP_ORDER,
    P_ACC_LP_TAU,
    P_ACC_NOISE,
    P_ACC_RATE,
    P_ACC_SAT,
    P_DECOUPLE,
    P_GLOBAL,
    P_GRAVITY,
    P_GYR_BIAS_RW,
    P_GYR_NOISE,
    P_GYR_RATE_NOISE,
    P_GYR_SAT,
    P_IMU_DELAY,
    P_INIT_BIAS,
    P_INIT_HEADING,
    P_INIT_TILT,
    P_JPL,
    P_MAG_BIAS_GAIN,
    P_MAG_DELAY,
    P_MAG_DIP_TOL,
    P_MAG_GATE,
    P_MAG_GATE_TIMEOUT,
    P_MAG_NEWREF_TIME,
    P_MAG_NOISE,
    P_MAG_NORM_TOL,
    P_MAG_RATE,
    P_MAG_REF_TAU,
    P_MAG_VECTOR,
    P_MAX_DT,
    P_REST_ACC,
    P_REST_GYR,
    P_REST_MAX_RATE,
    P_REST_TAU,
    P_REST_TIME,
    P_USE_MAG,
    P_ZRU_NOISE,
    P_ZRU_PERIOD,
    R_ACC_INNOV,
    R_ACC_NIS,
    R_ACC_VAR,
    R_MAG_DIP_DEV,
    R_MAG_INNOV,
    R_MAG_NIS,
    R_MAG_NORM_DEV,
    X_B,
    X_Q,
)
from esekf.kernel.rot import compose_body, compose_world, qexp, qmul_h, qnormalize, r_wb, rotmat_h, rotmat_j

VAR_MAX_THETA = math.pi * math.pi  # beyond this the attitude is unknown anyway
VAR_MAX_BIAS = 0.25  # (0.5 rad/s)^2: far above any MEMS gyro bias
GAP_RATE = 1.0  # rad/s, rate uncertainty assumed while no gyro data arrive (gaps)
CAND_TAU = 1.0  # s, smoothing of a candidate magnetic reference
ACC_BMODE = 1
MAG_BMODE = 0
EYE3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
ZERO33 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@kernel
def _finite3(v):
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@kernel
def _state_q(x):
    return (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])


@kernel
def _quat_from_matrix(r):
    """Hamilton quaternion of a row-major rotation matrix (Shepperd's branch selection)."""
    tr = r[0] + r[4] + r[8]
    if tr >= r[0] and tr >= r[4] and tr >= r[8]:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (r[7] - r[5]) / s, (r[2] - r[6]) / s, (r[3] - r[1]) / s)
    elif r[0] >= r[4] and r[0] >= r[8]:
        s = 2.0 * math.sqrt(1.0 + r[0] - r[4] - r[8])
        q = ((r[7] - r[5]) / s, 0.25 * s, (r[1] + r[3]) / s, (r[2] + r[6]) / s)
    elif r[4] >= r[8]:
        s = 2.0 * math.sqrt(1.0 + r[4] - r[0] - r[8])
        q = ((r[2] - r[6]) / s, (r[1] + r[3]) / s, 0.25 * s, (r[5] + r[7]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[8] - r[0] - r[4])
        q = ((r[3] - r[1]) / s, (r[2] + r[6]) / s, (r[5] + r[7]) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return qnormalize(q)


@kernel
def _acc_usable(acc, p):
    if not _finite3(acc):
        return False
    sat = p[P_ACC_SAT]
    if abs(acc[0]) >= sat or abs(acc[1]) >= sat or abs(acc[2]) >= sat:
        return False
    n2 = acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]
    g = p[P_GRAVITY]
    return n2 > (0.05 * g) ** 2  # free fall gives no direction


@kernel
def _mag_usable(mag):
    if not _finite3(mag):
        return False
    # a zero field has no direction; any unit works (the Earth's field in tesla squares to
    # about 2.5e-9), so the floor is far below every unit's field
    return mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2] > 1e-24


@kernel
def initialize(x, P, aux, p, gyr, acc, mag, has_mag):
    """Attitude from the first usable accelerometer (and magnetometer) sample, with its
    covariance; gyro bias zero with std init_bias_sigma. Returns flags (F_INIT when done)."""
    if not _acc_usable(acc, p):
        return F_ACC_BAD
    na = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    ux, uy, uz = acc[0] / na, acc[1] / na, acc[2] / na  # world up, in body coordinates
    use_mag = p[P_USE_MAG] > 0.5 and has_mag and _mag_usable(mag)
    heading_sigma = p[P_INIT_HEADING]
    ex = ey = ez = 0.0
    if use_mag:
        # east = m x up (horizontal, pointing east for a northward horizontal field)
        ex = mag[1] * uz - mag[2] * uy
        ey = mag[2] * ux - mag[0] * uz
        ez = mag[0] * uy - mag[1] * ux
        ne = math.sqrt(ex * ex + ey * ey + ez * ez)
        nm = math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
        if ne < 1e-3 * nm:
            use_mag = False  # field along gravity: no heading
        else:
            ex, ey, ez = ex / ne, ey / ne, ez / ne
    if not use_mag:
        # No heading reference: put the body x axis' horizontal projection along east.
        if abs(ux) < 0.9:
            ex, ey, ez = 1.0 - ux * ux, -ux * uy, -ux * uz
        else:
            ex, ey, ez = -uy * ux, 1.0 - uy * uy, -uy * uz
        ne = math.sqrt(ex * ex + ey * ey + ez * ez)
        ex, ey, ez = ex / ne, ey / ne, ez / ne
        if p[P_USE_MAG] > 0.5:
            heading_sigma = 1.0  # 9D without a usable first field: heading still unknown
    # north = up x east
    nx = uy * ez - uz * ey
    ny = uz * ex - ux * ez
    nz = ux * ey - uy * ex
    # Rows of R_wb are the world axes in body coordinates.
    R = (ex, ey, ez, nx, ny, nz, ux, uy, uz)
    q = _quat_from_matrix(R)  # Hamilton q_wb; a JPL q_bw holds the same four numbers
    for i in range(4):
        x[X_Q + i] = q[i]
    for i in range(3):
        x[X_B + i] = 0.0
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.0
    st2 = p[P_INIT_TILT] ** 2
    sh2 = heading_sigma**2
    if p[P_GLOBAL] > 0.5:
        P[0, 0] = st2
        P[1, 1] = st2
        P[2, 2] = sh2
    else:
        # body-frame error: R^T diag(st2, st2, sh2) R
        for i in range(3):
            for j in range(i, 3):
                v = st2 * (R[i] * R[j] + R[3 + i] * R[3 + j]) + sh2 * (R[6 + i] * R[6 + j])
                P[i, j] = v
                P[j, i] = v
    sb2 = p[P_INIT_BIAS] ** 2
    for i in range(3, 6):
        P[i, i] = sb2
    aux[A_INIT] = 1.0
    # The accelerometer low-pass frame starts at the initial attitude (any frame would do).
    for i in range(4):
        aux[A_QI + i] = q[i]
    for i in range(3):  # the first specific force in that frame: R_wb a_b
        aux[A_ALPI + i] = R[3 * i] * acc[0] + R[3 * i + 1] * acc[1] + R[3 * i + 2] * acc[2]
        aux[A_ALPI2 + i] = aux[A_ALPI + i]
    if _finite3(gyr):
        for i in range(3):
            aux[A_GYR_LAST + i] = gyr[i]
            aux[A_GLP + i] = gyr[i]
            aux[A_ALP + i] = acc[i]
        aux[A_REST_INIT] = 1.0
    aux[A_REST_T] = 0.0
    aux[A_ACC_REJ_T] = 0.0
    aux[A_MAG_REJ_T] = 0.0
    aux[A_MAG_DT] = 0.0
    aux[A_MREF_N] = 0.0
    if use_mag:
        nm = math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
        aux[A_MREF_NORM] = nm
        aux[A_MREF_DIP] = -math.asin(max(-1.0, min(1.0, (ux * mag[0] + uy * mag[1] + uz * mag[2]) / nm)))
        aux[A_MREF_N] = 1.0
        aux[A_MCAND_NORM] = aux[A_MREF_NORM]
        aux[A_MCAND_DIP] = aux[A_MREF_DIP]
        aux[A_MCAND_T] = 0.0
    return F_INIT


@kernel
def inject(x, Pb, dx, p):
    """x <- x (+) dx and returns G P G^T (Sola sec. 6.2 eq. (283), sec. 6.3; sec. 7.3).

    The product of unit quaternions stays unit to rounding; the state is renormalised once
    per step (:func:`normalize_state`), not after every composition.
    """
    jpl = p[P_JPL] > 0.5
    glob = p[P_GLOBAL] > 0.5
    dq = qexp(dx[0], dx[1], dx[2])
    q = _state_q(x)
    if glob:
        q = compose_world(q, dq, jpl)
    else:
        q = compose_body(q, dq, jpl)
    for i in range(4):
        x[X_Q + i] = q[i]
    for i in range(3):
        x[X_B + i] += dx[3 + i]
    return cov.reset(Pb, dx, 1.0 if glob else -1.0)


@kernel
def transition(q, th, dq, dt, p):
    """The blocks A, B of the error-state transition F = [[A, B], [0, I]] over one step.

    th = (w_m - b) dt and dq = Exp(th). Local (body-frame) error: A = R{th}^T (Hamilton's
    matrix of the increment transposed, which is JPL's matrix of it), B = -Jr(th) dt;
    Sola's eq. (270) has the first-order B = -I dt, the exact form costs little and matches
    finite differences. Global (world-frame) error (sec. 7.2.3): A = I,
    B = -R_k Jl(th) dt (= -R_k+1 Jr(th) dt).
    """
    jpl = p[P_JPL] > 0.5
    if p[P_GLOBAL] > 0.5:
        A = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        return A, m3.scale(-dt, m3.mul(r_wb(q, jpl), m3.right_jacobian(th, -1.0)))
    A = rotmat_j(dq) if jpl else m3.t(rotmat_h(dq))
    return A, m3.scale(-dt, m3.right_jacobian(th, 1.0))


@kernel
def predict_blocks(x, Pb, aux, p, gyr, dt):
    """Nominal q <- q (x) Exp((w_m - b) dt) (Hamilton; JPL: Exp (x)_J q), b <- b; and
    P <- F P F^T + Q with Q from the noise densities and this step's dt. Returns
    (flags, P, A, B), F = [[A, B], [0, I]] (the smoother needs F; the filter drops it).

    Sola (2017) sec. 5.4.1 eq. (260); F and Q: sec. 5.4.3 eqs. (269)-(271) (local), sec. 7.2
    (global); Q's blocks are the first-order integrals of the white gyro noise and the bias
    random walk over dt (including the dt^3/3 and dt^2/2 terms that couple them).
    """
    flags = 0
    g0, g1, g2 = gyr[0], gyr[1], gyr[2]
    if not (math.isfinite(g0) and math.isfinite(g1) and math.isfinite(g2)):
        flags |= F_GYR_BAD
        g0, g1, g2 = aux[A_GYR_LAST], aux[A_GYR_LAST + 1], aux[A_GYR_LAST + 2]
    else:
        aux[A_GYR_LAST] = g0
        aux[A_GYR_LAST + 1] = g1
        aux[A_GYR_LAST + 2] = g2
    noise_scale = 1.0
    sat = p[P_GYR_SAT]
    if abs(g0) >= sat or abs(g1) >= sat or abs(g2) >= sat:
        flags |= F_GYR_SAT
        noise_scale = 10.0  # a clipped rate is a lower bound: trust it far less
    if not (dt > 0.0) or not math.isfinite(dt):
        return flags | F_DT_BAD, Pb, EYE3, ZERO33
    aux[A_MAG_DT] += dt
    jpl = p[P_JPL] > 0.5
    ng2 = (p[P_GYR_NOISE] * noise_scale) ** 2
    nb2 = p[P_GYR_BIAS_RW] ** 2
    q_bb = nb2 * dt
    if dt > p[P_MAX_DT]:
        # A gap: integrating one held sample over it would invent a rotation. Keep the
        # attitude, let its uncertainty grow as if the rate were unknown at GAP_RATE.
        Ptt, Ptb, Pbb = Pb
        Pb = (m3.add_diag(Ptt, (GAP_RATE * dt) ** 2), Ptb, m3.add_diag(Pbb, q_bb))
        _, Pb = cov.guard(Pb, VAR_MAX_THETA, VAR_MAX_BIAS)
        return flags | F_DT_BAD, Pb, EYE3, ZERO33
    w0, w1, w2 = g0 - x[X_B], g1 - x[X_B + 1], g2 - x[X_B + 2]
    th = (w0 * dt, w1 * dt, w2 * dt)
    # white rate noise growing with |w - b|: q_tt gains (k |w - b|)^2 dt
    kr = p[P_GYR_RATE_NOISE]
    q_tt = (ng2 + kr * kr * (w0 * w0 + w1 * w1 + w2 * w2)) * dt + nb2 * dt * dt * dt / 3.0
    dq = qexp(th[0], th[1], th[2])
    q = _state_q(x)
    A, B = transition(q, th, dq, dt, p)
    Pb = cov.predict(Pb, A, B, q_tt, 0.5 * nb2 * dt, q_bb)
    q = compose_body(q, dq, jpl)
    for i in range(4):
        x[X_Q + i] = q[i]
    if p[P_ACC_LP_TAU] > 0.0:
        qi = qnormalize(qmul_h((aux[A_QI], aux[A_QI + 1], aux[A_QI + 2], aux[A_QI + 3]), dq))
        for i in range(4):
            aux[A_QI + i] = qi[i]
    changed, Pb = cov.guard(Pb, VAR_MAX_THETA, VAR_MAX_BIAS)
    if changed:
        flags |= F_COV_CLAMPED
    return flags, Pb, A, B


@kernel
def _gate(nis_value, gate, timeout, aux, slot, dt):
    """0: accept, 1: reject, 2: accept although gated (it has been gated for `timeout` s)."""
    if gate > 0.0 and nis_value > gate:
        if aux[slot] >= timeout:
            aux[slot] = 0.0
            return 2
        aux[slot] += dt
        return 1
    aux[slot] = 0.0
    return 0


@kernel
def rest_blocks(x, Pb, aux, rec, p, gyr, acc, dt):
    """Rest detection and, at rest, the zero-rate update w_m = b + n (H = [0, I]).

    Rest: the gyro and accelerometer stay within rest_gyr / rest_acc of their low-pass
    (time constant rest_tau) and the low-passed rate stays below rest_max_rate, for at
    least rest_time seconds. This is what lets the bias be learned. Returns (flags, P).
    """
    if not (_finite3(gyr) and _acc_usable(acc, p)) or not (dt > 0.0):
        # An unusable sample says nothing about rest: skip it without feeding the low-passes
        # (one huge value would poison them for minutes) or restarting the rest timer.
        return 0, Pb
    sat = p[P_GYR_SAT]
    if abs(gyr[0]) >= sat or abs(gyr[1]) >= sat or abs(gyr[2]) >= sat:
        aux[A_REST_T] = 0.0
        _zru_clear(aux)
        return 0, Pb
    if aux[A_REST_INIT] < 0.5:
        for i in range(3):
            aux[A_GLP + i] = gyr[i]
            aux[A_ALP + i] = acc[i]
        aux[A_REST_INIT] = 1.0
    alpha = min(1.0, dt / p[P_REST_TAU])
    dg2 = 0.0
    da2 = 0.0
    lp2 = 0.0
    for i in range(3):
        aux[A_GLP + i] += alpha * (gyr[i] - aux[A_GLP + i])
        aux[A_ALP + i] += alpha * (acc[i] - aux[A_ALP + i])
        d = gyr[i] - aux[A_GLP + i]
        dg2 += d * d
        d = acc[i] - aux[A_ALP + i]
        da2 += d * d
        lp2 += aux[A_GLP + i] ** 2
    if dg2 < p[P_REST_GYR] ** 2 and da2 < p[P_REST_ACC] ** 2 and lp2 < p[P_REST_MAX_RATE] ** 2:
        aux[A_REST_T] += dt
    else:
        aux[A_REST_T] = 0.0
    if aux[A_REST_T] < p[P_REST_TIME]:
        _zru_clear(aux)
        return 0, Pb
    # The zero-rate measurement is the mean gyro over a block of zru_period seconds: the mean
    # of n white samples is one measurement with variance zru_noise^2 / n, which carries the
    # same information as n per-sample updates at a fraction of their cost.
    for i in range(3):
        aux[A_ZRU_SUM + i] += gyr[i]
    aux[A_ZRU_N] += 1.0
    aux[A_ZRU_T] += dt
    if aux[A_ZRU_T] < p[P_ZRU_PERIOD]:
        return F_REST, Pb
    n = aux[A_ZRU_N]
    inv = 1.0 / n
    y = (
        aux[A_ZRU_SUM] * inv - x[X_B],
        aux[A_ZRU_SUM + 1] * inv - x[X_B + 1],
        aux[A_ZRU_SUM + 2] * inv - x[X_B + 2],
    )
    _zru_clear(aux)
    ok, _, Pn, dx = cov.bias_update(Pb, y, p[P_ZRU_NOISE] ** 2 * inv)
    if not ok:
        return F_REST, Pb
    return F_REST | F_ZRU_USED, inject(x, Pn, dx, p)


@kernel
def _zru_clear(aux):
    for i in range(3):
        aux[A_ZRU_SUM + i] = 0.0
    aux[A_ZRU_N] = 0.0
    aux[A_ZRU_T] = 0.0


@kernel
def _up(R, p):
    """World up expressed in the error frame: body coordinates (local) or e_z (global)."""
    if p[P_GLOBAL] > 0.5:
        return (0.0, 0.0, 1.0)
    return (R[6], R[7], R[8])


@kernel
def _tangent_basis(h0, h1, h2):
    """Two unit vectors spanning the plane orthogonal to the unit vector h."""
    a0, a1, a2 = abs(h0), abs(h1), abs(h2)
    if a0 <= a1 and a0 <= a2:
        c0, c1, c2 = 1.0, 0.0, 0.0
    elif a1 <= a2:
        c0, c1, c2 = 0.0, 1.0, 0.0
    else:
        c0, c1, c2 = 0.0, 0.0, 1.0
    e0 = h1 * c2 - h2 * c1
    e1 = h2 * c0 - h0 * c2
    e2 = h0 * c1 - h1 * c0
    n = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0, e1, e2 = e0 * n, e1 * n, e2 * n
    f0 = h1 * e2 - h2 * e1
    f1 = h2 * e0 - h0 * e2
    f2 = h0 * e1 - h1 * e0
    return (e0, e1, e2), (f0, f1, f2)


@kernel
def direction_model(R, p, z, rw):
    """Residual and Jacobian of a direction measurement z = R_wb^T r_w (unit vectors).

    The residual is taken in the tangent plane of the prediction h = R^T r_w (two
    components), so its test statistic has exactly two degrees of freedom.
    Local error: h(dtheta) = h + h x dtheta, row_j = e_j x h. Global: h(dphi) =
    h + R^T (r_w x dphi), row_j = (R e_j) x r_w. (Sola sec. 6.1.1, with the accelerometer
    model of sec. 5 reduced to gravity.) R: R_wb. Returns (y1, y2, h1, h2).
    """
    h = m3.mtv(R, rw)
    e, f = _tangent_basis(h[0], h[1], h[2])
    y1 = m3.dot(e, z)
    y2 = m3.dot(f, z)
    if p[P_GLOBAL] > 0.5:
        return y1, y2, m3.cross(m3.mv(R, e), rw), m3.cross(m3.mv(R, f), rw)
    return y1, y2, m3.cross(e, h), m3.cross(f, h)


@kernel
def gravity_model(R, p, z):
    """:func:`direction_model` for r_w = e_z, written out: h is R_wb's last row and the
    global rows (R e_j) x e_z need no multiplications by the zeros of e_z."""
    h = (R[6], R[7], R[8])
    e, f = _tangent_basis(h[0], h[1], h[2])
    y1 = m3.dot(e, z)
    y2 = m3.dot(f, z)
    if p[P_GLOBAL] > 0.5:
        re = m3.mv(R, e)
        rf = m3.mv(R, f)
        return y1, y2, (re[1], -re[0], 0.0), (rf[1], -rf[0], 0.0)
    return y1, y2, m3.cross(e, h), m3.cross(f, h)


@kernel
def acc_blocks(x, Pb, aux, rec, p, acc, dt):
    """Gravity-direction update from the accelerometer (specific force, +g up at rest).

    Linear acceleration, three defences: (1) with acc_lp_tau > 0 the measurement is the
    accelerometer low-passed (one first-order stage, or two cascaded) in a frame integrated
    from the gyro alone (rotation does not smear the average, while linear acceleration,
    which comes and goes, averages out), rotated back into the body frame; (2) the noise
    std grows by acc_inflation per m/s^2 that the measured magnitude departs from gravity;
    (3) a chi-square gate on the 2-dof NIS rejects the rest. After acc_gate_timeout seconds
    of continuous rejection a sample is taken anyway (the state, not the world, is then the
    likelier culprit) and the tilt covariance is reopened. Returns (flags, P).
    """
    if not _acc_usable(acc, p):
        return F_ACC_BAD, Pb
    flags = 0
    tau = p[P_ACC_LP_TAU]
    if tau > 0.0:
        RI = rotmat_h((aux[A_QI], aux[A_QI + 1], aux[A_QI + 2], aux[A_QI + 3]))
        ai = m3.mv(RI, acc)
        if p[P_ACC_LP_ORDER] > 1.5:
            # two cascaded stages of tau/2: critically damped, 40 dB/decade above 1/tau
            alpha = min(1.0, 2.0 * dt / tau)
            for i in range(3):
                aux[A_ALPI + i] += alpha * (ai[i] - aux[A_ALPI + i])
                aux[A_ALPI2 + i] += alpha * (aux[A_ALPI + i] - aux[A_ALPI2 + i])
            acc = m3.mtv(RI, (aux[A_ALPI2], aux[A_ALPI2 + 1], aux[A_ALPI2 + 2]))
        else:
            alpha = min(1.0, dt / tau)
            for i in range(3):
                aux[A_ALPI + i] += alpha * (ai[i] - aux[A_ALPI + i])
            acc = m3.mtv(RI, (aux[A_ALPI], aux[A_ALPI + 1], aux[A_ALPI + 2]))
    # Updates at acc_rate: consecutive low-passed samples carry nearly the same information.
    aux[A_ACC_T] += dt
    dt_acc = aux[A_ACC_T]
    if p[P_ACC_RATE] > 0.0 and dt_acc * p[P_ACC_RATE] < 1.0:
        return 0, Pb
    aux[A_ACC_T] = 0.0
    na = math.sqrt(m3.dot(acc, acc))
    g = p[P_GRAVITY]
    dev = p[P_ACC_INFLATION] * (na - g)
    s_n = p[P_ACC_NOISE]
    var = (s_n * s_n + dev * dev) / (g * g)
    if dev * dev > s_n * s_n:
        flags |= F_ACC_INFLATED
    rec[R_ACC_VAR] = var
    ina = 1.0 / na
    z = (acc[0] * ina, acc[1] * ina, acc[2] * ina)
    R = r_wb(_state_q(x), p[P_JPL] > 0.5)
    y1, y2, h1, h2 = gravity_model(R, p, z)
    s11, s12, s22 = cov.theta_stats2(Pb, h1, h2, var)
    v = cov.nis2(s11, s12, s22, y1, y2)
    if v < 0.0:
        return flags | F_ACC_BAD, Pb
    rec[R_ACC_INNOV] = y1
    rec[R_ACC_INNOV + 1] = y2
    rec[R_ACC_NIS] = v
    decision = _gate(v, p[P_ACC_GATE], p[P_ACC_GATE_TIMEOUT], aux, A_ACC_REJ_T, dt_acc)
    if decision == 1:
        return flags | F_ACC_GATED, Pb
    up = _up(R, p)
    if decision == 2:
        flags |= F_ACC_FORCED
        Pb = cov.add_tilt_var(Pb, up, p[P_INIT_TILT] ** 2)
        s11, s12, s22 = cov.theta_stats2(Pb, h1, h2, var)
    # decoupled: no heading from gravity; the bias rows stay whole (tilt observes the
    # horizontal bias, and through the correlations what it can of the rest)
    mode = 1 if p[P_DECOUPLE] > 0.5 else 0
    Pb, dx = cov.theta_update2(Pb, h1, h2, y1, y2, s11, s12, s22, up, mode, up, 0, p[P_ACC_BIAS_GAIN])
    return flags | F_ACC_USED, inject(x, Pb, dx, p)


@kernel
def _undelay(mag, x, aux, delay):
    """The field a sample taken ``delay`` seconds ago would read now: the body has turned by
    phi = (w - b) delay since, so m_now = Exp(phi)^T m = Exp(-phi) m (Rodrigues; a negative
    delay, a field ahead of the gyro, as in the smoother's time-reversed pass, turns it
    back). The rate is this step's gyro, bias removed."""
    px = -(aux[A_GYR_LAST] - x[X_B]) * delay
    py = -(aux[A_GYR_LAST + 1] - x[X_B + 1]) * delay
    pz = -(aux[A_GYR_LAST + 2] - x[X_B + 2]) * delay
    t2 = px * px + py * py + pz * pz
    if t2 < 0.01:
        # sin(t)/t and (1 - cos t)/t^2 to t^4: below 3e-10 off for t < 0.1 rad (a 13 ms lag
        # at 7 rad/s), and no sqrt, sin or cos on the hot path
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    phi = (px, py, pz)
    c1 = m3.cross(phi, mag)
    c2 = m3.cross(phi, c1)
    return (
        mag[0] + a * c1[0] + b * c2[0],
        mag[1] + a * c1[1] + b * c2[1],
        mag[2] + a * c1[2] + b * c2[2],
    )


@kernel
def mag_blocks(x, Pb, aux, rec, p, mag):
    """Magnetometer update: heading only (default) or the full field direction.

    Heading: the field rotated into the world frame, m_w = R_wb m, should point north
    (+y); the residual is atan2(m_w,x, m_w,y) and only the world-z component of the error
    is observed (H = e_z^T for the global error, e_z^T R_wb for the local one), so a
    disturbed field cannot tilt the estimate. Disturbances: |m| and the dip are compared
    with a reference refined from accepted samples; a field that departs by more than
    mag_norm_tol or mag_dip_tol is not used; one that stays stable at its new value for
    mag_newref_time seconds becomes the new reference. Returns (flags, P).
    """
    if p[P_USE_MAG] < 0.5:
        return F_MAG_NONE, Pb
    if not _mag_usable(mag):
        return F_MAG_BAD, Pb
    aux[A_MAG_T] += aux[A_MAG_DT]
    aux[A_MAG_DT] = 0.0
    dt_mag = aux[A_MAG_T]  # time since the last sample this update looked at
    if p[P_MAG_RATE] > 0.0 and dt_mag * p[P_MAG_RATE] < 1.0:
        return 0, Pb
    aux[A_MAG_T] = 0.0
    flags = 0
    if p[P_MAG_DELAY] != 0.0:
        mag = _undelay(mag, x, aux, p[P_MAG_DELAY])
    R = r_wb(_state_q(x), p[P_JPL] > 0.5)
    nm = math.sqrt(m3.dot(mag, mag))
    inm = 1.0 / nm
    mw = m3.mv(R, mag)
    dip = -math.asin(max(-1.0, min(1.0, mw[2] * inm)))
    if aux[A_MREF_N] < 0.5:
        aux[A_MREF_NORM] = nm
        aux[A_MREF_DIP] = dip
        aux[A_MREF_N] = 1.0
        aux[A_MCAND_NORM] = nm
        aux[A_MCAND_DIP] = dip
        aux[A_MCAND_T] = 0.0
    dev_norm = nm / aux[A_MREF_NORM] - 1.0
    dev_dip = dip - aux[A_MREF_DIP]
    rec[R_MAG_NORM_DEV] = dev_norm
    rec[R_MAG_DIP_DEV] = dev_dip
    tol_n = p[P_MAG_NORM_TOL]
    tol_d = p[P_MAG_DIP_TOL]
    if abs(dev_norm) > tol_n or abs(dev_dip) > tol_d:
        flags |= F_MAG_DISTURBED
        if abs(nm / aux[A_MCAND_NORM] - 1.0) < 0.5 * tol_n and abs(dip - aux[A_MCAND_DIP]) < 0.5 * tol_d:
            aux[A_MCAND_T] += dt_mag
            a = min(1.0, dt_mag / CAND_TAU)
            aux[A_MCAND_NORM] += a * (nm - aux[A_MCAND_NORM])
            aux[A_MCAND_DIP] += a * (dip - aux[A_MCAND_DIP])
        else:
            aux[A_MCAND_NORM] = nm
            aux[A_MCAND_DIP] = dip
            aux[A_MCAND_T] = 0.0
        if aux[A_MCAND_T] < p[P_MAG_NEWREF_TIME]:
            return flags, Pb
        aux[A_MREF_NORM] = aux[A_MCAND_NORM]
        aux[A_MREF_DIP] = aux[A_MCAND_DIP]
        aux[A_MREF_N] = 1.0
        aux[A_MCAND_T] = 0.0
        flags = (flags & ~F_MAG_DISTURBED) | F_MAG_NEWREF
    else:
        aux[A_MCAND_NORM] = nm
        aux[A_MCAND_DIP] = dip
        aux[A_MCAND_T] = 0.0

    s = p[P_MAG_NOISE]
    vector = p[P_MAG_VECTOR] > 0.5
    up = _up(R, p)
    # decoupled: the field corrects only the rotation about up, and of the bias only its
    # component along the body's up axis (the one a heading error integrates)
    mode = 2 if p[P_DECOUPLE] > 0.5 else 0
    # both branches define the same names; the unused ones stay harmless placeholders
    h = h1 = h2 = up
    y = y1 = y2 = 0.0
    s1 = s11 = s12 = s22 = 1.0
    if vector:
        d = aux[A_MREF_DIP]
        z = (mag[0] * inm, mag[1] * inm, mag[2] * inm)
        y1, y2, h1, h2 = direction_model(R, p, z, (0.0, math.cos(d), -math.sin(d)))
        var = s * s
        s11, s12, s22 = cov.theta_stats2(Pb, h1, h2, var)
        v = cov.nis2(s11, s12, s22, y1, y2)
        if v < 0.0:
            return flags | F_MAG_BAD, Pb
        rec[R_MAG_INNOV] = y1
        rec[R_MAG_INNOV + 1] = y2
    else:
        mh = math.sqrt(mw[0] * mw[0] + mw[1] * mw[1])
        if mh < 1e-3 * nm:
            return flags | F_MAG_BAD, Pb  # field vertical: no heading in it
        y = math.atan2(mw[0], mw[1])
        h = up
        var = (s * nm / mh) ** 2
        s1 = cov.theta_stats1(Pb, h, var)
        v = y * y / s1
        rec[R_MAG_INNOV] = y
    rec[R_MAG_NIS] = v
    decision = _gate(v, p[P_MAG_GATE], p[P_MAG_GATE_TIMEOUT], aux, A_MAG_REJ_T, dt_mag)
    if decision == 1:
        return flags | F_MAG_GATED, Pb
    if decision == 2:
        flags |= F_MAG_FORCED
        # Reopen the heading (rotation about world up) before taking the sample.
        Pb = cov.add_axis_var(Pb, up, p[P_INIT_HEADING] ** 2)
        if vector:
            s11, s12, s22 = cov.theta_stats2(Pb, h1, h2, var)
        else:
            s1 = cov.theta_stats1(Pb, h, var)
    if vector:
        Pb, dx = cov.theta_update2(
            Pb, h1, h2, y1, y2, s11, s12, s22, up, mode, (R[6], R[7], R[8]), mode, p[P_MAG_BIAS_GAIN]
        )
    else:
        Pb, dx = cov.theta_update1(Pb, h, y, s1, up, mode, (R[6], R[7], R[8]), mode, p[P_MAG_BIAS_GAIN])
    Pb = inject(x, Pb, dx, p)
    # Refine the reference from fields the filter trusted: a running mean at first, then
    # an exponential average with time constant mag_ref_tau.
    n = aux[A_MREF_N]
    w = max(1.0 / (n + 1.0), min(1.0, dt_mag / p[P_MAG_REF_TAU]))
    aux[A_MREF_NORM] += w * (nm - aux[A_MREF_NORM])
    aux[A_MREF_DIP] += w * (dip - aux[A_MREF_DIP])
    aux[A_MREF_N] = n + 1.0
    return flags | F_MAG_USED, Pb


@kernel
def normalize_state(x):
    q = qnormalize(_state_q(x))
    for i in range(4):
        x[X_Q + i] = q[i]


@kernel
def clear_record(rec):
    for i in range(N_REC):
        rec[i] = 0.0


# -- the array forms: each loads P, runs one part, stores P (the step API uses these) --------


@kernel
def predict(x, P, aux, p, gyr, dt):
    """Propagate over dt with this gyro sample (see :func:`predict_blocks`); returns flags."""
    f, Pb, _, _ = predict_blocks(x, cov.load(P), aux, p, gyr, dt)
    cov.store(P, Pb)
    normalize_state(x)
    return f


@kernel
def update_rest(x, P, aux, rec, p, gyr, acc, dt):
    """Rest detection and zero-rate update (see :func:`rest_blocks`); returns flags."""
    f, Pb = rest_blocks(x, cov.load(P), aux, rec, p, gyr, acc, dt)
    cov.store(P, Pb)
    normalize_state(x)
    return f


@kernel
def update_acc(x, P, aux, rec, p, acc, dt):
    """Accelerometer update (see :func:`acc_blocks`); returns flags."""
    f, Pb = acc_blocks(x, cov.load(P), aux, rec, p, acc, dt)
    cov.store(P, Pb)
    normalize_state(x)
    return f


@kernel
def update_mag(x, P, aux, rec, p, mag):
    """Magnetometer update (see :func:`mag_blocks`); returns flags."""
    f, Pb = mag_blocks(x, cov.load(P), aux, rec, p, mag)
    cov.store(P, Pb)
    normalize_state(x)
    return f


@kernel
def _updates(x, P, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags):
    """After predict: rest / zero-rate, accelerometer and magnetometer updates, then P is
    stored and q renormalised. Returns the step's flags."""
    if flags & (F_GYR_BAD | F_DT_BAD) == 0:
        f, Pb = rest_blocks(x, Pb, aux, rec, p, gyr, acc, dt)
        flags |= f
    f, Pb = acc_blocks(x, Pb, aux, rec, p, acc, dt)
    flags |= f
    if has_mag:
        f, Pb = mag_blocks(x, Pb, aux, rec, p, mag)
        flags |= f
    else:
        flags |= F_MAG_NONE
    cov.store(P, Pb)
    normalize_state(x)
    return flags


@kernel
def reported_q(x, aux, p):
    """The attitude the filter reports: the state quaternion turned forward over imu_delay
    by the last good gyro sample less the bias: the predict's nominal kinematics (Sola 2017,
    eq. (260)) over d, q (x) Exp((w - b) d) for Hamilton. The samples lag the motion by d,
    so the state after sample k is the attitude at t_k - d; the rate of the last sample
    carries it to t_k with only past samples used."""
    q = _state_q(x)
    d = p[P_IMU_DELAY]
    if d == 0.0 or aux[A_INIT] < 0.5:
        return q
    dq = qexp(
        (aux[A_GYR_LAST] - x[X_B]) * d,
        (aux[A_GYR_LAST + 1] - x[X_B + 1]) * d,
        (aux[A_GYR_LAST + 2] - x[X_B + 2]) * d,
    )
    return qnormalize(compose_body(q, dq, p[P_JPL] > 0.5))


@kernel
def step(x, P, aux, rec, p, gyr, acc, mag, has_mag, dt):
    """One IMU sample: predict with this sample's gyro over dt (the interval it ends), then
    rest detection / zero-rate update, accelerometer and magnetometer updates.

    The first call initialises from the sample instead. gyr, acc, mag are 3-tuples;
    has_mag: a fresh magnetometer sample arrived with this IMU sample. P is loaded once and
    stored once; in between it lives in registers.
    """
    clear_record(rec)
    if aux[A_INIT] < 0.5:
        return initialize(x, P, aux, p, gyr, acc, mag, has_mag) | (0 if has_mag else F_MAG_NONE)
    flags, Pb, _, _ = predict_blocks(x, cov.load(P), aux, p, gyr, dt)
    return _updates(x, P, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags)


@kernel
def step_recording(x, P, aux, rec, p, gyr, acc, mag, has_mag, dt, x_prior, P_prior, F):
    """:func:`step`, also writing the prior (after predict, before the updates) into x_prior
    and P_prior and the step's transition into F (6, 6): what the smoother needs."""
    clear_record(rec)
    if aux[A_INIT] < 0.5:
        f = initialize(x, P, aux, p, gyr, acc, mag, has_mag) | (0 if has_mag else F_MAG_NONE)
        for i in range(7):
            x_prior[i] = x[i]
        for i in range(6):
            for j in range(6):
                P_prior[i, j] = P[i, j]
                F[i, j] = 1.0 if i == j else 0.0
        return f
    flags, Pb, A, B = predict_blocks(x, cov.load(P), aux, p, gyr, dt)
    cov.store(P_prior, Pb)
    for i in range(7):
        x_prior[i] = x[i]
    for i in range(6):
        for j in range(6):
            F[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(3):
            F[i, j] = A[3 * i + j]
            F[i, 3 + j] = B[3 * i + j]
    return _updates(x, P, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags)
