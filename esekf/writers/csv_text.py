"""The numpy side of the CSV cells (esekf.writers.csv_format has the compiled digits).

Apart from the compiled code so that writing with the native library (esekf.native)
imports no numba.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HIGH", "LOW", "MAX_CELL", "arguments", "format_rows"]

LOW, HIGH = 1e-15, 1e16  # the compiled digits' range of |x|
MAX_CELL = 25  # bytes of the longest compiled cell and its separator ("-1.2345678901234567e-15,")


def _fast_range(a: np.ndarray) -> np.ndarray:
    """Which values the compiled digits cover (the rest: zero, NaN, inf are written there
    too; anything else goes through Python)."""
    m = np.abs(a)
    with np.errstate(invalid="ignore"):
        return ((m >= LOW) & (m < HIGH)) | (m == 0.0) | ~np.isfinite(a)


def format_rows(rows: np.ndarray, is_int: np.ndarray) -> memoryview:
    """The CSV lines of rows (m, c), float64, C order: ``%d`` in the columns where is_int
    (c,) is set (their values exact integers), ``%.17g`` elsewhere; ASCII bytes."""
    from esekf.native import entry

    args = arguments(rows, is_int)
    return memoryview(args[-1])[: entry("csv_format")(*args)]


def arguments(rows: np.ndarray, is_int: np.ndarray) -> tuple[np.ndarray, ...]:
    """The compiled formatter's arguments for rows (see :func:`format_rows`), its output
    buffer last."""
    fast = _fast_range(rows)
    fast[:, is_int] = True
    texts = [b"%.17g" % v for v in rows[~fast].tolist()]
    extra = np.frombuffer(b"".join(texts), dtype=np.uint8)
    extra_at = np.zeros(len(texts) + 1, dtype=np.int64)
    np.cumsum([len(t) for t in texts], out=extra_at[1:])
    out = np.empty(rows.size * MAX_CELL + extra.shape[0] + 32, dtype=np.uint8)
    return rows, rows.view(np.uint64), is_int, fast, extra, extra_at, out
