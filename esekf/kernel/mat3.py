"""3-vectors and 3x3 matrices as tuples (row-major 9-tuples) for the kernel.

Tuples live in registers: no allocation, and no aliasing between scratch arrays for the
compiler to fear, which is what makes the per-sample covariance arithmetic fast.
"""

from __future__ import annotations

import math

from esekf.kernel.jit import kernel


@kernel
def mul(A, B):
    """A B."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@kernel
def mul_t(A, B):
    """A B^T."""
    return (
        A[0] * B[0] + A[1] * B[1] + A[2] * B[2],
        A[0] * B[3] + A[1] * B[4] + A[2] * B[5],
        A[0] * B[6] + A[1] * B[7] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[1] + A[5] * B[2],
        A[3] * B[3] + A[4] * B[4] + A[5] * B[5],
        A[3] * B[6] + A[4] * B[7] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[1] + A[8] * B[2],
        A[6] * B[3] + A[7] * B[4] + A[8] * B[5],
        A[6] * B[6] + A[7] * B[7] + A[8] * B[8],
    )


@kernel
def t(A):
    """A^T."""
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


@kernel
def axpy(a, X, Y):
    """a X + Y."""
    return (
        a * X[0] + Y[0], a * X[1] + Y[1], a * X[2] + Y[2],
        a * X[3] + Y[3], a * X[4] + Y[4], a * X[5] + Y[5],
        a * X[6] + Y[6], a * X[7] + Y[7], a * X[8] + Y[8],
    )


@kernel
def add_diag(A, d):
    """A + d I."""
    return (A[0] + d, A[1], A[2], A[3], A[4] + d, A[5], A[6], A[7], A[8] + d)


@kernel
def sym(A):
    """The symmetric part (A + A^T) / 2."""
    a01 = 0.5 * (A[1] + A[3])
    a02 = 0.5 * (A[2] + A[6])
    a12 = 0.5 * (A[5] + A[7])
    return (A[0], a01, a02, a01, A[4], a12, a02, a12, A[8])


@kernel
def mv(A, v):
    """A v."""
    return (
        A[0] * v[0] + A[1] * v[1] + A[2] * v[2],
        A[3] * v[0] + A[4] * v[1] + A[5] * v[2],
        A[6] * v[0] + A[7] * v[1] + A[8] * v[2],
    )


@kernel
def mtv(A, v):
    """A^T v."""
    return (
        A[0] * v[0] + A[3] * v[1] + A[6] * v[2],
        A[1] * v[0] + A[4] * v[1] + A[7] * v[2],
        A[2] * v[0] + A[5] * v[1] + A[8] * v[2],
    )


@kernel
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def add_outer(A, s, a, b):
    """A + s a b^T."""
    sa0, sa1, sa2 = s * a[0], s * a[1], s * a[2]
    return (
        A[0] + sa0 * b[0], A[1] + sa0 * b[1], A[2] + sa0 * b[2],
        A[3] + sa1 * b[0], A[4] + sa1 * b[1], A[5] + sa1 * b[2],
        A[6] + sa2 * b[0], A[7] + sa2 * b[1], A[8] + sa2 * b[2],
    )


@kernel
def v_axpy(a, x, y):
    """a x + y for 3-vectors."""
    return (a * x[0] + y[0], a * x[1] + y[1], a * x[2] + y[2])


@kernel
def skew(v):
    """[v]x, Sola (2017) sec. 1.2.2."""
    return (0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)


@kernel
def right_jacobian(v, sign):
    """Jr(v) for sign = 1, Jl(v) = Jr(-v) for sign = -1 (Sola sec. 4.3.3).

    Jr(v) = I - (1 - cos a) / a^2 [v]x + (a - sin a) / a^3 [v]x^2, a = |v|, written with
    [v]x^2 = v v^T - a^2 I; below a = 1e-2 the two coefficients use their Taylor series
    (truncation error < 1e-15).
    """
    a2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    if a2 < 1e-4:
        c1 = 0.5 - a2 * (1.0 / 24.0 - a2 / 720.0)
        c2 = 1.0 / 6.0 - a2 * (1.0 / 120.0 - a2 / 5040.0)
    else:
        a = math.sqrt(a2)
        c1 = (1.0 - math.cos(a)) / a2
        c2 = (a - math.sin(a)) / (a2 * a)
    c1 *= sign
    d = 1.0 - c2 * a2
    x, y, z = v[0], v[1], v[2]
    cx, cy, cz = c2 * x, c2 * y, c2 * z
    return (
        d + cx * x, c1 * z + cx * y, -c1 * y + cx * z,
        -c1 * z + cy * x, d + cy * y, c1 * x + cy * z,
        c1 * y + cz * x, -c1 * x + cz * y, d + cz * z,
    )


@kernel
def scale(a, X):
    """a X (9-tuple)."""
    return (a * X[0], a * X[1], a * X[2], a * X[3], a * X[4], a * X[5], a * X[6], a * X[7], a * X[8])


@kernel
def lin2(a, x, b, y):
    """a x + b y for 3-vectors."""
    return (a * x[0] + b * y[0], a * x[1] + b * y[1], a * x[2] + b * y[2])


@kernel
def sym_pair(A, k, v):
    """A + k v^T + v k^T for a symmetric A: the upper triangle computed, the lower its mirror,
    so the result is exactly symmetric."""
    a00 = A[0] + k[0] * v[0] + v[0] * k[0]
    a01 = A[1] + k[0] * v[1] + v[0] * k[1]
    a02 = A[2] + k[0] * v[2] + v[0] * k[2]
    a11 = A[4] + k[1] * v[1] + v[1] * k[1]
    a12 = A[5] + k[1] * v[2] + v[1] * k[2]
    a22 = A[8] + k[2] * v[2] + v[2] * k[2]
    return (a00, a01, a02, a01, a11, a12, a02, a12, a22)


@kernel
def mul_t_sym(A, B, C, D):
    """A B^T + C D^T where the sum is known to be symmetric: the upper triangle computed, the
    lower its mirror."""
    a00 = A[0] * B[0] + A[1] * B[1] + A[2] * B[2] + C[0] * D[0] + C[1] * D[1] + C[2] * D[2]
    a01 = A[0] * B[3] + A[1] * B[4] + A[2] * B[5] + C[0] * D[3] + C[1] * D[4] + C[2] * D[5]
    a02 = A[0] * B[6] + A[1] * B[7] + A[2] * B[8] + C[0] * D[6] + C[1] * D[7] + C[2] * D[8]
    a11 = A[3] * B[3] + A[4] * B[4] + A[5] * B[5] + C[3] * D[3] + C[4] * D[4] + C[5] * D[5]
    a12 = A[3] * B[6] + A[4] * B[7] + A[5] * B[8] + C[3] * D[6] + C[4] * D[7] + C[5] * D[8]
    a22 = A[6] * B[6] + A[7] * B[7] + A[8] * B[8] + C[6] * D[6] + C[7] * D[7] + C[8] * D[8]
    return (a00, a01, a02, a01, a11, a12, a02, a12, a22)


@kernel
def mul_t_sym1(A, B):
    """A B^T where it is known to be symmetric: the upper triangle computed, the lower its
    mirror."""
    a00 = A[0] * B[0] + A[1] * B[1] + A[2] * B[2]
    a01 = A[0] * B[3] + A[1] * B[4] + A[2] * B[5]
    a02 = A[0] * B[6] + A[1] * B[7] + A[2] * B[8]
    a11 = A[3] * B[3] + A[4] * B[4] + A[5] * B[5]
    a12 = A[3] * B[6] + A[4] * B[7] + A[5] * B[8]
    a22 = A[6] * B[6] + A[7] * B[7] + A[8] * B[8]
    return (a00, a01, a02, a01, a11, a12, a02, a12, a22)


@kernel
def add_mul_t_sym(C, D, B):
    """C + D B^T where the sum is known to be symmetric: the upper triangle computed, the
    lower its mirror."""
    a00 = C[0] + D[0] * B[0] + D[1] * B[1] + D[2] * B[2]
    a01 = C[1] + D[0] * B[3] + D[1] * B[4] + D[2] * B[5]
    a02 = C[2] + D[0] * B[6] + D[1] * B[7] + D[2] * B[8]
    a11 = C[4] + D[3] * B[3] + D[4] * B[4] + D[5] * B[5]
    a12 = C[5] + D[3] * B[6] + D[4] * B[7] + D[5] * B[8]
    a22 = C[8] + D[6] * B[6] + D[7] * B[7] + D[8] * B[8]
    return (a00, a01, a02, a01, a11, a12, a02, a12, a22)
