"""Aiding: an absolute attitude, or only its heading, from a source other than the IMU.

A measurement is the attitude q_ab of the body in the aid's world a (Hamilton, wxyz). The
aid's world is the filter's, or (align) differs from it by a rotation psi about the
vertical, estimated at the stream's first measurement and then held: q_ab = Rz(psi) (x) q_wb.

Full attitude: the measured q_wb is brought into the filter's convention (a JPL q_bw holds
the same four numbers) and the innovation is the rotation from the estimate to it in the
error frame, y = Log(q^-1 (x) z) for the local error (z = q (x) Exp(y), Hamilton) or
Log(z (x) q^-1) for the global one (z = Exp(y) (x) q); JPL composes the other way round
(Sola 2017 sec. 4.5, 7). H = [I, 0] either way, R = noise^2 I (3 dof).

Heading only: the heading psi_b = atan2(R_10, R_00) of the body x axis about world up (ENU:
counter-clockwise from east); one row, y = wrap(psi_m - psi_b), with its exact Jacobian:
for a world-frame rotation dphi, d psi_b = dphi_z - R_20 (R_00 dphi_x + R_10 dphi_y) / h^2,
h^2 = R_00^2 + R_10^2 (the body's tilt couples into its heading); the local error's row is
that row times R_wb. Undefined when the x axis is vertical (h^2 small): not used then.
"""

from __future__ import annotations

import math

from esekf.kernel import layout as L
from esekf.kernel import update as U
from esekf.kernel.jit import kernel
from esekf.kernel.rot import boxminus, qconj, qmul_h, qnormalize, r_wb, rotmat_h, to_hamilton_wb
from esekf.kernel.state import state_q, up_axis

_HEADING_MIN_H2 = 1e-6  # the x axis within 0.06 deg of vertical: no heading


@kernel
def wrap(a):
    """The angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def heading(R):
    """Heading of the body x axis about world up and h^2 (the x axis' horizontal part)."""
    return math.atan2(R[3], R[0]), R[0] * R[0] + R[3] * R[3]


@kernel
def heading_row(R, glob):
    """The Jacobian of :func:`heading` with respect to the error (see the module's doc)."""
    h2 = R[0] * R[0] + R[3] * R[3]
    c = R[6] / h2
    g = (-c * R[0], -c * R[3], 1.0)
    if glob:
        return g
    return (
        g[0] * R[0] + g[1] * R[3] + g[2] * R[6],
        g[0] * R[1] + g[1] * R[4] + g[2] * R[7],
        g[0] * R[2] + g[1] * R[5] + g[2] * R[8],
    )


@kernel
def attitude_residual(q, z, jpl, glob):
    """The error-frame rotation vector y with q (+) y = z (both in the filter's convention):
    z [-] q, world-frame for the global error."""
    return boxminus(z, q, glob, jpl)


@kernel
def aid_update(x, Pb, p, par, st, qm, out, aux):
    """One aiding measurement qm (Hamilton q_ab, wxyz) of the stream with parameters par and
    state st (layout AP_* / AS_*). Writes its innovation (a rotation vector; heading: only
    the vertical component) and NIS into out (layout AO_*). Returns (outcome, P), outcome as
    :func:`esekf.kernel.update.measure`'s. aux: the filter's auxiliary state (its clock,
    the magnetometer offset)."""
    clock = aux[L.A_CLOCK]
    n2 = qm[0] * qm[0] + qm[1] * qm[1] + qm[2] * qm[2] + qm[3] * qm[3]
    if not (n2 > 0.5 and n2 < 2.0):  # NaN too: not a unit quaternion
        return U.BAD, Pb
    qm = qnormalize(qm)
    jpl = p[L.P_JPL] > 0.5
    glob = p[L.P_GLOBAL] > 0.5
    q = state_q(x)
    R = r_wb(q, jpl)
    heading_only = par[L.AP_HEADING_ONLY] > 0.5
    if heading_only and (heading(R)[1] < _HEADING_MIN_H2 or heading(rotmat_h(qm))[1] < _HEADING_MIN_H2):
        return U.BAD, Pb  # an x axis near vertical has no heading (nor one to align on)
    since = clock - st[L.AS_LAST_T]
    st[L.AS_LAST_T] = clock
    if st[L.AS_ALIGNED] < 0.5:
        st[L.AS_ALIGNED] = 1.0
        since = 0.0
        if par[L.AP_ALIGN] > 0.5:
            if heading_only:
                st[L.AS_YAW] = wrap(heading(rotmat_h(qm))[0] - heading(R)[0])
            else:
                # the twist about z of q_ab (x) q_wb^-1 (Hamilton numbers of the estimate)
                d = qmul_h(qm, qconj(to_hamilton_wb(q, jpl)))
                st[L.AS_YAW] = wrap(2.0 * math.atan2(d[3], d[0]))
    yaw = st[L.AS_YAW]
    if yaw != 0.0:
        qm = qmul_h((math.cos(0.5 * yaw), 0.0, 0.0, -math.sin(0.5 * yaw)), qm)  # Rz(-psi) (x) q_ab
    noise = par[L.AP_NOISE]
    up = up_axis(R, p)
    if heading_only:
        psi_m, _ = heading(rotmat_h(qm))
        psi_b, _ = heading(R)
        h = heading_row(R, glob)
        return U.measure(
            x, Pb, p, U.ROWS1, (wrap(psi_m - psi_b), 0.0, 0.0), h, h, noise * noise,
            out, L.AO_INNOV + 2, L.AO_NIS,
            st, L.AS_REJ_T, par[L.AP_GATE], par[L.AP_GATE_TIMEOUT], since,
            (up, 0.0, p[L.P_INIT_HEADING] ** 2), (up, 0, up, 0, 1.0), aux, U.Z3, U.Z3,
        )  # fmt: skip
    # the measurement in the filter's convention: a JPL q_bw holds the Hamilton q_wb's numbers
    z = to_hamilton_wb(qm, jpl)
    y = attitude_residual(q, z, jpl, glob)
    return U.measure(
        x, Pb, p, U.IDENT_THETA, y, y, y, noise * noise, out, L.AO_INNOV, L.AO_NIS,
        st, L.AS_REJ_T, par[L.AP_GATE], par[L.AP_GATE_TIMEOUT], since,
        (up, p[L.P_INIT_TILT] ** 2, p[L.P_INIT_HEADING] ** 2), U.NO_GAIN, aux, U.Z3, U.Z3,
    )  # fmt: skip
