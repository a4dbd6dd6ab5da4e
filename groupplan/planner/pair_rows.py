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

#: Pair-interval entries computed at once (intervals are taken in chunks of this many entries).
CHUNK_ENTRIES = 1 << 20


def canonical(v):
    """Pair vectors with the sign that makes them comparable (x > 0, or x = 0 and y >= 0)."""
    v = np.array(v, dtype=float)
    flip = (v[:, 0] < 0) | ((v[:, 0] == 0) & (v[:, 1] < 0))
    v[flip] *= -1
    return v


def _row_ids(keys):
    """One integer a distinct row of ``keys`` (R, 2) int (equal rows, equal ids)."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    k = keys[order]
    new = np.ones(len(k), dtype=bool)
    new[1:] = np.any(k[1:] != k[:-1], axis=1)
    ids = np.empty(len(k), dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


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
        vc = canonical(v)
        chunk = max(1, CHUNK_ENTRIES // v.shape[0])  # intervals at a time: bounded memory
        for a in range(0, K, chunk):
            b = min(K, a + chunk)
            proj = np.stack([v @ P.T for P in Phi_k[a:b + 1]])  # (b - a + 1, P, 2)
            m = interval_minimum(proj[:-1].reshape(-1, 2), proj[1:].reshape(-1, 2))[0].reshape(b - a, -1)
            order = np.argsort(m, axis=1)
            keep = np.maximum(4 * count, np.sum(m <= floor, axis=1))
            minimum[a:b] = m.min(axis=1)
            for k in range(b - a):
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

    Every knot at once: each knot's candidates (its two intervals' lists, the earlier first) are a
    row of one padded array, ordered by their minimum (stable), the first of each pair kept, then
    ranked: held and binding, violating, held, the others; ties by minimum, then by that order.
    """
    S, K = slots, len(per_interval)
    keys = [np.round(v * scale).astype(np.int64) for v, _ in per_interval]
    held = None if current is None else np.round(canonical(current.T) * scale).astype(np.int64)
    # one integer id per distinct key, over every interval's candidates and the held slots
    every = np.concatenate(keys + ([held] if held is not None else []))
    ids = _row_ids(every)
    sizes = np.array([len(k) for k in keys])
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    if held is None:
        slotted = np.full((K, 0), -1)
    else:  # knot k holds current's columns (k - 1) S .. k S - 1 (fewer, or none, when it has fewer)
        cols = np.arange(K)[:, None] * S + np.arange(S)[None, :]
        slotted = np.where(cols < len(held), ids[bounds[-1]:][np.minimum(cols, len(held) - 1)], -1)
    # interval j's candidates padded to a common length: ids (-1 for padding), minima (inf), rows of v
    width = max(int(sizes.max()), 1)
    col = np.arange(width)[None, :]
    real = col < sizes[:, None]
    flat = np.where(real, bounds[:-1, None] + col, 0)
    cid = np.where(real, ids[flat], -1)
    cm = np.where(real, np.concatenate([m for _, m in per_interval])[flat] if bounds[-1] else np.inf, np.inf)
    first_id = cid[:, 0]
    inside = (sizes > 0) & np.any(slotted == first_id[:, None], axis=1)
    inside[1:] &= np.any(slotted[:-1] == first_id[1:, None], axis=1)
    # knot k (1..K): interval k - 1's candidates, then interval k's (none after the last)
    pad = lambda a, fill: np.vstack([a[1:], np.full((1, width), fill, dtype=a.dtype)])  # noqa: E731
    kid = np.hstack([cid, pad(cid, -1)])
    km = np.hstack([cm, pad(cm, np.inf)])
    kflat = np.hstack([flat, pad(flat, 0)])
    order = np.argsort(km, axis=1, kind="stable")
    kid, km, kflat = (np.take_along_axis(a, order, axis=1) for a in (kid, km, kflat))
    # the first of each pair in that order (over the flattened rows: row-major keeps it per row)
    row = np.arange(K)[:, None]
    flat_key = (row * (int(ids.max()) + 2) + kid + 1).ravel()
    by_key = np.argsort(flat_key, kind="stable")  # equal keys keep their order: the first leads
    starts = np.ones(flat_key.size, dtype=bool)
    starts[1:] = flat_key[by_key[1:]] != flat_key[by_key[:-1]]
    keep = np.zeros(kid.size, dtype=bool)
    keep[by_key[starts]] = True
    keep = keep.reshape(kid.shape) & (kid >= 0)
    # held at this knot: (knot, id) looked up among the held ones (one sorted search, not a
    # knots x candidates x slots comparison)
    held_keys = (row * (int(ids.max()) + 2) + slotted + 1)[slotted >= 0]
    was = np.isin(flat_key, held_keys).reshape(kid.shape) & (kid >= 0)
    rank = np.where(was & (km <= sep * (1 + 1e-2)), 0, np.where(km < sep, 1, np.where(was, 2, 3)))
    overflow = current is not None and bool(np.any(np.sum((rank <= 1) & keep, axis=1) > S))
    rank = np.where(keep, rank, 9)
    pos = np.broadcast_to(np.arange(kid.shape[1]), kid.shape)
    pick = np.lexsort((pos, km, rank), axis=-1)[:, :S]
    chosen_rows = np.take_along_axis(kflat, pick, axis=1)
    valid = np.take_along_axis(rank, pick, axis=1) < 9
    # fewer distinct pairs than slots: repeat the first
    chosen_rows = np.where(valid, chosen_rows, chosen_rows[:, :1])
    v_all = np.concatenate([v for v, _ in per_interval]) if bounds[-1] else np.zeros((1, 2))
    vecs = v_all[chosen_rows].reshape(K * S, 2).T.copy()
    return vecs, inside, overflow
