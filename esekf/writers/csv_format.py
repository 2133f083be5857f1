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
_E8 = np.uint64(10**8)
_HUNDRED = np.uint64(100)
# 5**q, q = 0..32, as (high, low) 64-bit halves
_POW5_HI = np.array([(5**q) >> 64 for q in range(33)], dtype=np.uint64)
_POW5_LO = np.array([(5**q) & (2**64 - 1) for q in range(33)], dtype=np.uint64)
# "00", "01", ..., "99"
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype=np.uint8)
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
def _put_pairs(digits, at, v):
    """The 8 decimal digits of v (below 10**8, leading zeros kept) into digits[at:at + 8],
    two at a time."""
    for j in range(6, -2, -2):
        p = np.int64(v % _HUNDRED) * 2
        v //= _HUNDRED
        digits[at + j] = _PAIRS[p]
        digits[at + j + 1] = _PAIRS[p + 1]


@kernel
def _put_g17(out, at, u):
    """%.17g of the float with bits u, 1e-15 <= |x| < 1e16; returns the new position."""
    if u >> np.uint64(63):
        out[at] = 45  # "-"
        at += 1
    m = (u & ((_ONE << np.uint64(52)) - _ONE)) | (_ONE << np.uint64(52))
    e = np.int64((u >> np.uint64(52)) & np.uint64(0x7FF)) - 1075
    # |x| lies in [2**b, 2**(b + 1)) for b = e + 52, so its decimal exponent is
    # k = floor(b log10(2)) or k + 1: 78913 / 2**18 is log10(2) closely enough for |b| < 1650.
    k = ((e + 52) * 78913) >> 18
    f, verdict = _scaled(m, e, 16 - k)
    if f >= _E17:
        k += 1
        f, verdict = _scaled(m, e, 16 - k)
    if verdict > 0 or (verdict == 0 and (f & _ONE)):
        f += _ONE
        if f == _E17:
            f = _E16
            k += 1
    # The 17 digits go straight to where they belong, after any "0.000" the notation puts
    # before them; fixed notation then moves the integer digits one place left to make room
    # for the point, and the trailing zeros are cut.
    if k >= -4 and k < 0:
        out[at] = 48
        out[at + 1] = 46
        for i in range(-k - 1):
            out[at + 2 + i] = 48
        first = at + 1 - k
    else:
        first = at + 1
    hi = f // _E8
    lead = hi // _E8
    out[first] = np.uint8(48 + np.int64(lead))
    _put_pairs(out, first + 1, hi - lead * _E8)
    _put_pairs(out, first + 9, f - hi * _E8)
    end = first + 17
    while out[end - 1] == 48:
        end -= 1
    if k < -4:  # "d.ddde-XX", k in -15..-5
        out[at] = out[first]
        out[first] = 46  # "."
        if end == first + 1:
            end = first  # a single digit: no point
        out[end] = 101  # "e"
        out[end + 1] = 45
        out[end + 2] = 48 + (-k) // 10
        out[end + 3] = 48 + (-k) % 10
        return end + 4
    if k >= 0:  # fixed, k + 1 digits before the point (k <= 15)
        for i in range(k + 1):
            out[at + i] = out[first + i]
        if end <= first + k + 1:
            return at + k + 1  # an integer: no point
        out[first + k] = 46
    return end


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
                at = _put_g17(out, at, bits[i, col])
            out[at] = 44 if col < c - 1 else 10  # "," or "\n"
            at += 1
    return at
