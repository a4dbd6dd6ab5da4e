"""Which robot pairs the planner's separation rows hold, knot by knot.

The program has ``S`` pair slots a knot: each holds one pair's start vector ``v`` and asks for
``|Phi_k v| >= separation`` there. Between solves the slots are refilled from the motion just
solved: each knot takes the pairs that come closest over its two intervals (exact interval
minima, :mod:`groupplan.pairs`), keeping the pairs it held that still bind. Pairs with equal
start vectors are one row (the motion moves them alike), so pairs are identified by their
canonical vector (sign fixed, rounded to 1e-10 of the formation's size).

The candidates of every interval are computed at once for up to
:data:`~groupplan.pairs.BRUTE_FORCE_ROBOTS` robots (every pair, one array operation over all
intervals) and by the certified k-d tree search of :func:`~groupplan.pairs.closest_pairs` above;
the choice is a loop over knots of small 1-D operations (no loop over robots or pairs).
"""

import numpy as np

from ..pairs import BRUTE_FORCE_ROBOTS, closest_pairs, interval_minimum

__all__ = ["canonical", "candidates", "choose"]


def canonical(v):
    """Pair vectors with the sign that makes them comparable (x > 0, or x = 0 and y >= 0)."""
    v = np.array(v, dtype=float)
    flip = (v[:, 0] < 0) | ((v[:, 0] == 0) & (v[:, 1] < 0))
    v[flip] *= -1
    return v


def candidates(dev, Phi_k, count, floor):
    """Each interval's pairs that come closest, sorted by their exact minimum over the interval.

    Parameters
    ----------
    dev : (N, 2) ndarray
        The robots' start deviations from their mean.
    Phi_k : (K + 1, 2, 2) ndarray
        The map at every knot.
    count : int
        Keep at least the ``4 count`` closest pairs of an interval.
    floor : float
        Keep every pair that comes within ``floor``.

    Returns
    -------
    per_interval : list of K ``(v (P_j, 2), minima (P_j,))``
        Canonical start vectors and interval minima, ascending.
    minimum : (K,) ndarray
        Each interval's smallest distance over every pair (certified).
    """
    K, n = len(Phi_k) - 1, dev.shape[0]
    per_interval, minimum = [], np.full(K, np.inf)
    if n <= BRUTE_FORCE_ROBOTS:
        i, j = np.triu_indices(n, 1)
        v = dev[i] - dev[j]
        if v.shape[0] == 0:
            return [(np.zeros((0, 2)), np.zeros(0)) for _ in range(K)], minimum
        proj = np.stack([v @ P.T for P in Phi_k])  # (K + 1, P, 2)
        m = interval_minimum(proj[:-1].reshape(-1, 2), proj[1:].reshape(-1, 2))[0].reshape(K, -1)
        order = np.argsort(m, axis=1)
        keep = np.maximum(4 * count, np.sum(m <= floor, axis=1))
        vc = canonical(v)
        minimum[:] = m.min(axis=1)
        for k in range(K):
            o = order[k, :keep[k]]
            per_interval.append((vc[o], m[k, o]))
        return per_interval, minimum
    for k in range(K):
        pairs, m, _, bound = closest_pairs(dev, Phi_k[k], Phi_k[k + 1], count=count, floor=floor)
        o = np.argsort(m)
        o = o[:max(4 * count, int(np.sum(m <= floor)))]
        per_interval.append((canonical(dev[pairs[o, 0]] - dev[pairs[o, 1]]), m[o]))
        minimum[k] = min(float(m.min()) if m.size else np.inf, bound)
    return per_interval, minimum


def choose(per_interval, slots, sep, scale, current=None):
    """The pairs of every knot 1..K's slots.

    Each knot's slots hold the pairs that come closest over its two intervals. With ``current``
    (2, S K), the slots the motion was solved with, the ones that bind stay (dropping them makes
    the rounds cycle), violators come in, then the closest others.

    Returns the slots (2, S K); whether each interval's closest pair was slotted at both of its
    knots (K,) bool (then it dips between them); and whether a knot has more binding or
    violating pairs than slots.
    """
    S, K = slots, len(per_interval)
    keys = [np.round(v * scale).astype(np.int64) for v, _ in per_interval]
    held = None if current is None else np.round(canonical(current.T) * scale).astype(np.int64)
    # one integer id per distinct key, over every interval's candidates and the held slots
    every = np.concatenate(keys + ([held] if held is not None else []))
    _, ids = np.unique(every, axis=0, return_inverse=True)
    ids = ids.ravel()
    bounds = np.cumsum([0] + [len(k) for k in keys])
    cand = [ids[bounds[k]:bounds[k + 1]] for k in range(K)]
    slotted = [np.zeros(0, np.int64) if held is None else ids[bounds[-1] + k * S:bounds[-1] + (k + 1) * S]
               for k in range(K)]
    inside = np.array([c.size > 0 and (j == 0 or c[0] in slotted[j - 1]) and c[0] in slotted[j]
                       for j, c in enumerate(cand)], dtype=bool)
    vecs = np.zeros((2, S * K))
    overflow = False
    for k in range(1, K + 1):
        parts = [k - 1] + ([k] if k < K else [])
        c = np.concatenate([cand[j] for j in parts])
        v = np.concatenate([per_interval[j][0] for j in parts])
        m = np.concatenate([per_interval[j][1] for j in parts])
        order = np.argsort(m, kind="stable")
        _, first = np.unique(c[order], return_index=True)
        sel = order[np.sort(first)]
        was = np.isin(c[sel], slotted[k - 1])
        rank = np.where(was & (m[sel] <= sep * (1 + 1e-2)), 0, np.where(m[sel] < sep, 1, np.where(was, 2, 3)))
        pick = sel[np.lexsort((m[sel], rank))][:S]
        overflow |= current is not None and int(np.sum(rank <= 1)) > S
        chosen = v[pick]
        if len(chosen) < S:  # fewer distinct pairs than slots: repeat one
            chosen = np.vstack([chosen, np.repeat(chosen[:1], S - len(chosen), axis=0)])
        vecs[:, (k - 1) * S:k * S] = chosen.T
    return vecs, inside, overflow
