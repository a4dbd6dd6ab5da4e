"""The full-state optimum: minimum energy over all N*d robot coordinates, no abstraction.

An independent reference for the group plan (CasADi + IPOPT through the same NLP builder as the
planner). Every robot moves with its own constant velocity on each of the K intervals (the
energy-optimal motion between two positions is a straight line at constant speed, so this loses
nothing at the knots); the robots' moments at T (and at the waypoints) must equal the target's.
With ``constrained=True`` it carries every constraint the group plan meets, each at least as
strong, and each exact over whole intervals:

* each robot's disc stays in a cell of the corridor during each interval, by its *own* cell
  schedule (where that robot is on the group plan, then improved from the solution itself);
* each robot is clear of every obstacle by a separating line per (robot, obstacle, interval);
* every pair keeps the separation over every interval: a separating line between the origin and
  the pair's relative segment, for the pairs that come close (added until none is left out);
* each robot's speed, the grouping bound at the knots, the waypoints' moments.

IPOPT is local: the energy found is an upper bound of the true full-state optimum. The price of
the abstraction reported (group energy / full-state energy) is therefore a lower bound of the
true price of this group plan relative to the best motion of the individual robots.
"""

import numpy as np

from ._validate import as_positive, as_whole
from .errors import InputError
from .pairs import interval_minimum
from .planner.nlp import NLP
from .planner.ocp import length_unit, mission_spread

__all__ = ["full_state_optimum", "FULL_STATE_MAX_ROBOTS"]

#: Largest N for which the full-state optimum is computed (its size grows like N^2 K).
FULL_STATE_MAX_ROBOTS = 20


def _cell_schedule(mission, knots):
    """Per robot and interval, the cell that holds the robot's segment with the most room."""
    ws, r = mission.workspace, mission.robot_radius
    cells = ws.free_cells
    K, N = knots.shape[0] - 1, knots.shape[1]
    out = np.zeros((N, K), int)
    for j in range(K):
        slack = np.stack([np.minimum(c.signed_clearance(knots[j]), c.signed_clearance(knots[j + 1])) - r
                          for c in cells], axis=1)
        out[:, j] = np.argmax(slack, axis=1)
    return out


def _build(mission, K, T, schedule, pairs, constrained, L):
    import casadi as ca

    q0 = mission.q0
    N = q0.shape[0]
    nlp = NLP()
    X = nlp.var("q", 2, N * K, unit=L)  # columns: robot i at knot k is column (k - 1) N + i
    Q = [ca.DM(q0.T)] + [X[:, (k - 1) * N:k * N] for k in range(1, K + 1)]
    h = T / K
    energy = sum(ca.sumsqr(Q[k + 1] - Q[k]) for k in range(K)) / h
    r = mission.robot_radius

    def moments_equal(k, state, label):
        P = Q[k]
        m = ca.sum2(P) / N
        dv = P - ca.repmat(m, 1, N)
        S = dv @ dv.T / N
        if state.mu is not None:
            nlp.eq(m - ca.DM(state.mu), label, (label, k), unit=L)
        if state.spread is not None:
            if np.ndim(state.spread) == 0:
                nlp.eq(S[0, 0] + S[1, 1] - state.spread, label, (label, k), unit=L**2)
            else:
                St = state.spread
                nlp.eq(ca.vertcat(S[0, 0], S[0, 1], S[1, 1]) - ca.DM([St[0, 0], St[0, 1], St[1, 1]]), label, (label, k),
                       unit=L**2)
        if state.region is not None:
            reg = state.region
            nlp.geq(ca.vec(ca.repmat(ca.DM(reg.b), 1, N) - ca.DM(reg.A) @ P) - r, label, (label, k), unit=L)

    moments_equal(K, mission.target, "target")
    if not constrained:
        return nlp, energy, Q
    for wp in mission.waypoints:
        moments_equal(int(round(wp.t / T * K)), wp, wp.name)
    _containment(nlp, mission, Q, schedule, L)
    _motion_limits(nlp, mission, Q, h, L)
    _pair_rows(nlp, mission.constraints.separation, Q, pairs, L)
    return nlp, energy, Q


def _containment(nlp, mission, Q, schedule, L):
    """Every robot in its scheduled cell at both knots of every interval, and clear of every
    obstacle through a line of its own (an angle variable per robot, obstacle and interval)."""
    import casadi as ca

    r, K, N = mission.robot_radius, len(Q) - 1, Q[0].shape[1]
    cells = mission.workspace.free_cells
    for j in range(K):
        for k in (j, j + 1):
            if k == 0:
                continue
            for c in np.unique(schedule[:, j]):
                who = np.flatnonzero(schedule[:, j] == c).tolist()
                cell = cells[int(c)]
                P = Q[k][:, who]
                nlp.geq(ca.vec(ca.repmat(ca.DM(cell.b), 1, len(who)) - ca.DM(cell.A) @ P) - r, "corridor",
                        (f"{cell.name}", k), unit=L)
    obstacles = mission.workspace.obstacles
    if not obstacles:
        return
    TH = nlp.var("theta", len(obstacles) * N, K)
    for o, obs in enumerate(obstacles):
        for j in range(K):
            for i in range(N):
                th = TH[o * N + i, j]
                n = ca.vertcat(ca.cos(th), ca.sin(th))
                for k in (j, j + 1):
                    nlp.geq(obs.near_side(n) - ca.dot(n, Q[k][:, i]) - r, "obstacles", (obs.name, k), unit=L)


def _motion_limits(nlp, mission, Q, h, L):
    """Every robot's speed on every interval and every pairwise distance at the knots."""
    import casadi as ca

    c, K, N = mission.constraints, len(Q) - 1, Q[0].shape[1]
    if c.max_speed is not None:
        for j in range(K):
            nlp.geq((c.max_speed * h) ** 2 - ca.sum1((Q[j + 1] - Q[j]) ** 2).T, "speed", ("robot speed", j), unit=L**2)
    if c.grouping is not None:
        ia, ib = np.triu_indices(N, 1)
        for k in range(1, K + 1):
            d = Q[k][:, ia.tolist()] - Q[k][:, ib.tolist()]
            nlp.geq(c.grouping**2 - ca.sum1(d**2).T, "grouping", ("max distance", k), unit=L**2)


def _pair_rows(nlp, sep, Q, pairs, L):
    """Each close pair (interval, a, b) apart by sep along a direction of its own, at both knots."""
    import casadi as ca

    if sep is None or not len(pairs):
        return
    PS = nlp.var("psi", len(pairs), 1)
    for p, (j, a, b) in enumerate(pairs):
        n = ca.vertcat(ca.cos(PS[p]), ca.sin(PS[p]))
        for k in (j, j + 1):
            nlp.geq(ca.dot(n, Q[k][:, a] - Q[k][:, b]) - sep, "separation", (f"robots {a}, {b}", k),
                    unit=L)


def _close_pairs(knots, sep, factor):
    """(interval, i, j) of every pair closer than factor * sep over the interval (exact minima)."""
    K, N = knots.shape[0] - 1, knots.shape[1]
    ia, ib = np.triu_indices(N, 1)
    out = []
    for j in range(K):
        m, _ = interval_minimum(knots[j, ia] - knots[j, ib], knots[j + 1, ia] - knots[j + 1, ib])
        for p in np.flatnonzero(m < factor * sep):
            out.append((j, int(ia[p]), int(ib[p])))
    return out


def _far_origin(mission):
    """The robots' mean, rounded, when the coordinates are 100x the workspace's size or more (there
    IPOPT's absolute tolerances meet positions with ten digits used by their magnitude: at x = 5e5
    it stopped with "search direction becomes too small" at the optimum); else None."""
    c = np.round(mission.q0.mean(axis=0))
    return c if np.abs(c).max() > 100 * mission.workspace.extent else None


def _shifted(mission, offset):
    """The mission with every position moved by ``offset`` (robots, target, waypoints, workspace)."""
    from .problem import problem_from_dict

    d = mission.to_dict()
    off = np.asarray(offset, float)
    move = lambda pts: (np.asarray(pts, float) + off).tolist()  # noqa: E731
    d["robots"] = {"positions": move(mission.q0)}
    ws = d["workspace"]
    ws["bounds"] = (np.asarray(ws["bounds"], float) + off[:, None]).tolist()
    for key in ("corridor", "polygons"):
        if key in ws:
            ws[key] = [move(cell) for cell in ws[key]]
    for disc in ws.get("discs", []):
        disc["center"] = move(disc["center"])
    for state in [d["target"], *d.get("waypoints", [])]:
        if "mu" in state:
            state["mu"] = move(state["mu"])
        if "region" in state:
            state["region"] = move(state["region"])
    return problem_from_dict(d)


def _checked_args(mission, K, T, rounds, time_limit):
    """full_state_optimum's arguments, checked: ``(K, T, rounds, time_limit)``."""
    from .mission import MAX_INTERVALS, Mission

    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a groupplan.Mission; got {type(mission).__name__}")
    N = mission.q0.shape[0]
    if N > FULL_STATE_MAX_ROBOTS:
        raise InputError(f"full_state_optimum: N = {N} robots; at most {FULL_STATE_MAX_ROBOTS} (its size grows like "
                         f"N^2 K)")
    T = mission.T if T is None else as_positive(T, "T")
    if T is None:
        raise InputError("full_state_optimum needs a horizon: the mission's T is free, so give T")
    return (as_whole(K, "K", low=1, high=MAX_INTERVALS), T, as_whole(rounds, "rounds", low=1, high=100),
            as_positive(time_limit, "time_limit"))


def full_state_optimum(mission, K, *, constrained=False, warm_start=None, T=None, rounds=8, time_limit=60.0):
    """Minimum total energy over all N*d robot coordinates (no abstraction), CasADi + IPOPT.

    Parameters
    ----------
    mission : Mission
        N <= :data:`FULL_STATE_MAX_ROBOTS`; a target with a group state or a region.
    K : int
        Intervals (each robot moves at constant velocity within each).
    constrained : bool, keyword-only
        Carry the mission's constraints (see the module docstring); otherwise free space.
    warm_start : (K + 1, N, 2) array_like, optional, keyword-only
        Initial robot positions at the knots (also the first cell schedule); default the
        free-space optimum (every robot on a straight line to ``mu1 + T_map d_i(0)``).
    T : float, optional, keyword-only
        Horizon (default the mission's).
    rounds : int, keyword-only
        At most this many rounds of "solve, re-derive each robot's cells and the close pairs from
        the solution" (they stop when the solution keeps every pair apart and its cells stay).
    time_limit : float, keyword-only
        Seconds of IPOPT in all (its wall-clock limit, shared by the rounds).

    Returns
    -------
    dict
        ``energy``, ``status``, ``success`` (IPOPT converged *and* the motion keeps every pair
        apart over every interval), ``solve_time``, ``q`` (K + 1, N, 2), ``rounds``,
        ``separation`` (the exact closest pair over every interval, or None): the feasible
        solution of least energy, else the last one.
    """
    K, T, rounds, time_limit = _checked_args(mission, K, T, rounds, time_limit)
    shift = _far_origin(mission)
    if shift is not None:  # far from the origin (UTM-sized coordinates): solved about the robots' mean
        moved = full_state_optimum(_shifted(mission, -shift), K, constrained=constrained, T=T, rounds=rounds,
                                   time_limit=time_limit, warm_start=None if warm_start is None else
                                   np.asarray(warm_start, dtype=float) - shift)
        moved["q"] = moved["q"] + shift
        return moved
    q0 = mission.q0
    N = q0.shape[0]
    if warm_start is None:
        warm_start = _straight_lines(mission, K, T)
    knots = np.asarray(warm_start, dtype=float)
    if knots.shape != (K + 1, N, 2):
        raise InputError(f"warm_start must have shape ({K + 1}, {N}, 2); got {knots.shape}")
    sep = mission.constraints.separation if constrained else None
    best, t_total = None, 0.0
    pairs = _close_pairs(knots, sep, 2.0) if sep is not None else []
    # IPOPT's tolerances are absolute: the objective in the energy's own unit (length^2 / time,
    # the planner's unit of length and the horizon), so that a mission and its time-scaled copy
    # are the same program (by length alone, T = 0.2 gave an objective 10x paper_tunnel's and
    # IPOPT stopped at "search direction too small" short of tol)
    L = length_unit(mission.workspace.extent, mission_spread(mission))
    for rnd in range(max(1, rounds)):
        schedule = _cell_schedule(mission, knots)
        nlp, energy, _ = _build(mission, K, T, schedule, pairs, constrained, L)
        left = max(time_limit - t_total, 1.0)
        comp = nlp.compile(energy, {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 3000,
                                    "max_wall_time": left}, objective_unit=L**2 / T)
        init = _initial(nlp, mission, knots, pairs)
        sol = comp.solve(comp.initial(init), np.zeros(0))
        t_total += sol.solve_time
        q = nlp.blocks["q"].read(sol.x).reshape(2, K, N).transpose(1, 2, 0)
        q = np.concatenate([q0[None], q])
        converged = sol.status in ("optimal", "inaccurate")
        closest = _closest_over_intervals(q) if sep is not None else None
        # the pair rows hold only the pairs that came close: a solution is a full-state motion
        # of the mission only if no other pair came closer than the separation
        result = {"energy": float(sol.f), "status": sol.status, "q": q, "separation": closest,
                  "success": converged and (closest is None or closest >= sep * (1 - 1e-6))}
        if result["success"] and (best is None or result["energy"] < best["energy"] - 1e-12 * abs(best["energy"])):
            best = result
        if not constrained or t_total >= time_limit:
            break
        missing = [p for p in _close_pairs(q, sep, 1.5) if p not in pairs] if sep is not None else []
        new_schedule = _cell_schedule(mission, q)
        if result["success"] and np.array_equal(new_schedule, schedule) and rnd:
            break
        if not converged and not missing:
            # the next round would be this one again (same start, schedule and pairs), and
            # IPOPT is deterministic: it would give the same answer
            break
        pairs = sorted(set(pairs) | set(missing))
        knots = q if converged else knots
    best = best or result
    best["solve_time"] = t_total
    best["rounds"] = rnd + 1
    return best


def _initial(nlp, mission, knots, pairs):
    """Initial values: the knots, each pair's direction at its interval's middle, each robot's
    line to an obstacle facing the obstacle's centre."""
    K, N = knots.shape[0] - 1, knots.shape[1]
    init = {"q": knots[1:].transpose(2, 0, 1).reshape(2, K * N)}
    if "psi" in nlp.blocks:
        mid = np.array([knots[j, a] - knots[j, b] + knots[j + 1, a] - knots[j + 1, b] for j, a, b in pairs])
        init["psi"] = np.arctan2(mid[:, 1], mid[:, 0])
    if "theta" in nlp.blocks:
        obs = mission.workspace.obstacles
        th = np.zeros((len(obs) * N, K))
        mid = 0.5 * (knots[:-1] + knots[1:])  # (K, N, 2)
        for o, ob in enumerate(obs):
            d = ob.centre - mid
            th[o * N:(o + 1) * N] = np.arctan2(d[..., 1], d[..., 0]).T
        init["theta"] = th
    return init


def _closest_over_intervals(q):
    """The exact closest pair over every interval of the knots q (K + 1, N, 2)."""
    ia, ib = np.triu_indices(q.shape[1], 1)
    return min(float(interval_minimum(q[j, ia] - q[j, ib], q[j + 1, ia] - q[j + 1, ib])[0].min())
               for j in range(q.shape[0] - 1))


def _straight_lines(mission, K, T):
    """Every robot on a straight line to the free-space optimum's end (docs/design.md sec. 4)."""
    from .geodesic import Geodesic

    ab, tgt = mission.abstraction, mission.target
    dev0 = mission.q0 - mission.q0.mean(axis=0)
    if tgt.has_state:
        geo = Geodesic(mission.g0, tgt.vector(ab), T, d=2, abstraction=ab)
        return np.array([geo.affine(t)[0] + dev0 @ geo.affine(t)[1].T for t in np.linspace(0, T, K + 1)])
    centre = tgt.region.chebyshev()[0]
    mu0 = mission.q0.mean(axis=0)
    return np.array([mu0 + s * (centre - mu0) + dev0 for s in np.linspace(0, 1, K + 1)])

