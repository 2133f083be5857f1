"""Loading the compiled filter before a run, with a notice when that means compiling it.

numba compiles the filter on the first run after an install (or a change of numba) and
caches it; compiling takes tens of seconds in which nothing else would be said. Whether
the cache holds a function is read from numba's cache index (the same check numba makes
before compiling: this numba version and the source file's stamp); where that cannot be
told, the notice follows if loading takes longer than a second.

Where the native library (esekf.native) is there, a run loads it and nothing else: numba
is not imported. Where it is not, the run that loads (or compiles) the
filter with numba also starts writing it, in a process of its own (esekf.native_build.start),
and goes on without waiting for it.

Before the first compiled function is loaded, numba sets up its compiler once per process:
it imports its implementation of every supported library call, and two of those modules
probe for optional packages, scipy's BLAS (which imports all of ``scipy.linalg``) and cffi
(which builds a C parser). The package's compiled code uses neither (no ``np.dot``, no
``np.linalg``, no cffi), so :func:`prepare` does that set-up with both hidden; numba then
runs without them in this process, as on a machine where they are not installed.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import sys
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, TextIO

import numpy as np

from esekf.progress import is_terminal

if TYPE_CHECKING:
    from esekf.config import FilterConfig

__all__ = ["NOTICE", "is_cached", "load", "prepare"]

NOTICE = "esekf: compiling the filter (first run only, a minute or two)..."
AFTER_S = 1.0  # the notice's delay where the cache cannot be read
# What numba's set-up imports only to probe for features the compiled code does not use.
PROBED = ("scipy.linalg", "cffi")


class _Hide(importlib.abc.MetaPathFinder):
    """An import finder under which the given packages (and their submodules) are missing."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> None:
        if any(fullname == n or fullname.startswith(n + ".") for n in self.names):
            raise ModuleNotFoundError(f"{fullname} is hidden while numba sets up", name=fullname)
        return None


@contextlib.contextmanager
def _hidden(names: tuple[str, ...]) -> Iterator[None]:
    """Imports of names fail inside the block, unless already imported (sys.modules answers
    before any finder is asked)."""
    finder = _Hide(names)
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)


def prepare() -> None:
    """numba's once-per-process compiler set-up, without the optional packages it only
    probes for (:data:`PROBED`). A no-op once done; where numba's internals are not the
    expected ones, numba does the set-up itself on the first call, as it always did."""
    try:
        from numba.core.registry import cpu_target

        context = cpu_target.target_context
    except (ImportError, AttributeError):
        return
    with _hidden(PROBED):
        context.refresh()


def is_cached(dispatcher: object) -> bool | None:
    """Whether numba's cache holds a compiled version of dispatcher that numba will load
    (None: cannot tell, e.g. caching off or numba's internals changed)."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())  # type: ignore[attr-defined]
    except Exception:
        return None


def _calls(smoother: bool, csv: bool = False, general: bool = False) -> list[tuple[object, tuple]]:
    """The compiled functions a run calls, each with arguments of the run's types and no
    samples (a call over nothing only loads or compiles): the whole-log loop's plain copy,
    or with general its general copy (esekf.kernel.extend); csv: also the CSV writer's."""
    from esekf.config import FilterConfig
    from esekf.kernel import layout
    from esekf.kernel.loop import (
        new_state,
        no_aids,
        run_log_general,
        run_log_plain,
        run_log_recording,
        store_records,
    )

    p = FilterConfig().to_params()
    x, P, aux, rec = new_state(p)

    def z(*shape: int, dtype: type = np.float64) -> np.ndarray:
        return np.zeros((0, *shape), dtype=dtype)

    inputs = (z(), z(3), z(3), z(3), z(dtype=np.bool_), p, x, P, aux, rec)
    recs, flags = z(layout.N_REC), z(dtype=np.uint32)
    loop = run_log_general if general else run_log_plain
    calls: list[tuple[object, tuple]] = [
        (loop, (*inputs, z(4), z(3), z(6), recs, flags, z(6, 6), *no_aids())),
        (store_records, (recs, z(2), z(), z(), z(2), z(), z(), z(), z(3), z(3))),
    ]
    if smoother:
        from esekf.smoother_passes import backward, fuse, with_heading_of

        smoothing = (z(6, 6), z(7), z(6, 6), z(6, 6))  # P_post, x_prior, P_prior, F
        calls += [
            (run_log_recording, (*inputs, z(4), z(3), recs, flags, *smoothing, *no_aids())),
            (backward, (z(4), z(3), z(6, 6), z(7), z(6, 6), z(6, 6), False, z(4), z(3), z(6, 6))),
            (fuse, (z(4), z(3), z(6, 6), z(4), z(3), z(6, 6), False, z(4), z(3), z(6, 6))),
            (with_heading_of, (z(4), z(4), z(4))),
        ]
    if csv:
        from esekf.writers import csv_format

        calls.append((csv_format._format, csv_format.arguments(z(1), np.zeros(1, dtype=np.bool_))))
    return calls


def load(
    *, smoother: bool = False, csv: bool = False, enabled: bool = True, stream: TextIO | None = None,
    config: FilterConfig | None = None,
) -> None:  # fmt: skip
    """Load (or compile) what a filter run needs, saying so on stream (default stderr; a
    terminal only, as the progress bars) when it compiles. smoother: also what
    esekf.smoother.smooth needs; csv: also what writing estimates to CSV needs. enabled:
    False for --quiet. config: the run's configuration (default: the defaults), which
    decides the copy of the whole-log loop it takes (esekf.kernel.extend).

    Where the native library (esekf.native) is there, a run loads nothing else; where it
    is not, this run starts writing it in a process of its own once numba has loaded or
    compiled the filter.
    """
    from esekf import native
    from esekf.config import FilterConfig
    from esekf.kernel import layout
    from esekf.kernel.extend import COPIES, copy_for

    p = (config or FilterConfig()).to_params()
    copy = copy_for(p, np.zeros(layout.N_AUX))
    lib = native.library()
    needs = (copy, *(native.SMOOTHER_ENTRIES if smoother else ()))
    if lib is not None and all(name in lib for name in needs):
        return  # the native library holds all such a run calls: numba is not even imported
    stream = stream if stream is not None else sys.stderr
    calls = _calls(smoother, csv=csv, general=copy == COPIES[1])
    show = enabled and is_terminal(stream)

    def notice() -> None:
        stream.write(NOTICE + "\n")
        stream.flush()

    cached = [is_cached(f) for f, _ in calls]
    build = native.enabled() and native.library() is None
    timer = None
    if show and False in cached:
        notice()
    elif show and None in cached:
        timer = threading.Timer(AFTER_S, notice)
        timer.daemon = True
        timer.start()
    try:
        prepare()
        for f, args in calls:
            f(*args)  # type: ignore[operator]
        if build:
            from esekf.native_build import start

            start()  # in a process of its own: this run goes on with numba's code
    finally:
        if timer is not None:
            timer.cancel()
