"""Infeasibility that can be decided, and named, before IPOPT runs.

Every refusal here is a proof, not a guess: it uses only conditions that every plan of the
planner's form must meet (docs/design.md sec. 6):

* at t = 0 the start set (hull or ellipse) lies in one cell of the corridor;
* the robots' closest pair at t = 0 already meets the separation, the farthest the grouping;
* a target or waypoint with a full group state fixes the formation up to a rotation: the robots'
  final map is ``Phi = Sigma_T^{1/2} R Sigma_0^{-1/2}`` with R a rotation (a product of symmetric
  positive definite step maps has a positive determinant), or ``phi I`` for the variance
  abstraction. If no orientation puts that formation inside some free cell and clear of every
  obstacle (each by a separating line, as the planner requires), the target is refused. The
  orientations are searched on a grid, and a violation counts only when it exceeds what the grid
  spacing could hide (the vertices move at most L * spacing / 2 between grid points).
"""

import math

import numpy as np

from ..errors import InfeasibleProblemError

__all__ = ["start_cell", "check_pairs", "check_states", "fitting_cells", "region_room", "ANGLES"]

#: Orientations searched for a target formation.
ANGLES = 180


def _edge_distances(points, polys):
    """Smallest distance from points (C, m, 2) to the edges of polygons (C, n, 2), for each of
    the C pairs (every point against every edge in one pass)."""
    w = np.roll(polys, -1, axis=1) - polys  # (C, n, 2)
    rel = points[:, :, None, :] - polys[:, None]  # (C, m, n, 2)
    ww = np.einsum("cnj,cnj->cn", w, w)[:, None]
    s = np.clip(np.einsum("cmnj,cnj->cmn", rel, w) / np.where(ww > 0, ww, 1.0), 0.0, 1.0) * (ww > 0)
    d = rel - s[..., None] * w[:, None]
    return np.sqrt(np.einsum("cmnj,cmnj->cmn", d, d).min(axis=(1, 2)))


def _normals(polys):
    """Unit outward normals of the edges of polygons (C, n, 2) (counter-clockwise), and which
    edges have one (a repeated vertex has none)."""
    e = np.roll(polys, -1, axis=1) - polys
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    length = np.linalg.norm(n, axis=-1)
    real = length > 0
    return n / np.where(real, length, 1.0)[..., None], real


def convex_gaps(polys, obstacle):
    """Euclidean distance between each convex polygon (or segment) of ``polys`` (C, n, 2), its
    vertices in counter-clockwise order, and an obstacle (C,); <= 0 where they meet."""
    from ..geometry import Disc

    polys = np.asarray(polys, dtype=float)
    if isinstance(obstacle, Disc):
        c = obstacle.centre[None, None]
        out = _edge_distances(np.broadcast_to(c, (len(polys), 1, 2)), polys) - obstacle.radius
        if polys.shape[1] >= 3:
            n, real = _normals(polys)
            inside = np.all(~real | (n @ obstacle.centre <= np.einsum("cnj,cmj->cnm", n, polys).max(axis=2)), axis=1)
            out = np.where(inside, -obstacle.radius, out)  # the centre inside the polygon
        return out
    other = obstacle.vertices
    n, real = _normals(polys)
    own = np.einsum("cnj,cmj->cnm", n, polys).max(axis=2)  # (C, n): the polygon along its normals
    far = n @ other.T  # (C, n, k)
    gaps = [np.where(real, far.min(axis=2) - own, -np.inf).max(axis=1),  # the polygon's axes
            (other @ obstacle.A.T).min(axis=0)[None] - np.einsum("aj,cmj->cam", obstacle.A, polys).max(axis=2)]
    back = [np.where(real, np.einsum("cnj,cmj->cnm", n, polys).min(axis=2) - far.max(axis=2), -np.inf).max(axis=1),
            np.einsum("aj,cmj->cam", obstacle.A, polys).min(axis=2) - (other @ obstacle.A.T).max(axis=0)[None]]
    sat = np.maximum.reduce([gaps[0], gaps[1].max(axis=1), back[0], back[1].max(axis=1)])
    apart = sat > 0  # a separating axis (exact for convex polygons): the edge-to-vertex distance
    if not apart.any():
        return sat
    others = np.broadcast_to(other, (int(apart.sum()),) + other.shape)
    dist = np.minimum(_edge_distances(polys[apart], others), _edge_distances(others, polys[apart]))
    out = sat.copy()
    out[apart] = dist
    return out


def convex_gap(verts, obstacle):
    """Euclidean distance between the convex polygon (or segment) ``verts`` (counter-clockwise)
    and an obstacle; <= 0 when they meet."""
    return float(convex_gaps(np.asarray(verts, dtype=float)[None], obstacle)[0])


def cell_excess(verts, cell, margin):
    """How far the points reach beyond the cell shrunk by margin (<= 0: inside)."""
    return float(np.max(verts @ cell.A.T - (cell.b - margin)))


def _candidates(abstraction, start, enclosure, state):
    """Formations the robots may have at a state: [(points, lipschitz)], and the grid step."""
    mu, S = state.mu, state.spread
    if enclosure.name != "hull":  # the ellipse (circle) itself: points on its outline
        return [(abstraction.outline(mu, S, start.rho, 721)[:-1], 0.0)], 0.0
    M = abstraction.transport_map(abstraction.spread_of(start.Sigma0), S)
    if abstraction.preserves_shape:  # the final formation is fixed: no orientation to search
        return [(mu + start.hull @ M.T, 0.0)], 0.0
    from ..geodesic import spd_sqrt

    root_t = spd_sqrt(S)
    inv0 = np.linalg.inv(spd_sqrt(start.Sigma0))
    W = start.hull @ inv0.T  # Sigma0^{-1/2} v
    lip = float(np.linalg.norm(root_t, 2) * np.max(np.linalg.norm(W, axis=1)))
    out = []
    for th in np.linspace(0, 2 * np.pi, ANGLES, endpoint=False):
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        out.append((mu + W @ (root_t @ R).T, lip))
    return out, 2 * np.pi / ANGLES


def fitting_cells(mission, start, enclosure, state, what):
    """Cells in which the formation at ``state`` can lie clear of every obstacle; raises
    :class:`InfeasibleProblemError` naming ``what`` when there is none."""
    ws, r = mission.workspace, mission.robot_radius
    tol = ws.tolerance
    cands, step = _candidates(mission.abstraction, start, enclosure, state)
    cells = ws.free_cells
    best_cell = {i: np.inf for i in range(len(cells))}
    best_obs = {o.name: np.inf for o in ws.obstacles}
    ok_cells = set()
    pts_all = np.stack([pts for pts, _ in cands])  # (candidates, points, 2)
    slack = 0.5 * np.array([lip for _, lip in cands]) * step + tol

    def excess(cell):  # every candidate's cell_excess at once
        return np.max(pts_all @ cell.A.T - (cell.b - r), axis=(1, 2))

    bound_ex = excess(ws.bounds) if ws.cells else np.full(len(cands), -np.inf)
    obstacles_ok = bound_ex <= slack
    for o in ws.obstacles:
        v = r - convex_gaps(pts_all, o)
        best_obs[o.name] = float(v.min())
        obstacles_ok &= v <= slack
    for i, cell in enumerate(cells):
        ex = np.maximum(excess(cell), bound_ex)
        best_cell[i] = float(ex.min())
        if np.any((ex <= slack) & obstacles_ok):
            ok_cells.add(i)
    if ok_cells:
        return sorted(ok_cells)
    shape = ("formation (the robots' hull under every orientation the target moments allow)"
             if enclosure.name == "hull" else f"enclosing {mission.abstraction.enclosing_set_name()} "
             f"(bound {enclosure.name!r}, rho = {start.rho:.4g})")
    i = min(best_cell, key=best_cell.get)
    if best_cell[i] > 0:
        raise InfeasibleProblemError(
            f"{what}: the {shape} fits in no free cell: at best it leaves {cells[i].name} by {best_cell[i]:.4g}; "
            f"give a smaller spread or move the mean")
    name = min(best_obs, key=lambda k: -best_obs[k])
    raise InfeasibleProblemError(
        f"{what}: the {shape} cannot be clear of {name}: at its best orientation it comes "
        f"{best_obs[name]:.4g} too close (robot radius {r:g} included); move the mean or reduce the spread")


def start_excess(mission, start, enclosure, cell):
    """How far the start set leaves corridor cell ``cell`` (<= the tolerance: it holds it)."""
    pts = enclosure.numeric_points(start.mu0, np.eye(2), start)
    return cell_excess(pts, mission.workspace.free_cells[cell], mission.robot_radius)


def start_cell(mission, start, enclosure):
    """The first cell (in chain order) that holds the start set; raises naming what to do."""
    ws, r = mission.workspace, mission.robot_radius
    cells = ws.free_cells
    pts = enclosure.numeric_points(start.mu0, np.eye(2), start)
    excess = [cell_excess(pts, c, r) for c in cells]
    for i, ex in enumerate(excess):
        if ex <= ws.tolerance:
            return i
    i = int(np.argmin(excess))
    ab = mission.abstraction
    if enclosure.name == "hull":
        what, advice = "the robots' convex hull", "the robots straddle two cells: start them inside one cell"
    else:
        what = f"the initial enclosing {ab.enclosing_set_name()} (bound {enclosure.name!r}, rho = {start.rho:.4g})"
        advice = "use the exact bound (constraints.bound = 'hull') or enlarge that cell"
    raise InfeasibleProblemError(f"containment at t = 0: {what} leaves {cells[i].name} by {excess[i]:.4g}; {advice}")


def start_clear(mission, start, enclosure):
    """Every obstacle clear of the start set: the plan keeps a line between the group's set (the
    hull, or the enclosing ellipse) and each obstacle from t = 0, so an obstacle that already meets
    it (a robot stuck inside the formation, say) makes the mission infeasible. Raises naming it."""
    ws, r = mission.workspace, mission.robot_radius
    if not ws.obstacles:
        return
    pts = enclosure.numeric_points(start.mu0, np.eye(2), start)
    excess = {o.name: r - convex_gap(pts, o) for o in ws.obstacles}
    name = max(excess, key=excess.get)
    if excess[name] > ws.tolerance:
        what = ("the robots' convex hull" if enclosure.name == "hull" else
                f"the initial enclosing {mission.abstraction.enclosing_set_name()} (bound {enclosure.name!r}, "
                f"rho = {start.rho:.4g})")
        raise InfeasibleProblemError(
            f"obstacles constraint at t = 0: {name} meets {what} ({excess[name]:.4g} too close, robot radius "
            f"{r:g} included): no line separates them, as the plan needs; start the robots on one side of it")


def check_pairs(mission, start):
    """Separation and grouping at t = 0, the inscribed radius of every cell, and (variance
    abstraction) whether the formation scaled down to the separation still fits every cell."""
    c, ws, r = mission.constraints, mission.workspace, mission.robot_radius
    tol = ws.tolerance
    for cell in ws.free_cells:
        _, r_in = cell.chebyshev()
        if r_in <= r:
            raise InfeasibleProblemError(f"containment: {cell.name} has inscribed radius {r_in:.4g}, not more than "
                                         f"the robot radius {r:g}")
    if c.grouping is not None and start.l_max > c.grouping + tol:
        raise InfeasibleProblemError(f"grouping at t = 0: the farthest robots are {start.l_max:.4g} apart, more than "
                                     f"constraints.grouping = {c.grouping:g}")
    if c.separation is None:
        return
    s = c.separation
    if start.l_min < s - tol:
        raise InfeasibleProblemError(f"separation at t = 0: the closest robots are {start.l_min:.4g} apart, less "
                                     f"than constraints.separation = {s:g}")
    if mission.abstraction.preserves_shape and np.isfinite(start.l_min):
        # eq. (34) keeps the shape: distances scale with phi, so phi >= s / l_min everywhere
        phi = s / start.l_min
        pts = start.hull * phi
        for cell in ws.free_cells:
            if not _translate_fits(pts, cell, r):
                raise InfeasibleProblemError(
                    f"separation vs containment: {cell.name} cannot hold the formation at the smallest scale the "
                    f"separation allows (closest pair {start.l_min:.4g} apart must stay >= {s:g}, so every distance "
                    f"scales by at least {phi:.4g}): under eq. (34) the formation only scales; the covariance "
                    f"abstraction can reshape the group instead")


def _translate_fits(pts, cell, margin):
    """Is there a translation t with every point + t inside the cell shrunk by margin? (an LP)"""
    from scipy.optimize import linprog

    # A (p + t) <= b - margin for all p: A t <= b - margin - max_p A p
    rhs = cell.b - margin - np.max(pts @ cell.A.T, axis=0)
    res = linprog(c=[0, 0], A_ub=cell.A, b_ub=rhs, bounds=[(None, None)] * 2, method="highs")
    return res.status == 0


def region_room(mission, state):
    """Radius of the largest disc inside ``state.region`` and one free cell (the best cell; 0 when
    the region overlaps none)."""
    return max(state.region.intersection_centroid(cell)[1] for cell in mission.workspace.free_cells)


def check_states(mission, start, enclosure):
    """The target's and every waypoint's fitting cells (index lists), refusing impossible ones: a
    state whose moments fit no cell, a region no robot can be inside (every robot's centre must be
    a robot radius inside the region and inside its cell)."""
    out = {}
    for state in (mission.target, *mission.waypoints):
        if state.region is not None:
            room = region_room(mission, state)
            if room < mission.robot_radius - mission.workspace.tolerance:
                raise InfeasibleProblemError(
                    f"{state.name}.region: no free cell overlaps it with room for a robot (largest disc in an "
                    f"overlap: radius {room:.4g}; a robot needs {mission.robot_radius:g})")
        if state.spread is not None:
            _check_floor(mission, start, state)
            _check_state_pairs(mission, start, state)
            _check_state_grouping(mission, start, enclosure, state)
        if state.has_state:
            out[state.name] = fitting_cells(mission, start, enclosure, state, state.name)
    return out


def _check_state_grouping(mission, start, enclosure, state):
    """A state whose enclosing ellipse is wider than the grouping bound: the planner holds its
    diameter, ``2 sqrt(rho lambda_max(Sigma))``, under the bound at every knot, and the state's
    spread fixes it there (a rotation does not change it), so no plan can end there. (With the
    exact hull the widest pair depends on the formation's turn: left to the solve.)"""
    D = mission.constraints.grouping
    if D is None or enclosure.name == "hull":
        return
    ab = mission.abstraction
    Phi = ab.transport_map(ab.spread_of(start.Sigma0), state.spread)
    S = Phi @ np.asarray(start.Sigma0, float)[:2, :2] @ Phi.T
    width = 2.0 * math.sqrt(start.rho * float(np.linalg.eigvalsh(S)[-1]))
    if width > D * (1 - 1e-6):
        raise InfeasibleProblemError(
            f"{state.name}: constraints.grouping = {D:g} is less than the width of the group's "
            f"{enclosure.name!r} ellipse there, 2 sqrt(rho lambda_max(Sigma)) = {width:.4g} (rho = {start.rho:.4g}): "
            f"no plan can end there; raise the grouping bound, narrow the state or use bound = 'hull'")


#: Up to this many robots the pairs of a state with a given spread are checked before solving
#: (a k-d tree for each of STATE_PAIR_ANGLES orientations when no orientation keeps them apart).
STATE_PAIRS_MAX_ROBOTS = 2000
STATE_PAIR_ANGLES = 360


def _check_state_pairs(mission, start, state):
    """A state whose spread puts two robots closer than the separation in every orientation: no
    plan can reach it. The spread fixes the map up to a rotation, ``Phi = S^(1/2) R S0^(-1/2)``
    (det Phi > 0: the planned maps never flip), so the formation there is one of a circle of
    formations (R and -R give the same distances: angles in [0, pi)). Refused only on a proof:
    at each sampled angle the closest pair v, grown by how far the map can move within half the
    spacing (``|S^(1/2)| |S0^(-1/2)| delta |v|``), stays under the separation."""
    from scipy.spatial import cKDTree

    from ..geodesic import spd_sqrt

    sep, ab = mission.constraints.separation, mission.abstraction
    if sep is None or start.n > STATE_PAIRS_MAX_ROBOTS or start.n < 2:
        return
    tol = mission.workspace.tolerance
    if ab.preserves_shape:  # one scale: the closest pair scales with it
        phi = float(ab.transport_map(ab.spread_of(start.Sigma0), state.spread)[0, 0])
        if phi * start.l_min < sep - tol:
            raise InfeasibleProblemError(
                f"{state.name}: its spread scales the formation by {phi:.4g}, putting the closest robots "
                f"{phi * start.l_min:.4g} apart, less than constraints.separation = {sep:g}: no plan can end there")
        return
    A, B = spd_sqrt(np.asarray(state.spread, float)), np.linalg.inv(spd_sqrt(start.Sigma0))
    reach = float(np.linalg.norm(A, 2) * np.linalg.norm(B, 2)) * np.pi / (2 * STATE_PAIR_ANGLES)
    best = 0.0
    for theta in (np.arange(STATE_PAIR_ANGLES) + 0.5) * np.pi / STATE_PAIR_ANGLES:
        c, s_ = np.cos(theta), np.sin(theta)
        pts = start.dev @ (A @ np.array([[c, -s_], [s_, c]]) @ B).T
        dist, idx = cKDTree(pts).query(pts, k=2)
        k = int(np.argmin(dist[:, 1]))
        v = float(np.linalg.norm(start.dev[k] - start.dev[idx[k, 1]]))
        if dist[k, 1] + reach * v >= sep - tol:
            return  # this window of orientations may keep every pair apart: no proof
        best = max(best, float(dist[k, 1]))
    raise InfeasibleProblemError(
        f"{state.name}: its spread fixes the formation up to a rotation, and every rotation puts two robots closer "
        f"than constraints.separation = {sep:g} (the best of {STATE_PAIR_ANGLES} orientations keeps them "
        f"{best:.4g} apart, and the turn between orientations is bounded): no plan can end there")


def mission_floor(mission, Sigma0):
    """The mission's non-degeneracy floor (``abstraction.floor_value``) for a start of spread
    Sigma0: ``constraints.min_eigenvalue``, or the default relative to the start and to the
    spreads the mission asks for (target and waypoints)."""
    spreads = [s.spread for s in (mission.target, *mission.waypoints) if s.spread is not None]
    return mission.abstraction.floor_value(Sigma0, mission.constraints.min_eigenvalue, spreads)


def _check_floor(mission, start, state):
    """A state's spread under the non-degeneracy floor: no plan can reach it."""
    ab = mission.abstraction
    given = mission.constraints.min_eigenvalue
    floor = mission_floor(mission, start.Sigma0)
    Phi = ab.transport_map(ab.spread_of(start.Sigma0), state.spread)
    if ab.floor_margins(Phi[None], start.Sigma0, floor)[0] < 0:
        lam = ab.lambda_min(Phi @ start.Sigma0 @ Phi.T)
        if given is not None:
            what, limit = "constraints.min_eigenvalue", given
        elif ab.preserves_shape:  # the floor is on the scale phi: sigma >= floor^2 sigma0
            what, limit = "the default floor, 1e-4 of the start's variance", floor**2 * ab.lambda_min(start.Sigma0)
        else:
            what, limit = "the default floor, 1e-2 of the smallest lambda_min(Sigma) of the start and the states", floor
        raise InfeasibleProblemError(f"{state.name}: its lambda_min(Sigma) {lam:.4g} is under the floor {limit:g} "
                                     f"({what}): no plan can end there; lower the floor or widen the state")
