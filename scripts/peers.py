"""The peer filters, run the way the benchmarks compare them (same data, same metric).

Each runner takes body-frame gyro (rad/s), accelerometer (m/s^2, specific force) and
magnetometer (any unit; None for 6D) as (N, 3) float64 arrays and the sample rate, and
returns Hamilton wxyz sensor-to-ENU quaternions (N, 4), the BROAD reference frame (x east,
y magnetic north, z up). Conversions from each peer's own earth frame are explicit here.
"""

from __future__ import annotations

import numpy as np

import quatlib

# NWU (x north, y west, z up) to ENU coordinates: a rotation of +90 deg about z.
Q_ENU_NWU = quatlib.Exp(np.array([0.0, 0.0, np.pi / 2]))


def vqf(gyr, acc, mag, rate, kind: str = "VQF") -> np.ndarray:
    """vqf's VQF, BasicVQF or offlineVQF with default parameters (output is already ENU)."""
    import vqf as _vqf

    g = np.ascontiguousarray(gyr, dtype=np.float64)
    a = np.ascontiguousarray(acc, dtype=np.float64)
    m = None if mag is None else np.ascontiguousarray(mag, dtype=np.float64)
    ts = 1.0 / rate
    if kind == "offlineVQF":
        out = _vqf.offlineVQF(g, a, m, ts)
    elif kind == "VQF":
        out = _vqf.VQF(ts).updateBatch(g, a, m) if m is not None else _vqf.VQF(ts).updateBatch(g, a)
    elif kind == "BasicVQF":
        f = _vqf.BasicVQF(ts)
        out = f.updateBatch(g, a, m) if m is not None else f.updateBatch(g, a)
    else:
        raise ValueError(f"unknown vqf kind {kind!r}")
    return np.asarray(out["quat9D" if m is not None else "quat6D"], dtype=np.float64)


def imufusion(gyr, acc, mag, rate) -> np.ndarray:
    """x-io Fusion: Bias + Ahrs with the settings of its README (gain 0.5, 2000 deg/s range,
    10 deg acceleration and magnetic rejection, 5 s rejection timeout), ENU convention.

    Fusion takes deg/s and g; it has no batch function, so this is its per-sample loop.
    """
    import imufusion as fu

    settings = fu.AhrsSettings()
    # Passing convention to the constructor is silently ignored (ecosystem notes):
    # set each field after construction.
    settings.sample_rate = rate
    settings.convention = fu.CONVENTION_ENU
    settings.gain = 0.5
    settings.gyroscope_range = 2000.0
    settings.acceleration_rejection = 10.0
    settings.magnetic_rejection = 10.0
    settings.rejection_timeout = 5.0
    ahrs = fu.Ahrs()
    ahrs.set_settings(settings)
    ahrs.set_sample_period(1.0 / rate)
    bias_settings = fu.BiasSettings()
    bias_settings.sample_rate = rate
    bias = fu.Bias()
    bias.set_settings(bias_settings)
    g = np.degrees(np.asarray(gyr, dtype=np.float64))
    a = np.asarray(acc, dtype=np.float64) / 9.80665
    n = g.shape[0]
    out = np.empty((n, 4))
    if mag is None:
        for i in range(n):
            ahrs.update_no_magnetometer(bias.update(g[i]), a[i])
            out[i] = ahrs.get_quaternion()
    else:
        m = np.asarray(mag, dtype=np.float64)
        for i in range(n):
            ahrs.update(bias.update(g[i]), a[i], m[i])
            out[i] = ahrs.get_quaternion()
    return out


def madgwick(gyr, acc, mag, rate, beta: float = 0.12) -> np.ndarray:
    """ahrs' Madgwick (whole-array mode), one gain for all trials as BROAD publishes it.

    Its earth frame is NWU; rotated here to ENU.
    """
    from ahrs.filters import Madgwick

    f = Madgwick(gyr=np.asarray(gyr), acc=np.asarray(acc), mag=None if mag is None else np.asarray(mag),
                 frequency=rate, gain=beta)
    return quatlib.product(Q_ENU_NWU, np.asarray(f.Q, dtype=np.float64))


def ahrs_ekf(gyr, acc, mag, rate) -> np.ndarray:
    """ahrs' EKF (for speed only: it wants the accelerometer along gravity and a field model)."""
    from ahrs.filters import EKF

    f = EKF(gyr=np.asarray(gyr), acc=-np.asarray(acc), mag=None if mag is None else np.asarray(mag),
            frequency=rate)
    return np.asarray(f.Q, dtype=np.float64)
