"""Numerical verification of the paper's claims for a planned and tracked mission.

``groupplan.verify(problem, plan, run)`` checks, each with its measured figure and a pass/fail
against a stated tolerance:

* ``qp_vs_closed_form``: at every plan knot and at sampled control instants of the tracked run,
  the QP ``min sum |u_i|^2 s.t. dphi u = g_dot`` (cvxpy + OSQP, and Clarabel as a second
  opinion) gives the closed-form velocities and energy (Proposition 1, eq. 13 / 34);
* ``null_space``: random feasible alternatives ``u* + n``, n in ker(dphi), always cost more, by
  exactly ``|n|^2`` (u* is orthogonal to the kernel);
* ``decoupling``: each robot's velocity recomputed from ``(q_i, g, g_dot)`` alone equals the
  vectorised result (Problem 3);
* ``full_state_free``: for N <= 20, a CasADi optimal-control problem over all N*d robot
  coordinates (no abstraction), free space, same start, target and horizon: its energy equals
  the group plan's and ``N W2^2 / T`` (DESIGN.md sec. 4) — the decoupled law is not just
  minimum-norm at each instant but optimal over whole motions;
* ``full_state_constrained``: the same with the mission's own per-robot corridor and obstacle
  constraints; reports the price of the abstraction (group energy / full-state energy >= 1);
* ``safety``: the tracked run's worst containment margin, free-space clearance, separation and
  speed.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from .abstraction import group_state, jacobian
from .control import decoupled_velocity, qp_velocity, robot_energy, robot_velocity

__all__ = ["Check", "VerificationReport", "verify", "full_state_optimum", "moment_preserving_move"]

#: Largest N for which the QP runs on the whole group; above, on a seeded sample of this many.
QP_MAX_ROBOTS = 2000
#: Largest N for the full-state optimal-control check.
FULL_STATE_MAX_ROBOTS = 20


@dataclass
class Check:
    """One verification: a measured value against a tolerance."""

    name: str
    value: float
    tolerance: float
    passed: bool
    detail: str
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.value, self.tolerance, self.passed = float(self.value), float(self.tolerance), bool(self.passed)
        self.extra = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self.extra.items()}

    def to_dict(self):
        return {"value": self.value, "tolerance": self.tolerance, "passed": self.passed, "detail": self.detail,
                **self.extra}


@dataclass
class VerificationReport:
    checks: list

    @property
    def passed(self):
        return all(c.passed for c in self.checks)

    def __getitem__(self, name):
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self):
        return {c.name: c.to_dict() for c in self.checks}

    def table(self):
        """A readable table, one row per check."""
        rows = [f"{'check':<24} {'measured':>12} {'tolerance':>12}  {'result':<6} detail"]
        for c in self.checks:
            rows.append(f"{c.name:<24} {c.value:>12.3e} {c.tolerance:>12.1e}  {'pass' if c.passed else 'FAIL':<6} {c.detail}")
        return "\n".join(rows)


def _configurations(problem, plan, run, n_samples):
    """(label, q, g_dot) at every plan knot and at sampled control instants of the run."""
    q0 = problem.q0
    rng = np.random.default_rng(0)
    if q0.shape[0] > QP_MAX_ROBOTS:
        q0 = q0[rng.choice(q0.shape[0], QP_MAX_ROBOTS, replace=False)]
    dev0 = q0 - problem.q0.mean(axis=0)
    out = []
    for k, t in enumerate(plan.times[:-1]):
        mu, Phi = plan.affine(t)
        out.append((f"knot {k}", mu + dev0 @ Phi.T, plan.rate(t)))
    if run is not None:
        sim = run.simulation
        if sim.positions.shape[1] >= problem.dim + 1:
            for k in np.unique(np.linspace(0, sim.g_dot_cmd.shape[0] - 1, n_samples).astype(int)):
                out.append((f"run t = {sim.t[k]:.3g}", sim.positions[k], sim.g_dot_cmd[k]))
    return out


def moment_preserving_move(q, movers, rng):
    """Move the robots ``movers`` by X -> R X with R orthogonal and R 1 = 1, which keeps their sum
    and their second moments, hence g, unchanged (up to rounding); a test of decoupling."""
    q = np.asarray(q, dtype=float)
    m = len(movers)
    ones = np.ones(m) / np.sqrt(m)
    Q, _ = np.linalg.qr(np.column_stack([ones, rng.normal(size=(m, m - 1))]))
    Q[:, 0] = ones
    block = np.eye(m)
    block[1:, 1:] = np.linalg.qr(rng.normal(size=(m - 1, m - 1)))[0]
    out = q.copy()
    out[movers] = Q @ block @ Q.T @ q[movers]
    return out


def _rel(a, b):
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def verify(problem, plan, run=None, *, samples=8, full_state=True, qp_tolerance=1e-6, progress=None):
    """Verify the closed-form law, its optimality and the tracked run's safety.

    Parameters
    ----------
    problem : Problem
    plan : Plan
    run : TrackResult, optional
        Adds the run's sampled configurations and the safety check.
    samples : int, keyword-only
        Control instants of the run at which the QP is solved.
    full_state : bool, keyword-only
        Run the full-state optimal-control comparison (N <= 20 only).
    qp_tolerance : float, keyword-only
        Largest accepted relative difference between the QP and the closed form (the QP is
        solved to 1e-10 and polished; the measured differences are ~1e-12).

    Returns
    -------
    VerificationReport
    """
    ab = problem.abstraction
    checks = []
    configs = _configurations(problem, plan, run, samples)
    say = progress or (lambda msg: None)

    say("QP cross-check")
    worst_u = worst_e = worst_clar = 0.0
    t0 = time.perf_counter()
    for _label, q, g_dot in configs:
        if not np.any(g_dot):
            continue
        u = decoupled_velocity(q, g_dot, ab)
        u_qp = qp_velocity(q, g_dot, ab)
        worst_u = max(worst_u, _rel(u, u_qp))
        e_cf = robot_energy(group_state(q, ab), g_dot)
        worst_e = max(worst_e, abs(np.sum(u_qp**2) - e_cf) / e_cf)
    for _label, q, g_dot in configs[:: max(1, len(configs) // 4)]:
        if np.any(g_dot):
            worst_clar = max(worst_clar, _rel(decoupled_velocity(q, g_dot, ab), qp_velocity(q, g_dot, ab, solver="CLARABEL")))
    n_conf = len(configs)
    worst = max(worst_u, worst_e, worst_clar)
    checks.append(Check("qp_vs_closed_form", worst, qp_tolerance, worst <= qp_tolerance,
                        f"{n_conf} configurations; OSQP velocities {worst_u:.1e}, energy {worst_e:.1e}, "
                        f"Clarabel {worst_clar:.1e} ({time.perf_counter() - t0:.1f} s)",
                        {"osqp_velocity": worst_u, "osqp_energy": worst_e, "clarabel_velocity": worst_clar,
                         "configurations": n_conf}))

    say("null space")
    rng = np.random.default_rng(1)
    smallest_excess, worst_orth = np.inf, 0.0
    for _label, q, g_dot in configs[:: max(1, len(configs) // 5)]:
        if q.shape[0] > 500:
            q = q[:500]
        u = decoupled_velocity(q, g_dot, ab).ravel()
        J = jacobian(q, ab)
        Q, _ = np.linalg.qr(J.T)
        for _ in range(20):
            z = rng.normal(size=u.size)
            n = z - Q @ (Q.T @ z)
            n *= rng.uniform(1e-3, 1.0) * np.linalg.norm(u) / np.linalg.norm(n)
            excess = np.sum((u + n) ** 2) - np.sum(u**2)
            smallest_excess = min(smallest_excess, excess / np.sum(n**2))
            worst_orth = max(worst_orth, abs(excess - np.sum(n**2)) / np.sum(n**2))
    checks.append(Check("null_space", worst_orth, 1e-8, worst_orth <= 1e-8 and smallest_excess > 0,
                        f"smallest excess cost / |n|^2 = {smallest_excess:.12f} (exactly 1 by orthogonality)",
                        {"smallest_excess_ratio": smallest_excess}))

    say("decoupling")
    worst_dec = worst_move = 0.0
    for _label, q, g_dot in configs[:: max(1, len(configs) // 5)]:
        g = group_state(q, ab).vector
        u = decoupled_velocity(q, g_dot, ab)
        scale = max(np.abs(u).max(), 1e-300)
        rows = np.unique(np.linspace(0, q.shape[0] - 1, min(q.shape[0], 100)).astype(int))
        per = np.array([robot_velocity(q[i], g, g_dot, ab) for i in rows])
        worst_dec = max(worst_dec, float(np.abs(per - u[rows]).max() / scale))
        if q.shape[0] >= 4:
            # move every other robot without changing g: robot 0's velocity must not change
            moved = moment_preserving_move(q, np.arange(1, q.shape[0]), rng)
            worst_move = max(worst_move, float(np.abs(decoupled_velocity(moved, g_dot, ab)[0] - u[0]).max() / scale))
    worst = max(worst_dec, worst_move)
    checks.append(Check("decoupling", worst, 1e-9, worst <= 1e-9,
                        f"robot 0's velocity after the others moved with g fixed: {worst_move:.1e}; each robot's law "
                        f"from (q_i, g, g_dot) alone vs the vectorised law: {worst_dec:.1e}",
                        {"others_moved": worst_move, "per_robot": worst_dec}))

    if full_state and problem.n_robots <= FULL_STATE_MAX_ROBOTS and "mu" in problem.target and problem.T is not None:
        checks.extend(_full_state_checks(problem, plan, say))

    if run is not None:
        checks.append(_safety(problem, run))
    return VerificationReport(checks)


def _target_vector(problem):
    from .abstraction import pack

    tgt = problem.target
    if problem.abstraction == "variance":
        return np.r_[tgt["mu"], tgt["sigma"]]
    return pack(tgt["mu"], tgt["Sigma"], "covariance")


def _full_state_checks(problem, plan, say):
    from .geodesic import geodesic_energy
    from .planner import plan as plan_mission
    from .problem import problem_from_dict

    K = len(plan.times) - 1
    g1 = _target_vector(problem)
    w2 = geodesic_energy(problem.g0, g1, problem.T, problem.n_robots, 2, problem.abstraction)
    say("full-state optimum, free space")
    free_raw = {k: v for k, v in problem.raw.items() if k not in ("constraints", "waypoints")}
    free_raw["workspace"] = {"bounds": problem.raw["workspace"]["bounds"]}
    free_raw["target"] = {k: v for k, v in problem.raw["target"].items() if k != "region"}
    free_raw["robots"] = {"positions": problem.q0.tolist()}
    free_problem = problem_from_dict(free_raw, source=problem.source)
    t0 = time.perf_counter()
    group_free = plan_mission(free_problem, raise_on_failure=False)
    t_group = time.perf_counter() - t0
    dev0 = problem.q0 - problem.q0.mean(axis=0)
    # start the free problem from the mission's (constrained) group plan: feasible, and not the answer
    start = np.array([plan.mu[k] + dev0 @ plan.Phi[k].T for k in range(K + 1)])
    full_free = full_state_optimum(problem, K, constrained=False, warm_start=start)
    rel_w2 = abs(full_free["energy"] - w2) / w2
    rel_group = abs(group_free.energy - full_free["energy"]) / full_free["energy"]
    worst = max(rel_w2, rel_group)
    out = [Check("full_state_free", worst, 1e-4, worst <= 1e-4 and full_free["success"],
                 f"N = {problem.n_robots}: full-state {full_free['energy']:.6f}, group plan {group_free.energy:.6f}, "
                 f"N W2^2/T {w2:.6f}; solve {full_free['solve_time']:.2f} s vs {t_group:.2f} s",
                 {"full_state_energy": full_free["energy"], "group_energy": group_free.energy, "geodesic_energy": w2,
                  "full_state_solve_time": full_free["solve_time"], "group_solve_time": t_group})]
    if problem.workspace.cells or problem.workspace.discs or problem.workspace.polygons or problem.constraints["separation"]:
        say("full-state optimum, with the mission's constraints")
        # started from the free-space optimum (straight lines, independent of the group plan); the group
        # plan is feasible for this problem, so a global optimum has ratio >= 1; IPOPT is local
        full_con = full_state_optimum(problem, K, constrained=True, cells=plan.cells)
        ratio = plan.energy / full_con["energy"]
        out.append(Check("full_state_constrained", ratio, 1.0, ratio >= 1 - 1e-6 and full_con["success"],
                         f"price of the abstraction: group {plan.energy:.4f} / full-state {full_con['energy']:.4f} "
                         f"(>= 1; full state started from free-space straight lines); solve "
                         f"{full_con['solve_time']:.2f} s (full state) vs {plan.solve_time:.2f} s (group)",
                         {"full_state_energy": full_con["energy"], "group_energy": plan.energy,
                          "full_state_solve_time": full_con["solve_time"], "group_solve_time": plan.solve_time,
                          "full_state_status": full_con["status"]}))
    return out


def full_state_optimum(problem, K, *, constrained=False, cells=None, warm_start=None):
    """Minimum total energy over all N*d robot coordinates (no abstraction), CasADi + IPOPT.

    Every robot moves with a constant velocity on each of K intervals (straight lines: for a
    free endpoint problem this loses nothing, since energy-optimal paths are straight between
    knots); the final positions must have the target mean and covariance (or variance). With
    ``constrained``, each robot's disc stays in the interval's corridor cell (``cells``, as the
    group plan assigned them) at both knots, hence throughout, and clear of every obstacle
    through a separating direction per robot, interval and obstacle; the waypoints' group states,
    the speed limit and the grouping bound hold per robot; pairwise separation is imposed at the
    knots.

    ``warm_start`` is (K + 1, N, 2) positions; by default the free-space optimum (every robot on a
    straight line to ``mu1 + T_map d_i(0)``, DESIGN.md sec. 4).

    Returns
    -------
    dict with ``energy``, ``status``, ``success``, ``solve_time``, ``q`` (K + 1, N, 2)
    """
    import casadi as ca

    from .planner import _status

    q0 = problem.q0
    N = q0.shape[0]
    T = problem.T
    h = T / K
    tgt = problem.target
    x = ca.SX.sym("q", 2 * N, K)  # positions at knots 1..K
    Q = ca.horzcat(ca.DM(q0.ravel()), x)
    g, lbg, ubg = [], [], []
    energy = 0
    for j in range(K):
        d = Q[:, j + 1] - Q[:, j]
        energy += ca.sumsqr(d) / h
    def group_equal(k, entry):
        """The group state of the robots at knot k equals the entry's mu / sigma / Sigma."""
        Pk = ca.reshape(Q[:, k], 2, N)
        m = ca.sum2(Pk) / N
        dv = Pk - ca.repmat(m, 1, N)
        Sk = dv @ dv.T / N
        rows, vals = [], []
        if "mu" in entry:
            rows.append(m)
            vals += list(entry["mu"])
        if "sigma" in entry:
            rows.append(Sk[0, 0] + Sk[1, 1])
            vals.append(entry["sigma"])
        if "Sigma" in entry:
            rows.append(ca.vertcat(Sk[0, 0], Sk[0, 1], Sk[1, 1]))
            vals += [entry["Sigma"][0, 0], entry["Sigma"][0, 1], entry["Sigma"][1, 1]]
        if rows:
            g.append(ca.vertcat(*rows))
            lbg.extend(vals)
            ubg.extend(vals)

    group_equal(K, tgt)
    extra_x, extra_x0 = [], []
    r = problem.robot_radius
    if constrained:
        ws = problem.workspace
        free = ws.free_cells
        for j in range(K):
            cell = free[int(cells[j])] if cells is not None else free[0]
            for k in (j, j + 1):
                if k == 0:
                    continue
                P = ca.reshape(Q[:, k], 2, N)
                slack = ca.repmat(ca.DM(cell.b), 1, N) - ca.DM(cell.A) @ P - r
                g += [ca.vec(slack)]
                lbg += [0] * (len(cell.b) * N)
                ubg += [np.inf] * (len(cell.b) * N)
        obstacles = [*ws.discs, *ws.polygons]
        for o, obs in enumerate(obstacles):
            th = ca.SX.sym(f"th{o}", N, K)
            extra_x.append(ca.vec(th))
            centre = obs.center if hasattr(obs, "radius") else obs.centroid
            for j in range(K):
                for i in range(N):
                    n = ca.vertcat(ca.cos(th[i, j]), ca.sin(th[i, j]))
                    for k in (j, j + 1):
                        qi = ca.reshape(Q[:, k], 2, N)[:, i]
                        if hasattr(obs, "radius"):
                            g += [ca.dot(n, ca.DM(obs.center) - qi) - obs.radius - r]
                            lbg += [0]
                            ubg += [np.inf]
                        else:
                            g += [ca.DM(obs.vertices) @ n - ca.dot(n, qi) - r]
                            lbg += [0] * len(obs.vertices)
                            ubg += [np.inf] * len(obs.vertices)
            # warm start: point each robot's direction at the obstacle
            extra_x0.append(np.tile(np.arctan2(centre[1] - q0[:, 1], centre[0] - q0[:, 0]), K))
        for wp in problem.waypoints:
            group_equal(int(round(wp["t"] / T * K)), wp)
        vmax = problem.constraints["max_speed"]
        if vmax is not None:
            for j in range(K):
                step = ca.reshape(Q[:, j + 1] - Q[:, j], 2, N)
                g += [(vmax * h) ** 2 - ca.sum1(step**2).T]
                lbg += [0] * N
                ubg += [np.inf] * N
        grouping = problem.constraints["grouping"]
        if grouping is not None:
            ia, ib = np.triu_indices(N, 1)
            for k in range(1, K + 1):
                P = ca.reshape(Q[:, k], 2, N)
                g += [grouping**2 - ca.sum1((P[:, ia.tolist()] - P[:, ib.tolist()]) ** 2).T]
                lbg += [0] * len(ia)
                ubg += [np.inf] * len(ia)
        sep = problem.constraints["separation"]
        if sep is not None:
            ia, ib = np.triu_indices(N, 1)
            for k in range(1, K + 1):
                P = ca.reshape(Q[:, k], 2, N)
                diff = P[:, ia.tolist()] - P[:, ib.tolist()]
                g += [ca.sum1(diff**2).T - sep**2]
                lbg += [0] * len(ia)
                ubg += [np.inf] * len(ia)
    X = ca.vertcat(ca.vec(x), *extra_x)
    if warm_start is None:
        from .geodesic import Geodesic

        geo = Geodesic(problem.g0, _target_vector(problem), T, d=2, abstraction=problem.abstraction)
        dev0 = q0 - q0.mean(axis=0)
        warm_start = np.array([geo.affine(t)[0] + dev0 @ geo.affine(t)[1].T for t in np.linspace(0, T, K + 1)])
    warm_start = np.asarray(warm_start, dtype=float)
    if warm_start.shape != (K + 1, N, 2):
        raise ValueError(f"warm_start must have shape ({K + 1}, {N}, 2); got {warm_start.shape}")
    x0 = warm_start[1:].reshape(-1)  # knots 1..K, each robot's (x, y) in turn: the order of vec(x)
    x0 = np.concatenate([x0, *extra_x0]) if extra_x0 else x0
    solver = ca.nlpsol("full_state", "ipopt", {"x": X, "f": energy, "g": ca.vertcat(*g)},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12,
                                                       "max_iter": 3000}})
    t0 = time.perf_counter()
    res = solver(x0=x0, lbg=np.array(lbg, float), ubg=np.array(ubg, float))
    solve_time = time.perf_counter() - t0
    status = _status(solver.stats()["return_status"])
    xs = np.asarray(res["x"]).ravel()[: 2 * N * K].reshape(K, N, 2, order="C")
    return {"energy": float(res["f"]), "status": status, "success": status in ("optimal", "inaccurate"),
            "solve_time": solve_time, "q": np.concatenate([q0[None], xs])}


def _safety(problem, run):
    from scipy.spatial.distance import pdist

    sim = run.simulation
    c = problem.constraints
    parts = [f"clearance {run.min_clearance:.4g} (robots ever outside: {run.robots_outside})",
             f"containment margin {run.min_margin:.2e}"]
    ok = run.robots_outside == 0 and run.min_clearance >= 0 and run.min_margin >= -1e-9
    extra = {"min_clearance": run.min_clearance, "robots_outside": run.robots_outside, "min_margin": run.min_margin,
             "max_speed": float(sim.speed_max.max()), "energy_ratio": run.energy_ratio}
    if c["separation"] is not None and sim.positions.shape[1] > 1:
        closest = float(min(pdist(q).min() for q in sim.positions))
        parts.append(f"closest pair {closest:.4g} (>= {c['separation']})")
        ok &= closest >= c["separation"] * (1 - 1e-6)
        extra["min_separation"] = closest
    if c["max_speed"] is not None:
        parts.append(f"max speed {sim.speed_max.max():.4g} (<= {c['max_speed']})")
        ok &= sim.speed_max.max() <= c["max_speed"] * (1 + 1e-6)
    if c["grouping"] is not None and sim.positions.shape[1] > 1:
        widest = float(max(pdist(q).max() for q in sim.positions[1:]))
        parts.append(f"widest pair {widest:.4g} (<= {c['grouping']})")
        ok &= widest <= c["grouping"] * (1 + 1e-6)
        extra["max_pair_distance"] = widest
    parts.append(f"energy realised/planned {run.energy_ratio:.6f}")
    ok &= abs(run.energy_ratio - 1) <= 1e-2
    return Check("safety", run.min_clearance, 0.0, bool(ok), "; ".join(parts), extra)
