"""Outputs that appear whole or not at all, and the check that an output is not an input.

:func:`atomic_output` hands out a temporary path in the destination's own folder (so the
final rename stays on one file system and is atomic) and renames it over the destination
only when the block ends normally. On an exception, Ctrl-C included, the temporary file is
removed and whatever was at the destination before is left as it was.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

__all__ = ["atomic_output", "atomic_outputs", "clashing_output", "same_file"]


def _temp_for(path: Path) -> Path:
    # Hidden, unique, and with the destination's suffix: writers that pick the format from
    # the name (matplotlib, Rerun) still see ".png" / ".rrd". os.urandom, not secrets: that
    # module's import (hmac, OpenSSL) is start-up time.
    return path.with_name(f".{path.name}.{os.urandom(4).hex()}.tmp{path.suffix}")


def _remove(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[str | Path]) -> Iterator[list[Path]]:
    """Temporary paths for ``paths``, renamed over them together when the block succeeds.

    A temporary file the block did not create is skipped at the rename (the destination is
    then left alone). An ``OSError`` raised while writing a temporary file is re-raised
    naming its destination, the file the user asked for.
    """
    # A symbolic link at the destination stays a link: the file it points to is replaced.
    given = [Path(p) for p in paths]
    finals = [Path(os.path.realpath(p)) if p.is_symlink() else p for p in given]
    temps = [_temp_for(p) for p in finals]
    try:
        try:
            yield temps
        except OSError as e:
            # A failed write() names no file: the temporary file written last is the one.
            for name, temp in reversed(list(zip(given, temps, strict=True))):
                if Path(e.filename) == temp if e.filename is not None else temp.exists():
                    raise OSError(e.errno, e.strerror, str(name)) from None
            raise
        for final, temp in zip(finals, temps, strict=True):
            if temp.exists():
                if final.exists():
                    shutil.copymode(final, temp)
                os.replace(temp, final)
    finally:
        for temp in temps:
            _remove(temp)


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """A temporary path for ``path``, renamed over it when the block succeeds (see the module)."""
    with atomic_outputs([path]) as (temp,):
        yield temp


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file: the same inode where both exist (symbolic and
    hard links, relative paths), else the same resolved path."""
    a, b = Path(a), Path(b)
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def clashing_output(output: str | Path, inputs: Iterable[str | Path]) -> Path | None:
    """The input that writing ``output`` would overwrite, or None.

    An input folder (a ROS 2 bag, a EuRoC folder) counts with every file in it.
    """
    out = Path(output)
    for inp in inputs:
        inp = Path(inp)
        if same_file(out, inp):
            return inp
        if inp.is_dir():
            parent = out.parent.resolve()
            base = inp.resolve()
            if parent == base or base in parent.parents:
                if out.exists() or out.is_symlink():
                    return inp
    return None
