"""Initialisation: the attitude from the first usable accelerometer (and magnetometer) sample."""

from __future__ import annotations

import math

from esekf.kernel import layout as L
from esekf.kernel.jit import kernel
from esekf.kernel.models_acc import acc_usable
from esekf.kernel.models_mag import mag_usable
from esekf.kernel.rot import quat_from_matrix
from esekf.kernel.state import finite3


@kernel
def initialize(x, P, aux, p, gyr, acc, mag, has_mag):
    """Attitude from the first usable accelerometer (and magnetometer) sample, with its
    covariance; gyro bias zero with std init_bias_sigma, and the gyro scale correction's
    states (gyr_scale_sigma > 0) zero with that std, uncorrelated. Returns flags (L.F_INIT
    when done)."""
    if not acc_usable(acc, p):
        return L.F_ACC_BAD
    na = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    ux, uy, uz = acc[0] / na, acc[1] / na, acc[2] / na  # world up, in body coordinates
    use_mag = p[L.P_USE_MAG] > 0.5 and has_mag and mag_usable(mag)
    heading_sigma = p[L.P_INIT_HEADING]
    if p[L.P_MAG_OFFSET_SIGMA] > 0.0:
        # an unknown offset of s times the field turns the first field's heading by up to
        # about atan(s)
        heading_sigma = math.hypot(heading_sigma, math.atan(p[L.P_MAG_OFFSET_SIGMA]))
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
        if p[L.P_USE_MAG] > 0.5:
            heading_sigma = 1.0  # 9D without a usable first field: heading still unknown
    # north = up x east
    nx = uy * ez - uz * ey
    ny = uz * ex - ux * ez
    nz = ux * ey - uy * ex
    # Rows of R_wb are the world axes in body coordinates.
    R = (ex, ey, ez, nx, ny, nz, ux, uy, uz)
    q = quat_from_matrix(R)  # Hamilton q_wb; a JPL q_bw holds the same four numbers
    for i in range(4):
        x[L.X_Q + i] = q[i]
    for i in range(3):
        x[L.X_B + i] = 0.0
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.0
    st2 = p[L.P_INIT_TILT] ** 2
    sh2 = heading_sigma**2
    if p[L.P_GLOBAL] > 0.5:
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
    sb2 = p[L.P_INIT_BIAS] ** 2
    for i in range(3, 6):
        P[i, i] = sb2
    aux[L.A_INIT] = 1.0
    if p[L.P_GYR_SCALE_SIGMA] > 0.0:
        sk2 = p[L.P_GYR_SCALE_SIGMA] ** 2
        for i in range(3):
            aux[L.A_GS + i] = 0.0
        for i in range(9):
            aux[L.A_P_TK + i] = 0.0
            aux[L.A_P_BK + i] = 0.0
            aux[L.A_P_OK + i] = 0.0
            aux[L.A_P_KK + i] = sk2 if i % 4 == 0 else 0.0
        aux[L.A_GS_INIT] = 1.0
    for i in range(3):  # the accelerometer low-pass (body frame) starts at the first sample
        aux[L.A_ALPI + i] = acc[i]
        aux[L.A_ALPI2 + i] = acc[i]
    if finite3(gyr):
        for i in range(3):
            aux[L.A_GYR_LAST + i] = gyr[i]
            aux[L.A_GLP + i] = gyr[i]
            aux[L.A_ALP + i] = acc[i]
        aux[L.A_REST_INIT] = 1.0
    aux[L.A_REST_T] = 0.0
    aux[L.A_ACC_REJ_T] = 0.0
    aux[L.A_MAG_REJ_T] = 0.0
    aux[L.A_MAG_DT] = 0.0
    aux[L.A_MREF_N] = 0.0
    if use_mag:
        nm = math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
        aux[L.A_MREF_NORM] = nm
        aux[L.A_MREF_DIP] = -math.asin(max(-1.0, min(1.0, (ux * mag[0] + uy * mag[1] + uz * mag[2]) / nm)))
        aux[L.A_MREF_N] = 1.0
        aux[L.A_MCAND_NORM] = aux[L.A_MREF_NORM]
        aux[L.A_MCAND_DIP] = aux[L.A_MREF_DIP]
        aux[L.A_MCAND_T] = 0.0
    return L.F_INIT
