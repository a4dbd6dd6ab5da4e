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

__all__ = ["HullEnclosure", "EllipseEnclosure", "hull_of", "MAX_HULL_VERTICES", "VERTEX_SLOTS"]

#: Largest hull used as is; above, an outer polygon with this many vertices.
MAX_HULL_VERTICES = 32
#: Hull vertices the program holds per cell or region face; the others are checked after each
#: solve and swapped in when they bind.
VERTEX_SLOTS = 3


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


def _hull_inside(P, mu, W, A, b, margin, width):
    import casadi as ca

    U = P.T @ ca.DM(A.T)  # (2, faces): a_i . Phi_k w = (Phi_k^T a_i) . w
    const = ca.DM(b) - ca.DM(A) @ mu - margin
    rep = np.repeat(np.arange(len(b)), width).tolist()
    return const[rep] - ca.sum1(U[:, rep] * W).T


def _traced(owner, key, rows, *shapes):
    """``rows`` (a builder of one knot's rows from symbols of ``shapes``) traced once into a
    CasADi Function, cached on ``owner`` under ``key``: a knot's rows are then one call, not one
    per operation (calling it on the knot's expressions gives the same expressions)."""
    import casadi as ca

    cache = owner.__dict__.setdefault("_traced_rows", {})
    if key not in cache:
        syms = [ca.SX.sym(f"a{i}", *shape) for i, shape in enumerate(shapes)]
        cache[key] = ca.Function("rows", syms, [rows(*syms)])
    return cache[key]


class HullEnclosure:
    """The robots' convex hull (exact): its vertices move with the affine map.

    Each cell or region face at a knot, "every hull vertex on the inner side", is one *group* of
    rows. The program holds only ``width`` vertices of each group, as parameters
    (``hull_slots``); the full rows, one per vertex, are evaluated after each solve
    (:meth:`full_rows`), and :meth:`slot_values` puts each group's most binding vertices into its
    slots. A local optimum of the relaxation that meets every full row is a local optimum of the
    full program, at a fraction of the rows: a face is met first by one vertex, or two along a
    parallel edge. The group side of an obstacle's separating line and the speed limit hold every
    vertex: there the line's turn, or the group's turn and stretch, let a program that held a few
    vertices push the others across (measured: the rounds did not converge).
    """

    name = "hull"
    #: Power of length of :meth:`speed`'s rows (squared steps).
    speed_power = 2

    def __init__(self, slots, width=VERTEX_SLOTS):
        self.slots = int(slots)
        self.width = min(int(width), self.slots)

    def declare(self, nlp):
        self.V = nlp.param("hull", 2, self.slots)
        self._syms, self._faces, self._tags = [], [], []
        self._pick = None

    def finish(self, nlp):
        """Declare the vertex slots of every group (after every row is built)."""
        import casadi as ca

        self.groups = len(self._tags)
        if self.groups:
            nlp.param_of("hull_slots", ca.vertcat(*[ca.vec(W) for W in self._syms]))
        faces = self._faces
        self._face_k = np.array([f[0] for f in faces], dtype=int)
        self._face_a = np.array([f[1] for f in faces], dtype=float).reshape(-1, 2)
        self._face_c = np.array([f[2] - f[3] for f in faces], dtype=float)

    def _slots(self, groups, tag):
        import casadi as ca

        W = ca.SX.sym(f"hull_slots_{len(self._syms)}", 2, groups * self.width)
        self._syms.append(W)
        self._tags.extend([tag] * groups)
        return W

    def values(self, start):
        """Hull vertices padded with the mean (a point inside the hull: its rows never bind)."""
        V = np.zeros((2, self.slots))
        V[:, :len(start.hull)] = start.hull.T
        return {"hull": V}

    def full_rows(self, mu, Phi, hull):
        """Every group's row at every hull vertex, (groups, slots), for the motion (mu (K + 1, 2),
        Phi (K + 1, 2, 2)) and the hull (2, slots): what the program holds in part."""
        k = self._face_k
        pts = mu[k][:, None, :] + np.einsum("gij,jh->ghi", Phi[k], hull)
        return self._face_c[:, None] - np.einsum("gi,ghi->gh", self._face_a, pts)

    def slot_values(self, full, hull, band=None):
        """Each group's ``width`` slots, flat as the ``hull_slots`` parameter; ``full`` (groups,
        slots) are the full rows, ``hull`` (2, slots). The most binding vertices (smallest rows);
        with ``band``, the vertices held now whose rows are within it stay first, then the
        violated ones, then the others by their rows (an active-set update: a swap that dropped a
        binding vertex would let the next solve cross it again)."""
        if band is None or self._pick is None:
            pick = np.argsort(full, axis=1, kind="stable")[:, :self.width]
        else:
            held = np.zeros(full.shape, dtype=bool)
            np.put_along_axis(held, self._pick, True, axis=1)
            rank = np.where(held & (full <= band), 0, np.where(full < 0, 1, 2))
            pick = np.lexsort((full, rank), axis=-1)[:, :self.width]
        self._pick = pick
        return hull.T[pick].ravel()

    def margins(self, full):
        """``{family: (values, wheres)}`` of the full rows (groups, slots): each group's least row."""
        out = {}
        for value, (family, where) in zip(full.min(axis=1).tolist(), self._tags):
            v, w = out.setdefault(family, ([], []))
            v.append(value)
            w.append(where)
        return {k: (np.asarray(v), w) for k, (v, w) in out.items()}

    def inside(self, ocp, k, A, b, margin, tag):
        """``b_i - a_i . x - margin`` at knot k for the slotted hull vertices x of every face i
        (a group per face, ``width`` rows each)."""
        A, b = np.asarray(A, float), np.asarray(b, float)
        W = self._slots(len(b), tag)
        self._faces.extend((k, A[i], float(b[i]), float(margin)) for i in range(len(b)))
        return _traced(self, ("inside", A.tobytes(), b.tobytes(), float(margin), self.width), lambda P, mu, W: (
            _hull_inside(P, mu, W, A, b, margin, self.width)), (2, 2), (2, 1), W.shape)(ocp.Phis[k], ocp.MU[:, k], W)

    def beyond(self, ocp, k, n, beta, margin):
        """``beta - n . x - margin`` for every hull vertex x at knot k: the set on the near side
        of the line ``n . x = beta``. Every vertex is held: the line turns freely, so a program
        that held a few would turn it until the others cross (measured: the rounds did not
        converge, even keeping the binding vertices held)."""
        import casadi as ca

        pts = ca.repmat(ocp.MU[:, k], 1, self.slots) + ocp.Phis[k] @ self.V
        return beta - (n.T @ pts).T - margin

    def speed(self, ocp, j, limit_factor):
        """``(limit_factor h)^2 - |v|^2`` for every hull vertex's (constant) velocity v times h on
        interval j. Every vertex is held: the fastest one moves as the group turns and stretches,
        and a program that held a few made the others faster (measured: the rounds did not
        converge on a re-plan that ran at the speed limit)."""
        import casadi as ca

        step = ca.repmat(ocp.MU[:, j + 1] - ocp.MU[:, j], 1, self.slots) + (ocp.Phis[j + 1] - ocp.Phis[j]) @ self.V
        return (limit_factor * ocp.h) ** 2 - ca.sum1(step**2).T

    def numeric_points(self, mu, Phi, start):
        return mu + start.hull @ Phi.T

    def support(self, mu, Phi, start, U):
        """The set's support function (K, D) at knots mu (K, 2), Phi (K, 2, 2) along U (D, 2)."""
        pts = mu[:, None, :] + np.einsum("kij,hj->khi", Phi, start.hull)
        return np.einsum("khi,di->khd", pts, U).max(axis=1)


class EllipseEnclosure:
    """The ellipse (circle) of scale rho about the group's (mu, Sigma)."""

    #: Power of length of :meth:`speed`'s rows (a step).
    speed_power = 1

    def __init__(self, name, abstraction):
        self.name = name
        self.slots = 0
        self.abstraction = abstraction

    def declare(self, nlp):
        self.rho = nlp.param("rho", 1)

    def finish(self, nlp):
        self.groups = 0

    def values(self, start):
        return {"rho": start.rho}

    def _support(self, ocp, k, A_cols):
        import casadi as ca

        return ca.sqrt(self.rho) * self.abstraction.support_expr(ocp.Phis[k], ocp.F0, A_cols)

    def inside(self, ocp, k, A, b, margin, tag):
        import casadi as ca

        A, b = np.asarray(A, float), np.asarray(b, float)
        ab = self.abstraction

        def rows(P, mu, F0, rho):
            return ca.DM(b) - ca.DM(A) @ mu - ca.sqrt(rho) * ab.support_expr(P, F0, ca.DM(A.T)) - margin

        fn = _traced(self, ("inside", A.tobytes(), b.tobytes(), float(margin)), rows, (2, 2), (2, 1), (2, 2), (1, 1))
        return fn(ocp.Phis[k], ocp.MU[:, k], ocp.F0, self.rho)

    def beyond(self, ocp, k, n, beta, margin):
        return beta - n.T @ ocp.MU[:, k] - self._support(ocp, k, n) - margin

    def speed(self, ocp, j, limit_factor):
        import casadi as ca

        limit = limit_factor * ocp.h
        dmu = ocp.MU[:, j + 1] - ocp.MU[:, j]
        dF = (ocp.Phis[j + 1] - ocp.Phis[j]) @ ocp.F0
        return limit - ca.sqrt(ca.sumsqr(dmu) + 1e-16) - ca.sqrt(self.rho) * ca.sqrt(ca.sumsqr(dF) + 1e-16)

    def support(self, mu, Phi, start, U):
        """The set's support function (K, D) at knots mu (K, 2), Phi (K, 2, 2) along U (D, 2)."""
        return mu @ U.T + np.sqrt(start.rho) * self.abstraction.support_values(Phi, start.F0, U)

    def numeric_points(self, mu, Phi, start):
        """Points on the ellipse's outline (for checks and figures)."""
        ab = self.abstraction
        S = ab.moved_spread(ab.spread_of(start.Sigma0), Phi)
        return ab.outline(mu, S, start.rho, 361)[:-1]
