"""The gyro scale taught by a slow low-pass of the accelerometer (gyr_scale_lp_tau > 0).

Linear acceleration is what keeps the accelerometer's own updates from teaching the scale:
over a second it fakes a tilt, and the scale's states would take a turn's share of it. Over
tau seconds its mean is the change of velocity over tau divided by tau, small for any motion
that does not drift away, so a low-pass of tau = 10 s sees gravity alone to a few
hundredths of a m/s^2. The price is the delay: the low-pass is a world-fixed average kept in
the body frame and turned with the body by the gyro (as the accelerometer's own low-pass,
esekf.kernel.models_acc), so a scale error s turns it wrongly by what the body turned over
the averaging time. That error is exactly what teaches the scale, and it is modelled: with
m the low-pass (two cascaded first-order stages of tau / 2, body frame) and D = dm/ds its
sensitivity to the scale correction, each predict turns both,

    m <- A m,    D <- A D + [A m]x Jr(theta) diag(u) dt    (u = w_m - b, theta = (1 + s) u dt,
                                                             A = Exp(theta)^T),

the first-order change of Exp(theta)^T m with theta: Exp(theta + d) = Exp(theta) Exp(Jr d)
with Jr the right Jacobian of SO(3) (Sola 2017 sec. 4.3.3), here to first order, I - [u dt]x
/ 2 (the rest is O(|u dt|^2), or O(s |u dt|)), and Exp(dphi)^T v = v + [v]x dphi (Sola 2017
eq. (143), the rotation of a vector by a small perturbation). Each sample a moves m by alpha
(a - m) and scales D by 1 - alpha (a does not depend on s). The truth then reads m = g R^T
e_z + D (s - s_true) + (what linear acceleration leaves), so its direction z = m / |m| is a
measurement of the tilt and of the scale's error, with the tilt rows of the accelerometer's
model (esekf.kernel.models_acc.gravity_model) and the scale rows -e_j^T D / |m| on the same
tangent basis e_j. The update is a Schmidt update of everything but the scale (Sola 2017
sec. 6.1, the Joseph form with the gain's other rows zero): the tilt keeps what the
accelerometer's own updates make of it, the same data are not counted twice, and the scale
learns from the correlation of its error with the tilt's. After a correction ds the
low-pass is the one the corrected scale would have turned, m + D ds.

It runs TEACH_PER_TAU times per tau, each with the variance of one correlation time's worth
of linear acceleration (gyr_scale_lp_noise) times TEACH_PER_TAU, so that a time constant of
data counts once.
"""

from __future__ import annotations

import math

from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel.jit import kernel

TEACH_PER_TAU = 10.0  # updates of the scale per time constant of the slow low-pass


@kernel
def _turn_stage(aux, at_m, at_d, A, u, dt):
    """One stage (m at at_m, D at at_d): D <- A D + [A m]x Jr diag(u) dt, m <- A m, with
    Jr = I - [u dt]x / 2 the right Jacobian of the turn to first order (module docstring)."""
    am = m3.mv(A, (aux[at_m], aux[at_m + 1], aux[at_m + 2]))
    D = (aux[at_d], aux[at_d + 1], aux[at_d + 2], aux[at_d + 3], aux[at_d + 4], aux[at_d + 5],
         aux[at_d + 6], aux[at_d + 7], aux[at_d + 8])  # fmt: skip
    S = m3.skew(am)
    SJ = m3.axpy(-0.5, m3.mul(S, m3.skew((u[0] * dt, u[1] * dt, u[2] * dt))), S)
    AD = m3.mul(A, D)
    for r in range(3):
        for c in range(3):
            aux[at_d + 3 * r + c] = AD[3 * r + c] + SJ[3 * r + c] * u[c] * dt
    for i in range(3):
        aux[at_m + i] = am[i]


@kernel
def transport(aux, A, u, dt):
    """Turn the slow low-pass and its sensitivity with the body over one predict (A: the
    body-frame turn of a world-fixed vector, u = w_m - b)."""
    if aux[L.A_GSL_T] <= 0.0:
        return
    _turn_stage(aux, L.A_GSL1, L.A_GSL_D1, A, u, dt)
    _turn_stage(aux, L.A_GSL2, L.A_GSL_D2, A, u, dt)


@kernel
def feed(aux, p, acc, dt):
    """One accelerometer sample into the slow low-pass; it restarts after dropped samples
    (the turn over them was a guess). Returns True when a scale update is due."""
    tau = p[L.P_GYR_SCALE_LP_TAU]
    if aux[L.A_GSL_T] <= 0.0 or aux[L.A_DT_MISSED] > 0.0:
        for i in range(3):
            aux[L.A_GSL1 + i] = acc[i]
            aux[L.A_GSL2 + i] = acc[i]
        for i in range(9):
            aux[L.A_GSL_D1 + i] = 0.0
            aux[L.A_GSL_D2 + i] = 0.0
        aux[L.A_GSL_T] = 1e-9  # started
        aux[L.A_GSL_DUE] = 0.0
        return False
    alpha = min(1.0, 2.0 * dt / tau)
    for i in range(3):
        aux[L.A_GSL1 + i] += alpha * (acc[i] - aux[L.A_GSL1 + i])
        aux[L.A_GSL2 + i] += alpha * (aux[L.A_GSL1 + i] - aux[L.A_GSL2 + i])
    for i in range(9):
        aux[L.A_GSL_D2 + i] += alpha * (aux[L.A_GSL_D1 + i] - aux[L.A_GSL_D2 + i])
        aux[L.A_GSL_D1 + i] *= 1.0 - alpha
    aux[L.A_GSL_T] += dt
    aux[L.A_GSL_DUE] += dt
    if aux[L.A_GSL_T] < tau or aux[L.A_GSL_DUE] * TEACH_PER_TAU < tau:
        return False  # not yet filled, or not yet time
    aux[L.A_GSL_DUE] = 0.0
    return True


@kernel
def _ph(Pb, ht, hk):
    """P h^T by blocks (t, b, o, k) for a row with tilt part ht and scale part hk."""
    Ptt, Ptb, _, Pto, _, _, Ptk, Pbk, Pkk, Pok, _ = Pb
    mt = m3.v_axpy(1.0, m3.mv(Ptt, ht), m3.mv(Ptk, hk))
    mb = m3.v_axpy(1.0, m3.mtv(Ptb, ht), m3.mv(Pbk, hk))
    mo = m3.v_axpy(1.0, m3.mtv(Pto, ht), m3.mv(Pok, hk))
    mk = m3.v_axpy(1.0, m3.mtv(Ptk, ht), m3.mv(Pkk, hk))
    return mt, mb, mo, mk


@kernel
def _less_outer(B, m1, k1, m2, k2):
    """B - m1 k1^T - m2 k2^T."""
    return m3.add_outer(m3.add_outer(B, -1.0, m1, k1), -1.0, m2, k2)


@kernel
def teach(aux, Pb, p, h1, h2, e, f, y1, y2, na):
    """The Schmidt update of the scale from the slow low-pass's direction (see the module
    docstring): h1, h2 its tilt rows and y1, y2 its residual on the tangent basis e, f; na
    its magnitude. Returns P; the scale's estimate and the low-pass are corrected in aux."""
    D2 = (aux[L.A_GSL_D2], aux[L.A_GSL_D2 + 1], aux[L.A_GSL_D2 + 2], aux[L.A_GSL_D2 + 3],
          aux[L.A_GSL_D2 + 4], aux[L.A_GSL_D2 + 5], aux[L.A_GSL_D2 + 6], aux[L.A_GSL_D2 + 7],
          aux[L.A_GSL_D2 + 8])  # fmt: skip
    k1 = m3.mtv(D2, e)
    k2 = m3.mtv(D2, f)
    k1 = (-k1[0] / na, -k1[1] / na, -k1[2] / na)
    k2 = (-k2[0] / na, -k2[1] / na, -k2[2] / na)
    g = p[L.P_GRAVITY]
    sn = p[L.P_GYR_SCALE_LP_NOISE] / g
    r = sn * sn * TEACH_PER_TAU
    t1, b1, o1, c1 = _ph(Pb, h1, k1)
    t2, b2, o2, c2 = _ph(Pb, h2, k2)
    s11 = m3.dot(h1, t1) + m3.dot(k1, c1) + r
    s22 = m3.dot(h2, t2) + m3.dot(k2, c2) + r
    s12 = 0.5 * (m3.dot(h1, t2) + m3.dot(k1, c2) + m3.dot(h2, t1) + m3.dot(k2, c1))
    det = s11 * s22 - s12 * s12
    if not (det > 0.0) or not math.isfinite(det):
        return Pb
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    nis = y1 * (i11 * y1 + i12 * y2) + y2 * (i12 * y1 + i22 * y2)
    gate = p[L.P_ACC_GATE]
    if not math.isfinite(nis) or (gate > 0.0 and nis > gate):
        return Pb
    # the scale's gain columns K = [c1 c2] S^-1
    ka = m3.lin2(i11, c1, i12, c2)
    kb = m3.lin2(i12, c1, i22, c2)
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    Ptk = _less_outer(Ptk, t1, ka, t2, kb)
    Pbk = _less_outer(Pbk, b1, ka, b2, kb)
    Pok = _less_outer(Pok, o1, ka, o2, kb)
    # Joseph: Pkk - K M^T - M K^T + K S K^T, M = [c1 c2]
    Pkk = _less_outer(_less_outer(Pkk, ka, c1, kb, c2), c1, ka, c2, kb)
    Pkk = m3.add_outer(m3.add_outer(Pkk, s11, ka, ka), s22, kb, kb)
    Pkk = m3.sym(m3.add_outer(m3.add_outer(Pkk, s12, ka, kb), s12, kb, ka))
    cap = p[L.P_GYR_SCALE_MAX]
    ds = m3.lin2(y1, ka, y2, kb)
    for i in range(3):
        s = aux[L.A_GS + i] + ds[i]
        if cap > 0.0:
            s = min(max(s, -cap), cap)
        ds_i = s - aux[L.A_GS + i]
        aux[L.A_GS + i] = s
        # the low-pass as the corrected scale would have turned it: m + D ds
        for r_ in range(3):
            aux[L.A_GSL1 + r_] += aux[L.A_GSL_D1 + 3 * r_ + i] * ds_i
            aux[L.A_GSL2 + r_] += aux[L.A_GSL_D2 + 3 * r_ + i] * ds_i
    return (Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)
