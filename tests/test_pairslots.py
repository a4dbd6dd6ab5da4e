"""The separation's pair slots (groupplan/planner/pairslots.py).

References: every pair's exact interval minimum by brute force, interval by interval
(``groupplan.pairs.all_pairs_minimum``, itself checked against mpmath in test_pairs.py), and the
ranking rules of :func:`choose` worked by hand on a four-class example.
"""

import numpy as np
import pytest

import groupplan.planner.pairslots as pairslots
from groupplan.pairs import all_pairs_minimum


def _motion(rng, K):
    """K + 1 maps: identity first, then random squeezes and turns (none degenerate)."""
    Phi = [np.eye(2)]
    for _ in range(K):
        t = rng.uniform(-0.5, 0.5)
        R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        Phi.append(R @ np.diag(rng.uniform(0.3, 1.5, size=2)))
    return np.array(Phi)


def _grid(rng, jitter):
    q = np.array([[0.5 * i, 0.5 * j] for i in range(6) for j in range(4)]) + rng.uniform(-jitter, jitter, (24, 2))
    return q - q.mean(axis=0)


@pytest.mark.parametrize("jitter", [0.0, 0.1])
def test_candidates_hold_every_pairs_exact_minimum_per_class(jitter):
    """A class's minimum over an interval is the least of its pairs' exact minima (a grid's pairs
    share vectors: 24 robots, 276 pairs, far fewer classes); each interval's certified minimum is
    the least over every pair; the closest class is the one of the closest pair."""
    rng = np.random.default_rng(3)
    dev, Phi = _grid(rng, jitter), _motion(rng, 6)
    scale = 1e10 / 3.0
    cand = pairslots.candidates(dev, Phi, count=1000, floor=np.inf, scale=scale)  # every class a candidate
    if jitter == 0:
        assert cand.keys.shape[0] < 276 // 2
    for j in range(6):
        pairs, m, _ = all_pairs_minimum(dev, Phi[j], Phi[j + 1])
        # the same formula on the same vectors, batched differently: equal to rounding
        assert cand.minimum[j] == pytest.approx(m.min(), rel=1e-12)
        cls = cand.index(dev[pairs[:, 0]] - dev[pairs[:, 1]], scale)
        assert (cls >= 0).all()
        expect = np.full(cand.keys.shape[0], np.inf)
        np.minimum.at(expect, cls, m)
        # one vector per class (the first pair's): rounding at 1e-10 of the widest pair
        np.testing.assert_allclose(cand.minima[j], expect, rtol=1e-9, atol=0)
        assert cand.closest[j] == cls[np.argmin(m)]


def test_candidates_are_the_closest_and_those_within_the_floor():
    """With count c an interval's candidates are its 4 c closest pairs (with multiplicity) and
    every pair within the floor: nothing farther."""
    rng = np.random.default_rng(5)
    dev, Phi = _grid(rng, 0.1), _motion(rng, 4)
    cand = pairslots.candidates(dev, Phi, count=3, floor=0.0, scale=1e10 / 3.0)
    for j in range(4):
        _, m, _ = all_pairs_minimum(dev, Phi[j], Phi[j + 1])
        twelfth = np.sort(m)[11]
        held = cand.minima[j][np.isfinite(cand.minima[j])]
        # jittered: distinct minima (compared to rounding, as above)
        assert held.max() <= twelfth * (1 + 1e-12) and len(held) == np.sum(m <= twelfth * (1 + 1e-12))
    wide = pairslots.candidates(dev, Phi, count=3, floor=0.6, scale=1e10 / 3.0)
    for j in range(4):
        _, m, _ = all_pairs_minimum(dev, Phi[j], Phi[j + 1])
        assert np.isfinite(wide.minima[j]).sum() == max(12, np.sum(m <= 0.6))  # no minimum within 1e-12 of 0.6


def test_the_sampled_path_finds_the_same_candidates_as_the_brute_force(monkeypatch):
    """Above BRUTE_FORCE_ROBOTS the candidates come from the k-d tree certificate interval by
    interval: the same classes, minima and closest class as the all-pairs path."""
    rng = np.random.default_rng(11)
    dev, Phi = _grid(rng, 0.1), _motion(rng, 5)
    scale = 1e10 / 3.0
    brute = pairslots.candidates(dev, Phi, count=4, floor=0.55, scale=scale)
    monkeypatch.setattr(pairslots, "BRUTE_FORCE_ROBOTS", 2)
    sampled = pairslots.candidates(dev, Phi, count=4, floor=0.55, scale=scale)
    for cand in (brute, sampled):
        assert cand.minimum.shape == (5,)
    for j in range(5):
        b = {tuple(k): v for k, v in zip(brute.keys.tolist(), brute.minima[j]) if np.isfinite(v)}
        s = {tuple(k): v for k, v in zip(sampled.keys.tolist(), sampled.minima[j]) if np.isfinite(v)}
        assert b.keys() == s.keys()
        assert all(abs(b[k] - s[k]) <= 1e-12 for k in b)
        assert tuple(brute.keys[brute.closest[j]]) == tuple(sampled.keys[sampled.closest[j]])
    assert np.array_equal(brute.minimum, sampled.minimum)


def test_choose_ranks_held_binding_then_violating_then_held_then_closest():
    """One knot-pair of intervals, four classes, two slots, separation 1: a held class binding at
    1.005 outranks a violating class at 0.9, which outranks a held class at 3 and a free one;
    without a record of what was held, the two closest; the knot takes the lesser of its two
    intervals' minima; a knot with three binding or violating classes overflows two slots."""
    inf = np.inf
    minima = np.array([[1.005, 0.9, 3.0, 3.5],
                       [inf, inf, inf, 1.5]])  # interval 1: only class 3 is a candidate
    cand = pairslots.Candidates(np.zeros((4, 2), np.int64), np.eye(4)[:, :2], minima, np.array([1, 3]),
                                np.array([0.9, 1.5]))
    was = np.array([[True, False, True, False], [False, False, False, False]])
    chosen, overflow = pairslots.choose(cand, 2, 1.0, was)
    assert chosen[0].tolist() == [0, 1] and not overflow
    # knot 2 sees interval 1 only: class 3 alone, repeated
    assert chosen[1].tolist() == [3, 3]
    fresh, _ = pairslots.choose(cand, 3, 1.0)
    assert fresh[0].tolist() == [1, 0, 3]  # by distance: 0.9, 1.005, then class 3 at 1.5 (interval 1)
    minima[0, 3] = 0.95  # a third class under the separation
    _, overflow = pairslots.choose(cand, 2, 1.0, was)
    assert overflow
