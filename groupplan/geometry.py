"""Workspace geometry: convex cells, obstacles, clearances, and exact checks on straight segments.

Polygons are convex, simple, with vertices in counter-clockwise order; each is held as unit-normal
half-planes ``a_k^T x <= b_k``. The free space is the union of the corridor's cells (the workspace
bounds when there is no corridor), intersected with the bounds, minus the obstacles.

Obstacles (:class:`Disc`, :class:`ConvexPolygon`) share one interface: ``name``, ``centre``,
``support(n)`` (how far the obstacle reaches along unit directions n), ``distance(points)``
(signed Euclidean distance, negative inside) and ``segment_distance(p0, p1)`` (exact smallest
distance of straight segments from the obstacle). Robots are rows of one array throughout: the
loops run over the few edges of a polygon, never over robots.
"""

import math
import numpy as np

from . import _fast
from ._validate import as_array, as_real
from .errors import InputError

__all__ = ["ConvexPolygon", "Disc", "Workspace", "box", "segment_point_distance", "MAX_POLYGON_VERTICES", "MAX_CELLS",
           "MAX_OBSTACLES"]

#: A polygon (cell or obstacle) has at most this many vertices.
MAX_POLYGON_VERTICES = 64


def segment_point_distance(p0, p1, c):
    """Smallest distance from each segment ``p0[i] -> p1[i]`` (N, 2) to the point(s) c, (N,)."""
    w = p1 - p0
    rel = c - p0
    ww = np.einsum("ij,ij->i", w, w)
    s = np.where(ww > 0, np.einsum("ij,ij->i", rel, w) / np.where(ww > 0, ww, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.hypot(p0[:, 0] + s * w[:, 0] - c[..., 0], p0[:, 1] + s * w[:, 1] - c[..., 1])


def _segments_cross(p0, p1, a, b):
    """Do segments p0->p1 (N, 2) properly intersect the segment a->b (2,)? (N,) bool."""
    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    d1, d2 = orient(a, b, p0), orient(a, b, p1)
    d3, d4 = orient(p0, p1, a), orient(p0, p1, b)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


class ConvexPolygon:
    """A convex polygon from its vertices in counter-clockwise order.

    Raises
    ------
    InputError
        Fewer than 3 or more than :data:`MAX_POLYGON_VERTICES` vertices, non-finite or absurd
        coordinates, repeated or collinear vertices, clockwise order, a reflex corner, or a
        self-intersecting outline (a star whose every turn has the same sign).
    """

    def __init__(self, vertices, name="polygon"):
        v = as_array(vertices, (None, 2), f"{name}: vertices", key=name)
        if not 3 <= v.shape[0] <= MAX_POLYGON_VERTICES:
            raise InputError(f"{name}: must have 3 to {MAX_POLYGON_VERTICES} vertices; got {v.shape[0]}", key=name)
        edges = np.roll(v, -1, axis=0) - v
        lengths = np.hypot(edges[:, 0], edges[:, 1])
        scale = max(1.0, float(np.abs(v).max()))
        if np.any(lengths <= 1e-12 * scale):
            raise InputError(f"{name}: vertex {int(np.argmin(lengths))} repeats the next one", key=name)
        nxt = np.roll(edges, -1, axis=0)
        cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        # a turn's sine within rounding of zero: 1e-12, or what coordinates of this magnitude leave
        # of the shortest edge (a 12 m box at x = 1e8 was "collinear" against 1e-12 scale^2)
        sine = max(1e-12, 16 * np.finfo(float).eps * scale / float(lengths.min()))
        tol = sine * lengths * np.roll(lengths, -1)
        if area2 < 0 and np.all(cross < tol):
            raise InputError(f"{name}: vertices are in clockwise order; list them counter-clockwise", key=name)
        if np.any(cross <= tol):
            k = int(np.argmin(cross))
            what = "collinear with its neighbours" if abs(cross[k]) <= tol[k] else "a reflex (inward) corner"
            raise InputError(f"{name}: not convex: vertex {(k + 1) % len(v)} is {what}", key=name)
        # every turn is to the left; the outline is simple (convex) iff the turns add up to one
        # full turn: a five-pointed star turns twice
        turning = float(np.sum(np.arctan2(cross, np.einsum("ij,ij->i", edges, nxt))))
        if turning > 2 * math.pi * 1.5:
            raise InputError(f"{name}: self-intersecting outline (its edges wind {turning / (2 * math.pi):.0f} times "
                             f"around it); list the vertices of a convex polygon in order", key=name)
        self.vertices = v
        self.name = name
        self.A = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]  # outward for CCW
        self.b = np.einsum("ij,ij->i", self.A, v)

    def __repr__(self):
        return f"ConvexPolygon({self.name!r}, {len(self.vertices)} vertices)"

    def same_shape(self, other):
        """Same vertex set (up to the starting vertex)."""
        if not isinstance(other, ConvexPolygon) or len(other.vertices) != len(self.vertices):
            return False
        for shift in range(len(self.vertices)):
            if np.allclose(np.roll(other.vertices, shift, axis=0), self.vertices, rtol=0, atol=1e-12):
                return True
        return False

    @property
    def centre(self):
        return self.vertices.mean(axis=0)

    centroid = centre

    @property
    def extent(self):
        """Largest side of the bounding box (a length scale for tolerances)."""
        return float(np.ptp(self.vertices, axis=0).max())

    def support(self, n):
        """``max over the polygon of n . x`` for unit directions n (m, 2) or (2,)."""
        return np.max(np.atleast_2d(n) @ self.vertices.T, axis=1)

    def near_side(self, n):
        """CasADi rows ``n . v`` for every vertex v: the polygon lies beyond a line ``n . x = beta``
        iff every row is >= beta (for a unit column n)."""
        import casadi as ca

        return ca.DM(self.vertices) @ n

    def signed_clearance(self, points):
        """``min_k (b_k - a_k^T x)``: > 0 inside (distance to the nearest edge line), < 0 outside."""
        p = np.asarray(points, dtype=float)
        x, y = p[:, 0], p[:, 1]
        out = None
        for (ax, ay), b in zip(self.A.tolist(), self.b.tolist()):  # a loop over edges, on 1-D arrays
            s = b - ax * x - ay * y
            out = s if out is None else np.minimum(out, s, out=out)
        return out

    def distance(self, points):
        """Euclidean distance from points outside the polygon; minus the depth for points inside."""
        p = np.asarray(points, dtype=float)
        depth = self.signed_clearance(p)
        dist = np.full(p.shape[0], np.inf)
        a = self.vertices
        e = np.roll(a, -1, axis=0) - a
        for k in range(len(a)):
            dist = np.minimum(dist, segment_point_distance(np.broadcast_to(a[k], p.shape), np.broadcast_to(a[k] + e[k], p.shape), p))
        return np.where(depth > 0, -depth, dist)

    outside_distance = distance

    def segment_distance(self, p0, p1):
        """Exact smallest distance of segments p0 -> p1 (N, 2) from the polygon; 0 if they meet it."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        inside = (self.signed_clearance(p0) >= 0) | (self.signed_clearance(p1) >= 0)
        dist = np.minimum(self.distance(p0).clip(0), self.distance(p1).clip(0))
        a = self.vertices
        for k in range(len(a)):
            b = a[(k + 1) % len(a)]
            dist = np.minimum(dist, segment_point_distance(p0, p1, a[k]))
            inside |= _segments_cross(p0, p1, a[k], b)
        return np.where(inside, 0.0, dist)

    def inside_interval(self, p0, p1, margin=0.0):
        """Parameters ``[lo, hi]`` (N, 2) of each segment ``p0 + s (p1 - p0)``, s in [0, 1], at
        least ``margin`` inside every edge (lo > hi: never)."""
        w = p1 - p0
        lo = np.zeros(p0.shape[0])
        hi = np.ones(p0.shape[0])
        for (ax, ay), b in zip(self.A.tolist(), self.b.tolist()):
            alpha = b - margin - ax * p0[:, 0] - ay * p0[:, 1]  # slack at s = 0
            beta = -(ax * w[:, 0] + ay * w[:, 1])  # slack's rate in s
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -alpha / beta
            hi = np.where(beta < 0, np.minimum(hi, s), hi)
            lo = np.where(beta > 0, np.maximum(lo, s), lo)
            never = (beta == 0) & (alpha < 0)
            lo = np.where(never, 2.0, lo)
        return np.column_stack([lo, hi])

    def clip(self, other):
        """This polygon intersected with another convex polygon (Sutherland-Hodgman), same name;
        itself when it already lies inside."""
        tol = 1e-12 * max(1.0, float(np.abs(self.vertices).max()))
        if np.all(self.vertices @ other.A.T <= other.b + tol):
            return self
        pts = [tuple(v) for v in self.vertices]
        for a, b in zip(other.A, other.b):
            out = []
            for i, p in enumerate(pts):
                q = pts[(i + 1) % len(pts)]
                sp, sq = b - a @ p, b - a @ q
                if sp >= 0:
                    out.append(p)
                if (sp > 0 and sq < 0) or (sp < 0 and sq > 0):  # a proper crossing (a vertex on the line is kept above)
                    t = sp / (sp - sq)
                    out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
            pts = out
            if len(pts) < 3:
                raise InputError(f"{self.name}: lies outside workspace.bounds", key=self.name)
        v = np.array(pts)
        # drop repeated and collinear vertices the clipping leaves: collinear when the vertex is
        # within the length tolerance of its neighbours' line (the cross product is a length
        # times the chord; it was compared with a tolerance scaled by the coordinates twice, and
        # at 1e7 m every corner counted as collinear)
        keep = []
        for i in range(len(v)):
            prev, cur, nxt = v[i - 1], v[i], v[(i + 1) % len(v)]
            cross = (cur[0] - prev[0]) * (nxt[1] - cur[1]) - (cur[1] - prev[1]) * (nxt[0] - cur[0])
            if np.linalg.norm(cur - prev) > tol and cross > tol * np.linalg.norm(nxt - prev):
                keep.append(cur)
        return ConvexPolygon(np.array(keep), name=self.name)

    def chebyshev(self):
        """Centre and radius of the largest disc inside the polygon (an LP, solved once: the
        polygon does not change)."""
        from scipy.optimize import linprog

        if getattr(self, "_chebyshev", None) is None:
            res = linprog(c=[0, 0, -1], A_ub=np.column_stack([self.A, np.ones(len(self.b))]), b_ub=self.b,
                          bounds=[(None, None), (None, None), (0, None)], method="highs")
            self._chebyshev = (res.x[:2].copy(), float(res.x[2]))
        centre, radius = self._chebyshev
        return centre.copy(), radius

    def intersection_centroid(self, other):
        """Centre of the largest disc in the intersection with another polygon, or None if disjoint."""
        from scipy.optimize import linprog

        A = np.vstack([self.A, other.A])
        b = np.concatenate([self.b, other.b])
        res = linprog(c=[0, 0, -1], A_ub=np.column_stack([A, np.ones(len(b))]), b_ub=b,
                      bounds=[(None, None), (None, None), (0, None)], method="highs")
        if res.status != 0 or res.x[2] <= 0:
            return None, 0.0
        return res.x[:2], float(res.x[2])


def box(xmin, xmax, ymin, ymax, name="bounds"):
    """The axis-aligned rectangle ``[xmin, xmax] x [ymin, ymax]`` as a ConvexPolygon."""
    return ConvexPolygon([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)], name=name)


class Disc:
    """A disc obstacle, ``|x - centre| <= radius``."""

    def __init__(self, centre, radius, name="disc"):
        self.centre = as_array(centre, (2,), f"{name}.center", key=f"{name}.center")
        self.radius = as_real(radius, f"{name}.radius", key=f"{name}.radius", low=0.0, low_open=True)
        self.name = name

    @property
    def center(self):
        return self.centre

    def __repr__(self):
        return f"Disc({self.name!r}, centre={self.centre.tolist()}, radius={self.radius:g})"

    def __eq__(self, other):
        return isinstance(other, Disc) and np.array_equal(self.centre, other.centre) and self.radius == other.radius

    def same_shape(self, other):
        return self == other

    __hash__ = None

    def support(self, n):
        n = np.atleast_2d(n)
        return n @ self.centre + self.radius

    def near_side(self, n):
        """The CasADi row ``n . c - R``: the disc lies beyond ``n . x = beta`` iff it is >= beta."""
        import casadi as ca

        return ca.mtimes(ca.DM(self.centre).T, n) - self.radius

    def distance(self, points):
        """Distance from points to the disc (< 0 inside it)."""
        p = np.asarray(points, dtype=float)
        return np.hypot(p[:, 0] - self.centre[0], p[:, 1] - self.centre[1]) - self.radius

    outside_distance = distance

    def segment_distance(self, p0, p1):
        """Exact smallest distance of segments p0 -> p1 (N, 2) from the disc (< 0: they cross it)."""
        return segment_point_distance(np.asarray(p0, float), np.asarray(p1, float), self.centre) - self.radius


#: Robots evaluated at once by :meth:`Workspace.clearance` (their coordinates stay in cache).
CLEARANCE_CHUNK = 32768
#: At most this many corridor cells, and this many obstacles (discs and polygons together).
MAX_CELLS = 100
MAX_OBSTACLES = 100


def _as_polygon(spec, name):
    if isinstance(spec, ConvexPolygon):
        return spec if spec.name == name else ConvexPolygon(spec.vertices, name=name)
    return ConvexPolygon(spec, name=name)


def _as_disc(spec, name):
    if isinstance(spec, Disc):  # a disc named by its maker (a stuck robot, say) keeps its name
        return Disc(spec.centre, spec.radius, name=name if spec.name == "disc" else spec.name)
    if isinstance(spec, dict):
        unknown = set(spec) - {"center", "centre", "radius"}
        if unknown or "radius" not in spec or not ({"center", "centre"} & set(spec)):
            raise InputError(f"{name}: a disc is {{center, radius}}; got keys {sorted(spec)}", key=name)
        return Disc(spec.get("center", spec.get("centre")), spec["radius"], name=name)
    try:
        centre, radius = spec
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: a disc is (centre, radius) or {{center, radius}}; got {spec!r}", key=name) from exc
    return Disc(centre, radius, name=name)


def _as_bounds(spec):
    if isinstance(spec, ConvexPolygon):
        return _as_polygon(spec, "workspace.bounds")
    b = as_array(spec, (2, 2), "workspace.bounds", key="workspace.bounds")
    (x0, x1), (y0, y1) = b.tolist()
    if not (x0 < x1 and y0 < y1):
        raise InputError(f"workspace.bounds: must be [[xmin, xmax], [ymin, ymax]] with min < max; got {b.tolist()}",
                         key="workspace.bounds")
    return box(x0, x1, y0, y1, "workspace.bounds")


class Workspace:
    """Where the robots may be: bounds, a corridor of convex cells, and obstacles.

    Parameters
    ----------
    bounds : (2, 2) array_like ``[[xmin, xmax], [ymin, ymax]]``, or a ConvexPolygon
    corridor : sequence of (m, 2) vertex arrays (counter-clockwise) or ConvexPolygon, optional
        A chain of convex cells, consecutive ones overlapping. Empty: the bounds are the free space.
    discs : sequence of ``(centre, radius)``, ``{"center", "radius"}`` or Disc, optional
    polygons : sequence of (m, 2) vertex arrays or ConvexPolygon, optional
        Convex obstacles.

    Raises
    ------
    InputError
        Naming the offending entry (``workspace.corridor[2]``, ``workspace.discs[0].radius``):
        malformed or non-convex polygons, consecutive cells that do not overlap, an obstacle
        listed twice, more than :data:`MAX_CELLS` cells or :data:`MAX_OBSTACLES` obstacles.
    """

    def __init__(self, bounds, corridor=(), discs=(), polygons=(), *, cells=None):
        if cells is not None:  # the attribute's name, accepted as a keyword for symmetry
            corridor = cells
        for what, items, limit in (("corridor", corridor, MAX_CELLS), ("discs", discs, MAX_OBSTACLES),
                                   ("polygons", polygons, MAX_OBSTACLES)):
            if not isinstance(items, (list, tuple)):
                raise InputError(f"workspace.{what} must be a list; got {type(items).__name__}", key=f"workspace.{what}")
            if len(items) > limit:
                raise InputError(f"workspace.{what}: at most {limit} entries (a documented limit); got {len(items)}",
                                 key=f"workspace.{what}")
        if len(discs) + len(polygons) > MAX_OBSTACLES:
            raise InputError(f"workspace: at most {MAX_OBSTACLES} obstacles in all (a documented limit); got "
                             f"{len(discs) + len(polygons)}", key="workspace.discs")
        self.bounds = _as_bounds(bounds)
        self.cells = [_as_polygon(c, f"workspace.corridor[{k}]") for k, c in enumerate(corridor)]
        self.discs = [_as_disc(d, f"workspace.discs[{k}]") for k, d in enumerate(discs)]
        self.polygons = [_as_polygon(p, f"workspace.polygons[{k}]") for k, p in enumerate(polygons)]
        for k in range(len(self.cells) - 1):
            centre, _ = self.cells[k].intersection_centroid(self.cells[k + 1])
            if centre is None:
                raise InputError(f"workspace.corridor[{k + 1}]: does not overlap cell {k}: consecutive cells must "
                                 f"overlap", key=f"workspace.corridor[{k + 1}]")
        for family in (self.discs, self.polygons, self.cells):
            for j, a in enumerate(family):
                for b in family[:j]:
                    if a.same_shape(b):
                        raise InputError(f"{a.name}: repeats {b.name} (listed twice)", key=a.name)

    @property
    def free_cells(self):
        """The cells of the free space, each clipped to the bounds (the bounds without a corridor)."""
        if not self.cells:
            return [self.bounds]
        if getattr(self, "_clipped", None) is None:
            self._clipped = [c.clip(self.bounds) for c in self.cells]
        return self._clipped

    @property
    def obstacles(self):
        return [*self.discs, *self.polygons]

    @property
    def extent(self):
        """Largest side of the free space's bounding box (the cells clipped to the bounds, or the
        bounds without a corridor): the length scale of every tolerance and of the planner's
        unit. Not the bounds' own size: bounds 10^5 m wide around a 24 m corridor changed the
        plan (2.6 % more energy at 10^5, no plan at 10^6)."""
        if getattr(self, "_extent", None) is None:
            V = np.vstack([c.vertices for c in self.free_cells])
            self._extent = float(np.ptp(V, axis=0).max())
        return self._extent

    @property
    def tolerance(self):
        """Positions within this of a boundary count as on it: 1e-9 of the workspace's size, plus
        the rounding of coordinates of its magnitude (64 ulps: a corridor at x = 1e6, as UTM
        coordinates are, has positions rounded to 1e-10 m and their differences to more)."""
        if getattr(self, "_magnitude", None) is None:
            self._magnitude = float(np.abs(np.vstack([c.vertices for c in self.free_cells])).max())
        return 1e-9 * self.extent + 64 * np.finfo(float).eps * self._magnitude

    def __repr__(self):
        lo, hi = self.bounds.vertices.min(axis=0), self.bounds.vertices.max(axis=0)
        return (f"Workspace(bounds=[[{lo[0]:g}, {hi[0]:g}], [{lo[1]:g}, {hi[1]:g}]], {len(self.cells)} cells, "
                f"{len(self.discs)} discs, {len(self.polygons)} polygons)")

    def clearance(self, q, robot_radius=0.0):
        """Per-robot clearance (N,): > 0 when the robot's disc is inside a cell (clipped to the
        bounds) and clear of every obstacle (exact distances to discs and polygons). Conservative
        in one way: a robot counts as inside the corridor only if its disc is inside one cell as a
        whole. Evaluated in chunks of robots that stay in cache (about 2x faster at N = 10^6)."""
        q = np.asarray(q, dtype=float)
        out = np.empty(q.shape[0])
        if (q.ndim == 2 and q.shape[1] == 2 and q.flags.c_contiguous and _fast.available(q.shape[0])
                and np.isfinite(q).all()):
            _fast.cells_clearance(q, *self._planes, out)  # the same formula, one compiled pass
        else:
            self._cells_clearance(q, out)
        for o in self.obstacles:
            np.minimum(out, o.distance(q), out=out)
        out -= robot_radius
        return out

    @property
    def _planes(self):
        """The free cells' edges as rows ``(a_x, a_y, b)`` (E, 3), cell k's at ``starts[k]:starts[k+1]``."""
        if getattr(self, "_planes_cache", None) is None:
            cells = self.free_cells
            planes = np.concatenate([np.column_stack([c.A, c.b]) for c in cells]).astype(float)
            starts = np.cumsum([0] + [len(c.b) for c in cells]).astype(np.int64)
            self._planes_cache = (np.ascontiguousarray(planes), starts)
        return self._planes_cache

    def _cells_clearance(self, q, out):
        cells = [(c.A.tolist(), c.b.tolist()) for c in self.free_cells]
        for a in range(0, q.shape[0], CLEARANCE_CHUNK):
            x, y = q[a:a + CLEARANCE_CHUNK, 0], q[a:a + CLEARANCE_CHUNK, 1]
            best = None
            for A, b in cells:
                cur = None
                for (ax, ay), bk in zip(A, b):
                    s = x * -ax
                    s += bk
                    s -= ay * y
                    cur = s if cur is None else np.minimum(cur, s, out=cur)
                best = cur if best is None else np.maximum(best, cur, out=best)
            out[a:a + CLEARANCE_CHUNK] = best

    def segments_clearance(self, p0, p1, robot_radius=0.0):
        """Exact check of straight segments p0 -> p1 (N, 2) against the free space.

        Returns ``(gap, obstacle)`` (N,) each: ``gap`` is the length of parameter s in [0, 1] for
        which the robot's disc is in no cell (0: covered by the union of cells at every s), and
        ``obstacle`` the smallest distance from the segment to any obstacle minus the radius
        (>= 0: clear).
        """
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        tol = self.tolerance
        spans = [c.inside_interval(p0, p1, robot_radius - tol) for c in self.free_cells]
        if self.cells:
            b = self.bounds.inside_interval(p0, p1, robot_radius - tol)
            spans = [np.column_stack([np.maximum(s[:, 0], b[:, 0]), np.minimum(s[:, 1], b[:, 1])]) for s in spans]
        gap = _uncovered(np.stack(spans, axis=1))
        obstacle = np.full(p0.shape[0], np.inf)
        for o in self.obstacles:
            np.minimum(obstacle, o.segment_distance(p0, p1) - robot_radius, out=obstacle)
        return gap, obstacle


def _uncovered(spans):
    """Length of [0, 1] not covered by the union of intervals spans (N, C, 2), per row."""
    lo, hi = spans[..., 0], spans[..., 1]
    valid = hi >= lo
    lo = np.where(valid, np.clip(lo, 0, 1), 2.0)
    hi = np.where(valid, np.clip(hi, 0, 1), 2.0)
    order = np.argsort(lo, axis=1)
    lo = np.take_along_axis(lo, order, axis=1)
    hi = np.take_along_axis(hi, order, axis=1)
    reach = np.zeros(lo.shape[0])
    gap = np.zeros(lo.shape[0])
    for k in range(lo.shape[1]):
        live = lo[:, k] <= 1.0
        gap += np.where(live, np.clip(lo[:, k] - reach, 0, None), 0.0)
        reach = np.where(live, np.maximum(reach, hi[:, k]), reach)
    return gap + np.clip(1.0 - reach, 0, None)

