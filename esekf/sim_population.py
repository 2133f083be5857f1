"""Simulated IMUs drawn at random from physical ranges: sensors nobody tuned on.

:data:`esekf.sim_sensors.SENSORS` holds six hand-made sensors; defaults checked against them
alone can still fit them. :func:`drawn_sensor` draws a whole sensor (grade, rate,
magnetometer calibration and unit, recorder faults, motion) from one seed, so that a bench
over many seeds judges the defaults on sensors no one has looked at, the way a user's own IMU
judges them.

The ranges are the kind datasheets and real recordings give, per grade (gyro white noise in
rad/s/sqrt(Hz), bias random walk in rad/s^2/sqrt(Hz), turn-on bias in rad/s, scale-factor
error as a fraction, accelerometer density in ug/sqrt(Hz)):

=========== ============= ============= ============= ============== =========
grade       gyro noise    bias walk     turn-on bias  scale error    acc
=========== ============= ============= ============= ============== =========
tactical    1e-6 .. 1e-5  1e-7 .. 1e-6  1e-4 .. 1e-3  5e-5 .. 3e-4   20 .. 60
industrial  5e-5 .. 2e-4  2e-6 .. 1e-5  1e-3 .. 5e-3  1e-3 .. 5e-3   40 .. 120
consumer    1.5e-4 .. 4e-4 1e-5 .. 5e-5 5e-3 .. 3e-2  5e-3 .. 2e-2   100 .. 300
phone       3e-4 .. 1e-3  3e-5 .. 1e-4  5e-3 .. 2e-2  1e-2 .. 3e-2   150 .. 500
=========== ============= ============= ============= ============== =========

Each range is drawn log-uniformly; each axis's scale error gets a random sign. A vibrating
platform (a quarter of the draws at 400 Hz or more) multiplies the accelerometer's noise by
2 to 5. The magnetometer: the Earth field 25-65 uT with a dip of -75..75 deg, noise
0.05-1 uT per sample, a unit from uT, nT, mG, G, T and normalised (a.u.); a quarter of the
draws calibrated, the rest with a hard-iron offset of 0.1 to 2 field norms in a random
direction and soft iron up to 10 % per term.
"""

from __future__ import annotations

import numpy as np

from esekf.simulate import SimConfig

__all__ = ["GRADES", "drawn_sensor"]

# (gyro noise, bias walk, turn-on bias, scale error, acc density ug/sqrt(Hz)): (low, high)
GRADES: dict[str, tuple[tuple[float, float], ...]] = {
    "tactical": ((1e-6, 1e-5), (1e-7, 1e-6), (1e-4, 1e-3), (5e-5, 3e-4), (20.0, 60.0)),
    "industrial": ((5e-5, 2e-4), (2e-6, 1e-5), (1e-3, 5e-3), (1e-3, 5e-3), (40.0, 120.0)),
    "consumer": ((1.5e-4, 4e-4), (1e-5, 5e-5), (5e-3, 3e-2), (5e-3, 2e-2), (100.0, 300.0)),
    "phone": ((3e-4, 1e-3), (3e-5, 1e-4), (5e-3, 2e-2), (1e-2, 3e-2), (150.0, 500.0)),
}
RATES_HZ = (50.0, 100.0, 200.0, 400.0, 800.0, 1000.0)
MAG_UNITS = ("uT", "nT", "mG", "G", "T", "au")


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _direction(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def drawn_sensor(seed: int, duration_s: float = 60.0) -> tuple[str, SimConfig]:
    """A sensor drawn from the ranges above, and a short name saying what was drawn.

    The same seed always gives the same sensor and log (the simulator is seeded with it).
    """
    rng = np.random.default_rng([0x5E45, seed])
    grade = str(rng.choice(list(GRADES)))
    g_noise, g_walk, g_bias0, g_scale, a_dens = (_log_uniform(rng, r) for r in GRADES[grade])
    rate = float(rng.choice(RATES_HZ))
    vibrating = rate >= 400.0 and rng.random() < 0.25
    if vibrating:
        a_dens *= rng.uniform(2.0, 5.0)
    scale = tuple(float(s) for s in g_scale * rng.uniform(0.5, 1.0, 3) * rng.choice((-1.0, 1.0), 3))
    norm = float(rng.uniform(25.0, 65.0))
    calibrated = rng.random() < 0.25
    hard = (0.0, 0.0, 0.0) if calibrated else tuple(
        float(v) for v in rng.uniform(0.1, 2.0) * norm * _direction(rng)
    )
    soft = (0.0,) * 6 if calibrated else tuple(float(v) for v in rng.uniform(-0.1, 0.1, 6))
    unit = str(rng.choice(MAG_UNITS))
    period = 1.0 / rate
    cfg = SimConfig(
        duration_s=duration_s,
        rate_hz=rate,
        seed=seed,
        rest_start_s=float(rng.uniform(1.0, 5.0)),
        rest_end_s=float(rng.uniform(1.0, 5.0)),
        rest_breaks=int(rng.integers(0, 3)),
        max_rate=float(rng.uniform(1.0, 6.0)),
        rate_bandwidth_hz=float(rng.uniform(0.3, 1.5)),
        gyr_noise=g_noise,
        gyr_bias_rw=g_walk,
        gyr_bias0_sigma=g_bias0,
        gyr_scale_error=scale,  # type: ignore[arg-type]
        acc_noise=a_dens * 1e-6 * 9.81 * float(np.sqrt(rate)),
        lin_acc_episodes=int(rng.integers(0, 7)),
        lin_acc_amplitude=float(rng.uniform(1.0, 5.0)),
        mag_norm=norm,
        mag_dip_deg=float(rng.uniform(-75.0, 75.0)),
        mag_noise=_log_uniform(rng, (0.05, 1.0)),
        mag_disturbances=int(rng.integers(0, 3)),
        mag_hard_iron_ut=hard,  # type: ignore[arg-type]
        mag_soft_iron=soft,  # type: ignore[arg-type]
        mag_unit=unit,
        stamp_jitter_s=float(rng.choice((0.0, rng.uniform(0.01, 0.2) * period))),
        stamp_repeats=int(rng.choice((0, int(rng.integers(1, 6))))),
        dropped=int(rng.integers(0, 4)),
    )
    h = np.linalg.norm(hard) / norm
    name = f"drawn-{seed} {grade} {rate:.0f}Hz {unit}" + (f" iron {h:.1f}" if h else " calibrated")
    return name + (" vibrating" if vibrating else ""), cfg
