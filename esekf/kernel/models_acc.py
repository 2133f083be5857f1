"""The accelerometer: the gravity direction, through its low-pass, inflation and gate."""

from __future__ import annotations

import math

from esekf.kernel import cov, scale_teach
from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel import update as U
from esekf.kernel.adapt import acc_variance
from esekf.kernel.jit import kernel
from esekf.kernel.rot import r_wb
from esekf.kernel.state import finite3, state_q, up_axis


@kernel
def acc_usable(acc, p):
    if not finite3(acc):
        return False
    sat = p[L.P_ACC_SAT]
    if abs(acc[0]) >= sat or abs(acc[1]) >= sat or abs(acc[2]) >= sat:
        return False
    n2 = acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]
    g = p[L.P_GRAVITY]
    return n2 > (0.05 * g) ** 2  # free fall gives no direction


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
    if p[L.P_GLOBAL] > 0.5:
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
    if p[L.P_GLOBAL] > 0.5:
        re = m3.mv(R, e)
        rf = m3.mv(R, f)
        return y1, y2, (re[1], -re[0], 0.0), (rf[1], -rf[0], 0.0)
    return y1, y2, m3.cross(e, h), m3.cross(f, h)


@kernel
def scale_learns(x, aux, p, na):
    """Whether this accelerometer update may teach the gyro scale: the magnitude na of the
    measurement (the low-passed sample) within gyr_scale_acc_dev of gravity, and the last
    rate less the bias under gyr_scale_rate (a bound <= 0: no condition)."""
    dev = p[L.P_GYR_SCALE_ACC_DEV]
    if dev > 0.0 and abs(na - p[L.P_GRAVITY]) > dev:
        return False
    wmax = p[L.P_GYR_SCALE_RATE]
    if wmax > 0.0:
        w0 = aux[L.A_GYR_LAST] - x[L.X_B]
        w1 = aux[L.A_GYR_LAST + 1] - x[L.X_B + 1]
        w2 = aux[L.A_GYR_LAST + 2] - x[L.X_B + 2]
        if w0 * w0 + w1 * w1 + w2 * w2 > wmax * wmax:
            return False
    return True


@kernel
def _teach_scale(x, Pb, aux, p):
    """The scale's update from the slow low-pass (esekf.kernel.scale_teach), where its
    magnitude is within gyr_scale_acc_dev of gravity (a bound <= 0: always)."""
    m = (aux[L.A_GSL2], aux[L.A_GSL2 + 1], aux[L.A_GSL2 + 2])
    na = math.sqrt(m3.dot(m, m))
    dev = p[L.P_GYR_SCALE_ACC_DEV]
    if not (na > 0.0) or (dev > 0.0 and abs(na - p[L.P_GRAVITY]) > dev):
        return Pb
    z = (m[0] / na, m[1] / na, m[2] / na)
    R = r_wb(state_q(x), p[L.P_JPL] > 0.5)
    y1, y2, h1, h2 = gravity_model(R, p, z)
    e, f = _tangent_basis(R[6], R[7], R[8])
    return scale_teach.teach(aux, Pb, p, h1, h2, e, f, y1, y2, na)


@kernel
def _restart_lp(aux, p, acc, two):
    """After samples no gyro sample covered: the low-pass's stages moved towards this raw
    sample by the share of the error the stretch's guessed turn left in them. Both hold a
    direction: the stages are off by the turn's error, g sqrt(v) per tilt axis for the
    attitude variance v the stretch added (aux dt_missed_var), the raw sample by its linear
    acceleration, about acc_noise. Their weighted mean gives the raw sample the weight
    v g^2 / (v g^2 + acc_noise^2): all of it after a true gap or a stretch lost in fast,
    changing turns, little after one lost in a steady turn, where the turned average is still
    good and the raw sample may hold an acceleration."""
    g = p[L.P_GRAVITY]
    vt = aux[L.A_DT_MISSED_VAR] * g * g
    sn2 = p[L.P_ACC_NOISE] ** 2
    w = vt / (vt + sn2) if vt + sn2 > 0.0 else 1.0
    for i in range(3):
        aux[L.A_ALPI + i] += w * (acc[i] - aux[L.A_ALPI + i])
        if two:
            aux[L.A_ALPI2 + i] += w * (acc[i] - aux[L.A_ALPI2 + i])


@kernel
def acc_blocks(x, Pb, aux, rec, p, acc, dt):
    """Gravity-direction update from the accelerometer (specific force, +g up at rest).

    Linear acceleration, three defences: (1) with acc_lp_tau > 0 the measurement is the
    accelerometer low-passed (one first-order stage, or two cascaded) as a world-fixed
    average: kept in body coordinates and turned with the body by each predict's gyro
    increment (esekf.kernel.predict), so rotation does not smear it, while linear
    acceleration, which comes and goes, averages out; (2) the noise
    std grows by acc_inflation per m/s^2 that the measured magnitude departs from gravity;
    (3) a chi-square gate on the 2-dof NIS rejects the rest. After acc_gate_timeout seconds
    of continuous rejection a sample is taken anyway (the state, not the world, is then the
    likelier culprit) and the tilt covariance is reopened. Returns (flags, P).
    """
    if not acc_usable(acc, p):
        return L.F_ACC_BAD, Pb
    flags = 0
    slow = cov.scale_in(Pb, aux) and p[L.P_GYR_SCALE_LP_TAU] > 0.0
    if slow and scale_teach.feed(aux, p, acc, dt):
        Pb = _teach_scale(x, Pb, aux, p)
    tau = p[L.P_ACC_LP_TAU]
    if tau > 0.0:
        two = p[L.P_ACC_LP_ORDER] > 1.5
        dt_lp = dt  # the time this sample stands for
        if aux[L.A_DT_MISSED] > 0.0:
            _restart_lp(aux, p, acc, two)
            dt_lp = dt - aux[L.A_DT_MISSED]
        if two:
            # two cascaded stages of tau/2: critically damped, 40 dB/decade above 1/tau
            alpha = min(1.0, 2.0 * dt_lp / tau)
            for i in range(3):
                aux[L.A_ALPI + i] += alpha * (acc[i] - aux[L.A_ALPI + i])
                aux[L.A_ALPI2 + i] += alpha * (aux[L.A_ALPI + i] - aux[L.A_ALPI2 + i])
            acc = (aux[L.A_ALPI2], aux[L.A_ALPI2 + 1], aux[L.A_ALPI2 + 2])
        else:
            alpha = min(1.0, dt_lp / tau)
            for i in range(3):
                aux[L.A_ALPI + i] += alpha * (acc[i] - aux[L.A_ALPI + i])
            acc = (aux[L.A_ALPI], aux[L.A_ALPI + 1], aux[L.A_ALPI + 2])
    # Updates at acc_rate: consecutive low-passed samples carry nearly the same information.
    aux[L.A_ACC_T] += dt
    dt_acc = aux[L.A_ACC_T]
    rate = p[L.P_ACC_RATE]
    if rate > 0.0:
        if dt_acc * rate < 1.0:
            return 0, Pb
        # the time beyond one period counts towards the next, so that jittered stamps keep
        # the mean rate (a 100 Hz log whose intervals straddle 10 ms updates every sample)
        aux[L.A_ACC_T] = min(dt_acc - 1.0 / rate, 1.0 / rate)
    else:
        aux[L.A_ACC_T] = 0.0
    na = math.sqrt(m3.dot(acc, acc))
    g = p[L.P_GRAVITY]
    dev = p[L.P_ACC_INFLATION] * (na - g)
    s_n = p[L.P_ACC_NOISE]
    var = (s_n * s_n + dev * dev) / (g * g)
    if dev * dev > s_n * s_n:
        flags |= L.F_ACC_INFLATED
    ina = 1.0 / na
    z = (acc[0] * ina, acc[1] * ina, acc[2] * ina)
    R = r_wb(state_q(x), p[L.P_JPL] > 0.5)
    y1, y2, h1, h2 = gravity_model(R, p, z)
    if p[L.P_ACC_ADAPT_TAU] > 0.0:
        # the sensor's own noise, learned from its residuals, where it exceeds acc_noise
        var = acc_variance(aux, Pb, p, h1, h2, y1, y2, s_n * s_n / (g * g), dt_acc) + dev * dev / (g * g)
    rec[L.R_ACC_VAR] = var
    up = up_axis(R, p)
    # decoupled: no heading from gravity; the bias rows stay whole (tilt observes the
    # horizontal bias, and through the correlations what it can of the rest)
    mode = 1 if p[L.P_DECOUPLE] > 0.5 else 0
    if cov.scale_in(Pb, aux):
        # with the slow low-pass the scale learns from it alone
        aux[L.A_GS_HOLD] = 0.0 if not slow and scale_learns(x, aux, p, na) else 1.0
    outcome, Pb = U.measure(
        x, Pb, p, U.ROWS2, (y1, y2, 0.0), h1, h2, var, rec, L.R_ACC_INNOV, L.R_ACC_NIS,
        aux, L.A_ACC_REJ_T, p[L.P_ACC_GATE], p[L.P_ACC_GATE_TIMEOUT], dt_acc,
        (up, p[L.P_INIT_TILT] ** 2, 0.0),  # forced: reopen the tilt
        (up, mode, up, 0, p[L.P_ACC_BIAS_GAIN]), aux, U.Z3, U.Z3,
    )  # fmt: skip
    aux[L.A_GS_HOLD] = 0.0
    if outcome == U.BAD:
        return flags | L.F_ACC_BAD, Pb
    if outcome == U.GATED:
        return flags | L.F_ACC_GATED, Pb
    if outcome == U.FORCED:
        flags |= L.F_ACC_FORCED
    return flags | L.F_ACC_USED, Pb
