"""Bad input through the command line: exit code 1, the reader's own message on stderr
naming the file (and topic or sample), and never a traceback. Bad usage: exit code 2.

Most cases call ``esekf.cli.main`` in this process (the exit code is its return value);
a few run the real command in a subprocess to check the process exit code as well.
"""

from __future__ import annotations

import re
import socket

import numpy as np
import pytest
from cli_logs import SAMPLE, motion, run_cli, write_broad_mat, write_csv, write_mcap

from esekf.cli import main


def _fails(capsys, argv, *needles, code=1):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert rc == code, (rc, out, err)
    assert "Traceback" not in err and "Traceback" not in out
    for needle in needles:
        assert needle in err, (needle, err)
    return out, err


@pytest.fixture(scope="module")
def m():
    return motion(n=1200, seed=7)


def test_missing_empty_and_foreign_files(tmp_path, capsys):
    _fails(capsys, ["replay", tmp_path / "nope.mcap"], "nope.mcap", "no such file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    _fails(capsys, ["replay", tmp_path / "empty.mcap"], "empty.mcap", "file is empty")
    (tmp_path / "junk.bin").write_bytes(b"\x00\x01 not a log at all" * 10)
    _fails(capsys, ["replay", tmp_path / "junk.bin"], "junk.bin", "unrecognised log format")
    (tmp_path / "fake.mcap").write_text("this is text, not MCAP\n")
    _fails(capsys, ["info", tmp_path / "fake.mcap"], "fake.mcap", "not an MCAP file")
    (tmp_path / "folder").mkdir()
    _fails(capsys, ["replay", tmp_path / "folder"], "folder", "neither a ROS 2 bag nor an EuRoC")


@pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")
def test_truncated_mcap_and_topics(tmp_path, capsys, m):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(SAMPLE.read_bytes()[:2_000_000])
    _fails(capsys, ["replay", cut], "cut.mcap", "truncated at byte 2000000", "--repair")
    _fails(
        capsys,
        ["replay", SAMPLE, "--topic", "/nope"],
        "topic /nope",
        "is not in the file",
        "/imu (sensor_msgs",
    )
    two = write_mcap(tmp_path / "two.mcap", {"/imu_left": m, "/imu_right": m})
    _fails(capsys, ["replay", two], "two.mcap", "/imu_left", "/imu_right", "--imu-topic")


def test_bad_samples_and_timestamps(tmp_path, capsys, m):
    gyr = m.gyr.copy()
    gyr[10, 1] = np.nan
    nan = write_csv(tmp_path / "nan.csv", m, gyr=gyr)
    # The sample is named by its 0-based index, said so; the hint in the command line's words.
    _, err = _fails(capsys, ["replay", nan], "nan.csv", "sample index 10", "NaN", "pass --repair to")
    assert "=True" not in err
    t = m.t_ns.copy()
    t[20] = t[18]
    back = write_csv(tmp_path / "back.csv", m, t_ns=t)
    _fails(capsys, ["replay", back], "back.csv", "sample index 20", "backwards")
    t = m.t_ns.copy()
    t[30] = t[29]
    rep = write_csv(tmp_path / "rep.csv", m, t_ns=t)
    _fails(capsys, ["replay", rep], "rep.csv", "sample index 30", "repeats")
    t = m.t_ns.copy()
    t[500:] += 2_000_000_000
    gap = write_csv(tmp_path / "gap.csv", m, t_ns=t)
    _, err = _fails(capsys, ["replay", gap], "gap.csv", "sample index 500", "jump", "pass --allow-gaps to")
    assert "after sample index 499" in err and "=True" not in err


def test_implausible_units(tmp_path, capsys, m):
    deg = write_csv(tmp_path / "deg.csv", m, gyr=np.degrees(m.gyr))
    _fails(capsys, ["replay", deg], "deg.csv", "deg/s")
    g = write_csv(tmp_path / "g.csv", m, acc=m.acc / 9.81)
    _fails(capsys, ["replay", g], "g.csv", "units of g")


@pytest.mark.parametrize(("scale", "unit"), [(1e-6, "tesla"), (0.01, "gauss"), (10.0, "milligauss")])
def test_a_magnetometer_in_another_unit_is_named_and_read(tmp_path, capsys, m, scale, unit):
    """Not refused: the reader says which unit it assumed, and the filter gives what it gives
    on the same field in microtesla."""
    from dataclasses import replace

    ut = tmp_path / "ut.mat"
    other = tmp_path / f"{unit}.mat"
    write_broad_mat(ut, m)
    write_broad_mat(other, replace(m, mag=m.mag * scale))
    out_ut, _ = _fails(capsys, ["evaluate", ut], code=0)
    out, _ = _fails(capsys, ["evaluate", other], f"looks like {unit}", "--mag-unit overrides", code=0)

    def figures(text: str) -> list[str]:
        return re.findall(r"\d+\.\d+", text)

    assert figures(out) == figures(out_ut)
    _fails(capsys, ["evaluate", other, "--mag-unit", "uT"], "read as microtesla (--mag-unit)", code=0)


def test_not_a_broad_trial(tmp_path, capsys):
    import scipy.io

    scipy.io.savemat(str(tmp_path / "other.mat"), {"x": np.zeros((3, 3))})
    _fails(capsys, ["replay", tmp_path / "other.mat"], "other.mat", "missing variable(s) imu_gyr")
    (tmp_path / "broken.mat").write_bytes(b"MATLAB 5.0 MAT-file" + b"\x00" * 40)
    _fails(capsys, ["replay", tmp_path / "broken.mat"], "broken.mat", "cannot read")


def test_bad_configuration_and_outputs(tmp_path, capsys, m):
    log = write_csv(tmp_path / "log.csv", m)
    (tmp_path / "unknown.toml").write_text("[filter]\ngyro_noise = 1e-3\n")
    _fails(
        capsys,
        ["replay", log, "--config", tmp_path / "unknown.toml"],
        "unknown.toml",
        "unknown parameter(s) gyro_noise",
    )
    _fails(capsys, ["config", "--config", tmp_path / "unknown.toml"], "(did you mean gyr_noise?)")
    # A misspelt table or a parameter outside [filter] would otherwise leave it at its default.
    (tmp_path / "typo.toml").write_text("[filtr]\nacc_noise = 0.5\n")
    _fails(capsys, ["config", "--config", tmp_path / "typo.toml"], "[filtr] (did you mean [filter]?)")
    (tmp_path / "above.toml").write_text("acc_noise = 0.5\n[filter]\nmag_noise = 0.1\n")
    _fails(capsys, ["config", "--config", tmp_path / "above.toml"], "acc_noise is above the [filter] heading")
    (tmp_path / "outside.toml").write_text("acc_nois = 0.5\n[filter]\nmag_noise = 0.1\n")
    _fails(
        capsys, ["replay", log, "--config", tmp_path / "outside.toml"], "acc_nois is outside [filter]",
        "(did you mean acc_noise?)",
    )
    (tmp_path / "broken.toml").write_text("[filter\n")
    _fails(capsys, ["replay", log, "--config", tmp_path / "broken.toml"], "broken.toml", "not valid TOML")
    (tmp_path / "neg.toml").write_text("[filter]\nacc_noise = -1.0\n")
    _fails(capsys, ["config", "--config", tmp_path / "neg.toml"], "acc_noise", "must not be negative")
    (tmp_path / "gain.toml").write_text("[filter]\nmag_bias_gain = 2.5\n")
    _fails(capsys, ["config", "--config", tmp_path / "gain.toml"], "mag_bias_gain", "must be below 2")
    _fails(
        capsys, ["replay", log, "--config", tmp_path / "none.toml"], "none.toml", "no such configuration file"
    )
    _fails(capsys, ["replay", log, "--out", tmp_path / "no" / "dir" / "est.csv"], "no such folder")
    _fails(
        capsys,
        ["evaluate", write_csv(tmp_path / "notruth.csv", m, truth=False)],
        "notruth.csv",
        "no ground truth",
    )


def test_unreachable_viewers(tmp_path, capsys, m, monkeypatch):
    log = write_csv(tmp_path / "log.csv", m)
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _fails(
        capsys,
        ["replay", log, "--rerun", "connect", f"rerun+http://127.0.0.1:{port}/proxy"],
        f"no Rerun viewer listens at 127.0.0.1:{port}",
    )
    _fails(capsys, ["replay", log, "--rerun", "connect", "http://example.org"], "not a Rerun gRPC URL")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _fails(capsys, ["replay", log, "--rerun", "spawn"], "needs a display")


def test_bad_usage_is_exit_code_2(tmp_path, capsys):
    _fails(capsys, ["replay", "--rerun", "bogus"], "unknown mode 'bogus'", code=2)
    # Unsupported output names are usage errors that name the supported extensions.
    log = tmp_path / "log.csv"
    _, err = _fails(capsys, ["replay", log, "--out", tmp_path / "e.txt"], "e.txt", ".csv or .mcap", code=2)
    assert "usage: esekf replay" in err
    _fails(capsys, ["replay", log, "--rerun", "save", tmp_path / "x.mp4"], "must end in .rrd", code=2)
    _, err = _fails(capsys, ["convert", log, tmp_path / "out.bag"], "out.bag", "must end in .mcap", code=2)
    assert "usage: esekf convert" in err
    _fails(capsys, ["allan", log, "--out", tmp_path / "noise.txt"], "must end in .toml", code=2)
    _fails(capsys, ["tune", log, "--out", tmp_path / "best.json"], "must end in .toml", code=2)
    # An unknown option gets the subcommand's usage, not the top-level one.
    commands = (("replay",), ("info", log), ("evaluate", log), ("convert", log, "o.mcap"), ("tune", log))
    for cmd, *rest in commands:
        _, err = _fails(capsys, [cmd, "--bogus", *rest], "unrecognized arguments: --bogus", code=2)
        assert f"usage: esekf {cmd} " in err and "{replay,info" not in err
    _fails(capsys, ["replay", "--realtime", "-3"], "speed must be positive", code=2)
    _fails(capsys, ["replay", "--convention", "euler"], "invalid choice", code=2)
    _fails(capsys, ["evaluate"], "required", code=2)
    _fails(capsys, ["no-such-command"], "invalid choice", code=2)
    _fails(capsys, [], "usage: esekf", code=2)


def test_repair_on_request_is_reported(tmp_path, capsys, m):
    gyr = m.gyr.copy()
    gyr[[10, 11, 700], 0] = np.nan
    path = write_csv(tmp_path / "nan.csv", m, gyr=gyr)
    rc = main(["replay", str(path), "--repair", "--rerun", "none"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "repaired: dropped 3 sample(s) with NaN or inf values" in err
    assert f"samples    {len(m.t_ns) - 3} over" in out


def test_real_process_exit_codes(tmp_path, m):
    (tmp_path / "empty.csv").write_text("")
    p = run_cli(["replay", "empty.csv"], cwd=tmp_path)
    assert p.returncode == 1 and "empty.csv" in p.stderr and "Traceback" not in p.stderr and p.stdout == ""
    gyr = m.gyr.copy()
    gyr[5] = np.inf
    write_csv(tmp_path / "inf.csv", m, gyr=gyr)
    p = run_cli(["info", "inf.csv"], cwd=tmp_path)
    # info still describes the log (read leniently) but fails the strict check.
    assert p.returncode == 1 and "sample index 5" in p.stderr and "Traceback" not in p.stderr
    assert "imu        " in p.stdout and "lenient    dropped 1 sample(s)" in p.stdout
    p = run_cli(["replay", "--6d", "--rerun"], cwd=tmp_path)
    assert p.returncode == 2 and "usage: esekf replay" in p.stderr


def test_missing_rerun_sdk_is_a_clear_message(tmp_path, capsys, m, monkeypatch):
    import sys

    log = write_csv(tmp_path / "log.csv", m)
    monkeypatch.setitem(sys.modules, "esekf.rerun_out", None)  # as if rerun-sdk were not installed
    _fails(capsys, ["replay", log], "needs rerun-sdk", "--rerun none")
    rc = main(["replay", str(log), "--rerun", "none", "-q"])  # the rest works without it
    assert rc == 0


def test_a_closed_stdout_is_not_an_error(tmp_path, m):
    """`esekf evaluate ... | head`: the reader goes away; the command stops quietly with the
    code of a SIGPIPE death, as Unix tools do, without "Broken pipe" or a traceback."""
    import os
    import subprocess

    from cli_logs import CLI, cli_env

    log = write_broad_mat(tmp_path / "trial.mat", m)
    for argv in (["config", "--default"], ["evaluate", str(log), "-q"]):
        r, w = os.pipe()
        os.close(r)  # the reader is gone before the first write
        try:
            p = subprocess.run(
                [*CLI, *argv], cwd=tmp_path, env=cli_env(), stdout=w, stderr=subprocess.PIPE, text=True,
                timeout=120,
            )
        finally:
            os.close(w)
        assert p.returncode == 141 and p.stderr == "", (argv, p.returncode, p.stderr)
