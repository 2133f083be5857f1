"""The magnetometer: heading or field direction, with its disturbance detector and reference.

Hard-iron offset (mag_offset_sigma > 0): the field model becomes m = R_wb^T m_w + o + n with
o a body-fixed offset, a random walk, estimated as three more error states (their
covariance blocks in aux, see esekf.kernel.cov). The measurement is taken from the
corrected field m_c = m - o_hat; with do = o - o_hat, m_c = R^T m_w + do + n, so each
residual row gains an offset part, the derivative of the residual with respect to m_c
(Sola 2017 sec. 6.1.1's H, extended by the offset's block):

- vector: y_j = e_j . z, z = m_c / |m_c|, dz/dm_c = (I - z z^T) / |m_c|, so
  H_o,j = (e_j - (e_j . z) z)^T / |m_c|;
- heading: y = atan2(a, b) with (a, b) the first two components of m_w = R m_c, so
  H_o = (b r_1 - a r_2)^T / (a^2 + b^2), r_i the rows of R_wb.

The offset is separable from the heading only while the body turns (at a fixed attitude
a heading error and an offset give the same residual): the Kalman filter's correlations
keep the split where the prior puts it, and the heading's own prior is widened by the
offset's (see esekf.kernel.initial). The disturbance detector compares the corrected
field with its reference and allows the departure the offset's uncertainty explains, so
that an uncalibrated field is not refused before the offset is learned.
"""

from __future__ import annotations

import math

from esekf.kernel import cov
from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel import update as U
from esekf.kernel.hardiron import iron_correct, iron_feed
from esekf.kernel.jit import kernel
from esekf.kernel.models_acc import _tangent_basis, direction_model
from esekf.kernel.rot import boxplus, r_wb
from esekf.kernel.state import finite3, state_q, up_axis

CAND_TAU = 1.0  # s, smoothing of a candidate magnetic reference


@kernel
def mag_usable(mag):
    if not finite3(mag):
        return False
    # a zero field has no direction; any unit works (the Earth's field in tesla squares to
    # about 2.5e-9), so the floor is far below every unit's field
    return mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2] > 1e-24


@kernel
def _undelay(mag, x, aux, delay):
    """The field a sample taken ``delay`` seconds ago would read now: the body has turned by
    phi = (w - b) delay since, so m_now = Exp(phi)^T m = Exp(-phi) m (Rodrigues; a negative
    delay, a field ahead of the gyro, as in the smoother's time-reversed pass, turns it
    back). The rate is this step's gyro, bias removed."""
    px = -(aux[L.A_GYR_LAST] - x[L.X_B]) * delay
    py = -(aux[L.A_GYR_LAST + 1] - x[L.X_B + 1]) * delay
    pz = -(aux[L.A_GYR_LAST + 2] - x[L.X_B + 2]) * delay
    t2 = px * px + py * py + pz * pz
    if t2 < 0.01:
        # sin(t)/t and (1 - cos t)/t^2 to t^4: below 3e-10 off for t < 0.1 rad (the
        # first omitted terms, t^6/5040 and t^6/40320), and no sqrt, sin or cos on the hot path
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
def field_rows(R, p, mag, nm, mw, d, vector, offset):
    """The residual of the (corrected) field mag, |mag| = nm, mw = R mag, and its rows:
    (ok, kind, y, var, h1, h2, ho1, ho2); h on the attitude, ho on the offset (zero unless
    offset). Vector: the direction against the reference of dip d; heading: the angle of
    the horizontal field from north (not ok when the field is vertical)."""
    s = p[L.P_MAG_NOISE]
    inm = 1.0 / nm
    ho1 = ho2 = U.Z3
    if vector:
        z = (mag[0] * inm, mag[1] * inm, mag[2] * inm)
        rw = (0.0, math.cos(d), -math.sin(d))
        y1, y2, h1, h2 = direction_model(R, p, z, rw)
        if offset:
            h = m3.mtv(R, rw)
            e, f = _tangent_basis(h[0], h[1], h[2])
            ho1 = m3.v_axpy(-m3.dot(e, z) * inm, z, m3.lin2(inm, e, 0.0, e))
            ho2 = m3.v_axpy(-m3.dot(f, z) * inm, z, m3.lin2(inm, f, 0.0, f))
        return True, U.ROWS2, (y1, y2, 0.0), s * s, h1, h2, ho1, ho2
    up = up_axis(R, p)
    mh = math.sqrt(mw[0] * mw[0] + mw[1] * mw[1])
    if mh < 1e-3 * nm:
        return False, U.ROWS1, U.Z3, 1.0, up, up, ho1, ho2
    if offset:
        a, b = mw[0] / (mh * mh), mw[1] / (mh * mh)
        ho1 = (b * R[0] - a * R[3], b * R[1] - a * R[4], b * R[2] - a * R[5])
    return True, U.ROWS1, (math.atan2(mw[0], mw[1]), 0.0, 0.0), (s * nm / mh) ** 2, up, up, ho1, ho2


@kernel
def _offset_observable(R, aux, p, dt_mag):
    """Whether the offset may be learned: once the Earth field's unit direction, as the
    attitude estimate puts it in the body frame, has turned enough that its running mean
    (over mag_ref_tau) falls short of unit length by mag_offset_coverage. A heading error
    moves that mean only by a constant turn about up, so the test does not depend on it.
    Until then the offset's rows stay zero: with no correlation built, the filter is the
    one with the offset held at its estimate, and the heading keeps the field's whole
    information. Once observable it stays so (the correlations then carry the split)."""
    if aux[L.A_MO_LEARN] > 0.5:
        return True
    need = p[L.P_MAG_OFFSET_COVERAGE]
    if not (need > 0.0):
        aux[L.A_MO_LEARN] = 1.0
        return True
    d = aux[L.A_MREF_DIP] if aux[L.A_MREF_N] > 0.5 else 0.0
    u = m3.mtv(R, (0.0, math.cos(d), -math.sin(d)))
    n = aux[L.A_MO_DIR_N] + 1.0
    aux[L.A_MO_DIR_N] = n
    w = max(1.0 / n, min(1.0, dt_mag / p[L.P_MAG_REF_TAU]))
    for i in range(3):
        aux[L.A_MO_DIR + i] += w * (u[i] - aux[L.A_MO_DIR + i])
    mean = (aux[L.A_MO_DIR], aux[L.A_MO_DIR + 1], aux[L.A_MO_DIR + 2])
    if 1.0 - math.sqrt(m3.dot(mean, mean)) >= need:
        aux[L.A_MO_LEARN] = 1.0
        return True
    return False


@kernel
def _average(aux, p, mag, dt_mag):
    """With mag_rate: this raw sample added to those since the last update; returns (their
    mean, how long before now that mean was measured on average, whether an update is due).
    The samples between two updates are averaged, not dropped, so that their white noise
    still averages out. The body-frame mean of a turning body's field is, to first order in
    the turn, the field at the samples' mean time, and the update turns it forward over
    that lag as over mag_delay (:func:`_undelay`); a body-fixed offset averages exactly."""
    for i in range(3):
        aux[L.A_MAG_SUM + i] += mag[i]
    aux[L.A_MAG_SUM_N] += 1.0
    aux[L.A_MAG_SUM_T] += dt_mag
    # due within a millionth of the period: stamps rounded to the nanosecond must not make a
    # 400 Hz log's fourth sample miss a 100 Hz update
    if dt_mag * p[L.P_MAG_RATE] < 1.0 - 1e-6:
        return mag, 0.0, False
    n = aux[L.A_MAG_SUM_N]
    m = (aux[L.A_MAG_SUM] / n, aux[L.A_MAG_SUM + 1] / n, aux[L.A_MAG_SUM + 2] / n)
    lag = dt_mag - aux[L.A_MAG_SUM_T] / n
    for i in range(3):
        aux[L.A_MAG_SUM + i] = 0.0
    aux[L.A_MAG_SUM_N] = 0.0
    aux[L.A_MAG_SUM_T] = 0.0
    return m, lag, True


@kernel
def _iron(x, Pb, aux, p, mag):
    """The online hard-iron estimate (esekf.kernel.hardiron), fed with the raw samples by
    :func:`mag_blocks`, applied to the field mag: (field to use, its relative variance
    across up, flags, P, R_wb of the attitude after it). When an offset is first applied the
    disturbance reference is rebuilt from the corrected field and the heading is taken from
    it (see below); later the trust may lapse and return, but an offset stays applied, so
    the heading and reference are not taken again."""
    R = r_wb(state_q(x), p[L.P_JPL] > 0.5)
    first = not (aux[L.A_HI_LAST_V] > 0.0)
    state, mc, v = iron_correct(aux, p, mag, (R[6], R[7], R[8]))
    if state == 1:
        return mag, 0.0, 0, Pb, R
    if first:
        aux[L.A_MREF_N] = 0.0
        # the heading so far came from the biased field (or from the gyro since), which a
        # large offset turns by anything as the body turns: take it from the corrected field
        # instead, as the initial alignment takes it from the first field (a world-frame
        # turn about up by the corrected field's angle from north), and reopen it by that turn
        # (the covariance is not reset to the turned state: the turn is no small error, and
        # the reopening dominates what a reset would change)
        b = m3.mv(R, mc)
        d = math.atan2(b[0], b[1])
        u = up_axis(R, p)
        q = boxplus(state_q(x), (d * u[0], d * u[1], d * u[2]), p[L.P_GLOBAL] > 0.5, p[L.P_JPL] > 0.5)
        for i in range(4):
            x[L.X_Q + i] = q[i]
        Pb = cov.add_axis_var(Pb, u, d * d)
        R = r_wb(q, p[L.P_JPL] > 0.5)
    return mc, v, L.F_MAG_IRON, Pb, R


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
    if p[L.P_USE_MAG] < 0.5:
        return L.F_MAG_NONE, Pb
    if not mag_usable(mag):
        return L.F_MAG_BAD, Pb
    dt_s = aux[L.A_MAG_DT]  # time since the last sample
    aux[L.A_MAG_T] += dt_s
    aux[L.A_MAG_DT] = 0.0
    dt_mag = aux[L.A_MAG_T]  # time since the last sample this update looked at
    # the online hard-iron fit (unless the offset's error states take the hard iron)
    iron = p[L.P_MAG_IRON_TAU] > 0.0 and not (p[L.P_MAG_OFFSET_SIGMA] > 0.0)
    if iron:
        iron_feed(aux, p, mag, dt_s)  # every raw sample teaches the fit
    lag = 0.0  # how long ago the field used below was measured, on average (s)
    if p[L.P_MAG_RATE] > 0.0:
        mag, lag, due = _average(aux, p, mag, dt_mag)
        if not due:
            return 0, Pb
        # the time beyond one period counts towards the next, so that jittered stamps keep
        # the mean rate (as the accelerometer's acc_rate)
        aux[L.A_MAG_T] = min(max(dt_mag - 1.0 / p[L.P_MAG_RATE], 0.0), 1.0 / p[L.P_MAG_RATE])
    else:
        aux[L.A_MAG_T] = 0.0
    flags = 0
    iron_var = 0.0  # relative variance of the applied hard-iron estimate across up
    # the attitude's matrix, taken once: nothing below changes the attitude
    if iron:
        mag, iron_var, flags, Pb, R = _iron(x, Pb, aux, p, mag)
    else:
        R = r_wb(state_q(x), p[L.P_JPL] > 0.5)
    offset = p[L.P_MAG_OFFSET_SIGMA] > 0.0
    slack = 0.0  # departure of the corrected field the offset's uncertainty explains (relative)
    if offset:
        if aux[L.A_MO_INIT] < 0.5:
            s0 = (p[L.P_MAG_OFFSET_SIGMA] * math.sqrt(m3.dot(mag, mag))) ** 2
            Pb = cov.with_oo(Pb, (s0, 0.0, 0.0, 0.0, s0, 0.0, 0.0, 0.0, s0))
            aux[L.A_MO_INIT] = 1.0
        # the offset is body-fixed: removed before the lag turns the Earth's part
        mag = (mag[0] - aux[L.A_MO], mag[1] - aux[L.A_MO + 1], mag[2] - aux[L.A_MO + 2])
        if not mag_usable(mag):
            return L.F_MAG_BAD, Pb
        Poo = Pb[5]
        slack = 3.0 * math.sqrt(max(Poo[0], Poo[4], Poo[8]) / m3.dot(mag, mag))
        offset = _offset_observable(R, aux, p, dt_mag)
    if p[L.P_MAG_DELAY] + lag != 0.0:
        mag = _undelay(mag, x, aux, p[L.P_MAG_DELAY] + lag)
    nm = math.sqrt(m3.dot(mag, mag))
    inm = 1.0 / nm
    mw = m3.mv(R, mag)
    dip = -math.asin(max(-1.0, min(1.0, mw[2] * inm)))
    if slack > p[L.P_MAG_NORM_TOL]:
        # the offset is still too uncertain for the corrected field to say anything about a
        # disturbance: the reference follows it, and is rebuilt once the offset is known
        aux[L.A_MREF_N] = 0.0
    if aux[L.A_MREF_N] < 0.5:
        aux[L.A_MREF_NORM] = nm
        aux[L.A_MREF_DIP] = dip
        aux[L.A_MREF_N] = 1.0
        aux[L.A_MCAND_NORM] = nm
        aux[L.A_MCAND_DIP] = dip
        aux[L.A_MCAND_T] = 0.0
    dev_norm = nm / aux[L.A_MREF_NORM] - 1.0
    dev_dip = dip - aux[L.A_MREF_DIP]
    rec[L.R_MAG_NORM_DEV] = dev_norm
    rec[L.R_MAG_DIP_DEV] = dev_dip
    tol_n = p[L.P_MAG_NORM_TOL] + slack
    tol_d = p[L.P_MAG_DIP_TOL] + slack
    if abs(dev_norm) > tol_n or abs(dev_dip) > tol_d:
        flags |= L.F_MAG_DISTURBED
        if abs(nm / aux[L.A_MCAND_NORM] - 1.0) < 0.5 * tol_n and abs(dip - aux[L.A_MCAND_DIP]) < 0.5 * tol_d:
            aux[L.A_MCAND_T] += dt_mag
            a = min(1.0, dt_mag / CAND_TAU)
            aux[L.A_MCAND_NORM] += a * (nm - aux[L.A_MCAND_NORM])
            aux[L.A_MCAND_DIP] += a * (dip - aux[L.A_MCAND_DIP])
        else:
            aux[L.A_MCAND_NORM] = nm
            aux[L.A_MCAND_DIP] = dip
            aux[L.A_MCAND_T] = 0.0
        if aux[L.A_MCAND_T] < p[L.P_MAG_NEWREF_TIME]:
            return flags, Pb
        aux[L.A_MREF_NORM] = aux[L.A_MCAND_NORM]
        aux[L.A_MREF_DIP] = aux[L.A_MCAND_DIP]
        aux[L.A_MREF_N] = 1.0
        aux[L.A_MCAND_T] = 0.0
        flags = (flags & ~L.F_MAG_DISTURBED) | L.F_MAG_NEWREF
    else:
        aux[L.A_MCAND_NORM] = nm
        aux[L.A_MCAND_DIP] = dip
        aux[L.A_MCAND_T] = 0.0

    vector = p[L.P_MAG_VECTOR] > 0.5
    up = up_axis(R, p)
    # decoupled: the field corrects only the rotation about up, and of the bias only its
    # component along the body's up axis (the one a heading error integrates)
    mode = 2 if p[L.P_DECOUPLE] > 0.5 else 0
    ok, kind, y, var, h1, h2, ho1, ho2 = field_rows(R, p, mag, nm, mw, aux[L.A_MREF_DIP], vector, offset)
    if not ok:
        return flags | L.F_MAG_BAD, Pb  # field vertical: no heading in it
    if iron_var > 0.0:
        # the estimate's own error turns the field by about its relative size (heading: over
        # the horizontal part's share)
        var += iron_var * (1.0 if vector else nm * nm / (mw[0] * mw[0] + mw[1] * mw[1]))
    outcome, Pb = U.measure(
        x, Pb, p, kind, y, h1, h2, var, rec, L.R_MAG_INNOV, L.R_MAG_NIS,
        aux, L.A_MAG_REJ_T, p[L.P_MAG_GATE], p[L.P_MAG_GATE_TIMEOUT], dt_mag,
        (up, 0.0, p[L.P_INIT_HEADING] ** 2),  # forced: reopen the heading (rotation about up)
        (up, mode, (R[6], R[7], R[8]), mode, p[L.P_MAG_BIAS_GAIN]), aux, ho1, ho2,
    )  # fmt: skip
    if outcome == U.BAD:
        return flags | L.F_MAG_BAD, Pb
    if outcome == U.GATED:
        return flags | L.F_MAG_GATED, Pb
    if outcome == U.FORCED:
        flags |= L.F_MAG_FORCED
    # Refine the reference from fields the filter trusted: a running mean at first, then
    # an exponential average with time constant mag_ref_tau.
    n = aux[L.A_MREF_N]
    w = max(1.0 / (n + 1.0), min(1.0, dt_mag / p[L.P_MAG_REF_TAU]))
    aux[L.A_MREF_NORM] += w * (nm - aux[L.A_MREF_NORM])
    aux[L.A_MREF_DIP] += w * (dip - aux[L.A_MREF_DIP])
    aux[L.A_MREF_N] = n + 1.0
    return flags | L.F_MAG_USED, Pb


@kernel
def record_offset(aux, rec, p):
    """The offset estimate and its variances into this step's record (after P is stored):
    the offset states', or the online hard-iron fit's applied offset."""
    if p[L.P_MAG_OFFSET_SIGMA] > 0.0:
        for i in range(3):
            rec[L.R_MAG_OFFSET + i] = aux[L.A_MO + i]
            rec[L.R_MAG_OFFSET_VAR + i] = aux[L.A_P_OO + 4 * i]
    elif p[L.P_MAG_IRON_TAU] > 0.0:
        for i in range(3):
            rec[L.R_MAG_OFFSET + i] = aux[L.A_HI_B + i]
            rec[L.R_MAG_OFFSET_VAR + i] = aux[L.A_HI_B_VAR + i]
