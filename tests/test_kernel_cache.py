"""numba's cache is keyed on every compiled source: an edit to an inlined file recompiles.

The package is copied to a temporary folder and run there in subprocesses, each with the
cache folder given explicitly, so the edits never touch the checkout and no other cache
answers.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DIRECT = re.compile(r"\bnjit\b|cache\s*=\s*True|numba\.jit\b")

# mag_delay._integrate inlines rot.py's qmul_h: the smallest compiled function (a second to
# compile, where the filter's loop takes a minute) that holds another file's code. Every
# compiled function carries the same stamp (the test below), the loop's included.
PROBE = """
import json, sys
import numpy as np
import esekf
from esekf.mag_delay import _integrate

assert esekf.__file__.startswith(sys.argv[1]), esekf.__file__
k = np.arange(400.0)[:, None]
gyr = np.hstack([np.sin(0.05 * k), np.cos(0.03 * k), 0.5 * np.sin(0.02 * k + 1.0)])
print(json.dumps(_integrate(gyr, np.full(400, 0.01)).tolist()[-1]))
"""


def _copy_package(dest: Path) -> Path:
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc")
    for pkg in ("esekf", "quatlib"):
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=ignore)
    return dest


def _run(tree: Path, cache: Path, code: str = PROBE) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", code, str(tree)]
    return subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=900)


def _final_attitude(tree: Path, cache: Path) -> list[float]:
    r = _run(tree, cache)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) == 1, f"{old!r} not found once in {path}"
    path.write_text(text.replace(old, new))


def test_editing_an_inlined_file_recompiles_with_a_warm_cache(tmp_path):
    tree = _copy_package(tmp_path / "tree")
    warm = tmp_path / "warm"
    before = _final_attitude(tree, warm)
    assert list(warm.rglob("mag_delay._integrate-*.nbi")), "the first run wrote no cache"
    # Hamilton's product with JPL's cross term on x: rot.py is inlined into mag_delay.py's
    # _integrate, whose own file does not change.
    _edit(
        tree / "esekf/kernel/rot.py",
        "pw * qx + px * qw + py * qz - pz * qy,",
        "pw * qx + px * qw - py * qz + pz * qy,",
    )
    after_warm = _final_attitude(tree, warm)
    after_fresh = _final_attitude(tree, tmp_path / "fresh")
    assert after_warm == after_fresh  # the same compiled code: bit-identical
    assert after_warm != before


def test_every_compiled_function_of_the_package_carries_the_whole_source_stamp():
    from esekf import mag_delay, smoother_passes
    from esekf.kernel import cache, cov, loop, rot, step

    assert {f.relative_to(cache.PACKAGE).as_posix() for f in cache.source_files()} >= {
        "kernel/cov.py", "kernel/jit.py", "kernel/layout.py", "kernel/loop.py", "kernel/mat3.py",
        "kernel/rot.py", "kernel/step.py", "smoother.py", "smoother_passes.py", "mag_delay.py",
    }  # fmt: skip
    fns = (rot.qmul_h, cov.reset, step.step, loop.run_log_plain, loop.run_log_general,
           smoother_passes.backward, mag_delay._integrate)  # fmt: skip
    for fn in fns:
        locator = fn._cache._impl.locator
        assert isinstance(locator, cache._WholeSourceStamp), fn
        assert locator.get_source_stamp() == cache.stamp()


def test_no_module_of_the_package_compiles_around_the_stamped_decorators():
    """numba's njit used directly would cache with numba's per-file stamp (when imported
    before esekf.kernel.jit) or bypass the refusal below: only jit.py may use it (and
    cache.py and sources.py speak of it)."""
    offenders = [
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "esekf").rglob("*.py")
        if p.name not in ("jit.py", "cache.py", "sources.py") and DIRECT.search(p.read_text())
    ]
    assert offenders == []


def test_a_cached_function_in_a_file_the_stamp_misses_is_refused(tmp_path):
    tree = _copy_package(tmp_path / "tree")
    (tree / "esekf" / "extra.py").write_text(
        "from esekf.kernel.jit import compiled\n\n\n@compiled()\ndef twice(x):\n    return 2.0 * x\n"
    )
    r = _run(tree, tmp_path / "cache", "import esekf.extra")
    assert r.returncode != 0
    assert "extra.py" in r.stderr and "SOURCES" in r.stderr


def test_the_stamp_changes_with_any_source_and_the_numba_version(tmp_path, monkeypatch):
    from esekf.kernel import cache

    tree = _copy_package(tmp_path / "tree")
    code = "from esekf.kernel import cache; print(cache.stamp())"
    stamps = []
    for edit in (None, "kernel/mat3.py", "smoother.py"):
        if edit is not None:
            with open(tree / "esekf" / edit, "a") as f:
                f.write("\n# edited\n")
        r = _run(tree, tmp_path / "cache", code)
        assert r.returncode == 0, r.stderr
        stamps.append(r.stdout.strip())
    assert len(set(stamps)) == 3
    here = cache.stamp()
    cache.stamp.cache_clear()
    from esekf.kernel import sources

    monkeypatch.setattr(sources, "numba_version", lambda: "0.0.0")
    try:
        assert cache.stamp() != here
    finally:
        cache.stamp.cache_clear()


def test_unknown_numba_internals_leave_the_cache_off(monkeypatch):
    """Without the internals the stamp relies on, install() says so (jit.py then compiles
    without a cache) instead of leaving numba's per-file stamp in charge."""
    from numba.core import caching

    from esekf.kernel import cache

    assert cache.install() is True  # already installed: a no-op
    monkeypatch.delattr(caching, "CacheImpl")
    assert cache.install() is False


@pytest.mark.parametrize("name", ["kernel/jit.py", "kernel/cache.py"])
def test_the_cache_machinery_itself_is_stamped(name):
    from esekf.kernel import cache

    assert cache.PACKAGE / name in cache.source_files()


def test_numbas_version_is_read_beside_its_package_as_its_metadata_says(tmp_path, monkeypatch):
    """The stamp's numba version comes from the METADATA beside the package an import would
    load (importlib.metadata not imported); where that is not one clear answer, from
    importlib.metadata."""
    import sys
    from importlib import metadata

    import numba

    from esekf.kernel import sources

    assert sources._version_beside_package("numba") == numba.__version__ == metadata.version("numba")
    site = tmp_path / "site"
    (site / "fakepkg").mkdir(parents=True)
    (site / "fakepkg" / "__init__.py").write_text("")
    info = site / "fakepkg-1.2.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakepkg\nVersion: 1.2.3\n\nVersion: 9\n")
    monkeypatch.syspath_prepend(str(site))
    assert sources._version_beside_package("fakepkg") == "1.2.3"
    other = site / "fakepkg-2.0.dist-info"  # two installs' leftovers: no clear answer
    other.mkdir()
    (other / "METADATA").write_text("Name: fakepkg\nVersion: 2.0\n")
    assert sources._version_beside_package("fakepkg") is None
    other.rename(site / "fakepkg-1.2.3x.dist-info")
    (site / "fakepkg-1.2.3x.dist-info" / "METADATA").write_text("Name: anotherpkg\nVersion: 1.2.3\n")
    assert sources._version_beside_package("fakepkg") is None  # names another package
    assert sources._version_beside_package("not_installed_anywhere") is None
    assert "fakepkg" not in sys.modules  # looked up, never imported
