"""The compiled kernels behind :mod:`groupplan._fast` (numba; imported only when a run uses them).

Module-level functions, so that numba's disk cache (``cache=True``) finds them again in the
next process: the first run on a machine compiles them (a few seconds), later ones load them.

The kernels take the positions as one flat array z = q.ravel() (x0, y0, x1, y1, ...) and work
on blocks of :data:`B` rows: a block's x and y are copied into short contiguous buffers (in L1),
where every loop is simple enough for LLVM to vectorise, and each sum is accumulated per block
and then over blocks (blocked summation). LLVM does not vectorise a float max: the squared norms
are >= 0, whose IEEE bit patterns order as int64, so the maxima are taken over int64 views (the
same values exactly). The kernels are serial: one core gives 5-6x a copy of the positions a step
at N = 10^6, within the target, and a serial kernel is safe under fork (the hostile-input tests
fork; GNU OpenMP is not fork-safe) and from several Python threads (Dask workers).
"""

import numpy as np
from numba import njit

from ._fast import BLOCK as B

__all__ = ["moments", "held_step", "held_substep", "cells_clearance"]

# Reassociation lets LLVM vectorise the sums. The moments assume nothing more (a NaN or Inf in
# the positions must come out in them: the group node reports it); the other kernels run on
# positions known to be finite (the node found their moments finite; clearance checks), so
# they may also assume no NaN or Inf.
_FINITE = dict(cache=True, nogil=True, fastmath={"reassoc", "contract", "nnan", "ninf", "nsz"})


def finite_jit(fn=None, **options):
    """njit with the finite-math flags (and any more options)."""
    return njit(**_FINITE, **options) if fn is None else njit(**_FINITE)(fn)


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def moments(z):
    # no finite-math flags here: a NaN or Inf in the positions must come out in the moments
    n = z.size // 2
    x0, y0 = z[0], z[1]  # shifted by the first robot: accurate far from the origin
    sx = sy = 0.0
    for start in range(0, n, B):
        bx = by = 0.0
        for j in range(min(B, n - start)):
            bx += z[2 * (start + j)] - x0
            by += z[2 * (start + j) + 1] - y0
        sx += bx
        sy += by
    mx, my = x0 + sx / n, y0 + sy / n
    sxx = sxy = syy = 0.0
    for start in range(0, n, B):
        bxx = bxy = byy = 0.0
        for j in range(min(B, n - start)):
            dx, dy = z[2 * (start + j)] - mx, z[2 * (start + j) + 1] - my
            bxx += dx * dx
            bxy += dx * dy
            byy += dy * dy
        sxx += bxx
        sxy += bxy
        syy += byy
    return mx, my, sxx / n, sxy / n, syy / n


@finite_jit
def load_block(z, start, count, x, y):
    for j in range(count):
        x[j], y[j] = z[2 * (start + j)], z[2 * (start + j) + 1]


@finite_jit
def contain_block(x, y, count, mx, my, W, m):
    """The containment form of a block into m; its max as int64 bits."""
    w00, w01, w10, w11 = W[0, 0], W[0, 1], W[1, 0], W[1, 1]
    for j in range(count):
        dx, dy = x[j] - mx, y[j] - my
        wx, wy = w00 * dx + w01 * dy, w10 * dx + w11 * dy
        m[j] = wx * wx + wy * wy
    im = m.view(np.int64)
    top = np.int64(0)
    for j in range(count):
        top = im[j] if im[j] > top else top
    return top


@finite_jit
def note_block(m, count, start, top, best, at, bound, outside):
    """``(best, at)`` updated with a block's max ``top`` (its first row), and the block's rows
    above ``bound`` marked in ``outside`` (all as int64 bits)."""
    im = m.view(np.int64)
    if top > best:
        best = top
        for j in range(count):
            if im[j] == top:
                at = start + j
                break
    if top > bound:
        for j in range(count):
            if im[j] > bound:
                outside[start + j] = True
    return best, at


@finite_jit
def held_step(z, A, c, mx, my, W, bound, outside, h, speed2_max, u, store):
    n = z.size // 2
    a00, a01, a10, a11, c0, c1 = A[0, 0], A[0, 1], A[1, 0], A[1, 1], c[0], c[1]
    x, y, ux, uy, m, s2 = np.empty(B), np.empty(B), np.empty(B), np.empty(B), np.empty(B), np.empty(B)
    is2, smax = s2.view(np.int64), speed2_max.view(np.int64)
    best, at, top = np.int64(-1), -1, np.int64(0)
    power = sux = suy = c00 = c01 = c10 = c11 = 0.0
    for start in range(0, n, B):
        count = min(B, n - start)
        load_block(z, start, count, x, y)
        best, at = note_block(m, count, start, contain_block(x, y, count, mx, my, W, m), best, at, bound,
                              outside)  # before the block moves
        p = sx = sy = b00 = b01 = b10 = b11 = 0.0
        for j in range(count):
            vx, vy = x[j] * a00 + y[j] * a10 + c0, x[j] * a01 + y[j] * a11 + c1
            ux[j], uy[j] = vx, vy
            q2 = vx * vx + vy * vy
            s2[j] = q2
            p += q2
            dx, dy = x[j] - mx, y[j] - my
            sx += vx
            sy += vy
            b00 += dx * vx
            b01 += dx * vy
            b10 += dy * vx
            b11 += dy * vy
        power += p
        sux += sx
        suy += sy
        c00 += b00
        c01 += b01
        c10 += b10
        c11 += b11
        for j in range(count):  # this step's top speed, and every robot's so far
            v, o = is2[j], smax[start + j]
            top = v if v > top else top
            smax[start + j] = v if v > o else o
        for j in range(count):
            z[2 * (start + j)], z[2 * (start + j) + 1] = x[j] + h * ux[j], y[j] + h * uy[j]
        if store:  # kept for the control period's later steps
            for j in range(count):
                u[2 * (start + j)], u[2 * (start + j) + 1] = ux[j], uy[j]
    return best, at, top, np.array([power, sux, suy, c00, c01, c10, c11])


@finite_jit
def held_substep(z, u, mx, my, W, bound, outside, h):
    n = z.size // 2
    x, y, m = np.empty(B), np.empty(B), np.empty(B)
    best, at = np.int64(-1), -1
    for start in range(0, n, B):
        count = min(B, n - start)
        load_block(z, start, count, x, y)
        best, at = note_block(m, count, start, contain_block(x, y, count, mx, my, W, m), best, at, bound, outside)
        for j in range(2 * count):
            z[2 * start + j] += h * u[2 * start + j]
    return best, at


@finite_jit
def cells_clearance(z, planes, starts, out):
    n = z.size // 2
    x, y, cur, best = np.empty(B), np.empty(B), np.empty(B), np.empty(B)
    for a in range(0, n, B):  # edges outside, robots inside: the inner loops vectorise
        m = min(B, n - a)
        load_block(z, a, m, x, y)
        best[:m] = -1e308
        for k in range(starts.size - 1):
            cur[:m] = 1e308
            for e in range(starts[k], starts[k + 1]):
                ax, ay, b = planes[e, 0], planes[e, 1], planes[e, 2]
                for i in range(m):
                    cur[i] = min(cur[i], b - ax * x[i] - ay * y[i])
            for i in range(m):
                best[i] = max(best[i], cur[i])
        out[a:a + m] = best[:m]
