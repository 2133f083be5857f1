"""The native library (esekf.native): numba's compiled entry points loaded with ctypes.

One library is built here, in a folder of this module's own; the truth is numba's
dispatcher itself: every output bit for bit, on the bundled sample and on a simulated 9D
log with an aiding stream. Each defence (a broken file, a library built for another key,
no C compiler) gets a library or an environment made to trigger it, and a warm replay is
checked, in a fresh interpreter, to import no numba at all.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from cli_logs import cli_env

from esekf import native
from esekf.config import FilterConfig
from esekf.paths import sample_log
from esekf.readers import read_log
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc) to link the library")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The library, built once into a folder of its own; ESEKF_NATIVE on while a test runs."""
    from esekf import native_build

    folder = tmp_path_factory.mktemp("native")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(native.ENV, "1")
        mp.setenv(native.DIR_ENV, str(folder))
        native.forget()
        so = native_build.build()
        assert so is not None and so.is_file(), list(folder.iterdir())
    native.forget()
    return folder


@pytest.fixture
def on(built, monkeypatch):
    monkeypatch.setenv(native.ENV, "1")
    monkeypatch.setenv(native.DIR_ENV, str(built))
    native.forget()
    yield built
    native.forget()


def _arrays(obj, prefix=""):
    out = {}
    for k, v in vars(obj).items():
        if isinstance(v, np.ndarray):
            out[prefix + k] = v
    return out


def _native_and_numba(monkeypatch, log, config=None):
    assert native.library() is not None, "the library was not loaded"
    assert isinstance(native.entry("run_log_plain"), native.NativeEntry)
    a = run_filter(log, config, store_cov=True)
    monkeypatch.setenv(native.ENV, "0")
    assert not isinstance(native.entry("run_log_plain"), native.NativeEntry)
    b = run_filter(log, config, store_cov=True)
    monkeypatch.setenv(native.ENV, "1")
    return a, b


def _same(a, b) -> None:
    pa = {**_arrays(a), **{f"aid{i}.{k}": v for i, s in enumerate(a.aids) for k, v in _arrays(s).items()}}
    pb = {**_arrays(b), **{f"aid{i}.{k}": v for i, s in enumerate(b.aids) for k, v in _arrays(s).items()}}
    assert pa.keys() == pb.keys() and len(pa) > 10
    for k in pa:
        assert pa[k].shape == pb[k].shape and pa[k].tobytes() == pb[k].tobytes(), k


def test_native_gives_numbas_numbers_bit_for_bit_on_the_sample(on, monkeypatch):
    a, b = _native_and_numba(monkeypatch, read_log(sample_log()))
    _same(a, b)
    assert np.isfinite(a.q_wb).all()


def test_native_gives_numbas_numbers_bit_for_bit_on_a_simulated_9d_log_with_an_aid(on, monkeypatch):
    sim = simulate(SimConfig(duration_s=60.0, seed=5, aid_rate_hz=20.0, aid_gaps=1, aid_gap_s=2.0,
                             aid_yaw_offset_deg=30.0, mag_hard_iron_ut=(20.0, -10.0, 5.0)))  # fmt: skip
    log = dataclasses.replace(sim.log, aids=(sim.aid,))
    config = FilterConfig().with_overrides(mag_offset_sigma=5.0)  # the offset's record columns too
    a, b = _native_and_numba(monkeypatch, log, config)
    assert len(a.aids) == 1 and a.aids[0].used.any()
    assert a.mag_offset is not None and np.abs(a.mag_offset).max() > 0.0
    _same(a, b)


def _smoothed_native_and_numba(monkeypatch, log, config=None):
    from esekf.smoother import smooth

    assert all(isinstance(native.entry(n), native.NativeEntry) for n in native.SMOOTHER_ENTRIES)
    a = smooth(log, config)
    monkeypatch.setenv(native.ENV, "0")
    assert not any(isinstance(native.entry(n), native.NativeEntry) for n in native.SMOOTHER_ENTRIES)
    b = smooth(log, config)
    monkeypatch.setenv(native.ENV, "1")
    return a, b


def test_native_smooths_the_sample_bit_for_bit_as_numba(on, monkeypatch):
    """9D without aiding: every pass (RTS, the reversed filter, the fusion, the heading swap
    of the midpoint) and the slow forward heading."""
    a, b = _smoothed_native_and_numba(monkeypatch, read_log(sample_log()))
    assert a.meta["smoothed"] == "average" and np.isfinite(a.q_wb).all()
    _same(a, b)


def test_native_smooths_a_6d_global_error_log_with_an_aid_bit_for_bit_as_numba(on, monkeypatch):
    sim = simulate(SimConfig(duration_s=40.0, seed=7, aid_rate_hz=10.0, aid_gaps=1, aid_gap_s=2.0,
                             aid_yaw_offset_deg=20.0))  # fmt: skip
    log = dataclasses.replace(sim.log, aids=(sim.aid,))
    a, b = _smoothed_native_and_numba(monkeypatch, log, FilterConfig(use_mag=False, error="global"))
    assert len(a.aids) == 1 and a.aids[0].used.any()
    _same(a, b)


def test_the_csv_cells_are_numbas_bytes(on, monkeypatch):
    from esekf.writers.csv_text import format_rows

    rng = np.random.default_rng(1)
    rows = np.concatenate([rng.normal(size=(200, 5)) * 10.0 ** rng.integers(-20, 20, size=(200, 5)),
                           [[np.nan, np.inf, -0.0, 1e300, 5e-324]]])  # fmt: skip
    rows[:, 0] = np.round(rows[:, 0] * 1e6)
    is_int = np.array([True, False, False, False, False])
    text = bytes(format_rows(rows, is_int))
    monkeypatch.setenv(native.ENV, "0")
    assert bytes(format_rows(rows, is_int)) == text
    lines = text.decode().splitlines()
    assert lines[5].split(",")[1] == f"{rows[5, 1]:.17g}"


def _copy_as(real: str, k: str) -> None:
    """The library built for key real and its manifest under key k's names, the manifest
    saying k."""
    so, manifest = native.paths(real)
    so_k, manifest_k = native.paths(k)
    shutil.copyfile(so, so_k)
    meta = json.loads(manifest.read_text())
    meta["key"] = k
    manifest_k.write_text(json.dumps(meta))


def test_a_broken_library_falls_back_to_numba(on, monkeypatch, tmp_path):
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    native.forget()
    monkeypatch.setattr(native, "key", lambda: "f" * 64)
    # the manifest is right, the library is not an ELF file
    so, manifest = native.paths()
    so.write_bytes(b"\x7fELF not really")
    manifest.write_text(json.dumps({"format": native.FORMAT, "key": "f" * 64, "entries": {}}))
    assert native.library() is None
    assert not isinstance(native.entry("run_log_plain"), native.NativeEntry)


def test_a_library_built_for_another_key_is_not_loaded(on, monkeypatch):
    """A stale library renamed to this key's file, its manifest claiming this key: the key
    compiled into it differs, so it is refused, and the run is numba's."""
    real = native.key()
    stale = "0" * 64
    monkeypatch.setattr(native, "key", lambda: stale)
    _copy_as(real, stale)  # the real library (key `real` inside) under the stale key's names
    native.forget()
    assert native.library() is None
    log = read_log(sample_log())
    res = run_filter(log)
    monkeypatch.setattr(native, "key", lambda: real)
    native.forget()
    assert native.library() is not None
    assert res.q_wb.tobytes() == run_filter(log).q_wb.tobytes()
    for path in native.paths(stale):
        path.unlink()


def test_without_a_c_compiler_nothing_is_built(on, monkeypatch, tmp_path):
    from esekf import compiled, native_build

    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path / "lib"))
    native.forget()
    assert not native_build.possible()
    assert native_build.build() is None
    compiled.load(enabled=False)  # loads numba's code, tries no build
    assert not (tmp_path / "lib").exists() or not list((tmp_path / "lib").iterdir())
    assert native.library() is None


def test_a_failed_build_is_not_tried_again(on, monkeypatch, tmp_path):
    from esekf import native_build

    fake = tmp_path / "bin"
    fake.mkdir()
    cc = fake / "cc"
    cc.write_text("#!/bin/sh\necho 'cc: cannot link' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path / "lib"))
    native.forget()
    assert native_build.possible()
    assert native_build.build() is None
    so, manifest = native.paths()
    assert not so.exists() and not manifest.exists()
    assert "cannot link" in so.with_suffix(".failed").read_text()
    assert not so.with_suffix(".retry").exists()
    assert not native_build.possible()


def test_a_build_that_failed_for_a_passing_reason_is_tried_again_later(on, monkeypatch, tmp_path):
    """A file gone from under the build (a temporary folder removed while it ran) is no
    reason never to build again: noted in a .retry file, not tried while that is younger
    than RETRY_S, tried once it is older, and the note goes once a build succeeds."""
    import os
    import time

    from esekf import native_build

    calls = []

    def vanished():
        calls.append(1)
        raise FileNotFoundError(2, "No such file or directory")

    monkeypatch.setenv(native.DIR_ENV, str(tmp_path / "lib"))
    native.forget()
    real = native_build.sample_calls
    monkeypatch.setattr(native_build, "sample_calls", vanished)
    assert native_build.build() is None
    so, manifest = native.paths()
    assert not so.exists() and not manifest.exists() and not so.with_suffix(".failed").exists()
    retry = so.with_suffix(".retry")
    assert "FileNotFoundError" in retry.read_text()
    assert not native_build.possible()
    assert native_build.build() is None and len(calls) == 1  # not tried again yet
    old = time.time() - native_build.RETRY_S - 1.0
    os.utime(retry, (old, old))
    assert native_build.possible()
    monkeypatch.setattr(native_build, "sample_calls", real)
    assert native_build.build() == so and so.is_file()
    assert not retry.exists()


def test_a_library_that_does_not_load_is_not_installed(on, monkeypatch, tmp_path):
    """A symbol the compiled code needs that the C part does not define (here the smoother
    passes' allocation) links, but fails to load: the build says so and installs nothing."""
    from esekf import native_build

    missing = native_build._RUNTIME_C.replace("void *NRT_MemInfo_alloc_aligned(", "void *esekf_unused(")
    assert missing != native_build._RUNTIME_C
    monkeypatch.setattr(native_build, "_RUNTIME_C", missing)
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path / "lib"))
    native.forget()
    assert native_build.build() is None
    so, manifest = native.paths()
    assert not so.exists() and not manifest.exists()
    assert "NRT_MemInfo_alloc_aligned" in so.with_suffix(".failed").read_text()
    assert not native_build.possible()


_REPLAY = (
    "import sys\n"
    "from esekf.cli import main\n"
    "assert main(['replay', *sys.argv[2:], '--rerun', 'none', '--out', sys.argv[1], '-q']) == 0\n"
    "print('numba' in sys.modules, 'esekf.kernel.jit' in sys.modules, 'importlib.metadata' in sys.modules)\n"
)


def _replays(env, tmp_path, *args: str, metadata: bool = False) -> None:
    """The replay with the library (no numba; no importlib.metadata unless metadata, since
    numba's version is read beside its package), then with ESEKF_NATIVE=0 (numba's code):
    the same CSV bytes."""
    env = dict(env, ESEKF_NATIVE="1")
    p = subprocess.run([sys.executable, "-c", _REPLAY, str(tmp_path / "n.csv"), *args], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[:2] == ["False", "False"]
    assert metadata or p.stdout.split()[2] == "False"
    env["ESEKF_NATIVE"] = "0"
    p = subprocess.run([sys.executable, "-c", _REPLAY, str(tmp_path / "j.csv"), *args], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[:2] == ["True", "True"]  # ESEKF_NATIVE=0: numba's code
    assert (tmp_path / "n.csv").read_bytes() == (tmp_path / "j.csv").read_bytes()


def test_a_warm_replay_imports_no_numba_and_writes_numbas_bytes(on, tmp_path):
    _replays(dict(cli_env(), ESEKF_NATIVE_DIR=str(on)), tmp_path)


def test_a_warm_smoothed_replay_with_an_aid_imports_no_numba_and_writes_numbas_bytes(on, tmp_path):
    from esekf.writers.ros2_log import write_ros2_log

    sim = simulate(SimConfig(duration_s=30.0, seed=3, aid_rate_hz=10.0, aid_yaw_offset_deg=30.0))
    log = write_ros2_log(sim.log, tmp_path / "sim.mcap", aids=[sim.aid])
    env = dict(cli_env(), ESEKF_NATIVE_DIR=str(on))
    # (scipy, which the smoother's heading filter imports, reads package metadata itself)
    _replays(env, tmp_path, str(log), "--aid-topic", sim.aid.name, "--smooth", metadata=True)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_run_without_the_library_starts_its_build_and_says_nothing(on, monkeypatch, tmp_path):
    """With the library there, loading says nothing and starts nothing; without it (numba's
    cache warm), the run starts one build in a process of its own and says nothing either
    (its output is not kept waiting: the compile notice is for numba's compile alone)."""
    from esekf import compiled, native_build

    term = _Terminal()
    started = []
    monkeypatch.setattr(native_build, "start", lambda k=None: started.append(k) or True)
    compiled.load(stream=term)
    assert term.getvalue() == "" and started == []
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    native.forget()
    compiled.load(stream=term)
    assert term.getvalue() == ""
    assert started == [None]


def test_a_build_under_way_is_not_started_twice(monkeypatch, tmp_path):
    """A fresh lock file beside the library: no second builder. A stale one (a builder that
    died): a builder is started, and it takes the lock."""
    import os
    import time

    from esekf import native_build

    monkeypatch.setenv(native.ENV, "1")
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    native.forget()
    spawned = []
    monkeypatch.setattr(native_build.subprocess, "Popen", lambda args, **kw: spawned.append(args))
    lock = native_build._lock(native.key())
    lock.write_text("1")
    assert native_build.start() is False and spawned == []
    old = time.time() - native_build.LOCK_STALE_S - 1.0
    os.utime(lock, (old, old))
    assert native_build.start() is True
    assert spawned == [[sys.executable, "-m", "esekf.native_build", native.key()]]
    assert time.time() - lock.stat().st_mtime < 60.0
    native.forget()


def test_the_background_build_writes_a_library_that_loads(monkeypatch, tmp_path):
    """The real detached builder (python -m esekf.native_build KEY), as a run starts it:
    it writes the library, releases its lock, and the library loads."""
    import time

    from esekf import native_build

    monkeypatch.setenv(native.ENV, "1")
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    native.forget()
    assert native_build.start() is True
    lock = native_build._lock(native.key())
    deadline = time.time() + 900.0
    while lock.exists() and time.time() < deadline:
        time.sleep(1.0)
    assert not lock.exists(), "the builder did not finish"
    native.forget()
    assert native.library() is not None, lock.with_suffix(".log").read_text()
    native.forget()
