"""Outputs never destroy inputs, and appear whole or not at all.

Failures are real ones: a file-size limit (RLIMIT_FSIZE, what a full disk looks like to a
writer: EFBIG in the middle of the file), and Ctrl-C (KeyboardInterrupt) raised from inside
the real mcap and Rerun writers after part of the data has gone out. Each time the file that
was there before must be byte-for-byte intact and no temporary file may be left behind.
"""

from __future__ import annotations

import contextlib
import os
import resource
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_logs import motion, read_rrd, rrd_times, write_csv

from esekf.cli import main
from esekf.writers.atomic import atomic_output, clashing_output

OLD = b"what was there before\n"


@pytest.fixture(scope="module")
def m():
    return motion(n=3000, seed=3)


def _run(capsys, argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return rc, out, err


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and ".tmp" in p.name)


# -- outputs that are inputs ---------------------------------------------------------------------
def test_an_output_that_is_an_input_is_refused(tmp_path, capsys, m, monkeypatch):
    log = write_csv(tmp_path / "in.csv", m)
    before = log.read_bytes()
    (tmp_path / "link.csv").symlink_to(log)
    os.link(log, tmp_path / "hard.csv")
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)
    for out in (log, "in.csv", "sub/../in.csv", tmp_path / "link.csv", tmp_path / "hard.csv"):
        rc, _, err = _run(capsys, ["replay", log, "--out", out, "--rerun", "none", "-q"])
        assert rc == 1 and f"--out {out}: writing it would overwrite the input {log}" in err, err
        assert len(err.strip().splitlines()) == 1
    # The input named through a link, the output by its plain name.
    rc, _, err = _run(capsys, ["replay", "link.csv", "--out", log, "--rerun", "none", "-q"])
    assert rc == 1 and "would overwrite the input link.csv" in err
    assert log.read_bytes() == before

    mcap = tmp_path / "in.mcap"
    assert _run(capsys, ["convert", log, mcap, "-q"])[0] == 0
    mcap_bytes = mcap.read_bytes()
    os.link(mcap, tmp_path / "hard.mcap")
    for argv in (
        ["replay", mcap, "--out", mcap, "--rerun", "none"],
        ["replay", "--rerun", "save", "in.rrd", "--out", "hard.mcap", "in.mcap"],
        ["convert", mcap, tmp_path / "hard.mcap"],
    ):
        rc, _, err = _run(capsys, argv)
        assert rc == 1 and "would overwrite the input" in err, (argv, err)
    assert mcap.read_bytes() == mcap_bytes and not (tmp_path / "in.rrd").exists()

    # The CSV's sidecar and the --config file are inputs too.
    cfg = tmp_path / "est.csv.config.toml"
    cfg.write_text("[filter]\nacc_noise = 0.5\n")
    rc, _, err = _run(capsys, ["replay", log, "--out", "est.csv", "--config", cfg, "--rerun", "none"])
    assert rc == 1 and "its sidecar" in err and f"overwrite the input {cfg}" in err
    assert cfg.read_text() == "[filter]\nacc_noise = 0.5\n" and not (tmp_path / "est.csv").exists()
    rc, _, err = _run(capsys, ["replay", log, "--out", "a.csv", "--out", "./a.csv", "--rerun", "none"])
    assert rc == 1 and "the same file as --out a.csv" in err and not (tmp_path / "a.csv").exists()
    for cmd in ("allan", "tune"):
        rc, _, err = _run(capsys, [cmd, log, "--config", cfg, "--out", cfg])
        assert rc == 1 and f"--out {cfg}: writing it would overwrite the input {cfg}" in err, err

    # A file inside an input folder (a ROS 2 bag, a EuRoC folder) is part of the input.
    folder = tmp_path / "euroc"
    (folder / "imu0").mkdir(parents=True)
    (folder / "imu0" / "data.csv").write_bytes(OLD)
    rc, _, err = _run(capsys, ["replay", folder, "--out", folder / "imu0" / "data.csv"])
    assert rc == 1 and "would overwrite the input" in err
    assert (folder / "imu0" / "data.csv").read_bytes() == OLD


def test_clashing_output_itself(tmp_path):
    a = tmp_path / "a.csv"
    a.write_bytes(OLD)
    assert clashing_output(a, [tmp_path / "b.csv"]) is None  # an input that does not exist
    assert clashing_output(tmp_path / "new.csv", [a]) is None
    assert clashing_output(tmp_path / "new.csv", [tmp_path]) is None  # a new file beside the logs
    assert clashing_output(a, [tmp_path]) == tmp_path


# -- whole or not at all -------------------------------------------------------------------------
@contextlib.contextmanager
def _file_size_limit(nbytes: int):
    """Writes beyond ``nbytes`` fail with EFBIG (Python ignores SIGXFSZ), as on a full disk."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def test_a_failed_csv_write_keeps_the_old_file(tmp_path, capsys, m):
    log = write_csv(tmp_path / "log.csv", m)
    est, sidecar = tmp_path / "est.csv", tmp_path / "est.csv.config.toml"
    # The first run also compiles the kernel, before any limit is set.
    assert _run(capsys, ["replay", log, "--out", est, "--rerun", "none", "-q"])[0] == 0
    assert est.stat().st_size > 400_000
    est.write_bytes(OLD)
    sidecar.write_bytes(OLD)
    with _file_size_limit(200_000):
        rc, _, err = _run(capsys, ["replay", log, "--out", est, "--rerun", "none", "-q"])
    assert rc == 1 and f"esekf: error: {est}: File too large" in err, err
    assert est.read_bytes() == OLD and sidecar.read_bytes() == OLD
    assert _leftovers(tmp_path) == []


def test_an_interrupted_mcap_write_keeps_the_old_file(tmp_path, capsys, m, monkeypatch):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    log = write_csv(tmp_path / "log.csv", m)
    est, conv = tmp_path / "est.mcap", tmp_path / "conv.mcap"
    est.write_bytes(OLD)
    conv.write_bytes(OLD)
    real_add = Writer.add_message
    calls = {"n": 0}

    def add_then_interrupt(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] > 2000:  # past the first chunks: bytes of the new file are on disk
            raise KeyboardInterrupt
        return real_add(self, *a, **kw)

    monkeypatch.setattr(Writer, "add_message", add_then_interrupt)
    for argv in (["replay", log, "--out", est, "--rerun", "none", "-q"], ["convert", log, conv, "-q"]):
        calls["n"] = 0
        rc, _, err = _run(capsys, argv)
        assert rc == 130 and "interrupted" in err and calls["n"] > 2000
    assert est.read_bytes() == OLD and conv.read_bytes() == OLD
    assert _leftovers(tmp_path) == []

    monkeypatch.setattr(Writer, "add_message", real_add)
    assert _run(capsys, ["replay", log, "--out", est, "--rerun", "none", "-q"])[0] == 0
    with est.open("rb") as f:  # the real file reads back whole with the mcap library
        reader = make_reader(f)
        summary = reader.get_summary()
        n = sum(1 for _, ch, _ in reader.iter_messages() if ch.topic == "/esekf/orientation")
    assert summary is not None and n == len(m.t_ns)
    assert _leftovers(tmp_path) == []


def test_an_interrupted_rrd_keeps_the_old_file(tmp_path, capsys, m, monkeypatch):
    import esekf.rerun_out as ro

    log = write_csv(tmp_path / "log.csv", m)
    rrd = tmp_path / "run.rrd"
    rrd.write_bytes(OLD)
    real_send = ro.send_series

    def send_half_then_interrupt(rec, series, **kw):
        real_send(rec, series[: len(series) // 2], **kw)
        rec.flush()
        assert any(p.suffix == ".rrd" and p.stat().st_size > 1000 for p in tmp_path.iterdir())
        raise KeyboardInterrupt

    monkeypatch.setattr(ro, "send_series", send_half_then_interrupt)
    rc, _, err = _run(capsys, ["replay", log, "--rerun", "save", rrd, "-q"])
    assert rc == 130 and "interrupted" in err
    assert rrd.read_bytes() == OLD and _leftovers(tmp_path) == []

    monkeypatch.setattr(ro, "send_series", real_send)
    assert _run(capsys, ["replay", log, "--rerun", "save", rrd, "-q"])[0] == 0
    back = read_rrd(rrd)  # rerun's own reader: the renamed file is a whole recording
    np.testing.assert_array_equal(rrd_times(back["/world/estimate/sensor"]), m.t_ns)
    assert _leftovers(tmp_path) == []


def test_atomic_output_keeps_links_and_modes(tmp_path):
    target = tmp_path / "target.toml"
    target.write_bytes(OLD)
    target.chmod(0o640)
    link = tmp_path / "link.toml"
    link.symlink_to(target)
    with pytest.raises(RuntimeError), atomic_output(link) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("failed mid-write")
    assert target.read_bytes() == OLD and _leftovers(tmp_path) == []
    with atomic_output(link) as tmp:
        assert tmp.suffix == ".toml" and tmp.parent == tmp_path
        tmp.write_bytes(b"new\n")
    assert link.is_symlink() and target.read_bytes() == b"new\n"
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert _leftovers(tmp_path) == []


# The real CLI in a real process, with one change: the mcap writer waits (interruptibly) after
# its first 1000 messages, so that the signal lands while the temporary file is half written
# however fast the machine is. Without the wait a fast write can finish and rename before the
# signal arrives, and the process then exits 0 with the new file in place.
_CLI_PAUSING_WRITER = [
    sys.executable,
    "-c",
    "import sys, time\n"
    "import mcap.writer as mw\n"
    "real = mw.Writer.add_message\n"
    "n = [0]\n"
    "def pausing(self, *a, **k):\n"
    "    n[0] += 1\n"
    "    if n[0] == 1000:\n"
    "        print('paused', file=sys.stderr, flush=True)\n"
    "        time.sleep(120)\n"
    "    return real(self, *a, **k)\n"
    "mw.Writer.add_message = pausing\n"
    "from esekf.cli import main\n"
    "sys.exit(main())",
]


def test_ctrl_c_during_convert_keeps_the_old_file(tmp_path):
    """A real SIGINT to a real process, sent while the new file is being written: the old
    file stays byte for byte, no temporary file is left, and the CLI says so with exit 130."""
    import signal
    import subprocess

    from cli_logs import cli_env, sigint_as_a_terminal_gives_it

    log = write_csv(tmp_path / "big.csv", motion(n=5_000, seed=4))
    out = tmp_path / "out.mcap"
    out.write_bytes(OLD)
    p = subprocess.Popen(
        [*_CLI_PAUSING_WRITER, "convert", str(log), str(out), "--compression", "none"],
        cwd=tmp_path,
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=sigint_as_a_terminal_gives_it,
    )
    try:
        assert p.stderr is not None
        first = p.stderr.readline()  # blocks until the writer pauses, or the process ends
        assert first.strip() == "paused", first + p.communicate(timeout=60)[1]
        assert _leftovers(tmp_path), "the writer pauses with no temporary file: it writes in place"
        assert out.read_bytes() == OLD, "the old file changed before the write ended"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130 and err.strip().splitlines()[-1] == "esekf: interrupted", err
    assert out.read_bytes() == OLD and _leftovers(tmp_path) == []
