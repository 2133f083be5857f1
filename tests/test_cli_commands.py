"""`esekf info`, `evaluate`, `convert`, `config` and `--help`, with their outputs checked
against the libraries that read the same files independently."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
import tomllib
from dataclasses import fields

import numpy as np
import pytest
from cli_logs import CLI, ROOT, SAMPLE, cli_env, motion, write_broad_mat, write_csv, write_mcap

from esekf.cli import main
from esekf.config import FilterConfig, load_config
from esekf.metrics import score
from esekf.readers import read_log
from esekf.run import run_filter

DEFAULT_TOML = ROOT / "esekf" / "default_config.toml"


def _run(capsys, argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.skipif(SAMPLE is None, reason="no bundled sample log in datasets/")
def test_info_lists_the_mcap_channels(capsys):
    from mcap.reader import make_reader

    rc, out, err = _run(capsys, ["info", SAMPLE, "--json"])
    assert rc == 0, err
    d = json.loads(out)
    with SAMPLE.open("rb") as f:
        summary = make_reader(f).get_summary()
    expect = {
        ch.topic: (summary.schemas[ch.schema_id].name, summary.statistics.channel_message_counts[cid])
        for cid, ch in summary.channels.items()
    }
    got = {c["topic"]: (c["schema"], c["messages"]) for c in d["mcap"]["channels"]}
    assert got == expect and "/imu" in got
    log = read_log(SAMPLE)
    assert d["imu"]["samples"] == len(log) and d["imu"]["gaps"]["count"] == 0
    assert d["truth"]["valid"] == int(log.truth.valid.sum())
    assert d["score_mask"]["samples"] == int(log.score_mask.sum())
    assert d["units"]["check"] == "ok" and d["check"] == "ok"
    # the sample is BROAD's sensor: its magnetometer lags the gyro by about 13 ms
    assert 11.0 < d["mag"]["delay"]["ms"] < 15.0
    rc, out, _ = _run(capsys, ["info", SAMPLE])
    assert re.search(r"\nmag delay  1[1-4]\.\d ms behind the gyro .*: set mag_delay = 0\.01\d\d\n", out)
    assert rc == 0
    assert re.search(
        rf"\n  /imu +sensor_msgs/msg/Imu \(ros2msg/cdr\), {len(log)} messages, 285\.71 Hz\n", out
    )
    assert "check      ok" in out


def test_info_reports_gaps_and_fails_the_strict_check(tmp_path, capsys):
    m = motion(n=1000)
    t = m.t_ns.copy()
    t[400:] += 1_000_000_000
    path = write_csv(tmp_path / "gap.csv", m, t_ns=t)
    rc, out, err = _run(capsys, ["info", path])
    assert rc == 1
    assert (
        "gaps       1 longer than 5 periods, the first after sample index 399, the largest 1010.000 ms" in out
    )
    assert "gap.csv" in err and "jump" in err
    rc, out, _ = _run(capsys, ["info", path, "--allow-gaps"])
    assert rc == 0 and "check      ok" in out
    # gentle turning, a field with no lag: no delay to set
    m_line = next(ln for ln in out.splitlines() if ln.startswith("mag delay"))
    assert m_line.endswith("not told apart from no lag; set mag_delay = 0"), m_line


def test_evaluate_scores_each_log_and_the_mean(tmp_path, capsys):
    paths = [write_broad_mat(tmp_path / f"trial_{k}.mat", motion(n=1500, seed=k)) for k in (1, 2)]
    rc, out, err = _run(capsys, ["evaluate", *paths, "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert d["mode"] == "9D" and len(d["logs"]) == 2
    for row, path in zip(d["logs"], paths, strict=True):
        log = read_log(path)
        sc = score(run_filter(log).q_wb, log.truth_at_samples(), log.score_mask)
        assert row["total_deg"] == pytest.approx(sc.total, rel=1e-12)
        assert row["heading_deg"] == pytest.approx(sc.heading, rel=1e-12)
        assert row["inclination_deg"] == pytest.approx(sc.inclination, rel=1e-12)
        assert row["samples"] == sc.n
    assert d["mean"]["total_deg"] == pytest.approx(np.mean([r["total_deg"] for r in d["logs"]]))
    assert FilterConfig.from_dict(d["config"]) == FilterConfig()
    rc, out, _ = _run(capsys, ["evaluate", *paths, "--6d"])
    assert rc == 0 and "mean of 2" in out and "(6D)" in out
    log = read_log(paths[0])
    sc6 = score(
        run_filter(log, FilterConfig(use_mag=False)).q_wb, log.truth_at_samples(), log.score_mask, six_d=True
    )
    assert f"{sc6.total:>7.3f}  {sc6.heading:>7.3f}  {sc6.inclination:>7.3f}" in out


def test_convert_writes_what_the_reader_reads(tmp_path, capsys):
    from mcap.reader import make_reader

    m = motion(n=800, seed=3)
    src = write_csv(tmp_path / "log.csv", m)
    rc, out, err = _run(capsys, ["convert", src, tmp_path / "log.mcap", "--compression", "lz4"])
    assert rc == 0, err
    assert "wrote" in out and "800 IMU samples" in out and "800 ground-truth samples" in out
    a, b = read_log(src), read_log(tmp_path / "log.mcap")
    np.testing.assert_array_equal(b.t_ns, a.t_ns)
    np.testing.assert_array_equal(b.gyr_b, a.gyr_b)
    np.testing.assert_array_equal(b.acc_b, a.acc_b)
    np.testing.assert_allclose(b.mag_b, a.mag_b, rtol=1e-12)
    np.testing.assert_allclose(
        b.truth.q_rb_wxyz, a.truth.q_rb_wxyz, rtol=0, atol=1e-15
    )  # renormalised on read
    np.testing.assert_array_equal(b.score_mask, a.score_mask)
    with (tmp_path / "log.mcap").open("rb") as f:
        s = make_reader(f).get_summary()
    assert sorted(ch.topic for ch in s.channels.values()) == ["/ground_truth", "/imu", "/mag", "/movement"]
    rc, _, err = _run(capsys, ["convert", tmp_path / "log.mcap", tmp_path / "log.mcap"])
    assert rc == 1 and "overwrite the input" in err


def test_topic_choice_and_print_config(tmp_path, capsys):
    m = motion(n=900, seed=5)
    two = write_mcap(tmp_path / "two.mcap", {"/imu_left": m, "/imu_right": m}, mag_topic="/mag")
    rc, out, err = _run(capsys, ["replay", two, "--imu-topic", "/imu_right", "--rerun", "none"])
    assert rc == 0, err
    assert "(topic /imu_right)" in out and "magnetometer 900" in out
    (tmp_path / "mine.toml").write_text('[filter]\nmag_noise = 0.1\nconvention = "jpl"\n')
    rc, out, _ = _run(
        capsys,
        ["replay", two, "--print-config", "--config", tmp_path / "mine.toml", "--error", "global", "--6d"],
    )
    assert rc == 0
    cfg = FilterConfig.from_dict(tomllib.loads(out)["filter"])
    assert cfg == FilterConfig(mag_noise=0.1, convention="jpl", error="global", use_mag=False)
    assert "# command: esekf replay" in out and f"# log: {two.resolve()}" in out
    rc, out, _ = _run(capsys, ["config"])
    assert rc == 0 and FilterConfig.from_dict(tomllib.loads(out)["filter"]) == FilterConfig()
    rc, out, _ = _run(capsys, ["config", "--default"])
    assert rc == 0 and out == DEFAULT_TOML.read_text()


def test_default_config_file_is_the_defaults():
    """esekf/default_config.toml holds exactly FilterConfig()'s values, each with a comment."""
    text = DEFAULT_TOML.read_text()
    table = tomllib.loads(text)["filter"]
    default = FilterConfig()
    stale = "esekf/default_config.toml is stale: run scripts/write_default_config.py"
    assert set(table) == {f.name for f in fields(FilterConfig)}, stale
    for f in fields(FilterConfig):
        assert table[f.name] == getattr(default, f.name), (f.name, stale)
        assert type(table[f.name]) is type(getattr(default, f.name)), f.name
    assert load_config(DEFAULT_TOML) == default
    lines = text.splitlines()
    for f in fields(FilterConfig):
        k = next(i for i, line in enumerate(lines) if line.startswith(f"{f.name} = "))
        assert lines[k - 1].startswith("# ") and len(lines[k - 1]) > 4, f"no comment above {f.name}"
    # The file is what the generator writes from esekf/config.py (comments included).
    spec = importlib.util.spec_from_file_location(
        "write_default_config", ROOT / "scripts/write_default_config.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.render() == text, "run scripts/write_default_config.py"


def test_help_imports_nothing_heavy():
    code = (
        "import sys, io, contextlib\n"
        "from esekf.cli import main\n"
        "for argv in (['--help'], ['replay', '--help'], ['info', '--help'], ['evaluate', '--help'],\n"
        "             ['convert', '--help'], ['config', '--help']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "        assert main(argv) == 0, argv\n"
        "    assert 'usage: esekf' in out.getvalue(), argv\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in\n"
        "               ('numpy', 'numba', 'scipy', 'mcap', 'rerun', 'pyarrow', 'quatlib'))\n"
        "print(heavy)\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], env=cli_env(), capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"
    p = subprocess.run([*CLI, "--version"], env=cli_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.startswith("esekf ")


def test_rerun_option_gives_back_a_swallowed_log(tmp_path, capsys, monkeypatch):
    """`--rerun MODE LOG`: argparse hands LOG to --rerun; replay takes it back as the log."""
    path = write_csv(tmp_path / "small.csv", motion(n=600, seed=6))
    monkeypatch.chdir(tmp_path)
    rc, out, err = _run(capsys, ["replay", "--rerun", "none", path])
    assert rc == 0, err
    assert "small.csv" in out and not list(tmp_path.glob("*.rrd"))
    rc, out, err = _run(capsys, ["replay", "--rerun", "save", path])
    assert rc == 0, err
    assert (tmp_path / "small.rrd").is_file() and f"rerun {tmp_path / 'small.rrd'}" in out
    rc, _, err = _run(capsys, ["replay", "--rerun", "save", "out.rrd", path, "extra.csv"])
    assert rc == 2 and "unexpected" in err


def test_a_run_builds_only_its_own_subcommand_with_the_same_meaning(capsys):
    """main() gives each subcommand's options only to that one; its help and its parsed
    arguments are those of the whole command line."""
    from esekf.cli import build_parser
    from esekf.commands import COMMANDS

    for name in COMMANDS:
        helps = []
        for parser in (build_parser(), build_parser(name)):
            with pytest.raises(SystemExit):
                parser.parse_args([name, "--help"])
            helps.append(capsys.readouterr().out)
        assert helps[0] == helps[1] and f"usage: esekf {name}" in helps[0]
    argv = ["replay", "x.mcap", "--rerun", "none", "--out", "a.csv", "--out", "b.mcap", "-q", "--smooth"]
    whole, own = (vars(p.parse_args(argv)) for p in (build_parser(), build_parser("replay")))
    assert {k: v for k, v in whole.items() if k != "_subparser"} == {
        k: v for k, v in own.items() if k != "_subparser"
    }
    assert whole["out"] == ["a.csv", "b.mcap"] and whole["smooth"]
