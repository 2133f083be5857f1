"""Noise that fits the sensor: the accelerometer noise the filter assumes, learned causally.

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
