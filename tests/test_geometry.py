"""Workspace geometry (groupplan/geometry.py) against brute force.

Every reference here is computed independently of the package's half-plane formulas:

* inside tests and edge-line distances use the cross product of an edge with ``p - v_k``
  (the package uses precomputed unit normals ``A``, ``b``);
* distances to a boundary are nearest neighbours among densely sampled boundary points (a k-d
  tree over the samples), with the sampling error bounded by half the sampling step (the
  distance function is 1-Lipschitz and the true nearest point is within h/2 of a sample);
* "does a segment meet a convex polygon" is decided by the separating axis theorem;
* areas are counted on a fine grid, with the Steiner bound on the error of grid counting.

Polygons are random but strictly convex (points on a random ellipse at well-separated sorted
angles, so in counter-clockwise order), all seeded.
"""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from groupplan.errors import InputError
from groupplan.geometry import MAX_OBSTACLES, MAX_POLYGON_VERTICES, ConvexPolygon, Disc, Workspace, box


# ----------------------------------------------------------------------------- brute-force helpers
def random_convex(rng, n=None, centre=None, radii=None):
    """A strictly convex CCW polygon: n points on a random tilted ellipse, angles >= 0.15 apart."""
    n = int(rng.integers(3, 13)) if n is None else n
    while True:
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        gaps = np.diff(np.r_[t, t[0] + 2 * np.pi])
        if gaps.min() > 0.15 and gaps.max() < np.pi - 0.1:  # also keeps the centre inside
            break
    a, b = (rng.uniform(1.0, 4.0, 2) if radii is None else radii)
    phi = rng.uniform(0, np.pi)
    R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    c = rng.uniform(-3, 3, 2) if centre is None else np.asarray(centre, float)
    return (np.column_stack([a * np.cos(t), b * np.sin(t)]) @ R.T) + c


def edge_slack(vertices, p):
    """min over edges of the signed distance to the edge line, by cross products (> 0 inside):
    (e_x (p_y - v_y) - e_y (p_x - v_x)) / |e| for each edge e from vertex v. The same operations
    in the same order as on the rows of ``p - v`` (so the same bits), on contiguous copies of the
    two columns and in place: the grids of the clip tests have millions of points."""
    v = np.asarray(vertices, float)
    p = np.atleast_2d(p)
    x, y = np.array(p[:, 0], dtype=float), np.array(p[:, 1], dtype=float)
    out = np.full(p.shape[0], np.inf)
    rx, ry = np.empty_like(x), np.empty_like(y)
    for k in range(len(v)):
        e = v[(k + 1) % len(v)] - v[k]
        np.subtract(x, v[k, 0], out=rx)
        np.subtract(y, v[k, 1], out=ry)
        np.multiply(ry, e[0], out=ry)
        np.multiply(rx, e[1], out=rx)
        np.subtract(ry, rx, out=ry)
        np.divide(ry, math.hypot(*e), out=ry)
        np.minimum(out, ry, out=out)
    return out


def boundary_samples(vertices, h):
    """Points on the boundary, every edge sampled with spacing <= h, endpoints included."""
    v = np.asarray(vertices, float)
    pts = []
    for k in range(len(v)):
        a, b = v[k], v[(k + 1) % len(v)]
        m = int(np.ceil(np.linalg.norm(b - a) / h)) + 1
        s = np.linspace(0.0, 1.0, m)[:, None]
        pts.append(a + s * (b - a))
    return np.vstack(pts)


class BrutePolygon:
    """Brute-force distances to a convex polygon from a dense boundary sample (spacing h)."""

    def __init__(self, vertices, h):
        self.v = np.asarray(vertices, float)
        self.h = h
        self.tree = cKDTree(boundary_samples(self.v, h))

    def inside(self, p):
        return edge_slack(self.v, p) > 0

    def boundary_distance(self, p):
        """Upper bound on the true distance to the boundary, exceeding it by at most h/2."""
        return self.tree.query(np.atleast_2d(p))[0]

    def distance(self, p):
        """Signed: distance outside, minus the depth inside (error <= h/2)."""
        d = self.boundary_distance(p)
        return np.where(self.inside(p), -d, d)


def exact_distance(vertices, p):
    """Signed distance to a convex polygon by the textbook formula, coded here independently:
    outside, the smallest distance to an edge (clamped projection onto each edge); inside, minus
    the smallest edge-line distance. It is itself checked against dense boundary samples in
    test_signed_clearance_and_distance_vs_brute_force."""
    v = np.asarray(vertices, float)
    p = np.atleast_2d(p)
    x, y = np.array(p[:, 0], dtype=float), np.array(p[:, 1], dtype=float)
    best = np.full(p.shape[0], np.inf)
    for k in range(len(v)):
        a, b = v[k], v[(k + 1) % len(v)]
        e = b - a
        t = np.clip(((p - a) @ e) / (e @ e), 0.0, 1.0)
        # |p - (a + t e)| column by column: the operations of np.linalg.norm(..., axis=1), the same bits
        dx, dy = x - (a[0] + t * e[0]), y - (a[1] + t * e[1])
        np.minimum(best, np.sqrt(dx * dx + dy * dy), out=best)
    slack = edge_slack(v, p)
    return np.where(slack > 0, -slack, best)


def sat_meets(vertices, p0, p1):
    """Separating axis theorem: does the closed segment p0 -> p1 meet the convex polygon?"""
    v = np.asarray(vertices, float)
    edges = np.roll(v, -1, axis=0) - v
    axes = [np.array([e[1], -e[0]]) for e in edges]
    w = p1 - p0
    if np.any(w != 0):
        axes.append(np.array([w[1], -w[0]]))
    for n in axes:
        pv = v @ n
        ps = np.array([p0 @ n, p1 @ n])
        if ps.max() < pv.min() or ps.min() > pv.max():
            return False
    return True


def shoelace(v):
    v = np.asarray(v, float)
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def perimeter(v):
    v = np.asarray(v, float)
    return float(np.sum(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)))


def grid(lo, hi, h):
    xs = np.arange(lo[0] + h / 2, hi[0], h)
    ys = np.arange(lo[1] + h / 2, hi[1], h)
    X, Y = np.meshgrid(xs, ys)
    return np.column_stack([X.ravel(), Y.ravel()])


def regular(n, r=1.0, c=(0.0, 0.0), start=0.0):
    t = start + 2 * np.pi * np.arange(n) / n
    return np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)])


# ----------------------------------------------------------------------------- 1. validation
def _star():
    ang = np.radians([90, 234, 18, 162, 306])
    return np.column_stack([np.cos(ang), np.sin(ang)])


INVALID_POLYGONS = [
    pytest.param([(0, 0), (1, 0)], r"3 to 64 vertices", id="two-vertices"),
    pytest.param([(0, 0), (0, 1), (1, 1), (1, 0)], r"clockwise", id="clockwise"),
    pytest.param([(0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2)], r"reflex", id="reflex-corner"),
    pytest.param([(0, 0), (1, 0), (2, 0), (2, 2), (0, 2)], r"collinear", id="collinear"),
    pytest.param([(0, 0), (1, 0), (1, 0), (1, 1), (0, 1)], r"repeats", id="repeated-vertex"),
    pytest.param([(0, 0), (1, np.nan), (1, 1)], r"finite", id="nan-coordinate"),
    pytest.param([(0, 0), (1, 0), (np.inf, 1)], r"finite", id="inf-coordinate"),
    pytest.param(regular(MAX_POLYGON_VERTICES + 1), r"3 to 64 vertices", id="65-vertices"),
    pytest.param(_star(), r"self-intersecting", id="pentagram"),
]


@pytest.mark.parametrize("vertices, pattern", INVALID_POLYGONS)
def test_invalid_polygon_is_refused_naming_it(vertices, pattern):
    """Each malformed outline raises InputError (a ValueError) whose message names the polygon
    and says what is wrong. Exact checks, no tolerance."""
    with pytest.raises(InputError, match=pattern) as info:
        ConvexPolygon(vertices, name="workspace.polygons[7]")
    assert isinstance(info.value, ValueError)
    assert "workspace.polygons[7]" in str(info.value)


def test_pentagram_turns_all_have_one_sign():
    """The pentagram really is the hard case: every turn is to the left (positive cross products)
    and its shoelace area is positive, so only the winding check can catch it. The control
    cases, a regular pentagon through the same 5 points and a 64-gon (the limit), are accepted."""
    v = _star()
    e = np.roll(v, -1, axis=0) - v
    nxt = np.roll(e, -1, axis=0)
    cross = e[:, 0] * nxt[:, 1] - e[:, 1] * nxt[:, 0]
    assert np.all(cross > 0) and shoelace(v) > 0
    pentagon = v[[0, 3, 1, 4, 2]]  # the same points in angular order: 90, 162, 234, 306, 18
    assert len(ConvexPolygon(pentagon, "pentagon").vertices) == 5
    assert len(ConvexPolygon(regular(MAX_POLYGON_VERTICES), "limit").vertices) == MAX_POLYGON_VERTICES


# ----------------------------------------------------------------------------- 2. point distances
@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed{s}") for s in (1, 2, 3)])
def test_signed_clearance_and_distance_vs_brute_force(seed):
    """12 random polygons x 400 points (inside, outside, and within 1e-3 of the boundary).

    * signed_clearance equals the cross-product edge-line distance (min over edges) to 1e-12
      (both are O(10) numbers computed in a few flops: rounding ~1e-15);
    * inside, signed_clearance = -distance = distance to the boundary; outside, distance = the
      Euclidean distance to the polygon, i.e. to its boundary. Reference: nearest of boundary
      samples at spacing h = 2e-4, which over-estimates by at most h/2 = 1e-4 and never
      under-estimates (tolerance 1e-12 on that side).
    """
    rng = np.random.default_rng(seed)
    h = 2e-4
    n_in = n_out = 0
    for _ in range(12):
        v = random_convex(rng)
        poly = ConvexPolygon(v, "p")
        bp = BrutePolygon(v, h)
        lo, hi = v.min(axis=0) - 2, v.max(axis=0) + 2
        far = rng.uniform(lo, hi, size=(300, 2))
        k = rng.integers(0, len(v), 100)
        s = rng.uniform(0, 1, 100)[:, None]
        on = v[k] + s * (np.roll(v, -1, axis=0)[k] - v[k])
        near = on + rng.uniform(-1e-3, 1e-3, size=(100, 2))
        p = np.vstack([far, near])
        sc = poly.signed_clearance(p)
        dist = poly.distance(p)
        np.testing.assert_allclose(sc, edge_slack(v, p), rtol=0, atol=1e-12)
        inside = bp.inside(p)
        db = bp.boundary_distance(p)
        n_in += int(inside.sum())
        n_out += int((~inside).sum())
        assert np.array_equal(sc > 0, inside)
        # inside: depth; outside: Euclidean distance; both vs the dense boundary
        true_abs = np.where(inside, sc, dist)
        assert np.all(true_abs <= db + 1e-12)
        assert np.all(true_abs >= db - h / 2 - 1e-12)
        assert np.all(dist[inside] == -sc[inside])
        assert np.all(dist[~inside] >= 0)
        # outside, the edge-line slack never exceeds the true distance
        assert np.all(-sc[~inside] <= dist[~inside] + 1e-12)
        # the test's own exact formula (used by the segment tests) agrees with the dense boundary
        ex = np.abs(exact_distance(v, p))
        assert np.all(ex <= db + 1e-12) and np.all(ex >= db - h / 2 - 1e-12)
    assert n_in > 600 and n_out > 600


def test_disc_distance_vs_closed_form_and_boundary_samples():
    """Disc.distance vs |p - c| - r computed in 50-digit mpmath (rounding of float hypot: 1e-13
    absolute at these magnitudes), and vs the nearest of 1e5 boundary samples (spacing
    2 pi r / 1e5 <= 3.2e-4, error <= half of it), signed by an independent inside test."""
    import mpmath

    rng = np.random.default_rng(11)
    for _ in range(4):
        c = rng.uniform(-5, 5, 2)
        r = rng.uniform(0.1, 5)
        disc = Disc(c, r, "d")
        p = np.vstack([rng.uniform(-12, 12, size=(300, 2)), c + rng.normal(size=(100, 2)) * r * 0.5])
        got = disc.distance(p)
        with mpmath.workdps(50):
            ref = np.array([float(mpmath.sqrt((mpmath.mpf(x) - c[0]) ** 2 + (mpmath.mpf(y) - c[1]) ** 2) - r)
                            for x, y in p])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
        m = 100_000
        t = np.linspace(0, 2 * np.pi, m, endpoint=False)
        tree = cKDTree(c + r * np.column_stack([np.cos(t), np.sin(t)]))
        db = tree.query(p)[0]
        step = 2 * np.pi * r / m
        inside = np.sum((p - c) ** 2, axis=1) < r * r
        assert np.all(np.abs(np.abs(got) - db) <= step / 2 + 1e-12)
        assert np.array_equal(got < 0, inside)


# ----------------------------------------------------------------------------- 3. segment distances
def _segments(rng, v, count):
    """Random segments around polygon v, a third of them crossing it with both ends outside."""
    lo, hi = v.min(axis=0) - 3, v.max(axis=0) + 3
    p0 = rng.uniform(lo, hi, size=(count, 2))
    p1 = p0 + rng.normal(size=(count, 2)) * rng.uniform(0.1, 4, size=(count, 1))
    # crossing: through an interior point (a convex combination of the vertices), long enough
    # that both ends are outside
    m = count // 3
    wts = rng.dirichlet(np.ones(len(v)), size=m)
    mid = wts @ v
    ang = rng.uniform(0, 2 * np.pi, m)
    u = np.column_stack([np.cos(ang), np.sin(ang)])
    L = np.ptp(v, axis=0).max() * rng.uniform(1.2, 2.0, size=(m, 1))
    p0[:m], p1[:m] = mid - L * u, mid + L * rng.uniform(0.8, 1.2, size=(m, 1)) * u
    # a few zero-length segments
    p1[-5:] = p0[-5:]
    return p0, p1, m


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed{s}") for s in (4, 5)])
def test_polygon_segment_distance_vs_brute_force(seed):
    """5 random polygons x 120 segments (a third cross the polygon with both ends outside).

    Exact: the distance is 0.0 exactly when the segment meets the polygon (separating-axis
    test), in particular for every crossing segment. Otherwise it is compared with the minimum
    over 2001 segment samples of the point's distance (exact_distance): that brute force is an
    upper bound (tolerance 1e-12) exceeding the truth by at most |p1 - p0| / 2000 / 2 (the
    distance is 1-Lipschitz along the segment, and the true minimiser is within half a step of
    a sample). As a second, sampling-free reference from below: for any unit direction n,
    ``min(n.p0, n.p1) - max_k n.v_k`` is a lower bound on the distance (a separating line);
    its maximum over 4096 directions must not exceed the code's value (1e-12).
    """
    rng = np.random.default_rng(seed)
    M = 2001
    s = np.linspace(0, 1, M)[:, None]
    th = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    dirs = np.column_stack([np.cos(th), np.sin(th)])
    crossing_seen = 0
    for _ in range(5):
        v = random_convex(rng)
        poly = ConvexPolygon(v, "p")
        p0, p1, m = _segments(rng, v, 120)
        got = poly.segment_distance(p0, p1)
        # the crossing ones: ends outside, and the code says 0
        ends_out = (edge_slack(v, p0[:m]) < 0) & (edge_slack(v, p1[:m]) < 0)
        crossing_seen += int(ends_out.sum())
        support = (dirs @ v.T).max(axis=1)
        lower = (np.minimum(p0 @ dirs.T, p1 @ dirs.T) - support).max(axis=1)
        meets = np.array([sat_meets(v, a, b) for a, b in zip(p0, p1)])
        assert np.all(got[meets] == 0.0), np.flatnonzero(meets & (got != 0))
        pts = p0[~meets, None, :] + s[None] * (p1 - p0)[~meets, None, :]
        d = exact_distance(v, pts.reshape(-1, 2)).reshape(pts.shape[:2])
        assert np.all(d > 0)
        brute = d.min(axis=1)
        tol = np.linalg.norm(p1 - p0, axis=1)[~meets] / (M - 1) / 2
        g = got[~meets]
        assert np.all(g <= brute + 1e-12) and np.all(g >= brute - tol - 1e-12), np.abs(g - brute).max()
        assert np.all(lower[~meets] <= g + 1e-12)
        assert np.all(g > 0)
        assert np.all(got[:m][ends_out] == 0.0)
    assert crossing_seen > 120


def test_disc_segment_distance_vs_closed_form_and_brute_force():
    """Disc.segment_distance vs (a) the closed form by cases (perpendicular distance
    |w x (c - p0)| / |w| when the foot lies on the segment, else the nearer end), to 1e-12
    (a few flops on O(10) numbers), and (b) the minimum over 4001 samples of |p(s) - c| - r,
    which exceeds the truth by at most |w| / 4000 / 2 and never falls below it."""
    rng = np.random.default_rng(21)
    c = np.array([1.0, -2.0])
    r = 1.5
    disc = Disc(c, r, "d")
    p0 = rng.uniform(-8, 8, size=(400, 2))
    p1 = p0 + rng.normal(size=(400, 2)) * 3
    p1[:100] = 2 * c - p0[:100] + rng.normal(size=(100, 2)) * 0.1  # through the disc
    p1[-5:] = p0[-5:]  # zero length
    got = disc.segment_distance(p0, p1)
    ref = np.empty(len(p0))
    for i in range(len(p0)):
        w = p1[i] - p0[i]
        ww = w @ w
        t = (c - p0[i]) @ w / ww if ww > 0 else -1.0
        if 0 <= t <= 1:
            ref[i] = abs(w[0] * (c - p0[i])[1] - w[1] * (c - p0[i])[0]) / math.sqrt(ww) - r
        else:
            ref[i] = min(np.linalg.norm(p0[i] - c), np.linalg.norm(p1[i] - c)) - r
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    s = np.linspace(0, 1, 4001)
    pts = p0[:, None, :] + s[None, :, None] * (p1 - p0)[:, None, :]
    brute = np.linalg.norm(pts - c, axis=2).min(axis=1) - r
    tol = np.linalg.norm(p1 - p0, axis=1) / 4000 / 2
    assert np.all(got <= brute + 1e-12) and np.all(got >= brute - tol - 1e-12)
    assert np.all(got[:100] < 0)  # the ones through the centre cross it


# ----------------------------------------------------------------------------- 4. inside_interval
@pytest.mark.parametrize("margin_frac", [pytest.param(0.0, id="margin0"), pytest.param(0.2, id="margin-inward"),
                                         pytest.param(-0.3, id="margin-outward")])
def test_inside_interval_vs_sampling(margin_frac):
    """[lo, hi] from inside_interval vs the samples s_j (spacing h = 1/10000) at which every
    edge slack (cross-product form) is >= margin. The set is an interval (convex), so the first
    and last such samples bracket the truth: lo in [first - h, first], hi in [last, last + h]
    (plus 1e-9 for the rounding of the slacks, O(10) numbers); with no such sample the true
    interval is shorter than 2h. Includes axis-aligned boxes with horizontal segments (a slack
    constant in s: the beta == 0 branch) and zero-length segments."""
    rng = np.random.default_rng(31 + int(10 * margin_frac))
    M = 10001
    h = 1 / (M - 1)
    s = np.linspace(0, 1, M)
    nonempty = empty = 0
    cases = []
    for _ in range(5):
        v = random_convex(rng)
        p0, p1, _ = _segments(rng, v, 50)
        cases.append((v, p0, p1))
    # an axis-aligned box and horizontal / zero-length segments
    v = np.array([(0.0, 0.0), (4.0, 0.0), (4.0, 2.0), (0.0, 2.0)])
    ys = np.array([-0.5, 0.1, 0.3, 1.0, 1.7, 1.9, 2.5])
    p0 = np.vstack([np.column_stack([np.full(len(ys), -1.0), ys]), [(1.0, 1.0), (3.9, 1.0), (-1.0, -1.0)]])
    p1 = np.vstack([np.column_stack([np.full(len(ys), 5.0), ys]), [(1.0, 1.0), (3.9, 1.0), (-1.0, -1.0)]])
    cases.append((v, p0, p1))
    for v, p0, p1 in cases:
        poly = ConvexPolygon(v, "p")
        inr = float(edge_slack(v, v.mean(axis=0))[0])  # a length scale inside the polygon
        margin = margin_frac * inr
        got = poly.inside_interval(p0, p1, margin)
        assert got.shape == (len(p0), 2)
        for i in range(len(p0)):
            pts = p0[i] + s[:, None] * (p1[i] - p0[i])
            ok = edge_slack(v, pts) >= margin
            lo, hi = got[i]
            if ok.any():
                nonempty += 1
                first, last = s[ok.argmax()], s[M - 1 - ok[::-1].argmax()]
                assert first - h - 1e-9 <= lo <= first + 1e-9, (i, lo, first)
                assert last - 1e-9 <= hi <= last + h + 1e-9, (i, hi, last)
                assert np.all(ok[(s >= first) & (s <= last)]), "the inside set must be an interval"
            else:
                empty += 1
                assert lo > hi or hi - lo < 2 * h, (i, lo, hi)
    assert nonempty > 60 and empty > 30


# ----------------------------------------------------------------------------- 5. clip
def _check_clip(a_v, b_v, h, clipped=None):
    """Clip polygon a by b (or take the given result) and compare with the grid-point
    intersection (see test_clip_random_pairs_vs_grid)."""
    if clipped is None:
        c = ConvexPolygon(a_v, "cell").clip(ConvexPolygon(b_v, "bounds"))
        assert c.name == "cell"
    else:
        c = clipped
    cv = c.vertices
    # the clip's vertices lie in both (rounding of the Sutherland-Hodgman intersections: 1e-9)
    assert np.all(edge_slack(a_v, cv) >= -1e-9) and np.all(edge_slack(b_v, cv) >= -1e-9)
    lo = np.maximum(a_v.min(axis=0), b_v.min(axis=0)) - 0.1  # the bounding box of the intersection
    hi = np.minimum(a_v.max(axis=0), b_v.max(axis=0)) + 0.1
    pts = grid(lo, hi, h)
    sa, sb, sc = edge_slack(a_v, pts), edge_slack(b_v, pts), edge_slack(cv, pts)
    both = (sa > 0) & (sb > 0)
    # set equality away from the boundaries (1e-9: rounding of the clip's vertices)
    assert not np.any((sc > 1e-9) & ~((sa > -1e-9) & (sb > -1e-9))), "clip has points outside a or b"
    assert not np.any(((sa > 1e-9) & (sb > 1e-9)) & ~(sc > -1e-9)), "clip misses points of the intersection"
    area_grid = both.sum() * h * h
    # only grid cells that meet the boundary can be miscounted; they lie within their diameter
    # r = sqrt(2) h of it, a tube of area <= 2 r perimeter + pi r^2 (Steiner, convex set)
    r = math.sqrt(2) * h
    tol = 2 * r * min(perimeter(a_v), perimeter(b_v)) + math.pi * r * r
    assert abs(shoelace(cv) - area_grid) <= tol, (shoelace(cv), area_grid, tol)
    return c


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed{s}") for s in (41, 42, 43)])
def test_clip_random_pairs_vs_grid(seed):
    """3 overlapping random polygon pairs per seed. The clip's area (shoelace) equals the count
    of grid points (step h = 5e-3) inside both, times h^2, within the Steiner bound
    2 r perimeter + pi r^2, r = sqrt(2) h (only grid cells that meet the boundary can be
    miscounted, and they lie within r of it; the intersection's perimeter is at most either
    polygon's); grid points more than 1e-9 inside the clip are inside both polygons and vice
    versa (1e-9: rounding of the clip's computed vertices)."""
    rng = np.random.default_rng(seed)
    done = 0
    while done < 3:
        a_v = random_convex(rng, centre=(0, 0))
        b_v = random_convex(rng, centre=rng.uniform(-2, 2, 2))
        ca, cb = a_v.mean(axis=0), b_v.mean(axis=0)
        if not (edge_slack(b_v, ca)[0] < 0 or edge_slack(a_v, cb)[0] < 0):
            continue  # want a proper partial overlap ...
        mid = grid(np.minimum(a_v.min(0), b_v.min(0)), np.maximum(a_v.max(0), b_v.max(0)), 0.05)
        if not np.any((edge_slack(a_v, mid) > 0.2) & (edge_slack(b_v, mid) > 0.2)):
            continue  # ... with a substantial intersection
        _check_clip(a_v, b_v, 5e-3)
        done += 1


CLIP_CASES = [
    pytest.param([(-2, 1), (3, 1), (3, 2), (-2, 2)], [(0, 0), (10, 0), (10, 10), (0, 10)], 1.0 * 3, id="rect-poking-out"),
    pytest.param([(1, 1), (2, 1), (2, 2), (1, 2)], [(0, 0), (10, 0), (10, 10), (0, 10)], 1.0, id="inside"),
    pytest.param([(0, 0), (2, 0), (2, 1), (0, 1)], [(1, 0), (3, 0), (3, 1), (1, 1)], 1.0, id="shared-edges"),
    # a vertex of the cell lies exactly on the clipping line and the next vertex is outside:
    # the intersection is the triangle (1, 0), (1, 2), (0, 1) of area 1
    pytest.param([(1, 0), (2, 1), (1, 2), (0, 1)], [(-1, -1), (1, -1), (1, 3), (-1, 3)], 1.0, id="vertex-on-line"),
    pytest.param([(8, 4), (10, 2), (12, 4), (10, 6)], [(0, 0), (10, 0), (10, 8), (0, 8)], 4.0, id="vertex-on-bounds-edge"),
]


@pytest.mark.parametrize("a_v, b_v, area", CLIP_CASES)
def test_clip_exact_cases(a_v, b_v, area):
    """Hand-made cases with a known intersection area (exact; 1e-12 for rounding), checked
    against the grid as well (h = 2e-3, Steiner bound as above). Includes cells whose vertex
    lies exactly on the clipping line (a common layout: a corridor cell drawn to touch the
    workspace edge)."""
    a_v, b_v = np.asarray(a_v, float), np.asarray(b_v, float)
    c = _check_clip(a_v, b_v, 2e-3)
    assert abs(shoelace(c.vertices) - area) <= 1e-12


def test_clip_disjoint_is_refused():
    """A cell entirely outside the bounds: InputError naming the cell (exact)."""
    with pytest.raises(InputError, match=r"workspace\.corridor\[3\].*outside"):
        ConvexPolygon([(20, 20), (21, 20), (21, 21)], "workspace.corridor[3]").clip(box(0, 10, 0, 10))


# ----------------------------------------------------------------------------- 6. Workspace
def _discs(n):
    return [((0.5 + (k % 10), 0.5 + (k // 10) * 0.09), 0.01) for k in range(n)]


BAD_WORKSPACES = [
    pytest.param(dict(corridor=[[(0, 0), (2, 0), (2, 2), (0, 2)], [(5, 5), (7, 5), (7, 7), (5, 7)]]),
                 r"workspace\.corridor\[1\].*overlap", id="cells-disjoint"),
    pytest.param(dict(corridor=[[(0, 0), (2, 0), (2, 2), (0, 2)], [(1, 1), (3, 1), (3, 3), (1, 3)],
                                [(6, 6), (8, 6), (8, 8), (6, 8)]]),
                 r"workspace\.corridor\[2\].*overlap", id="third-cell-disjoint"),
    pytest.param(dict(corridor=[[(0, 0), (2, 0), (2, 2), (0, 2)], [(2, 0), (4, 0), (4, 2), (2, 2)]]),
                 r"workspace\.corridor\[1\].*overlap", id="cells-only-touch"),
    pytest.param(dict(discs=[((1, 1), 0.5), ((3, 3), 0.2), ((1, 1), 0.5)]), r"workspace\.discs\[2\].*twice",
                 id="disc-twice"),
    pytest.param(dict(polygons=[[(1, 1), (2, 1), (2, 2)], [(2, 1), (2, 2), (1, 1)]]),
                 r"workspace\.polygons\[1\].*twice", id="polygon-twice-rotated-start"),
    pytest.param(dict(discs=_discs(MAX_OBSTACLES + 1)), r"at most 100", id="101-discs"),
    pytest.param(dict(discs=_discs(60), polygons=[regular(3, 0.01, (0.5 + k % 10, 9.5 - (k // 10) * 0.1))
                                                  for k in range(41)]),
                 r"at most 100 obstacles", id="60-discs-41-polygons"),
]


@pytest.mark.parametrize("kwargs, pattern", BAD_WORKSPACES)
def test_invalid_workspace_is_refused_naming_the_entry(kwargs, pattern):
    """InputError whose message names the offending entry (exact match)."""
    with pytest.raises(InputError, match=pattern):
        Workspace(bounds=[[0, 10], [0, 10]], **kwargs)


def test_workspace_limits_are_inclusive():
    """Exactly 100 obstacles, and two overlapping cells, are accepted (the control for the
    refusals above)."""
    ws = Workspace(bounds=[[0, 10], [0, 10]], discs=_discs(MAX_OBSTACLES))
    assert len(ws.obstacles) == MAX_OBSTACLES
    ws = Workspace(bounds=[[0, 10], [0, 10]], corridor=[[(0, 0), (2, 0), (2, 2), (0, 2)], [(1, 1), (3, 1), (3, 3), (1, 3)]])
    assert len(ws.cells) == 2


def _clearance_workspace():
    cells = [
        np.array([(-1, 1), (6, 1), (6, 3), (-1, 3)], float),  # pokes out on the left
        regular(6, 1.6, (5.5, 4.0), 0.3),  # a hexagon joining the other two
        np.array([(5, 4), (9, 4), (9, 9), (5, 9)], float),  # pokes out at the top
    ]
    discs = [((2.0, 2.0), 0.4), ((8.5, 1.0), 0.5)]
    polys = [np.array([(6, 6), (7.5, 6), (6.5, 7.2)], float)]
    ws = Workspace(bounds=[[0, 10], [0, 8]], corridor=cells, discs=discs, polygons=polys)
    return ws, cells, discs, polys


@pytest.mark.parametrize("radius", [pytest.param(0.0, id="r0"), pytest.param(0.15, id="r0.15")])
def test_workspace_clearance_vs_brute_force(radius):
    """6000 random points in and around a 3-cell corridor (cells poking out of the bounds) with
    two discs and a triangle. Reference for a point in the free space: min(max over cells that
    contain it of min(distance to the cell's boundary, distance to the bounds' boundary),
    distance to each obstacle) - r, with the distances of the test's own formulas (edge_slack
    inside a polygon, exact_distance to the triangle, |q - c| - R to a disc; both checked
    against dense boundary samples above), so to 1e-12 (rounding of O(10) numbers). The clipped
    cell is never used: a point inside both a cell and the bounds is as far from the
    intersection's boundary as from the nearer of the two boundaries. Points in no cell or
    outside the bounds must get a negative clearance + r (a negative value before the radius)."""
    ws, cells, discs, polys = _clearance_workspace()
    rng = np.random.default_rng(51)
    q = rng.uniform([-1, -1], [11, 9], size=(6000, 2))
    got = ws.clearance(q, radius)
    ref, free, obst = _brute_clearance(q, np.array([(0, 0), (10, 0), (10, 8), (0, 8)], float), cells, discs, polys)
    ref -= radius
    assert free.sum() > 1000 and (~free).sum() > 1000 and (obst < 0).sum() > 20
    np.testing.assert_allclose(got[free], ref[free], rtol=0, atol=1e-12)
    assert np.all(got[~free] + radius < 0)


def _brute_clearance(q, bounds_v, cells, discs=(), polys=()):
    """(reference clearance for robot radius 0, mask of points in the free space, obstacle part)."""
    d_b = edge_slack(bounds_v, q)
    cell_part = np.full(len(q), -np.inf)
    for c in cells:
        d_c = edge_slack(c, q)
        inside = (d_c > 0) & (d_b > 0)
        cell_part = np.where(inside, np.maximum(cell_part, np.minimum(d_c, d_b)), cell_part)
    free = np.isfinite(cell_part)
    obst = np.full(len(q), np.inf)
    for c, r in discs:
        obst = np.minimum(obst, np.linalg.norm(q - np.asarray(c), axis=1) - r)
    for pv in polys:
        obst = np.minimum(obst, exact_distance(pv, q))
    return np.minimum(cell_part, obst), free, obst


def test_workspace_clearance_cell_vertex_on_bounds_edge():
    """A corridor cell drawn with a vertex exactly on the workspace edge x = 10 and poking out
    beyond it (the free cell is the quadrilateral (6, 0), (10, 2), (10, 6), (6, 6)). Same
    reference and tolerance (1e-12) as test_workspace_clearance_vs_brute_force, on 3000 random
    points, and the same sign test outside."""
    cell = np.array([(6, 0), (10, 2), (12, 6), (6, 6)], float)
    ws = Workspace(bounds=[[0, 10], [0, 8]], corridor=[cell])
    rng = np.random.default_rng(52)
    q = rng.uniform([5, -1], [11, 7], size=(3000, 2))
    got = ws.clearance(q)
    ref, free, _ = _brute_clearance(q, np.array([(0, 0), (10, 0), (10, 8), (0, 8)], float), [cell])
    assert free.sum() > 1000 and (~free).sum() > 500
    bad = np.flatnonzero(np.abs(got[free] - ref[free]) > 1e-12)
    assert bad.size == 0, (f"{bad.size} free points with a wrong clearance, e.g. q = {q[free][bad[0]].tolist()}: "
                           f"got {got[free][bad[0]]:.4g}, expected {ref[free][bad[0]]:.4g}")
    assert np.all(got[~free] < 0)


def _l_corridor(obstacles=True):
    A = [(0, 0), (6, 0), (6, 2), (0, 2)]
    B = [(4, 0), (6, 0), (6, 8), (4, 8)]
    kw = dict(discs=[((2.0, 1.0), 0.3)], polygons=[[(4.5, 5), (5.5, 5), (5, 6)]]) if obstacles else {}
    return Workspace(bounds=[[0, 10], [0, 10]], corridor=[A, B], **kw), [A, B]


def _in_rects(pts, rects, r):
    """Is the disc of radius r about each point inside some axis-aligned rectangle (and the
    bounds [0, 10]^2)?"""
    ok = np.zeros(len(pts), bool)
    for R in rects:
        R = np.asarray(R, float)
        lo, hi = R.min(axis=0) + r, R.max(axis=0) - r
        ok |= np.all((pts >= lo) & (pts <= hi), axis=1)
    return ok & np.all((pts >= r) & (pts <= 10 - r), axis=1)


# (p0, p1, exact gap for r = 0)
L_SEGMENTS = [
    ((1, 1), (5.5, 1.5), 0.0),  # inside A
    ((5, 1), (5.2, 7.5), 0.0),  # inside B
    ((1, 0.2), (5.9, 2.5), 0.0),  # from A to B through the overlap, clearing the inner corner
    ((1, 1), (5, 7), 0.75 - 1 / 6),  # cuts the inner corner (4, 2)
    ((2, 1.5), (5, 4), 2 / 3 - 1 / 5),
    ((3, 1.8), (4.6, 2.6), 0.625 - 0.25),
    ((1, 1), (2, -1), 0.5),  # leaves A and the bounds
    ((5, 7), (5, 9), 0.5),  # leaves B at its top
]


@pytest.mark.parametrize("radius", [pytest.param(0.0, id="r0"), pytest.param(0.05, id="r0.05")])
def test_segments_clearance_l_corridor(radius):
    """L-shaped corridor of two rectangles and 128 segments (8 hand-made, 120 random with both
    ends in the corridor). The coverage gap is 0.0 exactly when all of 10001
    samples of the segment are inside some cell with margin r (independent rectangle test), and
    otherwise equals the fraction of uncovered samples within (2 C + 3) / 10000 (each of the at
    most C + 1 uncovered intervals' two ends is off by at most one sample spacing; C = 2 cells).
    For r = 0 the gaps of the hand-made segments are also known exactly (to 2.5e-8: the
    workspace's documented boundary tolerance, 1e-9 of its size, shifts them). The obstacle
    distance vs the brute force over the samples (disc: |p - c| - R; triangle: 0 if it meets
    the segment by the separating axis test, else the smallest exact_distance of the samples):
    an upper bound (1e-12) exceeding the truth by at most |w| / 10000 / 2."""
    ws, rects = _l_corridor()
    rng = np.random.default_rng(61)
    # 120 random segments with both ends in the union
    ends = rng.uniform([0, 0], [6, 8], size=(2000, 2))
    ends = ends[_in_rects(ends, rects, 0.0)]
    p0, p1 = ends[:120], ends[120:240]
    p0 = np.vstack([np.array([s[0] for s in L_SEGMENTS], float), p0])
    p1 = np.vstack([np.array([s[1] for s in L_SEGMENTS], float), p1])
    gap, obstacle = ws.segments_clearance(p0, p1, radius)
    M = 10001
    s = np.linspace(0, 1, M)
    tri = np.array([(4.5, 5), (5.5, 5), (5, 6)], float)
    # positions within ws.tolerance (1e-8 here) of a boundary count as inside it, which moves each
    # of the <= 2 ends of an uncovered interval by <= 1e-8 / |a.w| in s; |a.w| >= 0.8 on every
    # edge that a hand-made segment crosses
    exact_tol = 2 * ws.tolerance / 0.8
    zero_seen = positive_seen = 0
    for i in range(len(p0)):
        pts = p0[i] + s[:, None] * (p1[i] - p0[i])
        covered = _in_rects(pts, rects, radius)
        if covered.all():
            assert gap[i] == 0.0, (i, p0[i], p1[i], gap[i])
            zero_seen += 1
        else:
            assert gap[i] > 0.0, (i, p0[i], p1[i])
            positive_seen += 1
        assert abs(gap[i] - (~covered).mean()) <= (2 * 2 + 3) / (M - 1), (i, gap[i], (~covered).mean())
        if radius == 0 and i < len(L_SEGMENTS):
            assert abs(gap[i] - L_SEGMENTS[i][2]) <= exact_tol, (i, gap[i], L_SEGMENTS[i][2])
        d_disc = float(np.linalg.norm(pts - (2.0, 1.0), axis=1).min()) - 0.3
        d_tri = 0.0 if sat_meets(tri, p0[i], p1[i]) else float(exact_distance(tri, pts).min())
        brute = min(d_disc, d_tri) - radius
        tol = np.linalg.norm(p1[i] - p0[i]) / (M - 1) / 2
        assert brute - tol - 1e-12 <= obstacle[i] <= brute + 1e-12, (i, obstacle[i], brute)
    assert zero_seen >= 20 and positive_seen >= 20


def test_segments_clearance_without_corridor_uses_bounds():
    """No corridor: the free space is the bounds; a segment leaving [0, 10]^2 for s > 0.75 has
    gap 0.25 (to 1e-9: the boundary tolerance 1e-8 over |w| = 12), and one inside has gap 0.0;
    with no obstacles the obstacle distance is +inf."""
    ws = Workspace(bounds=[[0, 10], [0, 10]])
    gap, obstacle = ws.segments_clearance(np.array([[1.0, 5.0], [1.0, 1.0]]), np.array([[13.0, 5.0], [9.0, 9.0]]))
    assert abs(gap[0] - 0.25) <= 1e-9 and gap[1] == 0.0
    assert np.all(np.isinf(obstacle))


FREE_CELL_CASES = [
    pytest.param([(1, 1), (3, 1), (3, 2), (1, 2)], 2.0, id="inside"),
    pytest.param([(-2, 1), (3, 1), (3, 2), (-2, 2)], 3.0, id="rect-poking-out-left"),
    pytest.param([(5, 6), (12, 6), (12, 12), (5, 12)], 5.0 * 2.0, id="rect-poking-out-corner"),
    # a square of area 12.5 with two corners of depth 1 (area 1 each) cut off by x = 10, y = 8
    pytest.param([(8.5, 4), (11, 6.5), (8.5, 9), (6, 6.5)], 10.5, id="diamond-poking-out"),
    pytest.param([(8, 4), (10, 2), (12, 4), (10, 6)], 4.0, id="vertex-on-bounds-edge"),
    pytest.param([(6, 0), (10, 2), (12, 6), (6, 6)], 20.0, id="vertex-on-bounds-edge-quadrilateral"),
]


@pytest.mark.parametrize("cell, area", FREE_CELL_CASES)
def test_free_cells_are_clipped_to_bounds(cell, area):
    """Workspace.free_cells: each cell clipped to bounds [0, 10] x [0, 8], keeping its name.
    The clipped cell lies in the bounds (1e-9), its area is the known one (1e-12) and matches
    grid counting of cell and bounds (h = 4e-3, Steiner bound), and grid points well inside
    both are inside it."""
    cell = np.asarray(cell, float)
    bounds_v = np.array([(0, 0), (10, 0), (10, 8), (0, 8)], float)
    ws = Workspace(bounds=[[0, 10], [0, 8]], corridor=[cell])
    fc = ws.free_cells
    assert len(fc) == 1 and fc[0].name == "workspace.corridor[0]"
    v = fc[0].vertices
    assert np.all(v >= -1e-9) and np.all(v <= np.array([10, 8]) + 1e-9)
    assert abs(shoelace(v) - area) <= 1e-12
    _check_clip(cell, bounds_v, 4e-3, clipped=fc[0])


def test_free_cells_without_corridor_is_bounds():
    """No corridor: the single free cell is the bounds themselves (exact)."""
    ws = Workspace(bounds=[[0, 10], [0, 8]])
    assert len(ws.free_cells) == 1
    assert ws.free_cells[0].same_shape(box(0, 10, 0, 8))


# ----------------------------------------------------------------------------- the planner's gaps
def _qp_distance(verts, obstacle):
    """Distance between conv(verts) and an obstacle as a convex program (cvxpy + Clarabel):
    min |x - y| over x a convex combination of verts, y in the obstacle (a convex combination
    of its vertices, or within its radius of a disc's centre)."""
    import cvxpy as cp

    lam = cp.Variable(len(verts), nonneg=True)
    if isinstance(obstacle, Disc):
        y = cp.Variable(2)
        cons = [cp.norm(y - obstacle.centre) <= obstacle.radius]
    else:
        nu = cp.Variable(len(obstacle.vertices), nonneg=True)
        y, cons = obstacle.vertices.T @ nu, [cp.sum(nu) == 1]
    prob = cp.Problem(cp.Minimize(cp.norm(verts.T @ lam - y)), cons + [cp.sum(lam) == 1])
    prob.solve(solver=cp.CLARABEL)
    return prob.value


def test_the_planners_gap_to_an_obstacle_is_the_convex_distance():
    """precheck.convex_gaps (batched over polygons: the start and target formations under 180
    orientations) against the distance as a convex program: equal to 1e-6 (Clarabel's accuracy
    on unit-sized sets) where the sets are apart, <= 1e-6 where the program says they meet;
    a batch is its members one by one, bitwise (segments and repeated vertices included)."""
    from groupplan.planner.precheck import convex_gap, convex_gaps

    rng = np.random.default_rng(12)
    apart = meet = 0
    for t in range(60):
        verts = random_convex(rng, centre=rng.uniform(-3, 3, 2))
        obstacle = (Disc(rng.uniform(-3, 3, 2), rng.uniform(0.2, 1.5), name="d") if t % 2 else
                    ConvexPolygon(random_convex(rng, centre=rng.uniform(-3, 3, 2)), name="p"))
        gap, exact = convex_gap(verts, obstacle), _qp_distance(verts, obstacle)
        if exact > 1e-6:
            apart += 1
            assert gap == pytest.approx(exact, abs=1e-6)
        else:
            meet += 1
            assert gap <= 1e-6
    assert apart >= 15 and meet >= 15  # both branches seen
    polys = np.stack([random_convex(rng, n=6, centre=rng.uniform(-3, 3, 2)) for _ in range(40)])
    polys[3, 5] = polys[3, 4]  # a repeated vertex: an edge without a normal
    for obstacle in (Disc([0.5, 0.0], 1.0, name="d"), ConvexPolygon(random_convex(rng, n=5), name="p")):
        batch = convex_gaps(polys, obstacle)
        assert np.array_equal(batch, [convex_gap(p, obstacle) for p in polys])
        seg = polys[:, :2]
        assert np.array_equal(convex_gaps(seg, obstacle), [convex_gap(p, obstacle) for p in seg])


def test_polygons_far_from_the_origin_are_judged_by_their_own_size():
    """A 12 m x 9 m box at x = 1e8 was refused as "not convex: vertex 1 is collinear with its
    neighbours" (the tolerance was 1e-12 of the coordinates squared: 1e4 m^2 against a corner of
    108 m^2). Convexity is judged by the turn's sine now, to the rounding such coordinates leave;
    a vertex that is collinear is still refused there."""
    for offset in (0.0, 1e6, 1e8):
        box = ConvexPolygon([[offset, 0.0], [offset + 12.0, 0.0], [offset + 12.0, 9.0], [offset, 9.0]])
        assert np.allclose(box.A @ [offset + 6.0, 4.5] - box.b, [-4.5, -6.0, -4.5, -6.0])
        with pytest.raises(InputError, match="vertex 1 is collinear with its neighbours"):
            ConvexPolygon([[offset, 0.0], [offset + 6.0, 0.0], [offset + 12.0, 0.0], [offset + 12.0, 9.0]])


def test_clipping_keeps_a_cells_corners_far_from_the_origin():
    """s_bend moved by 1e7 m was refused when built ('corridor[2]: vertices must have shape (n, 2)'):
    clip dropped every vertex as collinear, comparing the turn's cross product (a length squared)
    with a tolerance scaled by the coordinates twice (1e-12 |v|^2 = 100 m^2 at 1e7 m). A vertex is
    collinear now when its distance from the line of its neighbours is under the length tolerance:
    the clipped cells have the same corners as at the origin, moved."""
    import groupplan as gp
    from groupplan.fullstate import _shifted

    mission = gp.missions.load("s_bend")
    far = _shifted(mission, [1e7, 1e7])
    for near_cell, far_cell in zip(mission.workspace.free_cells, far.workspace.free_cells):
        assert far_cell.vertices.shape == near_cell.vertices.shape
        assert np.abs(far_cell.vertices - 1e7 - near_cell.vertices).max() < 1e-8 * 1e7 * 1e-1
