"""The compiled entry points from a native library, loaded with ctypes: no numba import.

Importing numba and setting it up costs most of a short run's time. On the run where numba
compiles the filter, esekf.native_build also writes the same compiled code, numba's own
object code for each entry point behind a C signature (pointers and shapes), as one shared
library in a per-user cache folder. Later runs load that library here and call it; numba
is imported only where the library cannot serve a call.

The library is keyed (file name, a string inside it and its manifest) on
:func:`esekf.kernel.sources.stamp` (every compiled source, the layout, numba's version),
the CPU and the settings that change numba's code, so an edit, an upgrade or another
machine never loads a stale one. Anything wrong with it (missing, unreadable, a foreign or
broken file, a key that does not match) and the run uses numba's cache instead, silently;
``ESEKF_NATIVE=0`` always does.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib
import json
import os
import platform
import sys
import threading
from pathlib import Path

import numpy as np

from esekf.kernel.extend import copy_for

__all__ = [
    "DIR_ENV", "ENTRY_POINTS", "ENV", "SMOOTHER_ENTRIES", "RunLog", "cache_dir", "enabled", "entry", "key",
    "library", "paths",
]  # fmt: skip

ENV = "ESEKF_NATIVE"  # "0": numba always
DIR_ENV = "ESEKF_NATIVE_DIR"  # the library's folder (default: the per-user cache folder)
FORMAT = 1  # the manifest's and the calling convention's version
# Each entry point the library holds: name -> (module, attribute) of its numba dispatcher.
ENTRY_POINTS = {
    "run_log_plain": ("esekf.kernel.loop", "run_log_plain"),
    "run_log_general": ("esekf.kernel.loop", "run_log_general"),
    "store_records": ("esekf.kernel.loop", "store_records"),
    "run_log_recording": ("esekf.kernel.loop", "run_log_recording"),
    "smooth_backward": ("esekf.smoother_passes", "backward"),
    "smooth_fuse": ("esekf.smoother_passes", "fuse"),
    "smooth_heading": ("esekf.smoother_passes", "with_heading_of"),
    "csv_format": ("esekf.writers.csv_format", "_format"),
}
# The entry points esekf.smoother.smooth calls besides run_log.
SMOOTHER_ENTRIES = ("run_log_recording", "smooth_backward", "smooth_fuse", "smooth_heading")
KEY_SYMBOL = "esekf_native_key"  # a char array in the library: the key it was built for
ERROR_SYMBOL = "esekf_native_error"  # an int the library sets where compiled code raised
# numba settings that change the code it generates (they go into the key)
NUMBA_SETTINGS = (
    "NUMBA_OPT", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_LOOP_VECTORIZE",
    "NUMBA_SLP_VECTORIZE", "NUMBA_BOUNDSCHECK", "NUMBA_FASTMATH", "NUMBA_ENABLE_AVX",
)  # fmt: skip
_SCALARS = {"bool": ctypes.c_bool, "int64": ctypes.c_int64, "float64": ctypes.c_double}


class NativeError(RuntimeError):
    """The native library's compiled code raised (where numba would have raised)."""


def enabled() -> bool:
    """Whether runs may use the native library (not with ``ESEKF_NATIVE=0``, nor where numba
    runs Python instead of compiling)."""
    return os.environ.get(ENV, "1") != "0" and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")


def cache_dir() -> Path:
    """``$ESEKF_NATIVE_DIR``, else ``$XDG_CACHE_HOME/esekf/native``, else ``~/.cache/esekf/native``."""
    env = os.environ.get(DIR_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "esekf" / "native"


@functools.cache
def _cpu() -> str:
    """What identifies this CPU's instruction set (numba compiles for the host CPU)."""
    parts = [platform.machine(), sys.platform]
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                name = line.split(":", 1)[0].strip()
                if name in ("model name", "flags", "Features", "CPU part"):
                    parts.append(line.strip())
                elif not line.strip() and len(parts) > 2:
                    break  # the first processor's block is enough
    except OSError:
        parts.append(platform.processor())
    return "\n".join(parts)


def key() -> str:
    """The key of the library this process may load (see the module's docstring)."""
    from esekf.kernel.sources import stamp

    h = hashlib.sha256(f"esekf-native-{FORMAT}\0{stamp()}\0{_cpu()}".encode())
    for name in NUMBA_SETTINGS:
        h.update(f"\0{name}={os.environ.get(name, '')}".encode())
    return h.hexdigest()


def paths(k: str | None = None) -> tuple[Path, Path]:
    """The library's file and its manifest (JSON: the key, each entry point's symbol and
    argument types) for key k (default: :func:`key`)."""
    k = k or key()
    stem = cache_dir() / f"esekf-{k[:32]}"
    return stem.with_suffix(".so"), stem.with_suffix(".json")


class NativeEntry:
    """One entry point of the library, called like its numba dispatcher: arrays (passed as
    pointer and shape, so each must be C-contiguous with the dtype and dimensions it was
    built for) and scalars. A call with arrays of any other kind goes to numba."""

    def __init__(self, name: str, fn: ctypes._CFuncPtr, spec: list, error: ctypes.c_int) -> None:
        self.name = name
        self._fn = fn
        self._spec = [(np.dtype(dt), nd) for dt, nd in spec]
        self._error = error
        argtypes: list = []
        for dt, nd in spec:
            argtypes += [ctypes.c_void_p, *[ctypes.c_int64] * nd] if nd >= 0 else [_SCALARS[dt]]
        fn.argtypes = argtypes

    def __call__(self, *args):
        if len(args) != len(self._spec):
            raise TypeError(f"{self.name}: {len(self._spec)} arguments expected, got {len(args)}")
        flat: list = []
        for a, (dt, nd) in zip(args, self._spec, strict=True):
            if nd < 0:
                flat.append(a)
            elif type(a) is np.ndarray and a.dtype == dt and a.ndim == nd and a.flags.c_contiguous:
                flat.append(a.ctypes.data)
                flat += a.shape
            else:
                return numba_entry(self.name)(*args)
        out = self._fn(*flat)
        if self._error.value:
            self._error.value = 0
            raise NativeError(f"{self.name}: the native library's code raised; ESEKF_NATIVE=0 runs numba's")
        return out


_lock = threading.Lock()
_loaded: dict[str, dict[str, NativeEntry] | None] = {}


def _open(so: Path, manifest: Path, k: str) -> dict[str, NativeEntry] | None:
    """The library's entry points, or None where it is not the library for key k."""
    try:
        meta = json.loads(manifest.read_text())
        if meta.get("format") != FORMAT or meta.get("key") != k:
            return None
        lib = ctypes.CDLL(str(so))
        inside = ctypes.string_at(ctypes.addressof(ctypes.c_char.in_dll(lib, KEY_SYMBOL)), len(k) + 1)
        if inside != k.encode() + b"\0":
            return None
        error = ctypes.c_int.in_dll(lib, ERROR_SYMBOL)
        entries = {}
        for name, e in meta["entries"].items():
            fn = lib[e["symbol"]]
            fn.restype = None if e["ret"] is None else _SCALARS[e["ret"]]
            entries[name] = NativeEntry(name, fn, e["args"], error)
        return entries
    except (OSError, ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
        return None


def library() -> dict[str, NativeEntry] | None:
    """The native library's entry points for this process (loaded once), None where runs
    must use numba (disabled, absent, or not the right library)."""
    if not enabled():
        return None
    k = key()
    with _lock:
        if k not in _loaded:
            so, manifest = paths(k)
            _loaded[k] = _open(so, manifest, k) if so.is_file() and manifest.is_file() else None
        return _loaded[k]


def forget() -> None:
    """Look for the library again on the next call (after building it, in tests)."""
    with _lock:
        _loaded.clear()


def numba_entry(name: str):
    """The numba dispatcher of entry point name (imports numba)."""
    module, attr = ENTRY_POINTS[name]
    return getattr(importlib.import_module(module), attr)


class RunLog:
    """esekf.kernel.loop.run_log's choice between the loop's two copies
    (esekf.kernel.extend.copy_for), each from the library where it holds it, else numba's
    dispatcher, resolved at its first call (numba compiles a copy only when a run needs it)."""

    def __call__(self, *args) -> None:
        entry(copy_for(args[5], args[8]))(*args)


def entry(name: str):
    """Entry point name: from the native library where it holds it, else numba's dispatcher.
    "run_log": a :class:`RunLog`, the choice between the loop's two copies."""
    if name == "run_log":
        return RunLog()
    lib = library()
    if lib is not None and name in lib:
        return lib[name]
    return numba_entry(name)
