"""Start-up: what a command imports, numba's set-up without the packages it only probes for,
the compile notice of a first run, and the program's exit without the interpreter's teardown.

Each check runs a fresh interpreter, since what is imported and how a process exits can only
be seen from a new one.
"""

from __future__ import annotations

import importlib.util
import os
import pty
import subprocess
import sys

from cli_logs import CLI, cli_env, motion, write_csv

# Packages a `--rerun none` replay has no use for (numba itself imports the top-level scipy
# package to check its version, so scipy's heavy subpackages are what is looked for).
UNUSED_BY_REPLAY = (
    "rerun", "optuna", "pandas", "pyarrow", "matplotlib", "cffi", "pycparser",
    "scipy.linalg", "scipy.sparse", "scipy.spatial", "scipy.optimize", "scipy.stats", "scipy.io",
)  # fmt: skip


def _python(code: str, *args: str, cwd=None, env=None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=cwd, env=env or cli_env(), capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def test_a_replay_without_rerun_imports_none_of_the_unused_packages(tmp_path):
    log = write_csv(tmp_path / "small.csv", motion(n=600, seed=3))
    code = (
        "import sys\n"
        "from esekf.cli import main\n"
        "assert main(['replay', sys.argv[1], '--rerun', 'none', '--out', 'x.csv', '-q']) == 0\n"
        f"unused = {UNUSED_BY_REPLAY!r}\n"
        "under = tuple(u + '.' for u in unused)\n"
        "print(sorted(m for m in sys.modules if m in unused or m.startswith(under)))\n"
        "print('numba' in sys.modules, 'esekf.kernel.loop' in sys.modules)\n"
    )
    p = _python(code, str(log), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    imported, ran = p.stdout.strip().splitlines()[-2:]
    assert imported == "[]"
    assert ran == "True True"  # the check above looked at a process that ran the filter
    assert (tmp_path / "x.csv").is_file()


def test_numbas_set_up_hides_its_probes_then_gives_them_back():
    """prepare(): numba sets up without scipy.linalg and cffi; afterwards both import as usual,
    and where one was imported before, it stays in use."""
    code = (
        "import sys\n"
        "from esekf import compiled\n"
        "if sys.argv[1] == 'before':\n"
        "    import scipy.linalg\n"
        "compiled.load(enabled=False)\n"
        "import numba.np.arraymath as am, numba.core.typing.cffi_utils as cu\n"
        "print('scipy.linalg' in sys.modules, 'cffi' in sys.modules, am._HAVE_BLAS, cu.SUPPORTED)\n"
        "assert not any(type(f).__name__ == '_Hide' for f in sys.meta_path)\n"
        "import importlib.util, scipy.linalg\n"
        "if importlib.util.find_spec('cffi') is not None:  # optional: numba does not require it\n"
        "    import cffi\n"
        "print('imported afterwards')\n"
    )
    p = _python(code, "fresh")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[:2] == ["False False False False", "imported afterwards"]
    p = _python(code, "before")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[0] == "True False True False"


def _on_a_terminal(cmd: list[str], cwd, env, timeout: float) -> tuple[int, str]:
    """Run cmd with stderr on a pseudo-terminal; (exit code, what it wrote there)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the other side closed: the process is done
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    return proc.wait(timeout=timeout), err.decode(errors="replace")


def test_a_first_run_says_it_compiles_before_it_does_and_compiles_the_same_filter(tmp_path):
    """An empty numba cache (a first run after install): the notice comes before the filter's
    progress, and the filter compiled there, with numba's probes hidden, gives the same
    estimates bit for bit as the one this process loads the usual way."""
    from esekf.compiled import NOTICE
    from esekf.config import FilterConfig
    from esekf.readers import read_log
    from esekf.run import run_filter
    from esekf.writers.csv_writer import read_estimates_csv

    log = write_csv(tmp_path / "small.csv", motion(n=600, seed=4))
    env = dict(cli_env(), NUMBA_CACHE_DIR=str(tmp_path / "empty-cache"))
    cmd = [*CLI, "replay", str(log), "--rerun", "none", "--out", "x.csv"]
    code, err = _on_a_terminal(cmd, tmp_path, env, timeout=900)
    assert code == 0, err
    assert NOTICE in err
    assert "filter" in err and err.index(NOTICE) < err.index("filter")
    assert list((tmp_path / "empty-cache").rglob("loop.run_log_plain-*.nbi")), "nothing was compiled there"
    # the defaults carry no extra states: the general copy of the loop is not compiled
    assert not list((tmp_path / "empty-cache").rglob("loop.run_log_general-*.nbi"))
    est = read_estimates_csv(tmp_path / "x.csv")
    here = run_filter(read_log(log), FilterConfig())
    for k, c in enumerate(("qw", "qx", "qy", "qz")):
        assert (est[c] == here.q_wb[:, k]).all(), c
    # the second run finds the cache: no notice
    code, err = _on_a_terminal([*cmd[:-2], "--out", "y.csv"], tmp_path, env, timeout=300)
    assert code == 0, err
    assert NOTICE not in err


# -- the program's exit ---------------------------------------------------------------------------
EXIT_PROBE = """
import atexit, sys, threading
from esekf.cli import entry

class Teardown:
    def __del__(self):
        sys.stderr.write("teardown ran\\n")

probe = Teardown()
atexit.register(lambda: sys.stdout.write("[exit handler ran]"))  # buffered: no newline
if sys.argv[1] == "thread":
    # alive until the ordinary exit begins (the interpreter's shutdown lets the main thread
    # go first, then joins the others), however long the command takes
    threading.Thread(target=threading.main_thread().join).start()
elif sys.argv[1] == "rerun":
    import rerun
sys.argv = ["esekf", *sys.argv[2:]]
entry()
"""


def _buffered_env() -> dict[str, str]:
    env = cli_env()
    env.pop("PYTHONUNBUFFERED", None)  # stdout on a pipe is then block-buffered, as usual
    return env


def test_the_program_exits_without_the_teardown_after_flushing_everything(capsys):
    from esekf.cli import main

    assert main(["config", "--default"]) == 0
    expected = capsys.readouterr().out
    assert len(expected) > 4096  # more than one buffer's worth
    p = _python(EXIT_PROBE, "plain", "config", "--default", env=_buffered_env())
    assert p.returncode == 0, p.stderr
    # stdout on a pipe (block-buffered) came out whole, what the exit handlers wrote included
    assert p.stdout == expected + "[exit handler ran]"
    assert "teardown ran" not in p.stderr


def test_the_exit_code_is_kept_and_a_running_thread_gets_the_ordinary_exit(tmp_path):
    p = _python(EXIT_PROBE, "plain", "replay", str(tmp_path / "missing.csv"), "--rerun", "none")
    assert p.returncode == 1
    assert "missing.csv" in p.stderr and "teardown ran" not in p.stderr
    p = _python(EXIT_PROBE, "plain", "replay", "--rerun", "bogus")
    assert p.returncode == 2 and "teardown ran" not in p.stderr
    for ordinary in ("thread", "rerun"):  # a thread to join; recordings that send as they are freed
        if ordinary == "rerun" and importlib.util.find_spec("rerun") is None:
            continue
        p = _python(EXIT_PROBE, ordinary, "config", "--default")
        assert p.returncode == 0, p.stderr
        assert p.stdout.endswith("[exit handler ran]") and "teardown ran" in p.stderr, ordinary


def test_python_m_esekf_runs_the_program(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "esekf", "--version"], env=cli_env(), capture_output=True, text=True,
        timeout=60, cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0 and p.stdout.startswith("esekf ")
