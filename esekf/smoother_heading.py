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

Where the forward filter is much less sure of its heading than it usually is (a long
stretch of refused magnetometer samples, over which it coasts on the gyro) its slow part is
worth less: the slow correction is weighted by ``min(1, v_typical / v)``, v the forward
heading variance at the sample and v_typical its median over the log
(:func:`forward_weight`), so there the heading leans on the smoother, which has the field
from both sides. Not at the log's start: until the variance first comes down to v_typical
it is the prior's, and the forward filter takes its first heading from the field itself.
``tau`` = 0 gives the forward heading exactly; no ``tau`` (None) the smoother's own. Without
a magnetometer (6D) the smoother keeps its own heading: the gyro's, with the bias smoothed.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

import quatlib
from esekf.metrics import heading_difference

__all__ = [
    "HEADING_TAU",
    "forward_weight",
    "heading_correction",
    "heading_variance",
    "lowpass_both_ways",
    "with_forward_heading",
]

# s: the time scale above which the forward filter's heading is kept (see the module
# docstring; the benchmarks measure the choice)
HEADING_TAU = 10.0
_BLOCK = 65536  # samples turned at a time


def heading_correction(q_s: np.ndarray, q_f: np.ndarray) -> np.ndarray:
    """The angle (rad, in [-pi, pi]) of the turn about the world vertical in q_s (x) q_f^-1:
    how far the heading of q_s is from that of q_f (Hamilton q_wb, (N, 4);
    esekf.metrics.heading_difference)."""
    return heading_difference(q_s, q_f)


def heading_variance(q_wb: np.ndarray, P: np.ndarray, global_error: bool) -> np.ndarray:
    """The variance (rad^2, (N,)) of the heading error: the attitude error's component about
    the world vertical, from the covariances P ((N, 6, 6) or larger, the attitude block first)
    at the Hamilton q_wb ((N, 4)). A global error is in the world frame (its third axis); a
    local one in the body frame, where the world vertical is the third row of R_wb."""
    Ptt = P[:, 0:3, 0:3]
    if global_error:
        return Ptt[:, 2, 2].copy()
    w, x, y, z = q_wb[:, 0], q_wb[:, 1], q_wb[:, 2], q_wb[:, 3]
    up_b = np.stack((2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)), axis=1)
    return np.einsum("ni,nij,nj->n", up_b, Ptt, up_b)


def forward_weight(v_head: np.ndarray) -> np.ndarray:
    """The weight, in [0, 1] per sample, of the forward filter's slow heading: min(1,
    v_typical / v) with v_typical the median of the forward heading variances v (see the
    module docstring). All ones where the variances are not positive and finite."""
    v = np.asarray(v_head, dtype=np.float64)
    ok = np.isfinite(v) & (v > 0.0)
    w = np.ones(v.shape[0])
    if not ok.any():
        return w
    typical = float(np.median(v[ok]))
    w[ok] = np.minimum(1.0, typical / v[ok])
    # before the variance first comes down to its typical value it is the prior's, which
    # the initial alignment (the heading taken from the field itself) makes pessimistic
    settled = np.flatnonzero(ok & (v <= typical))
    w[: settled[0] if settled.size else v.shape[0]] = 1.0
    return w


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


def with_forward_heading(
    q: np.ndarray,
    delta: np.ndarray,
    t_ns: np.ndarray,
    tau: float,
    weight: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """q (Hamilton q_wb, (N, 4), a smoothed attitude) turned about the world vertical by
    minus the slow part of delta (:func:`heading_correction` of the smoothed against the
    forward attitude, per sample): what is left of delta is its part faster than tau
    seconds. The filter's coefficient is that of the median sample interval. weight ((N,),
    :func:`forward_weight`) scales the slow part per sample; tau = 0 ignores it (the forward
    heading exactly). out: where to write the result ((N, 4); q itself is allowed)."""
    n = q.shape[0]
    if n == 0:
        return q if out is None else out
    if tau <= 0.0:
        slow = np.unwrap(delta)
    else:
        dt = float(np.median(np.diff(t_ns))) * 1e-9 if n > 1 else tau
        slow = lowpass_both_ways(np.unwrap(delta), min(1.0, max(dt, 0.0) / tau))
        if weight is not None:
            slow = slow * weight
    out = np.empty_like(q) if out is None else out
    # in blocks, so that a long log needs no whole-log temporaries beyond slow
    for a in range(0, n, _BLOCK):
        e = min(n, a + _BLOCK)
        turn = np.zeros((e - a, 4))
        turn[:, 0] = np.cos(-0.5 * slow[a:e])
        turn[:, 3] = np.sin(-0.5 * slow[a:e])
        out[a:e] = quatlib.normalize(quatlib.product(turn, q[a:e]))
    return out
