"""Small logs with known content for the command-line tests, and ways to run the CLI.

The motion is integrated exactly (q_{k+1} = q_k (x) Exp(w_k dt)), so the ground truth is
known; the sensors are what a perfect IMU would measure in that motion (specific force
+g up, a fixed Earth field) plus seeded noise and a constant gyro bias.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import quatlib

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = next(iter(sorted((ROOT / "datasets").glob("*.mcap"))), None)
G = 9.81
MAG_W = np.array([0.0, 20.0, -40.0])  # uT, reference frame (x east, y north, z up)
GYR_BIAS = np.array([0.004, -0.003, 0.002])  # rad/s

# Runs the command line in a fresh interpreter whether or not the package is installed.
CLI = [sys.executable, "-c", "import sys; from esekf.cli import main; sys.exit(main())"]


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("ESEKF_TRACEBACK", None)
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    return env


def sigint_as_a_terminal_gives_it() -> None:
    """For ``Popen(preexec_fn=...)``: SIGINT back to its default action in the child, so
    that Python installs its KeyboardInterrupt handler there. A shell starts background jobs
    with SIGINT ignored, and a child inherits that; Ctrl-C tests would then test nothing."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_cli(args: list[str], cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``esekf ARGS`` in a subprocess; stdout and stderr as text."""
    return subprocess.run(
        [*CLI, *map(str, args)], cwd=cwd, env=cli_env(), capture_output=True, text=True, timeout=timeout
    )


@dataclass(frozen=True)
class Motion:
    t_ns: np.ndarray
    q_rb: np.ndarray  # truth, Hamilton wxyz, sensor to reference
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    movement: np.ndarray


def motion(n: int = 2000, rate_hz: float = 100.0, seed: int = 1, t0_ns: int = 5_000_000_000) -> Motion:
    """Rest for 3 s, then smooth rotations about all three axes (up to about 1.5 rad/s)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t = np.arange(n) * dt
    on = np.clip((t - 3.0) / 1.0, 0.0, 1.0)
    w = on[:, None] * np.column_stack(
        [
            0.9 * np.sin(2 * np.pi * 0.31 * t),
            0.7 * np.sin(2 * np.pi * 0.23 * t + 1.0),
            1.2 * np.sin(2 * np.pi * 0.17 * t + 2.0),
        ]
    )
    q = np.empty((n, 4))
    q[0] = quatlib.from_euler(np.array([0.3, -0.1, 0.05]), "ZYX")
    steps = quatlib.Exp(w[:-1] * dt)
    for k in range(n - 1):
        q[k + 1] = quatlib.product(q[k], steps[k])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qc = quatlib.conjugate(q)
    acc = quatlib.rotate(qc, np.array([0.0, 0.0, G])) + rng.normal(0.0, 0.02, (n, 3))
    mag = quatlib.rotate(qc, MAG_W) + rng.normal(0.0, 0.3, (n, 3))
    # The gyro sample k drives the step from k-1 to k (the interval it ends).
    gyr = np.vstack([w[:1], w[:-1]]) + GYR_BIAS + rng.normal(0.0, 0.002, (n, 3))
    t_ns = t0_ns + np.round(t * 1e9).astype(np.int64)
    movement = (t >= 3.0).astype(np.int64)
    return Motion(t_ns, q, gyr, acc, mag, movement)


def write_csv(
    path: Path,
    m: Motion,
    *,
    mag: bool = True,
    truth: bool = True,
    movement: bool = True,
    gyr: np.ndarray | None = None,
    acc: np.ndarray | None = None,
    t_ns: np.ndarray | None = None,
) -> Path:
    """The plain CSV layout of docs/csv-format.md."""
    g = m.gyr if gyr is None else gyr
    a = m.acc if acc is None else acc
    t = m.t_ns if t_ns is None else t_ns
    names = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]
    cols = [g, a]
    if mag:
        names += ["mx", "my", "mz"]
        cols.append(m.mag)
    if truth:
        names += ["qw", "qx", "qy", "qz"]
        cols.append(m.q_rb)
    if movement:
        names.append("movement")
        cols.append(m.movement[:, None])
    data = np.hstack(cols)
    with path.open("w") as f:
        f.write(",".join(names) + "\n")
        for tk, row in zip(t.tolist(), data.tolist(), strict=True):
            f.write(str(tk) + "," + ",".join(repr(v) for v in row) + "\n")
    return path


def write_broad_mat(path: Path, m: Motion, rate_hz: float = 100.0) -> Path:
    """A BROAD-like trial (.mat, the variables the benchmark ships)."""
    import scipy.io

    scipy.io.savemat(
        str(path),
        {
            "imu_gyr": m.gyr,
            "imu_acc": m.acc,
            "imu_mag": m.mag,
            "opt_quat": m.q_rb,
            "movement": m.movement[:, None].astype(np.float64),
            "sampling_rate": np.array([[rate_hz]]),
            "info": "synthetic trial for the esekf CLI tests",
        },
    )
    return path


def write_mcap(path: Path, imu_topics: dict[str, Motion], *, mag_topic: str | None = None) -> Path:
    """An MCAP of ROS 2 Imu messages on each topic given (and optionally a MagneticField topic)."""
    from esekf.writers.ros2_log import Ros2McapWriter, stamp_fields

    w = Ros2McapWriter(path)
    for topic, m in imu_topics.items():
        v = {
            **stamp_fields(m.t_ns),
            "orientation_covariance[0]": np.full(m.t_ns.size, -1.0),
            "orientation.w": np.ones(m.t_ns.size),
        }
        for j, c in enumerate("xyz"):
            v[f"angular_velocity.{c}"] = m.gyr[:, j]
            v[f"linear_acceleration.{c}"] = m.acc[:, j]
        w.add(topic, "sensor_msgs/msg/Imu", m.t_ns, v, {"header.frame_id": "imu"})
    if mag_topic is not None:
        m = next(iter(imu_topics.values()))
        v = {
            **stamp_fields(m.t_ns),
            **{f"magnetic_field.{c}": m.mag[:, j] * 1e-6 for j, c in enumerate("xyz")},
        }
        w.add(mag_topic, "sensor_msgs/msg/MagneticField", m.t_ns, v, {"header.frame_id": "imu"})
    return w.write()


def read_rrd(path: Path) -> dict[str, dict]:
    """entity -> {"static": {column: values}, "temporal": {column: values}} read back with
    rerun's own reader; temporal rows across chunks in time order, ``sensor_time`` as int64 ns."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, {"static": {}, "temporal": {}})
        cols = {}
        for name in rb.schema.names:
            if name == "rerun.controls.RowId":
                continue
            col = rb.column(name)
            cols[name] = col.cast(pa.int64()).to_pylist() if name == "sensor_time" else col.to_pylist()
        if chunk.is_static:
            ent["static"].update(cols)
        else:
            rows.setdefault(chunk.entity_path, []).append(cols)
    for entity, parts in rows.items():
        merged: dict[str, list] = {}
        for cols in parts:
            for k, v in cols.items():
                merged.setdefault(k, []).extend(v)
        if "sensor_time" in merged:
            order = np.argsort(np.asarray(merged["sensor_time"]), kind="stable")
            merged = {k: [v[i] for i in order] for k, v in merged.items()}
        out[entity]["temporal"] = merged
    return out


def rrd_times(ent: dict) -> np.ndarray:
    return np.asarray(ent["temporal"]["sensor_time"], dtype=np.int64)


def rrd_scalars(ent: dict) -> np.ndarray:
    """(rows, k) array of an entity's Scalars."""
    return np.asarray(ent["temporal"]["Scalars:scalars"], dtype=np.float64)


def write_log_csv(path: Path, log, *, mag: bool = True, truth: bool = True, aids=()) -> Path:
    """An esekf.log.ImuLog (a simulation's, say) in the plain CSV layout of docs/csv-format.md,
    ground truth at the samples' stamps and the movement column from the score mask; each
    orientation AidStream of ``aids`` (stamped on IMU rows) as columns <prefix>_qw..qz,
    empty on the rows without a sample (<prefix>: its name without slashes, see esekf.rerun_aid)."""
    names = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]
    cols = [log.gyr_b, log.acc_b]
    if mag:
        names += ["mx", "my", "mz"]
        cols.append(log.mag_b)
    if truth:
        names += ["qw", "qx", "qy", "qz", "movement"]
        cols += [log.truth_at_samples(), log.score_mask[:, None]]
    data = np.hstack(cols)
    aid_cells = []
    for aid in aids:
        from esekf.aid import aid_entity

        rows = np.searchsorted(log.t_ns, aid.t_ns)
        assert np.array_equal(log.t_ns[rows], aid.t_ns), "aid samples must lie on IMU rows"
        q = np.full((len(log), 4), np.nan)
        q[rows] = aid.q_as_wxyz
        names += [f"{aid_entity(aid.name)}_{c}" for c in ("qw", "qx", "qy", "qz")]
        aid_cells.append(q)
    with path.open("w") as f:
        f.write(",".join(names) + "\n")
        for k, (t, row) in enumerate(zip(log.t_ns.tolist(), data.tolist(), strict=True)):
            cells = [repr(v) for v in row]
            if truth:
                cells[-1] = str(int(row[-1]))
            for q in aid_cells:
                cells += [repr(v) for v in q[k].tolist()] if np.isfinite(q[k, 0]) else [""] * 4
            f.write(f"{t}," + ",".join(cells) + "\n")
    return path
