"""Allan deviation of a static IMU log, and the noise parameters read off it.

For rate samples w_k at rate f, with theta the running integral, the overlapping Allan
variance at tau = m / f is

    sigma^2(tau) = sum_k (theta_k+2m - 2 theta_k+m + theta_k)^2 / (2 tau^2 (N - 2m))

(IEEE Std 952-1997, annex C; El-Sheimy, Hou, Niu, IEEE TIM 57(1), 2008). On a log-log plot
white noise has slope -1/2 (sigma = N / sqrt(tau): N is the noise density, the angle random
walk), bias instability is the flat bottom (sigma_min = 0.664 B), and a rate random walk
has slope +1/2 (sigma = K sqrt(tau / 3)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from esekf.config import FilterConfig

__all__ = ["SPAN_PER_TAU", "AllanResult", "NoiseFit", "allan_deviation", "analyse", "fit_noise"]

# A figure read at tau needs a span of about this many taus to be trusted (see
# AllanResult.short_span_figures).
SPAN_PER_TAU = 9.0


def allan_deviation(x: np.ndarray, rate_hz: float, n_taus: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of each column of x (N, C): (taus (T,), adev (T, C))."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    if n < 10:
        raise ValueError(f"Allan deviation needs at least 10 samples, got {n}")
    theta = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0) / rate_hz])
    m_max = (n - 1) // 2
    ms = np.unique(np.round(np.logspace(0, np.log10(m_max), n_taus)).astype(np.int64))
    ms = ms[ms >= 1]
    taus = ms / rate_hz
    adev = np.empty((ms.size, x.shape[1]))
    for i, m in enumerate(ms):
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: -2 * m]
        adev[i] = np.sqrt(np.sum(d * d, axis=0) / (2.0 * taus[i] ** 2 * d.shape[0]))
    return taus, adev


@dataclass(frozen=True)
class NoiseFit:
    """Noise terms of one sensor axis (units of the signal: rad/s or m/s^2)."""

    density: float  # N: white noise density, unit/sqrt(Hz) (= angle / velocity random walk)
    bias_instability: float  # B: unit, from the curve's minimum (0 if it has none)
    bias_instability_tau: float  # s, where the minimum is
    random_walk: float  # K: unit/s/sqrt(Hz) (rate / acceleration random walk); nan if not seen
    random_walk_tau: float = float("nan")  # s, the middle (geometric) of the taus K is read from


def fit_noise(taus: np.ndarray, adev: np.ndarray) -> NoiseFit:
    """N from the slope -1/2 part, B from the minimum, K from a slope +1/2 part if present."""
    lt, la = np.log(taus), np.log(adev)
    slope = np.gradient(la, lt)
    # white noise: the short-tau points whose slope is near -1/2
    white = np.abs(slope + 0.5) < 0.15
    cand = np.flatnonzero(white)
    if cand.size:
        use = cand[: max(1, cand.size // 2 + 1)]
        density = float(np.exp(np.median(la[use] + 0.5 * lt[use])))
    else:
        density = float(adev[0] * np.sqrt(taus[0]))
    i_min = int(np.argmin(adev))
    inner = 0 < i_min < adev.size - 1
    b = float(adev[i_min] / 0.664) if inner else 0.0
    rrw = np.flatnonzero((np.abs(slope - 0.5) < 0.2) & (np.arange(adev.size) > i_min))
    k = float(np.exp(np.median(la[rrw] - 0.5 * lt[rrw] + 0.5 * np.log(3.0)))) if rrw.size else float("nan")
    k_tau = float(np.exp(np.median(lt[rrw]))) if rrw.size else float("nan")
    return NoiseFit(density, b, float(taus[i_min]) if inner else float("nan"), k, k_tau)


@dataclass(frozen=True)
class AllanResult:
    rate_hz: float
    duration_s: float
    taus: np.ndarray
    gyr_adev: np.ndarray  # (T, 3) rad/s
    acc_adev: np.ndarray  # (T, 3) m/s^2
    gyr: tuple[NoiseFit, NoiseFit, NoiseFit]
    acc: tuple[NoiseFit, NoiseFit, NoiseFit]

    def config(self, base: FilterConfig | None = None) -> FilterConfig:
        """The filter's gyro noise parameters from the fit (mean over the axes).

        gyr_noise is the density N; gyr_bias_rw the rate random walk K when the log is long
        enough to show it, else B / sqrt(tau_B) (a bias that wanders by about B over the
        correlation time tau_B); zru_noise the per-sample gyro std N sqrt(rate). The
        accelerometer's figures are reported but do not replace acc_noise: that one must
        also cover the linear acceleration of real motion, which a static log cannot show.
        """
        base = base or FilterConfig()
        n = float(np.mean([f.density for f in self.gyr]))
        ks = [f.random_walk for f in self.gyr if np.isfinite(f.random_walk)]
        if ks:
            k = float(np.mean(ks))
        else:
            bs = [(f.bias_instability, f.bias_instability_tau) for f in self.gyr if f.bias_instability > 0]
            k = float(np.mean([b / np.sqrt(t) for b, t in bs])) if bs else base.gyr_bias_rw
        return base.with_overrides(gyr_noise=n, gyr_bias_rw=k, zru_noise=n * np.sqrt(self.rate_hz))

    def short_span_figures(self, clusters: float = SPAN_PER_TAU) -> list[str]:
        """The figures read at a tau longer than the span / ``clusters``.

        At tau the span holds only span / tau independent stretches, and the deviation's
        relative uncertainty is about 1 / sqrt(2 (span / tau - 1)): some 25 % with 9, more
        beyond. The white-noise density is read at the shortest taus and is never listed.
        """
        limit = self.duration_s / clusters
        out = []
        for name, fits in (("gyro", self.gyr), ("accel", self.acc)):
            for axis, f in zip("xyz", fits, strict=True):
                if f.bias_instability and f.bias_instability_tau > limit:
                    out.append(f"{name} {axis} bias instability (read at tau {f.bias_instability_tau:.3g} s)")
                if np.isfinite(f.random_walk) and f.random_walk_tau > limit:
                    out.append(f"{name} {axis} random walk (read at tau {f.random_walk_tau:.3g} s)")
        return out

    def report(self) -> str:
        lines = [f"Allan deviation of {self.duration_s:.1f} s at {self.rate_hz:.2f} Hz"]
        for name, fits, unit, runit in (
            ("gyro", self.gyr, "rad/s", "rad/s^2"),
            ("accel", self.acc, "m/s^2", "m/s^3"),
        ):
            for axis, f in zip("xyz", fits, strict=True):
                b = (
                    f"{f.bias_instability:.3g} {unit} at {f.bias_instability_tau:.3g} s"
                    if f.bias_instability
                    else "not seen"
                )
                k = f"{f.random_walk:.3g} {runit}/sqrt(Hz)" if np.isfinite(f.random_walk) else "not seen"
                lines.append(
                    f"  {name} {axis}: density {f.density:.3g} {unit}/sqrt(Hz), bias instability {b}, "
                    f"random walk {k}"
                )
        return "\n".join(lines)


def analyse(
    log, start_s: float = 0.0, duration_s: float | None = None, *, check_static: bool = True
) -> AllanResult:
    """Allan deviation of the gyro and accelerometer over [start, start + duration) of a log."""
    t = log.t_s
    sel = t >= start_s
    if duration_s is not None:
        sel &= t < start_s + duration_s
    idx = np.flatnonzero(sel)
    if idx.size < 100:
        raise ValueError(
            f"{log.source or log.name}: only {idx.size} samples in the chosen span; need at least 100"
        )
    g, a = log.gyr_b[idx], log.acc_b[idx]
    if check_static:
        spread = float(np.max(np.abs(np.linalg.norm(a, axis=1) - np.median(np.linalg.norm(a, axis=1)))))
        rate = float(np.max(np.linalg.norm(g - np.median(g, axis=0), axis=1)))
        if spread > 2.0 or rate > 0.5:
            raise ValueError(
                f"{log.source or log.name}: the span is not static (|a| varies by {spread:.2f} m/s^2, "
                f"the gyro by {rate:.2f} rad/s); an Allan analysis needs a log at rest "
                "(choose --start/--duration)"
            )
    rate_hz = log.rate_hz
    taus, gad = allan_deviation(g, rate_hz)
    _, aad = allan_deviation(a, rate_hz)
    return AllanResult(
        rate_hz=rate_hz,
        duration_s=float(idx.size / rate_hz),
        taus=taus,
        gyr_adev=gad,
        acc_adev=aad,
        gyr=tuple(fit_noise(taus, gad[:, i]) for i in range(3)),
        acc=tuple(fit_noise(taus, aad[:, i]) for i in range(3)),
    )


def plot(result: AllanResult, path) -> None:
    """Log-log Allan deviation of both sensors with the fitted white-noise lines (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, adev, fits, unit in (
        (axes[0], result.gyr_adev, result.gyr, "rad/s"),
        (axes[1], result.acc_adev, result.acc, "m/s^2"),
    ):
        for i, (axis, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
            ax.loglog(result.taus, adev[:, i], color=color, label=f"{axis}")
            ax.loglog(result.taus, fits[i].density / np.sqrt(result.taus), ":", color=color, lw=1)
        ax.set_xlabel("tau (s)")
        ax.set_ylabel(f"Allan deviation ({unit})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="axis (dotted: N / sqrt(tau))")
    axes[0].set_title("gyroscope")
    axes[1].set_title("accelerometer")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
