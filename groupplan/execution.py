"""Closed-loop missions under faults: re-plan from the measured group, drop failed robots, treat
stuck ones as obstacles (receding horizon).

``gp.execute(mission, replan_every=0.5, faults=gp.Faults(...))`` plans the mission, then runs the
robots period by period. The group node counts the robots it can trust:

* a robot that stops reporting is declared **lost** at once;
* a robot whose measured velocity (its displacement over a period) differs from the velocity
  the law commanded it by more than ``Detection.threshold`` for ``Detection.periods`` consecutive
  periods is declared **stuck**, and becomes a static disc obstacle (its radius plus
  ``Detection.margin``) for every later plan.

Both leave the group: its moments, its hull and its separation pairs are recomputed from the
robots still counted. At every re-planning instant (a knot of the first plan, every
``replan_every`` seconds, and at the first knot after a detection) the node re-solves the rest of
the mission (remaining time, same target, the waypoints still ahead, every constraint, the new
obstacles) from the measured state, warm from the previous plan, and broadcasts the new plan;
between re-plans the robots track it with the decoupled law and the feedback of eq. 24-27. A
re-plan slower than the re-planning period misses its deadline: the old plan stays in force and
the miss is counted, as it stays when a scheduled re-plan fails or would have less of the
``buffer`` than the plan in force (then it is skipped). With an :class:`Estimator` the robots
average the broadcast group state (predicted by the law's own step). From a declaration until a
re-plan for the new group is in force, the group is **paused** (commanded to stand still): the old
plan would drive the robots behind a stuck robot into it, and after a loss its feedback would
force the counted robots' moments onto those planned for the whole group. The robots still move while the node watches
(``Detection.periods`` periods), so a formation flown faster than ``separation / (periods *
control period)`` can lose its separation to a robot that stops dead before anyone can react. If
the re-plan after a detection is infeasible (a stuck robot blocking the tunnel, or inside the
formation, where no line separates it from the group), the run does not pretend: the group is
held where it is (commanded to stand still) and the run fails naming the constraint.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ._validate import as_positive, as_real, as_whole
from .behaviors import Gains
from .errors import GroupPlanError, InputError
from .geometry import Workspace
from .mission import Mission
from .simulate import Faults
from .simulate.monitors import Degeneracy, diameter, pairs_between, segments_outside
from .planner import plan as plan_mission
from .tracking import (TARGET_TOLERANCE, KeepsPromises, Promise, divides, dividing_period, state_error,
                       waypoint_promise)

__all__ = ["execute", "Detection", "Estimator", "ExecutionResult"]

#: A re-plan asks for as much of the buffer as the robots have, less this share of it: a pair (or
#: a robot) exactly on its bound at the re-plan's start, and approaching, cannot always be kept off
#: it between the first two knots (the rounds then end "a pair still comes 3e-06 closer"), so the
#: re-plan leaves it room to move. 0.1 of a 0.05 m buffer is 5 mm.
BUFFER_SLACK = 0.1


@dataclass(frozen=True)
class Detection:
    """When the group node declares a robot stuck: its measured velocity misses the commanded one
    by more than ``threshold`` (m/s) plus ``relative`` times the commanded speed, for ``periods``
    consecutive control periods. A declared stuck robot becomes a disc of radius robot_radius +
    ``margin`` (m) that later plans avoid.

    ``periods = 1`` (the default) declares a robot that stops dead one period after it stopped:
    the robots behind it fly on for that long, so each extra period costs separation (on s_bend,
    3 periods lose 1.4 cm of 0.35 m). Raise it when the measured velocities are noisy enough to
    cross the threshold for a period: a false declaration turns a healthy robot into an obstacle
    (safe, but it may make the re-plan infeasible and hold the group)."""

    threshold: float = 0.2
    relative: float = 0.5
    periods: int = 1
    margin: float = 0.05

    def __post_init__(self):
        as_positive(self.threshold, "Detection.threshold")
        as_positive(self.relative, "Detection.relative", allow_zero=True)
        as_whole(self.periods, "Detection.periods", low=1, high=1000)
        as_positive(self.margin, "Detection.margin", allow_zero=True)


@dataclass(frozen=True)
class Estimator:
    """How the robots estimate the group state from the node's broadcasts (all robots receive the
    same broadcasts and hold the same plan, so they all hold the same estimate).

    Each control period the estimate is predicted by the law the robots applied: one Euler step
    of ``u_i = mu_dot + A (q_i - mu_b)`` maps every robot by ``q -> (I + Tc A) q + Tc (mu_dot - A
    mu_b)``, so the moments of robots that obey follow it exactly (``mu -> M mu + c``, ``Sigma ->
    M Sigma M^T``). The newest broadcast, measured d periods ago, corrects the estimate for that
    period by ``gain`` times its innovation, and the corrected estimate is moved on to now by the
    law's maps of the d periods since (exact: a delay costs nothing but the d newest
    measurements). The law is evaluated at the estimate and the plan's command there. When the
    counted robots change the estimate restarts from the first broadcast of the new group (until
    then the broadcast is used as received), averaging the first n broadcasts (gain 1/n until it
    reaches ``gain``).

    ``gain = 1`` (the default) uses each broadcast as received (extrapolated over the delay), as
    :func:`groupplan.track` does. A smaller gain averages white broadcast noise: its variance in
    the estimate is ``gain / (2 - gain)`` of the broadcast's (0.11 at 0.2), at the price of a lag of
    about ``Tc / gain`` when the group does not move as the law says (a robot stuck but not yet
    declared)."""

    gain: float = 1.0

    def __post_init__(self):
        as_real(self.gain, "Estimator.gain", low=0.0, high=1.0)
        if self.gain <= 0.0:
            raise InputError(f"Estimator.gain must be in (0, 1]; got {self.gain!r} (0 would never use a broadcast)")


@dataclass
class ExecutionResult(KeepsPromises):
    """Outcome of :func:`execute`.

    Attributes
    ----------
    t, g : (M + 1,), (M + 1, n) ndarray
        Control instants and the counted robots' group state there.
    energy : float
        Total ``integral sum_i |u_i|^2 dt`` of every moving robot.
    detections : list of (t, robot, kind)
        ``kind`` is "stuck" or "lost", ``t`` when the node declared it.
    replans : list of dict
        Each re-plan: when, why, how long it took, its status ("skipped" for a scheduled re-plan
        that would have lowered the buffer, with the reason in "error"), whether it met its
        deadline and was used.
    held : bool
        A re-planned mission was infeasible and the group was held where it was.
    rejected_broadcasts : int
        Broadcasts that noise took outside G (a spread not positive definite): the robots ignored
        them and kept the last one they could use (or stood still before any).
    hold_reason : str
    obstacles : list of (centre, radius, robot)
        The discs the stuck robots became (re-plans keep every counted robot clear of them).
    promises : list of Promise
        Free space and separation (the counted robots, and against the stuck ones, at every
        step), target (the counted group), robots (none lost or stuck), deadlines (none missed).
    """

    t: np.ndarray
    g: np.ndarray
    energy: float
    nominal_energy: float
    detections: list
    replans: list
    held: bool
    hold_reason: str
    min_clearance: float
    closest_pair: float
    target_error: float
    q_final: np.ndarray
    counted: np.ndarray
    rejected_broadcasts: int = 0
    promises: list = field(default_factory=list)
    obstacles: list = field(default_factory=list)

    def replan_times(self):
        """Seconds of every re-plan solved (not the first plan, not the skipped ones)."""
        return np.array([r["seconds"] for r in self.replans if r["reason"] != "start" and r["status"] != "skipped"])

    def summary_row(self):
        times = self.replan_times()
        reached = self.target_error <= TARGET_TOLERANCE
        safe = all(p.kept for p in self.promises if p.name in ("free space", "separation"))
        return {"status": "held" if self.held else "ok", "passed": self.passed, "reached": bool(reached), "safe": safe,
                "broken": ",".join(p.name for p in self.broken), "energy_ratio": self.energy / self.nominal_energy,
                "target_error": self.target_error, "min_clearance": self.min_clearance,
                "closest_pair": self.closest_pair, "detections": len(self.detections),
                "hold_reason": self.hold_reason[:300], "rejected_broadcasts": self.rejected_broadcasts, "replans": len(times),
                "skipped": sum(1 for r in self.replans if r["status"] == "skipped"), "missed_deadlines": sum(1 for r in self.replans if r.get("missed")),
                "replan_median_s": float(np.median(times)) if times.size else math.nan,
                "replan_p99_s": float(np.percentile(times, 99)) if times.size else math.nan}

    def __repr__(self):
        state = "passed" if self.passed else "BROKEN: " + ", ".join(p.name for p in self.broken)
        return (f"ExecutionResult({state}, {len(self.replans)} plans, {len(self.detections)} detections, "
                f"held={self.held}, energy={self.energy:.6g})")


class _Run:
    """The state of an executing mission between control periods."""

    def __init__(self, mission, plan, faults, Tc, gains, detection, replan_knots, deadline, estimator=None):
        self.m, self.faults, self.Tc, self.gains, self.det = mission, faults, Tc, gains, detection
        self.est = estimator if estimator is not None else Estimator()
        self.g_hat = None  # the robots' estimate of g now (with Estimator.gain < 1)
        self.lagged = None  # (period, estimate) at the period of the newest broadcast used
        self.maps = {}  # period -> (M, c): the affine map the law applied to every robot then
        self.est_group = None  # the counted robots the estimate is of
        self.samples = 0
        self.true_radius, self.buffer = mission.robot_radius, 0.0
        self.ab = mission.abstraction
        n = mission.n_robots
        self.q = mission.q0.copy()
        self.stuck_true, self.drops = faults.checked(n, 2)
        self.drop_k = 0
        self.reporting = np.ones(n, bool)
        self.frozen = np.zeros(n, bool)  # stuck (a fault) or dropped: they do not move
        self.declared = np.zeros(n, bool)  # stuck or lost, as the node declared
        self.mismatch = np.zeros(n, int)
        self.u_prev = np.zeros_like(self.q)
        self.q_prev = self.q.copy()
        self.rng = np.random.default_rng(faults.seed)
        self.history = []
        self.last_valid = None  # the last broadcast the robots could use
        self.rejected = 0  # broadcasts outside G the robots ignored
        self.plan, self.plan_t0 = plan, 0.0
        self.knot_h = plan.knot_spacing
        self.per_knot = int(round(self.knot_h / Tc))
        self.replan_knots, self.deadline = replan_knots, deadline
        self.obstacles = []
        self.detections, self.replans = [], [{"t": 0.0, "reason": "start", "seconds": plan.solve_time,
                                              "status": plan.status, "used": True, "missed": False, "n": n}]
        self.pending = False
        # the buffered radius and separation scheduled re-plans hold the robots to (all of the buffer
        # until a detection re-plan had to take less)
        self.in_force = (mission.robot_radius, mission.constraints.separation)
        self.held, self.hold_reason = False, ""
        self.paused = False  # a robot declared stuck or lost and not yet planned around
        self.energy = 0.0
        self.worst_clear, self.clear_where = np.inf, ""
        self.worst_pair, self.pair_where = np.inf, ""
        self.last = None  # the last instant's positions, clearances (inf: not counted) and robots present
        self.speed2 = 0.0  # the largest squared speed any robot was commanded
        self.widest, self.widest_where = 0.0, ""
        floor = mission.constraints.min_eigenvalue
        self.flat = Degeneracy(floor) if floor is not None else None  # lambda_min of the counted robots

    # ---------------------------------------------------------------- faults and detection
    def _faults_at(self, t):
        while self.drop_k < len(self.drops) and self.drops[self.drop_k][0] <= t + 1e-12 * self.Tc:
            ids = self.drops[self.drop_k][1]
            self.reporting[ids] = False
            self.frozen[ids] = True
            self.drop_k += 1
        if self.stuck_true.any() and t >= self.faults.stuck_at - 1e-12 * self.Tc:
            self.frozen |= self.stuck_true

    def _detect(self, t):
        counted = ~self.declared
        lost = counted & ~self.reporting
        for i in np.flatnonzero(lost):
            self.detections.append((t, int(i), "lost"))
        self.declared |= lost
        self.paused |= bool(lost.any())  # the old plan is for a group that no longer exists
        if t > 0:
            v = (self.q - self.q_prev) / self.Tc
            miss = np.linalg.norm(v - self.u_prev, axis=1)
            limit = self.det.threshold + self.det.relative * np.linalg.norm(self.u_prev, axis=1)
            watch = ~self.declared
            self.mismatch = np.where(watch & (miss > limit), self.mismatch + 1, 0)
            for i in np.flatnonzero(watch & (self.mismatch >= self.det.periods)):
                self.detections.append((t, int(i), "stuck"))
                self.declared[i] = True
                self.paused = True
                self.obstacles.append((self.q[i].copy(), self._stuck_radius(i), int(i)))
        if lost.any() or len(self.detections) and self.detections[-1][0] == t:
            self.pending = True

    def _stuck_radius(self, i):
        """The disc stuck robot i becomes: its radius plus ``Detection.margin`` and, with a
        separation, large enough that a robot planned clear of it (by the radius re-plans use)
        keeps the separation from it, which is what the run's separation promise measures. Never
        larger than the counted robots' present distance allows (asking for more makes the
        re-plan's start infeasible), nor smaller than the promise needs."""
        r_plan = self.true_radius if self.buffer else self.m.robot_radius  # what _remaining plans with
        want = self.true_radius + self.det.margin
        floor = self.true_radius
        sep = self.m.constraints.separation
        if sep is not None:
            want = max(want, sep - r_plan)  # the planned separation (the buffer included)
            floor = max(floor, sep - self.buffer - r_plan)  # the promised one
        others = ~self.declared
        others[i] = False
        if others.any():
            room = float(np.sqrt(np.min(np.sum((self.q[others] - self.q[i]) ** 2, axis=1)))) - r_plan
            want = min(want, room - 1e-6 * self.m.workspace.extent)
        radius = max(floor, want)
        return radius if radius > 0 else 1e-3 * self.m.workspace.extent

    # ---------------------------------------------------------------- re-planning
    def _remaining(self, t):
        """The rest of the mission from the counted robots' measured positions."""
        m = self.m
        counted = ~self.declared
        ws = m.workspace
        from .geometry import Disc

        discs = [*ws.discs, *[Disc(c, r, name=f"stuck robot {i}") for c, r, i in self.obstacles]]
        workspace = Workspace(bounds=ws.bounds, corridor=ws.cells, discs=discs, polygons=ws.polygons)
        T_left = m.T - t
        K_left = max(1, int(round(T_left / self.knot_h)))
        waypoints = [w.__class__(w.t - t, w.mu, w.Sigma, w.sigma, w.region) for w in m.waypoints if w.t > t + 1e-9]
        # the buffer is a target, not a condition on the measured start: a re-plan asks for as much
        # of it as the robots have now (never less than the mission's own separation)
        c, q = m.constraints, self.q[counted]
        changes = {}
        self._have = (m.robot_radius, c.separation)  # the buffered radius and separation the robots have now
        if self.buffer:
            # the clearance buffer likewise: as much of it as the robots have now, each robot from
            # the walls and the group (its hull, which the plan keeps on one side of each obstacle)
            # from every obstacle
            room = self._room(workspace, q)
            have_r = self.true_radius + min(0.5 * self.buffer, max(0.0, room))
            room -= BUFFER_SLACK * 0.5 * self.buffer
            changes["robot_radius"] = self.true_radius + min(0.5 * self.buffer, max(0.0, room))
            self._have = (have_r, c.separation)
        if self.buffer and c.separation is not None:
            from scipy.spatial import cKDTree

            l_min = float(cKDTree(q).query(q, k=2)[0][:, 1].min())
            true_sep = c.separation - self.buffer
            sep = max(true_sep, min(c.separation, l_min - BUFFER_SLACK * self.buffer))
            changes["constraints"] = c.replace(separation=sep)
            # robots that may come as close as sep are at most sep / 2 in radius (a mission's rule)
            changes["robot_radius"] = max(self.true_radius, min(changes["robot_radius"], 0.5 * sep))
            have_sep = max(true_sep, min(c.separation, l_min))
            self._have = (max(self.true_radius, min(self._have[0], 0.5 * have_sep)), have_sep)
        return m.replace(robots=q, T=T_left, workspace=workspace, waypoints=waypoints,
                         solver=m.solver.replace(intervals=K_left), name=f"{m.name} (t = {t:.3g})", **changes)

    def _lower_buffer(self):
        """How much less of the buffer the robots have now (as :meth:`_remaining` measured it,
        before the slack a re-plan leaves) than the node holds them to, as a phrase; empty when
        nothing. The node holds them to the whole buffer until a detection re-plan had to take
        less."""
        (radius, sep), (have_r, have_sep) = self.in_force, self._have
        hair = 1e-5 * self.m.workspace.extent  # _room's own hair, and rounding
        out = []
        if have_r < radius - hair:
            out.append(f"room for a robot radius of {have_r:.4g} < {radius:.4g}")
        if sep is not None and have_sep < sep - hair:
            out.append(f"closest pair {have_sep:.4g} < {sep:.4g}")
        return (" and ".join(out) + " (the robots now)") if out else ""

    def _room(self, workspace, q):
        """How much more than the true radius the counted robots q have now: the smallest clearance
        of a robot (walls and obstacles) and of their hull from each obstacle, less a hair."""
        from .planner.enclosure import hull_of
        from .planner.precheck import convex_gap

        room = float(workspace.clearance(q, self.true_radius).min())
        if workspace.obstacles:
            mu = q.mean(axis=0)
            hull = hull_of(q - mu)[0] + mu
            room = min(room, min(convex_gap(hull, o) for o in workspace.obstacles) - self.true_radius)
        return room - 1e-6 * workspace.extent

    def _replan(self, t, reason):
        from .planner import GroupOCP

        t0 = time.perf_counter()
        entry = {"t": t, "reason": reason, "n": int((~self.declared).sum())}
        try:
            rest = self._remaining(t)
            lower = self._lower_buffer()
            if reason == "schedule" and lower:
                # nothing new is in the way, and the plan in force keeps more margin than a re-plan
                # from here could: it stays (re-planning would ratchet the buffer down each time
                # noise brings a robot nearer a wall, and the next error would start from there)
                entry.update(status="skipped", seconds=time.perf_counter() - t0, missed=False, used=False,
                             error=f"not re-planned: {lower}; the plan in force keeps more")
                self.replans.append(entry)
                return
            done = int(round(self.plan_t0 / self.knot_h))
            k_now = int(round(t / self.knot_h)) - done  # knots of the current plan already flown
            cells = self.plan.cells[k_now:] if k_now < len(self.plan.cells) else None
            ocp = GroupOCP(rest)
            new = ocp.solve(schedule=cells if cells is not None and len(cells) == ocp.K else None,
                            warm_start=_shifted(self.plan, k_now, rest))
            entry.update(status=new.status)
        except GroupPlanError as exc:
            new = None
            entry.update(status="infeasible", error=str(exc)[:300])
        entry["seconds"] = time.perf_counter() - t0
        entry["missed"] = entry["seconds"] > self.deadline
        entry["used"] = new is not None and not entry["missed"]
        self.replans.append(entry)
        if entry["used"]:
            self.plan, self.plan_t0 = new, t
            if reason == "detection":  # what the robots had is what later re-plans are held to
                (r0, s0), (r1, s1) = self.in_force, self._have
                self.in_force = (min(r0, r1), None if s0 is None else min(s0, s1))
            self.paused = False
        elif new is None and reason == "detection":  # the old plan runs into the stuck robot
            self.held, self.hold_reason = True, f"re-plan at t = {t:.4g} ({reason}) failed: {entry['error']}"
        # a scheduled re-plan that fails leaves the old plan in force: nothing new is in its way
        # a late answer to a detection is tried again at the next knot (the old plan meanwhile)
        self.pending = reason == "detection" and entry["missed"] and not self.held

    # ---------------------------------------------------------------- one period
    def _group_left(self, t, counted):
        """Whether the counted robots still form a group (enough of them, not degenerate); if not,
        hold from now on and say why."""
        if self.held and self.hold_reason.startswith("no robots left"):
            return False
        n = int(counted.sum())
        why = None
        if n < 2:
            why = f"{n} counted"
        else:
            try:
                self.ab.check_nondegenerate(*self.ab.moments(self.q[counted])[:2], name="the counted robots")
            except GroupPlanError as exc:
                why = str(exc)
        if why is None:
            return True
        self.held = True
        self.hold_reason = (f"no robots left to form a group at t = {t:.4g} ({why}; the rest lost or stuck): the "
                            f"group is held")
        self.u_prev = np.zeros_like(self.q)
        return False

    def _moved(self, g, k_from, k_to):
        """g moved by the law's maps of the periods k_from .. k_to - 1 (exact for robots that obey;
        a period without a map is one in which the robots stood still)."""
        ab = self.ab
        for j in range(k_from, k_to):
            if j in self.maps:
                M, c = self.maps[j]
                mu, S = ab.unpack(g)
                g = ab.pack_spread(M @ mu + c, ab.moved_spread(S, M))
        return g

    def _estimate(self, k, g_b, k_b, key_b, counted):
        """The robots' estimate of g at period k (:class:`Estimator`). The broadcast g_b was
        measured at period k_b of the counted robots ``key_b``: the estimate for k_b (the last one
        moved on by the law's maps) is corrected by the gain times g_b's innovation, then moved on
        to k by the maps of the periods in between, so a delay is taken into account exactly.
        Restarts (averaging the first n broadcasts) when the counted robots change; None while the
        newest broadcast is of another group, or when the estimate leaves G (the caller's
        fallbacks apply)."""
        ab = self.ab
        key = counted.tobytes()
        if key_b != key:  # a broadcast of the group before a declaration: not of these robots
            self.lagged = None
            return None
        if self.lagged is None or self.est_group != key:
            self.est_group, self.samples, post = key, 1, g_b
        else:
            k_lag, g_lag = self.lagged
            prior = self._moved(g_lag, k_lag, k_b)
            self.samples += 1  # the first broadcasts after a restart are averaged (gain 1/n) down to the gain
            post = prior + max(self.est.gain, 1.0 / self.samples) * (g_b - prior)
            if not ab.spread_valid(ab.unpack(post)[1])[0]:
                post = prior
        now = self._moved(post, k_b, k)
        if not (ab.spread_valid(ab.unpack(post)[1])[0] and ab.spread_valid(ab.unpack(now)[1])[0]):
            self.lagged = None
            return None
        self.lagged, self.g_hat = (k_b, post), now
        for j in [j for j in self.maps if j < k_b]:  # no broadcast older than k_b comes
            del self.maps[j]
        return now

    def _command(self, t, g):
        if self.held or self.paused:
            return np.zeros(self.ab.size)
        tau = t - self.plan_t0
        return self.gains.matrix @ (self.plan(tau) - g) + self.plan.rate(tau)

    def _monitor(self, t):
        """Free space, separation, grouping and lambda_min at the instant t, and free space and
        separation on the straight way there from the last instant (each robot holds its velocity
        over a period): a robot can cross a corner of an obstacle, or two robots pass closer,
        between two instants."""
        ws, r = self.m.workspace, self.true_radius
        counted = ~self.declared & self.reporting
        qc = self.q[counted]
        clear = np.full(self.q.shape[0], np.inf)
        if qc.shape[0]:
            c = ws.clearance(qc, r)
            clear[counted] = c
            i = int(np.argmin(c))
            if c[i] < self.worst_clear:
                self.worst_clear, self.clear_where = float(c[i]), f"robot {int(np.flatnonzero(counted)[i])} at t = {t:.4g}"
        phys = counted | (self.frozen & self.reporting)  # the stuck ones are still there; the lost ones are not known
        if self.last is not None:
            self._between(t, ws, r, clear, phys)
        self.last = (self.q.copy(), clear, phys)
        if self.flat is not None and counted.sum() >= 2:
            self.flat(t, qc, np.flatnonzero(counted))
        if self.m.constraints.grouping is not None and counted.sum() >= 2:
            wide = diameter(qc)
            if wide > self.widest:
                self.widest, self.widest_where = wide, f"t = {t:.4g}"
        if phys.sum() >= 2:
            from scipy.spatial import cKDTree

            pts = self.q[phys]
            dist, idx = cKDTree(pts).query(pts, k=2)
            j = int(np.argmin(dist[:, 1]))
            if dist[j, 1] < self.worst_pair:
                ids = np.flatnonzero(phys)
                self.worst_pair = float(dist[j, 1])
                self.pair_where = f"robots {ids[j]} and {ids[idx[j, 1]]} at t = {t:.4g}"

    def _between(self, t, ws, r, clear, phys):
        """The segments from the last instant: the robots counted at both whose two clearances
        do not rule a cut out (along a segment of length L the clearance is at least (c0 + c1 -
        L) / 2, 1-Lipschitz) tested exactly; the pairs present at both that can come closer than
        the separation (or than the closest pair so far), by their exact closest approach."""
        q0, c0, phys0 = self.last
        limit = -ws.tolerance
        both = np.flatnonzero(np.isfinite(c0) & np.isfinite(clear))
        step = np.linalg.norm(self.q[both] - q0[both], axis=1)
        suspect = both[(c0[both] + clear[both] - step) / 2 < limit]
        if suspect.size:
            cut = segments_outside(ws, q0[suspect], self.q[suspect], r, limit)
            if cut is not None and cut[1] < self.worst_clear:
                self.worst_clear = cut[1]
                self.clear_where = (f"robot {int(suspect[cut[2]])} at {np.round(cut[3], 4).tolist()} between "
                                    f"t = {t - self.Tc:.4g} and {t:.4g}")
        moving = np.flatnonzero(phys & phys0)
        if moving.size >= 2:
            sep = self.m.constraints.separation
            reach = min(self.worst_pair, sep if sep is not None else np.inf)
            if np.isfinite(reach):
                close = pairs_between(q0[moving], self.q[moving], reach)
                if close is not None and close[0] < self.worst_pair:
                    d, i, j, s = close
                    self.worst_pair = d
                    self.pair_where = (f"robots {moving[min(i, j)]} and {moving[max(i, j)]} at t = "
                                       f"{t - (1 - s) * self.Tc:.4g} (between two instants)")

    def period(self, k):
        t = k * self.Tc
        self._faults_at(t)
        self._detect(t)
        on_knot = k % self.per_knot == 0 and k > 0
        knot = k // self.per_knot
        if on_knot and not self.held and (self.pending or (self.replan_knots and knot % self.replan_knots == 0)):
            self._replan(t, "detection" if self.pending else "schedule")
        counted = ~self.declared
        if not self._group_left(t, counted):  # nothing to measure or to move: the group is held
            self._monitor(t)
            self.measured = self.q[:0]
            return np.full(self.ab.size, np.nan)
        qc = self.measured = self.q[counted]  # the robots g is measured from, at t
        mu, Sigma, _ = self.ab.moments(qc)
        g = self.ab.pack(mu, Sigma)
        f = self.faults
        g_meas = g + (self.rng.normal(scale=f.broadcast_noise, size=g.size) if f.broadcast_noise else 0.0)
        cmd = self._command(t, g_meas)
        self.history.append((g_meas, cmd, k, counted.tobytes()))
        g_b, cmd_b, k_b, key_b = self.history[max(0, len(self.history) - 1 - f.delay)]
        del self.history[: max(0, len(self.history) - 1 - f.delay)]
        g_now = g_b + f.delay * self.Tc * cmd_b  # extrapolated to now
        mu_b, S_b = self.ab.unpack(g_now)
        estimate = self._estimate(k, g_b, k_b, key_b, counted) if self.est.gain < 1.0 else None
        if estimate is not None:  # the law and the plan's command at the robots' estimate
            mu_b, S_b = self.ab.unpack(estimate)
            cmd_b = self._command(t, estimate) if f.predict else cmd_b
        elif not self.ab.spread_valid(S_b)[0]:
            mu_b, S_b = self.ab.unpack(g_b)
        elif f.delay and f.predict:  # the robots hold the plan and a clock: its command now, at the prediction
            cmd_b = self._command(t, g_now)
        if self.ab.spread_valid(S_b)[0]:
            self.last_valid = (mu_b, S_b, cmd_b)
        else:  # noise took the broadcast outside G: the robots keep the last one they could use
            self.rejected += 1
            mu_b, S_b, cmd_b = self.last_valid if self.last_valid is not None else (mu_b, None, None)
        if S_b is None:  # nothing usable yet: stand still
            mu_dot, A = np.zeros(self.q.shape[1]), np.zeros((self.q.shape[1],) * 2)
        else:
            mu_dot, A = self.ab.gain(mu_b, S_b, cmd_b)
        # the law's step as one affine map of every robot (what the estimate is moved on by)
        if self.est.gain < 1.0:
            self.maps[k] = (np.eye(A.shape[0]) + self.Tc * A, self.Tc * (mu_dot - A @ mu_b))
        # the law's command for every robot the node counts (what it expects them to do); the
        # robots that cannot move (stuck, dropped) do not
        u_cmd = np.where(counted[:, None], mu_dot + (self.q - mu_b) @ A.T, 0.0)
        u = np.where(self.frozen[:, None], 0.0, u_cmd)
        self.u_prev = u_cmd
        self.q_prev = self.q.copy()
        self._monitor(t)
        self.speed2 = max(self.speed2, float(np.max(np.einsum("ij,ij->i", u, u))))
        self.q = self.q + self.Tc * u
        self.energy += self.Tc * float(np.sum(u**2))
        return g


def execute(mission: Mission, *, replan_every: float | None = None, faults: Faults | None = None,
            control_period: float | None = None, gains: Gains | None = None, detection: "Detection | None" = None,
            buffer: float = 0.0, deadline: float | None = None,
            estimator: "Estimator | None" = None) -> "ExecutionResult":
    """Run a mission closed-loop with fault detection and receding-horizon re-planning.

    Parameters
    ----------
    mission : Mission
        With a fixed horizon.
    replan_every : float, optional, keyword-only
        Seconds between scheduled re-plans: a whole number of the first plan's knot spacing, at
        most T (anything else is refused, not rounded); None: re-plan only after a detection.
    faults : Faults, optional, keyword-only
    control_period : float, optional, keyword-only
        Default: the largest <= 0.01 s dividing the knot spacing.
    gains : Gains, optional, keyword-only
        Default: the mission's.
    detection : Detection, optional, keyword-only
    buffer : float, keyword-only
        Plan (and re-plan) with the separation and the robots' diameter this much larger than the
        mission's (m): room for measurement noise and delay (the clearance from walls and
        obstacles grows by half of it). A re-plan asks for as much of the buffer as the robots
        have at its start, never less than the mission's own values, against which the promises
        are checked.
    deadline : float, optional, keyword-only
        Wall-clock seconds a re-plan may take before it is a missed deadline (the old plan stays
        in force). Default: the re-planning period (one knot spacing without scheduled re-plans).
        ``math.inf`` makes the run independent of the machine's speed and load (every re-plan is in
        time): what tests and replayable campaigns use.
    estimator : Estimator, optional, keyword-only
        How the robots estimate g from the broadcasts (default: each broadcast as received).

    Returns
    -------
    ExecutionResult
    """
    if not isinstance(mission, Mission) or mission.T is None:
        raise InputError("execute needs a groupplan.Mission with a fixed horizon T")
    faults = faults if faults is not None else Faults()
    detection = detection if detection is not None else Detection()
    gains = gains if gains is not None else Gains(mission.tracking.K_mu, mission.tracking.k_sigma,
                                                  abstraction=mission.abstraction)
    for name, value, kind in (("faults", faults, Faults), ("detection", detection, Detection), ("gains", gains, Gains)):
        if not isinstance(value, kind):  # checked before the first plan, not at the first use
            raise InputError(f"{name} must be a groupplan.{kind.__name__}; got {type(value).__name__}")
    faults.check_times(mission.T)
    faults.checked(mission.n_robots, 2)
    as_positive(buffer, "buffer", allow_zero=True)
    if estimator is not None and not isinstance(estimator, Estimator):
        raise InputError(f"estimator must be a groupplan.Estimator; got {type(estimator).__name__}")
    planned = _buffered(mission, buffer)
    Tc, replan_knots, deadline = check_timing(mission, control_period=control_period, replan_every=replan_every,
                                              deadline=deadline, detection=detection)
    plan = plan_mission(planned)
    run = _Run(planned, plan, faults, Tc, gains, detection, replan_knots, deadline, estimator)
    run.true_radius, run.buffer = mission.robot_radius, float(buffer)
    steps = int(round(mission.T / Tc))
    gs = np.empty((steps + 1, mission.abstraction.size))
    at_waypoint = {int(round(w.t / Tc)): None for w in mission.waypoints}
    for k in range(steps):
        gs[k] = run.period(k)
        if k in at_waypoint:
            at_waypoint[k] = run.measured  # the counted robots at t = k Tc, where gs[k] was measured
    counted = ~run.declared
    run._monitor(mission.T)
    if run._group_left(mission.T, counted):
        mu, Sigma, _ = mission.abstraction.moments(run.q[counted])
        gs[-1] = mission.abstraction.pack(mu, Sigma)
        target_error = state_error(mission, mission.target, *mission.abstraction.unpack(gs[-1]), run.q[counted])[0]
    else:
        gs[-1], target_error = np.nan, math.inf
    at_waypoint[steps] = run.q[counted]
    promises = _promises(mission, run, target_error, deadline)
    if mission.waypoints:
        promises.append(waypoint_promise(mission, np.arange(steps + 1) * Tc, gs, at_waypoint.get))
    return ExecutionResult(t=np.arange(steps + 1) * Tc, g=gs, energy=run.energy, nominal_energy=plan.energy,
                           detections=run.detections, replans=run.replans, held=run.held, hold_reason=run.hold_reason,
                           min_clearance=run.worst_clear, closest_pair=run.worst_pair, target_error=target_error,
                           q_final=run.q, counted=counted, rejected_broadcasts=run.rejected, promises=promises,
                           obstacles=run.obstacles)


def _buffered(mission, buffer):
    """The mission as first planned: ``buffer`` more separation and robot diameter."""
    if not buffer:
        return mission
    c = mission.constraints
    try:
        return mission.replace(robot_radius=mission.robot_radius + 0.5 * buffer,
                               constraints=c.replace(separation=(c.separation or 2 * mission.robot_radius) + buffer))
    except InputError as exc:  # the buffered mission is not one: say that the buffer made it so
        raise InputError(f"buffer = {buffer:g} m (planned with separation and robot diameter that much larger) "
                         f"makes the mission invalid: {exc}", key="buffer") from None


def check_timing(mission, *, control_period=None, replan_every=None, deadline=None, detection=None, names=None):
    """The timing of :func:`execute` on ``mission`` (a fixed horizon), checked before anything is
    planned: the control period (dividing the knot spacing T / intervals), the knots between
    scheduled re-plans, the re-plans' deadline (s), and a detection window within the run.
    Returns ``(control period, re-plan knots, deadline)``; raises :class:`InputError` naming the
    argument (as ``names`` calls it: the command line's flags)."""
    names = {"detection.periods": "detection.periods", **(names or {})}
    if not isinstance(mission, Mission) or mission.T is None:
        raise InputError("execute needs a groupplan.Mission with a fixed horizon T")
    knot_h = mission.T / mission.solver.intervals
    if control_period is not None:
        Tc = as_positive(control_period, "control_period")
    else:
        Tc = mission.tracking.control_period or dividing_period(knot_h)
    if not divides(Tc, knot_h):
        raise InputError(f"control_period = {Tc:g} s must divide the knot spacing {knot_h:g} s (re-plans start on "
                         f"knots): use {dividing_period(knot_h, min(Tc, knot_h)):g} s or another divisor",
                         key="tracking.control_period")
    replan_knots = 0
    if replan_every is not None:  # re-plans start on knots: a period that is not a whole number of them is refused
        every = as_positive(replan_every, "replan_every")
        if not divides(knot_h, every) or every > mission.T * (1 + 1e-9):
            raise InputError(f"replan_every must be a whole number of the plan's knot spacing {knot_h:g} s, from "
                             f"{knot_h:g} s to T = {mission.T:g} s (re-plans start on knots); got {every:g}",
                             key="replan_every")
        replan_knots = int(round(every / knot_h))
    periods = (detection or Detection()).periods
    if periods * Tc > mission.T * (1 + 1e-9):  # then no robot could ever be declared
        raise InputError(f"{names['detection.periods']} = {periods} control periods of {Tc:g} s ({periods * Tc:g} s) outlast "
                         f"the run (T = {mission.T:g} s): no robot could be declared stuck; use at most "
                         f"{int(mission.T / Tc + 1e-9)}", key="detection.periods")
    if deadline is None:
        deadline = replan_knots * knot_h if replan_knots else knot_h
    elif deadline != math.inf:
        deadline = as_positive(deadline, "deadline")
    return Tc, replan_knots, deadline


def _promises(mission, run, target_error, deadline):
    """Every promise of the mission, checked on the executed run (the mission's own separation,
    radius and limits, not the buffered ones it was planned with)."""
    tol = mission.workspace.tolerance
    c = mission.constraints
    # each detail says what happened, kept or broken (a kept promise's read like a violation)
    clear_ok = run.worst_clear >= -tol
    out = [Promise("free space", clear_ok, run.worst_clear, -tol, math.nan, 0,
                   f"{'every counted robot in the free space; the closest' if clear_ok else 'a counted robot left the free space; the worst'}"
                   f" clearance {run.worst_clear:.4g} ({run.clear_where})")]
    if c.separation is not None:
        ok = run.worst_pair >= c.separation - tol
        out.append(Promise("separation", ok, run.worst_pair - c.separation, -tol, math.nan, 0,
                           f"closest pair {run.worst_pair:.4g} {'>=' if ok else '<'} {c.separation:g} ({run.pair_where})"))
    if c.max_speed is not None:
        fastest = math.sqrt(run.speed2)
        ok = fastest <= c.max_speed * (1 + 1e-6)
        out.append(Promise("speed", ok, c.max_speed - fastest, 0.0, math.nan, 0,
                           f"the fastest robot was commanded {fastest:.6g} {'<=' if ok else '>'} {c.max_speed:g}"))
    if c.grouping is not None:
        ok = run.widest <= c.grouping * (1 + 1e-6)
        out.append(Promise("grouping", ok, c.grouping - run.widest, 0.0, math.nan, 0,
                           f"widest pair {run.widest:.6g} {'<=' if ok else '>'} {c.grouping:g} ({run.widest_where})"))
    if run.flat is not None:
        f = run.flat
        out.append(Promise("degeneracy", f.worst >= f.limit, f.worst, f.limit, f.t_worst, f.count,
                           f"{f.count} control periods with lambda_min(Sigma) of the counted robots under "
                           f"{c.min_eigenvalue:g} ({f.where})"))
    out.append(Promise("target", target_error <= TARGET_TOLERANCE and not run.held, -target_error, -TARGET_TOLERANCE,
                       mission.T, 0, run.hold_reason or f"the counted robots missed the target by {target_error:.3g}"))
    lost = [d for d in run.detections if d[2] == "lost"]
    stuck = [d for d in run.detections if d[2] == "stuck"]
    out.append(Promise("robots", not run.detections, -float(len(run.detections)), 0.0, math.nan, len(run.detections),
                       f"{len(lost)} robots lost and {len(stuck)} declared stuck: "
                       f"{[(round(t, 3), i, kind) for t, i, kind in run.detections][:8]}"))
    missed = sum(1 for r in run.replans if r.get("missed"))
    out.append(Promise("deadlines", missed == 0, -float(missed), 0.0, math.nan, missed,
                       f"{missed} re-plans slower than their deadline ({deadline:g} s)"))
    return out


def _shifted(plan, k, mission):
    """The rest of a plan from its knot k, as a warm start for the re-planned mission (the map
    taken relative to knot k, where the re-plan starts; the mean shifted to the measured one)."""
    from .planner import Plan

    if k >= plan.K or plan.K - k != mission.solver.intervals:
        return None
    inv = np.linalg.inv(plan.Phi[k])
    mu0 = mission.abstraction.moments(mission.q0)[0]
    return Plan(times=plan.times[k:] - plan.times[k], mu=plan.mu[k:] - plan.mu[k] + mu0, Phi=plan.Phi[k:] @ inv,
                Sigma0=mission.abstraction.moments(mission.q0)[1], abstraction=plan.abstraction,
                n_robots=mission.n_robots, energy=0.0, status="optimal")

