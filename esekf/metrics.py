"""Orientation errors against ground truth, as the BROAD benchmark defines them.

Laidig et al., "BROAD - A Benchmark for Robust Inertial Orientation Estimation", Data
6(7):72, 2021: the error quaternion in the reference frame q_err = q_est (x) conj(q_gt);
total error 2 acos|w|, heading error 2 atan|z / w|, inclination error 2 acos sqrt(w^2 + z^2)
(of q_err = [w, x, y, z], z up); the RMSE over samples with movement and valid ground
truth; a group's figure is the plain mean of its trials' RMSEs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import quatlib

__all__ = ["Scores", "error_angles_deg", "heading_offset", "score"]

BLOCK = 1 << 16  # rows scored at a time


@dataclass(frozen=True)
class Scores:
    """RMSE in degrees over the scored samples."""

    total: float
    heading: float
    inclination: float
    n: int
    heading_offset_deg: float = 0.0  # removed before scoring (6D), else 0

    def as_dict(self) -> dict[str, float]:
        return {
            "total_deg": self.total,
            "heading_deg": self.heading,
            "inclination_deg": self.inclination,
            "samples": self.n,
            "heading_offset_deg": self.heading_offset_deg,
        }


def error_angles_deg(q_est: np.ndarray, q_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample total, heading and inclination error (degrees), BROAD's definitions.

    Rows where either quaternion is NaN (ground truth lost) give NaN.
    """
    q_est = np.asarray(q_est, dtype=np.float64)
    q_gt = np.asarray(q_gt, dtype=np.float64)
    bad = ~(np.all(np.isfinite(q_est), axis=-1) & np.all(np.isfinite(q_gt), axis=-1))
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    e = quatlib.difference_left(np.where(bad[..., None], ident, q_est), np.where(bad[..., None], ident, q_gt))
    w = np.abs(e[..., 0])
    z = np.abs(e[..., 3])
    total = 2.0 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2.0 * np.arctan2(z, w)  # = 2 atan|z/w| for w >= 0, defined at w = 0
    incl = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))
    out = [np.where(bad, np.nan, np.degrees(a)) for a in (total, heading, incl)]
    return out[0], out[1], out[2]


def heading_difference(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The signed angle (rad, in [-pi, pi]) of the turn about the reference z axis in
    q (x) p^-1 (Hamilton q_wb, (..., 4)): how far the heading of q is from that of p, the
    twist of their left difference (either sign of each quaternion gives the same angle)."""
    e = quatlib.difference_left(q, p)
    e = np.where(e[..., :1] < 0, -e, e)
    return 2.0 * np.arctan2(e[..., 3], e[..., 0])


def _heading_sin_cos(q_est: np.ndarray, q_gt: np.ndarray) -> tuple[float, float]:
    """Sums of sin and cos of the signed heading errors (rotations about the reference z)."""
    psi = heading_difference(q_est, q_gt)
    return float(np.sum(np.sin(psi))), float(np.sum(np.cos(psi)))


def heading_offset(q_est: np.ndarray, q_gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """The constant rotation about the reference z axis (rad) best aligning q_est to q_gt.

    The circular mean of the signed heading errors over ``mask`` (default: all rows): for
    6D filters, whose heading is arbitrary, this one offset per trial is removed before
    scoring. A block of rows at a time, so a long log's temporaries stay a block's.
    """
    q_est = np.asarray(q_est, dtype=np.float64).reshape(-1, 4)
    q_gt = np.asarray(q_gt, dtype=np.float64).reshape(-1, 4)
    s = c = 0.0
    for i in range(0, q_est.shape[0], BLOCK):
        qe, qg = q_est[i : i + BLOCK], q_gt[i : i + BLOCK]
        if mask is not None:
            sel = mask[i : i + BLOCK]
            qe, qg = qe[sel], qg[sel]
        ds, dc = _heading_sin_cos(qe, qg)
        s, c = s + ds, c + dc
    return float(np.arctan2(s, c))


def score(
    q_est: np.ndarray, q_gt: np.ndarray, mask: np.ndarray | None = None, *, six_d: bool = False
) -> Scores:
    """RMSE of the BROAD errors over ``mask`` (default: all) where the ground truth is valid.

    six_d: first remove one constant heading offset (see :func:`heading_offset`).
    """
    q_est = np.asarray(q_est, dtype=np.float64)
    q_gt = np.asarray(q_gt, dtype=np.float64)
    if q_est.shape != q_gt.shape or q_est.ndim != 2 or q_est.shape[1] != 4:
        raise ValueError(f"q_est and q_gt must both be (N, 4), got {q_est.shape} and {q_gt.shape}")
    ok = np.all(np.isfinite(q_gt), axis=1) & np.all(np.isfinite(q_est), axis=1)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    n = int(np.count_nonzero(ok))
    if n == 0:
        raise ValueError("no samples to score (no valid ground truth inside the mask)")
    # A block of rows at a time: a long log's temporaries stay a block's, not the log's.
    offset = heading_offset(q_est, q_gt, ok) if six_d else 0.0
    sq = np.zeros(3)
    for i in range(0, ok.shape[0], BLOCK):
        sel = ok[i : i + BLOCK]
        qe, qg = q_est[i : i + BLOCK][sel], q_gt[i : i + BLOCK][sel]
        if six_d:
            qe = quatlib.boxplus_left(qe, np.array([0.0, 0.0, -offset]))
        for k, a in enumerate(error_angles_deg(qe, qg)):
            sq[k] += float(np.dot(a, a))
    tot, head, inc = np.sqrt(sq / n)
    return Scores(float(tot), float(head), float(inc), n, float(np.degrees(offset)))
