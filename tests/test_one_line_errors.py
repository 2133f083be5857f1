"""Damaged input ends in esekf's one line on stderr, through the command line: no text the
libraries print or raise (the ROS 2 schema parser's own lines, the mcap reader's exception,
scipy's "Unknown mat file type"), and the error said once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_logs import motion, run_cli, write_broad_mat
from mcap.writer import Writer

from esekf.readers.cdr_imu import encode_fixed, flatten_ros2
from esekf.writers.ros2_log import Ros2McapWriter, stamp_fields
from esekf.writers.ros2_schemas import schema_text

IMU = "sensor_msgs/msg/Imu"
GOOD = schema_text(IMU)


def _imu_mcap(path: Path, text: str) -> Path:
    """Standard Imu messages under the given schema text."""
    m = motion(300)
    layout = flatten_ros2(IMU, GOOD)
    v = {**stamp_fields(m.t_ns), "orientation_covariance[0]": np.full(m.t_ns.size, -1.0)}
    for j, c in enumerate("xyz"):
        v[f"angular_velocity.{c}"] = m.gyr[:, j]
        v[f"linear_acceleration.{c}"] = m.acc[:, j]
    data, size = encode_fixed(layout, m.t_ns.size, v, {"header.frame_id": "imu"})
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        cid = w.register_channel("/imu", "cdr", w.register_schema(IMU, "ros2msg", text.encode()))
        for k, t in enumerate(m.t_ns.tolist()):
            w.add_message(channel_id=cid, log_time=t, publish_time=t, data=data[k * size : (k + 1) * size])
        w.finish()
    return path


def _one_line(r, path: Path) -> str:
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"esekf: error: {path}"), lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "text,problem",
    [
        (
            GOOD.replace("float64[9] orientation_covariance", "float64[9 orientation_covariance"),
            "line 'float64[9 orientation_covariance' of sensor_msgs/Imu is not a field",
        ),
        (
            GOOD.replace("MSG: geometry_msgs/Vector3", "MSG: geometry_msgs/Vec3"),
            "field angular_velocity of sensor_msgs/Imu has type geometry_msgs/Vector3, which the schema "
            "text does not define",
        ),
        ("garbage ::: !!\n", "line 'garbage ::: !!' of sensor_msgs/Imu is not a field"),
    ],
    ids=["bad-line", "missing-definition", "garbage"],
)
def test_corrupt_schema_is_one_line(tmp_path: Path, text: str, problem: str) -> None:
    path = _imu_mcap(tmp_path / "bad.mcap", text)
    for args in (["info", path], ["convert", path, tmp_path / "out.mcap"]):
        r = run_cli(args, cwd=tmp_path)
        line = _one_line(r, path)
        assert f"topic /imu: cannot parse the schema {IMU}: {problem}" in line
        assert "Error processing" not in r.stdout + r.stderr
        assert r.stdout == ""
    assert not (tmp_path / "out.mcap").exists()


def test_info_on_a_damaged_mcap_says_it_once_in_its_own_words(tmp_path: Path) -> None:
    m = motion(3000)
    w = Ros2McapWriter(tmp_path / "whole.mcap", chunk_size=16 << 10)
    v = {**stamp_fields(m.t_ns), "orientation_covariance[0]": np.full(m.t_ns.size, -1.0)}
    for j, c in enumerate("xyz"):
        v[f"angular_velocity.{c}"] = m.gyr[:, j]
        v[f"linear_acceleration.{c}"] = m.acc[:, j]
    w.add("/imu", IMU, m.t_ns, v, {"header.frame_id": "imu"})
    whole = w.write().read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(whole[: int(len(whole) * 0.6)])
    r = run_cli(["info", path], cwd=tmp_path)
    line = _one_line(r, path)
    error = line.removeprefix("esekf: error: ")
    assert error not in r.stdout  # the error is said once
    assert "check      failed" in r.stdout
    # The official reader's exception (its class name and text) is not shown.
    mcap_line = next(ln for ln in r.stdout.splitlines() if ln.startswith("mcap"))
    assert mcap_line.endswith("no summary: the file is damaged or cut off"), mcap_line
    assert "Exceeded" not in r.stdout and "Error" not in r.stdout


def _corrupt_mats(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    good = write_broad_mat(tmp_path / "good.mat", motion(300)).read_bytes()
    v73 = bytearray(good)
    v73[124:126] = b"\x00\x02"  # a v7.3 header, but no HDF5 behind it
    header = bytearray(good)
    header[124:128] = b"50"[::-1] + b"48"  # the "version 50, 48"
    cases = {
        "text.mat": (b"this is not a Matlab file at all\n" * 8, "not a Matlab .mat file: no MAT-file header"),
        "cut.mat": (good[: len(good) // 2], "cannot read the .mat file: it ends inside a variable, after"),
        "header.mat": (bytes(header), "cannot read the .mat file: its 128-byte header is damaged"),
        "v73.mat": (bytes(v73), "cannot read a Matlab v7.3 .mat file: it holds no HDF5 data"),
    }
    out = {}
    for name, (data, words) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        out[name] = (p, words)
    return out


def test_corrupt_mat_files_get_a_project_message(tmp_path: Path) -> None:
    for path, words in _corrupt_mats(tmp_path).values():
        r = run_cli(["info", path], cwd=tmp_path)
        line = _one_line(r, path)
        assert words in line, line
        assert "Unknown mat file type" not in line and "HDF reader" not in line and "signature" not in line
