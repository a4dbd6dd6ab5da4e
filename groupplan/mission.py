"""Missions stated in code: validated objects, numpy in (the problem files are one front end).

    ws = gp.Workspace(bounds=[[-2, 22], [-8, 12]], corridor=[cell0, cell1], discs=[((5, 4), 1.0)])
    mission = gp.Mission(robots=q0, target=gp.Target(mu=[15, 0], Sigma=S1), T=2.0, workspace=ws,
                         constraints=gp.Constraints(separation=0.4), abstraction="covariance")

Every constructor validates its arguments and raises :class:`~groupplan.InputError` whose
message starts with the offending field's path (``target.Sigma: must be symmetric positive
definite; ...``) and whose ``key`` attribute holds that path, so that a problem file can name
the key in its error. Objects are immutable; :meth:`Mission.replace` makes a validated copy.

Units: lengths in metres (or any one length unit used throughout), times in seconds, speeds in
length units per second, energies in length^2 per second (the integral of the robots' squared
speeds).
"""

import copy
import math

import numpy as np

from ._validate import MAX_GAIN, MAX_MAGNITUDE, as_array, as_positions, as_real, as_whole, check_choice
from .abstraction import as_abstraction
from .errors import DegenerateConfigurationError, InputError
from .geometry import ConvexPolygon, Workspace

__all__ = ["Mission", "Target", "Waypoint", "Constraints", "SolverOptions", "TrackingOptions", "BOUNDS",
           "MAX_ROBOTS", "MAX_INTERVALS", "MAX_WAYPOINTS", "MIN_HORIZON", "MAX_STEPS", "MAX_ROBOT_STEPS", "IPOPT_OPTIONS"]

#: Documented limits: refused, with the key named, before anything large is allocated.
MAX_ROBOTS = 10_000_000
MAX_INTERVALS = 1000
MAX_WAYPOINTS = 100
#: The shortest horizon (s): energies grow like 1 / T, and a subnormal T (5e-324) overflowed them.
MIN_HORIZON = 1e-6
#: A tracked run may take at most this many integration steps, and robots x steps at most this.
MAX_STEPS = 1_000_000
MAX_ROBOT_STEPS = 1_000_000_000
#: Robot-steps of a tracked run that watches a separation: the closest pair is found by a k-d tree
#: at every integration step, about 1 us a robot (0.2 s a step for 200 000 robots, measured), so
#: this is about 100 s; a 200 000-robot run at the default step (8e8) would take half an hour.
MAX_PAIR_ROBOT_STEPS = 100_000_000
#: Enclosing sets the planner can hold the robots in (docs/design.md sec. 5-6): ``"hull"`` (the
#: convex hull of the robots, exact under the decoupled law), or an ellipse (circle) of scale
#: rho: ``"invariant"`` (rho*), ``"worst_case"`` (N - 1), ``"paper"`` (N).
BOUNDS = ("hull", "invariant", "worst_case", "paper")
#: IPOPT options a mission may set (``solver.ipopt``), with their types. Anything else is refused:
#: the planner sets the rest itself (tolerances and limits have their own keys).
IPOPT_OPTIONS = {
    "mu_strategy": str, "mu_init": float, "linear_solver": str, "hessian_approximation": str,
    "acceptable_tol": float, "acceptable_iter": int, "constr_viol_tol": float, "bound_push": float,
    "bound_frac": float, "nlp_scaling_method": str, "max_cpu_time": float, "max_wall_time": float,
    "warm_start_init_point": str, "warm_start_bound_push": float, "warm_start_mult_bound_push": float,
    "print_level": int, "mehrotra_algorithm": str, "alpha_for_y": str, "recalc_y": str,
}
#: The values IPOPT's documentation allows for each option of :data:`IPOPT_OPTIONS`: the choices
#: of a string option; for a number ``(low, high, low_open)``. Checked here, so that a value IPOPT
#: would refuse (or a line break in a string) is named as bad input before any solve.
IPOPT_VALUES = {
    "mu_strategy": ("monotone", "adaptive"),
    "linear_solver": ("mumps", "spral", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "pardisomkl", "wsmp"),
    "hessian_approximation": ("exact", "limited-memory"),
    "nlp_scaling_method": ("none", "gradient-based", "equilibration-based"),
    "warm_start_init_point": ("yes", "no"), "mehrotra_algorithm": ("yes", "no"), "recalc_y": ("yes", "no"),
    "alpha_for_y": ("primal", "bound-mult", "min", "max", "full", "min-dual-infeas", "safer-min-dual-infeas",
                    "primal-and-full", "dual-and-full", "acceptor"),
    "mu_init": (0.0, None, True), "acceptable_tol": (0.0, None, True), "constr_viol_tol": (0.0, None, True),
    "bound_push": (0.0, None, True), "bound_frac": (0.0, 0.5, True), "max_cpu_time": (0.0, None, True),
    "max_wall_time": (0.0, None, True), "warm_start_bound_push": (0.0, None, True),
    "warm_start_mult_bound_push": (0.0, None, True), "acceptable_iter": (0, 10**7, False),
    "print_level": (0, 12, False),
}


def _frozen_setattr(self, name, value):
    if getattr(self, "_frozen", False):
        raise AttributeError(f"{type(self).__name__} is immutable; use replace(...) for a changed copy")
    object.__setattr__(self, name, value)


def _fmt(x):
    return np.array2string(np.asarray(x), precision=4, separator=", ").replace("\n", "")


class _Frozen:
    __setattr__ = _frozen_setattr

    def _freeze(self):
        object.__setattr__(self, "_frozen", True)


class Target(_Frozen):
    """Where the group must be: a group state (``mu`` with ``Sigma`` or ``sigma``), a region the
    robots must all lie in, or both.

    Parameters
    ----------
    mu : (2,) array_like, optional
    Sigma : (2, 2) array_like, optional
        For the covariance abstraction; symmetric positive definite.
    sigma : float, optional
        For the variance abstraction; positive.
    region : (m, 2) array_like or ConvexPolygon, optional
        Convex, counter-clockwise.
    """

    def __init__(self, mu=None, Sigma=None, sigma=None, region=None, *, name="target"):
        self.name = name
        self.mu = None if mu is None else as_array(mu, (2,), f"{name}.mu", key=f"{name}.mu")
        self.Sigma = None
        if Sigma is not None:
            S = as_array(Sigma, (2, 2), f"{name}.Sigma", key=f"{name}.Sigma")
            if not np.allclose(S, S.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(0.5 * (S + S.T))[0] <= 0:
                raise InputError(f"{name}.Sigma: must be symmetric positive definite; got {S.tolist()}",
                                 key=f"{name}.Sigma")
            self.Sigma = 0.5 * (S + S.T)
        self.sigma = None if sigma is None else as_real(sigma, f"{name}.sigma", key=f"{name}.sigma", low=0,
                                                          low_open=True)
        if self.Sigma is not None and self.sigma is not None:
            raise InputError(f"{name}: give Sigma or sigma, not both", key=name)
        self.region = None
        if region is not None:
            self.region = region if isinstance(region, ConvexPolygon) and region.name == f"{name}.region" else \
                ConvexPolygon(region.vertices if isinstance(region, ConvexPolygon) else region, name=f"{name}.region")
        self._freeze()

    @property
    def spread(self):
        """The given spread (Sigma or sigma), or None."""
        return self.Sigma if self.Sigma is not None else self.sigma

    @property
    def has_state(self):
        return self.mu is not None and self.spread is not None

    def _check(self, abstraction):
        """Consistency with the mission's abstraction."""
        name, want = self.name, abstraction.spread_key
        given = "Sigma" if self.Sigma is not None else "sigma" if self.sigma is not None else want
        if given != want:
            kind = "a number" if want == "sigma" else "a 2x2 matrix"
            raise InputError(f"{name}.{given}: the {abstraction.name} abstraction takes {want} ({kind}), not {given}",
                             key=f"{name}.{given}")

    def vector(self, abstraction):
        """The target's group vector (needs mu and the spread)."""
        return abstraction.pack_spread(self.mu, self.spread)

    def to_dict(self):
        out = {}
        if self.mu is not None:
            out["mu"] = self.mu.tolist()
        if self.Sigma is not None:
            out["Sigma"] = self.Sigma.tolist()
        if self.sigma is not None:
            out["sigma"] = self.sigma
        if self.region is not None:
            out["region"] = self.region.vertices.tolist()
        return out

    def __repr__(self):
        parts = [f"mu={_fmt(self.mu)}"] if self.mu is not None else []
        if self.Sigma is not None:
            parts.append(f"Sigma={_fmt(self.Sigma)}")
        if self.sigma is not None:
            parts.append(f"sigma={self.sigma:g}")
        if self.region is not None:
            parts.append(f"region=<{len(self.region.vertices)} vertices>")
        return f"{type(self).__name__}({', '.join(parts)})"


class Waypoint(Target):
    """A group state or region the group must pass at time ``t`` (on a knot of the plan)."""

    def __init__(self, t, mu=None, Sigma=None, sigma=None, region=None, *, name="waypoint"):
        object.__setattr__(self, "t", as_real(t, f"{name}.t", key=f"{name}.t", low=0.0, low_open=True))
        super().__init__(mu, Sigma, sigma, region, name=name)
        if mu is None and Sigma is None and sigma is None and region is None:
            raise InputError(f"{name}: give at least one of mu, Sigma/sigma, region", key=name)

    def to_dict(self):
        return {"t": self.t, **super().to_dict()}

    def __repr__(self):
        return super().__repr__().replace("Waypoint(", f"Waypoint(t={self.t:g}, ", 1)


class Constraints(_Frozen):
    """Constraints of the planned motion (None: off).

    Parameters
    ----------
    separation : float, optional
        Every pair of robots at least this far apart at every t (centre to centre). Defaults to
        twice the robot radius when the robots have a size.
    grouping : float, optional
        Every pair at most this far apart.
    max_speed : float, optional
        Every robot's speed at most this.
    min_eigenvalue : float, optional
        ``lambda_min(Sigma) >= min_eigenvalue`` at the knots (default: 1e-2 of the smallest
        lambda_min(Sigma) of the start, the target and the waypoints for the covariance
        abstraction; sigma >= 1e-4 sigma0, a scale phi >= 1e-2, for the variance one).
    bound : {"hull", "invariant", "worst_case", "paper"}
        The set that must stay in the free space: the robots' convex hull (exact; default), or
        the ellipse (circle) of scale rho* / N - 1 / N.
    """

    def __init__(self, separation=None, grouping=None, max_speed=None, min_eigenvalue=None, bound="hull"):
        pos = dict(low=0.0, low_open=True, allow_none=True)
        self.separation = as_real(separation, "constraints.separation", key="constraints.separation", **pos)
        self.grouping = as_real(grouping, "constraints.grouping", key="constraints.grouping", **pos)
        self.max_speed = as_real(max_speed, "constraints.max_speed", key="constraints.max_speed", **pos)
        self.min_eigenvalue = as_real(min_eigenvalue, "constraints.min_eigenvalue", key="constraints.min_eigenvalue",
                                      **pos)
        try:
            self.bound = check_choice(bound, BOUNDS, "constraints.bound")
        except InputError as exc:
            raise InputError(str(exc), key="constraints.bound") from exc
        if self.separation is not None and self.grouping is not None and self.separation >= self.grouping:
            raise InputError(f"constraints: separation ({self.separation:g}) must be smaller than grouping "
                             f"({self.grouping:g})", key="constraints")
        self._freeze()

    def replace(self, **changes):
        return Constraints(**{**self.to_dict(), **changes})

    def to_dict(self):
        return {k: getattr(self, k) for k in ("separation", "grouping", "max_speed", "min_eigenvalue", "bound")}

    def __repr__(self):
        on = {k: v for k, v in self.to_dict().items() if v is not None and k != "bound"}
        return f"Constraints({', '.join(f'{k}={v:g}' for k, v in on.items())}{', ' if on else ''}bound={self.bound!r})"


class SolverOptions(_Frozen):
    """Settings of the planner's optimal-control solve.

    Parameters
    ----------
    intervals : int
        Number K of intervals of the plan (1 to :data:`MAX_INTERVALS`).
    max_iter : int
        IPOPT's iteration limit.
    tol : float
        IPOPT's convergence tolerance.
    verbose : bool
        Print IPOPT's log.
    ipopt : dict, optional
        Further IPOPT options from the allow-list :data:`IPOPT_OPTIONS` (checked by name and type).
    """

    def __init__(self, intervals=40, max_iter=3000, tol=1e-8, verbose=False, ipopt=None):
        self.intervals = as_whole(intervals, "solver.intervals", key="solver.intervals", low=1, high=MAX_INTERVALS)
        self.max_iter = as_whole(max_iter, "solver.max_iter", key="solver.max_iter", low=1, high=100_000)
        self.tol = as_real(tol, "solver.tol", key="solver.tol", low=1e-14, high=1e-2)
        if not isinstance(verbose, bool):
            raise InputError(f"solver.verbose must be true or false; got {verbose!r}", key="solver.verbose")
        self.verbose = verbose
        opts = {} if ipopt is None else ipopt
        if not isinstance(opts, dict):
            raise InputError(f"solver.ipopt must be a table of IPOPT options; got {type(opts).__name__}",
                             key="solver.ipopt")
        clean = {}
        for name, value in opts.items():
            key = f"solver.ipopt.{name}"
            if name not in IPOPT_OPTIONS:
                raise InputError(f"{key}: not an IPOPT option groupplan passes through; allowed: "
                                 f"{sorted(IPOPT_OPTIONS)} (tol and max_iter are solver.tol and solver.max_iter)",
                                 key=key)
            kind, allowed = IPOPT_OPTIONS[name], IPOPT_VALUES[name]
            if kind is str:
                if not isinstance(value, str) or value not in allowed:
                    raise InputError(f"{key} must be one of {list(allowed)}; got {value!r}", key=key)
                clean[name] = value
            elif kind is int:
                clean[name] = as_whole(value, key, key=key, low=allowed[0], high=allowed[1])
            else:
                low, high, low_open = allowed
                clean[name] = as_real(value, key, key=key, low=low, low_open=low_open, high=high)
        self.ipopt = clean
        self._freeze()

    def replace(self, **changes):
        return SolverOptions(**{**self.to_dict(), **changes})

    def to_dict(self):
        out = {"intervals": self.intervals, "max_iter": self.max_iter, "tol": self.tol, "verbose": self.verbose}
        if self.ipopt:
            out["ipopt"] = dict(self.ipopt)
        return out

    def __repr__(self):
        return (f"SolverOptions(intervals={self.intervals}, max_iter={self.max_iter}, tol={self.tol:g}"
                f"{', ipopt=' + repr(self.ipopt) if self.ipopt else ''})")


class TrackingOptions(_Frozen):
    """Settings of the closed loop that tracks a plan.

    Parameters
    ----------
    control_period : float, optional
        Seconds between broadcasts. None (default): the largest period <= 0.01 s that divides the
        plan's knot spacing, so that the robots' held velocities change only at knots and the
        plan is tracked exactly.
    dt : float, optional
        Integration step; ``control_period / dt`` a whole number. Default: the control period.
    K_mu, k_sigma : float
        Feedback gains of eq. (24)-(27).
    """

    #: The configured upper bound of the automatic control period.
    DEFAULT_PERIOD = 0.01

    def __init__(self, control_period=None, dt=None, K_mu=2.0, k_sigma=2.0):
        pos = dict(low=0.0, low_open=True, allow_none=True)
        self.control_period = as_real(control_period, "tracking.control_period", key="tracking.control_period", **pos)
        self.dt = as_real(dt, "tracking.dt", key="tracking.dt", **pos)
        self.K_mu = as_real(K_mu, "tracking.K_mu", key="tracking.K_mu", low=0.0, low_open=True, limit=MAX_GAIN)
        self.k_sigma = as_real(k_sigma, "tracking.k_sigma", key="tracking.k_sigma", low=0.0, low_open=True, limit=MAX_GAIN)
        if self.control_period is not None and self.dt is not None:
            ratio = self.control_period / self.dt
            if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
                raise InputError(f"tracking.dt: control_period / dt must be a whole number; got "
                                 f"{self.control_period:g} / {self.dt:g} = {ratio:.6g}", key="tracking.dt")
        self._freeze()

    def replace(self, **changes):
        return TrackingOptions(**{**self.to_dict(), **changes})

    def to_dict(self):
        return {k: getattr(self, k) for k in ("control_period", "dt", "K_mu", "k_sigma")}

    def __repr__(self):
        return ", ".join(f"{k}={v:g}" for k, v in self.to_dict().items() if v is not None).join(
            ("TrackingOptions(", ")"))


def check_run_budget(T, n_robots, control_period, dt, *, prefix="", pairs=False):
    """Refuse a tracked run of horizon T whose control period exceeds T or whose integration
    steps (``dt``, else the control period) exceed :data:`MAX_STEPS` or :data:`MAX_ROBOT_STEPS`
    robot-steps (:data:`MAX_PAIR_ROBOT_STEPS` with ``pairs``: a separation is watched), naming
    the setting (``prefix`` + its name: the file's key, or the argument). None for either setting
    skips its checks (the default is chosen within the limits)."""
    if control_period is not None and control_period > T:
        raise InputError(f"{prefix}control_period: must not exceed the horizon T = {T:g}; got {control_period:g}",
                         key=f"{prefix}control_period")
    step = dt or control_period
    if step is not None:
        steps = T / step
        key = f"{prefix}dt" if dt is not None else f"{prefix}control_period"
        limit = MAX_PAIR_ROBOT_STEPS if pairs else MAX_ROBOT_STEPS
        if steps > MAX_STEPS or steps * n_robots > limit:
            why = " with a separation (its closest pair is found at every step)" if pairs else ""
            raise InputError(f"{key}: {step:g} s over T = {T:g} s is {steps:.3g} integration steps for "
                             f"{n_robots:,} robots; the documented limits are {MAX_STEPS:,} steps and "
                             f"{limit:.0e} robot-steps{why}", key=key)


def _robots_overlap(q, radius):
    """The closest pair (i, j, distance) of the robots, via a k-d tree."""
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(q).query(q, k=2)
    i = int(np.argmin(dist[:, 1]))
    # a robot's twin at the same point may come first among its two nearest: the other is it
    j = int(idx[i, 1]) if idx[i, 1] != i else int(idx[i, 0])
    return i, j, float(dist[i, 1])


class Mission(_Frozen):
    """A validated mission: robots, target, horizon, workspace, constraints, solver and tracking.

    Parameters
    ----------
    robots : (N, 2) array_like
        Initial positions (3 <= N <= :data:`MAX_ROBOTS`), inside the free space.
    target : Target or dict
    T : float, optional
        Fixed horizon in seconds. Give either T or ``T_bounds`` (free horizon, with cost "time").
    workspace : Workspace
    abstraction : Abstraction or {"covariance", "variance"}
    constraints : Constraints or dict, optional
    waypoints : sequence of Waypoint or dict, optional
    robot_radius : float
        Every robot is a disc of this radius; robots may not overlap.
    cost : {"energy", "time"}
    T_bounds : (float, float), optional
    solver : SolverOptions or dict, optional
    tracking : TrackingOptions or dict, optional
    name, description : str

    Raises
    ------
    InputError
        The message starts with the field's path; ``DegenerateConfigurationError`` for collinear
        or coincident robots.
    """

    def __init__(self, robots, target, T=None, workspace=None, *, abstraction="covariance", constraints=None,
                 waypoints=(), robot_radius=0.0, cost="energy", T_bounds=None, solver=None, tracking=None,
                 name="mission", description="", robots_spec=None):
        self.name = _text(name, "name", 200)
        self.description = _text(description, "description", 10_000, one_line=False)
        try:
            q0 = as_positions(robots, "robots", dims=(2,))
        except InputError as exc:
            raise InputError(str(exc), key="robots") from exc
        if q0.shape[0] > MAX_ROBOTS:
            raise InputError(f"robots: at most {MAX_ROBOTS:,} robots (a documented limit); got {q0.shape[0]:,}",
                             key="robots")
        if np.abs(q0).max() > MAX_MAGNITUDE:
            raise InputError(f"robots: positions must have magnitude <= {MAX_MAGNITUDE:g}; got {np.abs(q0).max():g}",
                             key="robots")
        self.q0 = q0
        self.q0.setflags(write=False)
        try:
            self.abstraction = as_abstraction(abstraction, 2)
        except InputError as exc:
            raise InputError(str(exc), key="abstraction") from exc
        if not isinstance(workspace, Workspace):
            raise InputError(f"workspace must be a groupplan.Workspace; got {type(workspace).__name__}",
                             key="workspace")
        self.workspace = workspace
        self.robot_radius = as_real(robot_radius, "robot_radius", key="robot_radius", low=0.0)
        self.cost = _choice(cost, ("energy", "time"), "cost")
        self._horizon(T, T_bounds)
        self.target = target if isinstance(target, Target) else _build(Target, target, "target")
        self.target._check(self.abstraction)
        if not (self.target.has_state or self.target.region is not None):
            raise InputError(f"target: give mu with its spread ({self.abstraction.spread_key}), or a region",
                             key="target")
        if self.target.mu is not None and self.target.spread is None and self.target.region is None:
            raise InputError(f"target: a target mean needs its spread too: give {self.abstraction.spread_key}, or a "
                             f"region", key="target")
        self.solver = solver if isinstance(solver, SolverOptions) else _build(SolverOptions, solver or {}, "solver")
        self.tracking = tracking if isinstance(tracking, TrackingOptions) else \
            _build(TrackingOptions, tracking or {}, "tracking")
        self.constraints = self._constraints(constraints)
        self.waypoints = self._waypoints(waypoints)
        self.target = self._in_bounds(self.target)
        self.waypoints = tuple(self._in_bounds(w) for w in self.waypoints)
        self.robots_spec = robots_spec
        self._freeze()
        self._check_robots()
        self._check_budget()

    # ------------------------------------------------------------------ validation pieces
    def _in_bounds(self, state):
        """The state with its region cut to workspace.bounds: the bounds hold the group anyway,
        so the states allowed are the same, and the planner's warm start (the region's centre)
        and the target's tolerance (its inscribed radius) see the part that counts (a region
        reaching 1e4 m past 15 m bounds aimed the warm start 5 km away, and IPOPT called the
        mission infeasible)."""
        if state.region is None:
            return state
        bounds = self.workspace.bounds
        if state.region.intersection_centroid(bounds)[0] is None:
            raise InputError(f"{state.name}.region: lies outside workspace.bounds (they share no interior)",
                             key=f"{state.name}.region")
        clipped = state.region.clip(bounds)
        if clipped is state.region:
            return state
        out = copy.copy(state)
        object.__setattr__(out, "region", clipped)
        return out

    def _horizon(self, T, T_bounds):
        if (T is None) == (T_bounds is None):
            raise InputError("horizon: give T (fixed) or T_bounds (free, with cost = 'time'), not both or neither",
                             key="horizon")
        if T is not None:
            self.T, self.T_bounds = as_real(T, "horizon.T", key="horizon.T", low=MIN_HORIZON, limit=1e6), None
            if self.cost == "time":
                raise InputError("horizon: minimum-time planning needs a free horizon (T_min, T_max)", key="horizon")
            return
        try:
            lo, hi = T_bounds
        except (TypeError, ValueError) as exc:
            raise InputError(f"horizon: T_bounds must be (T_min, T_max); got {T_bounds!r}", key="horizon") from exc
        lo = as_real(lo, "horizon.T_min", key="horizon.T_min", low=MIN_HORIZON, limit=1e6)
        hi = as_real(hi, "horizon.T_max", key="horizon.T_max", low=MIN_HORIZON, limit=1e6)
        if not lo < hi:
            raise InputError(f"horizon: T_min must be < T_max; got {lo:g} and {hi:g}", key="horizon")
        if self.cost != "time":
            raise InputError('horizon: a free horizon (T_min, T_max) needs cost = "time"', key="horizon")
        self.T, self.T_bounds = None, (lo, hi)

    def _constraints(self, constraints):
        c = constraints if isinstance(constraints, Constraints) else _build(Constraints, constraints or {}, "constraints")
        self._given = c
        r = self.robot_radius
        if r > 0:
            if c.separation is None:
                c = c.replace(separation=2 * r)  # robots with a size cannot pass through each other
            elif c.separation < 2 * r * (1 - 1e-12):
                raise InputError(f"constraints.separation: must be >= 2 robot_radius = {2 * r:g} so that robots "
                                 f"cannot overlap; got {c.separation:g} (robot_radius = {r:g})",
                                 key="constraints.separation")
        if self.cost == "time" and c.max_speed is None:
            raise InputError("constraints.max_speed: minimum-time planning needs a speed limit",
                             key="constraints.max_speed")
        return c

    def _waypoints(self, waypoints):
        if not isinstance(waypoints, (list, tuple)):
            raise InputError(f"waypoints must be a list; got {type(waypoints).__name__}", key="waypoints")
        if len(waypoints) > MAX_WAYPOINTS:
            raise InputError(f"waypoints: at most {MAX_WAYPOINTS} (a documented limit); got {len(waypoints)}",
                             key="waypoints")
        out = []
        for k, w in enumerate(waypoints):
            name = f"waypoints[{k}]"
            wp = w if isinstance(w, Waypoint) and w.name == name else \
                _build(Waypoint, w.to_dict() if isinstance(w, Waypoint) else w, name, name=name)
            wp._check(self.abstraction)
            if self.T is None:
                raise InputError(f"{name}: waypoints need a fixed horizon T", key=name)
            if not wp.t < self.T:
                raise InputError(f"{name}.t: must lie inside (0, T = {self.T:g}); got {wp.t:g}", key=f"{name}.t")
            K = self.solver.intervals
            knot = wp.t / self.T * K
            if abs(knot - round(knot)) > 1e-9 * max(1.0, knot):
                raise InputError(f"{name}.t: must fall on a knot: a multiple of T/intervals = {self.T / K:.6g}; "
                                 f"got {wp.t:g}", key=f"{name}.t")
            if not 1 <= round(knot) <= K - 1:  # a t within rounding of 0 is the start, not a waypoint
                raise InputError(f"{name}.t: must be a knot strictly between the start and T (a multiple of "
                                 f"T/intervals = {self.T / K:.6g} from {self.T / K:.6g} to {self.T - self.T / K:.6g}); "
                                 f"got {wp.t:g}", key=f"{name}.t")
            out.append(wp)
        seen = {}
        for wp in out:
            knot = round(wp.t / self.T * K)
            if knot in seen:
                raise InputError(f"{wp.name}.t: {seen[knot]} is at the same time t = {wp.t:g}; give one waypoint "
                                 f"per instant (a state and a region together are one waypoint)", key=f"{wp.name}.t")
            seen[knot] = wp.name
        return tuple(sorted(out, key=lambda w: w.t))

    def _check_robots(self):
        q0, ws, r = self.q0, self.workspace, self.robot_radius
        mu, Sigma, _ = self.abstraction.moments(q0)
        try:
            self.abstraction.check_nondegenerate(mu, Sigma, "robots")
        except DegenerateConfigurationError as exc:
            raise DegenerateConfigurationError(str(exc), key="robots") from exc
        clearance = ws.clearance(q0, r)
        i = int(np.argmin(clearance))
        if clearance[i] < -ws.tolerance:
            raise InputError(f"robots: initial configuration already outside the free space: robot {i} at "
                             f"{np.round(q0[i], 6).tolist()} (radius {r:g}) is {-clearance[i]:.4g} outside the "
                             f"corridor/bounds or inside an obstacle", key="robots")
        if r > 0:
            # discs that do not overlap cover at most the box that holds them (their centres'
            # bounding box grown by r): more robots than that is refused in O(N), before the k-d
            # tree (10^7 robots in a 2 m box took 78 s to be refused by it)
            w, h = np.ptp(q0, axis=0) + 2 * r
            if q0.shape[0] * math.pi * r**2 > w * h:
                raise InputError(f"robots: {q0.shape[0]:,} robots of radius {r:g} must overlap: their discs cover "
                                 f"{q0.shape[0] * math.pi * r**2:.4g}, more than the {w * h:.4g} of the box that holds "
                                 f"them (the positions' bounding box grown by robot_radius)", key="robots")
            a, b, dist = _robots_overlap(q0, r)
            if dist < 2 * r - ws.tolerance:
                raise InputError(f"robots: robots {min(a, b)} and {max(a, b)} overlap: {dist:.4g} apart, less than "
                                 f"2 robot_radius = {2 * r:g}", key="robots")
        if self.target.mu is not None and self.workspace.bounds.signed_clearance(self.target.mu[None])[0] < 0:
            raise InputError(f"target.mu: {self.target.mu.tolist()} lies outside workspace.bounds", key="target.mu")
        for wp in self.waypoints:
            if wp.mu is not None and self.workspace.bounds.signed_clearance(wp.mu[None])[0] < 0:
                raise InputError(f"{wp.name}.mu: {wp.mu.tolist()} lies outside workspace.bounds", key=f"{wp.name}.mu")

    def _check_budget(self):
        """Refuse a run whose size alone would take minutes or gigabytes, naming what to change."""
        tr = self.tracking
        T = self.T if self.T is not None else self.T_bounds[1]
        check_run_budget(T, self.n_robots, tr.control_period, tr.dt, prefix="tracking.",
                         pairs=self.constraints.separation is not None)

    # ------------------------------------------------------------------ properties
    @property
    def n_robots(self):
        return self.q0.shape[0]

    @property
    def dim(self):
        return self.q0.shape[1]

    @property
    def g0(self):
        return self.abstraction.group_state(self.q0).vector

    @property
    def rho(self):
        """Scale of the enclosing ellipse (circle) for the ellipse bounds (docs/design.md sec. 5)."""
        from .abstraction import containment_rho

        bound = self.constraints.bound
        return containment_rho(self.q0, self.abstraction, "invariant" if bound == "hull" else bound)

    @property
    def horizon(self):
        """T, or the upper end of the free horizon."""
        return self.T if self.T is not None else self.T_bounds[1]

    # ------------------------------------------------------------------ copies and records
    def replace(self, **changes):
        """A validated copy with some fields replaced (``robots=``, ``T=``, ``target=``, ...).

        ``q0`` is accepted for ``robots``.
        """
        if "q0" in changes:
            changes["robots"] = changes.pop("q0")
        fields = {"robots": self.q0, "target": self.target, "T": self.T, "workspace": self.workspace,
                  "abstraction": self.abstraction, "constraints": self._given_constraints(),
                  "waypoints": list(self.waypoints), "robot_radius": self.robot_radius, "cost": self.cost,
                  "T_bounds": self.T_bounds, "solver": self.solver, "tracking": self.tracking, "name": self.name,
                  "description": self.description, "robots_spec": None if "robots" in changes else self.robots_spec}
        unknown = set(changes) - set(fields)
        if unknown:
            raise InputError(f"Mission.replace: unknown field(s) {sorted(unknown)}; expected some of {sorted(fields)}")
        if "T" in changes and changes["T"] is not None and "T_bounds" not in changes:
            fields["T_bounds"] = None
        fields.update(changes)
        robots = fields.pop("robots")
        target = fields.pop("target")
        T = fields.pop("T")
        workspace = fields.pop("workspace")
        return Mission(robots, target, T, workspace, **fields)

    def _given_constraints(self):
        return self._given  # as given: a separation defaulted from the radius follows a new radius

    def to_dict(self):
        """The mission in the problem-file layout (``problem_from_dict(m.to_dict())`` rebuilds it)."""
        ws = self.workspace
        lo, hi = ws.bounds.vertices.min(axis=0), ws.bounds.vertices.max(axis=0)
        workspace = {"bounds": [[float(lo[0]), float(hi[0])], [float(lo[1]), float(hi[1])]]}
        if ws.cells:
            workspace["corridor"] = [c.vertices.tolist() for c in ws.cells]
        if ws.discs:
            workspace["discs"] = [{"center": d.centre.tolist(), "radius": d.radius} for d in ws.discs]
        if ws.polygons:
            workspace["polygons"] = [p.vertices.tolist() for p in ws.polygons]
        horizon = {"T": self.T} if self.T is not None else {"T_min": self.T_bounds[0], "T_max": self.T_bounds[1]}
        out = {"name": self.name, "description": self.description, "abstraction": self.abstraction.name,
               "robot_radius": self.robot_radius,
               "robots": self.robots_spec if self.robots_spec is not None else {"positions": self.q0.tolist()},
               "horizon": horizon, "target": self.target.to_dict(), "workspace": workspace, "cost": self.cost,
               "constraints": {k: v for k, v in self.constraints.to_dict().items() if v is not None},
               "solver": self.solver.to_dict(),
               "tracking": {k: v for k, v in self.tracking.to_dict().items() if v is not None}}
        if self.waypoints:
            out["waypoints"] = [w.to_dict() for w in self.waypoints]
        return out

    def __repr__(self):
        horizon = f"T={self.T:g}" if self.T is not None else f"T_bounds={self.T_bounds}"
        return (f"Mission({self.name!r}, {self.n_robots} robots, {self.abstraction.name}, {horizon}, "
                f"target={self.target!r}, {self.workspace!r}, {self.constraints!r})")


def _text(value, key, limit, *, one_line=True):
    if not isinstance(value, str):
        raise InputError(f"{key} must be a string; got {type(value).__name__}", key=key)
    if len(value) > limit:
        raise InputError(f"{key}: at most {limit:,} characters (a documented limit); got {len(value):,}", key=key)
    # a name is printed in messages and on figures: no line breaks or terminal escapes
    bad = [c for c in value if (ord(c) < 32 and not (c in "\n\r\t" and not one_line)) or ord(c) == 127]
    if bad:
        raise InputError(f"{key}: control characters are not allowed ({bad[0]!r}); got {value[:40]!r}", key=key)
    return value


def _choice(value, choices, key):
    try:
        return check_choice(value, choices, key)
    except InputError as exc:
        raise InputError(str(exc), key=key) from exc


def _build(cls, spec, key, **extra):
    """``cls(**spec)`` from a dict, with unknown keys refused by name."""
    if not isinstance(spec, dict):
        raise InputError(f"{key} must be a {cls.__name__} or a dict; got {type(spec).__name__}", key=key)
    import inspect

    allowed = [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "name")]
    unknown = sorted(set(spec) - set(allowed))
    if unknown:
        raise InputError(f"{key}: unknown key(s) {unknown}; expected some of {allowed}", key=key)
    return cls(**spec, **extra)

