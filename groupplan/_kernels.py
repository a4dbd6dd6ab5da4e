"""Vectorised kernels on the robots' (N, d) arrays: the hot path of the law and the simulation."""

import numpy as np

__all__ = ["affine_rows", "row_mean", "row_norms2", "cross_moments"]


def _pair_block(A):
    """``kron(I_2, A)`` without np.kron's overhead."""
    d = A.shape[0]
    B = np.zeros((2 * d, 2 * d))
    B[:d, :d] = A
    B[d:, d:] = A
    return B


def affine_rows(q, M, c, out=None):
    """``q M + c`` for an (N, d) array q, a (d, d) matrix M and a (d,) offset c, fast.

    BLAS multiplies an (N, d) by a (d, d) matrix poorly for d = 2 or 3; pairs of rows are
    multiplied as one (N/2, 2d) block by ``kron(I_2, M)`` instead, and for d = 2 the offset is
    added through a complex view (a contiguous pass). Same arithmetic, about 4x faster at
    N = 10^6. ``out`` may be given (not overlapping q).
    """
    n, d = q.shape
    if out is None:
        out = np.empty_like(q, order="C")
    if n < 2 or not (q.flags.c_contiguous and out.flags.c_contiguous):
        np.matmul(q, M, out=out)
        out += c
        return out
    m = n - n % 2
    np.matmul(q[:m].reshape(m // 2, 2 * d), _pair_block(M), out=out[:m].reshape(m // 2, 2 * d))
    if m < n:
        np.matmul(q[m:], M, out=out[m:])
    if d == 2:
        flat = out.view(np.complex128).reshape(n)
        flat += complex(c[0], c[1])
    else:
        out += c
    return out


def row_mean(x):
    """Mean of the rows of an (N, d) array; for d = 2 through a complex view (one contiguous pass)."""
    n, d = x.shape
    if d == 2 and x.flags.c_contiguous and x.dtype == np.float64:
        m = x.view(np.complex128).reshape(n).sum() / n
        return np.array([m.real, m.imag])
    return x.mean(axis=0)


def row_norms2(x):
    """Squared norm of every row of an (N, d) array, without a strided reduction over the short
    trailing axis: for d = 2 through a complex view, else a square and a matrix-vector product."""
    n, d = x.shape
    if d == 2 and x.flags.c_contiguous and x.dtype == np.float64:
        z = x.view(np.complex128).reshape(n)
        out = z.real * z.real
        out += z.imag * z.imag
        return out
    return np.square(x) @ np.ones(d)


def cross_moments(x, y):
    """``x^T y`` (d, d) for two (N, d) arrays; for d = 2 from two complex dot products (one fast
    pass each) instead of a (2, N) by (N, 2) matrix product."""
    n, d = x.shape
    if d == 2 and x.flags.c_contiguous and y.flags.c_contiguous and x.dtype == y.dtype == np.float64:
        z, w = x.view(np.complex128).reshape(n), y.view(np.complex128).reshape(n)
        a, b = np.vdot(z, w), np.dot(z, w)  # sum conj(z) w and sum z w
        xa, yb = 0.5 * (a.real + b.real), 0.5 * (a.real - b.real)
        xb, ya = 0.5 * (a.imag + b.imag), 0.5 * (b.imag - a.imag)
        return np.array([[xa, xb], [ya, yb]])
    return x.T @ y
