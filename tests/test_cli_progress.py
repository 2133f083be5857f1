"""The progress bar: drawn only on a terminal, cleared when done, silent otherwise."""

from __future__ import annotations

import io

from esekf.progress import Progress


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_draws_on_a_terminal_and_clears_its_line():
    term = FakeTerminal()
    bar = Progress("filter", stream=term)
    bar.INTERVAL_S = 0.0
    bar(50, 200)
    bar(200, 200)
    bar.close()
    text = term.getvalue()
    assert "filter" in text and " 25.0%" in text and "100.0%" in text
    assert "#" * 30 in text and "[" + "#" * 8 + "-" * 22 + "]" in text  # 25% of 30 cells, rounded
    assert text.endswith("\r")  # the line is blanked for the summary that follows


def test_silent_when_not_a_terminal_or_switched_off():
    pipe = io.StringIO()
    with Progress("filter", stream=pipe) as bar:
        bar(1, 2)
        bar(2, 2)
    assert pipe.getvalue() == ""
    term = FakeTerminal()
    with Progress("filter", stream=term, enabled=False) as bar:  # --quiet
        bar(2, 2)
    assert term.getvalue() == ""


def test_redraws_at_most_ten_times_a_second():
    term = FakeTerminal()
    bar = Progress("filter", stream=term)
    for k in range(1, 10_001):
        bar(k, 10_000)
    assert term.getvalue().count("\r") < 50  # not once per call; the last call always draws
    assert "100.0%" in term.getvalue()


# -- the compile notice ----------------------------------------------------------------------
def _import_kernel(path, name="h7_notice_kernel"):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


KERNEL_SRC = """
from numba import njit


@njit(cache=True)
def twice(x):
    return 2.0 * x
"""


def test_compile_notice_on_a_cold_cache_only(tmp_path, monkeypatch):
    """A real numba cache, cold then warm: the notice comes only when compiling."""
    import esekf.compiled as compiled

    path = tmp_path / "h7_notice_kernel.py"
    path.write_text(KERNEL_SRC)
    cold = _import_kernel(path).twice
    assert compiled.is_cached(cold) is False
    monkeypatch.setattr(compiled, "_calls", lambda smoother, csv=False, general=False: [(cold, (1.0,))])
    term = FakeTerminal()
    compiled.load(stream=term)
    assert term.getvalue() == compiled.NOTICE + "\n"
    warm = _import_kernel(path).twice  # a new process would see the same cache
    assert compiled.is_cached(warm) is True
    monkeypatch.setattr(compiled, "_calls", lambda smoother, csv=False, general=False: [(warm, (1.0,))])
    term = FakeTerminal()
    compiled.load(stream=term)
    assert term.getvalue() == ""
    # not on a pipe, nor with --quiet
    other = _import_kernel(path, "other").twice
    monkeypatch.setattr(compiled, "_calls", lambda smoother, csv=False, general=False: [(other, (1.0,))])
    pipe = io.StringIO()
    compiled.load(stream=pipe)
    term = FakeTerminal()
    compiled.load(stream=term, enabled=False)
    assert pipe.getvalue() == "" and term.getvalue() == ""


def test_compile_notice_after_a_second_when_the_cache_cannot_be_read(monkeypatch):
    import time

    import esekf.compiled as compiled

    monkeypatch.setattr(compiled, "is_cached", lambda f: None)
    monkeypatch.setattr(compiled, "AFTER_S", 0.2)
    for seconds, expected in ((1.0, compiled.NOTICE + "\n"), (0.0, "")):
        monkeypatch.setattr(
            compiled, "_calls", lambda smoother, csv=False, general=False, s=seconds: [(time.sleep, (s,))]
        )
        term = FakeTerminal()
        compiled.load(stream=term)
        time.sleep(0.3)  # a timer left running would write now
        assert term.getvalue() == expected


def test_load_leaves_every_kernel_of_a_run_cached():
    """load()'s zero-sample calls reach the functions the runs use: afterwards numba's
    cache holds each (so the notice's check is about the functions that matter)."""
    import esekf.compiled as compiled

    compiled.load(smoother=True, csv=True, enabled=False)
    calls = compiled._calls(True, csv=True)
    assert len(calls) == 7
    assert all(compiled.is_cached(f) for f, _ in calls)


def test_replay_on_a_terminal_shows_its_bars(tmp_path):
    """The real command on a pseudo-terminal: bars drawn (and cleared) on stderr, the
    summary on stdout; the compiled filter is cached by now, so no compile notice."""
    import os
    import pty
    import subprocess

    from cli_logs import CLI, cli_env

    from esekf.compiled import NOTICE

    master, slave = pty.openpty()
    proc = subprocess.run(
        [*CLI, "replay", "--rerun", "none", "--smooth"],
        stderr=slave, stdout=subprocess.PIPE, env=cli_env(), cwd=tmp_path, timeout=600,
    )
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    text = err.decode()
    assert proc.returncode == 0, text
    assert "smooth" in text and "100.0%" in text
    assert NOTICE not in text
    assert b"samples" in proc.stdout


# -- work that cannot count its steps: what runs, for how long -------------------------------
def test_activity_says_what_runs_once_it_takes_long_and_clears_its_line():
    import time

    from esekf.progress import Activity

    term = FakeTerminal()
    with Activity("reading big.mcap", stream=term):
        time.sleep(0.05)
    assert term.getvalue() == ""  # quick work says nothing
    Activity.DELAY_S, saved = 0.1, Activity.DELAY_S
    try:
        term = FakeTerminal()
        with Activity("reading big.mcap", stream=term):
            time.sleep(0.8)
        text = term.getvalue()
        assert "reading big.mcap ... " in text and text.count("\r") >= 3  # redrawn, then cleared
        assert text.endswith("\r") and text.rsplit("\r", 2)[-2].strip() == ""
        pipe, quiet = io.StringIO(), FakeTerminal()
        for stream, enabled in ((pipe, True), (quiet, False)):
            with Activity("reading big.mcap", stream=stream, enabled=enabled):
                time.sleep(0.3)
        assert pipe.getvalue() == "" and quiet.getvalue() == ""
    finally:
        Activity.DELAY_S = saved


def test_mag_delay_estimate_reports_each_lag():
    from esekf.mag_delay import estimate_mag_delay
    from esekf.simulate import SimConfig, simulate

    log = simulate(SimConfig(duration_s=40.0, rate_hz=100.0, seed=3)).log
    calls = []
    estimate_mag_delay(log, progress=lambda d, t: calls.append((d, t)))
    lags = calls[-1][1]
    assert calls == [(k, lags) for k in range(1, lags + 1)] and lags >= 5
