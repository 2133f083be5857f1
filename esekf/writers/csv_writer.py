"""Estimates to CSV: one row per IMU sample, readable by any plain CSV reader.

Layout: a header on line 1, no comment lines, then the columns ``t_s,qw,qx,qy,qz``
(seconds; orientation Hamilton, scalar first, sensor-to-reference, ``v_ref = q v_b q*``),
then any extra columns in the order given (biases, sigmas, flags). Floats are written with
17 significant digits (``%.17g``), which reads back to the identical float64; integer and
boolean columns as integers. NaN is written ``nan``.

The effective configuration of the run, when given, goes into a sidecar file
``<file>.config.toml`` next to the CSV (``est.csv`` -> ``est.csv.config.toml``), so the
CSV itself stays plain. Writing a CSV without a configuration removes a stale sidecar of
the same name, so that a sidecar always describes the CSV beside it. Both files are written
to temporary files first and renamed into place together (:mod:`esekf.writers.atomic`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from esekf.errors import LogError
from esekf.writers.atomic import atomic_outputs

__all__ = ["BASE_COLUMNS", "config_sidecar_path", "read_estimates_csv", "write_estimates_csv"]

BASE_COLUMNS = ("t_s", "qw", "qx", "qy", "qz")
_CHUNK_ROWS = 50_000
_EXACT_INT = 2**53  # integers up to here survive the trip through float64 exactly


def config_sidecar_path(path: str | Path) -> Path:
    """Where the configuration of the estimates in ``path`` is written."""
    return Path(str(path) + ".config.toml")


def write_estimates_csv(
    path: str | Path,
    t_s: np.ndarray,
    q_wb_wxyz: np.ndarray,
    columns: dict[str, np.ndarray] | None = None,
    config_toml: str | None = None,
    *,
    t_scale: float = 1.0,
) -> Path:
    """Write estimates to ``path`` (layout in the module docstring); returns the path.

    The time column is ``t_s * t_scale`` (seconds): with integer nanosecond stamps and
    ``t_scale=1e-9``, a block of rows at a time, the same numbers as converting them whole."""
    path = Path(path)
    t = np.asarray(t_s) if t_scale != 1.0 else np.asarray(t_s, dtype=np.float64)
    q = np.asarray(q_wb_wxyz, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t_s must be 1-D, got shape {t.shape}")
    n = t.shape[0]
    if q.shape != (n, 4):
        raise ValueError(f"q_wb_wxyz must have shape ({n}, 4), got {q.shape}")

    names = list(BASE_COLUMNS)
    arrays: list[np.ndarray] = [t, *q.T]
    is_int = [False] * 5
    for name, values in (columns or {}).items():
        if not name or any(c in name for c in ',"\r\n') or name != name.strip():
            raise ValueError(f"column name {name!r} cannot be written to a plain CSV header")
        if name in names:
            raise ValueError(f"column name {name!r} is given twice or clashes with {', '.join(BASE_COLUMNS)}")
        a = np.asarray(values)
        if a.shape != (n,):
            raise ValueError(f"column {name!r} must have shape ({n},), got {a.shape}")
        if a.dtype.kind in "biu":
            if a.dtype.kind != "b" and a.size and max(abs(int(a.min())), abs(int(a.max()))) > _EXACT_INT:
                raise ValueError(f"column {name!r} holds integers beyond 2**53, which are not supported")
            is_int.append(True)
        elif a.dtype.kind == "f":
            is_int.append(False)
        else:
            raise ValueError(f"column {name!r} has dtype {a.dtype}; numbers or booleans expected")
        names.append(name)
        arrays.append(a)

    # The table is built and formatted a chunk of rows at a time, so writing needs no copy
    # of the columns; the text comes from compiled code (imported here: reading estimates,
    # or naming the sidecar, needs no numba).
    from esekf.writers.csv_text import format_rows

    ints = np.array(is_int)
    block = np.empty((min(n, _CHUNK_ROWS), len(names)))
    sidecar = config_sidecar_path(path)
    with atomic_outputs([path, sidecar]) as (tmp, tmp_sidecar):
        with tmp.open("wb") as f:
            f.write((",".join(names) + "\n").encode("ascii"))
            for start in range(0, n, _CHUNK_ROWS):
                rows = block[: min(_CHUNK_ROWS, n - start)]
                for j, a in enumerate(arrays):
                    rows[:, j] = a[start : start + rows.shape[0]]
                if t_scale != 1.0:
                    rows[:, 0] *= t_scale
                f.write(format_rows(rows, ints))
        if config_toml is not None:
            text = config_toml if config_toml.endswith("\n") else config_toml + "\n"
            tmp_sidecar.write_text(text, encoding="utf-8")
    if config_toml is None and sidecar.exists():
        sidecar.unlink()
    return path


def read_estimates_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of an estimates CSV by header name, in file order.

    Float columns come back as float64; a column whose values are all integers and whose
    first cell is written as one (as this writer writes integer columns) as int64.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise LogError("no such file", path=src)
    with path.open("r", encoding="utf-8", errors="replace") as f:
        header = f.readline().strip()
        first = f.readline().strip()
    if not header:
        raise LogError("file is empty", path=src)
    names = [c.strip() for c in header.split(",")]
    if tuple(names[:5]) != BASE_COLUMNS:
        raise LogError(
            f"not an estimates CSV: the header starts {','.join(names[:5])!r}, "
            f"expected {','.join(BASE_COLUMNS)!r}",
            path=src,
        )
    if len(set(names)) != len(names):
        raise LogError("the header names a column twice", path=src)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, comments=None, dtype=np.float64)
    except ValueError as e:
        raise LogError(f"cannot parse the data rows ({e})", path=src) from None
    if data.shape[0] == 0:
        data = np.zeros((0, len(names)))
    if data.shape[1] != len(names):
        raise LogError(f"rows hold {data.shape[1]} values but the header names {len(names)}", path=src)
    first_cells = first.split(",") if first else []
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        col = np.ascontiguousarray(data[:, j])
        looks_int = j < len(first_cells) and first_cells[j].strip().lstrip("+-").isdigit()
        if j >= 5 and looks_int and np.all(np.isfinite(col)) and np.all(col == np.round(col)):
            col = col.astype(np.int64)
        out[name] = col
    return out
