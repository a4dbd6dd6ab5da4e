"""Optimal trajectories g_d(t) on the group manifold (CasADi + IPOPT; DESIGN.md sec. 3-6).

Parametrisation
---------------
Under the decoupled law every robot moves by one affine map, ``q_i(t) = mu(t) + Phi(t) d_i(0)``
(DESIGN.md sec. 5). The planner's decision variables are that map at K + 1 knots: the mean
``mu_k`` and ``Phi_k`` (2 x 2, ``Phi_0 = I``; for the variance abstraction ``Phi_k = phi_k I``, a
scale), both linear in t between knots, so ``Sigma(t) = Phi(t) Sigma0 Phi(t)^T``.

The decoupled law moves the robots along exactly this path when each step map
``M_j = Phi_{j+1} Phi_j^{-1}`` is symmetric positive definite (then ``Phi' Phi^{-1}`` is symmetric
for all t in the interval, which is the law's gain A). The planner imposes it
(``Phi_j^T Phi_{j+1}`` symmetric and positive definite); it is also the first-order optimality
condition of the rotation freedom, so it costs no energy where only Sigma is constrained. With it:

* every robot moves on a straight line at constant speed within each interval;
* the exact total robot energy is a sum over intervals,
  ``N/h_j (|mu_{j+1} - mu_j|^2 + trace(dPhi_j Sigma0 dPhi_j^T))`` (DESIGN.md sec. 3);
* in free space the optimum is the Bures-Wasserstein geodesic for every K (it is itself linear
  in Phi with symmetric step maps), with energy ``N W2^2 / T`` (DESIGN.md sec. 4);
* the robots' pairwise vectors are ``Phi(t) (d_i(0) - d_j(0))``, so grouping, separation and speed
  limits can be imposed exactly on the robots that decide them.

Safety between knots
--------------------
Containment in a convex cell, clearance of an obstacle (a separating direction per interval and
obstacle, imposed at both of the interval's knots), the grouping bound and the speed limit hold
at every t *by construction*: every point of the enclosing ellipse moves on a straight line
within an interval, and all four are convex conditions on those points. The separation (a lower
bound on distances, not convex) is imposed at the knots and checked on a dense time grid after
the solve; its margin there is reported in ``plan.margins["separation"]``.
"""

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .abstraction import _moments, pack
from .errors import InfeasibleProblemError, InputError, SolverError
from .geodesic import transport_map

__all__ = ["Plan", "plan", "STATUSES"]

#: The vocabulary of ``Plan.status``, with the IPOPT return statuses each one covers.
STATUSES = {
    "optimal": ("Solve_Succeeded",),
    "inaccurate": ("Solved_To_Acceptable_Level",),
    "infeasible": ("Infeasible_Problem_Detected", "Local_Infeasibility", "Restoration_Failed"),
    "iteration_limit": ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded"),
    "failed": (),
}


def _dot(a, x):
    """``a^T x`` for a numpy vector a and a CasADi column x."""
    import casadi as ca

    return ca.mtimes(ca.DM(np.asarray(a, float)).T, x)


def _status(ipopt_status):
    for ours, theirs in STATUSES.items():
        if ipopt_status in theirs:
            return ours
    return "failed"


#: At most this many hull vertices are used for the exact grouping and speed constraints; with
#: more, the enclosing ellipse bounds them instead (conservative).
MAX_HULL_VERTICES = 40
#: Separation: this many closest pairs are constrained exactly; the rest through sigma_min(Phi).
SEPARATION_PAIRS = 150


@dataclass
class Plan:
    """A planned group trajectory, evaluable at any t.

    ``plan(t) -> g_d(t)`` and ``plan.rate(t) -> g_dot_d(t)`` (consistent: the rate is the exact
    derivative of the piecewise-linear affine map), so a Plan is a reference for
    :class:`groupplan.Track`. After T the plan holds its final state.

    Attributes
    ----------
    times : (K + 1,) ndarray
    mu : (K + 1, 2) ndarray
    Phi : (K + 1, 2, 2) ndarray
        Affine map of the robots' deviations at the knots (``Phi_0 = I``).
    Sigma0 : (2, 2) ndarray
    energy : float
        Exact total robot energy of the planned motion, ``integral sum_i |u_i|^2 dt``.
    status : str
        One of :data:`STATUSES`.
    margins : dict
        Smallest slack of every constraint group (length units; > 0 satisfied), with where.
    build_time, solve_time : float
        Seconds to build the CasADi problem and for IPOPT to solve it.
    cells : (K,) ndarray of int
        Corridor cell assigned to each interval.
    """

    times: np.ndarray
    mu: np.ndarray
    Phi: np.ndarray
    Sigma0: np.ndarray
    n_robots: int
    abstraction: str
    energy: float
    status: str
    ipopt_status: str
    iterations: int
    build_time: float
    solve_time: float
    margins: dict
    cells: np.ndarray
    rho: float
    objective: float
    dim: int = 2
    info: dict = field(default_factory=dict)

    @property
    def T(self):
        return float(self.times[-1])

    @property
    def success(self):
        return self.status in ("optimal", "inaccurate")

    def _locate(self, t):
        t = float(np.clip(t, 0.0, self.T))
        # a t within rounding of a knot belongs to the interval that starts there
        tol = 1e-9 * float(np.min(np.diff(self.times)))
        j = int(np.clip(np.searchsorted(self.times, t + tol, side="right") - 1, 0, len(self.times) - 2))
        h = self.times[j + 1] - self.times[j]
        return j, (t - self.times[j]) / h, h

    def affine(self, t):
        """``(mu(t), Phi(t))``: robots at ``mu(t) + Phi(t) d_i(0)``."""
        j, s, _ = self._locate(t)
        return (1 - s) * self.mu[j] + s * self.mu[j + 1], (1 - s) * self.Phi[j] + s * self.Phi[j + 1]

    def __call__(self, t):
        mu, P = self.affine(t)
        S = P @ self.Sigma0 @ P.T
        return pack(mu, S, self.abstraction)

    def rate(self, t):
        if t >= self.T or t < 0:
            return np.zeros(self.dim + (1 if self.abstraction == "variance" else 3))
        j, s, h = self._locate(t)
        P = (1 - s) * self.Phi[j] + s * self.Phi[j + 1]
        dmu = (self.mu[j + 1] - self.mu[j]) / h
        dP = (self.Phi[j + 1] - self.Phi[j]) / h
        dS = dP @ self.Sigma0 @ P.T + P @ self.Sigma0 @ dP.T
        return pack(dmu, dS, self.abstraction)

    def knots(self):
        """Group vectors at the knots, (K + 1, n)."""
        return np.array([self(t) for t in self.times])

    def to_dict(self):
        """JSON-ready description (used by the command line's plan.json)."""
        return {
            "status": self.status, "ipopt_status": self.ipopt_status, "abstraction": self.abstraction,
            "n_robots": self.n_robots, "T": self.T, "energy": self.energy, "objective": self.objective,
            "iterations": self.iterations, "build_time": self.build_time, "solve_time": self.solve_time,
            "rho": self.rho, "times": self.times.tolist(), "mu": self.mu.tolist(), "Phi": self.Phi.tolist(),
            "Sigma0": self.Sigma0.tolist(), "cells": self.cells.tolist(), "margins": self.margins,
            "g_knots": self.knots().tolist(),
        }

    @classmethod
    def from_dict(cls, data):
        """Rebuild a Plan saved with :meth:`to_dict`."""
        return cls(times=np.asarray(data["times"]), mu=np.asarray(data["mu"]), Phi=np.asarray(data["Phi"]),
                   Sigma0=np.asarray(data["Sigma0"]), n_robots=int(data["n_robots"]),
                   abstraction=data["abstraction"], energy=float(data["energy"]), status=data["status"],
                   ipopt_status=data["ipopt_status"], iterations=int(data["iterations"]),
                   build_time=float(data["build_time"]), solve_time=float(data["solve_time"]),
                   margins=data["margins"], cells=np.asarray(data["cells"], int), rho=float(data["rho"]),
                   objective=float(data["objective"]))


def exact_energy(times, mu, Phi, Sigma0, n_robots):
    """Exact robot energy of the piecewise-linear affine motion (robots at constant velocity)."""
    h = np.diff(times)
    dmu = np.diff(mu, axis=0)
    dP = np.diff(Phi, axis=0)
    spread = np.einsum("kij,jl,kil->k", dP, Sigma0, dP)
    return float(n_robots * np.sum((np.sum(dmu**2, axis=1) + spread) / h))


# --------------------------------------------------------------------------- preparation
@dataclass
class _Setup:
    """Everything the OCP needs from the problem: O(N) or O(N log N) work, done once."""

    mu0: np.ndarray
    Sigma0: np.ndarray
    F0: np.ndarray
    rho: float
    hull: np.ndarray | None  # (h, 2) hull vertices of d_i(0), or None when too many
    pairs: np.ndarray | None  # (p, 2) candidate pair vectors d_i(0) - d_j(0)
    pair_floor: float  # every pair outside `pairs` has |d_i - d_j| >= this
    l_min: float
    l_max: float
    n: int


def _prepare(problem):
    q0 = problem.q0
    mu0, Sigma0, dev = _moments(q0)
    c = problem.constraints
    need_hull = c["grouping"] is not None or c["max_speed"] is not None
    hull = None
    l_max = np.inf
    if need_hull:
        from scipy.spatial import ConvexHull

        verts = dev[ConvexHull(dev).vertices]
        l_max = float(np.max(np.linalg.norm(verts[:, None] - verts[None], axis=2)))
        hull = verts if len(verts) <= MAX_HULL_VERTICES else None
    pairs, floor, l_min = None, np.inf, np.inf
    if c["separation"] is not None:
        pairs, floor, l_min = _closest_pairs(dev, SEPARATION_PAIRS)
    if problem.abstraction == "covariance":
        F0 = np.linalg.cholesky(Sigma0)
    else:  # eq. (34) only scales: the isotropic root with |dPhi F0|_F^2 = dphi^2 sigma0 (collinear robots allowed)
        F0 = np.sqrt(np.trace(Sigma0) / 2) * np.eye(2)
    return _Setup(mu0=mu0, Sigma0=Sigma0, F0=F0, rho=problem.rho, hull=hull,
                  pairs=pairs, pair_floor=floor, l_min=l_min, l_max=l_max, n=q0.shape[0])


def _closest_pairs(dev, count):
    """The ``count`` shortest pair vectors, and a floor on the length of all the others."""
    from scipy.spatial import cKDTree

    tree = cKDTree(dev)
    dist, _ = tree.query(dev, k=2)
    l_min = float(dist[:, 1].min())
    r = l_min * 1.0001
    while True:
        found = tree.query_pairs(r, output_type="ndarray")
        if len(found) >= count or len(found) == len(dev) * (len(dev) - 1) // 2:
            break
        r *= 1.3
    vec = dev[found[:, 0]] - dev[found[:, 1]]
    length = np.linalg.norm(vec, axis=1)
    order = np.argsort(length)
    if len(order) > count:
        floor = float(length[order[count]])
        keep = order[:count]
    else:
        floor, keep = (r if len(found) < len(dev) * (len(dev) - 1) // 2 else np.inf), order
    return vec[keep], floor, l_min


def _allocate_cells(problem, K, mu0, goal):
    """Assign each of the K intervals to a corridor cell, in chain order, by path length."""
    cells = problem.workspace.free_cells
    if len(cells) == 1:
        return np.zeros(K, int), np.array([mu0, goal])
    pts = [mu0]
    for a, b in zip(cells[:-1], cells[1:]):
        pts.append(a.intersection_centroid(b)[0])
    pts.append(goal)
    pts = np.array(pts)
    lengths = np.maximum(np.linalg.norm(np.diff(pts, axis=0), axis=1), 1e-9)
    if K < len(cells):
        raise InputError(f"intervals = {K} is fewer than the {len(cells)} corridor cells; need >= {len(cells)}")
    share = np.maximum(1, np.floor(K * lengths / lengths.sum())).astype(int)
    while share.sum() < K:
        share[np.argmax(K * lengths / lengths.sum() - share)] += 1
    while share.sum() > K:
        share[np.argmax(np.where(share > 1, share - K * lengths / lengths.sum(), -np.inf))] -= 1
    return np.repeat(np.arange(len(cells)), share), pts


def _grid_path(workspace, start, goal, clearance, resolution=160):
    """Shortest 8-connected grid path from start to goal through points with at least
    ``clearance`` of free space (Dijkstra); None when there is none. A warm start only."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    lo, hi = workspace.bounds.vertices.min(axis=0), workspace.bounds.vertices.max(axis=0)
    step = float(np.max(hi - lo)) / resolution
    nx, ny = int(np.ceil((hi[0] - lo[0]) / step)) + 1, int(np.ceil((hi[1] - lo[1]) / step)) + 1
    X, Y = np.meshgrid(lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny), indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel()])
    free = workspace.clearance(pts, clearance) >= 0
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, wts = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = idx[max(0, -dx):nx - max(0, dx), max(0, -dy):ny - max(0, dy)].ravel()
        b = idx[max(0, dx):nx - max(0, -dx) or None, max(0, dy):ny - max(0, -dy) or None].ravel()
        ok = free[a] & free[b]
        rows.append(a[ok]), cols.append(b[ok]), wts.append(np.full(ok.sum(), step * np.hypot(dx, dy)))
    graph = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(nx * ny,) * 2)
    s = int(np.argmin(np.sum((pts - start) ** 2, axis=1) + np.where(free, 0, np.inf)))
    g = int(np.argmin(np.sum((pts - goal) ** 2, axis=1) + np.where(free, 0, np.inf)))
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    path = [g]
    while path[-1] != s:
        path.append(pred[path[-1]])
    return np.vstack([start, pts[path[::-1]], goal])


def _resample(polyline, count):
    """``count`` points evenly spaced by arc length along a polyline."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, arc[-1], count)
    return np.column_stack([np.interp(u, arc, polyline[:, 0]), np.interp(u, arc, polyline[:, 1])])


def _warm_mean(pts, cell_of, K):
    """Mean at the knots along the polyline through the cell transitions, evenly in each cell."""
    mu = np.empty((K + 1, 2))
    for k in range(K + 1):
        c = cell_of[min(k, K - 1)]
        idx = np.flatnonzero(cell_of == c)
        start, count = idx[0], len(idx)
        s = np.clip((k - start) / count, 0.0, 1.0)
        mu[k] = (1 - s) * pts[c] + s * pts[c + 1]
    mu[0], mu[-1] = pts[0], pts[-1]
    return mu


# --------------------------------------------------------------------------- pre-checks
def _precheck(problem, setup):
    """Infeasibility that can be named before IPOPT runs."""
    ws, r = problem.workspace, problem.robot_radius
    c = problem.constraints
    rho = setup.rho
    Sigma0 = setup.Sigma0
    first = ws.free_cells[0]

    def ellipse_support(A, Sigma):
        if problem.abstraction == "variance":  # the circle of radius sqrt(rho sigma)
            return np.sqrt(rho * np.trace(Sigma)) * np.linalg.norm(A, axis=1)
        return np.sqrt(rho * np.einsum("ij,jk,ik->i", A, Sigma, A))

    slack = first.b - first.A @ setup.mu0 - ellipse_support(first.A, Sigma0) - r
    if slack.min() < 0:
        shape = "circle" if problem.abstraction == "variance" else "ellipse"
        if c["bound"] != "invariant":
            advice = "use the tight bound (constraints.bound = 'invariant') or enlarge that cell"
        elif problem.abstraction == "variance":
            advice = ("the circle must hold the whole formation, which eq. (34) can only scale: enlarge that cell "
                      "or use the covariance abstraction, whose ellipse fits the formation's shape")
        else:
            advice = "enlarge that cell"
        raise InfeasibleProblemError(
            f"containment at t = 0: the initial enclosing {shape} (bound {c['bound']!r}, rho = {rho:.4g}) leaves "
            f"{first.name} by {-slack.min():.4g}; {advice}")
    for cell in ws.free_cells:
        _, r_in = cell.chebyshev()
        if r_in <= r:
            raise InfeasibleProblemError(f"containment: {cell.name} has inscribed radius {r_in:.4g}, not more than "
                                         f"the robot radius {r}")
    if c["grouping"] is not None and setup.l_max > c["grouping"]:
        raise InfeasibleProblemError(f"grouping at t = 0: the farthest robots are {setup.l_max:.4g} apart, more "
                                     f"than constraints.grouping = {c['grouping']}")
    if c["separation"] is not None:
        s = c["separation"]
        if problem.abstraction == "variance":
            # eq. (34) keeps the shape: distances scale with phi, so phi >= s / l_min, and the
            # circle's radius is at least sqrt(rho sigma0) s / l_min
            radius = np.sqrt(rho * np.trace(Sigma0)) * s / setup.l_min
            for cell in ws.free_cells:
                _, r_in = cell.chebyshev()
                if r_in < radius + r:
                    raise InfeasibleProblemError(
                        f"separation vs containment: {cell.name} has inscribed radius {r_in:.4g}, but the smallest "
                        f"circle the separation constraint allows has radius {radius:.4g} (+ robot radius {r}): "
                        f"under eq. (34) the formation only scales, and its closest pair ({setup.l_min:.4g} apart) "
                        f"must stay >= {s}; the covariance abstraction can reshape the group instead")
        if setup.l_min < s:
            raise InfeasibleProblemError(f"separation at t = 0: the closest robots are {setup.l_min:.4g} apart, "
                                         f"less than constraints.separation = {s}")


# --------------------------------------------------------------------------- the OCP
def plan(problem, *, intervals=None, warm_start="geodesic", verbose=None, raise_on_failure=True):
    """Solve the mission's optimal-control problem on G.

    Parameters
    ----------
    problem : Problem
        From :func:`groupplan.load_problem`.
    intervals : int, optional, keyword-only
        Number K of intervals (default: the problem's ``solver.intervals``).
    warm_start : {"geodesic", "none"}, keyword-only
        Start IPOPT from the closed-form geodesic (DESIGN.md sec. 4) along the corridor.
    verbose : bool, optional, keyword-only
        Print IPOPT's log (default: the problem's ``solver.verbose``).
    raise_on_failure : bool, keyword-only
        Raise :class:`InfeasibleProblemError` / :class:`SolverError` when IPOPT fails (default);
        otherwise return the Plan with its status.

    Returns
    -------
    Plan
    """
    import casadi as ca

    if warm_start not in ("geodesic", "none"):
        raise InputError(f"warm_start must be 'geodesic' or 'none'; got {warm_start!r}")
    t_build = time.perf_counter()
    setup = _prepare(problem)
    _precheck(problem, setup)
    K = problem.solver["intervals"] if intervals is None else intervals
    if not isinstance(K, (int, np.integer)) or isinstance(K, bool) or K < 1:
        raise InputError(f"intervals must be a whole number >= 1; got {K!r}")
    K = int(K)
    T_fixed = problem.T
    knots_of = {}
    for i, wp in enumerate(problem.waypoints):
        knot = wp["t"] / T_fixed * K
        if abs(knot - round(knot)) > 1e-9:
            raise InputError(f"waypoints[{i}].t = {wp['t']} is not a knot for intervals = {K}: it must be a "
                             f"multiple of T/intervals = {T_fixed / K:.6g}")
        knots_of[i] = int(round(knot))
    cov = problem.abstraction == "covariance"
    c = problem.constraints
    r_rob = problem.robot_radius
    N = setup.n
    S0 = setup.Sigma0
    F0 = setup.F0
    rho = setup.rho
    sqrt_rho = np.sqrt(rho)
    tgt = problem.target
    goal = tgt["mu"] if "mu" in tgt else tgt["region"].chebyshev()[0]
    cell_of, path_pts = _allocate_cells(problem, K, setup.mu0, goal)
    cells = problem.workspace.free_cells

    loud = problem.solver["verbose"] if verbose is None else verbose
    # non-degeneracy margin: lambda_min(Sigma) >= e (default 1e-4 lambda_min(Sigma0)); under eq. (34)
    # Sigma = phi^2 Sigma0, so phi >= sqrt(e / lambda_min(Sigma0)) (default: sigma >= 1e-4 sigma0)
    lam0 = float(np.linalg.eigvalsh(S0)[0])
    lam_floor = c["min_eigenvalue"] if c["min_eigenvalue"] is not None else 1e-4 * lam0
    if cov:
        phi_floor = None
    elif c["min_eigenvalue"] is None:
        phi_floor = 1e-2
    elif lam0 <= 0:
        raise InfeasibleProblemError("min_eigenvalue: the robots are collinear and eq. (34) keeps them so: "
                                     "lambda_min(Sigma) stays 0; use the covariance abstraction")
    else:
        phi_floor = float(np.sqrt(lam_floor / lam0))

    def solve_once(sep_target, t_build):
        nlp = _NLP()
        # knot 0 is the robots' own configuration: constants, not variables
        MU = ca.horzcat(ca.DM(setup.mu0), nlp.var(2, K))
        if cov:
            P = ca.horzcat(ca.DM([1.0, 0.0, 0.0, 1.0]), nlp.var(4, K))  # Phi row-major
            Phis = [ca.reshape(P[:, k], 2, 2).T for k in range(K + 1)]
        else:
            P = ca.horzcat(ca.DM([[1.0]]), nlp.var(1, K))
            Phis = [P[0, k] * ca.DM.eye(2) for k in range(K + 1)]
        if problem.T is None:
            Tvar = nlp.var(1, 1, lb=problem.T_bounds[0], ub=problem.T_bounds[1])
            h = Tvar / K
        else:
            Tvar = problem.T
            h = problem.T / K

        # IPOPT satisfies constraints to its tolerance: keep a sliver of room so that "inside" is inside
        extent = float(np.ptp(problem.workspace.bounds.vertices, axis=0).max())
        safety = 1e-7 * extent

        def Sigma(k):
            return Phis[k] @ S0 @ Phis[k].T

        def support(k, a):
            """Support function of the enclosing set at knot k in the unit direction a (SX column)."""
            if cov:
                return sqrt_rho * ca.sqrt(ca.sumsqr(F0.T @ (Phis[k].T @ a)) + 1e-16)
            return sqrt_rho * np.sqrt(np.trace(S0)) * P[0, k]

        def inside(k, A, b):
            """Slack (m,) of the enclosing set, inflated by the robot radius, in the half-planes A x <= b
            (unit normals): b - A mu - sqrt(rho a^T Sigma a) - r, for all rows at once."""
            A = np.asarray(A, float)
            if cov:
                W = ca.DM(F0.T) @ (Phis[k].T @ ca.DM(A.T))
                h_k = sqrt_rho * ca.sqrt(ca.sum1(W**2).T + 1e-16)
            else:
                h_k = sqrt_rho * np.sqrt(np.trace(S0)) * P[0, k] * ca.DM(np.linalg.norm(A, axis=1))
            return ca.DM(b) - ca.DM(A) @ MU[:, k] - h_k - r_rob - safety

        def pair_lengths2(M, V):
            """Squared lengths (p,) of M v for the rows v of V (p, 2)."""
            return ca.sum1((M @ ca.DM(np.asarray(V, float).T)) ** 2).T

        def require(name, expr, where):
            nlp.geq(expr, name, where)

        # containment in the assigned cell at both knots of every interval (convex: holds in between)
        for j in range(K):
            cell = cells[cell_of[j]]
            for k in (j, j + 1):
                if k:
                    require("corridor", inside(k, cell.A, cell.b), (cell.name, k))
        if problem.workspace.cells:
            bnd = problem.workspace.bounds
            for k in range(1, K + 1):
                require("bounds", inside(k, bnd.A, bnd.b), (bnd.name, k))

        # obstacles: a separating direction per interval and obstacle, imposed at both knots
        obstacles = [*problem.workspace.discs, *problem.workspace.polygons]
        TH = nlp.var(len(obstacles), K) if obstacles else None
        for o, obs in enumerate(obstacles):
            for j in range(K):
                n = ca.vertcat(ca.cos(TH[o, j]), ca.sin(TH[o, j]))
                for k in (j, j + 1):
                    far = -ca.dot(n, MU[:, k]) - support(k, n) - r_rob - safety
                    if hasattr(obs, "radius"):
                        require("obstacles", _dot(obs.center, n) - obs.radius + far, (obs.name, k))
                    else:
                        require("obstacles", ca.DM(obs.vertices) @ n + far, (obs.name, k))

        # symmetric positive definite step maps: the decoupled law realises the planned motion
        if cov:
            for j in range(K):
                G = Phis[j].T @ Phis[j + 1]
                nlp.eq(G[0, 1] - G[1, 0], 0.0)
                require("step", G[0, 0] - 1e-3, ("step map", j))
                require("step", G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0] - 1e-6, ("step map", j))

        # non-degeneracy: lambda_min(Sigma) >= e
        for k in range(1, K + 1):
            if cov:
                Sk = Sigma(k)
                require("degeneracy", Sk[0, 0] - lam_floor, ("lambda_min", k))
                require("degeneracy", (Sk[0, 0] - lam_floor) * (Sk[1, 1] - lam_floor) - Sk[0, 1] ** 2, ("lambda_min", k))
            else:  # Sigma(t) = phi^2 Sigma0
                require("degeneracy", P[0, k] - phi_floor, ("lambda_min", k))

        # grouping: every pairwise distance <= D (convex: holds between knots)
        if c["grouping"] is not None:
            D = c["grouping"]
            for k in range(1, K + 1):
                if not cov:
                    require("grouping", D - setup.l_max * P[0, k], ("max distance", k))
                elif setup.hull is not None:
                    hv = setup.hull
                    ia, ib = np.triu_indices(len(hv), 1)
                    require("grouping", D**2 - pair_lengths2(Phis[k], hv[ia] - hv[ib]), ("max distance", k))
                else:  # ellipse diameter bound
                    Sk = Sigma(k)
                    lam_max = 0.5 * (Sk[0, 0] + Sk[1, 1]) + ca.sqrt(0.25 * (Sk[0, 0] - Sk[1, 1]) ** 2 + Sk[0, 1] ** 2 + 1e-16)
                    require("grouping", D**2 - 4 * rho * lam_max, ("max distance", k))

        # separation: every pairwise distance >= s, at the knots
        if c["separation"] is not None:
            s = sep_target
            for k in range(1, K + 1):
                if not cov:
                    require("separation", setup.l_min * P[0, k] - s, ("min distance", k))
                    continue
                require("separation", pair_lengths2(Phis[k], setup.pairs) - s**2, ("min distance", k))
                if np.isfinite(setup.pair_floor):
                    cfl = (s / setup.pair_floor) ** 2
                    G = Phis[k].T @ Phis[k]
                    require("separation", G[0, 0] - cfl, ("sigma_min(Phi)", k))
                    require("separation", (G[0, 0] - cfl) * (G[1, 1] - cfl) - G[0, 1] ** 2, ("sigma_min(Phi)", k))

        # speed: every robot's (constant) velocity within every interval
        if c["max_speed"] is not None:
            vmax = c["max_speed"]
            for j in range(K):
                dmu = MU[:, j + 1] - MU[:, j]
                dPhi = Phis[j + 1] - Phis[j]
                if setup.hull is not None:
                    vel = ca.repmat(dmu, 1, len(setup.hull)) + dPhi @ ca.DM(setup.hull.T)
                    require("speed", (vmax * h) ** 2 - ca.sum1(vel**2).T, ("robot speed", j))
                else:
                    dF = dPhi @ F0
                    require("speed", vmax * h - ca.sqrt(ca.sumsqr(dmu) + 1e-16) - sqrt_rho * ca.sqrt(ca.sumsqr(dF) + 1e-16),
                            ("robot speed", j))

        # target and waypoints
        def state_constraints(k, entry, label):
            if "mu" in entry:
                nlp.eq(MU[:, k], entry["mu"])
            if "Sigma" in entry:
                Sk = Sigma(k)
                St = entry["Sigma"]
                nlp.eq(ca.vertcat(Sk[0, 0], Sk[0, 1], Sk[1, 1]), [St[0, 0], St[0, 1], St[1, 1]])
            if "sigma" in entry:
                nlp.eq(P[0, k], np.sqrt(entry["sigma"] / np.trace(S0)))
            if "region" in entry:
                reg = entry["region"]
                require("target region" if label == "target" else "waypoint region", inside(k, reg.A, reg.b),
                        (reg.name, k))

        state_constraints(K, tgt, "target")
        for i, wp in enumerate(problem.waypoints):
            state_constraints(knots_of[i], wp, "waypoint")

        # cost: exact energy, or time (with the energy as a 1e-6 tie-breaker)
        energy = 0
        for j in range(K):
            dmu = MU[:, j + 1] - MU[:, j]
            dF = (Phis[j + 1] - Phis[j]) @ F0
            energy += N * (ca.sumsqr(dmu) + ca.sumsqr(dF)) / h
        objective = Tvar + 1e-6 * energy / max(1.0, N) if problem.cost == "time" else energy

        # warm start: the geodesic's shape along the corridor's centre line
        if warm_start == "geodesic":
            mu_w = _warm_mean(path_pts, cell_of, K)
            if obstacles and not problem.workspace.cells:
                # route the warm start's mean around the obstacles, with room for a shrunken group
                room = r_rob + 0.5 * np.sqrt(rho * float(np.linalg.eigvalsh(S0)[0]))
                for _ in range(4):
                    path = _grid_path(problem.workspace, setup.mu0, goal, room)
                    if path is not None:
                        mu_w = _resample(path, K + 1)
                        break
                    room *= 0.5
            nlp.init(MU[:, 1:], mu_w[1:].T)
            if "Sigma" in tgt:
                Tm = transport_map(S0, tgt["Sigma"])
            elif "sigma" in tgt:
                Tm = np.sqrt(tgt["sigma"] / np.trace(S0)) * np.eye(2)
            else:
                Tm = np.eye(2)
            for k in range(K + 1):
                s = k / K
                M = (1 - s) * np.eye(2) + s * Tm
                if k:
                    nlp.init(P[:, k], M.ravel() if cov else M[0, 0])
            if TH is not None:
                for o, obs in enumerate(obstacles):
                    centre = obs.center if hasattr(obs, "radius") else obs.centroid
                    mid = 0.5 * (mu_w[:-1] + mu_w[1:])
                    ang = np.arctan2(centre[1] - mid[:, 1], centre[0] - mid[:, 0])
                    nlp.init(TH[o, :], ang)
            if problem.T is None:
                nlp.init(Tvar, 0.5 * sum(problem.T_bounds))

        solver = nlp.build(objective, {"max_iter": int(problem.solver["max_iter"]), "tol": float(problem.solver["tol"]),
                                       "print_level": 5 if loud else 0, "sb": "yes"})
        build_time = time.perf_counter() - t_build
        t_build = time.perf_counter()  # a retry's build starts now
        t_solve = time.perf_counter()
        value, stats = nlp.solve(solver)
        solve_time = time.perf_counter() - t_solve
        ipopt_status = stats.get("return_status", "unknown")
        status = _status(ipopt_status)

        mu_k = np.asarray(value(MU)).reshape(2, K + 1).T
        if cov:
            Phi_k = np.asarray(value(P)).reshape(4, K + 1).T.reshape(K + 1, 2, 2)
        else:
            Phi_k = np.asarray(value(P)).reshape(K + 1)[:, None, None] * np.eye(2)
        T_val = float(value(Tvar).ravel()[0]) if problem.T is None else problem.T
        times = np.linspace(0.0, T_val, K + 1)
        margins = {}
        for name, (vals, wheres) in nlp.groups().items():
            i = int(np.argmin(vals))
            margins[name] = {"min": float(vals[i]), "where": f"{wheres[i][0]} at t = {times[min(wheres[i][1], K)]:.4g}"}
        result = Plan(times=times, mu=mu_k, Phi=Phi_k, Sigma0=S0, n_robots=N, abstraction=problem.abstraction,
                      energy=exact_energy(times, mu_k, Phi_k, S0, N), status=status, ipopt_status=ipopt_status,
                      iterations=int(stats.get("iter_count", -1)), build_time=build_time, solve_time=solve_time,
                      margins=margins, cells=cell_of, rho=rho, objective=float(value(objective).ravel()[0]))
        return result, nlp, value, times

    sep = c["separation"]
    sep_target = sep
    total_build = total_solve = 0.0
    for attempt in range(4):
        result, nlp, value, times = solve_once(sep_target, t_build)
        total_build += result.build_time
        total_solve += result.solve_time
        t_build = time.perf_counter()
        if sep is None or not result.success:
            break
        dense = _separation_dense(result, setup, sep)
        result.margins["separation (dense grid)"] = dense
        if dense["min"] >= 0:
            break
        # separation dips between knots: ask for that much more at the knots and solve again
        sep_target += 2.0 * -dense["min"] + 1e-9 * sep
    result.build_time, result.solve_time = total_build, total_solve
    if sep is not None and result.success and result.margins["separation (dense grid)"]["min"] < 0:
        result.status = "inaccurate"
        dense = result.margins["separation (dense grid)"]
        message = (f"separation between knots could not be certified after {attempt + 1} solves: the closest pair "
                   f"comes {-dense['min']:.3g} closer than {sep} at {dense['where']}; use more intervals")
        if raise_on_failure:
            raise SolverError(message)
        warnings.warn(message, stacklevel=2)
    if result.status == "inaccurate":
        warnings.warn(f"IPOPT stopped at an acceptable but not optimal point ({result.ipopt_status}); the plan's "
                      f"margins are in plan.margins", stacklevel=2)
    result.info["separation_target"] = sep_target
    result.info["attempts"] = attempt + 1
    if raise_on_failure and not result.success:
        raise _failure(result, nlp.groups(), times, K)
    return result


def _separation_dense(result, setup, s, per_interval=20):
    """Smallest pairwise distance minus s over a dense grid of every interval (length units)."""
    worst, where = np.inf, ""
    for j in range(len(result.times) - 1):
        for a in np.linspace(0, 1, per_interval + 1):
            Phi = (1 - a) * result.Phi[j] + a * result.Phi[j + 1]
            dmin = np.linalg.norm(setup.pairs @ Phi.T, axis=1).min()
            if np.isfinite(setup.pair_floor):
                dmin = min(dmin, np.linalg.svd(Phi, compute_uv=False)[-1] * setup.pair_floor)
            if dmin - s < worst:
                worst = dmin - s
                where = f"t = {(1 - a) * result.times[j] + a * result.times[j + 1]:.4g}"
    return {"min": float(worst), "where": where}


def _failure(result, groups, times, K):
    worst_name, worst_val, worst_where = None, np.inf, None
    for name, (vals, wheres) in groups.items():
        i = int(np.argmin(vals))
        if vals[i] < worst_val:
            worst_name, worst_val, worst_where = name, float(vals[i]), wheres[i]
    if result.status == "infeasible" or (worst_val < -1e-6):
        what = (f"the {worst_name} constraint is violated by {-worst_val:.4g} at {worst_where[0]}, "
                f"t = {times[min(worst_where[1], K)]:.4g}") if worst_name else "no constraint group is violated"
        return InfeasibleProblemError(f"planning failed ({result.ipopt_status}): {what}; the mission is probably "
                                      f"infeasible there (a narrower cell than the group can pass, or an "
                                      f"obstacle in the way)")
    return SolverError(f"planning failed: IPOPT returned {result.ipopt_status} (status {result.status!r}) after "
                       f"{result.iterations} iterations; try more solver.max_iter, more intervals, or verbose = true")


class _NLP:
    """A small builder of a CasADi SX nonlinear program, solved by IPOPT through nlpsol.

    SX expression graphs evaluate much faster than Opti's MX ones for problems made of many small
    scalar constraints, as this one is.
    """

    def __init__(self):
        import casadi as ca

        self.ca = ca
        self.x, self.lbx, self.ubx, self.x0 = [], [], [], []
        self.g, self.lbg, self.ubg = [], [], []
        self.tags = []  # (group, where, start, stop) of inequality rows in g
        self.rows = 0
        self.pending = []  # (expression, initial value) pairs

    def var(self, n, m, lb=-np.inf, ub=np.inf):
        ca = self.ca
        v = ca.SX.sym(f"x{len(self.x)}", n, m)
        self.x.append(ca.vec(v))
        self.lbx.append(np.full(n * m, lb))
        self.ubx.append(np.full(n * m, ub))
        self.x0.append(np.zeros(n * m))
        return v

    def geq(self, expr, group, where):
        start = self.rows
        self.g.append(self.ca.vec(self.ca.SX(expr)))
        n = self.g[-1].numel()
        self.rows += n
        self.lbg.append(np.zeros(n))
        self.ubg.append(np.full(n, np.inf))
        self.tags.append((group, where, start, start + n))

    def eq(self, expr, value):
        e = self.ca.vec(self.ca.SX(expr))
        self.g.append(e)
        self.rows += e.numel()
        val = np.broadcast_to(np.asarray(value, float).ravel(), (e.numel(),))
        self.lbg.append(val.copy())
        self.ubg.append(val.copy())

    def init(self, expr, value):
        """Initial value of variables (``expr`` is a sub-matrix of variables)."""
        # vec() is column-major: flatten the value the same way
        self.pending.append((self.ca.vec(self.ca.SX(expr)), np.asarray(value, float).ravel(order="F")))

    def build(self, objective, ipopt_options):
        ca = self.ca
        self.X = ca.vertcat(*self.x)
        self.G = ca.vertcat(*self.g)
        self.f = objective
        x0 = np.concatenate(self.x0)
        # initial values: each pending expression is a sub-vector of X
        index = {str(self.X[i]): i for i in range(self.X.numel())}
        for e, val in self.pending:
            for i in range(e.numel()):
                x0[index[str(e[i])]] = val[i] if val.size > 1 else val[0]
        self.x0v = x0
        return ca.nlpsol("groupplan", "ipopt", {"x": self.X, "f": objective, "g": self.G},
                         {"print_time": False, "ipopt": ipopt_options})

    def solve(self, solver):
        ca = self.ca
        res = solver(x0=self.x0v, lbx=np.concatenate(self.lbx), ubx=np.concatenate(self.ubx),
                     lbg=np.concatenate(self.lbg), ubg=np.concatenate(self.ubg))
        x_opt = np.asarray(res["x"]).ravel()
        self.g_opt = np.asarray(res["g"]).ravel()
        stats = solver.stats()
        fn_cache = {}

        def value(expr):
            key = id(expr)
            if key not in fn_cache:
                fn_cache[key] = ca.Function("v", [self.X], [expr])
            return np.asarray(fn_cache[key](x_opt))

        return value, stats

    def groups(self):
        """Constraint slacks at the solution by group: {name: (values, wheres)}."""
        out = {}
        for group, where, a, b in self.tags:
            vals, wheres = out.setdefault(group, ([], []))
            vals.extend(self.g_opt[a:b].tolist())
            wheres.extend([where] * (b - a))
        return {k: (np.array(v), w) for k, (v, w) in out.items()}
