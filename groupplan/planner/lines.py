"""Separating lines between the group and the obstacles, held for the nearest few (docs/design.md sec. 6).

Every robot clears an obstacle over an interval iff a line separates the obstacle from the
group's set at both knots (both are convex, and every robot moves on a segment between them).
The program holds ``slots`` lines per interval, each with its normal, offset and, as parameters,
the obstacle it separates; after every solve every (obstacle, interval) is checked through a
lower bound on the distance between the obstacle and the group's set over the interval (support
functions in many directions), and each interval's lines go to its nearest obstacles. A plan in
which every obstacle that holds no line is farther than the margin has a separating line for
every obstacle, so it keeps every robot clear of every obstacle at every t and is a local
optimum of the program with a line for every (obstacle, interval).
"""

import numpy as np

__all__ = ["ObstacleLines", "LINE_SLOTS", "DIRECTIONS"]

#: Lines an interval holds to begin with (grown, with a rebuild, when more obstacles press at once).
LINE_SLOTS = 2
#: Directions of the support functions in the distance's lower bound (one every half degree).
DIRECTIONS = 720


class ObstacleLines:
    """The obstacles as the program's line slots see them, and which obstacle each slot holds.

    Parameters
    ----------
    obstacles : sequence of Disc / ConvexPolygon
    K : int
        Intervals.
    slots : int, optional
        Lines per interval (default :data:`LINE_SLOTS`; at most the number of obstacles).
    """

    def __init__(self, obstacles, K, slots=None):
        from ..geometry import Disc

        self.obstacles, self.K = list(obstacles), K
        self.slots = min(int(LINE_SLOTS if slots is None else slots), len(self.obstacles))
        shapes = [(o.centre[None], o.radius) if isinstance(o, Disc) else (o.vertices, 0.0) for o in self.obstacles]
        P = max((len(v) for v, _ in shapes), default=1)
        # a disc is its centre and radius; a polygon its vertices (padded by repeating the first)
        self.vertices = np.array([np.vstack([v, np.repeat(v[:1], P - len(v), axis=0)]) for v, _ in shapes]).reshape(-1, P, 2)
        self.radius = np.array([r for _, r in shapes], dtype=float)
        ang = 2 * np.pi * np.arange(DIRECTIONS) / DIRECTIONS
        self.U = np.column_stack([np.cos(ang), np.sin(ang)])
        # the near side of each obstacle along each direction: min over it of u . y
        self.near = (self.vertices @ self.U.T).min(axis=1) - self.radius[:, None]  # (O, D)
        self.assign = None

    def declare(self, ocp, nlp):
        """Variables (normal, offset per slot and interval), parameters (the slots' obstacles)
        and rows: ``|n| <= 1``, the group's set on the near side at both knots, the obstacle on
        the far side. A normal shorter than 1 only widens the gap (``margin / |n|``) and a disc's
        row ``n . c - R >= beta`` implies ``n . c - R |n| >= beta``: the plans are those of unit
        normals, with no trigonometry in the rows."""
        import casadi as ca

        L, K, P = self.slots, self.K, self.vertices.shape[1]
        if not L:
            return
        self.V = nlp.param("line_vertices", 2, P * L * K)
        self.R = nlp.param("line_radius", L, K)
        nx, ny = nlp.var("normal_x", L, K), nlp.var("normal_y", L, K)
        beta = nlp.var("beta", L, K, unit=ocp.unit)
        for l in range(L):
            for j in range(K):
                n, b = ca.vertcat(nx[l, j], ny[l, j]), beta[l, j]
                nlp.geq(1 - ca.sumsqr(n), "separating-line normals", (("line", l, j), j))
                for k in (j, j + 1):
                    where = (("group side", l, j), k)
                    nlp.geq(ocp.enclosure.beyond(ocp, k, n, b, ocp._margin(k)), "obstacles", where, unit=ocp.unit)
                V = self.V[:, (l * K + j) * P:(l * K + j + 1) * P]
                nlp.geq((n.T @ V).T - self.R[l, j] - b, "obstacles", (("obstacle side", l, j), j), unit=ocp.unit)

    def values(self):
        """The ``line_vertices`` / ``line_radius`` parameters of the current assignment."""
        a = self.assign
        return {"line_vertices": self.vertices[a].reshape(-1, 2).T, "line_radius": self.radius[a]}

    def label(self, where):
        """``"disc_1 (group side)"`` for a row's ``(side, slot, interval)`` tag."""
        side, l, j = where
        return f"{self.obstacles[self.assign[l, j]].name} ({side})"

    def gaps(self, support):
        """A lower bound on the distance between each obstacle and the group's set over each
        interval, (O, K), and per (obstacle, interval) the direction that attains it (O, K, 2)
        and the offset midway (O, K): a separating line to start from. ``support`` (K + 1, D)
        is the group's support function at the knots along :attr:`U`. The bound is the best
        gap over the sampled directions, below the true distance by at most the sets' size
        times the half-spacing of the directions; negative where they may meet."""
        reach = np.maximum(support[:-1], support[1:])  # the set over the interval: both knots' hull
        gap = self.near[:, None, :] - reach[None]  # (O, K, D)
        best = np.argmax(gap, axis=2)
        value = np.take_along_axis(gap, best[..., None], axis=2)[..., 0]
        near = np.take_along_axis(np.broadcast_to(self.near[:, None, :], gap.shape), best[..., None], axis=2)[..., 0]
        return value, self.U[best], near - 0.5 * value

    def choose(self, gap):
        """Each interval's lines for its nearest obstacles (by the lower bound); returns the
        mask (slots, K) of lines whose obstacle changed."""
        new = np.sort(np.argsort(gap, axis=0, kind="stable")[:self.slots], axis=0)
        changed = np.ones(new.shape, bool) if self.assign is None else new != self.assign
        self.assign = new
        return changed

    def unheld(self, gap):
        """The lower bound of every (obstacle, interval) that holds no line (inf where held)."""
        free = gap.copy()
        np.put_along_axis(free, self.assign, np.inf, axis=0)
        return free
