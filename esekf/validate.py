"""Checks that an IMU log is what it claims to be: finite, ordered in time, in SI units.

Each check raises :class:`esekf.errors.LogError` naming the file, topic and first bad
sample. The unit checks look at magnitudes and, for the gyro, at its consistency with
the accelerometer: a gyro logged in deg/s turns the gravity direction 57 times faster
than the accelerometer sees it turn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from esekf.errors import LogError

__all__ = [
    "MAG_UNIT_TESLA",
    "LogPolicy",
    "check_finite",
    "check_tesla",
    "check_timing",
    "check_units",
    "find_bad_samples",
    "find_bad_stamps",
    "guess_mag_unit",
    "gyro_tilt_residual",
    "gyro_tilt_residuals",
    "row_norms",
]

G0 = 9.80665


@dataclass(frozen=True)
class LogPolicy:
    """How strict construction is. The defaults refuse anything suspicious."""

    max_gap_periods: float = 5.0  # a step longer than this many median periods is a gap
    allow_gaps: bool = False
    allow_irregular: bool = False  # mixed rates / heavy jitter
    check_units: bool = True


_BLOCK = 1 << 16  # rows per block where a whole-log temporary is not needed


def row_norms(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of ``a`` (n, k): the numbers of ``np.linalg.norm(a, axis=1)``,
    computed a block of rows at a time so that a long log needs no (n, k) temporary."""
    out = np.empty(a.shape[0])
    for s in range(0, a.shape[0], _BLOCK):
        out[s : s + _BLOCK] = np.linalg.norm(a[s : s + _BLOCK], axis=1)
    return out


def find_bad_samples(gyr, acc, mag=None, mag_new=None) -> np.ndarray:
    """Boolean mask of samples holding NaN or inf in gyro, accelerometer or a fresh mag row."""
    bad = ~np.all(np.isfinite(gyr), axis=1) | ~np.all(np.isfinite(acc), axis=1)
    if mag is not None:
        mbad = ~np.all(np.isfinite(mag), axis=1)
        if mag_new is not None:
            mbad &= np.asarray(mag_new, bool)
        bad |= mbad
    return bad


def find_bad_stamps(t: np.ndarray) -> np.ndarray:
    """Samples whose timestamp is not after every earlier one (repeats and steps back)."""
    if t.size == 0:
        return np.zeros(0, bool)
    running_max = np.maximum.accumulate(t)
    bad = np.zeros(t.size, bool)
    bad[1:] = t[1:] <= running_max[:-1]
    return bad


def check_finite(arrays: dict[str, np.ndarray], mag_new, **where) -> None:
    for name, a in arrays.items():
        finite = np.all(np.isfinite(a), axis=1)
        if name == "mag_b" and mag_new is not None:
            finite |= ~mag_new
        if not finite.all():
            k = int(np.argmin(finite))
            n_bad = int(np.count_nonzero(~finite))
            raise LogError(
                f"{name} holds NaN or inf ({n_bad} sample(s), first {a[k].tolist()})",
                index=k, hint="pass --repair to drop such samples", **where,
            )


def check_timing(t: np.ndarray, policy: LogPolicy, **where) -> None:
    dt = np.diff(t)
    if np.any(dt < 0):
        k = int(np.argmax(dt < 0)) + 1
        raise LogError(
            f"timestamp goes backwards by {-dt[k - 1] * 1e-6:.3f} ms",
            index=k, hint="pass --repair to drop such samples", **where,
        )
    if np.any(dt == 0):
        k = int(np.argmax(dt == 0)) + 1
        raise LogError(
            f"timestamp repeats ({int(t[k])} ns)",
            index=k, hint="pass --repair to drop such samples", **where,
        )
    period = float(np.median(dt))
    if not policy.allow_gaps:
        gap = dt > policy.max_gap_periods * period
        if gap.any():
            k = int(np.argmax(gap))
            raise LogError(
                f"timestamps jump by {dt[k] * 1e-6:.3f} ms after sample index {k}, "
                f"{dt[k] / period:.1f} nominal periods of {period * 1e-6:.3f} ms "
                f"({int(np.count_nonzero(gap))} such gap(s))",
                index=k + 1, hint="pass --allow-gaps to accept gaps", **where,
            )
    if not policy.allow_irregular and dt.size >= 20:
        off = np.abs(dt - period) > 0.5 * period
        if np.count_nonzero(off) > 0.2 * dt.size:
            k = int(np.argmax(off))
            raise LogError(
                f"irregular sampling: {100 * np.count_nonzero(off) / dt.size:.0f}% of periods differ "
                f"from the median {period * 1e-6:.3f} ms by more than half (mixed rates, or log time "
                f"instead of header stamps?)",
                index=k + 1, hint="pass --allow-irregular to accept it", **where,
            )


def _rotate(v: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of rows v by rotation vectors phi (rows)."""
    th = np.linalg.norm(phi, axis=1, keepdims=True)
    k = phi / np.maximum(th, 1e-12)
    c, s = np.cos(th), np.sin(th)
    return v * c + _cross(k, v) * s + k * np.sum(k * v, axis=1, keepdims=True) * (1.0 - c)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b of (n, 3) arrays: np.cross's products and differences, without its
    axis handling."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty(a.shape)
    np.subtract(a1 * b2, a2 * b1, out=out[:, 0])
    np.subtract(a2 * b0, a0 * b2, out=out[:, 1])
    np.subtract(a0 * b1, a1 * b0, out=out[:, 2])
    return out


def gyro_tilt_residual(
    gyr: np.ndarray, acc: np.ndarray, t_ns: np.ndarray, scale: float, window: int = 20
) -> float | None:
    """Median angle (rad) by which the gyro, times ``scale``, mispredicts the gravity direction.

    Over short windows with little linear acceleration, the body-frame gravity direction
    u obeys du/dt = -w x u. Integrating the gyro from the window's first accelerometer
    direction predicts its last one; the residual is small only if the gyro's unit is
    right. None when too few windows tilt enough to tell.
    """
    return gyro_tilt_residuals(gyr, acc, t_ns, (scale,), window)[0]


def gyro_tilt_residuals(
    gyr: np.ndarray, acc: np.ndarray, t_ns: np.ndarray, scales: tuple[float, ...], window: int = 20
) -> tuple[float | None, ...]:
    """:func:`gyro_tilt_residual` for each of scales, integrated side by side (the windows of
    every scale stacked in one array, so each step is one set of array operations)."""
    n = gyr.shape[0]
    m = n // window
    if m < 10:
        return (None,) * len(scales)
    dt = np.diff(t_ns, append=t_ns[-1] + (t_ns[-1] - t_ns[-2])) * 1e-9
    na = row_norms(acc)
    calm = (np.abs(na - G0) < 0.05 * G0)[: m * window].reshape(m, window).all(axis=1)
    first = np.arange(m) * window
    u0 = acc[first] / na[first, None]
    u1 = acc[first + window - 1] / na[first + window - 1, None]
    k = len(scales)
    minus_scale = np.repeat(-np.asarray(scales, dtype=np.float64), m)[:, None]
    v = np.tile(u0, (k, 1))
    for j in range(window - 1):
        idx = first + j
        v = _rotate(v, minus_scale * np.tile(gyr[idx], (k, 1)) * np.tile(dt[idx, None], (k, 1)))
    moved = np.arccos(np.clip(np.sum(u0 * u1, axis=1), -1.0, 1.0))
    sel = calm & (moved > np.radians(2.0))
    if np.count_nonzero(sel) < 5:
        return (None,) * len(scales)
    return tuple(
        float(np.median(np.arccos(np.clip(np.sum(v[i * m : (i + 1) * m][sel] * u1[sel], axis=1), -1.0, 1.0))))
        for i in range(k)
    )


def check_units(gyr, acc, mag, mag_new, t_ns, **where) -> None:
    """Refuse magnitudes that betray a unit mix-up of the gyro (deg/s) or accelerometer (g).

    mag and mag_new are accepted for the callers' convenience and not checked (see the end).
    """
    acc_norm = float(np.median(row_norms(acc)))
    if 0.5 < acc_norm < 2.0:
        raise LogError(
            f"accelerometer magnitude is about {acc_norm:.3g}: looks like units of g, "
            "expected m/s^2 (about 9.81 at rest)", **where,
        )
    if not 3.0 < acc_norm < 40.0:
        raise LogError(
            f"accelerometer median magnitude {acc_norm:.4g} is implausible for m/s^2 "
            "(about 9.81 at rest expected)", **where,
        )
    gyr_max = float(np.max(row_norms(gyr)))
    if gyr_max > 45.0:
        raise LogError(
            f"gyro reaches {gyr_max:.4g}, beyond any MEMS gyro's range in rad/s: "
            "looks like deg/s, expected rad/s", **where,
        )
    if gyr_max > 1.0:
        as_rad, as_deg = gyro_tilt_residuals(gyr, acc, t_ns, (1.0, np.pi / 180.0))
        if as_rad is not None and as_deg is not None and as_rad > max(3.0 * as_deg, np.radians(10.0)):
            raise LogError(
                "the gyro does not match how the accelerometer sees gravity turn unless it is "
                f"read as deg/s (median tilt mismatch {np.degrees(as_rad):.0f} deg as rad/s, "
                f"{np.degrees(as_deg):.1f} deg as deg/s): looks like deg/s, expected rad/s", **where,
            )
    # The magnetometer is not checked here: the filter uses only the field's direction and
    # its norm relative to a reference it learns, so any unit works; esekf.readers.read_log
    # names the unit it assumes (guess_mag_unit) and converts the known ones to microtesla.


# microtesla per unit of the magnetometers' usual units; "au" (normalised so that the
# Earth's field is about 1) has no fixed size and is kept as it is
MAG_UNITS_UT: dict[str, float | None] = {"uT": 1.0, "nT": 1e-3, "mG": 0.1, "G": 100.0, "T": 1e6, "au": None}
MAG_UNIT_NAMES = {"uT": "microtesla", "nT": "nanotesla", "mG": "milligauss", "G": "gauss", "T": "tesla",
                  "au": "normalised units"}


def guess_mag_unit(mag: np.ndarray, mag_new: np.ndarray | None = None) -> tuple[str, float]:
    """The unit a magnetometer most likely reports in, from its median field norm: (unit, median).

    The Earth's field is 25-65 uT; an uncalibrated sensor adds a hard iron of up to a few
    times that. So: below 1e-3 tesla, below 0.7 gauss, below 2 normalised units (about 1),
    below 200 microtesla, below 5000 milligauss, above that nanotesla. The ranges meet where
    two units overlap (a hard iron of 3x the field in gauss reads as normalised): --mag-unit
    overrides the guess.
    """
    m = mag if mag_new is None else mag[np.asarray(mag_new, bool)]
    norms = row_norms(m)
    norms = norms[np.isfinite(norms)]
    if norms.size == 0:
        return "uT", float("nan")
    med = float(np.median(norms))
    for unit, upper in (("T", 1e-3), ("G", 0.7), ("au", 2.0), ("uT", 200.0), ("mG", 5000.0)):
        if med < upper:
            return unit, med
    return "nT", med


# Provenance value (key "mag_unit") of logs whose magnetometer was read from tesla.
MAG_UNIT_TESLA = "tesla (sensor_msgs/MagneticField), converted to microtesla"


def check_tesla(field_t: np.ndarray, **where) -> None:
    """Refuse a ``sensor_msgs/MagneticField`` topic whose values are not in tesla.

    Every reader of ROS messages calls it on the field as stored, before converting to
    microtesla, so that a bag folder and a bare MCAP of the same data get the same
    diagnosis. Accepted is what :func:`check_units` then accepts in microtesla (3-1000 uT).
    """
    norms = row_norms(field_t)
    norms = norms[np.isfinite(norms)]
    if norms.size == 0:
        return
    med = float(np.median(norms))
    if 3e-6 <= med <= 1e-3:
        return
    guess = ""
    if 3.0 <= med <= 3e3:
        guess = ": looks like microtesla"
    elif 0.05 <= med < 3.0:
        guess = ": looks like gauss"
    elif med > 3e3:
        guess = ": looks like nanotesla or milligauss"
    elif med < 3e-6:
        guess = ": too weak for Earth's field in tesla"
    raise LogError(
        f"magnetic field magnitude is about {med:.3g}{guess}, but sensor_msgs/MagneticField is in "
        "tesla (Earth's field is 25-65e-6 T)",
        hint="--no-unit-check skips this check",
        **where,
    )
