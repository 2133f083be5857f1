"""What can be read off IMU logs without ground truth: the sensor profile ``esekf calibrate`` writes.

- **Rest**: stretches of at least ``min_rest_s`` where the gyro and the accelerometer's norm
  stay within a few times their quietest spread (and below absolute caps, so that a log
  with no rest finds none). The gyro's mean over them is its bias at rest; the spread
  about each stretch's mean gives the white-noise densities (per-sample std / sqrt(rate));
  a rest of a minute or more is also read with an Allan deviation (esekf.allan).
- **Magnetometer**: an ellipsoid fitted to the fresh samples (algebraic least squares on the
  general quadric, then refitted without the samples whose norm departs from the fit:
  disturbances) gives the hard iron (its centre) and the soft iron (the symmetric matrix
  that maps it onto a sphere of the same volume). The fit needs the sensor turned through
  many orientations: the calibrated directions are binned on a sphere of
  :data:`N_CELLS` equal cells, and below :data:`MIN_COVERAGE_ELLIPSOID` of them only the
  hard iron is fitted (a sphere), below :data:`MIN_COVERAGE_SPHERE` nothing. A log that
  turns about one axis only (a ground robot) sees the offset along that axis not at all:
  the hard iron is then fitted in the plane of the turn (a circle) and said so.
- **Lag**: the magnetometer's lag behind the gyro (esekf.mag_delay), on the calibrated field.
- **Timing**: the sample rate, the jitter of the periods, and the gaps. Jitter of the stamps
  about an even sampling (:func:`stamp_jitter`) makes the integrated rate wrong by
  w (e_k - e_k-1) per sample; it goes into ``gyr_rate_noise`` as the white term j sqrt(rate)
  that field's comment gives. Periods that truly vary (with exact stamps) cost nothing and
  are left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from esekf.log import ImuLog
from esekf.sensor import SensorCalibration

__all__ = ["Calibration", "MagFit", "calibrate", "find_rest", "fit_magnetometer", "stamp_jitter"]

N_CELLS = 48
MIN_COVERAGE_ELLIPSOID = 0.5
MIN_COVERAGE_SPHERE = 0.2
# Absolute caps on what counts as rest, so that a log in constant motion finds none: a MEMS
# gyro's bias is below 0.1 rad/s, its noise over a sample well below 0.05 rad/s.
REST_MAX_GYR_STD = 0.05  # rad/s
REST_MAX_ACC_STD = 0.5  # m/s^2
# the magnetometer's lag is read off this many samples of the log's most turning stretch
LAG_SAMPLES = 30000


@dataclass(frozen=True)
class MagFit:
    hard_iron: np.ndarray  # (3,), the log's unit
    soft_iron: np.ndarray  # (3, 3)
    radius: float  # the calibrated field's norm, the log's unit
    kind: str  # "ellipsoid", "sphere", "circle" or "none"
    coverage: float  # fraction of the N_CELLS direction cells the samples reach
    residual: float  # RMS relative departure of the calibrated norm from the radius
    used: int  # samples in the final fit
    note: str = ""


@dataclass(frozen=True)
class Calibration:
    # What a profile removes from the samples. It leaves the gyro bias to the filter: a MEMS
    # gyro's turn-on bias changes from one power-up to the next, and subtracting another
    # run's bias leaves the filter a larger one to learn than none at all.
    sensor: SensorCalibration
    filter: dict[str, float]  # FilterConfig fields measured from the logs
    gyr_bias_at_rest: tuple[float, float, float]  # rad/s, in these logs (nan: no rest)
    report: tuple[str, ...]  # one line per finding, for people
    mag: MagFit | None = None
    rest_s: float = 0.0
    notes: tuple[str, ...] = field(default=())  # what could not be read, and why


def stamp_jitter(t_ns: np.ndarray) -> float:
    """The std (s) of the stamps' error about an even sampling, 0 where none is seen.

    With stamps t_k = k T + e_k (e white, std j) the periods d_k = T + e_k - e_k-1 have
    variance 2 j^2 and lag-one autocovariance -j^2; periods that vary independently (exact
    stamps of an irregular sampling) have none. So j^2 is minus the lag-one autocovariance,
    counted only where it stands out of its sampling error (about var / sqrt(n)). Gaps
    (periods over three times the median) are left out."""
    dt = np.diff(np.asarray(t_ns, dtype=np.int64)).astype(float) * 1e-9
    if dt.size < 20:
        return 0.0
    period = float(np.median(dt))
    d = dt[dt < 3.0 * period]
    if d.size < 20:
        return 0.0
    d = d - d.mean()
    c0 = float(np.mean(d * d))
    c1 = float(np.mean(d[1:] * d[:-1]))
    if c0 <= 0.0 or -c1 < 4.0 * c0 / np.sqrt(d.size):
        return 0.0
    return float(np.sqrt(-c1))


def _moving_std(x: np.ndarray, w: int) -> np.ndarray:
    """Std of x (N,) over a centred window of w samples (edges: the window shrinks)."""
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    c2 = np.concatenate([[0.0], np.cumsum(x * x)])
    n = x.size
    lo = np.clip(np.arange(n) - w // 2, 0, n)
    hi = np.clip(np.arange(n) + w - w // 2, 0, n)
    cnt = hi - lo
    mean = (c1[hi] - c1[lo]) / cnt
    var = (c2[hi] - c2[lo]) / cnt - mean * mean
    return np.sqrt(np.maximum(var, 0.0))


def find_rest(log: ImuLog, window_s: float = 0.5, min_rest_s: float = 2.0) -> list[tuple[int, int]]:
    """[start, stop) sample ranges where the sensor is at rest (see the module docstring)."""
    rate = log.rate_hz
    w = max(5, round(window_s * rate))
    g_std = np.max(np.stack([_moving_std(log.gyr_b[:, i], w) for i in range(3)]), axis=0)
    a_std = _moving_std(np.linalg.norm(log.acc_b, axis=1), w)
    g_floor = max(float(np.percentile(g_std, 5)), 1e-6)
    a_floor = max(float(np.percentile(a_std, 5)), 1e-5)
    still = (g_std < min(3.0 * g_floor, REST_MAX_GYR_STD)) & (a_std < min(3.0 * a_floor, REST_MAX_ACC_STD))
    # a gap in the stamps ends a rest
    gap = np.zeros(len(log), bool)
    gap[1:] = np.diff(log.t_ns) > 3 * np.median(np.diff(log.t_ns))
    still &= ~gap
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    for s, e in zip(edges[::2], edges[1::2], strict=True):
        # the moving window blurs the edges: trim half a window off each
        s, e = s + w // 2, e - w // 2
        if (e - s) / rate >= min_rest_s:
            out.append((int(s), int(e)))
    return out


def _cells() -> np.ndarray:
    """N_CELLS nearly equal-area cell centres on the unit sphere (a Fibonacci lattice)."""
    k = np.arange(N_CELLS) + 0.5
    z = 1.0 - 2.0 * k / N_CELLS
    phi = np.pi * (1.0 + np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _coverage(u: np.ndarray, min_per_cell: int = 3) -> float:
    nearest = np.argmax(u @ _cells().T, axis=1)
    counts = np.bincount(nearest, minlength=N_CELLS)
    return float(np.count_nonzero(counts >= min_per_cell) / N_CELLS)


def _fit_ellipsoid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and shape A ((m - c)^T A (m - c) = 1) of the general quadric through m, or None
    when it is not an ellipsoid."""
    s = float(np.median(np.abs(m))) or 1.0  # scale to O(1) for conditioning
    x, y, z = (m / s).T
    D = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z], axis=1)
    v, *_ = np.linalg.lstsq(D, np.ones(m.shape[0]), rcond=None)
    a, b, c, d, e, f, g, h, i = v
    A = np.array([[a, d, e], [d, b, f], [e, f, c]])
    try:
        centre = -np.linalg.solve(A, np.array([g, h, i]))
    except np.linalg.LinAlgError:
        return None
    # (m - c)^T A (m - c) = 1 + c^T A c: an ellipsoid when A over that is positive definite
    k = 1.0 + centre @ A @ centre
    if k == 0:
        return None
    A = A / k
    if np.any(np.linalg.eigvalsh(A) <= 0):
        return None
    return centre * s, A / (s * s)


def _fit_sphere(m: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of the least-squares sphere |m - c|^2 = r^2 (linear in c, r^2 - |c|^2)."""
    D = np.hstack([2 * m, np.ones((m.shape[0], 1))])
    v, *_ = np.linalg.lstsq(D, np.sum(m * m, axis=1), rcond=None)
    c = v[:3]
    return c, float(np.sqrt(max(v[3] + c @ c, 0.0)))


def _fit_circle(m: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Centre of the least-squares circle of m projected on the plane normal to axis (the
    component along axis is left at 0)."""
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    p = np.stack([m @ e1, m @ e2], axis=1)
    D = np.hstack([2 * p, np.ones((p.shape[0], 1))])
    v, *_ = np.linalg.lstsq(D, np.sum(p * p, axis=1), rcond=None)
    return v[0] * e1 + v[1] * e2


def _sqrtm_spd(A: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(w)) @ V.T


def _trim(rel: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The samples whose relative norm error lies within 4 robust sigmas (at least 1 %)."""
    sigma = 1.4826 * float(np.median(np.abs(rel[keep])))
    return np.abs(rel) < max(4.0 * sigma, 0.01)


def fit_magnetometer(mag: np.ndarray, max_samples: int = 20000, seed: int = 0) -> MagFit:
    """Hard and soft iron from magnetometer samples (N, 3) in any unit (module docstring)."""
    m = np.asarray(mag, dtype=np.float64)
    m = m[np.all(np.isfinite(m), axis=1)]
    if m.shape[0] > max_samples:
        m = m[np.random.default_rng(seed).choice(m.shape[0], max_samples, replace=False)]
    if m.shape[0] < 50:
        return MagFit(np.zeros(3), np.eye(3), float("nan"), "none", 0.0, float("nan"), m.shape[0],
                      f"only {m.shape[0]} magnetometer samples; at least 50 are needed")

    def rel_norm(c: np.ndarray, W: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, float]:
        norms = np.linalg.norm((m - c) @ W.T, axis=1)
        radius = float(np.median(norms[keep]))
        return norms / radius - 1.0, radius

    # disturbances first, against a sphere: an algebraic ellipsoid fit bends towards a
    # cluster of disturbed samples
    keep = np.ones(m.shape[0], bool)
    W = np.eye(3)
    for _ in range(4):
        c, radius = _fit_sphere(m[keep])
        rel, _r = rel_norm(c, W, keep)
        new = _trim(rel, keep)
        if np.array_equal(new, keep) or np.count_nonzero(new) < 50:
            break
        keep = new
    u = m - c
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    coverage = _coverage(u[keep])
    # The principal spreads of the samples say how the sensor turned: about all axes, all
    # three are a good part of the field's radius (0.58 of it, turned evenly; never above
    # it); about one axis, one is small and two are large; a little turning leaves all three
    # small, and a sphere fitted to such a patch is noise (its radius may even come out
    # below the spread).
    evals, evecs = np.linalg.eigh(np.cov((m[keep] - m[keep].mean(axis=0)).T))
    spread = np.sqrt(np.maximum(evals, 0.0))
    norm = float(np.median(np.linalg.norm(m[keep], axis=1)))
    kind, note = "sphere", ""
    turned_3d = spread[0] >= 0.25 * radius and spread[2] <= radius
    if spread[0] < 0.15 * spread[2] and spread[1] > 0.1 * norm:
        axis = evecs[:, 0]
        c = _fit_circle(m[keep], axis)
        kind = "circle"
        note = ("the log turned about one axis only: the offset along it "
                f"({np.array2string(axis, precision=2)}) is not observable and left at 0")
    elif coverage < MIN_COVERAGE_SPHERE or not turned_3d:
        return MagFit(np.zeros(3), np.eye(3), float("nan"), "none", coverage, float("nan"), int(keep.sum()),
                      f"the magnetometer's directions reach {100 * coverage:.0f} % of the sphere; turn the "
                      "sensor through many orientations (about all three axes) to calibrate it")
    elif coverage >= MIN_COVERAGE_ELLIPSOID:
        for _ in range(4):
            fit = _fit_ellipsoid(m[keep])
            if fit is None:
                break
            c_e, A = fit
            W_e = _sqrtm_spd(A) * float(np.linalg.det(A)) ** (-1.0 / 6.0)
            c, W, kind = c_e, W_e, "ellipsoid"
            rel, _r = rel_norm(c, W, keep)
            new = _trim(rel, keep)
            if np.array_equal(new, keep) or np.count_nonzero(new) < 50:
                break
            keep = new
    else:
        note = (f"directions reach {100 * coverage:.0f} % of the sphere, too few for the soft iron: "
                "hard iron only")
    rel, radius = rel_norm(c, W, keep)
    resid = float(np.sqrt(np.mean(rel[keep] ** 2)))
    return MagFit(c, W, radius, kind, coverage, resid, int(keep.sum()), note)


def _most_turning(log: ImuLog, n: int) -> ImuLog:
    """The n-sample stretch of the log that turns the most (all of it when shorter)."""
    if len(log) <= n:
        return log
    rate = np.linalg.norm(log.gyr_b, axis=1)
    c = np.concatenate([[0.0], np.cumsum(rate)])
    s = int(np.argmax(c[n:] - c[:-n]))
    return log.slice(s, s + n)


def _rest_noise(logs: list[ImuLog], rests: list[list[tuple[int, int]]]) -> dict[str, np.ndarray] | None:
    """Bias and per-sample noise std of the gyro (rad/s), and the accelerometer's std (m/s^2),
    over all rest stretches."""
    g_sum, g_n, g_var, a_var = np.zeros(3), 0, [], []
    for log, rr in zip(logs, rests, strict=True):
        for s, e in rr:
            g = log.gyr_b[s:e]
            a = log.acc_b[s:e]
            g_sum += g.sum(axis=0)
            g_n += e - s
            g_var.append((g.var(axis=0), e - s))
            a_var.append((a.var(axis=0), e - s))
    if g_n == 0:
        return None

    def pooled(v) -> np.ndarray:
        return np.sqrt(sum(x * n for x, n in v) / sum(n for _, n in v))

    return {"bias": g_sum / g_n, "gyr_std": pooled(g_var), "acc_std": pooled(a_var)}


def calibrate(logs: list[ImuLog]) -> Calibration:
    """Everything the module docstring lists, from one or more logs of the same sensor."""
    if not logs:
        raise ValueError("calibrate needs at least one log")
    rate = float(np.median([log.rate_hz for log in logs]))
    report: list[str] = []
    notes: list[str] = []
    filt: dict[str, float] = {}

    # -- timing -----------------------------------------------------------------------------
    stamp_j = []
    for log in logs:
        dt = np.diff(log.t_ns) * 1e-9
        period = float(np.median(dt))
        jitter = float(np.std(dt[dt < 3 * period]))
        gaps = int(np.count_nonzero(dt > 3 * period))
        sj = stamp_jitter(log.t_ns)
        stamp_j.append(sj)
        report.append(
            f"timing {log.name}: {1 / period:.2f} Hz, period jitter {1e3 * jitter:.3g} ms "
            f"({100 * jitter / period:.1f} % of a period), {gaps} gap(s) over 3 periods"
            + (f", stamps jittered by {1e3 * sj:.3g} ms about an even sampling" if sj > 0 else "")
            + (f", {len(log.repairs)} repair(s)" if log.repairs else "")
        )
    if max(stamp_j) > 0.0:
        from esekf.config import FilterConfig

        j = float(np.sqrt(np.mean(np.square(stamp_j))))
        filt["gyr_rate_noise"] = float(np.hypot(FilterConfig().gyr_rate_noise, j * np.sqrt(rate)))

    # -- rest: gyro bias and noise ------------------------------------------------------------
    rests = [find_rest(log) for log in logs]
    rest_s = sum((e - s) / log.rate_hz for log, rr in zip(logs, rests, strict=True) for s, e in rr)
    noise = _rest_noise(logs, rests)
    bias = np.full(3, np.nan)
    if noise is None:
        notes.append("no rest found (2 s or more with the sensor still): gyro bias and noise not measured")
    else:
        bias = noise["bias"]
        gyr_density = float(np.mean(noise["gyr_std"])) / np.sqrt(rate)
        acc_density = float(np.mean(noise["acc_std"])) / np.sqrt(rate)
        filt["gyr_noise"] = gyr_density
        filt["zru_noise"] = float(np.mean(noise["gyr_std"]))
        report.append(
            f"rest: {rest_s:.1f} s in {sum(map(len, rests))} stretch(es); gyro bias "
            f"{np.array2string(bias, precision=5)} rad/s; gyro noise {gyr_density:.3g} rad/s/sqrt(Hz), "
            f"accelerometer noise {acc_density:.3g} m/s^2/sqrt(Hz)"
        )
        longest = max(((e - s) / log.rate_hz, log, s, e) for log, rr in zip(logs, rests, strict=True)
                      for s, e in rr)
        if longest[0] >= 60.0:
            from esekf.allan import analyse

            _, log, s, e = longest
            t0 = float((log.t_ns[s] - log.t_ns[0]) * 1e-9)
            res = analyse(log, t0, longest[0], check_static=False)
            allan_cfg = res.config()
            filt["gyr_noise"] = allan_cfg.gyr_noise
            filt["gyr_bias_rw"] = allan_cfg.gyr_bias_rw
            filt["zru_noise"] = allan_cfg.zru_noise
            report.append(f"Allan deviation over the longest rest ({longest[0]:.0f} s): "
                          f"gyr_noise {allan_cfg.gyr_noise:.3g}, gyr_bias_rw {allan_cfg.gyr_bias_rw:.3g}")
        else:
            notes.append(f"the longest rest is {longest[0]:.0f} s: a minute or more would also give the "
                         "bias random walk (Allan deviation)")

    # -- magnetometer ---------------------------------------------------------------------------
    mag_fit = None
    hard, soft = np.zeros(3), np.eye(3)
    with_mag = [log for log in logs if log.has_mag]
    if not with_mag:
        notes.append("no magnetometer in the log(s)")
    else:
        m = np.vstack([log.mag_b[log.mag_new] for log in with_mag])
        mag_fit = fit_magnetometer(m)
        if mag_fit.kind == "none":
            notes.append(f"magnetometer not calibrated: {mag_fit.note}")
        else:
            hard, soft = mag_fit.hard_iron, mag_fit.soft_iron
            raw = float(np.median(np.linalg.norm(m, axis=1)))
            report.append(
                f"magnetometer ({mag_fit.kind} fit, {mag_fit.used} samples, directions reach "
                f"{100 * mag_fit.coverage:.0f} % of the sphere): hard iron "
                f"{np.array2string(hard, precision=4)} ({100 * np.linalg.norm(hard) / mag_fit.radius:.0f} % "
                f"of the field), field norm {mag_fit.radius:.4g} (raw median {raw:.4g}), "
                f"norm residual {100 * mag_fit.residual:.1f} %"
            )
            if mag_fit.note:
                notes.append(f"magnetometer: {mag_fit.note}")

    sensor = SensorCalibration(mag_hard_iron=tuple(hard), mag_soft_iron=tuple(map(tuple, soft)))

    # -- the magnetometer's lag, on the calibrated field -----------------------------------------
    if with_mag:
        from esekf.mag_delay import estimate_mag_delay

        est = []
        for log in with_mag:
            try:
                d = estimate_mag_delay(_most_turning(sensor.apply(log), LAG_SAMPLES))
            except ValueError as e:
                notes.append(f"magnetometer lag not measured on {log.name}: {e}")
                continue
            if d.contrast > 1.1 and abs(d.samples) >= 0.5:
                est.append((d.seconds, d.used_s))
            else:
                report.append(f"magnetometer lag on {log.name}: not told apart from 0 "
                              f"({1e3 * d.seconds:.1f} ms, contrast {d.contrast:.2f})")
        if est:
            s = sum(w for _, w in est)
            filt["mag_delay"] = float(sum(v * w for v, w in est) / s)
            report.append(f"magnetometer lag: {1e3 * filt['mag_delay']:.1f} ms")
    return Calibration(sensor, filt, tuple(float(b) for b in bias), tuple(report), mag_fit, rest_s,
                       tuple(notes))
