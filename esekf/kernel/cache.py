"""numba's on-disk cache, keyed on every source the package's compiled code is built from.

numba stamps each cached function with its own source file only, but the kernel's loops
inline functions from the other kernel files (and the smoother and the magnetometer-delay
estimate call kernel functions): with numba's stamp, an edit to ``rot.py`` leaves the
cached ``loop.py`` code, which holds the old ``rot.py`` inlined, in use. Here every
function compiled with ``cache=True`` in this package is stamped with one hash of all of
:data:`SOURCES` and the numba version instead, so any edit to any of them recompiles
everything.

How: :func:`install` puts locators of our own at the front of numba's list. They find the
cache folder exactly as numba's own do (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside the
source, else the per-user cache folder when that is not writable) and differ only in the
stamp, and only for files of this package. A package file compiled with ``cache=True`` that
:data:`SOURCES` does not list is refused at import, since its cache could go stale
unnoticed. If numba's internals are not what this module expects, :func:`install` returns
False and the decorators in :mod:`esekf.kernel.jit` compile without a cache (slower, never
stale).
"""

from __future__ import annotations

import os
from pathlib import Path

from esekf.kernel.sources import PACKAGE, SOURCES, source_files, stamp

__all__ = ["PACKAGE", "SOURCES", "install", "source_files", "stamp"]


def _in_package(py_file: str) -> bool:
    return os.path.abspath(py_file).startswith(str(PACKAGE) + os.sep)


class _WholeSourceStamp:
    """Mixin for numba's file-backed locators: the package-wide stamp, for package files."""

    def get_source_stamp(self) -> str:
        return stamp()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _in_package(py_file):
            return None  # not ours: numba's own locators take it
        if Path(os.path.abspath(py_file)) not in source_files():
            raise RuntimeError(
                f"{py_file}: {py_func.__qualname__} is compiled with cache=True but the file is not "
                f"in esekf.kernel.cache.SOURCES, so its cache would not see edits; add it there"
            )
        return super().from_function(py_func, py_file)


def _public_or_private(module, name: str):
    """numba made its caching classes public in 0.5x (``_CacheImpl`` became ``CacheImpl``)."""
    found = getattr(module, name, None)
    return found if found is not None else getattr(module, "_" + name)


def install() -> bool:
    """Put the package's locators first in numba's list (once); False if numba's caching
    internals are not the ones this module was written against."""
    try:
        from numba.core import caching

        base = _public_or_private(caching, "CacheImpl")._locator_classes
        names = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")
        kinds = tuple(_public_or_private(caching, n) for n in names)
        if not (isinstance(base, list) and all(hasattr(k, "get_source_stamp") for k in kinds)):
            return False
    except (ImportError, AttributeError):
        return False
    if any(issubclass(c, _WholeSourceStamp) for c in base):
        return True
    ns = {"__module__": __name__}
    base[0:0] = [type(f"Esekf{k.__name__.lstrip('_')}", (_WholeSourceStamp, k), ns) for k in kinds]
    return True
