"""Ctrl-C on `esekf tune --jobs 2` ends as it does with one job: "esekf: interrupted", exit 130,
no traceback from any worker, no worker left running, no trial left "running" in the study."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import optuna
import pytest
from cli_logs import CLI, cli_env, motion, sigint_as_a_terminal_gives_it, write_csv

from esekf.tune_storage import open_storage


def worker_trials(storage: str, path: Path) -> dict[int, int]:
    """Finished trials per worker process id, read while the workers write."""
    if storage.startswith("sqlite:"):
        # read-only, and only once the tuner has made the schema (opening the storage the
        # optuna way would create it)
        if not path.exists():
            return {}
        try:
            with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5) as db:
                rows = db.execute(
                    "SELECT a.value_json FROM trial_user_attributes a JOIN trials t USING (trial_id) "
                    "WHERE a.key = 'worker_pid' AND t.state = 'COMPLETE'"
                ).fetchall()
        except sqlite3.Error:
            return {}
        pids = [int(v) for (v,) in rows]
    else:
        try:
            study = optuna.load_study(study_name="s", storage=open_storage(storage))
        except KeyError:  # not created yet
            return {}
        pids = [t.user_attrs["worker_pid"] for t in study.get_trials(deepcopy=False) if t.state.is_finished()]
    return {p: pids.count(p) for p in set(pids)}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize(
    ("kind", "whom"),
    [("journal", "group"), ("sqlite", "parent")],
    ids=["ctrl-c-journal", "sigint-to-the-parent-sqlite"],
)
def test_interrupting_two_jobs_ends_in_one_line_and_exit_130(kind, whom, tmp_path):
    """group: the terminal's Ctrl-C, SIGINT to every process of the foreground group;
    parent: `kill -INT` of the esekf process alone (its worker must not outlive it)."""
    log = write_csv(tmp_path / "log.csv", motion(n=500, seed=4))
    path = tmp_path / ("study.log" if kind == "journal" else "study.db")
    storage = str(path) if kind == "journal" else f"sqlite:///{path}"
    args = ["tune", log, "--jobs", "2", "--trials", "100000", "--batch", "2", "--folds", "0"]
    args += ["--params", "acc_noise", "--storage", storage, "--study", "s", "-q"]
    proc = subprocess.Popen(
        [*CLI, *map(str, args)],
        cwd=tmp_path,
        env=cli_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell gives a foreground job
        preexec_fn=sigint_as_a_terminal_gives_it,
    )
    try:
        # interrupt only once both processes are running trials
        deadline = time.monotonic() + 240
        while len(counts := worker_trials(storage, path)) < 2:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, f"the workers did not start trials: {counts}"
            time.sleep(0.2)
        (child,) = set(counts) - {proc.pid}
        if whom == "group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("esekf tune --jobs 2 did not stop within 60 s of SIGINT")
        assert proc.returncode == 130, err
        assert err.strip().splitlines() == ["esekf: interrupted"], err
        deadline = time.monotonic() + 10
        while alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(child), "the worker process outlived esekf"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    trials = optuna.load_study(study_name="s", storage=open_storage(storage)).get_trials(deepcopy=False)
    running = [t.number for t in trials if t.state == optuna.trial.TrialState.RUNNING]
    assert not running, f"trials {running} were left running"
