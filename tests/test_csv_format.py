"""The compiled CSV formatter writes exactly the bytes of Python's ``%.17g`` and ``%d``."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from esekf.writers.csv_format import HIGH, LOW, format_rows


def python_rows(rows: np.ndarray, is_int: np.ndarray) -> bytes:
    line = ",".join("%d" if i else "%.17g" for i in is_int) + "\n"
    return ((line * rows.shape[0]) % tuple(rows.ravel().tolist())).encode("ascii")


def check(values, is_int=None) -> None:
    width = 1 if is_int is None else len(is_int)
    rows = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1, width))
    ints = np.zeros(rows.shape[1], bool) if is_int is None else np.asarray(is_int)
    assert bytes(format_rows(rows, ints)) == python_rows(rows, ints)


def test_edge_values():
    # Powers of ten and their neighbours (the digit count's estimate is one off there), both
    # ends of the compiled range, and the rounding's ties: 123456789012345.125 has 18
    # significant digits, the last a 5 held exactly in binary (ties to even: ...12, not ...13).
    p10 = 10.0 ** np.arange(-20, 21)
    values = [
        *p10, *np.nextafter(p10, 0), *np.nextafter(p10, np.inf), LOW, HIGH, np.nextafter(LOW, 0),
        np.nextafter(HIGH, 0), 123456789012345.125, 123456789012345.375, 0.5, 2.0**-50, 2.0**53,
        1e-4, 9.9999999999999995e-05, 0.1, 0.3, 23.796500000000002, 0.005, 5e-324, 2.2250738585072014e-308,
        1.7976931348623157e308, 0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, 100.0, 65536.0,
    ]  # fmt: skip
    check(values + [-v for v in values])


def test_integer_columns():
    rng = np.random.default_rng(1)
    ints = rng.integers(-(2**53), 2**53, 300).astype(np.float64)
    ints[:4] = (0, -1, 2**53, -(2**53))
    floats = rng.standard_normal(300)
    check(np.stack([floats, ints, floats * 1e-9], axis=1), [False, True, False])


def test_many_random_values():
    """Every magnitude, as bits: mantissas at random over all exponents, and the estimates'
    own kind of numbers (near 1, small sigmas, times in seconds)."""
    rng = np.random.default_rng(2)
    bits = rng.integers(0, 2**63, 100_000, dtype=np.int64).view(np.float64)
    scaled = rng.standard_normal(100_000) * 10.0 ** rng.uniform(-17, 17, 100_000)
    times = np.round(rng.uniform(0, 1e4, 50_000), 4)
    check(np.concatenate([bits, scaled, rng.uniform(-1, 1, 50_000), times]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=40))
def test_any_floats(values):
    check(values)


def test_decimal_exponent_boundaries():
    """Around every power of ten and power of two in the compiled range, where the digit
    count estimated from the binary exponent is one off, a few representable steps each way,
    in all three notations (fixed, "0.000ddd", "d.ddde-XX")."""
    anchors = np.concatenate([10.0 ** np.arange(-15, 17), 2.0 ** np.arange(-50, 54)])
    steps = []
    for a in anchors:
        lo = hi = a
        for _ in range(3):
            lo, hi = np.nextafter(lo, 0), np.nextafter(hi, np.inf)
            steps += [lo, hi]
    values = np.concatenate([anchors, steps])
    check(np.concatenate([values, -values]))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(min_value=LOW, max_value=HIGH, exclude_max=True),
            st.floats(allow_nan=True, allow_infinity=True, width=32),
            st.integers(-(2**53), 2**53),
            st.booleans(),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_rows_against_format(rows):
    """Whole rows (in-range floats of either sign, float32-rounded values, integers) against
    ``format(v, ".17g")`` cell by cell: an implementation of %.17g apart from the one the
    other tests compare with."""
    table = np.array([[v if neg else -v, w, float(i)] for v, w, i, neg in rows], dtype=np.float64)
    ints = np.array([False, False, True])
    expected = "".join(
        f"{format(a, '.17g')},{format(b, '.17g')},{int(c)}\n" for a, b, c in table.tolist()
    ).encode("ascii")
    assert bytes(format_rows(table, ints)) == expected
