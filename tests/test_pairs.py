"""Exact pairwise distances under a linear map over an interval (groupplan/pairs.py).

References: dense sampling of s in [0, 1], a closed form of the minimum of a convex quadratic
evaluated in 50-digit mpmath, and the brute force over all N (N - 1) / 2 pairs
(``all_pairs_minimum``) for the k-d tree certificate of ``closest_pairs``.
"""

import math

import mpmath
import numpy as np
import pytest

from groupplan.pairs import BRUTE_FORCE_ROBOTS, all_pairs_minimum, closest_pairs, interval_minimum


def _rot(t):
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


# ----------------------------------------------------------------------------- interval_minimum
def _vectors(rng, d, P):
    va = rng.normal(size=(P, d)) * rng.uniform(0.01, 10, size=(P, 1))
    vb = rng.normal(size=(P, d)) * rng.uniform(0.01, 10, size=(P, 1))
    k = P // 10
    vb[:k] = va[:k]  # constant vector: w = 0
    vb[k:2 * k] = -va[k:2 * k]  # through the origin at s = 1/2
    vb[2 * k:3 * k] = 3.0 * va[2 * k:3 * k]  # minimum at the end s = 0
    vb[3 * k:4 * k] = va[3 * k:4 * k] / 3.0  # minimum at the end s = 1
    return va, vb


def _mp_minimum(a, b):
    """min over s in [0, 1] of |a + s (b - a)| in 50 digits: the convex quadratic
    f(s) = |a|^2 + 2 s a.w + s^2 |w|^2 has its minimum at s* = -a.w / |w|^2, clamped to [0, 1]."""
    with mpmath.workdps(50):
        a = [mpmath.mpf(float(x)) for x in a]
        b = [mpmath.mpf(float(x)) for x in b]
        w = [y - x for x, y in zip(a, b)]
        ww = mpmath.fsum(x * x for x in w)
        s = mpmath.mpf(0) if ww == 0 else min(max(-mpmath.fsum(x * y for x, y in zip(a, w)) / ww, 0), 1)
        return float(mpmath.sqrt(mpmath.fsum((x + s * y) ** 2 for x, y in zip(a, w)))), float(s)


@pytest.mark.parametrize("d", [pytest.param(2, id="d2"), pytest.param(3, id="d3")])
def test_interval_minimum_vs_closed_form_and_sampling(d):
    """400 pairs of vectors, including constant ones, ones through the origin, and minima at
    either end.

    * vs the closed form in 50-digit arithmetic: |value - ref| <= 1e-14 max(|va|, |vb|)
      (the float evaluation forms va + s w, rounding ~eps times the vectors' length, a few
      operations: 4.4 eps ~ 1e-15; 1e-14 leaves a factor of 10);
    * vs 10001 samples of s: the sampled minimum is an upper bound (1e-14 relative, rounding)
      exceeding the truth by at most |w| h / 2 (the length is |w|-Lipschitz in s, h = 1e-4);
    * the returned s lies in [0, 1] and |va + s w| at it is the returned value (1e-14 relative).
    """
    rng = np.random.default_rng(100 + d)
    va, vb = _vectors(rng, d, 400)
    val, s = interval_minimum(va, vb)
    scale = np.maximum(np.linalg.norm(va, axis=1), np.linalg.norm(vb, axis=1))
    ref = np.array([_mp_minimum(a, b)[0] for a, b in zip(va, vb)])
    assert np.all(np.abs(val - ref) <= 1e-14 * scale), np.max(np.abs(val - ref) / scale)
    M = 10001
    t = np.linspace(0, 1, M)
    w = vb - va
    samples = np.linalg.norm(va[:, None, :] + t[None, :, None] * w[:, None, :], axis=2).min(axis=1)
    assert np.all(val <= samples + 1e-14 * scale)
    assert np.all(val >= samples - np.linalg.norm(w, axis=1) / (M - 1) / 2 - 1e-14 * scale)
    assert np.all((s >= 0) & (s <= 1))
    at_s = np.linalg.norm(va + s[:, None] * w, axis=1)
    assert np.all(np.abs(at_s - val) <= 1e-14 * scale)
    # the special families, exactly where the mathematics puts them
    k = 40  # _vectors: each special family is a tenth of the pairs
    assert np.all(s[:k] == 0) and np.allclose(val[:k], np.linalg.norm(va[:k], axis=1), rtol=1e-15)
    assert np.all(np.abs(s[k:2 * k] - 0.5) <= 1e-15) and np.all(val[k:2 * k] <= 1e-15 * scale[k:2 * k])
    assert np.all(s[2 * k:3 * k] == 0) and np.all(s[3 * k:4 * k] == 1)


# ----------------------------------------------------------------------------- closest_pairs
def _cloud(n, d, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, d)) @ (rng.normal(size=(d, d)) + 2 * np.eye(d))
    return q - q.mean(axis=0)


MAPS = {
    "rotation": (np.eye(2), _rot(1.2)),
    "identity-to-random": (np.eye(2), np.array([[1.3, 0.4], [-0.2, 0.8]])),
    "anisotropic-cond50": (_rot(0.3) @ np.diag([1.0, 1 / 50]) @ _rot(-0.1), _rot(-0.7) @ np.diag([1 / 50, 1.0]) @ _rot(0.4)),
    "squeeze-cond50": (np.eye(2), _rot(0.5) @ np.diag([1.0, 1 / 50]) @ _rot(-0.5)),
    "constant-anisotropic": (np.diag([2.0, 0.04]), np.diag([2.0, 0.04])),
}

CASES = [
    pytest.param(600, "rotation", 10, 0.0, 1, id="N600-rotation-count10"),
    pytest.param(600, "anisotropic-cond50", 25, 0.0, 2, id="N600-anisotropic-count25"),
    pytest.param(600, "squeeze-cond50", 5, 0.05, 3, id="N600-squeeze-count5-floor"),
    pytest.param(2000, "identity-to-random", 10, 0.0, 4, id="N2000-random-count10", marks=pytest.mark.slow),
    pytest.param(2000, "anisotropic-cond50", 10, 0.0, 5, id="N2000-anisotropic-count10", marks=pytest.mark.slow),
    pytest.param(2000, "squeeze-cond50", 0, 0.02, 6, id="N2000-squeeze-floor-only", marks=pytest.mark.slow),
    pytest.param(2000, "constant-anisotropic", 40, 0.0, 7, id="N2000-constant-count40", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("n, map_name, count, floor, seed", CASES)
def test_closest_pairs_certificate_vs_brute_force(n, map_name, count, floor, seed):
    """closest_pairs (k-d tree certificate: N > BRUTE_FORCE_ROBOTS) against all_pairs_minimum
    over all N (N - 1) / 2 pairs, for rotations and maps of condition number 50.

    (a) every pair whose brute-force interval minimum is <= max(floor, the count-th smallest)
        is returned, with the same minimum to 1e-12 relative (the same closed form on the same
        vector, possibly negated: rounding only);
    (b) every pair not returned has brute-force minimum >= bound (1e-12 relative for the
        rounding of the two evaluations), and bound >= max(floor, count-th smallest);
    (c) the returned global minimum equals the brute-force one (1e-12 relative).
    """
    assert n > BRUTE_FORCE_ROBOTS  # the certificate path, not the brute-force fallback
    Phi_a, Phi_b = MAPS[map_name]
    dev = _cloud(n, 2, seed)
    pairs, minima, s, bound = closest_pairs(dev, Phi_a, Phi_b, count=count, floor=floor)
    bf_pairs, bf_min, _ = all_pairs_minimum(dev, Phi_a, Phi_b)
    key = bf_pairs[:, 0] * n + bf_pairs[:, 1]
    assert pairs.ndim == 2 and pairs.shape[1] == 2 and np.all(pairs[:, 0] < pairs[:, 1])
    got_key = pairs[:, 0] * n + pairs[:, 1]
    assert len(np.unique(got_key)) == len(got_key), "pairs are returned once"
    assert np.all((s >= 0) & (s <= 1))
    order = np.argsort(key)
    idx = order[np.searchsorted(key, got_key, sorter=order)]
    np.testing.assert_allclose(minima, bf_min[idx], rtol=1e-12, atol=0)
    kth = float(np.sort(bf_min)[count - 1]) if count else 0.0
    threshold = max(floor, kth)
    returned = np.zeros(len(key), bool)
    returned[idx] = True
    must = bf_min <= threshold
    assert must.sum() >= max(count, 1)
    missing = np.flatnonzero(must & ~returned)
    assert missing.size == 0, f"{missing.size} pairs within {threshold:.4g} not returned"
    assert bound >= threshold * (1 - 1e-12) and bound >= floor
    others = bf_min[~returned]
    if others.size:
        assert others.min() >= bound * (1 - 1e-12), (others.min(), bound)
    assert abs(minima.min() - bf_min.min()) <= 1e-12 * bf_min.min()


def test_closest_pairs_brute_force_path_below_threshold():
    """N <= BRUTE_FORCE_ROBOTS: every pair is returned, bound = inf, minima exact
    (the same as all_pairs_minimum, equal to 1e-12 relative)."""
    dev = _cloud(BRUTE_FORCE_ROBOTS, 2, 8)
    Phi_a, Phi_b = MAPS["anisotropic-cond50"]
    pairs, minima, s, bound = closest_pairs(dev, Phi_a, Phi_b, count=3)
    bf_pairs, bf_min, _ = all_pairs_minimum(dev, Phi_a, Phi_b)
    assert len(pairs) == BRUTE_FORCE_ROBOTS * (BRUTE_FORCE_ROBOTS - 1) // 2 and bound == np.inf
    np.testing.assert_array_equal(pairs, bf_pairs)
    np.testing.assert_allclose(minima, bf_min, rtol=1e-12)


def test_closest_pairs_three_dimensional_cloud():
    """The same certificate in 3-D (N = 800, a map of condition number ~30): properties (a)-(c)
    of the 2-D test, tolerances as there."""
    n = 800
    dev = _cloud(n, 3, 9)
    rng = np.random.default_rng(9)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Phi_a = np.eye(3)
    Phi_b = Q @ np.diag([1.0, 0.2, 1 / 30]) @ Q.T
    pairs, minima, _, bound = closest_pairs(dev, Phi_a, Phi_b, count=8)
    bf_pairs, bf_min, _ = all_pairs_minimum(dev, Phi_a, Phi_b)
    key = bf_pairs[:, 0] * n + bf_pairs[:, 1]
    got = pairs[:, 0] * n + pairs[:, 1]
    returned = np.isin(key, got)
    threshold = float(np.sort(bf_min)[7])
    assert np.all(returned[bf_min <= threshold])
    assert bf_min[~returned].min() >= bound * (1 - 1e-12) and bound >= threshold * (1 - 1e-12)
    assert abs(minima.min() - bf_min.min()) <= 1e-12 * bf_min.min()


def test_closest_pairs_refuses_a_collapsing_map():
    """Phi_a = I, Phi_b ~ diag(1, -1): Phi(1/2) is singular up to 1e-16, so the sample spacing
    eps sigma_min / |dPhi| shrinks geometrically and MAX_SAMPLES cannot cover the interval: a
    RuntimeError saying the distances cannot be certified (exact message check)."""
    dev = _cloud(500, 2, 10)
    Phi_b = np.array([[1.0, 1e-8], [-1e-8, -1.0]])
    assert np.linalg.svd(0.5 * (np.eye(2) + Phi_b), compute_uv=False)[-1] < 1e-15
    with pytest.raises(RuntimeError, match="cannot be certified"):
        closest_pairs(dev, np.eye(2), Phi_b, count=1)
