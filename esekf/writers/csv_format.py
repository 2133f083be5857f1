"""Rows of numbers as CSV text in compiled code, the bytes Python's ``"%.17g"`` and ``"%d"`` give.

``%.17g`` writes a float's exact binary value correctly rounded (ties to even) to 17
significant digits, which reads back to the same float64. Here the digits come from exact
integer arithmetic: a double is ``m * 2**e`` (``m`` below 2**53), so ``x * 10**q`` is
``m * 5**q * 2**(e + q)``; for ``1e-15 <= |x| < 1e16`` (``q`` at most 32) ``m * 5**q`` fits
in 128 bits, held as two uint64 halves, and the 17 digits are that product shifted, the
shifted-out bits deciding the rounding. Cells outside that range (rare in estimates: the
time, unit quaternions, sigmas and NIS lie inside) are formatted by Python and copied in,
so every cell is exactly what ``%`` writes.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel.jit import compiled, kernel
from esekf.writers.csv_text import HIGH, LOW, MAX_CELL, arguments, format_rows

__all__ = ["HIGH", "LOW", "MAX_CELL", "arguments", "format_rows"]


_U32 = np.uint64(32)
_M32 = np.uint64(0xFFFFFFFF)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_MAX = np.uint64(2**64 - 1)
_TEN = np.uint64(10)
_E16 = np.uint64(10**16)
_E17 = np.uint64(10**17)
# 5**q, q = 0..32, as (high, low) 64-bit halves
_POW5_HI = np.array([(5**q) >> 64 for q in range(33)], dtype=np.uint64)
_POW5_LO = np.array([(5**q) & (2**64 - 1) for q in range(33)], dtype=np.uint64)
_NAN = np.frombuffer(b"nan", dtype=np.uint8)
_INF = np.frombuffer(b"inf", dtype=np.uint8)


@kernel
def _mul64(a, b):
    """a * b as (high, low) uint64 halves."""
    a0, a1 = a & _M32, a >> _U32
    b0, b1 = b & _M32, b >> _U32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _U32) + (p01 & _M32) + (p10 & _M32)
    return p11 + (p01 >> _U32) + (p10 >> _U32) + (mid >> _U32), (p00 & _M32) | (mid << _U32)


@kernel
def _scaled(m, e, q):
    """floor(m * 2**e * 10**q) (2**64 - 1 where it does not fit in 64 bits) and
    the rounding's verdict: 1 if the dropped part is above a half, 0 at exactly a half,
    -1 below (or nothing dropped)."""
    hi, lo = _mul64(m, _POW5_LO[q])
    hi += m * _POW5_HI[q]
    t = e + q
    if t >= 0:
        if hi != _ZERO or t >= 64 or (t > 0 and (lo >> np.uint64(64 - t)) != _ZERO):
            return _MAX, -1
        return lo << np.uint64(t), -1
    s = -t
    if s >= 128:
        return _ZERO, -1
    if s >= 64:
        f = hi >> np.uint64(s - 64) if s > 64 else hi
        r_hi = hi & ((_ONE << np.uint64(s - 64)) - _ONE) if s > 64 else _ZERO
        r_lo = lo
        h_hi = _ONE << np.uint64(s - 65) if s > 64 else _ZERO
        h_lo = _ZERO if s > 64 else _ONE << np.uint64(63)
    else:
        if (hi >> np.uint64(s)) != _ZERO:
            return _MAX, -1
        f = (lo >> np.uint64(s)) | (hi << np.uint64(64 - s))
        r_hi = _ZERO
        r_lo = lo & ((_ONE << np.uint64(s)) - _ONE)
        h_hi = _ZERO
        h_lo = _ONE << np.uint64(s - 1)
    if r_hi > h_hi or (r_hi == h_hi and r_lo > h_lo):
        return f, 1
    if r_hi == h_hi and r_lo == h_lo:
        return f, 0
    return f, -1


@kernel
def _put_uint(out, at, v, digits):
    """v in decimal, at least 1 digit; returns the new position."""
    n = 1
    w = v
    while w >= _TEN:
        w //= _TEN
        n += 1
    for i in range(n - 1, -1, -1):
        digits[i] = np.uint8(48 + np.int64(v % _TEN))
        v //= _TEN
    for i in range(n):
        out[at + i] = digits[i]
    return at + n


@kernel
def _put_g17(out, at, x, u, digits):
    """%.17g of x (its bits u), a float with 1e-15 <= |x| < 1e16; returns the new position."""
    if u >> np.uint64(63):
        out[at] = 45  # "-"
        at += 1
    m = (u & ((_ONE << np.uint64(52)) - _ONE)) | (_ONE << np.uint64(52))
    e = np.int64((u >> np.uint64(52)) & np.uint64(0x7FF)) - 1075
    k = np.int64(np.floor(np.log10(abs(x))))
    f, verdict = _ZERO, -1
    for _ in range(4):  # log10 may be one off next to a power of ten
        q = 16 - k
        if q < 0:
            q = 0
        if q > 32:
            q = 32
        f, verdict = _scaled(m, e, q)
        if f >= _E17:
            k += 1
        elif f < _E16:
            k -= 1
        else:
            break
    if verdict > 0 or (verdict == 0 and (f & _ONE)):
        f += _ONE
        if f == _E17:
            f = _E16
            k += 1
    for i in range(16, -1, -1):
        digits[i] = np.uint8(48 + np.int64(f % _TEN))
        f //= _TEN
    last = 16
    while digits[last] == 48:
        last -= 1
    if k >= 0:  # fixed, k + 1 digits before the point (k <= 15)
        for i in range(k + 1):
            out[at + i] = digits[i]
        at += k + 1
        if last > k:
            out[at] = 46  # "."
            at += 1
            for i in range(k + 1, last + 1):
                out[at] = digits[i]
                at += 1
    elif k >= -4:
        out[at] = 48
        out[at + 1] = 46
        at += 2
        for _ in range(-k - 1):
            out[at] = 48
            at += 1
        for i in range(last + 1):
            out[at] = digits[i]
            at += 1
    else:  # k in -15..-5: "d.ddde-XX"
        out[at] = digits[0]
        at += 1
        if last > 0:
            out[at] = 46
            at += 1
            for i in range(1, last + 1):
                out[at] = digits[i]
                at += 1
        out[at] = 101  # "e"
        out[at + 1] = 45
        out[at + 2] = 48 + (-k) // 10
        out[at + 3] = 48 + (-k) % 10
        at += 4
    return at


@compiled(_nrt=False, nogil=True)
def _format(block, bits, is_int, fast, extra, extra_at, out):
    """The rows of block (m, c) (bits: the same memory as uint64) as CSV lines into out
    (uint8, at least m * c * MAX_CELL + 32 bytes plus the cells of extra); returns the
    bytes written.

    is_int (c,): columns written ``%d`` (their values exact integers); fast (m, c): the
    cells in :func:`_fast_range` (ignored for integer columns); the other cells' text is
    extra[extra_at[j]:extra_at[j + 1]], the j-th such cell row by row."""
    digits = out[out.shape[0] - 32 :]  # scratch: the buffer's last bytes, written last if ever
    at = 0
    j = 0
    m, c = block.shape
    for i in range(m):
        for col in range(c):
            x = block[i, col]
            if is_int[col]:
                v = np.int64(x)
                if v < 0:
                    out[at] = 45
                    at += 1
                    v = -v
                at = _put_uint(out, at, np.uint64(v), digits)
            elif not fast[i, col]:
                for b in range(extra_at[j], extra_at[j + 1]):
                    out[at] = extra[b]
                    at += 1
                j += 1
            elif x != x:
                for b in range(3):
                    out[at + b] = _NAN[b]
                at += 3
            elif x == 0.0 or x == np.inf or x == -np.inf:
                if np.signbit(x):
                    out[at] = 45
                    at += 1
                if x == 0.0:
                    out[at] = 48
                    at += 1
                else:
                    for b in range(3):
                        out[at + b] = _INF[b]
                    at += 3
            else:
                at = _put_g17(out, at, x, bits[i, col], digits)
            out[at] = 44 if col < c - 1 else 10  # "," or "\n"
            at += 1
    return at
