"""What a run amounts to: rejection counts, final bias, errors against ground truth, and the
short text ``esekf replay`` prints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from esekf.aid_summary import AidSummary, aid_line, summarize_aids
from esekf.field_heading import FieldHeading, field_heading
from esekf.log import ImuLog
from esekf.metrics import Scores, score
from esekf.results import Results

__all__ = ["BAD_FLAGS", "RunSummary", "evaluate_run", "format_summary", "rejection_counts", "summarize"]

# Flags that mark a sample the filter could not use as it came.
BAD_FLAGS = ("gyr_bad", "gyr_sat", "acc_bad", "mag_bad", "dt_bad")


def is_six_d(log: ImuLog, results: Results) -> bool:
    """True when the run had no heading reference (6D), as BROAD scores such filters."""
    return not (results.config.use_mag and log.has_mag)


def evaluate_run(log: ImuLog, results: Results) -> Scores | None:
    """BROAD errors of the run over the log's score mask where ground truth is valid.

    None when the log has no ground truth, or no valid ground truth inside its mask.
    6D runs have one constant heading offset removed first (see :func:`esekf.metrics.score`).
    """
    if log.truth is None:
        return None
    q_gt = log.truth_at_samples()
    try:
        return score(results.q_wb, q_gt, log.score_mask, six_d=is_six_d(log, results))
    except ValueError:
        return None


def rejection_counts(results: Results) -> dict[str, int]:
    """Samples whose accelerometer or magnetometer update was refused or forced, and bad samples."""
    c = results.counts()
    bad = np.zeros(len(results), bool)
    for name in BAD_FLAGS:
        bad |= results.flag(name)
    return {
        "acc_gated": c["acc_gated"],
        "acc_forced": c["acc_forced"],
        "mag_gated": c["mag_gated"],
        "mag_disturbed": c["mag_disturbed"],
        "mag_forced": c["mag_forced"],
        "forced": c["acc_forced"] + c["mag_forced"],
        "bad_samples": int(np.count_nonzero(bad)),
        "rest": c["rest"],
    }


@dataclass(frozen=True)
class RunSummary:
    """The figures of one run, for printing and for JSON."""

    log: str
    samples: int
    duration_s: float
    rate_hz: float
    six_d: bool
    rejections: dict[str, int]
    bias_dps: tuple[float, float, float]
    bias_sigma_dps: tuple[float, float, float]
    scores: Scores | None
    filter_s: float
    notices: tuple[str, ...] = ()
    aids: tuple[AidSummary, ...] = ()  # one per aiding stream of the run
    field_heading: FieldHeading | None = None  # 9D runs with ground truth
    # final hard-iron offset and its sigma (the magnetometer's unit, body axes): runs with
    # the offset's states (FilterConfig.mag_offset_sigma > 0) only
    mag_offset: tuple[float, float, float] | None = None
    mag_offset_sigma: tuple[float, float, float] | None = None
    # the online hard-iron fit (FilterConfig.mag_iron_tau > 0, 9D): True with the offset it
    # last applied in mag_offset / mag_offset_sigma and the time it was first applied (s into
    # the log; None: never applied)
    mag_iron: bool = False
    mag_iron_since_s: float | None = None
    # final gyro scale-factor error and its sigma (fractions, body axes): runs with the
    # scale's states (FilterConfig.gyr_scale_sigma > 0) only
    gyr_scale: tuple[float, float, float] | None = None
    gyr_scale_sigma: tuple[float, float, float] | None = None

    def as_dict(self) -> dict:
        d = {
            "log": self.log,
            "samples": self.samples,
            "duration_s": self.duration_s,
            "rate_hz": self.rate_hz,
            "mode": "6D" if self.six_d else "9D",
            "rejections": dict(self.rejections),
            "final_bias_dps": list(self.bias_dps),
            "final_bias_sigma_dps": list(self.bias_sigma_dps),
            "filter_s": self.filter_s,
            "notices": list(self.notices),
            "aids": [a.as_dict() for a in self.aids],
            "field_heading": None if self.field_heading is None else self.field_heading.as_dict(),
            "final_mag_offset": None if self.mag_offset is None else list(self.mag_offset),
            "final_mag_offset_sigma": None if self.mag_offset_sigma is None else list(self.mag_offset_sigma),
            "mag_iron_since_s": self.mag_iron_since_s,
            "final_gyr_scale": None if self.gyr_scale is None else list(self.gyr_scale),
            "final_gyr_scale_sigma": None if self.gyr_scale_sigma is None else list(self.gyr_scale_sigma),
        }
        d["errors"] = None if self.scores is None else self.scores.as_dict()
        return d


def summarize(log: ImuLog, results: Results, scores: Scores | None = None) -> RunSummary:
    b = np.degrees(results.bias[-1])
    s = np.degrees(results.sigma[-1, 3:6])
    offset = sigma = since = None
    cfg = results.config
    nine_d = not is_six_d(log, results) and results.mag_offset is not None
    iron = nine_d and cfg.mag_offset_sigma <= 0 and cfg.mag_iron_tau > 0
    if nine_d and cfg.mag_offset_sigma > 0:
        offset = tuple(float(v) for v in results.mag_offset[-1])
        sigma = tuple(float(v) for v in results.mag_offset_sigma[-1])
    applied = np.flatnonzero(results.flag("mag_iron")) if iron else ()
    if len(applied):
        offset = tuple(float(v) for v in results.mag_offset[applied[-1]])
        sigma = tuple(float(v) for v in results.mag_offset_sigma[applied[-1]])
        since = float(results.t_s[applied[0]])
    return RunSummary(
        log=str(log.source or log.name),
        samples=len(log),
        duration_s=log.duration_s,
        rate_hz=log.rate_hz,
        six_d=is_six_d(log, results),
        rejections=rejection_counts(results),
        bias_dps=(float(b[0]), float(b[1]), float(b[2])),
        bias_sigma_dps=(float(s[0]), float(s[1]), float(s[2])),
        scores=scores,
        filter_s=results.elapsed_s,
        notices=tuple(log.notices),
        aids=summarize_aids(results),
        field_heading=None if is_six_d(log, results) else field_heading(log),
        mag_offset=offset,
        mag_offset_sigma=sigma,
        mag_iron=iron,
        mag_iron_since_s=since,
        gyr_scale=_triple(results.gyr_scale),
        gyr_scale_sigma=_triple(results.gyr_scale_sigma),
    )


def _per_axis(
    v: tuple[float, float, float], sg: tuple[float, float, float], scale: float = 1.0,
    fv: str = "+.3g", fs: str = ".2g",
) -> str:
    """'x v ± s, y v ± s, z v ± s', each times scale."""
    return ", ".join(
        f"{a} {scale * x:{fv}} ± {scale * e:{fs}}" for a, x, e in zip("xyz", v, sg, strict=True)
    )


def _triple(v: np.ndarray | None) -> tuple[float, float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


def format_summary(log: ImuLog, results: Results, summary: RunSummary, outputs: list[str]) -> str:
    """The few lines ``esekf replay`` prints."""
    cfg = results.config
    r = summary.rejections
    lines = [
        f"log        {summary.log}" + (f" (topic {log.topic})" if log.topic else ""),
        f"samples    {summary.samples} over {summary.duration_s:.2f} s at {summary.rate_hz:.2f} Hz"
        + ("" if not log.has_mag else f", magnetometer {int(np.count_nonzero(log.mag_new))}")
        + ("" if log.truth is None else f", ground truth {int(np.count_nonzero(log.truth.valid))}"),
        *(f"notice     {n}" for n in log.notices),
        *(f"note       {n}" for n in log.remarks),
        f"filter     {'6D' if summary.six_d else '9D'}, {cfg.convention}/{cfg.error} error, "
        + (f"smoothed ({results.meta['smoothed']}), " if "smoothed" in results.meta else "")
        + f"{summary.filter_s:.3f} s",
        f"rejected   acc gated {r['acc_gated']}, mag gated {r['mag_gated']}, "
        f"mag disturbed {r['mag_disturbed']}, forced {r['forced']}, bad samples {r['bad_samples']}"
        f"  (rest: {r['rest']} samples)",
        "bias       "
        + ", ".join(
            f"{a} {v:+.4f} ± {sg:.4f}"
            for a, v, sg in zip("xyz", summary.bias_dps, summary.bias_sigma_dps, strict=True)
        )
        + " deg/s (final, 1 sigma)",
    ]
    if summary.mag_iron and summary.mag_iron_since_s is None:
        lines.append("mag iron   no hard-iron offset applied (the motion showed none for sure)")
    elif summary.mag_iron and summary.mag_offset is not None and summary.mag_offset_sigma is not None:
        lines.append(
            "mag iron   "
            + _per_axis(summary.mag_offset, summary.mag_offset_sigma)
            + " (last applied, 1 sigma; the magnetometer's unit), "
            + f"applied from {summary.mag_iron_since_s:.1f} s"
        )
    elif summary.mag_offset is not None and summary.mag_offset_sigma is not None:
        lines.append(
            "mag offset "
            + _per_axis(summary.mag_offset, summary.mag_offset_sigma)
            + " (final, 1 sigma; the magnetometer's unit)"
        )
    if summary.gyr_scale is not None and summary.gyr_scale_sigma is not None:
        lines.append(
            "gyr scale  "
            + _per_axis(summary.gyr_scale, summary.gyr_scale_sigma, 100.0, "+.3f", ".3f")
            + " % (final scale-factor error, 1 sigma)"
        )
    lines += [aid_line(a) for a in summary.aids]
    sc = summary.scores
    if sc is not None:
        extra = f"; heading offset {sc.heading_offset_deg:+.2f} deg removed" if summary.six_d else ""
        lines.append(
            f"errors     total {sc.total:.3f}, heading {sc.heading:.3f}, "
            f"inclination {sc.inclination:.3f} deg (RMSE over {sc.n} scored samples{extra})"
        )
    elif log.truth is not None:
        lines.append("errors     none: no valid ground truth inside the score mask")
    fh = summary.field_heading
    if fh is not None and sc is not None:
        lines.append(
            f"field      heading of the measured field vs the reference's north: median {fh.median_deg:+.2f}"
            f" deg (10-90 %: {fh.p10_deg:+.2f} to {fh.p90_deg:+.2f}): a heading that follows it errs so"
        )
    for out in outputs:
        lines.append(f"wrote      {out}")
    return "\n".join(lines)
