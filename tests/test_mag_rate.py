"""The magnetometer at a capped rate (mag_rate): the samples between two updates are averaged,
not dropped, and the mean is turned forward over its own lag. Checked on logs built by hand
from a known attitude (a constant turn about the vertical), so that the truth is exact."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from esekf.config import FilterConfig
from esekf.metrics import error_angles_deg
from esekf.run import run_arrays

G_W = np.array([0.0, 0.0, 9.81])
M_W = np.array([0.0, 20.0, -40.0])  # north and down, microtesla
# the filter's own noise model is left alone; the logs below have none
CFG = FilterConfig(mag_iron_tau=0.0, gyr_rate_noise=0.0)


def _turning_log(rate_hz: float, yaw_rate: float, duration_s: float):
    """A body turning at yaw_rate (rad/s) about the vertical from a tilt of 10 deg: exact,
    noise-free gyro, accelerometer and magnetometer samples; the truth q_wb (wxyz)."""
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    tilt = Rotation.from_euler("x", 10.0, degrees=True)
    r_wb = Rotation.from_euler("z", (yaw_rate * t)[:, None]) * tilt
    gyr = np.tile(tilt.inv().apply([0.0, 0.0, yaw_rate]), (t.size, 1))
    acc = r_wb.inv().apply(G_W)
    mag = r_wb.inv().apply(M_W)
    q = np.roll(r_wb.as_quat(), 1, axis=1)
    return (t * 1e9).round().astype(np.int64), gyr, acc, mag, q


def _heading_error_deg(rate_hz: float, yaw_rate: float, cfg: FilterConfig, mag=None) -> np.ndarray:
    t_ns, gyr, acc, mag0, q = _turning_log(rate_hz, yaw_rate, 30.0)
    mag = mag0 if mag is None else mag
    r = run_arrays(t_ns, gyr, acc, mag, np.ones(t_ns.size, bool), cfg)
    return error_angles_deg(r.q_wb, q)[1]


def test_the_mean_of_the_samples_between_updates_is_turned_forward_over_its_lag():
    """1 kHz, updates at 50 Hz: each update averages 20 samples, 9.5 ms old on average. At 1
    rad/s, taken as measured now, that mean would hold the heading 0.54 deg behind; turned
    forward over its lag it is right to second order in the turn."""
    head = _heading_error_deg(1000.0, 1.0, CFG.with_overrides(mag_rate=50.0))
    assert np.abs(head[-5000:]).max() < 0.05, np.abs(head[-5000:]).max()


def test_the_samples_between_updates_are_averaged_not_dropped():
    """At rest, 400 Hz, updates at 100 Hz: the field's heading is turned by -2, -2, -2 and +6
    deg in turn about the truth. One sample per update would take the heading off by that
    sample's turn; the mean of the four is the truth."""
    t_ns, _, _, mag, _ = _turning_log(400.0, 0.0, 30.0)
    turn = Rotation.from_euler("z", np.where(np.arange(t_ns.size) % 4 == 3, 6.0, -2.0)[:, None], degrees=True)
    # body frame = world turned by the tilt only (no yaw); the heading turn is about world up
    tilt = Rotation.from_euler("x", 10.0, degrees=True)
    mag = (tilt.inv() * turn * tilt).apply(mag)
    head = _heading_error_deg(400.0, 0.0, CFG.with_overrides(mag_rate=100.0), mag)
    assert np.abs(head[-4000:]).max() < 0.1, np.abs(head[-4000:]).max()
    every = _heading_error_deg(400.0, 0.0, CFG, mag)
    # every sample, unaveraged: the same mean, with the pattern's ripple on it
    assert np.abs(np.mean(every[-4000:])) < 0.1


def test_with_mag_rate_zero_every_sample_is_an_update():
    """The default: no averaging, the magnetometer's record holds an innovation at every
    sample; with mag_rate = 100 at 400 Hz one in four."""
    t_ns, gyr, acc, mag, _ = _turning_log(400.0, 0.5, 10.0)
    new = np.ones(t_ns.size, bool)
    every = run_arrays(t_ns, gyr, acc, mag, new, CFG)
    capped = run_arrays(t_ns, gyr, acc, mag, new, CFG.with_overrides(mag_rate=100.0))
    n = t_ns.size - 1  # the first sample initialises
    assert every.flag("mag_used").sum() == n
    assert abs(capped.flag("mag_used").sum() - n / 4) <= 1
