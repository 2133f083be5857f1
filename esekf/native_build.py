"""Writing the native library esekf.native loads: numba's compiled entry points behind C signatures.

For each entry point (esekf.native.ENTRY_POINTS) a ``numba.cfunc`` is generated whose C
signature is a pointer and the shape for each array argument (and the scalar itself for a
scalar one); it rebuilds the arrays with ``numba.carray`` and calls the entry point's
dispatcher, so the maths has one source and numba's own compiled code for it is what the
library holds. Each cfunc's LLVM module (the dispatcher's code linked in) is emitted as
position-independent object code for the host CPU, with the same CPU, features and
optimisation level numba compiles for, and the objects are linked with the system's C
compiler into one shared library, together with a small C part: the library's key and
the few numba runtime hooks the compiled code references on its error path (there they
flag the error for esekf.native, which raises it).

Any failure (no C compiler, a compile or link error) leaves no library behind: runs then
use numba's cache, as before. A failure the same code would meet again on this machine (the
C compiler's refusal, a library that does not load) is noted for good, in a ``.failed``
file beside the library; any other (a file or folder gone from under the build, a full
disk, an interrupted builder) in a ``.retry`` file, and the build is tried again once that
is RETRY_S old.

The run that finds no library starts the build in a process of its own (:func:`start`,
``python -m esekf.native_build``) and goes on with numba: the build compiles every entry
point once more, which would otherwise keep that run's output waiting. A lock file beside
the library keeps a second run from starting another build while one is under way; the
builder's output goes to a log file there.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from esekf import native

__all__ = ["build", "possible", "sample_calls", "start"]

# s: a lock file older than this is a builder that died (a build takes minutes at most)
LOCK_STALE_S = 3600.0
# s: a build that failed for a passing reason (a .retry file) is tried again after this
RETRY_S = 3600.0


class _Refused(RuntimeError):
    """The C compiler or the loader refused the library: the same would happen again."""

# The C part: the key; the numba runtime functions the compiled code references on its
# error path, which numba's helper library would provide (it is not loaded in a process
# without numba): each flags an error, taking the GIL as numba would, since the compiled
# error path then calls the Python C API; and the memory manager's allocation and release
# (the smoother's passes make their scratch arrays), as numba's runtime (nrt.cpp) does
# them: one malloc'd block holding the MemInfo and the data behind it, freed with its
# destructor when the compiled code's reference count (inlined) reaches zero. The MemInfo's
# layout is numba's (its version is in the key; the bit-for-bit tests check the result).
_RUNTIME_C = """
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
extern int PyGILState_Ensure(void);
extern void PyGILState_Release(int);
const char %(key_symbol)s[] = "%(key)s";
int %(error_symbol)s = 0;
void numba_gil_ensure(int *state) { %(error_symbol)s = 1; *state = PyGILState_Ensure(); }
void numba_gil_release(int *state) { PyGILState_Release(*state); }
int numba_do_raise(void *exc) { (void)exc; %(error_symbol)s = 1; return 0; }
void *numba_unpickle(const char *data, int n, const char *hashed) {
    (void)data; (void)n; (void)hashed; %(error_symbol)s = 1; return NULL;
}
void *numba_runtime_build_excinfo_struct(void *gv, void *args) {
    (void)gv; (void)args; %(error_symbol)s = 1; return NULL;
}
typedef void (*esekf_dtor)(void *data, size_t size, void *info);
typedef struct {
    size_t refct; esekf_dtor dtor; void *dtor_info; void *data; size_t size; void *external_allocator;
} esekf_meminfo;
void *NRT_Allocate(size_t size) { return malloc(size); }
void NRT_Free(void *p) { free(p); }
static esekf_meminfo *esekf_meminfo_new(size_t size, size_t align) {
    esekf_meminfo *mi = malloc(sizeof(esekf_meminfo) + size + 2 * align);
    if (mi == NULL) { %(error_symbol)s = 1; return NULL; }
    uintptr_t data = (uintptr_t)(mi + 1);
    if (align > 1 && data %% align) data += align - data %% align;
    mi->refct = 1; mi->dtor = NULL; mi->dtor_info = NULL; mi->data = (void *)data; mi->size = size;
    mi->external_allocator = NULL;
    return mi;
}
void *NRT_MemInfo_alloc(size_t size) { return esekf_meminfo_new(size, 0); }
void *NRT_MemInfo_alloc_aligned(size_t size, unsigned align) { return esekf_meminfo_new(size, align); }
void NRT_MemInfo_call_dtor(void *p) {
    esekf_meminfo *mi = p;
    if (mi->dtor) mi->dtor(mi->data, mi->size, mi->dtor_info);
    free(mi);
}
"""


def sample_calls() -> dict[str, tuple[object, tuple]]:
    """Each entry point's dispatcher and arguments of the types runs pass it (those that
    esekf.compiled loads the filter with)."""
    from esekf.compiled import _calls

    found = {f: args for f, args in [*_calls(True, csv=True), *_calls(False, general=True)]}
    calls = {}
    for name in native.ENTRY_POINTS:
        f = native.numba_entry(name)
        calls[name] = (f, found[f])
    return calls


def _spec(a: object) -> tuple[str, int]:
    if isinstance(a, np.ndarray):
        return a.dtype.name, a.ndim
    for name, kind in (("bool", bool), ("int64", int), ("float64", float)):
        if isinstance(a, kind):
            return name, -1
    raise TypeError(f"an entry point's argument of type {type(a).__name__} has no C form")


def _cfunc(name: str, f: object, args: tuple):
    """The cfunc of entry point name: pointers and shapes in, f's result out."""
    import numba
    from numba import types

    params, sig, lines, call = [], [], [], []
    env: dict = {"carray": numba.carray, "f": f}
    scalar = {"bool": types.boolean, "int64": types.int64, "float64": types.float64}
    for k, a in enumerate(args):
        dt, nd = _spec(a)
        if nd < 0:
            params.append(f"s{k}")
            sig.append(scalar[dt])
            call.append(f"s{k}")
            continue
        dims = [f"n{k}_{d}" for d in range(nd)]
        params += [f"p{k}", *dims]
        sig += [types.voidptr, *[types.int64] * nd]
        env[f"dt{k}"] = np.dtype(dt)
        lines.append(f"    a{k} = carray(p{k}, ({''.join(d + ', ' for d in dims)}), dt{k})")
        call.append(f"a{k}")
    head = f"def native_{name}({', '.join(params)}):\n"
    src = head + "\n".join(lines) + f"\n    return f({', '.join(call)})\n"
    exec(compile(src, f"<esekf.native_build {name}>", "exec"), env)
    res = f(*args)  # the result's type, from the dispatcher (a call over nothing)
    if res is None:
        restype, ret = types.void, None
    elif isinstance(res, (int, np.integer)) and not isinstance(res, (bool, np.bool_)):
        restype, ret = types.int64, "int64"
    else:
        raise TypeError(f"{name}: a result of type {type(res).__name__} has no C form here")
    cf = numba.cfunc(restype(*sig), nopython=True)(env[f"native_{name}"])
    return cf, [_spec(a) for a in args], ret


def _object_code(cf) -> bytes:
    """cf's compiled module as position-independent object code for the CPU numba targets."""
    import llvmlite.binding as ll
    from numba.core import config

    lib = cf._library
    cg = lib._codegen
    target = ll.Target.from_triple(ll.get_process_triple())
    tm = target.create_target_machine(
        cpu=cg._get_host_cpu_name(), features=cg._tm_features, opt=config.OPT, reloc="pic",
        codemodel="default",
    )  # fmt: skip
    return tm.emit_object(lib._final_module)


# The compiled entry points of this process, by entry, dispatcher and argument types: the
# minute of compiling is spent once per process however many times it builds (a build
# refused by the C compiler, then one into another folder).
_COMPILED: dict[tuple, tuple] = {}


def _compiled(name: str, f: object, args: tuple) -> tuple[object, list, str | None, bytes]:
    """_cfunc's cfunc, argument specs and result type, and the cfunc's object code."""
    k = (name, id(f), native.key(), tuple(_spec(a) for a in args))
    if k not in _COMPILED:
        cf, spec, ret = _cfunc(name, f, args)
        _COMPILED[k] = (cf, spec, ret, _object_code(cf))
    return _COMPILED[k]


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC") or "cc")


def _retry_wait(so: Path) -> bool:
    """Whether a passing failure of the build of so is younger than RETRY_S."""
    try:
        return time.time() - so.with_suffix(".retry").stat().st_mtime < RETRY_S
    except OSError:
        return False


def possible(k: str | None = None) -> bool:
    """Whether :func:`build` would try: a C compiler, no lasting failure for key k and no
    passing one younger than RETRY_S."""
    so = native.paths(k)[0]
    return _compiler() is not None and not so.with_suffix(".failed").exists() and not _retry_wait(so)


def build(k: str | None = None) -> Path | None:
    """Write the native library for key k (default: this process's) into esekf.native's
    folder; its path, or None where it could not be built (no C compiler on PATH or $CC,
    or a failure: one that would recur is noted in a ``.failed`` file beside it, so that
    later runs do not try again; any other in a ``.retry`` file, tried again after RETRY_S)."""
    k = k or native.key()
    cc = _compiler()
    so, manifest = native.paths(k)
    failed, retry = so.with_suffix(".failed"), so.with_suffix(".retry")
    if cc is None or failed.exists() or _retry_wait(so):
        return None
    try:
        so.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=so.parent, prefix=".build-") as tmp:
            work = Path(tmp)
            entries, objects = {}, []
            for name, (f, args) in sample_calls().items():
                cf, spec, ret, code = _compiled(name, f, args)
                obj = work / f"{name}.o"
                obj.write_bytes(code)
                objects.append(str(obj))
                entries[name] = {"symbol": cf.native_name, "args": spec, "ret": ret}
            c = work / "runtime.c"
            c.write_text(
                _RUNTIME_C % {"key": k, "key_symbol": native.KEY_SYMBOL, "error_symbol": native.ERROR_SYMBOL}
            )
            out = work / "lib.so"
            done = subprocess.run(
                [cc, "-shared", "-fPIC", "-O2", "-o", str(out), str(c), *objects, "-lm"],
                capture_output=True, timeout=300,
            )  # fmt: skip
            if done.returncode != 0 or not out.is_file():
                raise _Refused(done.stderr.decode(errors="replace"))
            # a symbol the compiled code needs and nothing defines shows only when loading
            try:
                ctypes.CDLL(str(out))
            except OSError as e:
                raise _Refused(str(e)) from e
            meta = work / "lib.json"
            meta.write_text(json.dumps({"format": native.FORMAT, "key": k, "entries": entries}))
            # the library first: a manifest names only a library that is complete
            os.replace(out, so)
            os.replace(meta, manifest)
    except Exception as e:  # any failure: numba's cache serves the runs
        # a refusal is not tried again for this key: it would recur on every run
        note = failed if isinstance(e, _Refused) else retry
        with contextlib.suppress(OSError):
            note.write_text(f"{type(e).__name__}: {e}\n")
        return None
    retry.unlink(missing_ok=True)
    native.forget()
    return so


def _lock(k: str) -> Path:
    return native.paths(k)[0].with_suffix(".building")


def start(k: str | None = None) -> bool:
    """Start :func:`build` for key k (default: this process's) in a detached process and
    return at once: True where one was started, False where a build is not possible or one
    is already under way (its lock file is younger than LOCK_STALE_S)."""
    k = k or native.key()
    if not possible(k):
        return False
    lock = _lock(k)
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            if time.time() - lock.stat().st_mtime >= LOCK_STALE_S:
                lock.unlink()
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except OSError:  # held by a running build, or the folder cannot be written
        return False
    os.close(fd)
    try:
        with open(lock.with_suffix(".log"), "wb") as log:
            subprocess.Popen(
                [sys.executable, "-m", "esekf.native_build", k], stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True, close_fds=True,
            )  # fmt: skip
    except OSError:
        lock.unlink(missing_ok=True)
        return False
    return True


def main(argv: list[str]) -> int:
    """``python -m esekf.native_build [KEY]``: build the library, then release the lock
    :func:`start` took for KEY. Exit status 0 where the library was written."""
    k = argv[0] if argv else native.key()
    try:
        if k != native.key():
            # the sources or the settings changed since the run that started this build
            print(f"esekf.native_build: key {k} is not this process's ({native.key()}): not built")
            return 1
        return 0 if build(k) is not None else 1
    finally:
        _lock(k).unlink(missing_ok=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
