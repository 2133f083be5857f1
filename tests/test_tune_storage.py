"""Many `esekf tune` workers on one study, started independently and at the same moment on a
new study: a journal file and SQLite (one machine) and a real PostgreSQL server (many machines).

Each round starts separate `esekf tune` processes (not forked by one parent) on a study that
does not exist yet, so that they all create the storage's schema and the study at once: the
moment optuna's own SQLite creation fails in most rounds ("table studies already exists",
"UNIQUE constraint failed: alembic_version"). Every worker must succeed and the study must
hold every trial they ran.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import optuna
import pytest
from cli_logs import CLI, cli_env, motion, run_cli, write_csv

from esekf.config import FilterConfig
from esekf.tune_space import DEFAULT_SPACE
from esekf.tune_storage import describe, journal_path, open_storage

ROUNDS = 3
WORKERS = 3
TRIALS = 6
BATCH = 2
PARAMS = ("acc_noise", "mag_noise")


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    return write_csv(tmp_path_factory.mktemp("logs") / "log.csv", motion(n=500, seed=3))


def start_workers(log: Path, storage: str, study: str, cwd: Path) -> list[subprocess.Popen]:
    args = [
        "tune",
        str(log),
        "--trials",
        str(TRIALS),
        "--batch",
        str(BATCH),
        "--folds",
        "0",
        "--params",
        ",".join(PARAMS),
        "--storage",
        storage,
        "--study",
        study,
        "-q",
    ]
    env = cli_env()
    return [
        subprocess.Popen(
            [*CLI, *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(WORKERS)
    ]


def check_round(workers: list[subprocess.Popen], storage: str, study: str) -> None:
    outcomes = []
    for w in workers:
        try:
            _, err = w.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            w.kill()
            _, err = w.communicate()
        outcomes.append((w.returncode, err))
    failed = [f"exit {rc}: {err.strip()[-600:]}" for rc, err in outcomes if rc != 0]
    assert not failed, f"{len(failed)} of {WORKERS} workers failed on {describe(storage)}:\n" + "\n".join(
        failed
    )
    st = open_storage(storage)
    names = [s.study_name for s in optuna.get_all_study_summaries(st)]
    assert names.count(study) == 1, names  # one study, not one per worker
    trials = optuna.load_study(study_name=study, storage=st).get_trials(deepcopy=False)
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials), [t.state for t in trials]
    # The study holds what every worker ran and nothing else: each worker stops asking once
    # the study is full, so at most (workers - 1) batches in flight overshoot it.
    assert TRIALS <= len(trials) <= TRIALS + (WORKERS - 1) * BATCH
    assert sorted(t.number for t in trials) == list(range(len(trials)))
    pids = {w.pid for w in workers}
    assert {t.user_attrs["worker_pid"] for t in trials} <= pids
    # the starting configuration is tried once, by whichever worker created the study
    base = FilterConfig()
    start = {k: getattr(base, k) for k in PARAMS}
    assert all(DEFAULT_SPACE[k].low <= v <= DEFAULT_SPACE[k].high for k, v in start.items())
    assert sum(t.params == start for t in trials) == 1


def new_storage(kind: str, k: int, tmp_path: Path, request) -> str:
    if kind == "journal":
        return str(tmp_path / f"round{k}.log")
    if kind == "sqlite":
        return f"sqlite:///{tmp_path / f'round{k}.db'}"
    return request.getfixturevalue("postgres").new_database(f"round{k}_{tmp_path.name[-8:]}")


@pytest.mark.parametrize("kind", ["journal", "sqlite", "postgresql"])
def test_simultaneous_workers_on_a_new_study_all_succeed(kind, log_path, tmp_path, request):
    for k in range(ROUNDS):
        storage = new_storage(kind, k, tmp_path, request)
        check_round(start_workers(log_path, storage, f"shared-{k}", tmp_path), storage, f"shared-{k}")


def test_journal_files_are_named_by_suffix_or_scheme(tmp_path):
    assert journal_path("study.log") == "study.log"
    assert journal_path("runs/study.journal") == "runs/study.journal"
    assert journal_path("journal:///abs/study.txt") == "/abs/study.txt"
    assert journal_path("journal:rel.txt") == "rel.txt"
    assert journal_path("sqlite:///study.log") is None  # a URL is a URL, whatever it ends in
    assert journal_path("study.db") is None
    st = open_storage(str(tmp_path / "s.journal"))
    optuna.create_study(storage=st, study_name="x").optimize(lambda t: t.suggest_float("a", 0, 1), 2)
    again = optuna.load_study(study_name="x", storage=open_storage(f"journal:{tmp_path / 's.journal'}"))
    assert len(again.trials) == 2


def test_storages_that_cannot_be_opened_are_one_line_errors(tmp_path, log_path):
    cases = {
        str(tmp_path / "missing" / "study.log"): "does not exist",
        f"sqlite:///{tmp_path / 'missing' / 'study.db'}": "does not exist",
        "study.db": "expected a journal file",
        "journal:": "no file name",
        "postgresql://me:secret@/nodb?host=/nonexistent-socket-dir": "cannot open",
        "nosuchdb://host/db": "unknown kind of database",
        "post gres://x": "not a database URL",
        "postgresql://h:port/db": "not a database URL",
    }
    for storage, words in cases.items():
        with pytest.raises(ValueError) as e:
            open_storage(storage)
        msg = str(e.value)
        assert words in msg and "\n" not in msg and "secret" not in msg, (storage, msg)
    r = run_cli(["tune", log_path, "--trials", "2", "--storage", tmp_path / "missing" / "s.log"], tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f"esekf: error: --storage {tmp_path / 'missing' / 's.log'}: "
        f"folder {tmp_path / 'missing'} does not exist"
    ]


# ----------------------------------------------------------------------------- PostgreSQL


class Postgres:
    """A PostgreSQL server of its own: the binaries pgserver's wheel carries, a fresh data
    folder, listening only on a Unix socket in that folder (no TCP port, nothing shared).

    PostgreSQL refuses to run as root; as root the binaries are copied where another user
    can run them and the server runs as "nobody".
    """

    def __init__(self) -> None:
        spec = importlib.util.find_spec("pgserver")
        if spec is None or not spec.submodule_search_locations:
            pytest.skip("pgserver is not installed (pip install -e .[test]): no PostgreSQL server to test on")
        if importlib.util.find_spec("psycopg") is None:
            pytest.skip("psycopg is not installed (pip install -e .[test])")
        pkg = Path(spec.submodule_search_locations[0])
        self.root = Path(tempfile.mkdtemp(prefix="esekf-pg-"))  # short: socket paths are limited
        self.proc = None
        self.run_as = {}
        try:
            bin_dir = pkg / "pginstall" / "bin"
            if os.geteuid() == 0:
                import pwd

                try:
                    who = pwd.getpwnam("nobody")
                except KeyError:
                    pytest.skip("running as root and there is no user 'nobody' to run PostgreSQL as")
                self.root.chmod(0o755)
                # the binaries find their libraries at $ORIGIN/../../../pgserver.libs
                site = self.root / "site"
                shutil.copytree(pkg / "pginstall", site / "pgserver" / "pginstall", symlinks=True)
                if (pkg.parent / "pgserver.libs").is_dir():
                    shutil.copytree(pkg.parent / "pgserver.libs", site / "pgserver.libs", symlinks=True)
                bin_dir = site / "pgserver" / "pginstall" / "bin"
                self.run_as = {"user": who.pw_uid, "group": who.pw_gid, "extra_groups": []}
            data, self.socket_dir = self.root / "data", self.root / "sock"
            for d in (data, self.socket_dir):
                d.mkdir()
                if self.run_as:
                    os.chown(d, self.run_as["user"], self.run_as["group"])
            r = subprocess.run(
                [bin_dir / "initdb", "-D", data, "-U", "postgres", "--auth=trust", "-E", "utf8", "--no-sync"],
                cwd=self.root,
                capture_output=True,
                text=True,
                timeout=120,
                **self.run_as,
            )
            if r.returncode != 0:
                pytest.skip(f"PostgreSQL's initdb cannot run here: {r.stderr.strip()[-300:]}")
            logf = open(self.root / "server.log", "w")  # open while the server runs
            self.proc = subprocess.Popen(
                [bin_dir / "postgres", "-D", data, "-k", self.socket_dir, "-h", "", "-F"],
                cwd=self.root,
                stdout=logf,
                stderr=subprocess.STDOUT,
                **self.run_as,
            )
            self._wait_ready()
        except BaseException:
            self.stop()
            raise

    def _connect(self):
        import psycopg

        return psycopg.connect(
            host=str(self.socket_dir), user="postgres", dbname="postgres", connect_timeout=5, autocommit=True
        )

    def _wait_ready(self) -> None:
        import psycopg

        deadline = time.monotonic() + 60
        while True:
            try:
                self._connect().close()
                return
            except psycopg.OperationalError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    tail = (self.root / "server.log").read_text()[-400:]
                    pytest.skip(f"the PostgreSQL server did not start here: {tail.strip()}")
                time.sleep(0.1)

    def new_database(self, name: str) -> str:
        """A new, empty database; the storage URL a user would give --storage."""
        with self._connect() as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return f"postgresql://postgres@/{name}?host={self.socket_dir}"

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # fast shutdown: disconnects clients
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture(scope="module")
def postgres():
    server = Postgres()
    yield server
    server.stop()
