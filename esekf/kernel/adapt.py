"""Noise that fits the sensor: the gyro and accelerometer noise the filter assumes, learned
causally.

The gyro's white noise density is measured at rest (gyr_noise_at_rest): within each rest
block of zru_period seconds the true rate is constant, so the samples' spread about the
block's mean is the gyro's white noise alone (the bias and any slow drift are in the mean).
n samples of per-sample variance s^2 = N^2 / dt leave sum (w - mean)^2 ~ s^2 chi2(n - 1) per
axis; the density^2 is the pooled sum times dt over the pooled degrees of freedom. Until
GYR_NOISE_MIN_DOF of them are in, gyr_noise holds.

Covariance matching (Mehra 1972; Mohamed and Schwarz 1999): the accelerometer's direction
residual y has covariance H P H^T + R, so the per-component excess of y^2 over what the
state's uncertainty explains estimates R's variance. The estimate is an exponentially
weighted mean over acc_adapt_tau seconds of past updates only (its weight starts as the
plain mean of the updates so far, so the first seconds count fully). Each update's
contribution (after the first ADAPT_FREE) is clipped at ADAPT_CLIP times the variance
predicted for it, so that a burst
the gate rejects (a knock, a magnet near the sensor) moves the estimate by a bounded step
per sample instead of by the square of its size.

The residual of the low-passed accelerometer stays correlated over about a second (the
low-pass, and the linear accelerations it leaves), while the update treats each sample as
independent: a sample then carries the information of one correlation time's worth, not
one sample's. The assumed per-sample variance is therefore the estimate scaled by the
samples in acc_noise_time seconds (at least 1), so that a 1 kHz and a 50 Hz sensor with the
same errors gain the same information per second. It never falls below the configured
floor (acc_noise, and its inflation by the departure of |a| from gravity).
"""

from __future__ import annotations

import math

from esekf.kernel import cov
from esekf.kernel import layout as L
from esekf.kernel.jit import kernel

# Clip of one update's mean squared residual, in units of its predicted variance: a Huber-type
# bound (for Gaussian residuals the mean of two squares exceeds 4 sigma^2 with probability
# e^-4 = 1.8 %; ADAPT_UNBIAS undoes the resulting shrinkage of the mean).
ADAPT_CLIP = 4.0
ADAPT_UNBIAS = 1.0 / (1.0 - math.exp(-ADAPT_CLIP))
# The first updates are taken whole: they set the scale the clip is relative to (a floor far
# below the sensor's noise would otherwise let the estimate grow only step by clipped step).
ADAPT_FREE = 10.0
# Degrees of freedom before the measured gyro noise replaces gyr_noise: its density then has
# a relative std of 1 / sqrt(2 * 200) = 5 % (a rest of 0.1 s blocks at 100 Hz gives 27 a block).
GYR_NOISE_MIN_DOF = 200.0


@kernel
def gyr_density(aux, p):
    """The gyro's white noise density (rad/s/sqrt(Hz)) the process noise assumes."""
    if p[L.P_GYR_NOISE_AT_REST] > 0.5 and aux[L.A_GN_DOF] >= GYR_NOISE_MIN_DOF:
        return max(p[L.P_GYR_NOISE_MIN], math.sqrt(aux[L.A_GN_SS] / aux[L.A_GN_DOF]))
    return p[L.P_GYR_NOISE]


@kernel
def gyr_rest_sample(aux, gyr):
    """One gyro sample of the current rest block into its sums about the block's first one."""
    if aux[L.A_ZRU_N] < 0.5:
        for i in range(3):
            aux[L.A_ZRU_REF + i] = gyr[i]
            aux[L.A_ZRU_SQ + i] = 0.0
    for i in range(3):
        d = gyr[i] - aux[L.A_ZRU_REF + i]
        aux[L.A_ZRU_SQ + i] += d * d


@kernel
def gyr_rest_block(aux):
    """A finished rest block (zru_sum, zru_n, zru_t, zru_ref, zru_sq) into the pooled
    measurement of the gyro's white noise."""
    n = aux[L.A_ZRU_N]
    if n < 2.0 or not (aux[L.A_ZRU_T] > 0.0):
        return
    ss = 0.0
    for i in range(3):
        m = aux[L.A_ZRU_SUM + i] - n * aux[L.A_ZRU_REF + i]  # sum about the reference
        ss += max(0.0, aux[L.A_ZRU_SQ + i] - m * m / n)
    if not math.isfinite(ss):
        return
    aux[L.A_GN_SS] += ss * aux[L.A_ZRU_T] / n  # density^2 = variance * mean dt
    aux[L.A_GN_DOF] += 3.0 * (n - 1.0)


@kernel
def acc_variance(aux, Pb, p, h1, h2, y1, y2, var_floor, dt_acc):
    """The accelerometer direction variance (rad^2 per component) to assume for this
    update: max(var_floor, estimate * samples per correlation time). The estimate is from
    the updates before this one; this update's residual then refines it."""
    tau = p[L.P_ACC_ADAPT_TAU]
    if not (tau > 0.0) or not (dt_acc > 0.0):
        return var_floor
    scale = max(1.0, p[L.P_ACC_NOISE_TIME] / dt_acc)
    est = aux[L.A_ACC_EST]
    var = max(var_floor, est * scale)
    s11, _, s22 = cov.theta_stats2(Pb, h1, h2, 0.0)
    hph = 0.5 * (s11 + s22)
    e2 = 0.5 * (y1 * y1 + y2 * y2)
    if not (math.isfinite(e2) and math.isfinite(hph)):
        return var
    # the variance this residual was predicted to have, with the floor as the least noise
    n = aux[L.A_ACC_EST_N] + 1.0
    if n > ADAPT_FREE:
        predicted = hph + max(est, var_floor / scale)
        e2 = min(e2, ADAPT_CLIP * predicted) * ADAPT_UNBIAS
    sample = e2 - hph
    aux[L.A_ACC_EST_N] = n
    alpha = max(dt_acc / tau, 1.0 / n)
    est += min(1.0, alpha) * (sample - est)
    aux[L.A_ACC_EST] = max(est, 0.0)
    return var
