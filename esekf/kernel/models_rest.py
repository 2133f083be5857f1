"""Rest detection and the zero-rate update of the gyro bias."""

from __future__ import annotations

from esekf.kernel import layout as L
from esekf.kernel import update as U
from esekf.kernel.adapt import gyr_rest_block, gyr_rest_sample
from esekf.kernel.jit import kernel
from esekf.kernel.models_acc import acc_usable
from esekf.kernel.state import finite3


@kernel
def rest_blocks(x, Pb, aux, rec, p, gyr, acc, dt):
    """Rest detection and, at rest, the zero-rate update w_m = b + n (H = [0, I]).

    Rest: the gyro and accelerometer stay within rest_gyr / rest_acc of their low-pass
    (time constant rest_tau) and the low-passed rate stays below rest_max_rate, for at
    least rest_time seconds. This is what lets the bias be learned, and the gyro's white noise
    be measured (esekf.kernel.adapt). Returns (flags, P).
    """
    if not (finite3(gyr) and acc_usable(acc, p)) or not (dt > 0.0):
        # An unusable sample says nothing about rest: skip it without feeding the low-passes
        # (one huge value would poison them for minutes) or restarting the rest timer.
        return 0, Pb
    sat = p[L.P_GYR_SAT]
    if abs(gyr[0]) >= sat or abs(gyr[1]) >= sat or abs(gyr[2]) >= sat:
        aux[L.A_REST_T] = 0.0
        _zru_clear(aux)
        return 0, Pb
    if aux[L.A_REST_INIT] < 0.5:
        for i in range(3):
            aux[L.A_GLP + i] = gyr[i]
            aux[L.A_ALP + i] = acc[i]
        aux[L.A_REST_INIT] = 1.0
    alpha = min(1.0, dt / p[L.P_REST_TAU])
    dg2 = 0.0
    da2 = 0.0
    lp2 = 0.0
    for i in range(3):
        aux[L.A_GLP + i] += alpha * (gyr[i] - aux[L.A_GLP + i])
        aux[L.A_ALP + i] += alpha * (acc[i] - aux[L.A_ALP + i])
        d = gyr[i] - aux[L.A_GLP + i]
        dg2 += d * d
        d = acc[i] - aux[L.A_ALP + i]
        da2 += d * d
        lp2 += aux[L.A_GLP + i] ** 2
    if dg2 < p[L.P_REST_GYR] ** 2 and da2 < p[L.P_REST_ACC] ** 2 and lp2 < p[L.P_REST_MAX_RATE] ** 2:
        aux[L.A_REST_T] += dt
    else:
        aux[L.A_REST_T] = 0.0
    if aux[L.A_REST_T] < p[L.P_REST_TIME]:
        _zru_clear(aux)
        return 0, Pb
    # The zero-rate measurement is the mean gyro over a block of zru_period seconds: the mean
    # of n white samples is one measurement with variance zru_noise^2 / n, which carries the
    # same information as n per-sample updates at a fraction of their cost.
    gyr_rest_sample(aux, gyr)
    for i in range(3):
        aux[L.A_ZRU_SUM + i] += gyr[i]
    aux[L.A_ZRU_N] += 1.0
    aux[L.A_ZRU_T] += dt
    if aux[L.A_ZRU_T] < p[L.P_ZRU_PERIOD]:
        return L.F_REST, Pb
    n = aux[L.A_ZRU_N]
    inv = 1.0 / n
    y = (
        aux[L.A_ZRU_SUM] * inv - x[L.X_B],
        aux[L.A_ZRU_SUM + 1] * inv - x[L.X_B + 1],
        aux[L.A_ZRU_SUM + 2] * inv - x[L.X_B + 2],
    )
    gyr_rest_block(aux)
    _zru_clear(aux)
    # H = [0, I], ungated (the rest detector is its gate), not recorded
    outcome, Pb = U.measure(x, Pb, p, U.IDENT_BIAS, y, y, y, p[L.P_ZRU_NOISE] ** 2 * inv, aux, -1, 0,
                            aux, 0, 0.0, 0.0, dt, U.NO_REOPEN, U.NO_GAIN, aux, U.Z3, U.Z3)
    if outcome == U.BAD:
        return L.F_REST, Pb
    return L.F_REST | L.F_ZRU_USED, Pb


@kernel
def _zru_clear(aux):
    for i in range(3):
        aux[L.A_ZRU_SUM + i] = 0.0
    aux[L.A_ZRU_N] = 0.0
    aux[L.A_ZRU_T] = 0.0
    for i in range(3):
        aux[L.A_ZRU_SQ + i] = 0.0
