"""Numerical verification of a plan against its mission, and of the paper's claims.

``groupplan.verify(mission, plan, run)`` runs checks that each compare the code with something
independent and each can fail (every one has a test that breaks it):

Checks of the plan against the mission (computed from every robot's planned straight segments,
not from the plan's own group formulas):

* ``plan_target``: the planned robots' moments at T and at every waypoint equal the mission's
  (or every robot is in the target region);
* ``plan_free_space``: every robot's segment of every interval lies in the union of the corridor's
  cells and clear of every obstacle (exact segment tests, every robot);
* ``plan_separation``: the exact minimum over t of every pair's distance within every interval
  (certified for large N by :func:`groupplan.pairs.closest_pairs`);
* ``plan_speed`` and ``plan_grouping``: every robot's speed per interval, every pair at the knots;
* ``plan_energy``: the robots' own energy ``sum_i sum_j |q_i(t_{j+1}) - q_i(t_j)|^2 / h_j`` equals
  the plan's.

Checks of the law (Proposition 1, eq. 13 / 34):

* ``qp_vs_closed_form``: the QP (cvxpy + OSQP, Clarabel as a second opinion) gives the closed-form
  velocities and energy at every plan knot and at sampled instants of the run;
* ``null_space``: feasible alternatives ``u* + n``, n in ker(dphi), cost exactly |n|^2 more;
* ``decoupling``: moving every other robot with g fixed leaves a robot's velocity unchanged, and
  each robot's law from (q_i, g, g_dot) alone (an independent per-robot formula) equals the
  vectorised one.

Optimality (N <= 20; :mod:`groupplan.fullstate`):

* ``full_state_free``: in free space the optimum over all robot coordinates equals the group
  plan's energy and N W2^2 / T;
* ``full_state_constrained``: with the mission's constraints, per robot and exact over intervals,
  the best full-state motion found; the price of the abstraction is group / full-state (>= 1).

The run (``run``): one check per promise of :func:`groupplan.track`.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ._validate import as_real, as_whole
from .control import decoupled_velocity, qp_velocity, robot_energy
from .errors import GroupPlanError, InputError, SolverError
from .fullstate import FULL_STATE_MAX_ROBOTS, full_state_optimum
from .mission import Mission
from .pairs import BRUTE_FORCE_ROBOTS, all_pairs_minimum, closest_pairs
from .planner import Plan

__all__ = ["Check", "VerificationReport", "verify", "moment_preserving_move", "QP_MAX_ROBOTS"]

#: Largest N for which the QP runs on the whole group; above, on a seeded sample of this many.
QP_MAX_ROBOTS = 2000
#: Relative tolerance of the plan's target and waypoints (IPOPT's constraint tolerance is 1e-8 of
#: the workspace; the moments of the planned robots are recomputed from their positions).
STATE_TOLERANCE = 1e-6


@dataclass
class Check:
    """One verification: a measured value against a tolerance. ``passed`` is None when the check
    could not measure (the full-state reference found no feasible motion in its time): neither a
    pass nor a failure of the plan, and said so in the table."""

    name: str
    value: float
    tolerance: float
    passed: bool | None
    detail: str
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.value, self.tolerance = float(self.value), float(self.tolerance)
        self.passed = None if self.passed is None else bool(self.passed)
        self.extra = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self.extra.items()}

    def to_dict(self):
        return {"value": self.value, "tolerance": self.tolerance, "passed": self.passed, "detail": self.detail,
                **self.extra}


_RESULT = {True: "pass", False: "FAIL", None: "n/a"}


@dataclass
class VerificationReport:
    checks: list

    @property
    def passed(self):
        """No check failed (an inconclusive one is not a failure; see :attr:`inconclusive`)."""
        return all(c.passed is not False for c in self.checks)

    @property
    def failed(self):
        return [c for c in self.checks if c.passed is False]

    @property
    def inconclusive(self):
        return [c for c in self.checks if c.passed is None]

    def __getitem__(self, name):
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def __contains__(self, name):
        return any(c.name == name for c in self.checks)

    def to_dict(self):
        return {c.name: c.to_dict() for c in self.checks}

    def table(self):
        """A readable table, one row per check: the measured value, never only the requirement."""
        rows = [f"{'check':<24} {'measured':>12} {'tolerance':>12}  {'result':<6} detail"]
        for c in self.checks:
            rows.append(f"{c.name:<24} {c.value:>12.4e} {c.tolerance:>12.1e}  {_RESULT[c.passed]:<6} "
                        f"{c.detail}")
        return "\n".join(rows)

    def __repr__(self):
        return f"VerificationReport({len(self.checks)} checks, {'passed' if self.passed else 'FAILED: ' + ', '.join(c.name for c in self.failed)})"


def moment_preserving_move(q, movers, rng, reflections=3):
    """Move the robots ``movers`` without changing their sum and second moments (hence g): a
    product of Householder reflections ``I - 2 w w^T / |w|^2`` with ``sum(w) = 0`` acting on the
    robot index, applied in O(m) each (no m x m matrix)."""
    out = np.array(q, dtype=float)
    X = out[movers]
    for _ in range(reflections):
        w = rng.normal(size=X.shape[0])
        w -= w.mean()
        X = X - (2.0 / (w @ w)) * np.outer(w, w @ X)
    out[movers] = X
    return out


def _rel(a, b):
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def _configurations(mission, plan, run, n_samples):
    """(label, q, g_dot) at every plan knot and at sampled control instants of the run."""
    q0 = mission.q0
    rng = np.random.default_rng(0)
    idx = rng.choice(q0.shape[0], QP_MAX_ROBOTS, replace=False) if q0.shape[0] > QP_MAX_ROBOTS else slice(None)
    knots = plan.robot_positions(plan.times[:-1], q0)[:, idx]
    rates = plan.sample_rates(plan.times[:-1])
    out = [(f"knot {k}", knots[k], rates[k]) for k in range(plan.K)]
    if run is not None:
        sim = run.simulation
        if sim.positions.shape[1] >= mission.dim + 1:
            for k in np.unique(np.linspace(0, sim.g_dot_cmd.shape[0] - 1, n_samples).astype(int)):
                if sim.present[sim.robot_ids].all():
                    out.append((f"run t = {sim.t[k]:.3g}", sim.positions[k], sim.g_dot_cmd[k]))
    return out


# ----------------------------------------------------------------------------- the plan vs the mission
def check_target(mission, plan):
    """The planned robots' moments (from their positions) at T and the waypoints vs the mission."""
    ab = mission.abstraction
    extent = mission.workspace.extent
    worst, where = 0.0, "every state reached"
    for state, t in [(mission.target, plan.T)] + [(w, w.t) for w in mission.waypoints]:
        q = plan.robot_positions([t], mission.q0)[0]
        mu, Sigma, _ = ab.moments(q)
        errs = []
        if state.mu is not None:
            errs.append((float(np.linalg.norm(mu - state.mu)) / extent, f"mean {np.round(mu, 6).tolist()}"))
        if state.spread is not None:
            S = ab.spread_of(Sigma)
            errs.append((float(np.linalg.norm(np.asarray(S) - state.spread) / np.linalg.norm(state.spread)),
                         f"spread {np.round(np.asarray(S), 6).tolist()}"))
        if state.region is not None:
            out = -float(np.min(state.region.signed_clearance(q) - mission.robot_radius))
            errs.append((max(out, 0.0) / extent, f"a robot {max(out, 0.0):.4g} outside {state.region.name}"))
        for e, what in errs:
            if e > worst:
                worst, where = e, f"{state.name} at t = {t:.4g}: {what}"
    return Check("plan_target", worst, STATE_TOLERANCE, worst <= STATE_TOLERANCE,
                 f"planned robots' moments vs the mission: worst relative error {worst:.3g} ({where})")


def check_horizon(mission, plan):
    """The plan's horizon is the mission's (a fixed T), or within its bounds (a free one)."""
    off, tol = plan.horizon_offset(mission)
    wanted = f"T = {mission.T:g}" if mission.T is not None else f"T in {list(mission.T_bounds)}"
    return Check("plan_horizon", off, tol, off <= tol,
                 f"the plan reaches its target at t = {plan.T:.9g}; the mission's horizon is {wanted}")


def check_degeneracy(mission, plan, per_interval=32):
    """``lambda_min`` of the planned robots' covariance over every interval >= the mission's
    ``min_eigenvalue``: the robots move on straight segments, so their covariance at
    ``t = (1 - s) t_j + s t_{j+1}`` is ``Phi(s) Sigma_0 Phi(s)^T`` with Phi linear in s and
    Sigma_0 the start robots' own covariance; at the knots (where the planner holds it) and at
    ``per_interval`` instants of each interval."""
    floor = mission.constraints.min_eigenvalue
    _, Sigma0, _ = mission.abstraction.moments(mission.q0)
    Sigma0 = np.asarray(Sigma0, float)[:2, :2]
    s = np.linspace(0.0, 1.0, per_interval + 1)[:-1]
    Phi = plan.Phi[:, :2, :2]
    P = (1 - s)[None, :, None, None] * Phi[:-1, None] + s[None, :, None, None] * Phi[1:, None]
    P = np.concatenate([P.reshape(-1, 2, 2), Phi[-1:]])
    S = P @ Sigma0 @ np.swapaxes(P, 1, 2)
    lam = np.linalg.eigvalsh(S)[:, 0]
    i = int(np.argmin(lam))
    t = np.concatenate([(plan.times[:-1, None] + s[None] * np.diff(plan.times)[:, None]).ravel(), plan.times[-1:]])[i]
    return Check("plan_degeneracy", float(lam[i]), floor, lam[i] >= floor * (1 - 1e-6),
                 f"smallest eigenvalue of the planned robots' covariance {lam[i]:.6g} at t = {t:.4g} (the knots and "
                 f"{per_interval} instants per interval); required >= {floor:g}")


def check_free_space(mission, plan):
    """Every robot's planned segment of every interval in the free space (exact, per robot)."""
    knots = plan.robot_positions(plan.times, mission.q0)
    ws, r = mission.workspace, mission.robot_radius
    worst_gap, worst_obs, where = 0.0, np.inf, ""
    bad_robots = set()
    for j in range(plan.K):
        gap, obst = ws.segments_clearance(knots[j], knots[j + 1], r)
        i = int(np.argmax(gap))
        if gap[i] > worst_gap:
            worst_gap = float(gap[i])
            where = f"robot {i} leaves the corridor for {gap[i]:.3g} of interval {j} (t = {plan.times[j]:.4g})"
        i = int(np.argmin(obst))
        if obst[i] < worst_obs:
            worst_obs = float(obst[i])
            if worst_gap == 0:
                where = f"robot {i} comes within {obst[i]:.4g} of an obstacle in interval {j} (t = {plan.times[j]:.4g})"
        bad_robots |= set(np.flatnonzero((gap > 0) | (obst < -ws.tolerance)).tolist())
    ok = worst_gap == 0 and worst_obs >= -ws.tolerance
    value = -worst_gap if worst_gap > 0 else (worst_obs if np.isfinite(worst_obs) else 0.0)
    approach = f"closest obstacle approach {worst_obs:.4g}" if np.isfinite(worst_obs) else "no obstacles"
    detail = (f"every robot's segment in the free space at every t; {approach}" if ok else
              f"{len(bad_robots)} robots leave the free space: {where}")
    return Check("plan_free_space", value, -ws.tolerance, ok, detail)


def check_separation(mission, plan):
    """The exact minimum over t of every pair's distance within every interval."""
    sep = mission.constraints.separation
    dev = mission.q0 - mission.q0.mean(axis=0)
    worst, where = np.inf, ""
    for j in range(plan.K):
        if dev.shape[0] <= BRUTE_FORCE_ROBOTS:
            pairs, m, s = all_pairs_minimum(dev, plan.Phi[j], plan.Phi[j + 1])
        else:
            pairs, m, s, bound = closest_pairs(dev, plan.Phi[j], plan.Phi[j + 1], count=1, floor=sep)
        i = int(np.argmin(m))
        if m[i] < worst:
            worst = float(m[i])
            t = plan.times[j] + s[i] * (plan.times[j + 1] - plan.times[j])
            where = f"robots {pairs[i, 0]} and {pairs[i, 1]} at t = {t:.6g}"
    ok = worst >= sep * (1 - 1e-9)
    return Check("plan_separation", worst, sep, ok,
                 f"closest pair over every interval {worst:.6g} ({where}); required >= {sep:g}")


def check_speed(mission, plan):
    vmax = mission.constraints.max_speed
    v = plan.robot_velocities(plan.times[:-1], mission.q0)
    speed = np.sqrt(np.einsum("kni,kni->kn", v, v))
    j, i = np.unravel_index(int(np.argmax(speed)), speed.shape)
    fastest = float(speed[j, i])
    return Check("plan_speed", fastest, vmax, fastest <= vmax * (1 + 1e-6),
                 f"fastest robot {fastest:.9g} (robot {i}, interval {j}); limit {vmax:g}")


def check_grouping(mission, plan):
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist

    D = mission.constraints.grouping
    knots = plan.robot_positions(plan.times, mission.q0)
    hull = ConvexHull(mission.q0).vertices  # the farthest pair is a pair of hull vertices at every knot
    widest = max(float(pdist(q[hull]).max()) for q in knots)
    return Check("plan_grouping", widest, D, widest <= D * (1 + 1e-6),
                 f"widest pair over the knots {widest:.6g} (convex: the knots decide); limit {D:g}")


def check_energy(mission, plan):
    knots = plan.robot_positions(plan.times, mission.q0)
    h = np.diff(plan.times)
    robots = float(np.sum(np.sum((knots[1:] - knots[:-1]) ** 2, axis=(1, 2)) / h))
    rel = abs(robots - plan.energy) / max(plan.energy, 1e-300)
    return Check("plan_energy", rel, 1e-9, rel <= 1e-9,
                 f"robots' own energy {robots:.9g} vs the plan's {plan.energy:.9g}")


#: How much cheaper than the plan a local re-solve from the plan itself may come before the
#: plan is called no local optimum (IPOPT's tolerance on the rounds' last solve, and their
#: certification, leave a few 1e-6 relative).
LOCAL_OPTIMUM_TOLERANCE = 1e-4
#: The local re-solve keeps every variable of the program within this much of the plan's value
#: (relative where the value is over one, in the program's unit of length): 5 cm on a metre
#: formation, 5 % of a map's entries.
LOCAL_RADIUS = 0.05


def plan_checks(mission, plan):
    """Every promise of the mission checked on the plan's own robots: horizon, target and
    waypoints, free space, energy, and the constraints the mission sets (lambda_min,
    separation, speed, grouping)."""
    checks = [check_horizon(mission, plan), check_target(mission, plan), check_free_space(mission, plan),
              check_energy(mission, plan)]
    c = mission.constraints
    if c.min_eigenvalue is not None:
        checks.append(check_degeneracy(mission, plan))
    if c.separation is not None:
        checks.append(check_separation(mission, plan))
    if c.max_speed is not None:
        checks.append(check_speed(mission, plan))
    if c.grouping is not None:
        checks.append(check_grouping(mission, plan))
    return checks


def check_local_optimum(mission, plan):
    """IPOPT re-solves the mission from the plan itself (same K and cells), every variable kept
    within :data:`LOCAL_RADIUS` of the plan (:meth:`GroupOCP.local_solve`): a local optimum
    stays where it is, so a re-solve that lowers the cost (energy, or T for a minimum-time
    mission) by more than :data:`LOCAL_OPTIMUM_TOLERANCE` shows the plan is none. (Every other
    check bounds the plan from one side only: feasible, consistent, not under the full-state
    optimum; a detour of any size passed them. Without the box the re-solve may reach another
    local optimum: from plans that were local optima, ones 3e-4 to 7e-4 cheaper, their maps
    rotated by up to 0.65.) No re-solve to compare with is not a verdict."""
    from .planner import GroupOCP

    time_cost = mission.cost == "time"
    what = "T" if time_cost else "energy"
    ours = plan.T if time_cost else plan.energy
    try:
        again = GroupOCP(mission, intervals=plan.K).local_solve(plan, LOCAL_RADIUS)
    except GroupPlanError as exc:
        return Check("plan_local_optimum", np.nan, LOCAL_OPTIMUM_TOLERANCE, None,
                     f"no re-solve from the plan to compare with ({str(exc)[:200]})")
    if not again.success:
        return Check("plan_local_optimum", np.nan, LOCAL_OPTIMUM_TOLERANCE, None,
                     f"no re-solve from the plan to compare with (IPOPT: {again.ipopt_status})")
    theirs = again.T if time_cost else again.energy
    drop = (ours - theirs) / max(abs(ours), 1e-300)
    verdict = "" if drop <= LOCAL_OPTIMUM_TOLERANCE else ": the plan is not a local optimum"
    return Check("plan_local_optimum", drop, LOCAL_OPTIMUM_TOLERANCE, drop <= LOCAL_OPTIMUM_TOLERANCE,
                 f"IPOPT re-solving the mission from the plan (K = {plan.K}, its cells, every variable within "
                 f"{LOCAL_RADIUS:g} of the plan): {what} {theirs:.9g} vs the "
                 f"plan's {ours:.9g}, {abs(drop):.2e} {'lower' if drop >= 0 else 'higher'}{verdict}",
                 {"re_solved": theirs})


# ----------------------------------------------------------------------------- the law
def _qp_check(mission, configs, qp_tolerance, say):
    ab = mission.abstraction
    say("QP cross-check")
    worst_u = worst_e = worst_clar = 0.0
    t0 = time.perf_counter()
    moving = [(lbl, q, g) for lbl, q, g in configs if np.any(g)]
    try:
        for _label, q, g_dot in moving:
            u = decoupled_velocity(q, g_dot, ab)
            u_qp = qp_velocity(q, g_dot, ab)
            worst_u = max(worst_u, _rel(u, u_qp))
            e_cf = robot_energy(ab.group_state(q), g_dot)
            worst_e = max(worst_e, abs(np.sum(u_qp**2) - e_cf) / e_cf)
        for _label, q, g_dot in moving[:: max(1, len(moving) // 4)]:
            worst_clar = max(worst_clar, _rel(decoupled_velocity(q, g_dot, ab),
                                              qp_velocity(q, g_dot, ab, solver="CLARABEL")))
    except SolverError as exc:  # the reference failed: the check did not pass (and there is a plan)
        return Check("qp_vs_closed_form", np.nan, qp_tolerance, False, f"the QP reference failed: {exc}")
    worst = max(worst_u, worst_e, worst_clar)
    return Check("qp_vs_closed_form", worst, qp_tolerance, worst <= qp_tolerance,
                 f"{len(moving)} configurations; OSQP velocities {worst_u:.1e}, energy {worst_e:.1e}, Clarabel "
                 f"{worst_clar:.1e} ({time.perf_counter() - t0:.1f} s)",
                 {"osqp_velocity": worst_u, "osqp_energy": worst_e, "clarabel_velocity": worst_clar,
                  "configurations": len(moving)})


def _null_space_check(mission, configs, rng, say):
    ab = mission.abstraction
    say("null space")
    smallest_excess, worst_orth = np.inf, 0.0
    for _label, q, g_dot in configs[:: max(1, len(configs) // 5)]:
        q = q[:500]
        u = decoupled_velocity(q, g_dot, ab).ravel()
        Q, _ = np.linalg.qr(ab.jacobian(q).T)
        for _ in range(20):
            z = rng.normal(size=u.size)
            n = z - Q @ (Q.T @ z)
            n *= rng.uniform(1e-3, 1.0) * max(np.linalg.norm(u), 1.0) / np.linalg.norm(n)
            excess = np.sum((u + n) ** 2) - np.sum(u**2)
            smallest_excess = min(smallest_excess, excess / np.sum(n**2))
            worst_orth = max(worst_orth, abs(excess - np.sum(n**2)) / np.sum(n**2))
    return Check("null_space", worst_orth, 1e-8, worst_orth <= 1e-8 and smallest_excess > 0,
                 f"smallest excess cost / |n|^2 = {smallest_excess:.12f} (exactly 1 by orthogonality)",
                 {"smallest_excess_ratio": smallest_excess})


def _per_robot_velocity(q_i, g, g_dot, ab):
    """Robot i's velocity from its own position and (g, g_dot) alone, by an independent route:
    the d x d Lyapunov equation solved as a linear system by Kronecker products (not the
    package's eigenbasis or eq. 13 solver)."""
    d = ab.dim
    mu, S = ab.unpack(g)
    mu_dot = g_dot[:d]
    if np.ndim(S) == 0:  # eq. (34)
        return mu_dot + g_dot[d] / (2 * S) * (q_i - mu)
    _, Sd = ab.unpack(np.concatenate([np.zeros(d), g_dot[d:]]))
    L = np.kron(np.eye(d), S) + np.kron(S, np.eye(d))  # vec(A S + S A) = (I (x) S + S (x) I) vec(A)
    A = np.linalg.solve(L, Sd.ravel()).reshape(d, d)
    return mu_dot + A @ (q_i - mu)


def _decoupling_check(mission, configs, rng, say):
    ab = mission.abstraction
    say("decoupling")
    worst_dec = worst_move = 0.0
    for _label, q, g_dot in configs[:: max(1, len(configs) // 5)]:
        g = ab.group_state(q).vector
        u = decoupled_velocity(q, g_dot, ab)
        scale = max(np.abs(u).max(), 1e-300)
        rows = np.unique(np.linspace(0, q.shape[0] - 1, min(q.shape[0], 50)).astype(int))
        per = np.array([_per_robot_velocity(q[i], g, g_dot, ab) for i in rows])
        worst_dec = max(worst_dec, float(np.abs(per - u[rows]).max() / scale))
        if q.shape[0] >= 4:
            moved = moment_preserving_move(q, np.arange(1, q.shape[0]), rng)
            worst_move = max(worst_move, float(np.abs(decoupled_velocity(moved, g_dot, ab)[0] - u[0]).max() / scale))
    worst = max(worst_dec, worst_move)
    return Check("decoupling", worst, 1e-9, worst <= 1e-9,
                 f"robot 0's velocity after the others moved with g fixed: {worst_move:.1e}; each robot from "
                 f"(q_i, g, g_dot) alone by an independent Kronecker solve vs the vectorised law: {worst_dec:.1e}",
                 {"others_moved": worst_move, "per_robot": worst_dec})


# ----------------------------------------------------------------------------- optimality
#: Seconds of IPOPT the constrained full-state reference may take (both starts together).
FULL_STATE_SECONDS = 60.0


def _full_state_checks(mission, plan, say):
    from .geodesic import geodesic_energy
    from .planner import plan as plan_mission

    K, ab = plan.K, mission.abstraction
    out = []
    if mission.target.has_state:
        say("full-state optimum, free space")
        free = mission.replace(workspace=_open_space(mission), constraints={"bound": mission.constraints.bound},
                               waypoints=[], robot_radius=0.0,
                               target=type(mission.target)(mu=mission.target.mu, Sigma=mission.target.Sigma,
                                                           sigma=mission.target.sigma))
        w2 = geodesic_energy(mission.g0, mission.target.vector(ab), plan.T, mission.n_robots, 2, ab)
        t0 = time.perf_counter()
        group_free = plan_mission(free, intervals=K, raise_on_failure=False)
        t_group = time.perf_counter() - t0
        # started from the mission's (constrained) plan: feasible, and not the answer
        full = full_state_optimum(free, K, warm_start=plan.knot_positions(mission.q0))
        rel_w2 = abs(full["energy"] - w2) / w2
        rel_group = abs(group_free.energy - full["energy"]) / full["energy"]
        worst = max(rel_w2, rel_group)
        failed = "" if group_free.success else f" (the open-space group plan failed: {group_free.ipopt_status})"
        failed += "" if full["success"] else f" (the full-state solve failed: {full['status']})"
        out.append(Check("full_state_free", worst, 1e-6, worst <= 1e-6 and full["success"] and group_free.success,
                         f"N = {mission.n_robots}: full-state {full['energy']:.6f}, group plan {group_free.energy:.6f}, "
                         f"N W2^2/T {w2:.6f}; solve {full['solve_time']:.2f} s vs {t_group:.2f} s{failed}",
                         {"full_state_energy": full["energy"], "group_energy": group_free.energy, "geodesic_energy": w2}))
    ws, c = mission.workspace, mission.constraints
    if ws.cells or ws.obstacles or c.separation is not None or c.max_speed is not None or mission.waypoints:
        say("full-state optimum, with the mission's constraints")
        # two independent starts: the group plan's robots (feasible for the full-state problem,
        # so the better of the two is at most the group plan's energy), then free-space straight
        # lines; a start counts when IPOPT converged to a motion that keeps every pair apart
        b = full_state_optimum(mission, K, constrained=True, warm_start=plan.knot_positions(mission.q0),
                               time_limit=FULL_STATE_SECONDS)
        a = full_state_optimum(mission, K, constrained=True, time_limit=max(FULL_STATE_SECONDS - b["solve_time"], 5.0))
        found = [x for x in (a, b) if x["success"]]

        def said(x):
            if x["success"]:
                return f"{x['energy']:.4f}"
            short = "" if x["separation"] is None or x["separation"] >= mission.constraints.separation * (1 - 1e-6) \
                else f", closest pair {x['separation']:.4g} < {mission.constraints.separation:g}"
            return f"none ({x['status']}{short} after {x['rounds']} round{'s' * (x['rounds'] != 1)}, {x['solve_time']:.0f} s)"

        starts = f"full state from straight lines {said(a)}, from the group plan {said(b)}"
        extra = {"group_energy": plan.energy, "from_straight_lines": a["energy"] if a["success"] else None,
                 "from_group_plan": b["energy"] if b["success"] else None}
        if not found:  # nothing to compare with: not a verdict on the plan
            out.append(Check("full_state_constrained", np.nan, 1.0, None,
                             f"no feasible full-state motion found to compare with ({starts})", extra))
            return out
        best = min(found, key=lambda x: x["energy"])
        ratio = plan.energy / best["energy"]
        sep = "" if best["separation"] is None else f"; its closest pair over every interval {best['separation']:.4g}"
        out.append(Check("full_state_constrained", ratio, 1.0, ratio >= 1 - 1e-6,
                         f"price of the abstraction: group {plan.energy:.4f} / full-state {best['energy']:.4f} = "
                         f"{ratio:.4f} (a lower bound of the true price: IPOPT is local; {starts}{sep})",
                         {**extra, "full_state_energy": best["energy"], "full_state_status": best["status"]}))
    return out


def _open_space(mission):
    from .geometry import Workspace

    lo, hi = mission.workspace.bounds.vertices.min(axis=0), mission.workspace.bounds.vertices.max(axis=0)
    span = hi - lo
    return Workspace(bounds=[[lo[0] - 10 * span[0], hi[0] + 10 * span[0]], [lo[1] - 10 * span[1], hi[1] + 10 * span[1]]])


# ----------------------------------------------------------------------------- the entry point
def verify(mission: Mission, plan: Plan, run=None, *, samples: int = 8, full_state: bool = True,
           qp_tolerance: float = 1e-6, progress=None) -> VerificationReport:
    """Verify a plan against its mission, the closed-form law, its optimality, and a tracked run.

    Parameters
    ----------
    mission : Mission
    plan : Plan
    run : TrackResult, optional
        Adds the run's sampled configurations to the QP check and one check per promise.
    samples : int, keyword-only
        Control instants of the run at which the QP is solved.
    full_state : bool, keyword-only
        Run the full-state comparisons (N <= 20 only).
    qp_tolerance : float, keyword-only
        Largest accepted relative difference between the QP and the closed form (the QP is solved
        to 1e-10 and polished; the measured differences are ~1e-12).

    Returns
    -------
    VerificationReport
    """
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a groupplan.Mission; got {type(mission).__name__}")
    if not isinstance(plan, Plan):
        raise InputError(f"plan must be a groupplan.Plan; got {type(plan).__name__}")
    if plan.n_robots != mission.n_robots or plan.abstraction != mission.abstraction:
        raise InputError(f"plan is for {plan.n_robots} robots, {plan.abstraction.name!r}; the mission has "
                         f"{mission.n_robots}, {mission.abstraction.name!r}")
    from .tracking import TrackResult

    if run is not None and not isinstance(run, TrackResult):
        raise InputError(f"run must be a groupplan.TrackResult (from groupplan.track); got {type(run).__name__}")
    if run is not None and (run.plan_energy != plan.energy or run.simulation.t[-1] < plan.T * (1 - 1e-9)):
        raise InputError("run is not a run of this plan (its planned energy or its length differ)")
    as_whole(samples, "samples", low=1, high=10_000)
    if not isinstance(full_state, (bool, np.bool_)):  # a string such as "no" was read as true
        raise InputError(f"full_state must be true or false; got {full_state!r}")
    as_real(qp_tolerance, "qp_tolerance", low=0.0, low_open=True, high=1e-2)
    say = progress or (lambda msg: None)
    say("the plan against the mission")
    checks = plan_checks(mission, plan)
    say("a re-solve from the plan")
    checks.append(check_local_optimum(mission, plan))
    configs = _configurations(mission, plan, run, samples)
    rng = np.random.default_rng(1)
    checks += [_qp_check(mission, configs, qp_tolerance, say), _null_space_check(mission, configs, rng, say),
               _decoupling_check(mission, configs, rng, say)]
    if full_state and mission.n_robots <= FULL_STATE_MAX_ROBOTS and mission.T is not None:
        checks.extend(_full_state_checks(mission, plan, say))
    if run is not None:
        for p in run.promises:
            checks.append(Check(f"run_{p.name.replace(' ', '_')}", p.worst, p.limit, p.kept,
                                p.line() + (f" (control period {run.simulation.control_period:g} s, energy "
                                            f"realised/planned {run.energy_ratio:.6f})" if p.name == "free space" else "")))
    return VerificationReport(checks)
