"""An aiding stream as read, with its configuration, to the arrays the kernel consumes.

:func:`prepare` puts the stream on the IMU's clock (its ``time_offset_s``), ties each
measurement to the nearest IMU sample, drops the measurements outside the log (and says
so), and turns the aid's sensor orientation into the IMU body's: ``q_ab = q_as (x) q_sb``
(:class:`esekf.aid_config.AidConfig`). A heading stream becomes the rotation about the
vertical by its heading, flagged heading-only, as is any stream configured so.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import numpy as np

import quatlib
from esekf.aid import AidArrays, AidStream
from esekf.aid_config import AidConfig, AidSettings
from esekf.errors import LogError

if TYPE_CHECKING:
    from esekf.log import ImuLog

__all__ = ["nearest_sample", "prepare", "prepare_log"]


def nearest_sample(t_ns: np.ndarray, t_imu_ns: np.ndarray) -> np.ndarray:
    """Index of the IMU sample nearest each time (ties to the earlier one)."""
    t_imu = np.asarray(t_imu_ns, np.int64)
    right = np.clip(np.searchsorted(t_imu, t_ns, side="left"), 0, t_imu.size - 1)
    left = np.maximum(right - 1, 0)
    take_left = np.abs(t_ns - t_imu[left]) <= np.abs(t_imu[right] - t_ns)
    return np.where(take_left, left, right).astype(np.int64)


def prepare(
    stream: AidStream,
    cfg: AidConfig,
    t_imu_ns: np.ndarray,
    remarks: list[str] | None = None,
) -> AidArrays:
    """The stream's :class:`AidArrays` for a log with sample times ``t_imu_ns``.

    A measurement is inside the log when its shifted time lies within half a (median)
    sample period of the first and last IMU samples; the others are dropped, with a line
    in ``remarks``. None inside the log is an error naming the two time spans.
    """
    t_imu = np.asarray(t_imu_ns, np.int64)
    if t_imu.size == 0:
        raise ValueError("the log has no samples")
    t = stream.t_ns + round(cfg.time_offset_s * 1e9)
    half = int(np.median(np.diff(t_imu)) // 2) if t_imu.size > 1 else 0
    inside = (t >= t_imu[0] - half) & (t <= t_imu[-1] + half)
    n_before = int(np.count_nonzero(t < t_imu[0] - half))
    n_after = int(np.count_nonzero(t > t_imu[-1] + half))
    if not inside.any():
        raise LogError(
            f"no aiding sample lies within the log: the aid spans {t[0]} .. {t[-1]} ns "
            f"(time offset {cfg.time_offset_s:g} s applied), the IMU {t_imu[0]} .. {t_imu[-1]} ns",
            path=stream.source, topic=stream.name,
            hint="the two use different clocks? try --stamp log, or set time_offset_s in [aid]",
        )
    if (n_before or n_after) and remarks is not None:
        remarks.append(
            f"aiding stream {stream.name}: {n_before + n_after} of {len(stream)} samples lie outside the "
            f"log ({n_before} before its start, {n_after} after its end) and are not used"
        )
    t = t[inside]
    if stream.kind == "orientation":
        assert stream.q_as_wxyz is not None
        q_as = stream.q_as_wxyz[inside]
    elif stream.kind == "heading":
        assert stream.heading_rad is not None
        h = stream.heading_rad[inside] / 2
        q_as = np.column_stack([np.cos(h), np.zeros_like(h), np.zeros_like(h), np.sin(h)])
    else:
        raise ValueError(f"aiding stream {stream.name}: unknown kind {stream.kind!r}")
    q_ab = quatlib.normalize(quatlib.product(q_as, np.asarray(cfg.q_sb_wxyz, np.float64)))
    return AidArrays(
        name=stream.name,
        idx=nearest_sample(t, t_imu),
        q_wb_wxyz=np.ascontiguousarray(q_ab, dtype=np.float64),
        heading_only=cfg.heading_only or stream.kind == "heading",
        noise_rad=math.radians(cfg.noise_deg),
        gate=cfg.gate,
        gate_timeout_s=cfg.gate_timeout_s,
        align_heading=cfg.align_heading,
    )


def prepare_log(
    log: ImuLog, settings: AidSettings | None = None, remarks: list[str] | None = None
) -> list[AidArrays]:
    """Every aiding stream of ``log`` (``ImuLog.aids``) prepared with ``settings`` (default:
    :class:`AidConfig`'s defaults). The lines on samples outside the log go to ``remarks``,
    or, without it, to :func:`warnings.warn`: they are never dropped in silence."""
    settings = settings or AidSettings()
    said: list[str] = [] if remarks is None else remarks
    prepared = [prepare(s, settings.for_stream(s.name), log.t_ns, said) for s in log.aids]
    if remarks is None:
        for r in said:
            warnings.warn(r, stacklevel=2)
    return prepared

