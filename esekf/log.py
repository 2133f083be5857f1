"""The in-memory IMU log: what every reader returns and the filter consumes.

Conventions, fixed here for the whole package:

- ``t_ns``: int64 nanoseconds, strictly increasing (any epoch).
- ``gyr_b``: angular rate in rad/s, ``acc_b``: specific force in m/s^2 (+g up at rest),
  ``mag_b``: magnetic field in microtesla; all in the sensor (body) frame ``b``.
- ``mag_new``: True where a fresh magnetometer sample arrived at (or just before) this
  IMU sample; the rows in between repeat the last sample and are not used for updates.
- Ground truth: Hamilton, scalar first ``[w, x, y, z]``, sensor-to-reference
  (``v_ref = q (x) v_b (x) q*``), with its own timestamps.
- ``aids``: any number of aiding streams (:class:`esekf.aid.AidStream`: an absolute
  attitude or heading from another source), each at its own rate on the log's clock;
  the readers fill them when asked (``ReadOptions.aid_topics``).

Construction validates everything (shapes, finiteness, time order, gaps, units) and
raises :class:`esekf.errors.LogError` naming the file, topic and sample index. Repairs
(dropping bad samples) happen only in :func:`make_log` when asked, and are recorded.
``notices`` are what a reader could read but must not pass over in silence (an unfinished
recording, indexes that disagree with the data, counts that do not match), ``remarks``
what it decided for the user (ground truth left out, the magnetometer's unit assumed):
every command prints both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from esekf.aid import AidStream
from esekf.errors import LogError, Repair
from esekf.validate import (
    LogPolicy,
    check_finite,
    check_timing,
    check_units,
    find_bad_samples,
    find_bad_stamps,
    row_norms,
)

__all__ = ["GroundTruth", "ImuLog", "LogPolicy", "make_log"]


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Reference orientations: Hamilton, wxyz, sensor-to-reference, own timestamps.

    Rows may be NaN where the reference system lost the body (BROAD's optical data
    does); scoring skips them.
    """

    t_ns: np.ndarray
    q_rb_wxyz: np.ndarray
    frame_id: str = "reference"

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        q = np.asarray(self.q_rb_wxyz, dtype=np.float64)
        if t.ndim != 1 or t.dtype.kind not in "iu":
            raise LogError(f"ground-truth timestamps must be a 1-D integer array, got {t.dtype} {t.shape}")
        if q.shape != (t.shape[0], 4):
            raise LogError(f"ground-truth quaternions must have shape ({t.shape[0]}, 4), got {q.shape}")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0)) + 1
            raise LogError("ground-truth timestamps are not strictly increasing", index=k)
        # Nothing here copies more than the normalised result: a long reference costs that.
        valid = np.all(np.isfinite(q), axis=1)
        norms = row_norms(q)
        off = valid & (np.abs(norms - 1.0) > 1e-3)
        if off.any():
            k = int(np.argmax(off))
            raise LogError(f"ground-truth quaternion is not unit (norm {norms[valid].max():.6g})", index=k)
        object.__setattr__(self, "t_ns", t.astype(np.int64, copy=False))
        # Normalise away the storage rounding so metrics compare like with like.
        qn = q.copy()
        np.divide(qn, norms[:, None], out=qn, where=valid[:, None])
        object.__setattr__(self, "q_rb_wxyz", qn)

    @property
    def valid(self) -> np.ndarray:
        """True where the reference orientation is known."""
        return np.all(np.isfinite(self.q_rb_wxyz), axis=1)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True, eq=False)
class ImuLog:
    """One IMU recording, validated on construction (see the module docstring)."""

    t_ns: np.ndarray
    gyr_b: np.ndarray
    acc_b: np.ndarray
    mag_b: np.ndarray | None = None
    mag_new: np.ndarray | None = None
    truth: GroundTruth | None = None
    score_mask: np.ndarray | None = None
    frame_id: str = "imu"
    name: str = "log"
    source: str | None = None
    topic: str | None = None
    provenance: dict[str, str] = field(default_factory=dict)
    repairs: tuple[Repair, ...] = ()
    # What the file holds otherwise than it says (an unfinished recording, indexes or counts
    # that disagree with the data): read anyway, never in silence (one line each).
    notices: tuple[str, ...] = ()
    # What the reader decided that the user should hear: the ground truth left out, the
    # magnetometer's unit assumed (one line each).
    remarks: tuple[str, ...] = ()
    policy: LogPolicy = field(default_factory=LogPolicy)
    aids: tuple[AidStream, ...] = ()

    def __post_init__(self) -> None:
        where = {"path": self.source, "topic": self.topic}
        aids = tuple(self.aids)
        names = [a.name for a in aids]
        if any(not isinstance(a, AidStream) for a in aids) or len(set(names)) != len(names):
            raise LogError("aids must be AidStreams with distinct names", **where)
        object.__setattr__(self, "aids", aids)
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or t.dtype.kind not in "iu":
            raise LogError(f"timestamps must be a 1-D integer (ns) array, got {t.dtype} {t.shape}", **where)
        n = t.shape[0]
        if n < 2:
            raise LogError(f"the log holds {n} IMU sample(s); at least 2 are needed", **where)
        t = t.astype(np.int64, copy=False)
        arrays = {}
        for name in ("gyr_b", "acc_b", "mag_b"):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=np.float64)
            if a.shape != (n, 3):
                raise LogError(f"{name} must have shape ({n}, 3), got {a.shape}", **where)
            arrays[name] = np.ascontiguousarray(a)
        mag_new = self.mag_new
        if arrays.get("mag_b") is not None:
            mag_new = np.ones(n, bool) if mag_new is None else np.asarray(mag_new, dtype=bool)
            if mag_new.shape != (n,):
                raise LogError(f"mag_new must have shape ({n},), got {mag_new.shape}", **where)
        elif mag_new is not None:
            raise LogError("mag_new given without mag_b", **where)
        mask = self.score_mask
        if mask is not None:
            mask = np.asarray(mask).astype(bool).reshape(-1)
            if mask.shape != (n,):
                raise LogError(f"score_mask must have shape ({n},), got {mask.shape}", **where)

        check_finite(arrays, mag_new, **where)
        check_timing(t, self.policy, **where)
        if self.policy.check_units:
            check_units(arrays["gyr_b"], arrays["acc_b"], arrays.get("mag_b"), mag_new, t, **where)

        object.__setattr__(self, "t_ns", t)
        truth = self.truth
        same = truth is not None and truth.t_ns.shape == t.shape and truth.t_ns is not t
        if same and np.array_equal(truth.t_ns, t):
            # Ground truth at the IMU's own stamps (simulations, BROAD) shares them.
            object.__setattr__(truth, "t_ns", t)
        for name, a in arrays.items():
            object.__setattr__(self, name, a)
        object.__setattr__(self, "mag_new", mag_new)
        object.__setattr__(self, "score_mask", mask)

    # -- derived quantities -------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def has_mag(self) -> bool:
        return self.mag_b is not None

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since the first sample (float64; for display, not for bookkeeping)."""
        return (self.t_ns - self.t_ns[0]) * 1e-9

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) * 1e-9

    @property
    def rate_hz(self) -> float:
        """Nominal rate: the inverse of the median sample period."""
        return 1e9 / float(np.median(np.diff(self.t_ns)))

    def truth_at_samples(self, max_offset_ns: int | None = None) -> np.ndarray:
        """Ground truth per IMU sample, (N, 4) wxyz with NaN where unknown.

        When the ground truth shares the IMU's timestamps (BROAD, simulated logs) row k is
        ground-truth sample k exactly, as the BROAD benchmark scores it. Otherwise each IMU
        sample takes the slerp of the two ground-truth samples around it, and NaN where the
        nearest one is further than ``max_offset_ns`` (default: two IMU periods).
        """
        if self.truth is None:
            raise LogError("the log has no ground truth", path=self.source)
        gt = self.truth
        if len(gt) == len(self) and (gt.t_ns is self.t_ns or np.array_equal(gt.t_ns, self.t_ns)):
            # a read-only view, not a copy: a long log's scoring and plots need no second one
            q = gt.q_rb_wxyz.view()
            q.flags.writeable = False
            return q
        from esekf.truth import resample_truth

        if max_offset_ns is None:
            max_offset_ns = int(2 * np.median(np.diff(self.t_ns)))
        return resample_truth(gt.t_ns, gt.q_rb_wxyz, self.t_ns, max_offset_ns)

    def slice(self, start: int, stop: int) -> ImuLog:
        """Samples [start, stop) as a new log (ground truth cut to the same time span)."""
        sl = np.s_[start:stop]
        truth = self.truth
        if truth is not None:
            t0, t1 = self.t_ns[start], self.t_ns[stop - 1]
            keep = (truth.t_ns >= t0) & (truth.t_ns <= t1)
            truth = GroundTruth(truth.t_ns[keep], truth.q_rb_wxyz[keep], truth.frame_id)
        return ImuLog(
            t_ns=self.t_ns[sl],
            gyr_b=self.gyr_b[sl],
            acc_b=self.acc_b[sl],
            mag_b=None if self.mag_b is None else self.mag_b[sl],
            mag_new=None if self.mag_new is None else self.mag_new[sl],
            truth=truth,
            score_mask=None if self.score_mask is None else self.score_mask[sl],
            frame_id=self.frame_id,
            name=self.name,
            source=self.source,
            topic=self.topic,
            provenance=dict(self.provenance),
            repairs=self.repairs,
            notices=self.notices,
            remarks=self.remarks,
            policy=self.policy,
            aids=tuple(_aid_within(a, int(self.t_ns[start]), int(self.t_ns[stop - 1])) for a in self.aids),
        )

    def without_mag(self) -> ImuLog:
        """The same log with the magnetometer removed (for 6D runs)."""
        return ImuLog(
            t_ns=self.t_ns, gyr_b=self.gyr_b, acc_b=self.acc_b, truth=self.truth,
            score_mask=self.score_mask, frame_id=self.frame_id, name=self.name,
            source=self.source, topic=self.topic, provenance=dict(self.provenance),
            repairs=self.repairs, notices=self.notices, remarks=self.remarks, policy=self.policy,
            aids=self.aids,
        )


def _aid_within(a: AidStream, t0: int, t1: int) -> AidStream:
    """The samples of ``a`` in [t0, t1] (a stream with none left keeps none)."""
    keep = (a.t_ns >= t0) & (a.t_ns <= t1)
    return AidStream(
        name=a.name, kind=a.kind, t_ns=a.t_ns[keep],
        q_as_wxyz=None if a.q_as_wxyz is None else a.q_as_wxyz[keep],
        heading_rad=None if a.heading_rad is None else a.heading_rad[keep],
        frame_id=a.frame_id, source=a.source,
    )


def make_log(
    t_ns: np.ndarray,
    gyr_b: np.ndarray,
    acc_b: np.ndarray,
    mag_b: np.ndarray | None = None,
    *,
    mag_new: np.ndarray | None = None,
    repair: bool = False,
    policy: LogPolicy | None = None,
    **meta,
) -> ImuLog:
    """Build an :class:`ImuLog`, dropping bad samples first only when ``repair`` is True.

    Without ``repair`` a NaN/inf sample or a timestamp that repeats or goes backwards is an
    error naming the sample. With it, such samples are dropped and each drop is recorded
    in ``log.repairs`` (the caller should print them); gaps are then allowed and recorded.
    """
    policy = policy or LogPolicy()
    t = np.asarray(t_ns)
    gyr = np.asarray(gyr_b, dtype=np.float64)
    acc = np.asarray(acc_b, dtype=np.float64)
    mag = None if mag_b is None else np.asarray(mag_b, dtype=np.float64)
    repairs: list[Repair] = list(meta.pop("repairs", ()))
    if repair:
        bad = find_bad_samples(gyr, acc, mag, mag_new)
        if bad.any():
            idx = np.flatnonzero(bad)
            repairs.append(
                Repair(f"dropped {idx.size} sample(s) with NaN or inf values", tuple(idx[:100].tolist()))
            )
            keep = ~bad
            t, gyr, acc = t[keep], gyr[keep], acc[keep]
            mag = None if mag is None else mag[keep]
            mag_new = None if mag_new is None else np.asarray(mag_new)[keep]
            for k in ("score_mask",):
                if meta.get(k) is not None:
                    meta[k] = np.asarray(meta[k])[keep]
        bad_t = find_bad_stamps(np.asarray(t, dtype=np.int64))
        if bad_t.any():
            idx = np.flatnonzero(bad_t)
            what = f"dropped {idx.size} sample(s) whose timestamp repeats or goes backwards"
            repairs.append(Repair(what, tuple(idx[:100].tolist())))
            keep = ~bad_t
            t, gyr, acc = t[keep], gyr[keep], acc[keep]
            mag = None if mag is None else mag[keep]
            mag_new = None if mag_new is None else np.asarray(mag_new)[keep]
            if meta.get("score_mask") is not None:
                meta["score_mask"] = np.asarray(meta["score_mask"])[keep]
        if not policy.allow_gaps:
            from dataclasses import replace

            policy = replace(policy, allow_gaps=True)
            gaps = _count_gaps(np.asarray(t, dtype=np.int64), policy.max_gap_periods)
            if gaps:
                what = f"kept {gaps} gap(s) longer than {policy.max_gap_periods:g} nominal periods"
                repairs.append(Repair(what))
    return ImuLog(
        t_ns=t, gyr_b=gyr, acc_b=acc, mag_b=mag, mag_new=mag_new,
        repairs=tuple(repairs), policy=policy, **meta,
    )


def _count_gaps(t: np.ndarray, max_periods: float) -> int:
    if t.size < 3:
        return 0
    dt = np.diff(t)
    return int(np.count_nonzero(dt > max_periods * np.median(dt)))
