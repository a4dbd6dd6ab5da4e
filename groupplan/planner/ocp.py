"""The mission's optimal-control problem on G: built once, solved many times (CasADi + IPOPT).

Parametrisation (docs/design.md sec. 6)
----------------------------------------
Under the decoupled law every robot moves by one affine map, ``q_i(t) = mu(t) + Phi(t) d_i(0)``.
The decision variables are that map at the knots 1..K (knot 0 is the robots' own configuration):
``mu_k`` and ``Phi_k`` (2 x 2 for the covariance abstraction, a scale ``phi_k I`` for the variance
one), linear in t between knots. The decoupled law moves the robots along exactly this path when
every step map ``Phi_{j+1} Phi_j^{-1}`` is symmetric positive definite, which is imposed. Then every
robot moves on a straight segment at constant speed within an interval, the exact total energy is
``N sum_j (|mu_{j+1} - mu_j|^2 + |(Phi_{j+1} - Phi_j) F_0|_F^2) / h_j`` (F_0 F_0^T = Sigma_0), and in
free space the optimum is the Bures-Wasserstein geodesic for every K.

Every t, not only the knots
---------------------------
* containment in the interval's convex cell and in the bounds: the enclosing set (hull vertices,
  or the ellipse's support) at both knots;
* obstacles: a separating line per interval and obstacle (normal and offset variables), with the
  group on one side at both knots and the obstacle on the other; each interval holds lines for
  its nearest few obstacles, the others are checked after the solve and swapped in
  (:mod:`groupplan.planner.lines`);
* separation: for every constrained pair, a separating line between the origin and the pair
  vector's segment ``Phi(s) v``, so ``|Phi(s) v| >= s_min`` for all s; the pairs are chosen lazily:
  the closest few per interval are constrained, the rest are certified after the solve
  (:func:`groupplan.pairs.closest_pairs`) and swapped in, warm, on the same built program;
* grouping and speed: convex in the robots, so the hull vertices at the knots decide them.

Start moments, hull, target, horizon and the separation pairs are parameters of the built
program: a new start, target or T, and the separation rounds, re-solve it without a rebuild
(a rebuild happens only when the structure changes: the cell schedule, the hull's size).
"""

import functools
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .._validate import as_real, as_whole
from ..errors import InfeasibleProblemError, InputError, IterationLimitError, SolverError
from ..mission import MAX_INTERVALS, Mission, Target
from . import pair_rows, precheck
from .enclosure import EllipseEnclosure, HullEnclosure, hull_of
from .lines import ObstacleLines
from .nlp import NLP, STATUSES
from .result import Plan, exact_energy
from .schedule import grid_path, resample, schedule

__all__ = ["GroupOCP", "Start", "plan"]

#: Separation pair slots per interval to begin with; doubled (and rebuilt) when more are needed.
PAIR_SLOTS = 32
MAX_PAIR_SLOTS = 128
#: Rounds in a row in which some knot has more binding or violating pairs than slots before the
#: program is rebuilt with more (a first solve from the warm start's pairs often overflows once;
#: the next round's swap settles it, and a rebuild costs a build and a cold solve).
OVERFLOW_ROUNDS = 2
#: Rounds of "solve, check every hull vertex and certify every pair, swap the binding ones into
#: the slots".
ROUNDS = 8
#: A certified closest pair this far (relative) under the separation after the last round is an
#: ``inaccurate`` plan (a warning); further under, no plan.
SEPARATION_SLACK = 1e-6
#: IPOPT's barrier parameter to begin with: small from a point with multipliers (a re-solve from
#: the last solution, the rounds after the first), as the point is nearly optimal; larger from a
#: warm start without multipliers (a first plan, a given Plan), or IPOPT crawls along the bounds
#: in steps of a few % of Newton's. Measured on obstacle_field's first round: 107 iterations at
#: 1e-5, 60 at 1e-4, 32 at 1e-3, 34 at 1e-2; on 20 variants of it (examples/
#: obstacle_field_variants.py) planning took 134 s in all against 173 s at 1e-5, 17 of the 20
#: plans the same and 3 within 0.3 % (two lower). Every round at 1e-3 was worse: the rounds
#: settled differently and the three variants tried outgrew their pair slots (rebuilt once or twice).
MU_INIT = {"warm": 1e-5, "cold": 1e-3}
#: A workspace whose centre is this many times its size from the origin is planned with the means
#: as offsets from that centre (as the full-state reference is solved about the robots' mean).
FAR_FROM_ORIGIN = 100.0
#: Estimated constraint rows above which a mission is refused before building (a documented limit).
MAX_ROWS = 250_000
#: Among obstacles (no corridor cells), a plan IPOPT declares infeasible is tried again from warm
#: starts routed around the obstacles with this many times the first route's room: the first
#: route may take a gap the group cannot pass (its separation keeps it from squeezing), from
#: which IPOPT finds no way out. Measured on 20 variants of obstacle_field (obstacles moved by up
#: to 0.7 m, separation 0.20-0.28): 6 were refused from the first route, and every one planned
#: from a route with 2x or 3x the room.
ROUTE_WIDENING = (2.0, 3.0)


@dataclass
class Start:
    """The numbers the program needs from a start configuration (O(N log N), done once)."""

    q: np.ndarray
    mu0: np.ndarray
    Sigma0: np.ndarray
    F0: np.ndarray
    dev: np.ndarray
    hull: np.ndarray
    hull_exact: bool
    rho: float
    l_max: float

    @property
    def n(self):
        return self.q.shape[0]

    @functools.cached_property
    def l_min(self):
        """The closest pair's distance (a k-d tree query, only when a constraint needs it)."""
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(self.dev).query(self.dev, k=2)
        return float(dist[:, 1].min())

    @classmethod
    def of(cls, mission, q=None):
        from ..abstraction import containment_rho
        from ..geodesic import spd_sqrt

        ab = mission.abstraction
        q = mission.q0 if q is None else q
        mu0, Sigma0, dev = ab.moments(np.ascontiguousarray(q, dtype=float))
        ab.check_nondegenerate(mu0, Sigma0, "start")
        try:
            F0 = np.linalg.cholesky(Sigma0)
        except np.linalg.LinAlgError:  # collinear robots (variance abstraction): any square root will do
            F0 = spd_sqrt(Sigma0)
        hull, exact = hull_of(dev)
        bound = mission.constraints.bound
        rho = containment_rho(q, ab, "invariant" if bound == "hull" else bound)
        diffs = hull[:, None, :] - hull[None, :, :]
        l_max = float(np.sqrt((diffs**2).sum(axis=2)).max())
        return cls(q=np.asarray(q, float), mu0=mu0, Sigma0=Sigma0, F0=F0, dev=np.array(dev), hull=hull,
                   hull_exact=exact, rho=rho, l_max=l_max)


class GroupOCP:
    """The mission's optimal-control problem on G (CasADi + IPOPT), built once.

    ``ocp.solve()`` plans; ``ocp.solve(start=q)`` / ``ocp.solve(target=gp.Target(...))`` /
    ``ocp.solve(T=...)`` re-plans on the same built program (warm from the last solution), which
    is several times faster than a first plan.

    Parameters
    ----------
    mission : Mission
    intervals : int, optional
        Number K of intervals (default: the mission's ``solver.intervals``).
    """

    def __init__(self, mission, *, intervals=None):
        if not isinstance(mission, Mission):
            raise InputError(f"mission must be a groupplan.Mission (from groupplan.Mission or load_problem); got "
                             f"{type(mission).__name__}")
        mission.abstraction.check_planar()
        self.mission = mission
        self.K = as_whole(mission.solver.intervals if intervals is None else intervals, "intervals", low=1,
                          high=MAX_INTERVALS)
        self.knot_of = self._knots(mission)
        self.obstacles = mission.workspace.obstacles
        self.lines = ObstacleLines(self.obstacles, self.K)
        self.unit = length_unit(mission.workspace.extent, mission_spread(mission))
        self.enclosure = None
        self._compiled = None
        self._key = None
        self._last = None
        self._last_targets = None  # the last solve's separation targets (K,), where it raised them
        self._radius = None  # see local_solve
        self.builds = 0
        self._check_size()

    def _knots(self, mission):
        """Each waypoint's knot: its time (absolute, whatever the horizon) must be one."""
        knot_of = {}
        for wp in mission.waypoints:
            knot = wp.t / (mission.T) * self.K
            if abs(knot - round(knot)) > 1e-9 * max(1.0, knot):
                raise InputError(f"{wp.name}.t = {wp.t:g} is not a knot for intervals = {self.K} and T = "
                                 f"{mission.T:g}: it must be a multiple of T/intervals = {mission.T / self.K:.6g}",
                                 key=f"{wp.name}.t")
            knot_of[wp.name] = int(round(knot))
        return knot_of

    def __repr__(self):
        return (f"GroupOCP({self.mission.name!r}, K={self.K}, built={self._compiled is not None}, "
                f"builds={self.builds})")

    # ------------------------------------------------------------------ sizes
    def _check_size(self):
        m, K = self.mission, self.K
        H = 2 * len(hull_of(m.q0)[0]) if m.constraints.bound == "hull" else 1
        cells = max(len(c.b) for c in m.workspace.free_cells)
        obst = self.lines.slots * (H + 8)
        pairs = 2 * PAIR_SLOTS if m.constraints.separation is not None else 0
        rows = K * (2 * H * cells + 2 * obst + pairs + 8)
        if rows > MAX_ROWS:
            raise InputError(f"solver.intervals: {K} intervals with {len(self.obstacles)} obstacles make ~{rows:,} "
                             f"constraint rows; at most {MAX_ROWS:,} (a documented limit): use fewer intervals or "
                             f"obstacles", key="solver.intervals")

    # ------------------------------------------------------------------ public
    def solve(self, *, start=None, target=None, T=None, warm_start=None, verbose=None, raise_on_failure=True,
              progress=None, schedule=None):
        """Plan (or re-plan) the mission.

        Parameters
        ----------
        start : (N, 2) array_like, optional
            New start positions (default: the mission's robots).
        target : Target, optional
            New target (another kind, a region for a state or the reverse, builds a new program).
        T : float, optional
            New horizon (fixed-horizon missions).
        warm_start : {"geodesic", "previous"} or Plan, optional
            Where IPOPT starts: the closed-form geodesic along the corridor, the last solution of
            this program (the default when there is one), or a given Plan with the same K.
        verbose : bool, optional
            Print IPOPT's log (default: the mission's ``solver.verbose``).
        raise_on_failure : bool
            Raise :class:`InfeasibleProblemError` / :class:`IterationLimitError` /
            :class:`SolverError` when there is no plan (default); otherwise return it with its status.
            A mission the checks before IPOPT prove infeasible (a target no cell holds, a start
            closer than the separation, ...) raises either way: there is no solve to return.
        progress : callable ``(iteration, objective) -> None``, optional
            Called after every IPOPT iteration (the objective is the energy per robot). An error
            it raises stops IPOPT and is raised from here.
        schedule : (K,) sequence of int, optional
            The corridor cell of every interval (default: shared among the cells by path length);
            a re-plan keeps the rest of an earlier plan's schedule, so that, unperturbed, it
            reproduces the rest of that plan (Bellman's principle).

        Returns
        -------
        Plan
        """
        self._check_solve_args(warm_start, verbose, raise_on_failure, progress)
        self._progress = progress
        mission = self._variant(start, target, T)
        # a new T moves the waypoints' knots (their times stay); the program's key holds them
        self.knot_of = knot_of = self._knots(mission)
        t_start = time.perf_counter()
        st = Start.of(mission, mission.q0)
        enclosure = self._enclosure(mission, st)
        precheck.check_pairs(mission, st)
        first = precheck.start_cell(mission, st, enclosure)
        precheck.start_clear(mission, st, enclosure)
        fits = precheck.check_states(mission, st, enclosure)
        cell_of, mu_w = self._schedule(mission, st, first, fits)
        if schedule is not None:
            cell_of = self._given_schedule(mission, st, enclosure, schedule)
        slots = self._pair_slots(mission, st)
        key = (tuple(cell_of.tolist()), enclosure.name, enclosure.slots, slots, mission.T is None,
               self._state_kinds(mission), tuple(sorted(knot_of.items())))
        rebuilt = key != self._key
        if rebuilt:
            self.enclosure = enclosure
            self._build(mission, cell_of, slots, verbose)
            self._key = key
        prep_time = time.perf_counter() - t_start
        result = self._solve_rounds(mission, st, cell_of, mu_w, warm_start, rebuilt)
        if schedule is None and not isinstance(warm_start, Plan):
            result = self._reroute(mission, st, cell_of, mu_w, result)
        result.build_time = prep_time  # preparation and (when rebuilt) the build
        result.info.update(rebuilt=rebuilt, builds=self.builds, pair_slots=self.slots, line_slots=self.lines.slots,
                           hull_vertices=len(st.hull), hull_exact=st.hull_exact)
        if raise_on_failure and not result.success:
            raise self._failure(result)
        if result.status == "inaccurate" and result.ipopt_status in STATUSES["inaccurate"]:
            warnings.warn(f"IPOPT stopped at an acceptable but not optimal point ({result.ipopt_status}); the plan's "
                          f"margins are in plan.margins", stacklevel=2)
        return result

    def local_solve(self, plan, radius):
        """Re-solve from ``plan`` (same K; its cells) with every variable of the program kept
        within ``radius`` of its value at the plan (relative to its size where that is over one,
        in the program's units): a local optimum stays where it is, any other plan moves
        downhill within the box. (A re-solve without the box may reach another local optimum;
        two of those can differ by more than a tolerance can tell from a plan that is none.)
        Returns the Plan, with its status (nothing is raised for a failed solve)."""
        if not isinstance(plan, Plan):
            raise InputError(f"plan must be a groupplan.Plan; got {type(plan).__name__}")
        radius = as_real(radius, "radius", low=0.0, low_open=True)
        self._radius = radius
        try:
            return self.solve(warm_start=plan, schedule=list(plan.cells), raise_on_failure=False)
        finally:
            self._radius = None

    def _check_solve_args(self, warm_start, verbose, raise_on_failure, progress):
        if isinstance(warm_start, Plan):
            if warm_start.n_robots != self.mission.n_robots or warm_start.abstraction != self.mission.abstraction:
                raise InputError(f"warm_start is a plan for {warm_start.n_robots} robots, "
                                 f"{warm_start.abstraction.name!r}; this mission has {self.mission.n_robots}, "
                                 f"{self.mission.abstraction.name!r}")
        elif not (warm_start is None or (isinstance(warm_start, str) and warm_start in ("geodesic", "previous"))):
            raise InputError(f"warm_start must be 'geodesic', 'previous' or a Plan; got {warm_start!r}")
        for name, value, allow_none in (("verbose", verbose, True), ("raise_on_failure", raise_on_failure, False)):
            if not (isinstance(value, bool) or (allow_none and value is None)):
                raise InputError(f"{name} must be true or false; got {value!r}")
        if progress is not None and not callable(progress):
            raise InputError(f"progress must be a function (iteration, objective) -> None; got {type(progress).__name__}")

    def _given_schedule(self, mission, st, enclosure, schedule):
        """A caller's cell schedule, checked: whole cell indices, one per interval, each change of
        cell between two that overlap, starting in a cell that holds the start set (knot 0 is no
        variable: nothing else would keep the first interval in it)."""
        n = len(mission.workspace.free_cells)
        items = list(schedule) if isinstance(schedule, (list, tuple, np.ndarray)) else None
        if items is None or len(items) != self.K or not all(
                isinstance(c, (int, np.integer)) and not isinstance(c, bool) and 0 <= c < n for c in items):
            raise InputError(f"schedule must give a whole cell index in [0, {n - 1}] for each of the {self.K} "
                             f"intervals; got {str(schedule)[:80]}")
        cells = np.asarray(items, dtype=int)
        free = mission.workspace.free_cells
        for j in np.flatnonzero(cells[1:] != cells[:-1]):
            if free[cells[j]].intersection_centroid(free[cells[j + 1]])[0] is None:
                raise InputError(f"schedule: intervals {j} and {j + 1} are in cells {cells[j]} and {cells[j + 1]}, "
                                 f"which do not overlap (the group passes from one cell to the next at a knot in both)")
        excess = precheck.start_excess(mission, st, enclosure, int(cells[0]))
        if excess > mission.workspace.tolerance:
            raise InputError(f"schedule: the first interval's cell {cells[0]} does not hold the start (the robots' set "
                             f"leaves it by {excess:.4g})")
        return cells

    def _enclosure(self, mission, st):
        """The enclosing set. A built program's hull slots are reused by a new start: a hull with
        fewer vertices is padded with the mean (its rows never bind), one with more is replaced by
        its longest edges' polygon (conservative), so a new start never forces a rebuild."""
        if mission.constraints.bound != "hull":
            return EllipseEnclosure(mission.constraints.bound, mission.abstraction)
        if isinstance(self.enclosure, HullEnclosure):
            slots = self.enclosure.slots
            if len(st.hull) > slots:
                st.hull, st.hull_exact = hull_of(st.dev, slots)
            return HullEnclosure(slots)
        return HullEnclosure(max(8, len(st.hull)))

    def _variant(self, start, target, T):
        m = self.mission
        changes = {}
        if start is not None:
            changes["robots"] = start
        if target is not None:
            if not isinstance(target, Target):
                raise InputError(f"target must be a groupplan.Target; got {type(target).__name__}")
            changes["target"] = target
        if T is not None:
            changes["T"] = T
        return m.replace(**changes) if changes else m

    @staticmethod
    def _state_kinds(mission):
        def kind(s):
            return (s.mu is not None, s.spread is not None, None if s.region is None else s.region.vertices.tobytes())

        return tuple(kind(s) for s in (mission.target, *mission.waypoints))

    # ------------------------------------------------------------------ schedule and warm start
    def _legs(self, mission, fits):
        legs = []
        for wp in mission.waypoints:
            point = wp.mu if wp.mu is not None else (wp.region.chebyshev()[0] if wp.region is not None else None)
            if point is not None:
                legs.append((self.knot_of[wp.name], point, fits.get(wp.name)))
        tgt = mission.target
        legs.append((self.K, tgt.mu if tgt.mu is not None else tgt.region.chebyshev()[0], fits.get("target")))
        out, a = [], 0
        for b, point, fit in legs:
            if b > a:
                out.append((a, b, point, fit))
                a = b
        return out

    def _schedule(self, mission, st, first, fits):
        cell_of, mu_w = schedule(mission.workspace, mission.robot_radius, st.mu0, first, self._legs(mission, fits),
                                 self.K)
        if self.obstacles and not mission.workspace.cells:
            # route the warm start's mean around the obstacles, with room for a shrunken group
            routed = self._route(mission, st, mu_w[-1], self._room(mission, st))
            mu_w = mu_w if routed is None else routed
        return cell_of, mu_w

    def _room(self, mission, st):
        """Room the warm start's route keeps from the obstacles: the robot radius and half the
        start formation's standard deviation across its narrowest axis."""
        return mission.robot_radius + 0.5 * float(np.sqrt(mission.abstraction.lambda_min(st.Sigma0)))

    def _route(self, mission, st, goal, room):
        """The warm start's means (K + 1, 2) along the shortest grid path around the obstacles
        that keeps ``room`` from them (halved up to three times when there is none), or None."""
        for _ in range(4):
            path = grid_path(mission.workspace, st.mu0, goal, room)
            if path is not None:
                return resample(path, self.K + 1)
            room *= 0.5
        return None

    def _reroute(self, mission, st, cell_of, mu_w, result):
        """A plan refused as infeasible among obstacles, tried again from wider routes
        (:data:`ROUTE_WIDENING`); the first that plans is the result. Iterations and solve time
        add up over the attempts; ``info["routes"]`` counts them."""
        routed = bool(self.obstacles) and not mission.workspace.cells
        result.info["routes"] = 1
        if not (routed and _refused(result)):
            return result
        tried, iterations, solve_time = [mu_w], result.iterations, result.solve_time
        for factor in ROUTE_WIDENING:
            alt_w = self._route(mission, st, mu_w[-1], factor * self._room(mission, st))
            if alt_w is None or any(np.allclose(alt_w, w) for w in tried):
                continue
            tried.append(alt_w)
            alt = self._solve_rounds(mission, st, cell_of, alt_w, "geodesic", False)
            iterations, solve_time = iterations + alt.iterations, solve_time + alt.solve_time
            if alt.success or not _refused(alt):
                result = alt
                break
        result.iterations, result.solve_time = iterations, solve_time
        result.info["routes"] = len(tried)
        return result

    def _pair_slots(self, mission, st):
        if mission.constraints.separation is None or mission.abstraction.preserves_shape:
            return 0  # one scale moves every distance: the closest pair decides (no slots)
        n_pairs = st.n * (st.n - 1) // 2
        return min(getattr(self, "slots", 0) or PAIR_SLOTS, n_pairs)

    # ------------------------------------------------------------------ building
    def _build(self, mission, cell_of, slots, verbose):
        import casadi as ca

        ab, K = mission.abstraction, self.K
        self.nlp = nlp = NLP()
        self.cell_of, self.slots = cell_of, slots
        self.mu0 = nlp.param("mu0", 2)
        self.F0 = nlp.param("F0", 2, 2)
        self.enclosure.declare(nlp)
        # far from the origin (UTM coordinates) the means are offsets from the workspace's centre:
        # IPOPT measures its steps relative to the variables' size, and means of 1e7 m stalled it
        # (nearer, the means themselves: the same iterates as always; an offset there changed
        # which local optimum one obstacle mission's rounds reached, 705.04 -> 708.62)
        centre = mission.workspace.bounds.vertices.mean(axis=0)
        self.centre = centre if np.abs(centre).max() > FAR_FROM_ORIGIN * mission.workspace.extent else np.zeros(2)
        self.MU = ca.horzcat(self.mu0, ca.DM(self.centre) + nlp.var("mu", 2, K, unit=self.unit))
        P = nlp.var("phi", ab.n_phi, K)
        self.Phis = [ca.DM.eye(2)] + [ab.phi_matrix(P[:, k]) for k in range(K)]
        if mission.T is None:
            self.Tsym = nlp.var("T", 1, lb=mission.T_bounds[0], ub=mission.T_bounds[1])
        else:
            self.Tsym = nlp.param("T", 1)
        self.h = self.Tsym / K
        self.safety = 1e-7 * mission.workspace.extent
        for family in (self._corridor, self._obstacles, self._degeneracy, self._step_maps, self._grouping,
                       self._separation, self._speed, self._states):
            family(mission)
        self.enclosure.finish(nlp)
        objective = self._cost(mission)
        loud = mission.solver.verbose if verbose is None else verbose
        # IPOPT starts from the given point and multipliers (:data:`MU_INIT`: two solvers on one
        # set of derivatives). The rows are of order one by their units, so MUMPS's own scaling
        # of every factorization (a weighted matching, row and column scales) buys nothing and
        # costs a quarter of each (measured on obstacle_field: 248 iterations with it and
        # without, 3.8 -> 2.9 s; the same plans on every shipped mission and 20 variants of
        # obstacle_field, one variant's first round 465 -> 546 iterations)
        options = {"max_iter": mission.solver.max_iter, "tol": mission.solver.tol,
                   "constr_viol_tol": 0.1 * self.safety / self.unit, "print_level": 5 if loud else 0, "sb": "yes",
                   "warm_start_init_point": "yes", "mu_init": MU_INIT["warm"], "mumps_permuting_scaling": 0,
                   "mumps_scaling": 0, **mission.solver.ipopt}
        cold = {} if "mu_init" in mission.solver.ipopt else {"mu_init": MU_INIT["cold"]}
        self._viol_tol = float(options["constr_viol_tol"]) * self.unit  # in the mission's units
        # the non-degeneracy rows ask for this much above the floor: ten times IPOPT's tolerance on them
        self._floor_margin = 10 * float(options["constr_viol_tol"]) * self.unit ** ab.floor_row_kinds[0][1]
        self._band = 100 * self._viol_tol  # a held vertex this close to its row binds
        self._compiled = nlp.compile(objective, options, progress=True, cold_options=cold,
                                     objective_unit=1.0 if mission.cost == "time" else self.unit**2)
        self.builds += 1

    def _margin(self, k):
        return self.mission.robot_radius + (self.safety if k else -self.mission.workspace.tolerance)

    def _corridor(self, mission):
        """Containment in the interval's cell at both knots, every t by convexity (the cells are
        clipped to the bounds, so that holds the bounds too)."""
        cells = mission.workspace.free_cells
        pairs = sorted({(k, int(self.cell_of[j])) for j in range(self.K) for k in (j, j + 1) if k})
        for k, c in pairs:  # a knot between two intervals in one cell is constrained once
            where = (cells[c].name, k)
            self.nlp.geq(self.enclosure.inside(self, k, cells[c].A, cells[c].b, self._margin(k), ("corridor", where)),
                         "corridor", where, unit=self.unit)

    def _obstacles(self, mission):
        """Separating lines for each interval's nearest obstacles (:class:`ObstacleLines`)."""
        self.lines.declare(self, self.nlp)

    def _knotwise(self, rows_of, first, *shared, mapped=()):
        """``rows_of(P, ..., *shared, *columns)`` (a list of expressions) at every knot from
        ``first`` on (P the knot's map; with ``first`` = 0 also the next knot's, for the
        intervals), as an (r, n) block: the builder is traced once on symbols and mapped over the
        knots, one CasADi call instead of several per knot (the same expressions). ``mapped``:
        blocks (rows, n) whose column j goes to instance j."""
        import casadi as ca

        P = [ca.SX.sym("P", 2, 2)] + ([ca.SX.sym("Q", 2, 2)] if first == 0 else [])
        args = [ca.SX.sym(f"a{i}", ca.SX(a).shape) for i, a in enumerate(shared)]
        cols = [ca.SX.sym(f"c{i}", ca.SX(a).size1(), 1) for i, a in enumerate(mapped)]
        rows = rows_of(*P, *args, *cols)
        if not rows:
            return None
        fn = ca.Function("knot_rows", P + args + cols, [ca.vertcat(*rows)])
        maps = [ca.horzcat(*self.Phis[:-1]), ca.horzcat(*self.Phis[1:])] if first == 0 else \
            [ca.horzcat(*self.Phis[first:])]
        return fn.map(len(self.Phis) - 1 if first == 0 else len(self.Phis) - first)(*maps, *shared, *mapped)

    def _step_maps(self, mission):
        """Symmetric positive definite step maps: the decoupled law realises the planned motion."""
        ab = mission.abstraction
        det_F0 = self.F0[0, 0] * self.F0[1, 1] - self.F0[0, 1] * self.F0[1, 0]
        det_floor = 0.5 * self.floor**2 / (det_F0**2 + 1e-300)
        n_eq = len(ab.step_rows(np.eye(2), np.eye(2), 0.0)[0])
        block = self._knotwise(lambda Pa, Pb, df: sum(ab.step_rows(Pa, Pb, df), []), 0, det_floor)
        if block is not None:
            where = lambda j: ("step map", j)  # noqa: E731
            self.nlp.knot_rows(block, [(1, "step map symmetry", True, 1.0, where)] * n_eq +
                               [(1, "step map", False, 1.0, where)] * (block.size1() - n_eq))

    def _degeneracy(self, mission):
        """lambda_min(Sigma_k) >= floor_k at every knot, by the abstraction's rows; each knot's
        floor a parameter, the floor to begin with, raised by the rounds where lambda_min itself
        falls short (the covariance abstraction's rows hold it only up to IPOPT's tolerance)."""
        self.floor = self.nlp.param("floor", 1)
        ab = mission.abstraction
        floors = self.nlp.param("floor_k", 1, self.K)
        block = self._knotwise(lambda P, F0, floor: list(ab.floor_rows(P, F0, floor)), 1, self.F0, mapped=[floors])
        where = lambda j: (ab.floor_label, j + 1)  # noqa: E731
        self.nlp.knot_rows(block, [(1, "degeneracy", equality, self.unit**power, where)
                                   for equality, power in ab.floor_row_kinds])

    def _grouping(self, mission):
        """Every pairwise distance <= D at the knots (convex: holds in between)."""
        import casadi as ca

        D = mission.constraints.grouping
        if D is None:
            return
        D2 = (D * (1 - 1e-6)) ** 2
        for k in range(1, self.K + 1):
            if isinstance(self.enclosure, HullEnclosure):
                ia, ib = np.triu_indices(self.enclosure.slots, 1)
                diff = self.Phis[k] @ (self.enclosure.V[:, ia.tolist()] - self.enclosure.V[:, ib.tolist()])
                self.nlp.geq(D2 - ca.sum1(diff**2).T, "grouping", ("max distance", k), unit=self.unit**2)
            else:  # the ellipse's diameter 2 sqrt(rho lambda_max(Sigma)) <= D: c I - Sigma positive
                # semidefinite, c = D^2 / (4 rho), by its principal minors (smooth; lambda_max through a
                # square root has a kink at an isotropic Sigma, where IPOPT ground 3000 iterations)
                W = self.Phis[k] @ self.F0
                S = W @ W.T
                c = D2 / (4 * self.enclosure.rho)
                self.nlp.geq(ca.vertcat(c - S[0, 0], c - S[1, 1], (c - S[0, 0]) * (c - S[1, 1]) - S[0, 1] ** 2),
                             "grouping", ("max distance", k), unit=self.unit**2)

    def _separation(self, mission):
        """Every pair at least s apart: the variance abstraction's scale decides it exactly at the
        knots; for the covariance abstraction each knot's pair slots are held apart there, with a
        per-knot target s_k >= s that the rounds raise where a pair dips between knots (the exact
        minimum over every interval is certified after every solve)."""
        if mission.constraints.separation is None:
            return
        if mission.abstraction.preserves_shape:  # one scale phi, linear and positive: the knots decide
            self.sep = self.nlp.param("sep", 1)
            self.l_min = self.nlp.param("l_min", 1)
            for k in range(1, self.K + 1):
                self.nlp.geq(self.l_min * self.Phis[k][0, 0] - self.sep - self.safety, "separation",
                             ("closest pair", k), unit=self.unit)
            return
        import casadi as ca

        # |Phi_k v|^2 = v^T G_k v with the Gram matrix G_k = Phi_k^T Phi_k as variables (three
        # equalities a knot): the pair rows are linear, so their number does not weigh on the
        # Hessian (measured: the program builds and iterates faster than with quadratic rows)
        # the slots' pair vectors v enter as their squares (v_x^2, 2 v_x v_y, v_y^2), each knot's
        # targets as (s_k + safety)^2: the rows are gram . quad - target, nothing else in the graph
        S, K = self.slots, self.K
        self.quads = self.nlp.param("pair_quads", 3, S * K)
        self.targets = self.nlp.param("pair_targets", K)
        gram = self.nlp.var("gram", 3, K)
        entries = self._knotwise(lambda P: [P[0, 0] ** 2 + P[1, 0] ** 2, P[0, 0] * P[0, 1] + P[1, 0] * P[1, 1],
                                            P[0, 1] ** 2 + P[1, 1] ** 2], 1)
        # each knot's slots: gram_k . quad - target_k, for every slot of every knot at once
        pairs = ca.reshape(ca.sum1(gram[:, np.repeat(np.arange(K), S).tolist()] * self.quads), S, K) - \
            ca.repmat(self.targets.T, S, 1)
        self.nlp.knot_rows(ca.vertcat(gram - entries, pairs),
                           [(3, "separation", True, 1.0, lambda j: ("Gram matrix", j + 1)),
                            (S, "separation", False, self.unit**2, lambda j: ("closest pairs", j + 1))])

    def _speed(self, mission):
        vmax = mission.constraints.max_speed
        if vmax is None:
            return
        for j in range(self.K):
            where = ("robot speed", j)
            self.nlp.geq(self.enclosure.speed(self, j, vmax * (1 - 1e-6)), "speed", where,
                         unit=self.unit**self.enclosure.speed_power)

    def _states(self, mission):
        """Target and waypoints: equalities on mu and the spread, a region the set must lie in."""
        ab = mission.abstraction
        self.state_params = {}
        for state, k in [(mission.target, self.K)] + [(w, self.knot_of[w.name]) for w in mission.waypoints]:
            label = state.name
            if state.mu is not None:
                p = self.nlp.param(f"{label}.mu", 2)
                self.nlp.eq(self.MU[:, k] - p, label, (f"{label} mean", k), unit=self.unit)
                self.state_params[f"{label}.mu"] = lambda m, s=state.name: _state_of(m, s).mu
            if state.spread is not None:
                expr, value = ab.spread_rows(self.Phis[k], self.F0, state.spread)
                p = self.nlp.param(f"{label}.spread", len(value))
                self.nlp.eq(expr - p, label, (f"{label} spread", k), unit=self.unit**2)
                self.state_params[f"{label}.spread"] = lambda m, s=state.name: _spread_values(_state_of(m, s).spread)
            if state.region is not None:
                reg, where = state.region, (state.region.name, k)
                self.nlp.geq(self.enclosure.inside(self, k, reg.A, reg.b, self._margin(k), (f"{label} region", where)),
                             f"{label} region", where, unit=self.unit)

    def _cost(self, mission):
        """Exact robot energy per robot (the optimiser is the same for any N), or the time."""
        import casadi as ca

        steps = self._knotwise(lambda Pa, Pb, F0: [ca.sumsqr((Pb - Pa) @ F0)], 0, self.F0)
        dmu = self.MU[:, 1:] - self.MU[:, :-1]
        energy = 0
        for term in ca.horzsplit((ca.sum1(dmu**2) + steps) / self.h):  # summed in order, as the energy is
            energy += term
        self.energy_expr = energy
        return self.Tsym + 1e-6 * energy if mission.cost == "time" else energy

    # ------------------------------------------------------------------ solving
    def _packed(self, params):
        """The flat parameter vector; the pair slots' vectors and targets in the program's form."""
        if "pairs" in params:
            V = params["pairs"]
            params["pair_quads"] = np.stack([V[0] ** 2, 2 * V[0] * V[1], V[1] ** 2])
            params["pair_targets"] = (params["sep_k"] + self.safety) ** 2
        return self._compiled.pack_params(params)

    def _params(self, mission, st):
        floor = precheck.mission_floor(mission, st.Sigma0)
        values = {"mu0": st.mu0, "F0": st.F0, "floor": floor + self._floor_margin}
        values.update(self.enclosure.values(st))
        if mission.T is not None:
            values["T"] = mission.T
        if mission.constraints.separation is not None:
            values["sep"] = mission.constraints.separation
            if mission.abstraction.preserves_shape:
                values["l_min"] = st.l_min
        for name, fn in self.state_params.items():
            values[name] = fn(mission)
        return values

    def _warm(self, mission, st, mu_w, warm_start):
        """Initial values of every variable block."""
        ab, K = mission.abstraction, self.K
        if isinstance(warm_start, Plan):
            if warm_start.K != K:
                raise InputError(f"warm_start has K = {warm_start.K} intervals; this program has {K}")
            mu_k, Phi_k, T_w = warm_start.mu, warm_start.Phi, warm_start.T
        else:
            tgt = mission.target
            Tm = ab.transport_map(ab.spread_of(st.Sigma0), tgt.spread) if tgt.spread is not None else np.eye(2)
            s = np.linspace(0, 1, K + 1)[:, None, None]
            Phi_k = (1 - s) * np.eye(2) + s * Tm
            mu_k = mu_w
            T_w = mission.T if mission.T is not None else 0.5 * sum(mission.T_bounds)
        values = {"mu": (mu_k[1:] - self.centre).T, "phi": np.array([ab.phi_vector(P) for P in Phi_k[1:]]).T}
        if mission.T is None:
            values["T"] = T_w
        values.update(self._gram(Phi_k))
        return values, mu_k, Phi_k

    def _gram(self, Phi_k):
        """Initial values of the Gram matrices Phi_k^T Phi_k (knots 1..K), when the program has them."""
        if "gram" not in self.nlp.blocks:
            return {}
        G = np.einsum("kji,kjl->kil", Phi_k[1:], Phi_k[1:])
        return {"gram": np.stack([G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]])}

    def _gaps(self, st, mu_k, Phi_k):
        """:meth:`ObstacleLines.gaps` of the motion (mu_k, Phi_k) (knots (K + 1, ...))."""
        return self.lines.gaps(self.enclosure.support(mu_k, Phi_k, st, self.lines.U))

    def _relined(self, st, x, mu_k, Phi_k):
        """x with each line slot given its interval's nearest obstacles along the motion (mu_k,
        Phi_k) and, where a slot's obstacle changed (every slot after a reset), a line to start
        from: the direction of the largest gap between the group's set and the obstacle, the
        offset midway. Returns x, the gaps (O, K) and whether any slot changed."""
        gap, normal, offset = self._gaps(st, mu_k, Phi_k)
        changed = self.lines.choose(gap)
        a, j = self.lines.assign, np.arange(self.K)[None]
        x = x.copy()
        for name, value in (("normal_x", normal[a, j, 0]), ("normal_y", normal[a, j, 1]), ("beta", offset[a, j])):
            block = self.nlp.blocks[name]
            old = block.read(x)
            x[block.start:block.stop] = block.flat(np.where(changed, value, old))
        return x, gap, bool(changed.any())

    def _slot_values(self, st, Phi_k, sep, current=None):
        """Pair slots of every knot 1..K for the motion Phi_k (knots (K + 1, 2, 2)), by
        :mod:`.pair_rows`: each knot's slots hold the pairs that come closest over its two
        intervals; with ``current`` (the slots the motion was solved with) the binding ones stay,
        violators come in, then the closest others. Returns the slots (2, S K); each interval's
        exact smallest distance over every pair (K,), certified; whether that pair was slotted at
        both of the interval's knots (K,) bool (then it dips between them); and whether a knot has
        more binding or violating pairs than slots.
        """
        per_interval, minimum = pair_rows.candidates(st.dev, Phi_k, self.slots, 1.5 * sep)
        scale = 1e10 / max(st.l_max, 1e-300)
        vecs, inside, overflow = pair_rows.choose(per_interval, self.slots, sep, scale, current)
        return vecs, minimum, inside, overflow

    def _hull_check(self, mission, st, x, params):
        """The enclosure's full rows at x, (groups, slots): every hull vertex of every group."""
        if not self.enclosure.groups:
            return None
        _, mu, Phi = self._decode(mission, st, x)
        return self.enclosure.full_rows(mu, Phi, params["hull"])

    def _solve_rounds(self, mission, st, cell_of, mu_w, warm_start, rebuilt):
        """Solve, then check what the program holds only in part and re-solve warm on the same
        program until it all holds: every hull vertex of every group (the groups' slots take
        their most binding vertices), every obstacle without a line farther than the margin (the
        lines go to each interval's nearest obstacles), and with separation every pair over every
        interval (the closest pairs are swapped into the slots, or an interval's target is raised
        where a slotted pair dips between the instants it is held at)."""
        params, x0, lam = self._start(mission, st, mu_w, warm_start, rebuilt)
        solve_time, rounds, iterations, streaks = 0.0, 0, 0, [0, 0]
        box = None
        while True:
            if self._radius is not None and (box is None or box[0].size != x0.size):
                # a local re-solve: every variable near where it starts (after a rebuild with
                # more slots, near where it is)
                reach = self._radius * np.maximum(1.0, np.abs(x0))
                box = (np.maximum(self._compiled.lbx, x0 - reach), np.minimum(self._compiled.ubx, x0 + reach))
            sol = self._compiled.solve(x0, self._packed(params), progress=self._progress, cold=not lam, box=box,
                                       **lam)
            solve_time += sol.solve_time
            iterations += sol.iterations
            rounds += 1
            times, mu_s, Phi_s = self._decode(mission, st, sol.x)
            if sol.status not in ("optimal", "inaccurate"):
                check = None
                break
            check = self._check(mission, st, sol, mu_s, Phi_s, params)
            if check.ok or rounds >= ROUNDS:
                break
            x0, lam = self._next(mission, st, cell_of, sol, mu_s, Phi_s, params, check, streaks)
        if sol.status in ("optimal", "inaccurate"):
            self._last = sol
            self._last_targets = params["sep_k"].copy() if "sep_k" in params else None
        plan = self._plan(mission, st, sol, times, mu_s, Phi_s, solve_time, iterations, check and check.full)
        plan.info.update(solves=rounds, separation_rounds=rounds if self._lazy_pairs(mission) else 0)
        if check is not None:
            self._verdict(mission, plan, check, times, rounds)
        return plan

    def _lazy_pairs(self, mission):
        return mission.constraints.separation is not None and self.slots > 0

    def _start(self, mission, st, mu_w, warm_start, rebuilt):
        """Parameters, initial point and multipliers of the first round: the last solution when
        re-solving warm, else the warm start; the slots (hull vertices, obstacle lines, pairs)
        from the motion IPOPT starts at."""
        params = self._params(mission, st)
        values = self._warm(mission, st, mu_w, warm_start if isinstance(warm_start, Plan) else None)[0]
        if warm_start == "previous" and (self._last is None or rebuilt):
            raise InputError("warm_start='previous' needs a solution of this same program: there is none yet, or the "
                             "program was rebuilt (a new cell schedule or more slots); use 'geodesic' or a Plan")
        use_previous = warm_start == "previous" or (warm_start is None and not rebuilt and self._last is not None)
        x0 = self._last.x.copy() if use_previous else self._compiled.initial(values)
        lam = dict(lam_g0=self._last.lam_g, lam_x0=self._last.lam_x) if use_previous else {}
        if self.lines.slots:
            if not use_previous:
                self.lines.assign = None
            x0 = self._relined(st, x0, *self._decode(mission, st, x0)[1:])[0]
            params.update(self.lines.values())
        sep = mission.constraints.separation
        if self._lazy_pairs(mission):
            params["pairs"] = self._slot_values(st, self._decode(mission, st, x0)[2], sep)[0]
            params["sep_k"] = np.full(self.K, sep)
            if use_previous and self._last_targets is not None:
                # the targets the last solve raised where its pairs dipped between knots: a
                # start nearby dips nearly alike (a re-solve then takes one round, not two)
                params["sep_k"] = np.maximum(params["sep_k"], self._last_targets)
        if self.enclosure.groups:
            params["hull_slots"] = self.enclosure.slot_values(self._hull_check(mission, st, x0, params), params["hull"])
        params["floor_k"] = np.full(self.K, params["floor"])
        return params, x0, lam

    def _check(self, mission, st, sol, mu_s, Phi_s, params):
        """Everything the program holds in part, at a solution: a :class:`_Check`."""
        c = _Check(full=self._hull_check(mission, st, sol.x, params))
        c.hull_ok = c.full is None or c.full.min() >= -self._viol_tol
        if self.lines.slots:
            c.gap = self._gaps(st, mu_s, Phi_s)[0]
            room = mission.robot_radius + self.safety  # a gap this wide holds a line with every row met
            c.lines_ok = bool(self.lines.unheld(c.gap).min() >= room)
            c.lines_full = bool(np.any(np.sum(c.gap < room, axis=0) > self.lines.slots))
        if self._lazy_pairs(mission):
            sep = mission.constraints.separation
            c.pairs, c.minimum, c.inside, c.pairs_full = self._slot_values(st, Phi_s, sep, params["pairs"])
            c.certified = float(c.minimum.min())
            c.sep_ok = c.certified >= sep * (1 - 1e-9)
        ab = mission.abstraction
        if ab.floor_inexact:  # lambda_min itself
            c.floor = ab.floor_margins(Phi_s, st.Sigma0, precheck.mission_floor(mission, st.Sigma0))[1:]
            c.floor_ok = bool(c.floor.min() >= 0.0)
        c.ok = c.hull_ok and c.sep_ok and c.lines_ok and c.floor_ok
        return c

    def _next(self, mission, st, cell_of, sol, mu_s, Phi_s, params, check, streaks):
        """The next round's parameters (in place), initial point and multipliers: the binding
        hull vertices, nearest obstacles and closest pairs in the slots, raised pair targets where
        a slotted pair dips; a bigger program (solution and multipliers carried over) when more
        pairs or obstacles press than fit, two rounds running."""
        sep = mission.constraints.separation
        if not check.hull_ok:
            params["hull_slots"] = self.enclosure.slot_values(check.full, params["hull"], band=self._band)
        if not check.sep_ok:
            short = check.minimum < sep * (1 - 1e-9)
            # a slotted pair dips between the knots it is held at: ask both knots for more
            dip = np.where(short & check.inside, 1.5 * (sep - check.minimum) + 1e-9 * sep, 0.0)
            params["sep_k"] = params["sep_k"] + np.maximum(dip, np.r_[dip[1:], 0.0])
        streaks[0] = streaks[0] + 1 if check.pairs_full else 0
        streaks[1] = streaks[1] + 1 if check.lines_full else 0
        grow_pairs = streaks[0] >= OVERFLOW_ROUNDS and self.slots < MAX_PAIR_SLOTS
        grow_lines = streaks[1] >= OVERFLOW_ROUNDS and self.lines.slots < len(self.obstacles)
        x0, lam = sol.x.copy(), dict(lam_g0=sol.lam_g, lam_x0=sol.lam_x)
        if grow_pairs or grow_lines:
            # a squeezed formation can press about two pairs per robot against the separation
            if grow_pairs:
                self.slots = min(max(2 * self.slots, 2 * st.n), MAX_PAIR_SLOTS, st.n * (st.n - 1) // 2)
            if grow_lines:
                self.lines = ObstacleLines(self.obstacles, self.K, self.lines.slots + 1)
            old = self.nlp
            self._build(mission, cell_of, self.slots, None)
            self._key = self._key[:3] + (self.slots,) + self._key[4:]
            if self._lazy_pairs(mission):
                check.pairs = self._slot_values(st, Phi_s, sep, params["pairs"])[0]
            x0, lam = self._carry(old, sol)
        if self.lines.slots and (not check.lines_ok or self.lines.assign is None):
            x0 = self._relined(st, x0, mu_s, Phi_s)[0]
            params.update(self.lines.values())
        if self.enclosure.groups and (grow_pairs or grow_lines):
            params["hull_slots"] = self.enclosure.slot_values(self._hull_check(mission, st, x0, params), params["hull"])
        if self._lazy_pairs(mission):
            params["pairs"] = check.pairs
        if not check.floor_ok:  # raise the floor where lambda_min fell short, by more than it did
            params["floor_k"] = params["floor_k"] + 1.5 * np.maximum(-check.floor, 0.0)
        return x0, lam

    def _verdict(self, mission, plan, check, times, rounds):
        """A converged solve whose last check failed is no plan (or, for a separation shortfall
        within the slack, an inaccurate one), saying which check and where."""
        if plan.success and self.lines.slots:
            room = mission.robot_radius + self.safety
            free = self.lines.unheld(check.gap)
            if free.min() < room:
                o, j = np.unravel_index(np.argmin(free), free.shape)
                plan.status = "failed"
                how = (f"may overlap the group's set by {-free[o, j]:.3g}" if free[o, j] < 0 else
                       f"may come within {free[o, j]:.3g} of the group")
                plan.info["failure"] = (f"obstacles: after {rounds} rounds {self.obstacles[o].name} {how} at t = "
                                        f"{times[j]:.4g}..{times[j + 1]:.4g} (every robot needs {room:.4g}), on an "
                                        f"interval without a line for it")
        if plan.success and not check.floor_ok:
            k = int(np.argmin(check.floor))
            plan.status = "failed"
            plan.info["failure"] = (f"degeneracy: after {rounds} rounds {mission.abstraction.floor_label} is still "
                                    f"{-check.floor[k]:.3g} under its floor at t = {times[k + 1]:.4g}")
        if plan.success and not check.hull_ok:
            plan.status = "failed"
            plan.info["failure"] = (f"containment: after {rounds} rounds a hull vertex is still {-check.full.min():.3g} "
                                    f"past a row it was not held by")
        if check.certified is not None:
            sep = mission.constraints.separation
            ok = check.sep_ok
            plan.margins["separation (every pair, every t)"] = {
                "min": check.certified - sep, "where": "certified exactly over every interval" if ok else
                "a pair between knots or outside the constrained slots"}
            if plan.success and not ok:
                short = f"after {rounds} rounds a pair still comes {sep - check.certified:.3g} closer than {sep:g}"
                if check.certified >= sep * (1 - SEPARATION_SLACK):
                    plan.status = "inaccurate"
                    warnings.warn(f"separation: {short} between knots; more intervals may help", stacklevel=4)
                else:
                    plan.status = "failed"
                    plan.info["failure"] = f"separation: {short}"

    def _carry(self, old, sol):
        """The solution and multipliers of the program ``old`` laid out for the one just built
        (more slots): variable blocks and tagged rows of the same name, place and size carry
        over, so the bigger program goes on from where the smaller one stopped instead of
        starting cold; the new rows start with zero multipliers."""
        new = self.nlp
        x0, lam_x = self._compiled.initial({}), np.zeros(new.nx)
        for name, b in new.blocks.items():
            ob = old.blocks.get(name)
            if ob is not None and ob.stop - ob.start == b.stop - b.start:
                x0[b.start:b.stop] = sol.x[ob.start:ob.stop]
                lam_x[b.start:b.stop] = sol.lam_x[ob.start:ob.stop]
        seen, rows = {}, {}
        for t in old.tags:
            key = (t.family, t.where)
            rows[key, seen.setdefault(key, 0)] = t
            seen[key] += 1
        lam_g, count = np.zeros(new.ng), {}
        for t in new.tags:
            key = (t.family, t.where)
            ot = rows.get((key, count.setdefault(key, 0)))
            count[key] += 1
            if ot is not None and ot.stop - ot.start == t.stop - t.start:
                lam_g[t.start:t.stop] = sol.lam_g[ot.start:ot.stop]
        return np.clip(x0, self._compiled.lbx, self._compiled.ubx), dict(lam_g0=lam_g, lam_x0=lam_x)

    def _with(self, x, **blocks):
        """A copy of the flat vector x with some blocks overwritten."""
        x = x.copy()
        for name, value in blocks.items():
            b = self.nlp.blocks[name]
            x[b.start:b.stop] = b.flat(value)
        return x

    def _read(self, sol, names):
        return {n: self.nlp.blocks[n].read(sol.x) for n in names if n in self.nlp.blocks}

    def _decode(self, mission, st, x):
        """Knot times, means (K + 1, 2) and maps (K + 1, 2, 2) of a flat vector of the program."""
        ab, K = mission.abstraction, self.K
        blocks = self.nlp.blocks
        mu = np.vstack([st.mu0, blocks["mu"].read(x).T + self.centre])
        Phi = np.concatenate([np.eye(2)[None], ab.phi_values(blocks["phi"].read(x).T)])
        T = float(blocks["T"].read(x).ravel()[0]) if mission.T is None else mission.T
        return np.linspace(0.0, T, K + 1), mu, Phi

    def _plan(self, mission, st, sol, times, mu, Phi, solve_time, iterations, full=None):
        margins = {}
        families = self._compiled.families(sol.g)
        if full is not None:  # the held rows are a subset: margins of every hull vertex
            families.update(self.enclosure.margins(full))
        for family, (vals, wheres) in families.items():
            i = int(np.argmin(vals))
            label, k = wheres[i]
            label = self.lines.label(label) if isinstance(label, tuple) else label
            margins[family] = {"min": float(vals[i]), "where": f"{label} at t = {times[min(k, self.K)]:.4g}"}
        if "degeneracy" in margins:  # the exact lambda_min (or scale) over the floor, not its rows' minimum
            ab = mission.abstraction
            floor = precheck.mission_floor(mission, st.Sigma0)
            slack = ab.floor_margins(Phi, st.Sigma0, floor)[1:]
            k = int(np.argmin(slack))
            margins["degeneracy"] = {"min": float(slack[k]), "where": f"{ab.floor_label} >= {floor:.4g} at t = "
                                                                        f"{times[k + 1]:.4g}"}
        return Plan(times=times, mu=mu, Phi=Phi, Sigma0=st.Sigma0, abstraction=mission.abstraction, n_robots=st.n,
                    energy=exact_energy(times, mu, Phi, st.Sigma0, st.n), status=sol.status,
                    ipopt_status=sol.ipopt_status, iterations=iterations, solve_time=solve_time, margins=margins,
                    cells=self.cell_of.copy(), bound=self.enclosure.name, rho=st.rho, objective=sol.f * st.n,
                    info={}, q0=st.q)

    def _failure(self, plan):
        if plan.ipopt_status == "Invalid_Option":  # before any iteration: a value IPOPT does not know
            given = ", ".join(f"{k} = {v!r}" for k, v in self.mission.solver.ipopt.items()) or "none given"
            return InputError(f"solver.ipopt: IPOPT refused an option value (Invalid_Option); the options passed "
                              f"through: {given} (a string option takes one of IPOPT's own values; linear_solver "
                              f"only the solvers this IPOPT build has, e.g. 'mumps')", key="solver.ipopt")
        worst = min(plan.margins.items(), key=lambda kv: kv[1]["min"]) if plan.margins else None
        if plan.status == "iteration_limit":
            where = (f"; at the last iterate the {worst[0]} constraint is off by {-worst[1]['min']:.4g} at "
                     f"{worst[1]['where']}") if worst and worst[1]["min"] < 0 else ""
            option = {"Maximum_CpuTime_Exceeded": "max_cpu_time", "Maximum_WallTime_Exceeded": "max_wall_time"}.get(
                plan.ipopt_status)
            advice = (f"raise solver.max_iter (now {self.mission.solver.max_iter})" if option is None else
                      f"raise solver.ipopt.{option} (now {self.mission.solver.ipopt.get(option)!r} s)")
            return IterationLimitError(
                f"planning stopped at IPOPT's limit ({plan.ipopt_status}) after {plan.iterations} iterations, before "
                f"converging{where}: {advice}")
        if "failure" in plan.info:  # IPOPT converged, but a check of what the program holds in part did not
            advice = ("try more solver.intervals" if plan.info["failure"].startswith("separation") else
                      f"the {ROUNDS} rounds of swapping rows in did not settle (a report is welcome)")
            return SolverError(f"planning failed: {plan.info['failure']} (checked over every interval after "
                               f"IPOPT converged); {advice}")
        violated = sorted(((k, v) for k, v in plan.margins.items() if v["min"] < -1e-6), key=lambda kv: kv[1]["min"])
        if plan.status == "infeasible" or violated:
            # IPOPT's last iterate (a point of least infeasibility) names every family it could not meet
            what = "; ".join(f"the {k} constraint by {-v['min']:.4g} at {v['where']}" for k, v in violated[:4]) or \
                "no single constraint family stands out"
            routes = plan.info.get("routes", 1)
            tried = f" (IPOPT started from {routes} routes around the obstacles)" if routes > 1 else ""
            floor = ""
            if any(k == "degeneracy" for k, _ in violated[:4]):
                given = self.mission.constraints.min_eigenvalue
                floor = (f"; the group cannot keep {self.mission.abstraction.floor_label} above its floor there "
                         + ("(constraints.min_eigenvalue)" if given is not None else
                            "(by default 1e-2 of the smallest of the start's and the states'; set "
                            "constraints.min_eigenvalue lower to allow a flatter group)"))
            return InfeasibleProblemError(
                f"planning failed ({plan.ipopt_status}): violated at IPOPT's last iterate{tried}: {what}; the mission "
                f"is probably infeasible there (a narrower cell than the group can pass, an obstacle in the way, a "
                f"speed limit or horizon too short for the distance), or it needs more than solver.intervals = "
                f"{self.K} straight steps to turn through its cells{floor}")
        return SolverError(f"planning failed: IPOPT returned {plan.ipopt_status} (status {plan.status!r}) after "
                           f"{plan.iterations} iterations; try more solver.intervals or solver.verbose = true")


@dataclass
class _Check:
    """What a solution meets of the rows the program holds in part (see GroupOCP._check)."""

    full: np.ndarray = None
    hull_ok: bool = True
    floor: np.ndarray = None
    floor_ok: bool = True
    gap: np.ndarray = None
    lines_ok: bool = True
    lines_full: bool = False
    pairs: np.ndarray = None
    minimum: np.ndarray = None
    inside: np.ndarray = None
    pairs_full: bool = False
    certified: float = None
    sep_ok: bool = True
    ok: bool = True


def _refused(plan):
    """IPOPT's local verdict of infeasibility, or converged rounds whose checks did not settle."""
    return plan.status == "infeasible" or (plan.status == "failed" and "failure" in plan.info)


def length_unit(extent, spread=math.inf):
    """The program's unit of length: the power of ten nearest the smaller of extent / 20 and the
    start formation's size ``spread``, so that a workspace of a few metres to a few tens with a
    formation of metres (every shipped mission) is planned in metres and the same mission in
    millimetres or kilometres is the same program to IPOPT. The formation counts because the
    spread rows go with its square and fourth power: 5 robots 0.7 m across in a 110 m field
    were planned in units of 10 m, their non-degeneracy rows of order 1e-6, and IPOPT called the
    free-space geodesic infeasible."""
    scale = min(extent / 20.0, spread)
    return 10.0 ** round(math.log10(scale)) if 0 < scale < math.inf else 1.0


def mission_spread(mission):
    """The start formation's size: sqrt(trace Sigma_0) of the mission's robots."""
    q = mission.q0
    return float(np.sqrt(np.sum(np.var(q, axis=0))))


def _state_of(mission, name):
    if name == "target":
        return mission.target
    return next(w for w in mission.waypoints if w.name == name)


def _spread_values(spread):
    S = np.asarray(spread, dtype=float)
    if S.ndim == 2:
        return np.array([S[0, 0], S[0, 1], S[1, 1]])
    return np.array([float(S)])


def plan(mission: Mission, *, intervals: int | None = None, warm_start=None, verbose: bool | None = None,
         raise_on_failure: bool = True, progress=None) -> Plan:
    """Solve the mission's optimal-control problem on G (a :class:`GroupOCP`, built and solved once).

    Parameters
    ----------
    mission : Mission
        From :class:`groupplan.Mission` or :func:`groupplan.load_problem`.
    intervals : int, optional, keyword-only
        Number K of intervals (default: the mission's ``solver.intervals``).
    warm_start : {"geodesic"} or Plan, optional, keyword-only
        Start IPOPT from the closed-form geodesic along the corridor (default), or from a Plan.
    verbose : bool, optional, keyword-only
        Print IPOPT's log (default: the mission's ``solver.verbose``).
    raise_on_failure : bool, keyword-only
        Raise :class:`InfeasibleProblemError` / :class:`IterationLimitError` / :class:`SolverError`
        when there is no plan (default); otherwise return the Plan with its status.
    progress : callable ``(iteration, objective) -> None``, optional, keyword-only
        Called after every IPOPT iteration.

    Returns
    -------
    Plan
    """
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a groupplan.Mission (from groupplan.Mission or load_problem); got "
                         f"{type(mission).__name__}")
    if warm_start not in (None, "geodesic") and not isinstance(warm_start, Plan):
        raise InputError(f"warm_start must be 'geodesic' or a Plan; got {warm_start!r}")
    return GroupOCP(mission, intervals=intervals).solve(warm_start=warm_start, verbose=verbose,
                                                        raise_on_failure=raise_on_failure, progress=progress)
