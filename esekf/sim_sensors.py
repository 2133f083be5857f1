"""Simulated sensors unlike BROAD's: the simulator set to imitate quite different IMUs.

Each entry is a :class:`esekf.simulate.SimConfig` without its duration and seed, built from
figures of the kind datasheets give (noise densities, bias stability, gyro scale-factor
errors: about 1e-4 for a tactical grade, 0.3 % for an industrial one, 1-3 % for consumer
MEMS parts) and from what real recordings show (uncalibrated magnetometers, their units,
recorder timing faults). Together
they span sample rates of 50 to 1000 Hz, gyro noise from a tactical grade to a phone's,
hard-iron offsets up to twice the Earth's field, soft iron, five magnetometer units and
jittered, repeated and dropped samples. ``scripts/bench_sensors.py`` runs the filter's
defaults against vqf on each; the tests use short slices.

Unit conversions behind the figures: 1 deg/h = 4.85e-6 rad/s; a gyro noise density of
0.01 deg/s/sqrt(Hz) = 1.75e-4 rad/s/sqrt(Hz); an accelerometer density of 100 ug/sqrt(Hz) at
rate f is a per-sample std of 9.81e-4 * sqrt(f) m/s^2 (the discretisation the simulator and
the filter use for the gyro: sigma_d = sigma_c / sqrt(dt), Sola 2017 sec. 5.4.2).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from esekf.simulate import SimConfig, Simulation, simulate

__all__ = ["SENSORS", "sensor_config", "simulate_sensor"]


def _acc_std(ug_per_rthz: float, rate_hz: float) -> float:
    """Per-sample std (m/s^2) of an accelerometer of this density (ug/sqrt(Hz))."""
    return ug_per_rthz * 1e-6 * 9.81 * float(np.sqrt(rate_hz))


SENSORS: dict[str, SimConfig] = {
    # A navigation-grade unit on a test bench: 1 kHz, quiet, calibrated magnetometer in uT.
    "tactical-1000hz": SimConfig(
        rate_hz=1000.0, gyr_noise=3e-6, gyr_bias_rw=2e-7, gyr_bias0_sigma=2e-4,
        gyr_scale_error=(1e-4, -8e-5, 1.2e-4), acc_noise=_acc_std(30.0, 1000.0),
        mag_noise=0.05, mag_norm=48.0, mag_dip_deg=62.0,
        max_rate=1.5, lin_acc_episodes=2, lin_acc_amplitude=2.0,
    ),
    # An industrial AHRS module: 400 Hz, normalised magnetometer (the Earth field near 1 a.u.),
    # small hard iron, linear accelerations of a vehicle.
    "industrial-400hz-au": SimConfig(
        rate_hz=400.0, gyr_noise=1.75e-4, gyr_bias_rw=5e-6, gyr_bias0_sigma=0.003,
        gyr_scale_error=(0.003, -0.002, 0.0025), acc_noise=_acc_std(60.0, 400.0),
        mag_noise=0.15, mag_norm=50.0, mag_dip_deg=67.0,
        mag_unit="au", mag_hard_iron_ut=(3.0, -2.0, 4.0), lin_acc_episodes=3,
        lin_acc_amplitude=3.0, max_rate=2.0,
    ),
    # A consumer 9-axis board on a hand-held rig: 200 Hz, hard iron about the Earth field,
    # soft iron of a few percent, gyro scale errors of 1-2 %, slight stamp jitter.
    "consumer-200hz": SimConfig(
        rate_hz=200.0, gyr_noise=2.5e-4, gyr_bias_rw=3e-5, gyr_bias0_sigma=0.02,
        gyr_scale_error=(0.015, -0.012, 0.02), acc_noise=_acc_std(250.0, 200.0),
        mag_noise=0.6, mag_norm=45.0, mag_dip_deg=60.0, mag_hard_iron_ut=(35.0, -20.0, 25.0),
        mag_soft_iron=(0.04, -0.03, 0.02, 0.015, -0.01, 0.02), stamp_jitter_s=2e-4,
        lin_acc_episodes=3, mag_disturbances=1, max_rate=3.0, rest_breaks=1,
    ),
    # A phone: 50 Hz, noisy, a large hard iron (1.5x the field, in a weak southern field),
    # milligauss, jittered stamps, a few messages written twice and a dropped stretch.
    "phone-50hz-mG": SimConfig(
        rate_hz=50.0, gyr_noise=6e-4, gyr_bias_rw=5e-5, gyr_bias0_sigma=0.01,
        gyr_scale_error=(0.02, 0.015, -0.025), acc_noise=_acc_std(400.0, 50.0),
        mag_noise=1.0, mag_norm=25.0, mag_dip_deg=-35.0, mag_unit="mG",
        mag_hard_iron_ut=(-30.0, 20.0, 15.0), mag_soft_iron=(0.08, -0.05, 0.03, 0.04, 0.02, -0.03),
        stamp_jitter_s=2e-3, stamp_repeats=5, dropped=2, dropped_s=0.2,
        lin_acc_episodes=4, lin_acc_amplitude=4.0, max_rate=4.0, rest_breaks=1,
    ),
    # A mobile robot's IMU near its motors: 100 Hz, ROS units (tesla), hard iron twice the
    # Earth field, soft iron, disturbances when passing steel, a recorder that drops samples.
    "robot-100hz-tesla": SimConfig(
        rate_hz=100.0, gyr_noise=3e-4, gyr_bias_rw=4e-5, gyr_bias0_sigma=0.015,
        gyr_scale_error=(0.01, -0.008, 0.012), acc_noise=_acc_std(300.0, 100.0),
        mag_noise=0.5, mag_norm=50.0, mag_dip_deg=66.0,
        mag_unit="T", mag_hard_iron_ut=(70.0, -60.0, 40.0),
        mag_soft_iron=(0.1, -0.06, 0.05, 0.03, -0.02, 0.04), mag_disturbances=2,
        mag_disturbance_ut=15.0, stamp_repeats=3, dropped=3, dropped_s=0.5,
        lin_acc_episodes=3, max_rate=1.5, rest_breaks=2,
    ),
    # A fast-moving drone flight controller: 1 kHz, fast turns, vibration-like accelerometer
    # noise, gauss, moderate hard iron.
    "drone-1000hz-gauss": SimConfig(
        rate_hz=1000.0, gyr_noise=1.4e-4, gyr_bias_rw=3e-5, gyr_bias0_sigma=0.02,
        gyr_scale_error=(0.01, 0.008, -0.012), acc_noise=_acc_std(1500.0, 1000.0),
        mag_noise=0.8, mag_norm=47.0, mag_dip_deg=58.0, mag_unit="G",
        mag_hard_iron_ut=(20.0, 15.0, -30.0), mag_soft_iron=(0.03, 0.02, -0.02, 0.01, 0.0, 0.01),
        lin_acc_episodes=6, lin_acc_amplitude=5.0, max_rate=6.0, rate_bandwidth_hz=1.0,
    ),
}


def sensor_config(name: str, duration_s: float = 120.0, seed: int = 0) -> SimConfig:
    """The named sensor's simulator configuration for a log of this length and seed."""
    try:
        base = SENSORS[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}; known: {', '.join(SENSORS)}") from None
    return replace(base, duration_s=duration_s, seed=seed)


def simulate_sensor(name: str, duration_s: float = 120.0, seed: int = 0) -> Simulation:
    """A log of the named sensor (see :data:`SENSORS`)."""
    return simulate(sensor_config(name, duration_s, seed))
