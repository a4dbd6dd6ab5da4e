"""Monitors of a closed-loop run: checked at every integration step, over the robots present.

Each monitor keeps its worst value, when it happened, and how many robots (or pairs) broke its
bound, so that a run can say which promise broke, for how many, by how much and when
(:func:`groupplan.tracking.promises`).
"""

import numpy as np

__all__ = ["Monitor", "Containment", "Clearance", "Separation", "Grouping", "Degeneracy", "diameter",
           "segments_outside", "pairs_between"]


def segments_outside(workspace, p0, p1, radius, limit):
    """Robots moving straight from p0 to p1 (R, 2) whose disc leaves the free space on the way
    (:meth:`Workspace.segments_clearance`, exact). Returns ``(rows, depth, k, point)``: the rows
    that leave it, the worst clearance sampled along their segments (65 samples; at most
    ``2 limit``: the exact test is the verdict, the samples only say how deep), the row it belongs
    to and where; or None when every segment stays inside."""
    gap, obstacle = workspace.segments_clearance(p0, p1, radius)
    rows = np.flatnonzero((gap > 0) | (obstacle < limit))
    if not rows.size:
        return None
    s = np.linspace(0.0, 1.0, 65)[:, None, None]
    pts = (1 - s) * p0[rows][None] + s * p1[rows][None]  # (65, R, 2)
    depth = workspace.clearance(pts.reshape(-1, 2), radius).reshape(65, -1)
    k = np.unravel_index(int(np.argmin(depth)), depth.shape)
    return rows, min(float(depth[k]), 2 * limit), int(rows[k[1]]), pts[k[0], k[1]]


def pairs_between(p0, p1, reach, tree=None):
    """The closest approach of any two robots moving straight from p0 to p1 (R, 2) at once
    (their difference moves straight too, so its smallest length is a convex quadratic's
    minimum, exact): among the pairs within ``reach`` plus the farthest two steps at p1 (no other
    pair can come within ``reach``). ``tree``: a k-d tree of p1 already built. Returns
    ``(distance, i, j, s)`` or None without such pairs."""
    from scipy.spatial import cKDTree

    from ..pairs import interval_minimum

    step = float(np.sqrt(np.max(np.einsum("ij,ij->i", p1 - p0, p1 - p0)))) if len(p0) else 0.0
    pairs = (tree if tree is not None else cKDTree(p1)).query_pairs(reach + 2 * step, output_type="ndarray")
    if not len(pairs):
        return None
    m, s = interval_minimum(p0[pairs[:, 0]] - p0[pairs[:, 1]], p1[pairs[:, 0]] - p1[pairs[:, 1]])
    k = int(np.argmin(m))
    return float(m[k]), int(pairs[k, 0]), int(pairs[k, 1]), float(s[k])


class Monitor:
    """Base: ``monitor(t, q, ids)`` records one value; ``worst``, ``t_worst``, ``count`` summarise."""

    name = "monitor"
    #: A value below this breaks the monitor's promise.
    limit = 0.0

    def __init__(self):
        self.worst, self.t_worst, self.where = np.inf, np.nan, ""
        self.worst_exact = True  # False: ``worst`` is a lower bound of the true worst value
        self.values = []

    def moved(self, displacement):
        """Told after every integration step how far the farthest-moving robot went (a monitor
        may use it to avoid recomputing what cannot have changed)."""

    def _note(self, t, value, where="", exact=True):
        self.values.append(value)
        if value < self.worst:
            self.worst, self.t_worst, self.where, self.worst_exact = float(value), float(t), where, bool(exact)

    def summary(self):
        return {"worst": self.worst, "t": self.t_worst, "count": int(self.count), "where": self.where,
                "limit": self.limit, "exact": self.worst_exact}


class Containment(Monitor):
    """Relative margin ``1 - sqrt(max_i m_i / rho)`` of the worst robot inside the enclosing set
    (ellipse or circle of scale rho about the robots' own moments); robots ever outside it.

    The promise is broken below ``-tolerance`` (rounding of the moments)."""

    name = "containment"

    def __init__(self, abstraction, rho, n_robots, tolerance=1e-9):
        super().__init__()
        self.abstraction, self.rho = abstraction, float(rho)
        self.limit = -tolerance
        self.outside = np.zeros(n_robots, bool)

    @property
    def count(self):
        return int(self.outside.sum())

    def measure(self, t, q, ids, mu, Sigma):
        m = self.abstraction.normalised_spread(q, mu, Sigma)
        worst = int(np.argmax(m))
        value = 1.0 - np.sqrt(m[worst] / self.rho)
        if m[worst] > self.bound:  # only then find who is outside
            bad = m > self.bound
            self.outside[ids[bad] if ids is not None else bad] = True
        self._note(t, value, f"robot {int(ids[worst]) if ids is not None else worst}")
        return value

    @property
    def bound(self):
        """The normalised spread above which a robot counts as outside."""
        return self.rho * (1 - 2 * self.limit)

    def record(self, t, worst, robot):
        """The margin from a measurement made elsewhere (the compiled step, which marks the robots
        outside in :attr:`outside` itself): the largest normalised spread and its robot."""
        value = 1.0 - np.sqrt(worst / self.rho)
        self._note(t, value, f"robot {robot}")
        return value

class Clearance(Monitor):
    """Every robot's clearance from the free space's boundary (exact distances); robots ever
    outside. The promise is broken below ``-tolerance`` (1e-9 of the workspace's size).

    Incremental and exact where it matters: a robot's clearance changes by at most how far it
    moved (the distance to a boundary is 1-Lipschitz). After an exact evaluation of every robot,
    only those within ``1.5 band`` of the boundary (``band`` = 2 % of the workspace's size) are
    evaluated again each step; every other robot's clearance is at least its value then minus
    the farthest any robot has moved since, which stays above ``band`` until everyone is
    evaluated again (once the accumulated displacement reaches half the band). The worst value
    is therefore exact whenever it is below the band (a lower bound above it), and no robot can
    leave the free space unseen.
    """

    name = "free space"

    def __init__(self, workspace, robot_radius, n_robots):
        super().__init__()
        self.workspace, self.radius = workspace, float(robot_radius)
        self.limit = -workspace.tolerance
        self.outside = np.zeros(n_robots, bool)
        self.band = 0.02 * workspace.extent
        self._near, self._rest, self._n, self._since = None, np.inf, -1, 0.0
        self._prev, self._prev_c = None, None  # the last step's positions and clearances (inf: not evaluated)

    @property
    def count(self):
        return int(self.outside.sum())

    def moved(self, displacement):
        self._since += float(displacement)

    def __call__(self, t, q, ids):
        exact = True
        if ids is not None or self._near is None or self._n != q.shape[0] or self._since >= 0.5 * self.band:
            c = self.workspace.clearance(q, self.radius)  # every robot, exactly
            at = int(np.argmin(c))
            worst = float(c[at])
            if ids is None:  # remember who is near the boundary, and how far the others are
                near = c < 1.5 * self.band
                self._near, self._n, self._since = np.flatnonzero(near), q.shape[0], 0.0
                far = np.flatnonzero(~near)
                self._rest_at = int(far[np.argmin(c[far])]) if far.size else -1
                self._rest = float(c[self._rest_at]) if far.size else np.inf
            bad = np.flatnonzero(c < self.limit)
            evaluated = np.arange(q.shape[0])
        else:
            c = self.workspace.clearance(q[self._near], self.radius)
            evaluated = self._near
            k = int(np.argmin(c)) if c.size else -1
            worst = float(c[k]) if c.size else np.inf
            at = int(self._near[k]) if c.size else -1
            if self._rest - self._since < worst:  # a lower bound (> band) for the robots not near
                worst, at, exact = self._rest - self._since, self._rest_at, False
            bad = self._near[c < self.limit]
        if bad.size:
            self.outside[ids[bad] if ids is not None else bad] = True
        where = f"robot {int(ids[at]) if ids is not None else at} at {np.round(q[at], 4).tolist()}"
        cut = self._between(q, ids, c, evaluated)
        if cut is not None and cut[0] < worst:
            (worst, where), exact = cut, True
        self._note(t, worst, where, exact)
        return worst

    def _between(self, q, ids, c, evaluated):
        """The straight motion since the last step (the velocity hold moves each robot on a
        segment between steps), tested exactly for the robots whose two clearances do not rule a
        cut out: along a segment of length L the clearance is at least (c0 + c1 - L) / 2 (it is
        1-Lipschitz). Robots whose segment leaves the free space are marked outside; returns the
        worst clearance sampled along those segments and where, or None. The last step is kept
        for the robots within the band only (the others are farther from the boundary than any
        step's travel); only while every robot is present (ids None): after a change of robots
        the test starts again from the next step."""
        n = q.shape[0]
        if ids is not None or self._prev is None or self._prev.shape != q.shape:
            self._prev, self._prev_c, self._rows = None, None, None
            if ids is not None:
                return None
            self._prev, self._prev_c, self._rows = np.empty_like(q), np.full(n, np.inf), np.zeros(0, int)
        out = None
        before = self._prev_c[evaluated]
        known = np.isfinite(before)
        if known.any():
            e, c0, c1 = evaluated[known], before[known], c[known]
            step = np.linalg.norm(q[e] - self._prev[e], axis=1)
            # inside at both steps, and not ruled out between them (a robot outside at a step is
            # seen there already)
            suspect = e[((c0 + c1 - step) / 2 < self.limit) & (c0 >= self.limit) & (c1 >= self.limit)]
            if suspect.size:
                cut = segments_outside(self.workspace, self._prev[suspect], q[suspect], self.radius, self.limit)
                if cut is not None:
                    rows, depth, k, point = cut
                    self.outside[suspect[rows]] = True
                    out = (depth, f"robot {int(suspect[k])} at {np.round(point, 4).tolist()} (between two steps)")
        self._prev_c[self._rows] = np.inf
        near = c < self.band
        self._rows = evaluated[near]
        self._prev[self._rows] = q[self._rows]
        self._prev_c[self._rows] = c[near]
        return out


class Separation(Monitor):
    """The closest pair of robots (a k-d tree each step, and each pair's straight way since the
    last step: :func:`pairs_between`); pairs ever closer than the separation. Reported as
    distance minus separation (> 0 kept)."""

    name = "separation"

    def __init__(self, separation, tolerance):
        super().__init__()
        self.separation = float(separation)
        self.limit = -tolerance
        self.pairs = set()
        self._prev = None

    @property
    def count(self):
        return len(self.pairs)

    def __call__(self, t, q, ids):
        from scipy.spatial import cKDTree

        tree = cKDTree(q)
        dist, idx = tree.query(q, k=2)
        i = int(np.argmin(dist[:, 1]))
        value = float(dist[i, 1]) - self.separation
        if value < self.limit:
            for a, b in tree.query_pairs(self.separation + self.limit, output_type="ndarray").tolist()[:10_000]:
                ga, gb = (int(ids[a]), int(ids[b])) if ids is not None else (a, b)
                self.pairs.add((min(ga, gb), max(ga, gb)))
        j = int(idx[i, 1])
        ga, gb = (int(ids[i]), int(ids[j])) if ids is not None else (i, j)
        where = f"robots {min(ga, gb)} and {max(ga, gb)}, {dist[i, 1]:.6g} apart"
        # between the steps each robot moves straight (the velocity hold): a pair can pass closer
        # than at either step (only while every robot is present: ids None, the same rows)
        if ids is None and self._prev is not None and self._prev.shape == q.shape:
            close = pairs_between(self._prev, q, float(dist[i, 1]), tree)
            if close is not None and close[0] - self.separation < value:
                d, a, b, _ = close
                value = d - self.separation
                where = f"robots {min(a, b)} and {max(a, b)}, {d:.6g} apart (between two steps)"
                if value < self.limit:
                    self.pairs.add((min(a, b), max(a, b)))
        self._prev = q.copy() if ids is None else None
        self._note(t, value, where)
        return value


def diameter(q):
    """The largest distance between two of the robots q (N, d): over their convex hull's vertices
    (O(N log N), no N x N matrix)."""
    from scipy.spatial import ConvexHull, QhullError
    from scipy.spatial.distance import pdist

    if len(q) < 2:
        return 0.0
    try:
        q = q[ConvexHull(q).vertices]
    except (QhullError, ValueError):  # on one line (or two robots): the farthest pair is among its extremes
        q = q[[int(np.argmin(q[:, 0])), int(np.argmax(q[:, 0])), int(np.argmin(q[:, 1])), int(np.argmax(q[:, 1]))]]
    return float(pdist(q).max())


class _Bound(Monitor):
    """A monitor of one bound ``value`` on the group, broken by more than 1e-6 of it relative;
    its count is the steps at which it was broken."""

    def __init__(self, value):
        super().__init__()
        self.limit = -1e-6 * float(value)
        self.steps_broken = 0

    @property
    def count(self):
        return self.steps_broken


class Grouping(_Bound):
    """The widest pair of robots (every robot, every step); the promise that every pair stays
    within ``grouping`` is broken above it by more than 1e-6 relative. Reported as grouping minus
    the widest distance (> 0 kept)."""

    name = "grouping"

    def __init__(self, grouping):
        super().__init__(grouping)
        self.grouping = float(grouping)

    def __call__(self, t, q, ids):
        value = self.grouping - diameter(q)
        self.steps_broken += value < self.limit
        self._note(t, value, f"widest pair {self.grouping - value:.6g} apart")
        return value


class Degeneracy(_Bound):
    """The smallest eigenvalue of the robots' covariance (every step, the robots present); the
    promise that it stays at or above ``floor`` (the mission's min_eigenvalue) is broken below it
    by more than 1e-6 relative. Reported as lambda_min minus the floor (> 0 kept)."""

    name = "degeneracy"

    def __init__(self, floor):
        super().__init__(floor)
        self.floor = float(floor)

    def __call__(self, t, q, ids):
        if len(q) < 2:
            value = -self.floor  # no spread left to measure
        else:
            d = q - q.mean(axis=0)
            s11, s22, s12 = (np.einsum("i,i->", d[:, a], d[:, b]) / len(q) for a, b in ((0, 0), (1, 1), (0, 1)))
            value = 0.5 * (s11 + s22) - float(np.hypot(0.5 * (s11 - s22), s12)) - self.floor
        self.steps_broken += value < self.limit
        self._note(t, value, f"lambda_min(Sigma) {value + self.floor:.6g}")
        return value
