"""Tracking a plan with N robots, and checking every promise the plan made (eq. 24-27).

``groupplan.track(mission, plan)`` runs the closed loop of :func:`groupplan.simulate` with the
plan as reference and the mission's gains, and checks at every integration step what the plan
promised: every robot inside the free space, the separation, the containment invariant, the
speed limit, the target reached, no robot lost, and (for an exact run) the planned energy.
A promise that broke is reported with how many robots, the worst value and when
(:attr:`TrackResult.promises`); :attr:`TrackResult.passed` is False then, faults or not.

Exact by default: unless the mission or the caller fixes the control period, it is the largest
period <= 0.01 s that divides the plan's knot spacing, so the robots' held velocities change only
at knots and the planned motion is realised exactly.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from ._validate import as_positive
from .behaviors import Gains, Track
from .errors import InputError
from .mission import Mission, TrackingOptions, check_run_budget
from .planner import Plan
from .simulate import Clearance, Degeneracy, Faults, Grouping, Separation, simulate

__all__ = ["TrackResult", "Promise", "track", "control_period_for", "TARGET_TOLERANCE"]

#: A run reaches its target when the 2-Wasserstein distance between its final group state and the
#: target (mean and spread together, a length) is within this fraction of the group's own size
#: (:func:`mission_scale`): 1 %, a noise-free run ends within 1e-14 of it and one with the
#: campaign's 2 cm broadcast noise within 0.3 % (obstacle_field, seed 0), while a run 17 m off
#: the target of a 3.5 m group is 490 % off.
TARGET_TOLERANCE = 1e-2
#: Without a separation constraint the closest pair is still measured at every step up to this N
#: (a k-d tree per step); above, at the snapshot instants.
CLOSEST_PAIR_EVERY_STEP = 20_000


@dataclass
class Promise:
    """One promise of a plan, checked on a run: kept or broken, with the worst value and when."""

    name: str
    kept: bool
    worst: float
    limit: float
    t: float = math.nan
    count: int = 0
    detail: str = ""

    def __post_init__(self):
        self.kept = bool(self.kept)  # a numpy comparison's bool_ was written to JSON as 1.0 / 0.0

    def line(self):
        """One line: ``free space broken: 10 robots outside, worst -1.07 at t = 1.23 (robot 4 ...)``."""
        if self.kept:
            return f"{self.name}: kept (worst {self.worst:.4g}, limit {self.limit:.4g})"
        when = f" at t = {self.t:.4g}" if math.isfinite(self.t) else ""
        return f"{self.name} broken: {self.detail}; worst {self.worst:.4g} (limit {self.limit:.4g}){when}"

    def to_dict(self):
        return {"kept": self.kept, "worst": _num(self.worst), "limit": _num(self.limit), "t": _num(self.t),
                "count": self.count, "detail": self.detail}


def _num(x):
    return float(x) if math.isfinite(x) else None


class KeepsPromises:
    """A run's outcome judged by its ``promises``: it passed when every one was kept."""

    promises: list

    @property
    def passed(self):
        return all(p.kept for p in self.promises)

    @property
    def broken(self):
        return [p for p in self.promises if not p.kept]


@dataclass
class TrackResult(KeepsPromises):
    """Outcome of :func:`track`.

    Attributes
    ----------
    simulation : SimulationResult
    plan : Plan
    energy, plan_energy, energy_ratio : float
        Realised ``integral sum_i |u_i|^2 dt``, the plan's, and their ratio.
    min_clearance : float
        Smallest clearance of any robot's disc from the free space's boundary, every robot, every
        integration step (> 0: all robots always in free space). Exact up to 2 % of the
        workspace's size; a lower bound when every robot stayed farther from every boundary
        (``min_clearance_exact`` False: robots that far are not evaluated at every step).
    robots_outside : int
        How many robots were ever outside the free space.
    closest_pair : float
        Smallest distance between two robots over the run: at every integration step (with a
        separation constraint, or up to 20 000 robots), else at the snapshot instants.
    min_margin : float
        Worst containment margin in the enclosing set.
    tracking_error : float
        Largest |g(t) - g_d(t)| over the control instants.
    target_error : float
        The 2-Wasserstein distance between the final group state and the target, relative to the
        workspace's size; for a region, how far the farthest robot is outside it (relative).
    exact : bool
        Knots on control instants, velocity hold and no faults: the plan is realised exactly.
    promises : list of Promise
    """

    simulation: object
    plan: Plan
    energy: float
    plan_energy: float
    energy_ratio: float
    min_clearance: float
    robots_outside: int
    closest_pair: float
    min_margin: float
    tracking_error: float
    target_error: float
    exact: bool
    promises: list = field(default_factory=list)
    min_clearance_exact: bool = True

    @property
    def snapshot_t(self):
        return self.simulation.snapshot_t

    @property
    def snapshots(self):
        return self.simulation.snapshots

    def summary(self):
        """JSON-ready figures of the run and its promises."""
        sim = self.simulation
        return {"passed": self.passed, "energy": self.energy, "plan_energy": self.plan_energy,
                "energy_ratio": self.energy_ratio, "min_clearance": self.min_clearance,
                "min_clearance_exact": self.min_clearance_exact,
                "robots_outside": self.robots_outside, "closest_pair": _num(self.closest_pair),
                "min_margin": self.min_margin, "tracking_error": self.tracking_error,
                "target_error": self.target_error, "exact": self.exact, "control_period": sim.control_period,
                "dt": sim.dt, "hold": sim.hold, "faults": sim.faults.to_dict(),
                "promises": {p.name: p.to_dict() for p in self.promises}}

    def __repr__(self):
        state = "passed" if self.passed else "BROKEN: " + ", ".join(p.name for p in self.broken)
        return (f"TrackResult({state}, energy_ratio={self.energy_ratio:.6f}, min_clearance={self.min_clearance:.4g}, "
                f"robots_outside={self.robots_outside}, Tc={self.simulation.control_period:g}, exact={self.exact})")


def control_period_for(plan, configured=TrackingOptions.DEFAULT_PERIOD):
    """The largest control period <= ``configured`` that divides every knot spacing of the plan."""
    h = np.diff(plan.times)
    base = float(h.min())
    if np.abs(h / base - np.round(h / base)).max() > 1e-9:
        return configured  # knots not on one grid (a free horizon never gives this: uniform knots)
    return dividing_period(base, configured)


def dividing_period(spacing, configured=TrackingOptions.DEFAULT_PERIOD):
    """The largest control period <= ``configured`` that divides the knot spacing ``spacing``."""
    return spacing / math.ceil(spacing / configured - 1e-9)


def _knots_on_instants(plan, Tc):
    steps = plan.times / Tc
    return bool(np.abs(steps - np.round(steps)).max() <= 1e-6)


def track(mission: Mission, plan: Plan, *, control_period: float | None = None, dt: float | None = None,
          gains: Gains | None = None, faults: Faults | None = None, integrator: str = "rk4", hold: str = "velocity",
          record=None, snapshots: int = 11, progress=None) -> TrackResult:
    """Track ``plan`` with the mission's robots under the decoupled law, checking its promises.

    Parameters
    ----------
    mission : Mission
    plan : Plan
        A successful plan of this mission.
    control_period : float, optional, keyword-only
        Default: the mission's ``tracking.control_period`` if it fixes one, else the largest
        period <= 0.01 s that divides the knot spacing (exact tracking).
    dt : float, optional, keyword-only
        Integration and monitoring step (default: the mission's, else control period / 4).
    gains : Gains, optional, keyword-only
        Default: ``K_mu`` and ``k_sigma`` of the mission's ``tracking`` section.
    faults : Faults, optional, keyword-only
    integrator : {"rk4", "euler"}, keyword-only
    hold : {"velocity", "group"}, keyword-only
        Between broadcasts each robot holds its velocity (default; exact for plans when the knots
        are control instants), or applies the law with the extrapolated g.
    record : int or sequence of int, optional, keyword-only
        Robots recorded at every control instant (see :func:`groupplan.simulate`).
    snapshots : int, keyword-only
        Evenly spaced instants at which every robot's position is kept.

    Returns
    -------
    TrackResult
    """
    _check_pair(mission, plan)
    Tc, step, gains = _settings(mission, plan, control_period, dt, gains)
    faults = faults if faults is not None else Faults()
    if isinstance(faults, Faults):
        faults.check_times(plan.T)
    n_per = int(math.ceil(plan.T / Tc - 1e-9))
    if isinstance(faults, Faults) and isinstance(faults.delay, (int, np.integer)) and faults.delay >= n_per:
        raise InputError(f"faults.delay: {faults.delay} control periods is the whole run ({n_per} periods of {Tc:g} s): "
                         f"no broadcast would arrive before the end")
    watch = _watch(mission)
    bound = mission.constraints.bound
    run = simulate(mission.q0, Track(plan, gains), n_per * Tc, control_period=Tc, dt=step, integrator=integrator,
                   hold=hold, faults=faults, bound="invariant" if bound == "hull" else bound, record=record,
                   progress=progress, monitors=watch, snapshots=snapshots)
    exact = hold == "velocity" and not faults.any and _knots_on_instants(plan, Tc)
    err = float(np.abs(run.g - plan.sample(run.t)).max())
    target_error, target_detail = _target_error(mission, run)
    ratio = run.energy_total / plan.energy if plan.energy > 0 else math.nan
    closest = _closest(watch, run)
    result = TrackResult(simulation=run, plan=plan, energy=run.energy_total, plan_energy=plan.energy,
                         energy_ratio=ratio, min_clearance=watch[0].worst, robots_outside=watch[0].count,
                         closest_pair=closest,
                         min_margin=run.min_margin, tracking_error=err, target_error=target_error, exact=exact,
                         min_clearance_exact=watch[0].worst_exact)
    result.promises = promises(mission, result, watch, target_detail)
    return result


def _check_pair(mission, plan):
    """A successful plan of this mission's robots, from where they are."""
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a groupplan.Mission; got {type(mission).__name__}")
    if not isinstance(plan, Plan):
        raise InputError(f"plan must be a groupplan.Plan; got {type(plan).__name__}")
    if not plan.success:
        raise InputError(f"plan has status {plan.status!r}: only a successful plan can be tracked")
    reason = plan.mismatch(mission)
    if reason is not None:
        raise InputError(reason)


def _settings(mission, plan, control_period, dt, gains):
    """Control period, integration step and gains: the arguments, else the mission's, else defaults."""
    Tc, step = run_steps(mission, plan.T, control_period_for(plan), control_period, dt)
    if control_period is None and mission.tracking.control_period is None and not _knots_on_instants(plan, Tc):
        h = np.diff(plan.times)
        raise InputError(f"the plan's knots are not on one grid (spacings {h.min():.6g} to {h.max():.6g} s): no "
                         f"default control period puts every knot on a control instant, and a run could not follow "
                         f"the plan exactly (one broke its separation); give control_period (the run is then "
                         f"inexact, exact=False) or track a plan with uniform knots", key="control_period")
    if gains is None:
        gains = Gains(mission.tracking.K_mu, mission.tracking.k_sigma, d=2, abstraction=mission.abstraction)
    return Tc, step, gains


def run_steps(mission, T, default_period, control_period=None, dt=None, *, names=None):
    """Control period and integration step of a tracked run of horizon T, checked: the
    arguments, else the mission file's, else ``default_period`` (the largest <= 0.01 s dividing
    the knot spacing) and a quarter of the period. The period must divide T (one that did not was
    rounded up and drove the robots past the plan), a file's dt the period it meets, and the run
    stay within :func:`~groupplan.mission.check_run_budget`. ``names``: what to call the two
    arguments in messages (the command line's flags). Returns ``(control period, step)``."""
    names = {"control_period": "control_period", "dt": "dt", **(names or {})}
    cfg = mission.tracking
    if control_period is not None:
        Tc = as_positive(control_period, names["control_period"])
    elif cfg.control_period is not None:
        Tc = cfg.control_period
    else:
        Tc = default_period if divides(default_period, T) else dividing_period(T, default_period)  # knots off one grid
    if not divides(Tc, T):
        key = names["control_period"] if control_period is not None else "tracking.control_period"
        raise InputError(f"{key} = {Tc:g} s must divide the plan's horizon T = {T:.9g} s (the run would end at "
                         f"{math.ceil(T / Tc - 1e-9) * Tc:.9g} s): use {dividing_period(T, Tc):.9g} s or another "
                         f"divisor", key=key)
    for w in mission.waypoints:  # the run is judged there at a control instant, not the nearest one
        if w.t > 0 and not divides(Tc, w.t):
            key = names["control_period"] if control_period is not None else "tracking.control_period"
            raise InputError(f"{key} = {Tc:g} s: {w.name} at t = {w.t:g} s is no control instant (a multiple of the "
                             f"period), where the run is judged; use a period that divides {w.t:g} s and T = "
                             f"{T:.9g} s", key=key)
    if dt is not None:
        step = as_positive(dt, names["dt"])
    else:
        step = cfg.dt if cfg.dt is not None and control_period is None else Tc / 4
        if not divides(step, Tc):  # the file's dt against a period it did not set
            raise InputError(f"tracking.dt = {step:g} s must divide the control period, {Tc:.9g} s here (the largest "
                             f"<= {TrackingOptions.DEFAULT_PERIOD:g} s that divides the plan's knot spacing, as the "
                             f"file sets no tracking.control_period): give both, or a dt that divides it",
                             key="tracking.dt")
    # the arguments within the same limits as the mission file's settings
    try:
        check_run_budget(T, mission.n_robots, Tc, step, prefix="", pairs=mission.constraints.separation is not None)
    except InputError as exc:
        if dt is not None or step != Tc / 4:
            raise
        raise InputError(f"{exc} (the step is the default, a quarter of the control period: give a larger "
                         f"{names['dt']} or {names['control_period']})", key=exc.key) from None
    return Tc, step


def divides(Tc, T):
    """Whether a whole number of periods Tc makes up T (to rounding)."""
    n = T / Tc
    return round(n) >= 1 and abs(n - round(n)) <= 1e-9 * n


def _watch(mission):
    """The monitors of the run: clearance always; the closest pair with a separation (a promise)
    or for a small group (a figure); the largest distance with a grouping."""
    tol = mission.workspace.tolerance
    watch = [Clearance(mission.workspace, mission.robot_radius, mission.n_robots)]
    sep = mission.constraints.separation
    if sep is not None or mission.n_robots <= CLOSEST_PAIR_EVERY_STEP:
        watch.append(Separation(sep if sep is not None else 0.0, tol))
    if mission.constraints.grouping is not None:
        watch.append(Grouping(mission.constraints.grouping))
    if mission.constraints.min_eigenvalue is not None:
        watch.append(Degeneracy(mission.constraints.min_eigenvalue))
    return watch


def _closest(watch, run):
    """The closest pair of the run: measured at every step, else (a large swarm without a
    separation) at the instants every robot was kept."""
    pair = next((m for m in watch if isinstance(m, Separation)), None)
    if pair is not None:
        return pair.worst + pair.separation
    from scipy.spatial import cKDTree

    return min((float(cKDTree(q).query(q, k=2)[0][:, 1].min()) for q in run.snapshots.astype(float)
                if np.isfinite(q).all()), default=math.nan)


def _target_error(mission, run):
    """Distance of the final group state from the target (see :func:`state_error`)."""
    mu, S = mission.abstraction.unpack(run.g[-1])
    return state_error(mission, mission.target, mu, S, run.q_final[run.present])


def mission_scale(mission):
    """The length a run's distances from its target and waypoints are relative to: the largest
    of the group's size (its start's and its target's spread, as 2-Wasserstein distances from a
    point; a target region's inscribed radius) and the robot radius. Not the workspace's size (a
    mission in a 200 km box then met its target within 200 m) nor how far the group travels (a
    30 km mission then met its target 17 m away, seven group widths off)."""
    ab = mission.abstraction
    mu0, S0, _ = ab.moments(mission.q0)
    spread0 = ab.spread_of(np.asarray(S0, float)[:2, :2])
    parts = [float(np.sqrt(max(ab.spread_distance2(spread0, 0 * spread0), 0.0))), mission.robot_radius]
    tgt = mission.target
    if tgt.spread is not None:
        parts.append(float(np.sqrt(max(ab.spread_distance2(tgt.spread, 0 * tgt.spread), 0.0))))
    if tgt.region is not None:
        parts.append(float(tgt.region.chebyshev()[1]))
    return max(parts)


def state_error(mission, state, mu, S, q):
    """Distance of a group state (mu and the spread S, as ``unpack`` gives them) and its robots q
    from a target or waypoint, relative to :func:`mission_scale`: the 2-Wasserstein distance
    between the two states (mean and spread together, in length units), or how far the farthest
    robot is outside the state's region. Returns the distance and a line saying what was measured
    (infinite, and said so, when there is no group state)."""
    ab = mission.abstraction
    scale = mission_scale(mission)
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(S))):
        return math.inf, "no group state (no robots left to measure)"
    parts, detail = [0.0], []
    if state.mu is not None:
        d2 = float(np.sum((mu - state.mu) ** 2))
        if state.spread is not None:
            d2 += ab.spread_distance2(S, state.spread)
        parts.append(np.sqrt(max(d2, 0.0)) / scale)
        detail.append(f"mean {np.round(mu, 6).tolist()} vs {state.mu.tolist()}, W2 distance "
                      f"{np.sqrt(max(d2, 0.0)):.4g} m")
    if state.region is not None:
        clear = state.region.signed_clearance(q) - mission.robot_radius
        parts.append(max(float(-np.min(clear)), 0.0) / scale)
        detail.append(f"{int(np.sum(clear < 0))} of {len(q)} robots outside {state.region.name}")
    return max(parts), "; ".join(detail)


def waypoint_promise(mission, t, g, positions):
    """The waypoints, checked on a run: the group state (and, for a region, the robots) at the
    control instant nearest each waypoint's time, within the target tolerance."""
    ab = mission.abstraction
    worst, when, why, missed = 0.0, math.nan, "", 0
    for w in mission.waypoints:
        k = int(np.argmin(np.abs(t - w.t)))
        err, detail = state_error(mission, w, *ab.unpack(g[k]), positions(k))
        missed += err > TARGET_TOLERANCE
        if err >= worst:
            worst, when, why = err, float(t[k]), f"{w.name} at t = {t[k]:.4g}: {detail}"
    return Promise("waypoints", missed == 0, -worst, -TARGET_TOLERANCE, when, missed,
                   f"missed {missed} of {len(mission.waypoints)} waypoints; worst {why}")


def promises(mission, result, watch, target_detail=""):
    """Every promise of the plan, checked on the run."""
    run = result.simulation
    c = mission.constraints
    out = []
    clear = watch[0]
    out.append(Promise("free space", clear.worst >= clear.limit, clear.worst, clear.limit, clear.t_worst,
                       clear.count, f"{clear.count} robots ever outside the free space ({clear.where})"))
    if c.separation is not None:
        sep = next(m for m in watch if isinstance(m, Separation))
        out.append(Promise("separation", sep.worst >= sep.limit, sep.worst, sep.limit, sep.t_worst, sep.count,
                           f"{sep.count} pairs closer than {c.separation:g} ({sep.where})"))
    cont = run.summaries["containment"]
    out.append(Promise("containment", cont["worst"] >= cont["limit"], cont["worst"], cont["limit"], cont["t"],
                       cont["count"], f"{cont['count']} robots ever outside the enclosing set of scale rho = "
                                      f"{run.rho:.4g} ({cont['where']})"))
    if c.max_speed is not None:
        fast = run.speed_max > c.max_speed * (1 + 1e-6)
        out.append(Promise("speed", not fast.any(), float(c.max_speed - run.speed_max.max()), 0.0, math.nan,
                           int(fast.sum()), f"{int(fast.sum())} robots faster than {c.max_speed:g} (fastest "
                                            f"{run.speed_max.max():.6g})"))
    if c.grouping is not None:
        wide = next(m for m in watch if isinstance(m, Grouping))
        out.append(Promise("grouping", wide.worst >= wide.limit, wide.worst, wide.limit, wide.t_worst, wide.count,
                           f"{wide.count} integration steps with a pair farther apart than {c.grouping:g} "
                           f"({wide.where})"))
    if c.min_eigenvalue is not None:
        flat = next(m for m in watch if isinstance(m, Degeneracy))
        out.append(Promise("degeneracy", flat.worst >= flat.limit, flat.worst, flat.limit, flat.t_worst, flat.count,
                           f"{flat.count} integration steps with lambda_min(Sigma) under {c.min_eigenvalue:g} "
                           f"({flat.where})"))
    lost = ~run.present
    out.append(Promise("robots", not lost.any(), -float(lost.sum()), 0.0, math.nan, int(lost.sum()),
                       f"{int(lost.sum())} robots lost (stopped reporting): {np.flatnonzero(lost)[:10].tolist()}"))
    reached = result.target_error <= TARGET_TOLERANCE
    out.append(Promise("target", reached, -result.target_error, -TARGET_TOLERANCE, float(run.t[-1]), 0,
                       f"{'reached' if reached else 'missed'} the target: {target_detail}"))
    if mission.waypoints:  # a region waypoint is judged on the recorded robots (all of them up to 1000)
        out.append(waypoint_promise(mission, run.t, run.g, lambda k: run.positions[k]))
    if result.exact:
        dev = abs(result.energy_ratio - 1.0)
        out.append(Promise("energy", dev <= 1e-6, -dev, -1e-6, math.nan, 0,
                           f"an exact run spent {result.energy_ratio:.9f} of the planned energy"))
    return out
