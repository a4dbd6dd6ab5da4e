"""The set that holds every robot, as the planner writes it (docs/design.md sec. 5-6).

Under the decoupled law the robots move by one affine map, ``q_i(t) = mu(t) + Phi(t) d_i(0)``.
Two ways to write "every robot is in a convex cell" (or "on the far side of a line") on G:

* :class:`HullEnclosure` (the default, exact): the robots' convex hull is the image of the
  hull of their start deviations, so every robot is inside a convex cell at all t of an interval
  iff the hull's vertices are, at both knots; the conditions are linear in (mu, Phi). A hull with
  more vertices than the program has slots (at most :data:`MAX_HULL_VERTICES`) is replaced by
  the polygon of its support lines in that many evenly spaced directions (one along the longest
  edge), which holds every robot (conservative; reported as ``hull_exact = False``).
* :class:`EllipseEnclosure`: the ellipse (circle, for the variance abstraction)
  ``{mu + x : x^T Sigma^{-1} x <= rho}``, with rho = rho* (invariant), N - 1 or N; its support
  function ``sqrt(rho a^T Sigma a)`` is a second-order cone in Phi.

Both give each method the same shape: rows that must be >= 0.
"""

import numpy as np

__all__ = ["HullEnclosure", "EllipseEnclosure", "hull_of", "MAX_HULL_VERTICES"]

#: Largest hull used as is; above, an outer polygon with this many vertices.
MAX_HULL_VERTICES = 32


def hull_of(dev, max_vertices=MAX_HULL_VERTICES):
    """Vertices (H <= max_vertices, 2) of a convex polygon holding every row of ``dev``, and
    whether it is the exact hull.

    A hull with more vertices is replaced by the polygon of its support lines in ``max_vertices``
    evenly spaced directions, one of them along the longest edge (each line has every robot on one
    side, so their polygon holds every robot).
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        verts = dev[ConvexHull(dev).vertices]
    except (QhullError, ValueError):
        # collinear robots (allowed by the variance abstraction): the hull is a segment
        centred = dev - dev.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        proj = centred @ axis
        return dev[[int(np.argmin(proj)), int(np.argmax(proj))]], True
    if len(verts) <= max_vertices:
        return verts, True
    return _outer_polygon(verts, max_vertices), False


def _outer_polygon(verts, count):
    """The polygon of the convex polygon's support lines in ``count`` evenly spaced directions,
    turned so that one of them is the longest edge's normal (exact along that edge and, for a
    near-rectangle with count divisible by 4, along all four sides)."""
    edges = np.roll(verts, -1, axis=0) - verts
    k = int(np.argmax(np.einsum("ij,ij->i", edges, edges)))
    base = np.arctan2(-edges[k, 0], edges[k, 1])
    ang = base + 2 * np.pi * np.arange(count) / count
    n = np.column_stack([np.cos(ang), np.sin(ang)])
    c = np.max(n @ verts.T, axis=1)
    nxt = np.roll(np.arange(count), -1)
    return np.array([np.linalg.solve(np.vstack([n[i], n[nxt[i]]]), [c[i], c[nxt[i]]]) for i in range(count)])


class HullEnclosure:
    """The robots' convex hull (exact): its vertices move with the affine map."""

    name = "hull"

    def __init__(self, slots):
        self.slots = int(slots)

    def declare(self, nlp):
        self.V = nlp.param("hull", 2, self.slots)

    def values(self, start):
        """Hull vertices padded with the mean (a point inside the hull: its rows never bind)."""
        V = np.zeros((2, self.slots))
        V[:, :len(start.hull)] = start.hull.T
        return {"hull": V}

    def points(self, ocp, k):
        import casadi as ca

        return ca.repmat(ocp.MU[:, k], 1, self.slots) + ocp.Phis[k] @ self.V

    def inside(self, ocp, k, A, b, margin):
        """``b - A x - margin`` for every hull vertex x at knot k (len(b) * slots rows)."""
        import casadi as ca

        return ca.vec(ca.repmat(ca.DM(b), 1, self.slots) - ca.DM(A) @ self.points(ocp, k)) - margin

    def reach(self, ocp, k, n):
        """``n . x`` for every hull vertex (the set's extent along the direction n)."""
        return (n.T @ self.points(ocp, k)).T

    def speed(self, ocp, j, limit):
        """``limit^2 - |v|^2`` for every hull vertex's (constant) velocity v times h on interval j."""
        import casadi as ca

        step = ca.repmat(ocp.MU[:, j + 1] - ocp.MU[:, j], 1, self.slots) + (ocp.Phis[j + 1] - ocp.Phis[j]) @ self.V
        return limit**2 - ca.sum1(step**2).T

    def numeric_points(self, mu, Phi, start):
        return mu + start.hull @ Phi.T


class EllipseEnclosure:
    """The ellipse (circle) of scale rho about the group's (mu, Sigma)."""

    def __init__(self, name, abstraction):
        self.name = name
        self.slots = 0
        self.abstraction = abstraction

    def declare(self, nlp):
        self.rho = nlp.param("rho", 1)

    def values(self, start):
        return {"rho": start.rho}

    def _support(self, ocp, k, A_cols):
        import casadi as ca

        return ca.sqrt(self.rho) * self.abstraction.support_expr(ocp.Phis[k], ocp.F0, A_cols)

    def inside(self, ocp, k, A, b, margin):
        import casadi as ca

        A = np.asarray(A, float)
        return ca.DM(b) - ca.DM(A) @ ocp.MU[:, k] - self._support(ocp, k, ca.DM(A.T)) - margin

    def reach(self, ocp, k, n):
        return n.T @ ocp.MU[:, k] + self._support(ocp, k, n)

    def speed(self, ocp, j, limit):
        import casadi as ca

        dmu = ocp.MU[:, j + 1] - ocp.MU[:, j]
        dF = (ocp.Phis[j + 1] - ocp.Phis[j]) @ ocp.F0
        return limit - ca.sqrt(ca.sumsqr(dmu) + 1e-16) - ca.sqrt(self.rho) * ca.sqrt(ca.sumsqr(dF) + 1e-16)

    def numeric_points(self, mu, Phi, start):
        """Points on the ellipse's outline (for checks and figures)."""
        ab = self.abstraction
        S = ab.moved_spread(ab.spread_of(start.Sigma0), Phi)
        return ab.outline(mu, S, start.rho, 361)[:-1]
