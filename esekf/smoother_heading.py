"""The smoothed heading: the forward filter's slow part with the smoother's fast part.

Both passes take their absolute heading from the magnetometer, and model its error as
white. A real magnetometer's is not: soft iron, axis misalignment and nearby iron move the
measured field's direction against true north by degrees as the sensor turns, and that
error stays for as long as the orientation does. Averaging the field over the whole log
(what RTS does with white-noise weights, past and future alike) does not remove such an
error; it only mixes the field of one part of the log into the heading of another. What
the future does add is at short time scales: the gyro from both sides of a sample, and no
lag behind the field. So the smoothed heading is

    psi = psi_forward + HP_tau(psi_smoothed - psi_forward)

a zero-phase first-order high-pass of the smoother's correction to the forward heading:
over more than ``tau`` seconds the heading is the forward filter's, within it the
smoother's. The turn is about the world vertical, so the inclination is untouched.
``tau`` = 0 gives the forward heading exactly; no ``tau`` (None) the smoother's own. Without
a magnetometer (6D) the smoother keeps its own heading: the gyro's, with the bias smoothed.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

import quatlib
from esekf.metrics import heading_difference

__all__ = ["HEADING_TAU", "heading_correction", "lowpass_both_ways", "with_forward_heading"]

# s: the time scale above which the forward filter's heading is kept (see the module
# docstring; the benchmarks measure the choice)
HEADING_TAU = 10.0


def heading_correction(q_s: np.ndarray, q_f: np.ndarray) -> np.ndarray:
    """The angle (rad, in [-pi, pi]) of the turn about the world vertical in q_s (x) q_f^-1:
    how far the heading of q_s is from that of q_f (Hamilton q_wb, (N, 4);
    esekf.metrics.heading_difference)."""
    return heading_difference(q_s, q_f)


def lowpass_both_ways(x: np.ndarray, a: float) -> np.ndarray:
    """x through y_i = y_i-1 + a (x_i - y_i-1), forwards then backwards (zero phase), each
    pass starting at its first input (no transient)."""
    if x.shape[0] == 0 or a >= 1.0:
        return x.copy()
    b, den = [a], [1.0, a - 1.0]
    y, _ = lfilter(b, den, x, zi=[(1.0 - a) * x[0]])
    y = y[::-1]
    y, _ = lfilter(b, den, y, zi=[(1.0 - a) * y[0]])
    return np.ascontiguousarray(y[::-1])


def with_forward_heading(q: np.ndarray, delta: np.ndarray, t_ns: np.ndarray, tau: float) -> np.ndarray:
    """q (Hamilton q_wb, (N, 4), a smoothed attitude) turned about the world vertical by
    minus the slow part of delta (:func:`heading_correction` of the smoothed against the
    forward attitude, per sample): what is left of delta is its part faster than tau
    seconds. The filter's coefficient is that of the median sample interval."""
    n = q.shape[0]
    if n == 0:
        return q
    if tau <= 0.0:
        slow = np.unwrap(delta)
    else:
        dt = float(np.median(np.diff(t_ns))) * 1e-9 if n > 1 else tau
        slow = lowpass_both_ways(np.unwrap(delta), min(1.0, max(dt, 0.0) / tau))
    turn = np.zeros((n, 4))
    turn[:, 0] = np.cos(-0.5 * slow)
    turn[:, 3] = np.sin(-0.5 * slow)
    return quatlib.normalize(quatlib.product(turn, q))
