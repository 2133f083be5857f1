"""Covariance arithmetic of the error [dtheta, db] (and the optional magnetometer offset
do and gyro scale correction ds) on its 3x3 blocks.

The covariance travels through a step as a tuple
``Pb = (Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)`` of row-major 9-tuples (k
for the scale) and a flag, loaded once per step and stored once: the compiler keeps it in registers
instead of reloading the numbers around every update. The first three come from the (6, 6)
array P; the offset's three from the auxiliary state (layout A_P_TO, A_P_BO, A_P_OO), the
scale's four likewise (L.A_P_TK, L.A_P_BK, L.A_P_KK, L.A_P_OK), all zero without those states
(:func:`offset_on`, :func:`scale_on`), in which case every operation leaves them alone
and does exactly the arithmetic of the 6-state filter. ``ext`` is False in a run that cannot
carry those states (:func:`load`): then every test of them is False whatever aux holds,
which the compiler, given the constant, folds away with their blocks and branches. Every
operation leaves the diagonal blocks exactly symmetric (it computes their upper triangles
and mirrors them, or symmetrises them), so P is symmetric by construction.

Propagation exploits the block structure of F (Sola 2017 sec. 5.4.3, eqs. (269)-(270);
sec. 7.2.3 for the global error); updates use the Joseph form (sec. 6.1) expanded to
P - K M^T - M K^T + K S K^T with M = P H^T, valid for any gain K, which the attitude-block
updates write as P + K V^T + V K^T with V = K S / 2 - M (one symmetric pair of outer
products per row of H instead of three products); the reset applies the Jacobian G of
sec. 6.3 (eqs. (286)-(287)) or its global twin of sec. 7.3.3.
"""

from __future__ import annotations

import math

from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel.jit import kernel
from esekf.kernel.layout import A_MO_INIT, A_P_BO, A_P_OO, A_P_TO

ZERO9 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
ONES3 = (1.0, 1.0, 1.0)
ZERO3 = (0.0, 0.0, 0.0)
EYE9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@kernel
def _aux9(aux, at):
    return (aux[at], aux[at + 1], aux[at + 2], aux[at + 3], aux[at + 4], aux[at + 5],
            aux[at + 6], aux[at + 7], aux[at + 8])  # fmt: skip


@kernel
def load(P, aux, ext):
    """The blocks of P and of the extra states, and ext: whether this run may carry the extra
    states (esekf.kernel.extend.may_extend, decided once per run); ext = False gives the
    plain 6-state filter's constant zero blocks."""
    Ptt = (P[0, 0], P[0, 1], P[0, 2], P[1, 0], P[1, 1], P[1, 2], P[2, 0], P[2, 1], P[2, 2])
    Ptb = (P[0, 3], P[0, 4], P[0, 5], P[1, 3], P[1, 4], P[1, 5], P[2, 3], P[2, 4], P[2, 5])
    Pbb = (P[3, 3], P[3, 4], P[3, 5], P[4, 3], P[4, 4], P[4, 5], P[5, 3], P[5, 4], P[5, 5])
    # without the offset's (scale's) states their blocks are zero (store writes them only
    # when on): constants, which the compiler need not load or carry through the step
    Pto = Pbo = Poo = Ptk = Pbk = Pkk = Pok = ZERO9
    if ext and offset_on(aux):
        Pto, Pbo, Poo = _aux9(aux, A_P_TO), _aux9(aux, A_P_BO), _aux9(aux, A_P_OO)
    if ext and scale_on(aux):
        Ptk, Pbk, Pkk = _aux9(aux, L.A_P_TK), _aux9(aux, L.A_P_BK), _aux9(aux, L.A_P_KK)
        Pok = _aux9(aux, L.A_P_OK)
    return (Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)


@kernel
def offset_in(Pb, aux):
    """:func:`offset_on` in a run that may carry the extra states (Pb's flag)."""
    return Pb[10] and offset_on(aux)


@kernel
def scale_in(Pb, aux):
    """:func:`scale_on` in a run that may carry the extra states (Pb's flag)."""
    return Pb[10] and scale_on(aux)


@kernel
def scale_on(aux):
    """True when the filter carries the gyro scale factor's states: configured
    (gyr_scale_sigma > 0), their prior set at the initialisation (A_GS_INIT), keyed on that
    for the reason :func:`offset_on` gives."""
    return aux[L.A_GS_INIT] > 0.5


@kernel
def extended(Pb, aux):
    """True when any states beyond [dtheta, db] are on: updates then take the generic path."""
    return Pb[10] and (aux[A_MO_INIT] > 0.5 or aux[L.A_GS_INIT] > 0.5)


@kernel
def offset_on(aux):
    """True when the filter carries the magnetometer offset's states: configured
    (mag_offset_sigma > 0) and their prior set, at the first magnetometer update (A_MO_INIT is
    set only then). Keyed on that, never on the blocks' values, so that a destroyed offset
    block is repaired (:func:`guard`), not silently dropped to the 6-state arithmetic."""
    return aux[A_MO_INIT] > 0.5


@kernel
def store(P, aux, Pb):
    """Write the blocks back; the diagonal blocks symmetrised, so P is exactly symmetric."""
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    Ptt = m3.sym(Ptt)
    Pbb = m3.sym(Pbb)
    for i in range(3):
        for j in range(3):
            P[i, j] = Ptt[3 * i + j]
            P[3 + i, 3 + j] = Pbb[3 * i + j]
            P[i, 3 + j] = Ptb[3 * i + j]
            P[3 + j, i] = Ptb[3 * i + j]
    if ext and offset_on(aux):
        Poo = m3.sym(Poo)
        for i in range(9):
            aux[A_P_TO + i] = Pto[i]
            aux[A_P_BO + i] = Pbo[i]
            aux[A_P_OO + i] = Poo[i]
    if ext and scale_on(aux):
        Pkk = m3.sym(Pkk)
        for i in range(9):
            aux[L.A_P_TK + i] = Ptk[i]
            aux[L.A_P_BK + i] = Pbk[i]
            aux[L.A_P_KK + i] = Pkk[i]
            aux[L.A_P_OK + i] = Pok[i]


@kernel
def predict(Pb, A, B, q_tt, q_tb, q_bb, q_oo, off, Ck, q_kk, sc):
    """F P F^T + Q for F = [[A, B, 0, Ck], [0, I, 0, 0], [0, 0, I, 0], [0, 0, 0, I]] (Sola
    2017 sec. 5.4.3 eq. (269); sec. 7.2.3); the offset (off: its states are on,
    :func:`offset_on`), a random walk, enters nothing and nothing enters it; the scale
    correction (sc: :func:`scale_on`), a random walk, enters the attitude through Ck.

    Q is passed as its blocks: q_tt I, the cross block q_tb B (the bias noise enters the
    attitude error through B while it integrates over the step), q_bb I, q_oo I and q_kk I.
    """
    if sc:
        return _predict_scale(Pb, A, B, q_tt, q_tb, q_bb, q_oo, off, Ck, q_kk)
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    Pbt = m3.t(Ptb)
    C = m3.axpy(1.0, m3.mul(B, Pbt), m3.mul(A, Ptt))  # A Ptt + B Pbt
    D = m3.axpy(1.0, m3.mul(B, Pbb), m3.mul(A, Ptb))  # A Ptb + B Pbb
    Ntt = m3.add_diag(m3.mul_t_sym(C, A, D, B), q_tt)  # C A^T + D B^T, symmetric
    if off:
        Pto = m3.axpy(1.0, m3.mul(B, Pbo), m3.mul(A, Pto))  # A Pto + B Pbo
        Poo = m3.add_diag(Poo, q_oo)
    return (Ntt, m3.axpy(q_tb, B, D), m3.add_diag(Pbb, q_bb), Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)


@kernel
def _predict_scale(Pb, A, B, q_tt, q_tb, q_bb, q_oo, off, Ck, q_kk):
    """:func:`predict` with the scale's states: the attitude's row of F P is
    [A Ptt + B Pbt + Ck Pkt, A Ptb + B Pbb + Ck Pkb, A Pto + B Pbo + Ck Pko,
    A Ptk + B Pbk + Ck Pkk], and F P F^T's attitude block that row times [A, B, 0, Ck]^T."""
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    C = m3.axpy(1.0, m3.mul(B, m3.t(Ptb)), m3.mul(A, Ptt))
    D = m3.axpy(1.0, m3.mul(B, Pbb), m3.mul(A, Ptb))
    Ct = m3.axpy(1.0, m3.mul(Ck, m3.t(Ptk)), C)
    Dt = m3.axpy(1.0, m3.mul(Ck, m3.t(Pbk)), D)
    Tk = m3.axpy(1.0, m3.mul(Ck, Pkk), m3.axpy(1.0, m3.mul(B, Pbk), m3.mul(A, Ptk)))
    Ntt = m3.axpy(1.0, m3.mul_t(Tk, Ck), m3.axpy(1.0, m3.mul_t(Dt, B), m3.mul_t(Ct, A)))
    Ntt = m3.add_diag(m3.sym(Ntt), q_tt)
    if off:
        Pto = m3.axpy(1.0, m3.mul(Ck, m3.t(Pok)), m3.axpy(1.0, m3.mul(B, Pbo), m3.mul(A, Pto)))
        Poo = m3.add_diag(Poo, q_oo)
    return (Ntt, m3.axpy(q_tb, B, Dt), m3.add_diag(Pbb, q_bb), Pto, Pbo, Poo, Tk, Pbk,
            m3.add_diag(Pkk, q_kk), Pok, ext)  # fmt: skip


@kernel
def predict_world(Pb, B, q_tt, q_tb, q_bb, q_oo, off, Ck, q_kk, sc):
    """:func:`predict` for A = I, the global error's transition (Sola 2017 sec. 7.2.3): the
    three products with A left out."""
    if sc:
        return _predict_scale(Pb, EYE9, B, q_tt, q_tb, q_bb, q_oo, off, Ck, q_kk)
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    C = m3.axpy(1.0, m3.mul(B, m3.t(Ptb)), Ptt)  # Ptt + B Pbt
    D = m3.axpy(1.0, m3.mul(B, Pbb), Ptb)  # Ptb + B Pbb
    Ntt = m3.add_diag(m3.add_mul_t_sym(C, D, B), q_tt)  # C + D B^T, symmetric
    if off:
        Pto = m3.axpy(1.0, m3.mul(B, Pbo), Pto)  # Pto + B Pbo
        Poo = m3.add_diag(Poo, q_oo)
    return (Ntt, m3.axpy(q_tb, B, D), m3.add_diag(Pbb, q_bb), Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)


@kernel
def add_tilt_var(Pb, u, s2):
    """Ptt + s2 (I - u u^T): more uncertainty about every axis orthogonal to the unit u (the
    tilt axes when u is up)."""
    Ptt = m3.axpy(s2, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), Pb[0])
    return with_tt(Pb, m3.add_outer(Ptt, -s2, u, u))


@kernel
def add_axis_var(Pb, u, s2):
    """Ptt + s2 u u^T: more uncertainty about the rotation axis u."""
    return with_tt(Pb, m3.add_outer(Pb[0], s2, u, u))


@kernel
def with_tt(Pb, Ptt):
    """Pb with its attitude block replaced."""
    return (Ptt, Pb[1], Pb[2], Pb[3], Pb[4], Pb[5], Pb[6], Pb[7], Pb[8], Pb[9], Pb[10])


@kernel
def with_oo(Pb, Poo):
    """Pb with the offset's own block replaced (its prior)."""
    return (Pb[0], Pb[1], Pb[2], Pb[3], Pb[4], Poo, Pb[6], Pb[7], Pb[8], Pb[9], Pb[10])


@kernel
def _with_6(Pb, Ntt, Ntb, Nbb):
    """Pb with its [dtheta, db] blocks replaced (the updates without extra states)."""
    return (Ntt, Ntb, Nbb, Pb[3], Pb[4], Pb[5], Pb[6], Pb[7], Pb[8], Pb[9], Pb[10])


@kernel
def theta_stats2(Pb, h1, h2, r):
    """S = H P H^T + r I for H = [[h1, 0], [h2, 0]] (two rows on the attitude block)."""
    Ptt = Pb[0]
    m1 = m3.mv(Ptt, h1)
    m2 = m3.mv(Ptt, h2)
    s11 = m3.dot(h1, m1) + r
    s22 = m3.dot(h2, m2) + r
    s12 = 0.5 * (m3.dot(h1, m2) + m3.dot(h2, m1))
    return s11, s12, s22


@kernel
def nis2(s11, s12, s22, y1, y2):
    """y^T S^-1 y for a 2x2 S; -1 if S is not positive definite."""
    det = s11 * s22 - s12 * s12
    if not (det > 0.0 and s11 > 0.0):
        return -1.0
    return (s22 * y1 * y1 - 2.0 * s12 * y1 * y2 + s11 * y2 * y2) / det


@kernel
def project_gain(k, u, mode):
    """The attitude part of a gain column with its component along the unit vector u removed
    (mode 1) or kept alone (mode 2); mode 0 leaves it."""
    if mode == 0:
        return k
    d = m3.dot(k, u)
    if mode == 1:
        return (k[0] - d * u[0], k[1] - d * u[1], k[2] - d * u[2])
    return (d * u[0], d * u[1], d * u[2])


@kernel
def theta_update2(Pb, h1, h2, y1, y2, s11, s12, s22, u, mode, ub, mode_b, cb):
    """Joseph-form update for two rows on the attitude block; returns (P, dx = K y).

    u, mode: see :func:`project_gain`, for the attitude rows of the gain; ub, mode_b likewise
    for its bias rows, which are then scaled by cb (the projected or scaled gain is not
    optimal, but the Joseph form gives the right covariance for whatever gain is used).
    Without offset states only (see :func:`full_update`).
    """
    Ptt, Ptb, Pbb = Pb[0], Pb[1], Pb[2]
    Pbt = m3.t(Ptb)
    m1t, m1b = m3.mv(Ptt, h1), m3.mv(Pbt, h1)
    m2t, m2b = m3.mv(Ptt, h2), m3.mv(Pbt, h2)
    di = 1.0 / (s11 * s22 - s12 * s12)
    i11, i12, i22 = s22 * di, -s12 * di, s11 * di
    k1t = project_gain(m3.lin2(i11, m1t, i12, m2t), u, mode)
    k2t = project_gain(m3.lin2(i12, m1t, i22, m2t), u, mode)
    k1b = project_gain(m3.lin2(cb * i11, m1b, cb * i12, m2b), ub, mode_b)
    k2b = project_gain(m3.lin2(cb * i12, m1b, cb * i22, m2b), ub, mode_b)
    # V = K S / 2 - M, with K S kept explicit: P + K V^T + V K^T is the Joseph form for any K
    v1t = m3.lin2(0.5 * s11, k1t, 0.5 * s12, k2t)
    v1b = m3.lin2(0.5 * s11, k1b, 0.5 * s12, k2b)
    v2t = m3.lin2(0.5 * s12, k1t, 0.5 * s22, k2t)
    v2b = m3.lin2(0.5 * s12, k1b, 0.5 * s22, k2b)
    v1t, v1b = m3.v_axpy(-1.0, m1t, v1t), m3.v_axpy(-1.0, m1b, v1b)
    v2t, v2b = m3.v_axpy(-1.0, m2t, v2t), m3.v_axpy(-1.0, m2b, v2b)
    Ntt = m3.sym_pair(m3.sym_pair(Ptt, k1t, v1t), k2t, v2t)
    Ntb = m3.add_outer(m3.add_outer(Ptb, 1.0, k1t, v1b), 1.0, v1t, k1b)
    Ntb = m3.add_outer(m3.add_outer(Ntb, 1.0, k2t, v2b), 1.0, v2t, k2b)
    Nbb = m3.sym_pair(m3.sym_pair(Pbb, k1b, v1b), k2b, v2b)
    dx = (
        k1t[0] * y1 + k2t[0] * y2, k1t[1] * y1 + k2t[1] * y2, k1t[2] * y1 + k2t[2] * y2,
        k1b[0] * y1 + k2b[0] * y2, k1b[1] * y1 + k2b[1] * y2, k1b[2] * y1 + k2b[2] * y2,
    )
    return _with_6(Pb, Ntt, Ntb, Nbb), dx


@kernel
def theta_stats1(Pb, h, r):
    """s = h Ptt h^T + r for one row on the attitude block."""
    return m3.dot(h, m3.mv(Pb[0], h)) + r


@kernel
def theta_update1(Pb, h, y, s, u, mode, ub, mode_b, cb):
    """Joseph-form update for one row on the attitude block; returns (P, dx).

    u, mode, ub, mode_b, cb: see :func:`theta_update2`.
    """
    Ptt, Ptb, Pbb = Pb[0], Pb[1], Pb[2]
    mt = m3.mv(Ptt, h)
    mb = m3.mtv(Ptb, h)
    si = 1.0 / s
    sb = cb * si
    kt = project_gain((mt[0] * si, mt[1] * si, mt[2] * si), u, mode)
    kb = project_gain((mb[0] * sb, mb[1] * sb, mb[2] * sb), ub, mode_b)
    # P - k m^T - m k^T + s k k^T (the Joseph form for any gain k) = P + k v^T + v k^T with
    # v = s k / 2 - m
    vt = m3.lin2(0.5 * s, kt, -1.0, mt)
    vb = m3.lin2(0.5 * s, kb, -1.0, mb)
    Ntt = m3.sym_pair(Ptt, kt, vt)
    Ntb = m3.add_outer(m3.add_outer(Ptb, 1.0, kt, vb), 1.0, vt, kb)
    Nbb = m3.sym_pair(Pbb, kb, vb)
    dx = (kt[0] * y, kt[1] * y, kt[2] * y, kb[0] * y, kb[1] * y, kb[2] * y)
    return _with_6(Pb, Ntt, Ntb, Nbb), dx


@kernel
def inv3(S):
    """Inverse of a 3x3 (9-tuple) by cofactors; returns (ok, S^-1)."""
    c00 = S[4] * S[8] - S[5] * S[7]
    c01 = S[5] * S[6] - S[3] * S[8]
    c02 = S[3] * S[7] - S[4] * S[6]
    det = S[0] * c00 + S[1] * c01 + S[2] * c02
    if not (det > 0.0 and S[0] > 0.0):
        return False, S
    d = 1.0 / det
    return True, (
        c00 * d, (S[2] * S[7] - S[1] * S[8]) * d, (S[1] * S[5] - S[2] * S[4]) * d,
        c01 * d, (S[0] * S[8] - S[2] * S[6]) * d, (S[2] * S[3] - S[0] * S[5]) * d,
        c02 * d, (S[1] * S[6] - S[0] * S[7]) * d, (S[0] * S[4] - S[1] * S[3]) * d,
    )


@kernel
def _joseph3(B, Ki, Mj, Mi, Kj, KSi):
    """B - K_i M_j^T - M_i K_j^T + (K S)_i K_j^T for 3x3 blocks."""
    B = m3.axpy(-1.0, m3.mul_t(Ki, Mj), B)
    B = m3.axpy(-1.0, m3.mul_t(Mi, Kj), B)
    return m3.axpy(1.0, m3.mul_t(KSi, Kj), B)


@kernel
def ident_update(Pb, on_bias, y, S, Si):
    """Joseph-form update for a measurement of one whole block: H = [0, I] (on_bias, the
    zero-rate update y = w_m - b) or H = [I, 0] (an absolute attitude), R = r I already in
    S = H P H^T + R, whose inverse is Si (:func:`inv3`). Returns (P, dx). Without offset
    states only (see :func:`full_update`)."""
    Ptt, Ptb, Pbb = Pb[0], Pb[1], Pb[2]
    # M = P H^T: the columns of P of the measured block, split by rows
    if on_bias:
        Mt, Mb = Ptb, Pbb
    else:
        Mt, Mb = Ptt, m3.t(Ptb)
    Kt = m3.mul(Mt, Si)
    Kb = m3.mul(Mb, Si)
    KSt = m3.mul(Kt, S)
    KSb = m3.mul(Kb, S)
    Ntt = _joseph3(Ptt, Kt, Mt, Mt, Kt, KSt)
    Ntb = _joseph3(Ptb, Kt, Mb, Mt, Kb, KSt)
    Nbb = _joseph3(Pbb, Kb, Mb, Mb, Kb, KSb)
    dt = m3.mv(Kt, y)
    db = m3.mv(Kb, y)
    return _with_6(Pb, m3.sym(Ntt), Ntb, m3.sym(Nbb)), (dt[0], dt[1], dt[2], db[0], db[1], db[2])


@kernel
def reset(Pb, dx, sign):
    """G P G^T with G = diag(I + sign [dtheta / 2]x, I, I), dtheta = dx[0:3].

    sign = -1 for the local error (Sola sec. 6.3, eq. (287)); +1 for the global error
    (sec. 7.3.3). A dx of twelve (:func:`full_update`'s, with the offset's or the scale's
    states) turns their cross blocks with the attitude too; one of six leaves them.
    """
    hx = 0.5 * sign * dx[0]
    hy = 0.5 * sign * dx[1]
    hz = 0.5 * sign * dx[2]
    G = (1.0, -hz, hy, hz, 1.0, -hx, -hy, hx, 1.0)
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    if len(dx) > 6:
        Pto = m3.mul(G, Pto)
        Ptk = m3.mul(G, Ptk)
    W = m3.mul(G, Ptt)
    return (m3.mul_t_sym1(W, G), m3.mul(G, Ptb), Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)


@kernel
def _guard_scale(d, cap):
    """Row/column scale for one diagonal entry: 1 if fine, sqrt(cap/d) if too large,
    0 (then rebuilt) if not positive or not finite."""
    if not (d > 0.0 and math.isfinite(d)):
        return 0.0
    if d > cap:
        return math.sqrt(cap / d)
    return 1.0


@kernel
def guard(Pb, var_max_theta, var_max_bias, off, var_offset, sc, var_scale):
    """Keep P usable: cap variances, and repair a non-positive or non-finite diagonal.

    Capping scales row and column i by the same factor (a congruence D P D, which keeps P
    positive definite); a destroyed row (only reachable through numerically destroyed
    input) is replaced by a diagonal prior. With the offset's states (off) its block is
    checked too: its variance is not capped (it has the field's unit), a destroyed row of it
    is rebuilt with var_offset, and the cross blocks are scaled with the rows they share.
    With the scale's states (sc) likewise: capped at and rebuilt with var_scale (its prior).
    Returns (changed, P).
    """
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    st = (_guard_scale(Ptt[0], var_max_theta), _guard_scale(Ptt[4], var_max_theta),
          _guard_scale(Ptt[8], var_max_theta))
    sb = (_guard_scale(Pbb[0], var_max_bias), _guard_scale(Pbb[4], var_max_bias),
          _guard_scale(Pbb[8], var_max_bias))
    so = ONES3
    if off:
        so = (_guard_scale(Poo[0], math.inf), _guard_scale(Poo[4], math.inf), _guard_scale(Poo[8], math.inf))
    sk = ONES3
    if sc:
        sk = (_guard_scale(Pkk[0], var_scale), _guard_scale(Pkk[4], var_scale),
              _guard_scale(Pkk[8], var_scale))
    if (st[0] == 1.0 and st[1] == 1.0 and st[2] == 1.0 and sb[0] == 1.0 and sb[1] == 1.0 and sb[2] == 1.0
            and so[0] == 1.0 and so[1] == 1.0 and so[2] == 1.0
            and sk[0] == 1.0 and sk[1] == 1.0 and sk[2] == 1.0):  # fmt: skip
        return False, Pb
    Ntt = _rebuilt_diagonal(_scale_block(Ptt, st, st), st, var_max_theta)
    Ntb = _scale_block(Ptb, st, sb)
    Nbb = _rebuilt_diagonal(_scale_block(Pbb, sb, sb), sb, var_max_bias)
    if off:
        Pto = _scale_block(Pto, st, so)
        Pbo = _scale_block(Pbo, sb, so)
        Poo = _rebuilt_diagonal(_scale_block(Poo, so, so), so, var_offset)
    if sc:
        Ptk = _scale_block(Ptk, st, sk)
        Pbk = _scale_block(Pbk, sb, sk)
        Pok = _scale_block(Pok, so, sk)
        Pkk = _rebuilt_diagonal(_scale_block(Pkk, sk, sk), sk, var_scale)
    return True, (Ntt, Ntb, Nbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext)


@kernel
def _rebuilt_diagonal(B, s, var):
    """A diagonal block whose destroyed rows (scale 0) get ``var`` on the diagonal."""
    return (B[0] if s[0] > 0.0 else var, B[1], B[2],
            B[3], B[4] if s[1] > 0.0 else var, B[5],
            B[6], B[7], B[8] if s[2] > 0.0 else var)  # fmt: skip


@kernel
def _scale_block(B, r, c):
    """diag(r) B diag(c); entries whose scale is 0 become exactly 0 (not 0 * inf)."""
    out = (
        _sc(B[0], r[0], c[0]), _sc(B[1], r[0], c[1]), _sc(B[2], r[0], c[2]),
        _sc(B[3], r[1], c[0]), _sc(B[4], r[1], c[1]), _sc(B[5], r[1], c[2]),
        _sc(B[6], r[2], c[0]), _sc(B[7], r[2], c[1]), _sc(B[8], r[2], c[2]),
    )
    return out


@kernel
def _sc(v, a, b):
    if a == 0.0 or b == 0.0:
        return 0.0
    return v * a * b


# -- with offset or scale states: one generic update for up to three rows on all blocks ------


@kernel
def _cols(a, b, c):
    """The 3x3 matrix (row-major 9-tuple) with columns a, b, c."""
    return (a[0], b[0], c[0], a[1], b[1], c[1], a[2], b[2], c[2])


@kernel
def _col(A, j):
    return (A[j], A[3 + j], A[6 + j])


@kernel
def _project_cols(K, u, mode, c):
    """Each column of K scaled by c, then :func:`project_gain` about u."""
    k0 = project_gain(m3.lin2(c, _col(K, 0), 0.0, ONES3), u, mode)
    k1 = project_gain(m3.lin2(c, _col(K, 1), 0.0, ONES3), u, mode)
    k2 = project_gain(m3.lin2(c, _col(K, 2), 0.0, ONES3), u, mode)
    return _cols(k0, k1, k2)


@kernel
def _ph(Pb, row):
    """P h^T for one row h = (t, b, o) of H (no measurement sees the scale: its part is
    zero), split by blocks: (P h^T)_t, _b, _o, _k."""
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, _, Pok, _ = Pb
    t, b, o = row
    mt = m3.v_axpy(1.0, m3.mv(Pto, o), m3.v_axpy(1.0, m3.mv(Ptb, b), m3.mv(Ptt, t)))
    mb = m3.v_axpy(1.0, m3.mv(Pbo, o), m3.v_axpy(1.0, m3.mv(Pbb, b), m3.mtv(Ptb, t)))
    mo = m3.v_axpy(1.0, m3.mv(Poo, o), m3.v_axpy(1.0, m3.mtv(Pbo, b), m3.mtv(Pto, t)))
    mk = m3.v_axpy(1.0, m3.mtv(Pok, o), m3.v_axpy(1.0, m3.mtv(Pbk, b), m3.mtv(Ptk, t)))
    return mt, mb, mo, mk


@kernel
def _hm(row, m):
    """h m for a row h and a column m, both split by blocks."""
    return m3.dot(row[0], m[0]) + m3.dot(row[1], m[1]) + m3.dot(row[2], m[2])


@kernel
def full_stats(Pb, H, r, m=3):
    """S = H P H^T + r I for three rows H = (h1, h2, h3), each h = (t, b, o) (unused rows
    zero: their S is r and their innovation 0, so they change nothing), and M = P H^T by
    columns. Returns (S, M). m < 3: only the first m rows are nonzero, and the others' parts
    of M are not computed (they are zero)."""
    z = (ZERO3, ZERO3, ZERO3, ZERO3)
    m1 = _ph(Pb, H[0])
    m2 = _ph(Pb, H[1]) if m >= 2 else z
    m3_ = _ph(Pb, H[2]) if m >= 3 else z
    s11 = _hm(H[0], m1) + r
    s22 = _hm(H[1], m2) + r
    s33 = _hm(H[2], m3_) + r
    s12 = 0.5 * (_hm(H[0], m2) + _hm(H[1], m1))
    s13 = 0.5 * (_hm(H[0], m3_) + _hm(H[2], m1))
    s23 = 0.5 * (_hm(H[1], m3_) + _hm(H[2], m2))
    return (s11, s12, s13, s12, s22, s23, s13, s23, s33), (m1, m2, m3_)


@kernel
def full_update(Pb, M, y, S, Si, gain, ck=1.0):
    """Joseph-form update of all blocks (with offset or scale states) for the S and M = P H^T
    of :func:`full_stats`; returns (P, dx), dx = [dtheta, db, do, ds] = K y.

    gain = (u, mode, ub, mode_b, cb) as for :func:`theta_update2`: the attitude and bias rows
    of K projected (and the bias rows scaled); the offset's rows are the optimal ones, the
    scale's the optimal ones times ck. ck = 0 is the Schmidt (consider) update of the scale:
    its estimate and covariance stay, its correlations with the corrected blocks follow the
    Joseph form, which is exact for that gain (Sola 2017 eq. (276)).
    """
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    u, mode, ub, mode_b, cb = gain
    Mt = _cols(M[0][0], M[1][0], M[2][0])
    Mb = _cols(M[0][1], M[1][1], M[2][1])
    Mo = _cols(M[0][2], M[1][2], M[2][2])
    Mk = _cols(M[0][3], M[1][3], M[2][3])
    Kt = _project_cols(m3.mul(Mt, Si), u, mode, 1.0)
    Kb = _project_cols(m3.mul(Mb, Si), ub, mode_b, cb)
    Ko = m3.mul(Mo, Si)
    Kk = m3.scale(ck, m3.mul(Mk, Si))
    KSt = m3.mul(Kt, S)
    KSb = m3.mul(Kb, S)
    KSo = m3.mul(Ko, S)
    KSk = m3.mul(Kk, S)
    Ntt = _joseph3(Ptt, Kt, Mt, Mt, Kt, KSt)
    Ntb = _joseph3(Ptb, Kt, Mb, Mt, Kb, KSt)
    Nbb = _joseph3(Pbb, Kb, Mb, Mb, Kb, KSb)
    Nto = _joseph3(Pto, Kt, Mo, Mt, Ko, KSt)
    Nbo = _joseph3(Pbo, Kb, Mo, Mb, Ko, KSb)
    Noo = _joseph3(Poo, Ko, Mo, Mo, Ko, KSo)
    Ntk = _joseph3(Ptk, Kt, Mk, Mt, Kk, KSt)
    Nbk = _joseph3(Pbk, Kb, Mk, Mb, Kk, KSb)
    Nok = _joseph3(Pok, Ko, Mk, Mo, Kk, KSo)
    Nkk = _joseph3(Pkk, Kk, Mk, Mk, Kk, KSk)
    dt = m3.mv(Kt, y)
    db = m3.mv(Kb, y)
    do = m3.mv(Ko, y)
    dk = m3.mv(Kk, y)
    P = (m3.sym(Ntt), Ntb, m3.sym(Nbb), Nto, Nbo, m3.sym(Noo), Ntk, Nbk, m3.sym(Nkk), Nok, ext)
    return P, (dt[0], dt[1], dt[2], db[0], db[1], db[2], do[0], do[1], do[2], dk[0], dk[1], dk[2])


@kernel
def _cross1(A, ki, vi, kj, vj):
    """A + ki vj^T + vi kj^T: an off-diagonal block (i, j) of the Joseph form, one row."""
    return m3.add_outer(m3.add_outer(A, 1.0, ki, vj), 1.0, vi, kj)


@kernel
def _sv(a, v):
    return (a * v[0], a * v[1], a * v[2])


@kernel
def rows_update(Pb, M, y, S, m, gain, ck=1.0):
    """:func:`full_update` for a measurement of m = 1 or 2 rows (S and M as
    :func:`full_stats` gives them; rows beyond m ignored), with the same gain: the Joseph
    form P + K V^T + V K^T, V = K S / 2 - M, as m symmetric pairs of outer products per
    block pair instead of three 3x3 matrix products (as :func:`theta_update2` on the
    attitude blocks). Returns (P, dx)."""
    Ptt, Ptb, Pbb, Pto, Pbo, Poo, Ptk, Pbk, Pkk, Pok, ext = Pb
    u, mode, ub, mode_b, cb = gain
    m1, m2 = M[0], M[1]
    s11 = S[0]
    if m == 1:
        si = 1.0 / s11
        kt = project_gain(_sv(si, m1[0]), u, mode)
        kb = project_gain(_sv(cb * si, m1[1]), ub, mode_b)
        ko = _sv(si, m1[2])
        kk = _sv(ck * si, m1[3])
        vt = m3.lin2(0.5 * s11, kt, -1.0, m1[0])
        vb = m3.lin2(0.5 * s11, kb, -1.0, m1[1])
        vo = m3.lin2(0.5 * s11, ko, -1.0, m1[2])
        vk = m3.lin2(0.5 * s11, kk, -1.0, m1[3])
        y1 = y[0]
        P = (m3.sym_pair(Ptt, kt, vt), _cross1(Ptb, kt, vt, kb, vb), m3.sym_pair(Pbb, kb, vb),
             _cross1(Pto, kt, vt, ko, vo), _cross1(Pbo, kb, vb, ko, vo), m3.sym_pair(Poo, ko, vo),
             _cross1(Ptk, kt, vt, kk, vk), _cross1(Pbk, kb, vb, kk, vk), m3.sym_pair(Pkk, kk, vk),
             _cross1(Pok, ko, vo, kk, vk), ext)  # fmt: skip
        return P, (kt[0] * y1, kt[1] * y1, kt[2] * y1, kb[0] * y1, kb[1] * y1, kb[2] * y1,
                   ko[0] * y1, ko[1] * y1, ko[2] * y1, kk[0] * y1, kk[1] * y1, kk[2] * y1)  # fmt: skip
    s12, s22 = S[1], S[4]
    di = 1.0 / (s11 * s22 - s12 * s12)
    i11, i12, i22 = s22 * di, -s12 * di, s11 * di
    # the gain's columns by block: attitude and bias projected (bias scaled by cb), offset
    # optimal, scale optimal times ck; then V's columns
    k1t = project_gain(m3.lin2(i11, m1[0], i12, m2[0]), u, mode)
    k2t = project_gain(m3.lin2(i12, m1[0], i22, m2[0]), u, mode)
    k1b = project_gain(m3.lin2(cb * i11, m1[1], cb * i12, m2[1]), ub, mode_b)
    k2b = project_gain(m3.lin2(cb * i12, m1[1], cb * i22, m2[1]), ub, mode_b)
    k1o, k2o = m3.lin2(i11, m1[2], i12, m2[2]), m3.lin2(i12, m1[2], i22, m2[2])
    k1k, k2k = m3.lin2(ck * i11, m1[3], ck * i12, m2[3]), m3.lin2(ck * i12, m1[3], ck * i22, m2[3])
    h11, h12, h22 = 0.5 * s11, 0.5 * s12, 0.5 * s22
    v1t = m3.v_axpy(-1.0, m1[0], m3.lin2(h11, k1t, h12, k2t))
    v2t = m3.v_axpy(-1.0, m2[0], m3.lin2(h12, k1t, h22, k2t))
    v1b = m3.v_axpy(-1.0, m1[1], m3.lin2(h11, k1b, h12, k2b))
    v2b = m3.v_axpy(-1.0, m2[1], m3.lin2(h12, k1b, h22, k2b))
    v1o = m3.v_axpy(-1.0, m1[2], m3.lin2(h11, k1o, h12, k2o))
    v2o = m3.v_axpy(-1.0, m2[2], m3.lin2(h12, k1o, h22, k2o))
    v1k = m3.v_axpy(-1.0, m1[3], m3.lin2(h11, k1k, h12, k2k))
    v2k = m3.v_axpy(-1.0, m2[3], m3.lin2(h12, k1k, h22, k2k))
    P = (
        m3.sym_pair(m3.sym_pair(Ptt, k1t, v1t), k2t, v2t),
        _cross1(_cross1(Ptb, k1t, v1t, k1b, v1b), k2t, v2t, k2b, v2b),
        m3.sym_pair(m3.sym_pair(Pbb, k1b, v1b), k2b, v2b),
        _cross1(_cross1(Pto, k1t, v1t, k1o, v1o), k2t, v2t, k2o, v2o),
        _cross1(_cross1(Pbo, k1b, v1b, k1o, v1o), k2b, v2b, k2o, v2o),
        m3.sym_pair(m3.sym_pair(Poo, k1o, v1o), k2o, v2o),
        _cross1(_cross1(Ptk, k1t, v1t, k1k, v1k), k2t, v2t, k2k, v2k),
        _cross1(_cross1(Pbk, k1b, v1b, k1k, v1k), k2b, v2b, k2k, v2k),
        m3.sym_pair(m3.sym_pair(Pkk, k1k, v1k), k2k, v2k),
        _cross1(_cross1(Pok, k1o, v1o, k1k, v1k), k2o, v2o, k2k, v2k),
        ext,
    )
    y1, y2 = y[0], y[1]
    dt, db = m3.lin2(y1, k1t, y2, k2t), m3.lin2(y1, k1b, y2, k2b)
    do, dk = m3.lin2(y1, k1o, y2, k2o), m3.lin2(y1, k1k, y2, k2k)
    return P, (dt[0], dt[1], dt[2], db[0], db[1], db[2], do[0], do[1], do[2], dk[0], dk[1], dk[2])
