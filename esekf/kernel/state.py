"""Small helpers on the filter's state arrays that every model uses."""

from __future__ import annotations

import math

from esekf.kernel.jit import kernel
from esekf.kernel.layout import A_GS, A_GS_INIT, N_REC, P_GLOBAL, X_Q

VAR_MAX_THETA = math.pi * math.pi  # beyond this the attitude is unknown anyway
VAR_MAX_BIAS = 0.25  # (0.5 rad/s)^2: far above any MEMS gyro bias
EYE3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
ZERO33 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@kernel
def finite3(v):
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@kernel
def gyr_scale(aux):
    """1 + s per axis: the factor the gyro's bias-corrected rate is multiplied by (the scale
    correction's estimate, esekf.kernel.predict); ones without the scale's states."""
    if aux[A_GS_INIT] > 0.5:
        return (1.0 + aux[A_GS], 1.0 + aux[A_GS + 1], 1.0 + aux[A_GS + 2])
    return (1.0, 1.0, 1.0)


@kernel
def state_q(x):
    return (x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])


@kernel
def normalize_state(x):
    """Renormalise the state quaternion. It is a product of unit quaternions, so its squared
    norm n2 = 1 + e is within rounding of 1, and 1/sqrt(n2) = 1.5 - n2/2 + 3e^2/8 + ...: for
    |e| < 1e-8 that one Newton step is off by under 4e-17, below the unit roundoff, and
    spares the square root and the division on the step's critical path (the exact form
    serves any other norm)."""
    w, vx, vy, vz = state_q(x)
    n2 = w * w + vx * vx + vy * vy + vz * vz
    if abs(n2 - 1.0) < 1e-8:
        s = 1.5 - 0.5 * n2
    else:
        s = 1.0 / math.sqrt(n2)
    x[X_Q] = w * s
    x[X_Q + 1] = vx * s
    x[X_Q + 2] = vy * s
    x[X_Q + 3] = vz * s


@kernel
def clear_record(rec):
    for i in range(N_REC):
        rec[i] = 0.0


@kernel
def up_axis(R, p):
    """World up expressed in the error frame: body coordinates (local) or e_z (global)."""
    if p[P_GLOBAL] > 0.5:
        return (0.0, 0.0, 1.0)
    return (R[6], R[7], R[8])
