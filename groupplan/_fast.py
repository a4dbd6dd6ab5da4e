"""Compiled kernels for the closed loop at large N (d = 2): a few passes over the robots a step.

A closed-loop step with numpy is a dozen whole-array operations (moments, deviations, the law's
velocities, their squared norms, the containment form, the move, the speed record), each a pass
over memory with its own temporary: 28x a copy of the positions at N = 10^6. The same
arithmetic as fused loops over blocks of rows, compiled by numba (:mod:`groupplan._compiled`),
allocates nothing of size N and reads the positions three times: 6-8x a copy on one core
(``groupplan bench large``). numba is used because it turns exactly these loops into machine
code without a C build; it is imported only when a run has :data:`MIN_ROBOTS` robots or more,
and the kernels are compiled once per machine (about 2 s) and loaded from numba's disk cache
afterwards (about 50 ms).

The kernels are the numpy path's formulas, row by row; the numpy path stays the reference and
the path for small N, d = 3, absent or stuck robots and the group hold. Tests run both paths on
the same runs and compare them. Sums are accumulated in blocks of :data:`BLOCK` rows after a
shift by the first robot (accurate far from the origin).
"""

import numpy as np

__all__ = ["MIN_ROBOTS", "BLOCK", "available", "moments", "held_step", "held_substep", "cells_clearance"]

#: Runs with at least this many robots use the compiled kernels (when numba is installed).
MIN_ROBOTS = 50_000
#: Rows per block of the kernels (and per partial sum: blocked summation). Read when the kernels
#: are compiled.
BLOCK = 512

_kernels = None
_failed = None


def available(n_robots, d=2):
    """Whether a run of ``n_robots`` in d dimensions uses the compiled kernels."""
    return d == 2 and n_robots >= MIN_ROBOTS and _load() is not None


def _load():
    """The compiled kernels, or None when numba cannot be imported (the numpy path is used)."""
    global _kernels, _failed
    if _kernels is None and _failed is None:
        try:
            _kernels = _compile()
        except ImportError as exc:  # numba is a dependency; a broken install falls back to numpy
            _failed = exc
    return _kernels


def _compile():
    from . import _compiled  # imports numba, and loads the kernels from numba's disk cache

    return {name: getattr(_compiled, name) for name in _compiled.__all__}


def _flat(q):
    """The (N, 2) positions as one flat view (x0, y0, x1, ...); refuses to copy (the kernels
    write in place)."""
    z = q.view()
    z.shape = (q.size,)  # raises AttributeError rather than copy a non-contiguous array
    return z


def _bits(x):
    return np.float64(x).view(np.int64)


def _value(bits):
    return float(np.int64(bits).view(np.float64))


def moments(q):
    """``(mu, Sigma)`` of an (N, 2) C-contiguous float array, as :func:`abstraction.base.moments`."""
    mx, my, sxx, sxy, syy = _load()["moments"](_flat(q))
    return np.array([mx, my]), np.array([[sxx, sxy], [sxy, syy]])


def held_step(q, A, c, mu, W, bound, outside, h, speed2_max, u=None):
    """One step of every robot holding the law's velocity ``u_i = q_i A + c``, in place.

    Per robot, before it moves: the containment form ``m_i = |W (q_i - mu)|^2`` (robots with
    ``m_i > bound`` are marked in the bool array ``outside``); then ``u_i`` (kept in ``u`` when
    given, for the control period's later steps), its squared norm (into the largest so far,
    ``speed2_max``) and ``q_i += h u_i``. Returns ``(max m_i, its robot, sum |u_i|^2,
    max |u_i|^2, mean u, (q - mu)^T u / N)``."""
    store = u is not None
    best, at, top, sums = _load()["held_step"](
        _flat(q), _f(A), _f(c), float(mu[0]), float(mu[1]), _f(W), _bits(bound), outside, float(h), speed2_max,
        _flat(u) if store else np.empty(0), store)
    n = q.shape[0]
    power, ux, uy, c00, c01, c10, c11 = sums
    return (_value(best), int(at), float(power), _value(top), np.array([ux, uy]) / n,
            np.array([[c00, c01], [c10, c11]]) / n)


def held_substep(q, u, mu, W, bound, outside, h):
    """A later step of the control period: the containment form as in :func:`held_step`, then
    ``q += h u``. Returns ``(max m_i, its robot)``."""
    best, at = _load()["held_substep"](_flat(q), _flat(u), float(mu[0]), float(mu[1]), _f(W), _bits(bound), outside,
                                       float(h))
    return _value(best), int(at)


def cells_clearance(q, planes, starts, out):
    """Per robot, the largest over cells of the smallest ``b - a . q`` over the cell's edges;
    ``planes`` (E, 3) rows ``(a_x, a_y, b)`` with cell k's edges at ``starts[k]:starts[k + 1]``.
    Finite positions only (the caller checks)."""
    _load()["cells_clearance"](_flat(np.ascontiguousarray(q, dtype=float)), planes, starts, out)
    return out


def _f(a):
    return np.ascontiguousarray(a, dtype=float)
