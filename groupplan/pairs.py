"""Exact pairwise distances of robots moved by a linear map, over a whole interval.

Under the decoupled law the robots' deviations move by one affine map; within a planned interval
``d_i(s) = Phi(s) d_i(0)`` with ``Phi(s) = (1 - s) Phi_a + s Phi_b``, s in [0, 1]. A pair's vector
``Phi(s) v`` is then linear in s, so its smallest length over the interval is the minimum of a
convex quadratic, in closed form. :func:`closest_pairs` finds the pairs that can come closest
over the interval without looking at all N(N - 1)/2 of them, and *certifies* the rest: every pair
it does not return stays longer than its ``bound`` at every s.

Certificate: at a sample s_a, a k-d tree gives every pair shorter than a radius R_a. For s in
[s_a, s_a + delta], ``|Phi(s) v| >= |Phi(s_a) v| - (s - s_a) |dPhi| |v|`` and
``|v| <= |Phi(s_a) v| / sigma_min(Phi(s_a))``, so a pair longer than R_a at s_a stays longer than
``(1 - eps) R_a`` while ``(s - s_a) |dPhi| <= eps sigma_min(Phi(s_a))``: the samples are spaced so.
"""

import numpy as np

__all__ = ["closest_pairs", "interval_minimum", "all_pairs_minimum"]

#: Relative slack of the certificate between samples (docs/design.md sec. 5).
CERTIFICATE_EPS = 0.25
#: At most this many samples per interval (a degenerate map would need more; then the interval
#: is refused as uncertifiable).
MAX_SAMPLES = 2000
#: Below this many robots every pair is checked directly.
BRUTE_FORCE_ROBOTS = 400


def interval_minimum(va, vb):
    """Smallest ``|va + s (vb - va)|`` over s in [0, 1] for rows va, vb (P, d): (values, argmin s)."""
    w = vb - va
    ww = np.einsum("ij,ij->i", w, w)
    s = np.where(ww > 0, -np.einsum("ij,ij->i", va, w) / np.where(ww > 0, ww, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    p = va + s[:, None] * w
    return np.sqrt(np.einsum("ij,ij->i", p, p)), s


def all_pairs_minimum(dev, Phi_a, Phi_b):
    """Every pair's exact interval minimum, brute force (for small N and as a cross-check).

    Returns ``(pairs (P, 2), minima (P,), s (P,))``.
    """
    i, j = np.triu_indices(dev.shape[0], 1)
    v = dev[i] - dev[j]
    m, s = interval_minimum(v @ Phi_a.T, v @ Phi_b.T)
    return np.column_stack([i, j]), m, s


def _sigma_min(M):
    return float(np.linalg.svd(M, compute_uv=False)[-1])


def closest_pairs(dev, Phi_a, Phi_b, *, count=0, floor=0.0):
    """Pairs that can come within ``max(floor, the count-th smallest distance)`` on the interval.

    Parameters
    ----------
    dev : (N, d) ndarray
        Deviations d_i(0) of the robots from their mean.
    Phi_a, Phi_b : (d, d) ndarray
        The map at the interval's two ends.
    count : int
        Also return (at least) the ``count`` pairs that come closest.
    floor : float
        Also return every pair that comes within ``floor``.

    Returns
    -------
    pairs : (P, 2) int ndarray
        Robot indices ``i < j``.
    minima : (P,) ndarray
        Each pair's exact smallest distance over the interval.
    s : (P,) ndarray
        Where (fraction of the interval) it is attained.
    bound : float
        Every pair not returned is at least this far apart at every s (>= floor).
    """
    n = dev.shape[0]
    if n <= BRUTE_FORCE_ROBOTS:
        pairs, m, s = all_pairs_minimum(dev, Phi_a, Phi_b)
        return pairs, m, s, np.inf
    from scipy.spatial import cKDTree

    dPhi = Phi_b - Phi_a
    norm_d = float(np.linalg.norm(dPhi, 2))
    k = int(min(max(count, 1), n - 1))
    # the 2k-th smallest of the robots' nearest-neighbour distances bounds the k-th smallest pair
    # from above (a pair appears at most twice), and so does the 2k-th smallest of any subset of
    # them: a few neighbours per robot are enough when N is large (k per robot otherwise)
    k_query = k if 4 * n < 2 * k else min(k, 4)
    found, bound, s_a = [], np.inf, 0.0
    for _ in range(MAX_SAMPLES):
        Phi = (1 - s_a) * Phi_a + s_a * Phi_b
        pts = dev @ Phi.T
        tree = cKDTree(pts)
        if count:
            near = tree.query(pts, k=k_query + 1)[0][:, 1:].ravel()
            d_k = float(np.partition(near, min(2 * k, near.size) - 1)[min(2 * k, near.size) - 1])
        else:
            d_k = 0.0
        reach = max(floor, d_k)
        found.append(tree.query_pairs(reach / (1 - CERTIFICATE_EPS), output_type="ndarray"))
        bound = min(bound, reach)
        smin = _sigma_min(Phi)
        if norm_d == 0 or s_a >= 1.0:
            break
        step = CERTIFICATE_EPS * smin / norm_d
        if s_a + step >= 1.0:
            break
        s_a += step
    else:
        raise RuntimeError(f"closest_pairs: the map nearly collapses in this interval (sigma_min = {smin:.3g}); the "
                           f"pairwise distances cannot be certified with {MAX_SAMPLES} samples")
    if found:  # each pair once, as i < j (one integer key a pair: a 1-D unique, not a row-wise one)
        both = np.sort(np.concatenate(found), axis=1).astype(np.int64)
        key = np.unique(both[:, 0] * n + both[:, 1])
        pairs = np.column_stack([key // n, key % n])
    else:
        pairs = np.zeros((0, 2), int)
    v = dev[pairs[:, 0]] - dev[pairs[:, 1]]
    m, s = interval_minimum(v @ Phi_a.T, v @ Phi_b.T)
    return pairs, m, s, bound
