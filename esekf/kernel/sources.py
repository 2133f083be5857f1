"""The sources the package's compiled code is built from, and one stamp of them all.

Importable without numba: the numba cache (esekf.kernel.cache) and the native library
(esekf.native) are both keyed on :func:`stamp`, and the native library's loader must not
import numba to compute it (numba's version is read from its installed metadata, the
``METADATA`` file beside the package that an import would load; ``importlib.metadata``,
whose own import costs more than the rest of the library's loading, only where that file
cannot be found).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
from pathlib import Path

__all__ = ["PACKAGE", "SOURCES", "numba_version", "source_files", "stamp"]

# Not resolved: module files are named the way this one is (a symlinked install compares equal).
PACKAGE = Path(os.path.abspath(__file__)).parents[1]
# Every module of the package with cache=True functions, and everything their compiled code
# reads: the kernel (a folder: all its .py files, since loop.py inlines the rest), and the
# modules outside it.
SOURCES = ("kernel", "smoother.py", "smoother_passes.py", "mag_delay.py", "writers/csv_format.py")


@functools.cache
def numba_version() -> str:
    """The installed numba's version, from its metadata (numba itself not imported)."""
    return _version_beside_package("numba") or _version_from_importlib("numba")


def _version_beside_package(name: str) -> str | None:
    """The Version of the ``NAME-*.dist-info`` folder beside the package an import of name
    would load (where pip puts it), or None where there is not exactly one that names it."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = os.path.dirname(os.path.abspath(next(iter(spec.submodule_search_locations))))
    try:
        found = [f for f in os.listdir(folder) if f.startswith(name + "-") and f.endswith(".dist-info")]
    except OSError:
        return None
    versions = set()
    for f in found:
        try:
            with open(os.path.join(folder, f, "METADATA"), encoding="utf-8") as meta:
                block = meta.read().split("\n\n", 1)[0]  # the headers: up to the first empty line
        except (OSError, UnicodeDecodeError):
            return None
        head = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line)
        if head.get("Name", "").lower().replace("_", "-") != name or "Version" not in head:
            return None
        versions.add(head["Version"])
    return versions.pop() if len(versions) == 1 else None


def _version_from_importlib(name: str) -> str:
    from importlib import metadata

    return metadata.version(name)


@functools.cache
def source_files() -> tuple[Path, ...]:
    """The files the stamp covers, in a fixed order."""
    files = []
    for name in SOURCES:
        path = PACKAGE / name
        if path.is_dir():
            files += [path / f for f in os.listdir(path) if f.endswith(".py")]
        else:
            files.append(path)
    return tuple(sorted(files))


@functools.cache
def stamp() -> str:
    """sha256 of the numba version, the kernel's layout (its parameter slots come from
    config.py, outside the sources) and each source file's name and bytes (once per process:
    the compiled code is built from the sources as they were imported)."""
    from esekf.kernel import layout

    h = hashlib.sha256(numba_version().encode())
    h.update(layout.signature().encode())
    for f in source_files():
        h.update(b"\0" + f.relative_to(PACKAGE).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()
