"""The separation's pair slots: which pairs each knot holds apart, chosen from the motion.

Under the decoupled law a pair's vector moves as ``Phi(t) v``, so pairs with the same start
vector ``v`` (or ``-v``) are one constraint: they form a *class*, and a slot holds a class. For a
motion (the maps ``Phi_k`` at the knots), every class's exact smallest length over every interval
is the minimum of a convex quadratic (:func:`groupplan.pairs.interval_minimum`); each knot's
slots take, from the candidates of its two intervals, the classes that bind or violate first,
then the closest others (docs/design.md sec. 5).

Up to :data:`groupplan.pairs.BRUTE_FORCE_ROBOTS` robots every pair is a candidate and the
minima of all intervals are computed at once (one array over intervals x classes); above, each
interval's candidates and the certificate for the rest come from
:func:`groupplan.pairs.closest_pairs`.
"""

import numpy as np

from ..pairs import BRUTE_FORCE_ROBOTS, closest_pairs

__all__ = ["Candidates", "candidates", "choose", "canonical"]

#: Entries of one (intervals x pairs) block of the brute-force minima (bounds its memory).
BLOCK = 2_000_000


def canonical(v):
    """Pair vectors with the sign that makes them comparable (x > 0, or x = 0 and y >= 0)."""
    v = np.array(v, dtype=float)
    flip = (v[:, 0] < 0) | ((v[:, 0] == 0) & (v[:, 1] < 0))
    v[flip] *= -1
    return v


class Candidates:
    """Classes of pair vectors and their interval minima for one motion.

    Attributes
    ----------
    keys : (C, 2) int64 ndarray
        Each class's canonical vector, rounded at 1e-10 of the widest pair (its identity).
    vecs : (C, 2) ndarray
        Each class's canonical vector.
    minima : (K, C) ndarray
        A class's smallest length over interval j where it is one of the interval's candidates
        (the ``floor`` and the ``count`` closest pairs), else inf.
    closest : (K,) int ndarray
        The class of each interval's closest pair (-1 if the interval has no pair).
    minimum : (K,) ndarray
        Each interval's exact smallest distance over every pair (certified).
    """

    def __init__(self, keys, vecs, minima, closest, minimum):
        self.keys, self.vecs, self.minima, self.closest, self.minimum = keys, vecs, minima, closest, minimum

    def index(self, vectors, scale):
        """Class index of each vector (-1 where it is no class here)."""
        lookup = {k: i for i, k in enumerate(map(tuple, self.keys.tolist()))}
        keys = np.round(canonical(vectors) * scale).astype(np.int64)
        return np.array([lookup.get(k, -1) for k in map(tuple, keys.tolist())], dtype=int)


def _classes(dev, scale):
    """Every pair (i < j), its class and the classes' keys and vectors."""
    ia, ib = np.triu_indices(dev.shape[0], 1)
    v = canonical(dev[ia] - dev[ib])
    keys = np.round(v * scale).astype(np.int64)
    keys_c, first, cls = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return ia, ib, cls.ravel(), keys_c, v[first]


def _brute(dev, Phi_k, count, floor, scale):
    """:class:`Candidates` over every pair, every interval at once (in blocks of intervals)."""
    ia, ib, cls, keys, vecs = _classes(dev, scale)
    K, P, C = Phi_k.shape[0] - 1, ia.size, keys.shape[0]
    v = dev[ia] - dev[ib]
    order = np.argsort(cls, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(cls[order]) != 0])
    minima, closest, minimum = np.full((K, C), np.inf), np.full(K, -1), np.full(K, np.inf)
    if P == 0:
        return Candidates(keys, vecs, minima, closest, minimum)
    kth = min(4 * count, P) - 1
    step = max(1, BLOCK // P)
    for a in range(0, K, step):
        b = min(K, a + step)
        A = np.einsum("pj,kij->kpi", v, Phi_k[a:b + 1])  # (b - a + 1, P, 2)
        va, w = A[:-1], A[1:] - A[:-1]
        ww = np.einsum("kpi,kpi->kp", w, w)
        s = np.clip(np.where(ww > 0, -np.einsum("kpi,kpi->kp", va, w) / np.where(ww > 0, ww, 1.0), 0.0), 0.0, 1.0)
        p = va + s[..., None] * w
        m = np.sqrt(np.einsum("kpi,kpi->kp", p, p))  # (b - a, P): every pair's exact minimum
        minimum[a:b] = m.min(axis=1)
        reach = np.maximum(floor, np.partition(m, kth, axis=1)[:, kth]) if kth >= 0 else np.full(b - a, floor)
        mc = np.minimum.reduceat(m[:, order], starts, axis=1)  # (b - a, C): each class's minimum
        closest[a:b] = cls[np.argmin(m, axis=1)]
        minima[a:b] = np.where(mc <= reach[:, None], mc, np.inf)
    return Candidates(keys, vecs, minima, closest, minimum)


def _sampled(dev, Phi_k, count, floor, scale):
    """:class:`Candidates` from :func:`closest_pairs` interval by interval (large N)."""
    K = Phi_k.shape[0] - 1
    parts, minimum = [], np.full(K, np.inf)
    for j in range(K):
        pairs, m, _, bound = closest_pairs(dev, Phi_k[j], Phi_k[j + 1], count=count, floor=floor)
        order = np.argsort(m, kind="stable")[:max(4 * count, int(np.sum(m <= floor)))]
        v = canonical(dev[pairs[order, 0]] - dev[pairs[order, 1]])
        parts.append((np.round(v * scale).astype(np.int64), v, m[order]))
        minimum[j] = min(float(m.min()) if m.size else np.inf, bound)
    all_keys = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 2), np.int64)
    keys, idx, inv = np.unique(all_keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    vecs = np.concatenate([p[1] for p in parts])[idx] if len(all_keys) else np.zeros((0, 2))
    minima, closest = np.full((K, keys.shape[0]), np.inf), np.full(K, -1)
    at = 0
    for j, (_, _, m) in enumerate(parts):
        c = inv[at:at + len(m)]
        np.minimum.at(minima[j], c, m)
        if len(m):
            closest[j] = c[0]
        at += len(m)
    return Candidates(keys, vecs, minima, closest, minimum)


def candidates(dev, Phi_k, *, count, floor, scale):
    """The classes each interval of the motion (maps ``Phi_k`` (K + 1, 2, 2)) may need held:
    its ``4 count`` closest pairs (``count`` = the slots of a knot) and every pair within
    ``floor``."""
    if dev.shape[0] <= BRUTE_FORCE_ROBOTS:
        return _brute(dev, Phi_k, count, floor, scale)
    return _sampled(dev, Phi_k, count, floor, scale)


def choose(cand, slots, sep, was=None):
    """Each knot's ``slots`` classes (K, slots) and whether a knot had more binding or violating
    classes than slots.

    Knot k (1..K) chooses among the candidates of intervals k - 1 and k, by rank then distance:
    a class it held (``was`` (K, C) bool) that binds (within 1 % of ``sep``), a class that
    violates, a class it held, any other; binding ones stay (dropping them makes the rounds
    cycle). With fewer candidates than slots the closest one repeats.
    """
    K, C = cand.minima.shape
    knot = cand.minima.copy()
    knot[:-1] = np.minimum(knot[:-1], cand.minima[1:])
    held = np.zeros((K, C), dtype=bool) if was is None else was
    rank = np.where(held & (knot <= sep * (1 + 1e-2)), 0, np.where(knot < sep, 1, np.where(held, 2, 3)))
    rank = np.where(np.isfinite(knot), rank, 4)
    order = np.lexsort((knot, rank), axis=-1)[:, :slots]
    if order.shape[1] < slots:  # fewer classes than slots
        order = np.hstack([order, np.repeat(order[:, :1], slots - order.shape[1], axis=1)])
    ok = np.take_along_axis(rank, order, axis=1) < 4
    chosen = np.where(ok, order, order[:, :1])
    overflow = was is not None and bool(np.any(np.sum(rank <= 1, axis=1) > slots))
    return chosen, overflow
