"""Workspace geometry: convex cells, obstacles, and the robots' clearance (DESIGN.md sec. 6).

Polygons are convex with vertices in counter-clockwise order; each is held as unit-normal
half-planes ``a_k^T x <= b_k``. The free space is the union of the corridor's cells (or the
workspace bounds when there is no corridor), minus the obstacles.
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

__all__ = ["ConvexPolygon", "Disc", "Workspace", "box"]


class ConvexPolygon:
    """A convex polygon from its vertices in counter-clockwise order.

    Raises
    ------
    InputError
        Fewer than 3 vertices, repeated or collinear vertices, clockwise order, or not convex.
    """

    def __init__(self, vertices, name="polygon"):
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.isfinite(v).all():
            raise InputError(f"{name}: vertices must be >= 3 finite (x, y) pairs; got shape {v.shape}")
        edges = np.roll(v, -1, axis=0) - v
        lengths = np.linalg.norm(edges, axis=1)
        scale = max(1.0, np.abs(v).max())
        if np.any(lengths <= 1e-12 * scale):
            raise InputError(f"{name}: vertex {int(np.argmin(lengths))} repeats the next one")
        cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        tol = 1e-12 * scale**2
        if area2 < 0 and np.all(cross < tol):
            raise InputError(f"{name}: vertices are in clockwise order; list them counter-clockwise")
        if np.any(cross <= tol):
            k = int(np.argmin(cross))
            what = "collinear with its neighbours" if abs(cross[k]) <= tol else "a reflex (inward) corner"
            raise InputError(f"{name}: not convex: vertex {(k + 1) % len(v)} is {what}")
        self.vertices = v
        self.name = name
        normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]  # outward for CCW
        self.A = normals
        self.b = np.einsum("ij,ij->i", normals, v)

    def __repr__(self):
        return f"ConvexPolygon({self.name!r}, {len(self.vertices)} vertices)"

    @property
    def centroid(self):
        return self.vertices.mean(axis=0)

    def signed_clearance(self, points):
        """``min_k (b_k - a_k^T x)``: > 0 inside (the distance to the nearest edge line), < 0 outside."""
        return np.min(self.b[None, :] - np.asarray(points) @ self.A.T, axis=1)

    def outside_distance(self, points):
        """Euclidean distance from points outside the polygon; minus the depth for points inside."""
        x = np.asarray(points, dtype=float)
        depth = self.signed_clearance(x)
        a = self.vertices
        e = np.roll(a, -1, axis=0) - a
        dist = np.full(x.shape[0], np.inf)
        for k in range(len(a)):  # a handful of edges; the robots are vectorised
            s = np.clip(((x - a[k]) @ e[k]) / (e[k] @ e[k]), 0.0, 1.0)
            dist = np.minimum(dist, np.linalg.norm(x - a[k] - s[:, None] * e[k], axis=1))
        return np.where(depth > 0, -depth, dist)

    def chebyshev(self):
        """Centre and radius of the largest disc inside the polygon (an LP)."""
        from scipy.optimize import linprog

        res = linprog(c=[0, 0, -1], A_ub=np.column_stack([self.A, np.ones(len(self.b))]), b_ub=self.b,
                      bounds=[(None, None), (None, None), (0, None)], method="highs")
        return res.x[:2], float(res.x[2])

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
    return ConvexPolygon([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)], name=name)


@dataclass(frozen=True)
class Disc:
    """A disc obstacle."""

    center: np.ndarray
    radius: float
    name: str = "disc"

    def outside_distance(self, points):
        """Distance from points to the disc (< 0 inside it)."""
        return np.linalg.norm(np.asarray(points) - self.center, axis=1) - self.radius


@dataclass
class Workspace:
    """Bounds, a corridor (chain of convex cells; empty: the bounds are the free space), obstacles."""

    bounds: ConvexPolygon
    cells: list = field(default_factory=list)
    discs: list = field(default_factory=list)
    polygons: list = field(default_factory=list)

    @property
    def free_cells(self):
        return self.cells if self.cells else [self.bounds]

    def clearance(self, q, robot_radius=0.0):
        """Per-robot clearance (N,): > 0 when the robot's disc is inside a cell and clear of every
        obstacle (exact distances to discs and polygons). Conservative in one way: a robot counts
        as inside the corridor only if its disc is inside one cell as a whole."""
        q = np.asarray(q, dtype=float)
        inside = np.max(np.column_stack([c.signed_clearance(q) for c in self.free_cells]), axis=1)
        inside = np.minimum(inside, self.bounds.signed_clearance(q))
        obs = [o.outside_distance(q) for o in (*self.discs, *self.polygons)]
        if obs:
            inside = np.minimum(inside, np.min(np.column_stack(obs), axis=1))
        return inside - robot_radius
