"""A filter run as a Rerun recording: the entity tree, the blueprint, and the sinks.

Entity tree (units in the names of the views; every time series is on the timeline
``sensor_time``, the log's own int64 nanosecond stamps):

- ``/world``: reference frame (z up). ``/world/estimate/sensor`` and ``/world/truth/sensor``
  carry the attitude (Transform3D quaternions, one per sample) of a sensor box with its axes;
  the two anchors are side by side (estimate at x = -0.6, ground truth at x = +0.6).
- ``/attitude/{roll,pitch,yaw}/{estimate,truth}``: Euler angles in degrees, the intrinsic
  z-y'-x'' sequence (yaw, then pitch, then roll) of the sensor-to-reference orientation;
  yaw in [-180, 180), NaN on the sample after each wrap (so the line breaks there).
- ``/error``: BROAD's total, heading and inclination error (three scalars per row), degrees
  (6D runs: after removing the constant heading offset, as BROAD scores them).
- Truth-based series (truth angles, errors) have a row per sample, NaN where the ground
  truth is unknown; the truth transform has rows only where it is known.
- ``/bias``: gyro bias x, y, z, then bias + 3 sigma and bias - 3 sigma per axis (nine
  scalars per row), deg/s.
- ``/mag/offset``: with the magnetometer offset's states, its estimate x, y, z and the
  +- 3 sigma bands, as ``/bias`` (the magnetometer's unit); with the online hard-iron fit,
  the offset it applies (zero while it applies none).
- ``/acc/innov`` (deg, 2 tangent-plane components), ``/acc/nis`` and ``/acc/gate``;
  ``/mag/innov`` (heading residual, deg), ``/mag/nis``, ``/mag/gate``: only on the samples
  whose update was tried (used, gated or forced). A gate is a line from the first to the
  last sample at the configured NIS threshold.
- ``/flags/<key>``: one step line per flag that is set at least once (rejections,
  disturbances, rest, bad samples, scored samples; keys of :data:`FLAG_ROWS`) on its own
  row k (8 for the first of FLAG_ROWS down to 1), at k while the flag is clear and k + 0.7
  while it is set; logged at the switches only (and the first and last sample).
- ``/aid/<stream>/{nis,gate,innov}`` and ``/attitude/{roll,pitch,yaw}/aid/<stream>``: each
  aiding stream of the run (see :mod:`esekf.rerun_aid`).
- ``/imu/{gyr,acc,mag}``: the raw sensor data (rad/s, m/s^2, uT; the magnetometer only on
  fresh samples).
- ``/config``: the effective configuration (TOML text); ``/provenance``: the log, the
  command and the result (markdown).

Everything per sample goes through the columnar API (``send_columns``), one Scalars batch
per row (several series in one entity where one view shows them all: errors, bias and its
band, raw axes), which keeps the per-row overhead (a 16-byte row id and the stamp) down.
Nothing is downsampled unless asked (``decimate``): the bundled sample (40k samples) makes
an .rrd of about 20 MB. ``decimate=k`` keeps every k-th sample of the dense series (raw
sensors, attitude, errors, bias); the events are thinned without losing any: the NIS and
innovations keep, of each k samples, the one with the largest NIS, and a flag counts as set
on each k samples where any of them has it; ``esekf replay`` picks k itself above 100k
samples (see its --decimate).

Every series is a line (``SeriesLines``), none are points: the web viewer draws tens of
thousands of points per series very slowly, lines fast.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from urllib.parse import urlparse

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import quatlib
from esekf.aid import AidArrays
from esekf.errors import LogError
from esekf.log import ImuLog
from esekf.metrics import error_angles_deg, heading_offset
from esekf.rerun_aid import aid_series, aid_static, aid_views
from esekf.results import FLAGS, Results

__all__ = [
    "DEFAULT_URL",
    "TIMELINE",
    "Series",
    "build_blueprint",
    "build_series",
    "check_display",
    "check_listening",
    "open_recording",
    "send_replay",
    "send_series",
]

TIMELINE = "sensor_time"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
APP_ID = "esekf"

ORANGE = (255, 140, 0)
BLUE = (70, 150, 255)
AXIS_COLORS = ((230, 60, 60), (60, 190, 60), (70, 120, 255))
ERROR_COLORS = {"total": (230, 70, 70), "heading": (170, 100, 255), "inclination": (30, 190, 180)}
BOX_HALF_SIZES = (0.3, 0.2, 0.06)
FLAG_HEIGHT = 0.7  # a flag's line steps up this much from its row while the flag is set
ANCHORS = {"estimate": (-0.6, 0.0, 0.0), "truth": (0.6, 0.0, 0.0)}
# Samples looked at a time where a whole-log pass would need whole-log temporaries.
BLOCK = 1 << 16

# (flag series, how it is computed, colour); drawn top to bottom in this order.
FLAG_ROWS: tuple[tuple[str, str, tuple[int, int, int]], ...] = (
    ("acc gated", "acc_gated", (230, 50, 50)),
    ("acc forced", "acc_forced", (255, 150, 40)),
    ("mag gated", "mag_gated", (70, 110, 255)),
    ("mag disturbed", "mag_disturbed", (240, 80, 200)),
    ("mag forced", "mag_forced", (0, 190, 210)),
    ("rest", "rest", (60, 180, 90)),
    ("bad sample", "bad", (200, 170, 0)),
    ("scored", "scored", (140, 140, 140)),
)


@dataclass(frozen=True)
class Series:
    """One entity's time-varying data: sorted stamps and the rows logged at them.

    kind "scalars": values (n, k) float64, one Scalars batch of k per row;
    kind "transform": values (n, 4) quaternions xyzw (stored float32 by Rerun).
    """

    entity: str
    t_ns: np.ndarray
    values: np.ndarray
    kind: str = "scalars"

    def columns(self, sl: slice) -> list:
        v = self.values[sl]
        if self.kind == "transform":
            return rr.Transform3D.columns(quaternion=v)
        k = v.shape[1]
        if k == 1:
            return rr.Scalars.columns(scalars=v[:, 0])
        return rr.Scalars.columns(scalars=v.ravel()).partition(np.full(v.shape[0], k, dtype=np.int32))


# -- sinks -----------------------------------------------------------------------------------
def check_display() -> None:
    """Refuse ``spawn`` where no viewer window can open (rr.spawn fails only later)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise LogError(
            "--rerun spawn needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set)",
            hint="use --rerun save FILE.rrd and open it with `rerun FILE.rrd` where there is a display, "
            "or --rerun connect URL to a viewer running elsewhere",
        )


def check_listening(url: str, timeout_s: float = 1.0) -> None:
    """Refuse ``connect`` when nothing listens at ``url`` (connect_grpc would hang ~5 s, then fail)."""
    u = urlparse(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise LogError(
            f"--rerun connect: {url!r} is not a Rerun gRPC URL",
            hint=f"expected rerun+http://HOST:PORT/proxy, e.g. {DEFAULT_URL}",
        )
    port = u.port or (443 if u.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((u.hostname, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise LogError(
            f"--rerun connect: no Rerun viewer listens at {u.hostname}:{port} ({e.strerror or e})",
            hint="start one with `rerun` (it listens on port 9876), or use --rerun save FILE.rrd",
        ) from None


def open_recording(mode: str, target: str | None, blueprint: rrb.Blueprint) -> rr.RecordingStream:
    """A recording stream whose sink is a file (``save``), a new viewer (``spawn``) or a
    running viewer (``connect``). Call :func:`rr.RecordingStream.disconnect` when done."""
    rec = rr.RecordingStream(APP_ID, send_properties=False)
    # Only the sensor timeline: wall-clock and tick timelines would make files differ run to run.
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    if mode == "save":
        rec.save(target, default_blueprint=blueprint)
    elif mode == "spawn":
        check_display()
        rec.spawn(default_blueprint=blueprint)
    elif mode == "connect":
        url = target or DEFAULT_URL
        check_listening(url)
        rec.connect_grpc(url, default_blueprint=blueprint)
    else:
        raise ValueError(f"unknown Rerun sink {mode!r}")
    return rec


# -- data ------------------------------------------------------------------------------------
def _time_column(t_ns: np.ndarray) -> rr.TimeColumn:
    # numpy datetime64/timedelta64[ns] keep the nanoseconds (plain numbers are read as seconds).
    # Stamps after 1973 are taken as wall-clock time, smaller ones (BROAD's, simulations') as
    # time since the start of the recording.
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size and t[0] >= 10**17:
        return rr.TimeColumn(TIMELINE, timestamp=t.astype("datetime64[ns]"))
    return rr.TimeColumn(TIMELINE, duration=t.astype("timedelta64[ns]"))


def _euler_zyx_deg(q_wxyz: np.ndarray) -> np.ndarray:
    """(n, 3) roll, pitch, yaw in degrees (intrinsic z-y'-x''); NaN rows stay NaN.

    Yaw stays in [-180, 180): unwrapping would pile up spurious turns wherever pitch passes
    +-90 deg. The sample just after a wrap is set to NaN, which breaks the plotted line
    there instead of drawing a vertical stroke across the plot.
    """
    out = np.full((q_wxyz.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(q_wxyz), axis=1)
    out[ok] = quatlib.as_euler(q_wxyz[ok], "ZYX", degrees=True)[:, ::-1]
    yaw = out[:, 2]
    prev = np.concatenate([[np.nan], yaw[:-1]])
    yaw[np.abs(yaw - prev) > 180.0] = np.nan
    return out


def build_series(
    log: ImuLog, results: Results, *, decimate: int = 1, aids: Sequence[AidArrays] = ()
) -> list[Series]:
    """Every time-varying entity of the recording (see the module docstring); ``aids``: the
    prepared aiding streams of the run (their measured attitudes, see esekf.rerun_aid)."""
    if decimate < 1:
        raise ValueError(f"decimate must be >= 1, got {decimate}")
    t = results.t_ns
    n = t.size
    dense = np.arange(0, n, decimate)
    out: list[Series] = []

    def add(entity: str, idx: np.ndarray, values: np.ndarray, kind: str = "scalars") -> None:
        if idx.size == 0:
            return
        v = np.asarray(values)
        if kind == "scalars":
            v = v.reshape(v.shape[0], -1).astype(np.float64, copy=False)
        out.append(Series(entity, t[idx], np.ascontiguousarray(v), kind))

    q_est = results.q_wb
    add("/world/estimate/sensor", dense, quatlib.wxyz_to_xyzw(q_est[dense]), "transform")

    q_gt = log.truth_at_samples() if log.truth is not None else None
    valid = np.zeros(n, bool)
    if q_gt is not None:
        for i in range(0, n, BLOCK):
            valid[i : i + BLOCK] = np.all(np.isfinite(q_gt[i : i + BLOCK]), axis=1)
    vd = dense[valid[dense]]
    if q_gt is not None and vd.size:
        add("/world/truth/sensor", vd, quatlib.wxyz_to_xyzw(q_gt[vd]), "transform")

    # Series computed from the ground truth keep a row per sample, NaN where it is unknown:
    # the plotted line then breaks there instead of bridging the gap.
    eul = _euler_zyx_deg(q_est[dense])
    for j, name in enumerate(("roll", "pitch", "yaw")):
        add(f"/attitude/{name}/estimate", dense, eul[:, j])
    if q_gt is not None and vd.size:
        eul_gt = _euler_zyx_deg(q_gt[dense])
        for j, name in enumerate(("roll", "pitch", "yaw")):
            add(f"/attitude/{name}/truth", dense, eul_gt[:, j])
        qe = q_est[dense]
        if not (results.config.use_mag and log.has_mag):
            scored = valid & (log.score_mask if log.score_mask is not None else True)
            ref = scored if scored.any() else valid
            off = heading_offset(q_est[ref], q_gt[ref])
            qe = quatlib.boxplus_left(qe, np.array([0.0, 0.0, -off]))
        tot, head, inc = error_angles_deg(qe, q_gt[dense])
        add("/error", dense, np.column_stack([tot, head, inc]))

    b = np.degrees(results.bias[dense])
    s3 = 3.0 * np.degrees(results.sigma[dense, 3:6])
    add("/bias", dense, np.hstack([b, b + s3, b - s3]))

    ia = _tried(results, ("acc_used", "acc_gated", "acc_forced"), results.acc_nis, decimate)
    add("/acc/innov", ia, np.degrees(results.acc_innov[ia]))
    add("/acc/nis", ia, results.acc_nis[ia])
    ends = np.array([0, n - 1])
    if results.config.acc_gate > 0:
        add("/acc/gate", ends, np.full(2, results.config.acc_gate))
    if log.has_mag and results.config.use_mag:
        im = _tried(results, ("mag_used", "mag_gated", "mag_forced"), results.mag_nis, decimate)
        vector = results.config.mag_mode == "vector"
        add("/mag/innov", im, np.degrees(results.mag_innov[im] if vector else results.mag_innov[im, :1]))
        add("/mag/nis", im, results.mag_nis[im])
        if results.config.mag_gate > 0:
            add("/mag/gate", ends, np.full(2, results.config.mag_gate))
        if _has_offset(results):
            o = results.mag_offset[dense]
            o3 = 3.0 * results.mag_offset_sigma[dense]
            add("/mag/offset", dense, np.hstack([o, o + o3, o - o3]))

    aid_series(results, aids, add, _euler_zyx_deg, ends)

    for _, name, _ in FLAG_ROWS:
        m = _flag_mask(log, results, name, valid)  # one at a time: a long log's masks are big
        if m is None or not m.any():
            continue  # a flag never set gets no row (/provenance lists them)
        level = len(FLAG_ROWS) - [k for _, k, _ in FLAG_ROWS].index(name)
        idx, on = _switches(m, decimate)
        add(f"/flags/{name}", idx, level + FLAG_HEIGHT * on)

    add("/imu/gyr", dense, log.gyr_b[dense])
    add("/imu/acc", dense, log.acc_b[dense])
    if log.has_mag:
        mi = dense[log.mag_new[dense]]
        add("/imu/mag", mi, log.mag_b[mi])
    return out


def _tried(results: Results, names: Sequence[str], key: np.ndarray, block: int) -> np.ndarray:
    """The samples carrying any of the flags ``names``, max-pooled by ``key`` as
    :func:`_max_pooled` does; whole blocks of samples at a time, which gives the same
    samples as the whole log at once."""
    bits = np.uint32(0)
    for name in names:
        bits |= np.uint32(FLAGS[name])
    n = results.flags.shape[0]
    step = block * max(1, BLOCK // block)
    parts = [
        _max_pooled(np.flatnonzero(results.flags[i : i + step] & bits) + i, key, block)
        for i in range(0, n, step)
    ]
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)


def _max_pooled(idx: np.ndarray, key: np.ndarray, block: int) -> np.ndarray:
    """Of the sorted sample numbers idx, the one with the largest key[idx] in each block of
    ``block`` consecutive samples (all of them for a block of 1): a thinned NIS line keeps
    every peak, and the innovation of the sample that made it."""
    if block <= 1 or idx.size == 0:
        return idx
    blocks = idx // block
    k = key[idx]
    order = np.lexsort((-np.nan_to_num(k, nan=-np.inf), blocks))  # by block, largest first
    first = np.ones(order.size, bool)
    first[1:] = blocks[order[1:]] != blocks[order[:-1]]
    return np.sort(idx[order[first]])


def _switches(mask: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """A step line through the changes of mask only (a row per switch, and the first and
    last sample): the sample numbers and the states there. With block > 1, a block of that
    many samples counts as set if any of its samples is, so that no event is lost."""
    n = mask.size
    if block > 1:
        starts = np.arange(0, n, block)
        on = np.logical_or.reduceat(mask, starts)
    else:
        starts, on = np.arange(n), mask
    j = np.union1d(np.flatnonzero(np.diff(on.astype(np.int8))) + 1, [0])
    idx, state = starts[j], on[j]
    if idx[-1] != n - 1:
        idx, state = np.append(idx, n - 1), np.append(state, on[-1])
    return idx, state


def flag_masks(log: ImuLog, results: Results, truth_valid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-sample masks of the rows of the flags view, by key of :data:`FLAG_ROWS`."""
    out = {}
    for _, key, _ in FLAG_ROWS:
        m = _flag_mask(log, results, key, truth_valid)
        if m is not None:
            out[key] = m
    return out


def _flag_mask(
    log: ImuLog, results: Results, key: str, truth_valid: np.ndarray | None = None
) -> np.ndarray | None:
    """The per-sample mask of one row of the flags view (None: "scored" without ground truth)."""
    if key == "bad":
        bits = np.uint32(0)
        for name in ("gyr_bad", "gyr_sat", "acc_bad", "mag_bad", "dt_bad"):
            bits |= np.uint32(FLAGS[name])
        return (results.flags & bits) != 0
    if key == "scored":
        if log.truth is None:
            return None
        if truth_valid is None:
            truth_valid = np.all(np.isfinite(log.truth_at_samples()), axis=1)
        return truth_valid & (log.score_mask if log.score_mask is not None else True)
    return results.flag(key)


def _static(
    rec: rr.RecordingStream, log: ImuLog, results: Results, config_toml: str, provenance_md: str
) -> None:
    """Styles, geometry and text: logged once, before the data."""
    s = dict(static=True)
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, **s)
    parts = [("estimate", ORANGE)]
    if log.truth is not None:
        parts.append(("truth", BLUE))
    for name, color in parts:
        rec.log(f"/world/{name}", rr.Transform3D(translation=ANCHORS[name]), **s)
        rec.log(
            f"/world/{name}/sensor",
            rr.Boxes3D(half_sizes=[BOX_HALF_SIZES], colors=[color], fill_mode="solid"),
            rr.TransformAxes3D(0.45),
            **s,
        )
    for axis in ("roll", "pitch", "yaw"):
        # The truth wide and translucent under a thin estimate, so that both stay visible.
        rec.log(
            f"/attitude/{axis}/estimate",
            rr.SeriesLines(colors=[ORANGE], names=["estimate"], widths=[1.2]),
            **s,
        )
        rec.log(
            f"/attitude/{axis}/truth",
            rr.SeriesLines(colors=[(*BLUE, 100)], names=["ground truth"], widths=[4.0]),
            **s,
        )
    rec.log(
        "/error",
        rr.SeriesLines(colors=list(ERROR_COLORS.values()), names=list(ERROR_COLORS), widths=[1.5] * 3),
        **s,
    )
    xyz = ["x", "y", "z"]
    faint = [tuple(int(0.55 * c) for c in col) for col in AXIS_COLORS]
    rec.log(
        "/bias",
        rr.SeriesLines(
            colors=[*AXIS_COLORS, *faint, *faint],
            # The bands share their axis' name: the legend then has one entry per axis.
            names=[*xyz, *xyz, *xyz],
            widths=[2.0] * 3 + [1.0] * 6,
        ),
        **s,
    )
    # Lines, not points: the web viewer draws ~40k points per series very slowly.
    rec.log(
        "/acc/innov", rr.SeriesLines(colors=list(AXIS_COLORS[:2]), names=["a", "b"], widths=[1.0] * 2), **s
    )
    rec.log("/acc/nis", rr.SeriesLines(colors=[ORANGE], names=["NIS (2 dof)"], widths=[1.0]), **s)
    rec.log("/acc/gate", rr.SeriesLines(colors=[(255, 60, 60)], names=["gate"], widths=[2.0]), **s)
    if log.has_mag and results.config.use_mag:
        vector = results.config.mag_mode == "vector"
        names = ["a", "b"] if vector else ["heading"]
        rec.log(
            "/mag/innov",
            rr.SeriesLines(colors=list(AXIS_COLORS[: len(names)]), names=names, widths=[1.0] * len(names)),
            **s,
        )
        rec.log(
            "/mag/nis",
            rr.SeriesLines(colors=[(190, 110, 255)], names=[f"NIS ({2 if vector else 1} dof)"], widths=[1.0]),
            **s,
        )
        rec.log("/mag/gate", rr.SeriesLines(colors=[(255, 60, 60)], names=["gate"], widths=[2.0]), **s)
        if _has_offset(results):
            rec.log(
                "/mag/offset",
                rr.SeriesLines(colors=[*AXIS_COLORS, *faint, *faint], names=[*xyz, *xyz, *xyz],
                               widths=[2.0] * 3 + [1.0] * 6),
                **s,
            )  # fmt: skip
    aid_static(rec, results)
    for label, key, color in FLAG_ROWS:
        rec.log(
            f"/flags/{key}",
            rr.SeriesLines(colors=[color], names=[label], widths=[2.0], interpolation_mode="StepAfter"),
            **s,
        )
    rec.log("/imu/gyr", rr.SeriesLines(colors=list(AXIS_COLORS), names=xyz, widths=[1.0] * 3), **s)
    rec.log("/imu/acc", rr.SeriesLines(colors=list(AXIS_COLORS), names=xyz, widths=[1.0] * 3), **s)
    if log.has_mag:
        rec.log("/imu/mag", rr.SeriesLines(colors=list(AXIS_COLORS), names=xyz, widths=[1.0] * 3), **s)
    rec.log("/config", rr.TextDocument(config_toml, media_type=rr.MediaType.TEXT), **s)
    rec.log("/provenance", rr.TextDocument(provenance_md, media_type=rr.MediaType.MARKDOWN), **s)


def send_series(
    rec: rr.RecordingStream,
    series: Sequence[Series],
    *,
    realtime: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.perf_counter,
) -> None:
    """Send the series: all at once, or (``realtime`` = SPEED) paced at the log's own rate
    times SPEED, in small time-ordered batches, so that a viewer shows the run as if live."""
    if realtime is None:
        for k, s in enumerate(series):
            rec.send_columns(
                s.entity, indexes=[_time_column(s.t_ns)], columns=s.columns(slice(None)), strict=True
            )
            if progress is not None:
                progress(k + 1, len(series))
        return
    if realtime <= 0:
        raise ValueError(f"realtime speed must be positive, got {realtime}")
    t0 = min(int(s.t_ns[0]) for s in series)
    t1 = max(int(s.t_ns[-1]) for s in series)
    # About 20 batches per wall-clock second, whatever the speed.
    step = max(1, int(0.05 * realtime * 1e9))
    pos = [0] * len(series)
    wall0 = clock()
    edge = t0
    while edge <= t1:
        edge = min(edge + step, t1 + 1)
        for k, s in enumerate(series):
            stop = int(np.searchsorted(s.t_ns, edge, side="left"))
            if stop > pos[k]:
                sl = slice(pos[k], stop)
                rec.send_columns(
                    s.entity, indexes=[_time_column(s.t_ns[sl])], columns=s.columns(sl), strict=True
                )
                pos[k] = stop
        if progress is not None:
            progress(edge - t0, t1 + 1 - t0)
        ahead = (edge - t0) * 1e-9 / realtime - (clock() - wall0)
        if ahead > 0:
            sleep(ahead)
        if edge > t1:
            break


def _bias_range(results: Results, decimate: int = 1) -> tuple[float, float]:
    """A y range (deg/s) for the bias and its band once the initial uncertainty has settled,
    from the samples the view draws (every ``decimate``-th)."""
    n = len(results)
    first = -(-(n // 10) // decimate) * decimate  # the first drawn sample of the last 90 %
    settled = slice(first, n, decimate) if n >= 20 else slice(0, n, decimate)
    b = np.degrees(results.bias[settled])
    s3 = 3.0 * np.degrees(results.sigma[settled, 3:6])
    lo, hi = float(np.percentile(b - s3, 0.5)), float(np.percentile(b + s3, 99.5))
    pad = 0.1 * max(hi - lo, 1e-3)
    return lo - pad, hi + pad


def _has_offset(results: Results) -> bool:
    cfg = results.config
    return (cfg.mag_offset_sigma > 0 or cfg.mag_iron_tau > 0) and results.mag_offset is not None


def build_blueprint(log: ImuLog, results: Results, *, decimate: int = 1) -> rrb.Blueprint:
    """One screen: the 3D attitude, the errors and the flags on the left, the filter's insides
    (attitude angles, bias, NIS, innovations, raw sensors) on the right. ``decimate``: as
    for :func:`build_series` (the bias view's range is that of the samples it draws)."""
    cfg = results.config
    has_truth = log.truth is not None
    has_mag = log.has_mag and cfg.use_mag
    t0, t1 = int(results.t_ns[0]), int(results.t_ns[-1])
    # Every plot shows the whole log (a globally linked axis would ignore the range).
    x_axis = rrb.TimeAxis(
        link="Independent",
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(nanos=t0), end=rrb.TimeRangeBoundary.absolute(nanos=t1)
        ),
    )

    def ts(
        origin: str,
        name: str,
        *,
        y_range: tuple[float, float] | None = None,
        contents=None,
        legend: bool = True,
    ) -> rrb.TimeSeriesView:
        kw = {}
        if y_range is not None:
            kw["axis_y"] = rrb.ScalarAxis(range=y_range, zoom_lock=False)
        return rrb.TimeSeriesView(
            origin=origin,
            name=name,
            contents=contents or "$origin/**",
            plot_legend=rrb.PlotLegend(corner="RightTop", visible=legend),
            axis_x=x_axis,
            **kw,
        )

    view3d = rrb.Spatial3DView(
        origin="/world",
        name="attitude: estimate (orange)" + (" | ground truth (blue)" if has_truth else ""),
        eye_controls=rrb.EyeControls3D(
            position=(0.0, -1.9, 1.0), look_target=(0.0, 0.0, 0.0), eye_up=(0.0, 0.0, 1.0)
        ),
    )
    left = [
        rrb.Tabs(
            view3d,
            rrb.TextDocumentView(origin="/provenance", name="run"),
            rrb.TextDocumentView(origin="/config", name="config"),
            active_tab=0,
        )
    ]
    shares = [4.0]
    if has_truth:
        left.append(ts("/error", "error vs ground truth (deg)"))
        shares.append(2.5)
    left.append(ts("/flags", "flags: rejections, rest, bad and scored samples"))
    shares.append(2.2)

    attitude = [ts(f"/attitude/{a}", f"{a} (deg, z-y'-x'')", legend=False) for a in ("roll", "pitch", "yaw")]
    nis = [
        ts(
            "/acc",
            f"accelerometer NIS, gate {cfg.acc_gate:g}",
            contents=["/acc/nis", "/acc/gate"],
            y_range=(0.0, 1.1 * cfg.acc_gate) if cfg.acc_gate > 0 else None,
        )
    ]
    innov = [ts("/acc/innov", "accelerometer innovation (deg)")]
    if has_mag:
        nis.append(
            ts(
                "/mag",
                f"magnetometer NIS, gate {cfg.mag_gate:g}",
                contents=["/mag/nis", "/mag/gate"],
                y_range=(0.0, 1.1 * cfg.mag_gate) if cfg.mag_gate > 0 else None,
            )
        )
        innov.append(ts("/mag/innov", "magnetometer innovation (deg)"))
    aid_nis, aid_innov = aid_views(results, ts)
    nis += aid_nis
    innov += aid_innov
    raw = [ts("/imu/gyr", "gyro (rad/s)"), ts("/imu/acc", "accelerometer (m/s²)")]
    if log.has_mag:
        raw.append(ts("/imu/mag", "magnetometer (µT)"))
    if has_mag and _has_offset(results):
        raw.append(ts("/mag/offset", "magnetometer offset ±3σ (µT)"))
    right = rrb.Vertical(
        rrb.Horizontal(*attitude),
        ts("/bias", "gyro bias ±3σ (deg/s)", y_range=_bias_range(results, decimate)),
        rrb.Horizontal(*nis),
        rrb.Horizontal(*innov),
        rrb.Horizontal(*raw),
        row_shares=[1.2, 1.0, 1.0, 1.0, 1.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[2.0, 3.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # Following: the cursor goes to the last sample, the final attitude of the run.
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="Following"),
    )


def send_replay(
    rec: rr.RecordingStream,
    log: ImuLog,
    results: Results,
    *,
    config_toml: str,
    provenance_md: str,
    decimate: int = 1,
    realtime: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    aids: Sequence[AidArrays] = (),
) -> list[Series]:
    """Log one run to ``rec`` (static parts first, then the series); returns the series sent.
    ``aids``: the prepared aiding streams of the run, if any."""
    _static(rec, log, results, config_toml, provenance_md)
    series = build_series(log, results, decimate=decimate, aids=aids)
    send_series(rec, series, realtime=realtime, progress=progress)
    return series
