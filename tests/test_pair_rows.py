"""The planner's choice of pair rows (groupplan/planner/pair_rows.py).

References: the straightforward procedure, interval by interval and knot by knot over Python
sets of rounded vectors (the planner's implementation before it was vectorised, kept here as the
specification: the outputs must agree exactly, so that every plan is unchanged bit for bit), and
the brute force over every pair of :func:`groupplan.pairs.all_pairs_minimum` for the minima.
"""

import numpy as np
import pytest

from groupplan.pairs import BRUTE_FORCE_ROBOTS, all_pairs_minimum, closest_pairs
from groupplan.planner import pair_rows


def _reference(dev, Phi_k, S, sep, current=None):
    """One interval at a time, then one knot at a time, pairs identified by tuples in sets."""
    K = len(Phi_k) - 1
    scale = 1e10 / max(float(np.max(np.linalg.norm(dev, axis=1))), 1e-300)
    per_interval, minimum = [], np.full(K, np.inf)
    for j in range(K):
        pairs, minima, _, bound = closest_pairs(dev, Phi_k[j], Phi_k[j + 1], count=S, floor=1.5 * sep)
        order = np.argsort(minima)
        order = order[:max(4 * S, int(np.sum(minima <= 1.5 * sep)))]
        v = pair_rows.canonical(dev[pairs[order, 0]] - dev[pairs[order, 1]])
        per_interval.append((np.round(v * scale).astype(np.int64), v, minima[order]))
        minimum[j] = min(float(minima.min()) if minima.size else np.inf, bound)
    slotted = [set() if current is None else set(map(tuple, np.round(
        pair_rows.canonical(current[:, (k - 1) * S:k * S].T) * scale).astype(np.int64).tolist()))
        for k in range(1, K + 1)]
    inside = np.array([keys.size > 0 and (j == 0 or tuple(keys[0]) in slotted[j - 1]) and tuple(keys[0]) in slotted[j]
                       for j, (keys, _, _) in enumerate(per_interval)])
    vecs, overflow = np.zeros((2, S * K)), False
    for k in range(1, K + 1):
        parts = [per_interval[k - 1]] + ([per_interval[k]] if k < K else [])
        keys = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        m = np.concatenate([p[2] for p in parts])
        order = np.argsort(m, kind="stable")
        _, first = np.unique(keys[order], axis=0, return_index=True)
        sel = order[np.sort(first)]
        was = np.array([tuple(x) in slotted[k - 1] for x in keys[sel].tolist()], dtype=bool)
        rank = np.where(was & (m[sel] <= sep * (1 + 1e-2)), 0, np.where(m[sel] < sep, 1, np.where(was, 2, 3)))
        pick = sel[np.lexsort((m[sel], rank))][:S]
        overflow |= current is not None and int(np.sum(rank <= 1)) > S
        chosen = v[pick]
        if len(chosen) < S:
            chosen = np.vstack([chosen, np.repeat(chosen[:1], S - len(chosen), axis=0)])
        vecs[:, (k - 1) * S:k * S] = chosen.T
    return vecs, minimum, inside, overflow


def _ours(dev, Phi_k, S, sep, current=None):
    scale = 1e10 / max(float(np.max(np.linalg.norm(dev, axis=1))), 1e-300)
    per_interval, minimum = pair_rows.candidates(dev, Phi_k, S, 1.5 * sep)
    vecs, inside, overflow = pair_rows.choose(per_interval, S, sep, scale, current)
    return vecs, minimum, inside, overflow


def _start(kind, n, rng):
    if kind == "grid":  # many pairs with equal vectors: ties everywhere
        side = int(np.ceil(np.sqrt(n)))
        q = np.array([[x, y] for x in range(side) for y in range(side)], dtype=float)[:n] * 0.5
    elif kind == "line":
        q = np.column_stack([np.arange(n) * 0.3, np.zeros(n)])
    else:
        q = rng.uniform(-2, 2, size=(n, 2))
    return q - q.mean(axis=0)


def _motion(K, rng, turn=0.0):
    """Maps from the identity through a squeeze and a turn: pairs change order along the way
    (``turn`` rotates the whole motion: another round's pairs come closest)."""
    s = np.linspace(0, 1, K + 1)
    th = 1.3 * s + turn * s
    R = np.stack([np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) for t in th])
    D = np.stack([np.diag([1 - 0.6 * x, 1 + 0.3 * x]) for x in s])
    Phi = R @ D + 0.02 * rng.normal(size=(K + 1, 2, 2))
    Phi[0] = np.eye(2)
    return Phi


@pytest.mark.parametrize("kind, n, S, seed", [("grid", 36, 32, 0), ("grid", 49, 8, 1), ("line", 12, 32, 2),
                                              ("random", 40, 32, 3), ("random", 3, 32, 4), ("grid", 2, 1, 5),
                                              ("random", BRUTE_FORCE_ROBOTS + 50, 16, 6)])
@pytest.mark.parametrize("crowd", [8, 400])
def test_the_choice_of_pair_rows_is_the_reference_procedure_exactly(kind, n, S, seed, crowd):
    """Fresh slots, then slots refilled from held ones over turned motions (the planner's rounds),
    on starts with ties (grids, a line) and without, for brute force and the k-d tree above
    BRUTE_FORCE_ROBOTS, with a few pairs closer than the separation (``crowd`` = 8) or more than
    the slots hold (400: overflow): every output equal to the reference's, bit for bit."""
    rng = np.random.default_rng(seed)
    dev = _start(kind, n, rng)
    K = 12
    S = min(S, n * (n - 1) // 2)
    motions = [_motion(K, rng, turn) for turn in (0.0, 0.5, -0.4, 0.0)]
    # a separation among the pairs' smallest distances over the first motion
    minima = np.concatenate([all_pairs_minimum(dev, motions[0][j], motions[0][j + 1])[1] for j in range(K)])
    sep = float(np.quantile(minima, min(0.5, crowd / minima.size)))
    current = None
    for round_, Phi in enumerate(motions):
        want = _reference(dev, Phi, S, sep, current)
        got = _ours(dev, Phi, S, sep, current)
        np.testing.assert_array_equal(got[0], want[0], err_msg=f"slots, round {round_}")
        np.testing.assert_array_equal(got[1], want[1], err_msg=f"minima, round {round_}")
        np.testing.assert_array_equal(got[2], want[2], err_msg=f"inside, round {round_}")
        assert got[3] == want[3]
        current = got[0]
    # slots from a smaller program (the planner's rounds grow the slots and read the old ones
    # knot by knot at the new width): knots past the old slots' end hold nothing
    if S > 1:
        fewer = _ours(dev, motions[0], S // 2, sep)[0]
        want, got = _reference(dev, motions[0], S, sep, fewer), _ours(dev, motions[0], S, sep, fewer)
        for a, b in zip(got[:3], want[:3]):
            np.testing.assert_array_equal(a, b)
        assert got[3] == want[3]
    # every other knot holds no pair of the formation: an interval's closest pair is held at one
    # of its knots only
    late = current.copy()
    for k in range(1, K, 2):
        late[:, k * S:(k + 1) * S] = 7.0 * (1 + np.arange(S))
    want, got = _reference(dev, motions[0], S, sep, late), _ours(dev, motions[0], S, sep, late)
    for a, b in zip(got[:3], want[:3]):
        np.testing.assert_array_equal(a, b)
    assert got[3] == want[3]


def test_pair_rows_computed_a_few_intervals_at_a_time_are_the_same(monkeypatch):
    """The brute-force candidates in chunks of intervals (bounded memory: K = 1000 intervals of
    300 robots would be 1.3 GB at once): equal to the reference, bit for bit."""
    monkeypatch.setattr(pair_rows, "CHUNK_ENTRIES", 700)  # two or three intervals a chunk
    rng = np.random.default_rng(8)
    dev = _start("random", 40, rng)
    Phi = _motion(12, rng)
    want, got = _reference(dev, Phi, 8, 0.3), _ours(dev, Phi, 8, 0.3)
    for a, b in zip(got[:3], want[:3]):
        np.testing.assert_array_equal(a, b)


def test_pair_rows_hold_each_intervals_closest_pair_and_its_exact_minimum():
    """Properties of the choice: an interval's minimum is the brute-force minimum over every pair
    (all_pairs_minimum); the pair that attains it is in the slots of both of its knots (after
    knot 0); a knot's slots are distinct pairs while there are enough."""
    rng = np.random.default_rng(11)
    dev = _start("random", 30, rng)
    K, S = 10, 8
    Phi = _motion(K, rng)
    vecs, minimum, inside, _ = _ours(dev, Phi, S, 0.1)
    for j in range(K):
        pairs, m, _ = all_pairs_minimum(dev, Phi[j], Phi[j + 1])
        assert minimum[j] == pytest.approx(m.min(), rel=1e-15)
        v = pair_rows.canonical((dev[pairs[np.argmin(m), 0]] - dev[pairs[np.argmin(m), 1]])[None])[0]
        for k in (j, j + 1):
            if k:
                held = pair_rows.canonical(vecs[:, (k - 1) * S:k * S].T)
                assert np.any(np.all(held == v, axis=1)), (j, k)
    for k in range(K):
        held = pair_rows.canonical(vecs[:, k * S:(k + 1) * S].T)
        assert len(np.unique(held, axis=0)) == S
    assert not inside.any()  # no slots were held before: nothing can dip between held knots
