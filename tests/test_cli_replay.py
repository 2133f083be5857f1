"""`esekf replay` run as a subprocess; every output read back with its own library's reader
(the .rrd with rerun's, the MCAP with mcap-ros2-support's decoder, the CSV with numpy) and
checked against an in-process run of the filter and against independent truth (scipy's
Euler angles, BROAD's error definitions, the ground truth of a generated motion)."""

from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest
from cli_logs import SAMPLE, motion, read_rrd, rrd_scalars, rrd_times, run_cli, write_broad_mat, write_csv
from scipy.spatial.transform import Rotation

from esekf.config import FilterConfig, load_config
from esekf.metrics import error_angles_deg, score
from esekf.readers import read_log
from esekf.results import FLAGS
from esekf.run import run_filter
from esekf.writers.csv_writer import read_estimates_csv

pytestmark = pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")

ENTITIES = {
    "/world/estimate/sensor",
    "/world/truth/sensor",
    "/attitude/roll/estimate",
    "/attitude/roll/truth",
    "/attitude/pitch/estimate",
    "/attitude/yaw/truth",
    "/error",
    "/bias",
    "/acc/innov",
    "/acc/nis",
    "/acc/gate",
    "/mag/innov",
    "/mag/nis",
    "/mag/gate",
    "/imu/gyr",
    "/imu/acc",
    "/imu/mag",
    "/config",
    "/provenance",
    "/flags/scored",
}


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory):
    """One replay of the bundled sample into all three outputs, and the in-process reference."""
    d = tmp_path_factory.mktemp("sample")
    proc = run_cli(["replay", SAMPLE, "--out", "est.csv", "--out", "est.mcap"], cwd=d)
    log = read_log(SAMPLE)
    return d, proc, log, run_filter(log)


def test_sample_summary(sample_run):
    d, proc, log, res = sample_run
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert f"samples    {len(log)} over {log.duration_s:.2f} s at {log.rate_hz:.2f} Hz" in out
    sc = score(res.q_wb, log.truth_at_samples(), log.score_mask)
    assert (
        f"errors     total {sc.total:.3f}, heading {sc.heading:.3f}, inclination {sc.inclination:.3f} deg "
        f"(RMSE over {sc.n} scored samples)"
    ) in out
    c = res.counts()
    assert f"mag disturbed {c['mag_disturbed']}," in out and f"acc gated {c['acc_gated']}," in out
    bias = np.degrees(res.bias[-1])
    assert f"x {bias[0]:+.4f} ± {np.degrees(res.sigma[-1, 3]):.4f}" in out
    # The default .rrd is ./<log name>.rrd, and the summary says so.
    rrd = d / f"{log.name}.rrd"
    assert rrd.is_file() and f"rerun {rrd}" in out
    assert "Traceback" not in proc.stderr


def test_sample_csv_is_the_filter_output(sample_run):
    d, _, _, res = sample_run
    cols = read_estimates_csv(d / "est.csv")
    assert list(cols)[:5] == ["t_s", "qw", "qx", "qy", "qz"]
    np.testing.assert_array_equal(cols["t_s"], res.t_ns * 1e-9)
    np.testing.assert_array_equal(np.column_stack([cols[k] for k in ("qw", "qx", "qy", "qz")]), res.q_wb)
    np.testing.assert_array_equal(np.column_stack([cols[f"bias_{a}"] for a in "xyz"]), res.bias)
    sig = [f"sigma_th_{a}" for a in "xyz"] + [f"sigma_b_{a}" for a in "xyz"]
    np.testing.assert_array_equal(np.column_stack([cols[k] for k in sig]), res.sigma)
    assert cols["flags"].dtype == np.int64
    np.testing.assert_array_equal(cols["flags"], res.flags)
    np.testing.assert_array_equal(cols["acc_nis"], res.acc_nis)
    np.testing.assert_array_equal(cols["mag_nis"], res.mag_nis)
    side = (d / "est.csv.config.toml").read_text()
    assert load_config(d / "est.csv.config.toml") == FilterConfig()
    assert f"log: {SAMPLE.resolve()}" in side and "command: esekf replay" in side
    assert f"mag_disturbed={FLAGS['mag_disturbed']}" in side


def test_sample_mcap_reads_back(sample_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    d, _, log, res = sample_run
    q, t, bias = [], [], []
    with open(d / "est.mcap", "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, msg, dec in r.iter_decoded_messages(topics=["/esekf/orientation", "/esekf/gyro_bias"]):
            if ch.topic == "/esekf/orientation":
                t.append(msg.log_time)
                q.append([dec.quaternion.w, dec.quaternion.x, dec.quaternion.y, dec.quaternion.z])
                assert dec.header.frame_id == log.truth.frame_id
            else:
                bias.append([dec.vector.x, dec.vector.y, dec.vector.z])
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    np.testing.assert_array_equal(np.array(t), res.t_ns)
    np.testing.assert_array_equal(np.array(q), res.q_wb)
    np.testing.assert_array_equal(np.array(bias), res.bias)
    toml = meta["esekf.config"]["toml"]
    assert FilterConfig.from_dict(tomllib.loads(toml)["filter"]) == FilterConfig()
    assert "command: esekf replay" in toml


def test_sample_rrd_holds_the_run(sample_run):
    d, _, log, res = sample_run
    rrd = read_rrd(d / f"{log.name}.rrd")
    assert ENTITIES <= set(rrd)
    n = len(log)

    est = rrd["/world/estimate/sensor"]
    np.testing.assert_array_equal(rrd_times(est), res.t_ns)  # integer nanoseconds, none lost
    q = np.array([row[0] for row in est["temporal"]["Transform3D:quaternion"]])
    assert q.shape == (n, 4)
    # Stored as float32, x y z w.
    np.testing.assert_array_equal(q, res.q_wb[:, [1, 2, 3, 0]].astype(np.float32))
    assert est["static"]["Boxes3D:half_sizes"] and est["static"]["TransformAxes3D:axis_length"]

    q_gt = log.truth_at_samples()
    valid = np.all(np.isfinite(q_gt), axis=1)
    gt = rrd["/world/truth/sensor"]
    np.testing.assert_array_equal(rrd_times(gt), res.t_ns[valid])

    # Euler angles against scipy: intrinsic z-y'-x'' = yaw, pitch, roll.
    ypr = Rotation.from_quat(res.q_wb[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(rrd_scalars(rrd["/attitude/roll/estimate"])[:, 0], ypr[:, 2], atol=1e-9)
    np.testing.assert_allclose(rrd_scalars(rrd["/attitude/pitch/estimate"])[:, 0], ypr[:, 1], atol=1e-9)
    yaw = rrd_scalars(rrd["/attitude/yaw/estimate"])[:, 0]
    wraps = np.isnan(yaw)  # the line breaks on the sample after each wrap of +-180 deg
    assert 0 < wraps.sum() < 100
    np.testing.assert_allclose(yaw[~wraps], ypr[~wraps, 0], atol=1e-9)
    assert np.all(np.abs(np.diff(ypr[:, 0]))[wraps[1:]] > 180.0)

    # Truth-based series: a row per sample, NaN where the ground truth is unknown.
    roll_gt = rrd_scalars(rrd["/attitude/roll/truth"])[:, 0]
    ypr_gt = Rotation.from_quat(q_gt[valid][:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)
    assert np.array_equal(np.isnan(roll_gt), ~valid)
    np.testing.assert_allclose(roll_gt[valid], ypr_gt[:, 2], atol=1e-9)
    err = rrd_scalars(rrd["/error"])
    np.testing.assert_array_equal(rrd_times(rrd["/error"]), res.t_ns)
    np.testing.assert_allclose(err, np.column_stack(error_angles_deg(res.q_wb, q_gt)), atol=1e-12)
    assert np.array_equal(np.isnan(err[:, 0]), ~valid)

    b = rrd_scalars(rrd["/bias"])
    bd, s3 = np.degrees(res.bias), 3 * np.degrees(res.sigma[:, 3:6])
    np.testing.assert_allclose(b, np.hstack([bd, bd + s3, bd - s3]), rtol=1e-12, atol=1e-15)

    gate = FilterConfig().acc_gate  # the shipped default drawn as the gate line
    np.testing.assert_array_equal(rrd_scalars(rrd["/acc/gate"])[:, 0], [gate, gate])
    np.testing.assert_array_equal(rrd_scalars(rrd["/imu/gyr"]), log.gyr_b)
    tried = res.flag("mag_used") | res.flag("mag_gated") | res.flag("mag_forced")
    np.testing.assert_array_equal(rrd_times(rrd["/mag/nis"]), res.t_ns[tried])
    np.testing.assert_array_equal(rrd_scalars(rrd["/mag/nis"])[:, 0], res.mag_nis[tried])

    # Flags as step lines through their switches: rebuild each per-sample mask. The masks
    # come from the filter's flags (and BROAD's movement mask), computed here independently.
    bad = (
        res.flag("gyr_bad")
        | res.flag("gyr_sat")
        | res.flag("acc_bad")
        | res.flag("mag_bad")
        | res.flag("dt_bad")
    )
    masks = {"bad": bad, "scored": valid & log.score_mask}
    masks |= {
        k: res.flag(k)
        for k in ("acc_gated", "acc_forced", "mag_gated", "mag_disturbed", "mag_forced", "rest")
    }
    assert masks["scored"].any() and masks["rest"].any()
    for key, mask in masks.items():
        fl = rrd[f"/flags/{key}"]
        if not mask.any():
            assert not fl["temporal"], key  # a flag never set gets no row
            continue
        t_sw, v_sw = rrd_times(fl), rrd_scalars(fl)[:, 0]
        level = np.floor(v_sw[0])
        set_at = (v_sw - level) > 0.5
        rebuilt = set_at[np.searchsorted(t_sw, res.t_ns, side="right") - 1]
        np.testing.assert_array_equal(rebuilt, mask, err_msg=key)
        assert t_sw.size <= 2 + np.count_nonzero(np.diff(mask.astype(int)))  # switches only

    toml = rrd["/config"]["static"]["TextDocument:text"][0][0]
    assert FilterConfig.from_dict(tomllib.loads(toml)["filter"]) == FilterConfig()
    assert f"log: {SAMPLE.resolve()}" in toml
    prov = rrd["/provenance"]["static"]["TextDocument:text"][0][0]
    assert "esekf replay" in prov and "/imu" in prov


def test_sample_rrd_blueprint(sample_run):
    from rerun.chunk import RrdReader

    d, _, log, _ = sample_run
    reader = RrdReader(d / f"{log.name}.rrd")
    (bp,) = reader.blueprints()
    origins = set()
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins.update(v[0] for v in rb.column("ViewBlueprint:space_origin").to_pylist() if v)
    assert {
        "/world",
        "/error",
        "/bias",
        "/acc",
        "/mag",
        "/flags",
        "/imu/gyr",
        "/imu/acc",
        "/imu/mag",
        "/attitude/roll",
        "/attitude/pitch",
        "/attitude/yaw",
        "/config",
        "/provenance",
    } <= origins


def test_broad_mat_6d_jpl_global(tmp_path):
    m = motion(n=2500)
    path = write_broad_mat(tmp_path / "trial.mat", m)
    proc = run_cli(
        [
            "replay",
            path,
            "--6d",
            "--convention",
            "jpl",
            "--error",
            "global",
            "--out",
            "est.csv",
            "--rerun",
            "save",
            "run.rrd",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    cfg = FilterConfig(convention="jpl", error="global", use_mag=False)
    assert load_config(tmp_path / "est.csv.config.toml") == cfg
    log = read_log(path)
    res = run_filter(log, cfg)
    cols = read_estimates_csv(tmp_path / "est.csv")
    q = np.column_stack([cols[k] for k in ("qw", "qx", "qy", "qz")])
    np.testing.assert_array_equal(q, res.q_wb)
    sc = score(res.q_wb, log.truth_at_samples(), log.score_mask, six_d=True)
    assert f"total {sc.total:.3f}, heading {sc.heading:.3f}, inclination {sc.inclination:.3f}" in proc.stdout
    assert "heading offset" in proc.stdout and "6D" in proc.stdout
    # Against the generated motion itself: the tilt is right once the filter has converged.
    late = np.arange(len(m.t_ns)) > 600
    _, _, incl = error_angles_deg(q[late], m.q_rb[late])
    assert np.sqrt(np.mean(incl**2)) < 3.0
    rrd = read_rrd(tmp_path / "run.rrd")
    assert "/mag/nis" not in rrd and "/imu/mag" in rrd and "/error" in rrd


def test_csv_log_with_config_file_and_no_truth(tmp_path):
    m = motion(n=1500, seed=4)
    path = write_csv(tmp_path / "log.csv", m, truth=False, movement=False)
    (tmp_path / "tuned.toml").write_text('[filter]\nacc_gate = 20.0\ngyr_noise = 2e-4\nmag_mode = "vector"\n')
    proc = run_cli(
        [
            "replay",
            path,
            "--config",
            "tuned.toml",
            "--rerun",
            "none",
            "--out",
            "est.mcap",
            "--out",
            "est.csv",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert not list(tmp_path.glob("*.rrd"))  # --rerun none
    assert "errors" not in proc.stdout  # no ground truth, no errors line
    cfg = load_config(tmp_path / "tuned.toml")
    assert load_config(tmp_path / "est.csv.config.toml") == cfg
    assert (cfg.acc_gate, cfg.gyr_noise, cfg.mag_mode) == (20.0, 2e-4, "vector")
    res = run_filter(read_log(path), cfg)
    cols = read_estimates_csv(tmp_path / "est.csv")
    np.testing.assert_array_equal(cols["flags"], res.flags)
    np.testing.assert_array_equal(cols["qz"], res.q_wb[:, 3])
    assert re.search(r"samples    1500 over 14\.99 s at 100\.00 Hz, magnetometer 1500", proc.stdout)


def test_quiet_replay_without_rerun_does_no_scoring(sample_run, tmp_path, monkeypatch):
    """-q with --rerun none prints nothing and records nothing, so nothing is scored; the CSV
    is byte for byte the one of the full run."""
    import esekf.summary
    from esekf.cli import main

    def refuse(*args, **kwargs):
        raise AssertionError("a quiet run without a recording scored the run")

    monkeypatch.setattr(esekf.summary, "evaluate_run", refuse)
    monkeypatch.setattr(esekf.summary, "summarize", refuse)
    assert main(["replay", str(SAMPLE), "--rerun", "none", "--out", str(tmp_path / "q.csv"), "-q"]) == 0
    assert (tmp_path / "q.csv").read_bytes() == (sample_run[0] / "est.csv").read_bytes()
