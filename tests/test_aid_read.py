"""Aiding streams read from real files: MCAP written with mcap_ros2, bags written with rosbags,
CSV in the plain layout, and the simulator's own MCAP and CSV output; bad input of each kind."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_logs import run_cli, write_log_csv
from rosbags.highlevel import AnyReader
from test_bags import _data, _write_bag
from test_mcap_read import N, _motion, _stamp, imu_topic, write_ros2

from esekf.aid_read import aid_candidates, read_aids
from esekf.errors import LogError
from esekf.readers import ReadOptions
from esekf.readers.bags import _decode_fixed, _decode_slow
from esekf.simulate import SimConfig, simulate
from esekf.writers.ros2_log import write_ros2_log

POSE_TYPES = [
    ("geometry_msgs/msg/PoseStamped", "pose.orientation"),
    ("geometry_msgs/msg/PoseWithCovarianceStamped", "pose.pose.orientation"),
    ("geometry_msgs/msg/QuaternionStamped", "quaternion"),
    ("nav_msgs/msg/Odometry", "pose.pose.orientation"),
]


def _quats(n: int, seed: int = 1) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _pose_msgs(type_name: str, field: str, t: np.ndarray, q: np.ndarray, frame: str = "vicon"):
    msgs = []
    for k in range(t.size):
        m: dict = {"header": {"stamp": _stamp(int(t[k])), "frame_id": frame}, "child_frame_id": "rig"}
        node = m
        for part in field.split("."):
            node = node.setdefault(part, {})
        node.update(w=float(q[k, 0]), x=float(q[k, 1]), y=float(q[k, 2]), z=float(q[k, 3]))
        msgs.append((int(t[k]), m))
    return type_name, msgs


def _mcap(tmp_path: Path, t_aid, q, type_name="geometry_msgs/msg/PoseStamped", field="pose.orientation",
          log_offset_ns: int = 0, name: str = "aid.mcap", t_log=None) -> Path:
    """An IMU and a /vision/pose topic; log times = header stamps + offset, or ``t_log``."""
    t, gyr, acc = _motion()
    tn, msgs = _pose_msgs(type_name, field, t_aid, q)
    t_log = t_aid + log_offset_ns if t_log is None else t_log
    msgs = [(int(lt), m) for lt, (_, m) in zip(t_log, msgs, strict=True)]
    path = tmp_path / name
    write_ros2(path, {"/imu": imu_topic(t, gyr, acc), "/vision/pose": (tn, msgs)})
    return path


@pytest.mark.parametrize(("type_name", "field"), POSE_TYPES)
def test_mcap_each_pose_type(tmp_path, type_name, field):
    t, _, _ = _motion()
    t_aid = t[3::7] + 1234  # its own rate, not on the IMU's rows
    q = _quats(t_aid.size)
    path = _mcap(tmp_path, t_aid, q, type_name, field)
    (s,) = read_aids(path, ["/vision/pose"]).streams
    assert s.name == "/vision/pose" and s.kind == "orientation" and s.frame_id == "vicon"
    assert np.array_equal(s.t_ns, t_aid)
    np.testing.assert_allclose(s.q_as_wxyz, q, rtol=0, atol=1e-15)
    assert [c.name for c in aid_candidates(path)] == ["/vision/pose"]


def test_mcap_header_stamp_or_log_time(tmp_path):
    t, _, _ = _motion()
    t_aid = t[::5]
    path = _mcap(tmp_path, t_aid, _quats(t_aid.size), log_offset_ns=30_000_000)
    assert np.array_equal(read_aids(path, ["/vision/pose"]).streams[0].t_ns, t_aid)
    logged = read_aids(path, ["/vision/pose"], ReadOptions(stamp="log")).streams[0]
    assert np.array_equal(logged.t_ns, t_aid + 30_000_000)


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize("msgtype", [t for t, _ in POSE_TYPES if "Covariance" not in t]
                         + ["geometry_msgs/msg/TransformStamped"])
def test_one_fixed_layout_decoder_for_bags_equals_rosbags_deserializer(tmp_path, ros, msgtype):
    path = _write_bag(tmp_path / ("f.bag" if ros == 1 else "f"), ros, _data(40), truth_type=msgtype,
                      imu_topics=(), mag_topic=None, frames=("a",))
    with AnyReader([path]) as reader:
        raws = [bytes(raw) for _, _, raw in reader.messages()]
        fast = _decode_fixed(raws, msgtype, ros == 2)
        slow = _decode_slow(reader, raws, msgtype, str(path), "/gt/pose")
    assert fast[2].all()  # every message fits the standard layout
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"])
def test_bag_pose_topic(tmp_path, ros, msgtype):
    d = _data(200)
    path = _write_bag(tmp_path / ("a.bag" if ros == 1 else "a"), ros, d, truth_topics=("/vision/pose",),
                      truth_type=msgtype)
    (s,) = read_aids(path, ["/vision/pose"]).streams
    assert np.array_equal(s.t_ns, d["t_gt"])
    np.testing.assert_allclose(s.q_as_wxyz, d["q"], rtol=0, atol=1e-15)
    assert s.frame_id == "world"
    assert [c.name for c in aid_candidates(path)] == ["/vision/pose"]
    with pytest.raises(LogError, match=r"topic /imu/data holds sensor_msgs/msg/Imu messages, not an orient"):
        read_aids(path, ["/imu/data"])
    with pytest.raises(LogError, match="aiding topic /nope is not in the bag; it has: /imu/data"):
        read_aids(path, ["/nope"])


def _csv(tmp_path: Path, header: str, rows: list[str]) -> Path:
    path = tmp_path / "aid.csv"
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


IMU_CELLS = "0.01,0.02,0.03,0.1,0.2,9.8"


def test_csv_columns_with_blank_rows_and_own_time(tmp_path):
    q = _quats(2)
    def cells(k: int) -> str:
        return ",".join(repr(v) for v in q[k // 3].tolist()) if k % 3 == 0 else ",,,"

    rows = [f"{1000 + 10 * k},{IMU_CELLS},{cells(k)}" for k in range(6)]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,Aid_qw,aid_qx,aid_qy,aid_qz [ ]", rows)
    (s,) = read_aids(path, ["aid"]).streams
    assert np.array_equal(s.t_ns, [1000, 1030])
    np.testing.assert_allclose(s.q_as_wxyz, q, rtol=0, atol=1e-15)
    assert [c.name for c in aid_candidates(path)] == ["aid"]
    # its own time column, in seconds, and a heading column
    rows = [f"{1000 + 10 * k},{IMU_CELLS}," + (f"0.5,{k}.25" if k % 2 else ",") for k in range(4)]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,gnss_heading,gnss_t_s", rows)
    (h,) = read_aids(path, ["gnss"]).streams
    assert h.kind == "heading"
    assert np.array_equal(h.t_ns, [1_250_000_000, 3_250_000_000])
    assert np.array_equal(h.heading_rad, [0.5, 0.5])


def test_csv_bad_rows_name_the_row(tmp_path):
    rows = [f"{1000 + 10 * k},{IMU_CELLS},1,0,0,0" for k in range(3)] + [f"1030,{IMU_CELLS},1,0,,0"]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,aid_qw,aid_qx,aid_qy,aid_qz", rows)
    with pytest.raises(LogError, match=r"sample index 3: the aiding row is partly empty"):
        read_aids(path, ["aid"])
    with pytest.raises(LogError, match=r"no aiding columns vis_qw,vis_qx,vis_qy,vis_qz or vis_heading; "
                                       r"column sets present: aid"):
        read_aids(path, ["vis"])
    rows = [f"{1000 + 10 * k},{IMU_CELLS},1,0,0,0" for k in range(2)] + [f"1020,{IMU_CELLS},0,0,0,0"]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,aid_qw,aid_qx,aid_qy,aid_qz", rows)
    with pytest.raises(LogError, match=r"topic aid, sample index 2: the orientation is not a unit quat"):
        read_aids(path, ["aid"])


def test_a_stream_with_nothing_usable_is_refused(tmp_path):
    rows = [f"{1000 + 10 * k},{IMU_CELLS},,,," for k in range(3)]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,aid_qw,aid_qx,aid_qy,aid_qz", rows)
    with pytest.raises(LogError, match="topic aid: the aiding stream holds no samples"):
        read_aids(path, ["aid"])
    rows = [f"{1000 + 10 * k},{IMU_CELLS},nan,0,0,0" for k in range(3)]
    path = _csv(tmp_path, "t_ns,gx,gy,gz,ax,ay,az,aid_qw,aid_qx,aid_qy,aid_qz", rows)
    with pytest.raises(LogError, match="topic aid: no usable aiding samples"):
        read_aids(path, ["aid"], ReadOptions(repair=True))


def _bad_stream(tmp_path: Path, what: str) -> tuple[Path, int]:
    t, _, _ = _motion()
    t_aid = t[::4].copy()
    t_log = t_aid.copy()  # the recorder's times stay in order: only the header stamps are bad
    q = _quats(t_aid.size)
    k = 7
    if what == "nan":
        q[k, 2] = np.nan
    elif what == "zero":
        q[k] = 0.0
    elif what == "scaled":
        q[k] *= 1.2
    elif what == "repeat":
        t_aid[k] = t_aid[k - 1]
    elif what == "backwards":
        t_aid[k] = t_aid[k - 2] - 1
    return _mcap(tmp_path, t_aid, q, name=f"{what}.mcap", t_log=t_log), k


@pytest.mark.parametrize(
    ("what", "message"),
    [
        ("nan", "the orientation holds NaN or inf"),
        ("zero", r"the orientation is not a unit quaternion \(norm 0\)"),
        ("scaled", r"the orientation is not a unit quaternion \(norm 1.2\)"),
        ("repeat", "the timestamp repeats"),
        ("backwards", "the timestamp goes backwards"),
    ],
)
def test_bad_samples_refused_then_dropped_on_request(tmp_path, what, message):
    path, k = _bad_stream(tmp_path, what)
    with pytest.raises(LogError, match=f"topic /vision/pose, sample index {k}: {message}") as e:
        read_aids(path, ["/vision/pose"])
    assert "\n" not in str(e.value) and "--repair" in str(e.value)
    read = read_aids(path, ["/vision/pose"], ReadOptions(repair=True))
    (s,) = read.streams
    (r,) = read.repairs
    assert r.indices == (k,) and "/vision/pose" in r.what
    assert len(s) == N // 4 - 1
    np.testing.assert_allclose(np.linalg.norm(s.q_as_wxyz, axis=1), 1.0, atol=1e-15)
    assert np.all(np.diff(s.t_ns) > 0)


def test_missing_and_wrong_type_topics_in_mcap(tmp_path):
    t, _, _ = _motion()
    path = _mcap(tmp_path, t[::4], _quats(N // 4))
    with pytest.raises(LogError, match=r"aiding topic /mocap is not in the file; it has: /imu \("):
        read_aids(path, ["/mocap"])
    with pytest.raises(LogError, match=r"topic /imu holds sensor_msgs/msg/Imu messages, not an orientation"):
        read_aids(path, ["/imu"])
    with pytest.raises(LogError, match="named twice"):
        read_aids(path, ["/vision/pose", "/vision/pose"])


def test_replay_refuses_a_bad_aid_topic_in_one_line(tmp_path):
    t, _, _ = _motion()
    path = _mcap(tmp_path, t[::4], _quats(N // 4))
    p = run_cli(["replay", path, "--aid-topic", "/mocap", "--rerun", "none", "-q"], cwd=tmp_path)
    assert p.returncode == 1
    assert p.stderr.strip().count("\n") == 0 and "aiding topic /mocap is not in the file" in p.stderr


def test_info_lists_the_aid_candidates_but_not_the_ground_truth(tmp_path):
    sim = simulate(SimConfig(duration_s=5.0, rate_hz=100.0, aid_rate_hz=10.0))
    mcap = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    p = run_cli(["info", mcap], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("aid?")]
    assert lines == [f"aid?       /vision/pose (geometry_msgs/msg/PoseStamped, {len(sim.aid)} messages): "
                     "--aid-topic /vision/pose"]


def test_replay_usage_and_configuration_errors(tmp_path):
    sim = simulate(SimConfig(duration_s=5.0, rate_hz=100.0, aid_rate_hz=10.0))
    mcap = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    base = ["replay", mcap, "--aid-topic", "/vision/pose", "--rerun", "none", "-q"]
    cfg = tmp_path / "c.toml"
    cfg.write_text('[aid."/vision/pose"]\nnoise = 2.0\n')
    p = run_cli([*base, "--config", cfg], cwd=tmp_path)
    assert p.returncode == 1 and p.stderr.strip().count("\n") == 0
    assert "unknown aid setting(s) noise (did you mean noise_deg?)" in p.stderr
    # the effective configuration, aid tables included, is a configuration file again
    cfg.write_text('[aid."/vision/pose"]\nnoise_deg = 2.5\n')
    p = run_cli([*base, "--config", cfg, "--print-config"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    again = tmp_path / "again.toml"
    again.write_text(p.stdout)
    from esekf.aid_config import load_aid_settings
    from esekf.config import load_config

    load_config(again)
    assert load_aid_settings(again).for_stream("/vision/pose").noise_deg == 2.5


def test_simulated_aid_round_trips_through_mcap_and_csv(tmp_path):
    sim = simulate(SimConfig(duration_s=12.0, rate_hz=100.0, aid_rate_hz=20.0, aid_gaps=1, aid_gap_s=2.0,
                             aid_yaw_offset_deg=30.0))
    aid = sim.aid
    assert aid is not None and 12 * 20 - 2 * 20 - 2 <= len(aid) <= 12 * 20 - 2 * 20 + 2
    mcap = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[aid])
    (m,) = read_aids(mcap, ["/vision/pose"]).streams
    assert np.array_equal(m.t_ns, aid.t_ns) and m.frame_id == "vision"
    np.testing.assert_allclose(m.q_as_wxyz, aid.q_as_wxyz, rtol=0, atol=1e-15)
    csv = write_log_csv(tmp_path / "sim.csv", sim.log, aids=[aid])
    (c,) = read_aids(csv, ["vision_pose"]).streams
    assert np.array_equal(c.t_ns, aid.t_ns)
    np.testing.assert_allclose(c.q_as_wxyz, aid.q_as_wxyz, rtol=0, atol=1e-15)


def test_simulated_aid_is_the_truth_in_a_turned_world():
    from scipy.spatial.transform import Rotation as R

    cfg = SimConfig(duration_s=10.0, rate_hz=100.0, aid_rate_hz=50.0, aid_noise_deg=0.5,
                    aid_yaw_offset_deg=40.0)
    sim = simulate(cfg)
    rows = np.searchsorted(sim.log.t_ns, sim.aid.t_ns)
    r_as = R.from_quat(sim.aid.q_as_wxyz[:, [1, 2, 3, 0]])
    r_wb = R.from_quat(sim.q_wb[rows][:, [1, 2, 3, 0]])
    # the aid's world is the truth's turned by +40 deg about up: R_wa = Rz(40), R_as = R_wa^-1 R_wb n
    noise = (R.from_euler("z", 40, degrees=True) * r_as).inv() * r_wb
    err_deg = np.degrees(noise.magnitude())
    # three axes of 0.5 deg: a chi distribution with 3 dof, mean 0.8 deg
    assert 0.6 < err_deg.mean() < 1.0 and err_deg.max() < 3.0
    # the IMU's samples do not depend on the aid
    assert np.array_equal(simulate(SimConfig(duration_s=10.0, rate_hz=100.0)).log.gyr_b, sim.log.gyr_b)


def test_formats_without_aids_say_so(tmp_path):
    from cli_logs import motion, write_broad_mat

    mat = write_broad_mat(tmp_path / "x.mat", motion())
    with pytest.raises(LogError, match="carries no aiding streams"):
        read_aids(mat, ["/vision/pose"])
