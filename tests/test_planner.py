"""The planner against closed forms (the Bures-Wasserstein geodesic, minimum time of a translation),
the paper's hand-made fields (sec. 4.1), exact per-robot checks of its plans, and the missions
that used to be refused or misreported."""

import functools
import importlib
import pathlib

import re

import numpy as np
import pytest
from scipy.spatial.distance import pdist

import groupplan as gp
from conftest import PAPER_Q0
from test_simulate import paper_energy_closed_form

PROBLEMS = pathlib.Path(__file__).resolve().parent.parent / "problems"

#: The module groupplan.verify (``gp.verify`` is its entry point, the function). Tests that read
#: only verify's checks of the plan against the mission (``plan_free_space``, ``plan_separation``,
#: ``plan_horizon``, ...) call those checks, the same functions gp.verify calls, and skip the rest
#: of gp.verify they never read (its re-solve of the mission from the plan and its QP cross-check
#: of the law: about half a second a call).
V = importlib.import_module("groupplan.verify")


def free_space(abstraction, *, K=10, target=None, T=2.0, **extra):
    target = target or ({"mu": [15.0, 0.0], "sigma": 0.4} if abstraction == "variance"
                        else {"mu": [15.0, 2.0], "Sigma": [[0.6, 0.3], [0.3, 0.4]]})
    horizon = {"T": T} if T is not None else {"T_min": 0.5, "T_max": 20.0}
    data = {"abstraction": abstraction, "robots": {"positions": PAPER_Q0.tolist()}, "horizon": horizon,
            "target": target, "workspace": {"bounds": [[-100.0, 100.0], [-100.0, 100.0]]},
            "solver": {"intervals": K, "tol": 1e-10}, **extra}
    return gp.problem_from_dict(data)


@pytest.mark.parametrize("abstraction", ["covariance", "variance"])
def test_free_space_reproduces_the_geodesic(abstraction):
    """docs/design.md sec. 4: in free space the optimum is the Bures-Wasserstein geodesic with energy
    N W2^2 / T. The plan's piecewise-linear affine map with symmetric steps contains the geodesic
    exactly, so the error is at IPOPT's tolerance for every K (<= 1e-8 relative), not a
    discretisation error."""
    errors = []
    for K in (1, 2, 5, 10, 20):
        problem = free_space(abstraction, K=K)
        g1 = problem.target.vector(problem.abstraction)
        plan = gp.plan(problem)
        assert plan.status == "optimal"
        exact = gp.geodesic_energy(problem.g0, g1, 2.0, 10, 2, abstraction)
        errors.append(abs(plan.energy - exact) / exact)
        geo = gp.Geodesic(problem.g0, g1, 2.0, d=2, abstraction=abstraction)
        times = np.linspace(0, 2, 13)
        assert np.abs(plan.sample(times) - np.array([geo(t) for t in times])).max() <= 1e-6
        assert np.abs(plan.sample_rates(times[:-1]) - np.array([geo.rate(t) for t in times[:-1]])).max() <= 1e-5
    assert max(errors) <= 1e-8


def test_geodesic_energy_is_the_full_state_minimum():
    """docs/design.md sec. 4: the minimum over *all* robot motions (IPOPT over the 2N coordinates,
    from robots standing still) equals N W2^2 / T and the group plan's energy; the run spends it."""
    problem = free_space("covariance", K=4)
    plan = gp.plan(problem)
    g1 = problem.target.vector(problem.abstraction)
    still = np.repeat(PAPER_Q0[None], 5, axis=0)
    full = gp.full_state_optimum(problem, 4, warm_start=still)
    exact = gp.geodesic_energy(problem.g0, g1, 2.0, 10, 2, "covariance")
    assert full["success"]
    assert full["energy"] == pytest.approx(exact, rel=1e-8)
    assert plan.energy == pytest.approx(exact, rel=1e-8)
    assert gp.track(problem, plan).energy == pytest.approx(exact, rel=1e-8)


@functools.lru_cache(maxsize=None)
def _gather_spread_at_20_intervals():
    """gather_spread planned with ``intervals=20``, once for the tests that read that plan."""
    problem = gp.load_problem(PROBLEMS / "gather_spread.toml")
    return problem, gp.plan(problem, intervals=20)


@pytest.mark.xdist_group("gather_spread_20")  # the tests of that plan share a worker: it is made once
def test_waypoints_follow_an_intervals_override():
    """A waypoint at t = 6 of a 12 s mission sits on knot 30 of 60; with 20 intervals it is knot 10;
    with 25 it is no knot at all (6 / 12 * 25 = 12.5), which is an input error."""
    problem = gp.load_problem(PROBLEMS / "gather_spread.toml")
    with pytest.raises(gp.InputError, match=r"waypoints\[0\]\.t = 6 is not a knot for intervals = 25"):
        gp.plan(problem, intervals=25)
    with pytest.raises(gp.InputError, match="intervals must be a whole number"):
        gp.plan(problem, intervals=2.7)
    _, plan = _gather_spread_at_20_intervals()
    assert np.allclose(plan(6.0), [10.0, 0.0, 0.5, 0.0, 0.1], atol=1e-6)


def test_variance_abstraction_plans_and_tracks_collinear_robots():
    """Eq. (34) is defined for collinear robots (only coincident ones are degenerate): a line of
    robots is planned and tracked under the variance abstraction, and the covariance one refuses it."""
    line = np.column_stack([np.arange(6.0), 0.5 * np.arange(6.0)]).tolist()
    data = {"abstraction": "variance", "robots": {"positions": line}, "horizon": {"T": 1.0},
            "target": {"mu": [10.0, 0.0], "sigma": 1.0}, "workspace": {"bounds": [[-10.0, 20.0], [-10.0, 10.0]]},
            "solver": {"intervals": 5}}
    problem = gp.problem_from_dict(data)
    plan = gp.plan(problem)
    run = gp.track(problem, plan)
    assert run.passed
    assert np.allclose(run.simulation.g[-1], [10.0, 0.0, 1.0], atol=1e-9)
    assert run.energy == pytest.approx(gp.geodesic_energy(problem.g0, [10, 0, 1], 1.0, 6, 2, "variance"), rel=1e-8)
    with pytest.raises(gp.ProblemFileError, match=r"robots: .*lambda_min"):
        gp.problem_from_dict({**data, "abstraction": "covariance", "target": {"mu": [10, 0], "Sigma": [[1, 0], [0, 1]]}})


def test_track_rejects_a_plan_for_other_robots():
    problem = free_space("variance", K=5)
    plan = gp.plan(problem)
    other = problem.replace(q0=problem.q0 + 1.0)
    with pytest.raises(gp.InputError, match="the plan was made for another configuration"):
        gp.track(other, plan)


@pytest.mark.xdist_group("paper_tunnel_tracked")  # the tests of that run share a worker: it is made once
def test_rate_is_the_derivative_of_the_plan():
    """Central differences (h = 1e-6, error O(h^2)) of plan(t) inside the intervals equal plan.rate."""
    problem, plan, _ = _tracked("paper_tunnel")
    h = 1e-6
    for t in plan.times[:-1] + 0.37 * np.diff(plan.times):
        fd = (plan(t + h) - plan(t - h)) / (2 * h)
        assert np.abs(fd - plan.rate(t)).max() <= 1e-5 * max(1.0, np.abs(fd).max())


def test_minimum_time_of_a_translation():
    """Translation by 12 with speed limit 3 and the shape kept: every robot moves at the limit,
    so T* = 12 / 3 = 4 (closed form)."""
    problem = free_space("covariance", K=8, T=None, cost="time",
                         target={"mu": [5.1 + 12.0, 5.7], "Sigma": gp.group_state(PAPER_Q0).Sigma.tolist()},
                         constraints={"max_speed": 3.0})
    plan = gp.plan(problem)
    assert plan.T == pytest.approx(4.0, rel=1e-6)
    run = gp.track(problem, plan, control_period=plan.T / 400)
    assert run.simulation.speed_max.max() <= 3.0 * (1 + 1e-6)


def test_grouping_and_speed_hold_in_the_tracked_run():
    """Grouping D = 8 and speed <= 12 on the paper's robots (widest pair 7.07 at t = 0), towards a
    long ellipse: measured on every robot pair at every control instant and every robot's speed
    at every step. Without the grouping bound the same mission is cheaper and wider than 8."""
    target = {"mu": [15.0, 2.0], "Sigma": [[9.0, 0.0], [0.0, 0.5]]}
    loose = free_space("covariance", K=20, target=target, constraints={"max_speed": 12.0})
    tight = free_space("covariance", K=20, target=target, constraints={"grouping": 8.0, "max_speed": 12.0})
    plan_loose, plan = gp.plan(loose), gp.plan(tight)
    run_loose, run = gp.track(loose, plan_loose), gp.track(tight, plan)
    assert max(pdist(q).max() for q in run_loose.simulation.positions) > 8.0  # the bound acts
    assert max(pdist(q).max() for q in run.simulation.positions) <= 8.0 * (1 + 1e-6)
    assert plan.energy > plan_loose.energy
    assert run.simulation.speed_max.max() <= 12.0 * (1 + 1e-6)
    assert run.passed and run_loose.passed
    # the grouping promise watches every robot at every integration step: never narrower than
    # the brute-force widest pair at the recorded control instants
    wide = next(p for p in run.promises if p.name == "grouping")
    assert wide.kept and 8.0 - wide.worst >= max(pdist(q).max() for q in run.simulation.positions) - 1e-12


def test_grouping_violated_at_start_is_reported():
    with pytest.raises(gp.InfeasibleProblemError, match=r"grouping at t = 0: the farthest robots are 7\.071"):
        gp.plan(free_space("covariance", constraints={"grouping": 5.0}))


@functools.lru_cache(maxsize=None)
def _tracked(name):
    """Plan and track a shipped mission once per test session (several tests read the result)."""
    problem = gp.load_problem(PROBLEMS / f"{name}.toml")
    plan = gp.plan(problem)
    run = gp.track(problem, plan)
    return problem, plan, run


@pytest.mark.xdist_group("paper_tunnel_tracked")  # the tests of that run share a worker: it is made once
def test_paper_tunnel_mission():
    """Sec. 4.1's robots and tunnel, planned optimally: cheaper than the paper's hand-made fields
    (their energy from the closed form of test_simulate) and dearer than free space
    (N W2^2 / T = 673.9: the tunnel costs the difference); tracked exactly."""
    problem, plan, run = _tracked("paper_tunnel")
    free = gp.geodesic_energy(problem.g0, problem.target.vector(problem.abstraction), 2.0, 10, 2, problem.abstraction)
    assert free < plan.energy < paper_energy_closed_form()
    assert run.passed and run.exact and run.robots_outside == 0 and run.min_clearance > 0
    assert run.energy == pytest.approx(plan.energy, rel=1e-9)
    assert np.allclose(run.simulation.g[-1], problem.target.vector(problem.abstraction), atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["obstacle_field", "gather_spread", "s_bend"])
def test_shipped_missions_tracked(name):
    """Every promise kept: no robot ever outside the free space (every robot, every step, exact
    distances), the separation kept by every pair, tracked exactly (realised/planned energy 1 to
    1e-9: knots on control instants), the target reached."""
    problem, plan, run = _tracked(name)
    assert plan.success
    assert run.passed, [p.line() for p in run.broken]
    assert run.exact and abs(run.energy_ratio - 1) <= 1e-9
    sep = problem.constraints.separation
    if sep is not None:
        assert run.closest_pair >= sep * (1 - 1e-9)
    if name == "gather_spread":  # the waypoint: the tight formation in the gate at t = 6
        assert np.allclose(plan(6.0), [10.0, 0.0, 0.5, 0.0, 0.1], atol=1e-6)


def test_s_bend_variance_passes_with_the_exact_hull_but_not_as_a_circle():
    """Under eq. (34) the thin formation only scales; its circle (rho*) is wider than the corridor
    at t = 0, so the circle bound is refused before IPOPT runs, naming the cell and the remedy. The
    robots' hull, which eq. (34) also moves exactly, passes: the formation, unrotated, fits the
    30-degree leg (width 5.5 sin 30 + 1 cos 30 < 3.4 at the scale the separation allows)."""
    data = gp.load_problem(PROBLEMS / "s_bend.toml").to_dict()
    data["abstraction"] = "variance"
    data["target"] = {"mu": data["target"]["mu"], "sigma": 3.1458333333333335}
    data["constraints"]["bound"] = "invariant"
    with pytest.raises(gp.InfeasibleProblemError, match=r"containment at t = 0: the initial enclosing circle.*"
                                                        r"workspace\.corridor\[0\].*bound = 'hull'"):
        gp.plan(gp.problem_from_dict(data))
    data["constraints"]["bound"] = "hull"
    problem = gp.problem_from_dict(data)
    plan = gp.plan(problem)
    assert plan.success
    assert V.check_free_space(problem, plan).passed and V.check_separation(problem, plan).passed


@pytest.mark.slow
def test_swarm_100k_mission():
    """N = 10^5 through a corridor: plans (the OCP does not grow with N) and tracks with every
    robot inside the free space at every step."""
    problem, plan, run = _tracked("swarm_100k")
    assert problem.n_robots == 100_000
    assert run.passed and run.robots_outside == 0 and run.min_clearance > 0
    assert abs(run.energy_ratio - 1) <= 1e-9
    # every robot kept at 11 instants; the last one is the plan's target state
    assert run.snapshots.shape == (11, 100_000, 2) and np.isfinite(run.snapshots).all()
    final = gp.group_state(run.snapshots[-1].astype(float))
    assert np.allclose(final.mu, problem.target.mu, atol=1e-4)
    assert np.allclose(final.Sigma, problem.target.Sigma, atol=1e-4)  # float32 storage


def test_infeasible_mission_names_constraint_and_time():
    """A speed limit of 1 for a 10 m move in 2 s: IPOPT proves infeasibility, and the error names
    the constraint family and the time, not a generic failure."""
    problem = free_space("covariance", K=8, constraints={"max_speed": 1.0})
    with pytest.raises(gp.InfeasibleProblemError) as info:
        gp.plan(problem)
    msg = str(info.value)
    assert "speed" in msg and "t = " in msg


def test_initial_set_outside_first_cell_is_named():
    """The paper's bound sqrt(N sigma) at t = 0 is a circle of radius 8.5: it does not fit the
    tunnel mission's first cell, and the error says so and what to do."""
    data = gp.load_problem(PROBLEMS / "paper_tunnel.toml").to_dict()
    data["constraints"]["bound"] = "paper"
    with pytest.raises(gp.InfeasibleProblemError, match=r"containment at t = 0.*leaves workspace\.corridor\[0\].*"
                                                        r"'hull'"):
        gp.plan(gp.problem_from_dict(data))


def test_plan_round_trips_through_json():
    plan = gp.plan(free_space("variance", K=5))
    again = gp.Plan.from_dict(plan.to_dict())
    times = [0.0, 0.3, 1.7, 2.0]
    assert np.allclose(again.sample(times), plan.sample(times)) and np.allclose(again.sample_rates(times),
                                                                              plan.sample_rates(times))


def test_target_region_and_worst_case_bound():
    """A target region instead of a state: the final ellipse (bound N - 1, Samuelson) lies inside
    it, and the plan costs no more than a feasible candidate in closed form: the geodesic to the
    region's centre with the start's shape scaled to fit (docs/design.md sec. 4)."""
    region = [[12.0, -3.0], [20.0, -3.0], [20.0, 5.0], [12.0, 5.0]]
    problem = free_space("covariance", K=6, target={"region": region}, constraints={"bound": "worst_case"})
    plan = gp.plan(problem)
    assert problem.rho == 9.0
    mu, Sigma = gp.unpack(plan(plan.T), 2, "covariance")
    poly = gp.ConvexPolygon(region)
    reach = np.sqrt(9.0 * np.einsum("ij,jk,ik->i", poly.A, Sigma, poly.A))
    assert np.all(poly.A @ mu + reach <= poly.b + 1e-6)
    S0 = gp.group_state(PAPER_Q0).Sigma
    c = 4.0 / (3.0 * np.sqrt(np.linalg.eigvalsh(S0)[-1]))  # sqrt(9 lambda_max(c^2 S0)) = 4, the half-width
    candidate = gp.geodesic_energy(problem.g0, gp.pack([16.0, 1.0], c**2 * S0, "covariance"), 2.0, 10, 2, "covariance")
    assert plan.energy <= candidate * (1 + 1e-9)


def _zigzag_with_floor(count=10, K=20):
    """Robots from a 4 m box through a zig-zag corridor (four cells) with lambda_min(Sigma) >= 0.2:
    the group squeezes to the floor in both directions at once in the narrow legs."""
    return gp.problem_from_dict({
        "name": "zigzag floor", "abstraction": "covariance",
        "robots": {"count": count, "seed": 11, "box": [[0.0, 4.0], [0.0, 4.0]]}, "horizon": {"T": 15.0},
        "target": {"mu": [19.5, 1.5], "Sigma": [[0.8, 0.0], [0.0, 1.5]]},
        "workspace": {"bounds": [[-1.0, 22.0], [-2.0, 14.0]],
                      "corridor": [[[-1, -1], [8, -1], [8, 5], [-1, 5]], [[5, -1], [10, -1], [10, 14], [5, 14]],
                                   [[7, 9.5], [20, 9.5], [20, 14], [7, 14]], [[16.5, -2], [22, -2], [22, 14], [16.5, 14]]]},
        "constraints": {"min_eigenvalue": 0.2}, "solver": {"intervals": K}})


@functools.lru_cache(maxsize=None)
def _zigzag_plan():
    """_zigzag_with_floor() and its plan, made once for the tests here and in test_tracking."""
    mission = _zigzag_with_floor()
    return mission, gp.plan(mission)


def _lambda_min_over_every_t(mission, plan, samples=200):
    """lambda_min of the planned robots' covariance Phi(s) Sigma_0 Phi(s)^T, Phi linear between
    knots, on a dense grid of every interval (numpy's eigvalsh, not the planner's rows)."""
    S0 = np.cov(mission.q0.T, bias=True)
    s = np.linspace(0.0, 1.0, samples + 1)
    P = (1 - s)[None, :, None, None] * plan.Phi[:-1, None] + s[None, :, None, None] * plan.Phi[1:, None]
    return np.linalg.eigvalsh(P @ S0 @ np.swapaxes(P, -1, -2))[..., 0]


@pytest.mark.xdist_group("zigzag")  # with test_tracking's run of it: one worker, the plan made once
def test_the_eigenvalue_floor_holds_where_both_eigenvalues_bind():
    """constraints.min_eigenvalue = 0.2 on a group squeezed to the floor in both directions. The
    floor was two rows, S11 >= f and det(Sigma - f I) >= 0 (Sylvester's test for definiteness):
    at S11 = f any S22 passed, and a 500-robot version planned 'optimal' with lambda_min 0.075.
    With every principal minor the determinant, a product of two small numbers there, let
    lambda_min 1e-4 under (IPOPT's tolerance on it). Now the planner checks lambda_min itself and
    raises the knot's floor where it falls short: the floor holds at every t (within 1e-9 of
    it: the rows keep ten times IPOPT's tolerance above), and plan.margins reports it exactly."""
    mission, plan = _zigzag_plan()
    lam = _lambda_min_over_every_t(mission, plan)
    assert lam.min() >= 0.2 - 1e-9, lam.min()
    knots = np.linalg.eigvalsh(plan.Phi @ np.cov(mission.q0.T, bias=True) @ np.swapaxes(plan.Phi, 1, 2))[1:, 0]
    assert plan.margins["degeneracy"]["min"] == pytest.approx(knots.min() - 0.2, abs=1e-12)
    assert knots.min() - 0.2 < 1e-4  # the floor binds: the test exercises it


def test_an_eigenvalue_floor_no_motion_can_keep_is_refused_naming_it():
    """Four robots 1 m apart through a slot 0.9 m wide with min_eigenvalue = 0.2: inside the slot
    the centres span at most 0.8 m across it, a variance of at most 0.16 < 0.2. The plan came out
    'optimal' with lambda_min 0.16 (and every command that read it exited 0)."""
    data = {"name": "slot", "abstraction": "covariance", "robot_radius": 0.05,
            "robots": {"positions": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]}, "horizon": {"T": 6.0},
            "target": {"mu": [12.0, 0.5], "Sigma": [[0.25, 0.0], [0.0, 0.25]]},
            "workspace": {"bounds": [[-3.0, 15.0], [-3.0, 4.0]],
                          "corridor": [[[-3.0, -3.0], [5.0, -3.0], [5.0, 4.0], [-3.0, 4.0]],
                                       [[3.0, 0.05], [9.0, 0.05], [9.0, 0.95], [3.0, 0.95]],
                                       [[7.0, -3.0], [15.0, -3.0], [15.0, 4.0], [7.0, 4.0]]]},
            "constraints": {"min_eigenvalue": 0.2}}
    with pytest.raises(gp.InfeasibleProblemError, match=r"the degeneracy constraint by 0\.04 at lambda_min\(Sigma\) >= "
                                                        r"0\.2 at t = .*cannot keep lambda_min\(Sigma\) above its floor "
                                                        r"there \(constraints\.min_eigenvalue\)"):
        gp.plan(gp.problem_from_dict(data))
    # a slot 1.1 m wide (variance across up to 0.25) plans, and keeps the floor at every t
    data["workspace"]["corridor"][1] = [[3.0, -0.05], [9.0, -0.05], [9.0, 1.05], [3.0, 1.05]]
    mission = gp.problem_from_dict(data)
    assert _lambda_min_over_every_t(mission, gp.plan(mission)).min() >= 0.2 - 1e-9


def test_a_target_spread_under_the_eigenvalue_floor_is_refused_before_solving():
    """min_eigenvalue above the target's own lambda_min: no plan can end at the target. IPOPT ran
    on (0.5 s an iteration on a 5-robot mission, 22 minutes and counting, at 1e6); now it is
    refused at once, naming both numbers. The variance abstraction alike (its floor is on sigma)."""
    base = free_space("covariance", K=6).to_dict()  # target Sigma [[0.6, 0.3], [0.3, 0.4]]
    lam = float(np.linalg.eigvalsh([[0.6, 0.3], [0.3, 0.4]])[0])
    for floor in (1e6, 0.5):
        data = {**base, "constraints": {"min_eigenvalue": floor}}
        with pytest.raises(gp.InfeasibleProblemError, match=rf"target: its lambda_min\(Sigma\) {lam:.4g} is under the "
                                                            rf"floor {re.escape(f'{floor:g}')} \(constraints\.min_eigenvalue\)"):
            gp.plan(gp.problem_from_dict(data))
    # target sigma = 0.4, the mean squared distance from the mean (the trace of Sigma); the plan
    # scales the start's shape, so the target's lambda_min(Sigma) is 0.4 / tr(Sigma0) of the start's
    S0 = np.cov(PAPER_Q0.T, bias=True)
    lam = 0.4 / np.trace(S0) * np.linalg.eigvalsh(S0)[0]
    data = {**free_space("variance", K=6).to_dict(), "constraints": {"min_eigenvalue": 1.0}}
    with pytest.raises(gp.InfeasibleProblemError, match=rf"target: its lambda_min\(Sigma\) {lam:.4g} is under the floor 1 "):
        gp.plan(gp.problem_from_dict(data))


def _two_rings(Sigma):
    """72 robots on two rings (48 at 2 m, 24 at 1 m) to a target of the given covariance, with
    separation 0.15: the target's spread fixes the formation up to a rotation."""
    a, b = 2 * np.pi * np.arange(48) / 48, 2 * np.pi * (np.arange(24) + 0.5) / 24 + 0.1 - np.pi / 24
    q = np.vstack([2 * np.column_stack([np.cos(a), np.sin(a)]), np.column_stack([np.cos(b), np.sin(b)])])
    return gp.Mission(q, gp.Target(mu=[16.0, 1.0], Sigma=Sigma), 8.0, gp.Workspace(bounds=[[-3, 21], [-6, 7]]),
                      robot_radius=0.05, constraints=gp.Constraints(separation=0.15), solver=gp.SolverOptions(intervals=8))


def test_a_target_whose_every_orientation_breaks_the_separation_is_refused():
    """Target Sigma [[1.5, 0.6], [0.6, 0.8]]: Phi = S^(1/2) R S0^(-1/2), and over every rotation R
    the closest pair is at most 0.145 apart (an independent scan: 3600 angles of brute-force
    pairs) against a separation of 0.15. IPOPT spent 5 s to call it "probably infeasible" at
    the closest pairs at t = 8; the precheck proves it (a bound on the turn between its 360
    orientations) and names the target. A target that some rotation keeps apart is not refused."""
    from scipy.linalg import sqrtm

    bad = _two_rings([[1.5, 0.6], [0.6, 0.8]])
    dev = bad.q0 - bad.q0.mean(axis=0)
    S0 = np.cov(bad.q0.T, bias=True)
    A, B = np.real(sqrtm(np.array([[1.5, 0.6], [0.6, 0.8]]))), np.linalg.inv(np.real(sqrtm(S0)))
    scan = max(pdist(dev @ (A @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) @ B).T).min()
               for t in np.linspace(0, np.pi, 3600))
    assert scan < 0.15
    with pytest.raises(gp.InfeasibleProblemError, match=r"target: its spread fixes the formation up to a rotation, "
                                                        r"and every rotation puts two robots closer than "
                                                        r"constraints\.separation = 0\.15"):
        gp.plan(bad)
    good = _two_rings([[1.8, 0.3], [0.3, 1.2]])
    gp.planner.precheck._check_state_pairs(good, gp.planner.ocp.Start.of(good), good.target)  # no proof: passes


def test_a_target_region_outside_every_free_cell_is_refused_before_solving():
    """s_bend with its target a region above the last leg (y from 9.0 to 12.0 m; the leg ends at
    8.7 m): no robot can end inside it. IPOPT took 130 iterations (3.5 s) to report the corridor,
    the region, the step maps and the separation all violated; the region itself is named now, with
    its room: the largest disc in its overlap with a cell has radius 0 (disjoint), a robot needs 0.05."""
    data = gp.load_problem(PROBLEMS / "s_bend.toml").to_dict()
    data["target"] = {"region": [[20.0, 9.0], [24.0, 9.0], [24.0, 12.0], [20.0, 12.0]]}
    with pytest.raises(gp.InfeasibleProblemError, match=r"target\.region: no free cell overlaps it with room for a "
                                                        r"robot \(largest disc in an overlap: radius 0; a robot "
                                                        r"needs 0\.05\)"):
        gp.plan(gp.problem_from_dict(data))
    # overlapping the leg by 0.2 m leaves room for a robot (a disc of radius 0.1): not refused here
    data["target"] = {"region": [[20.0, 8.5], [24.0, 8.5], [24.0, 12.0], [20.0, 12.0]]}
    assert gp.planner.precheck.region_room(gp.problem_from_dict(data), gp.problem_from_dict(data).target) == \
        pytest.approx(0.1, abs=1e-9)


# ----------------------------------------------------------------------------- issue: feasible missions plan
def _square_of_robots(bound):
    """A 5 x 5 grid that fills a 4 x 4 square cell up to 0.05 of its walls: every robot is inside,
    but the ellipse rho* (through the corner robots) pokes out of the square's sides."""
    xs = np.linspace(0.05, 3.95, 5)
    q = np.array([[x, y] for x in xs for y in xs])
    data = {"abstraction": "covariance", "robots": {"positions": q.tolist()}, "horizon": {"T": 2.0},
            "target": {"mu": [10.0, 2.0], "Sigma": [[1.0, 0.0], [0.0, 1.0]]},
            "workspace": {"bounds": [[0.0, 14.0], [0.0, 4.0]],
                          "corridor": [[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]],
                                       [[2.0, 0.0], [14.0, 0.0], [14.0, 4.0], [2.0, 4.0]]]},
            "constraints": {"bound": bound}, "solver": {"intervals": 10}}
    return gp.problem_from_dict(data)


def test_robots_inside_but_ellipse_outside_plan_with_the_hull():
    """The rho* ellipse leaves the first cell at t = 0 (refused, as before); the exact hull bound,
    the default, plans it, and every robot's planned segment is in the free space at every t
    (checked per robot, exactly)."""
    with pytest.raises(gp.InfeasibleProblemError, match="containment at t = 0"):
        gp.plan(_square_of_robots("invariant"))
    problem = _square_of_robots("hull")
    plan = gp.plan(problem)
    assert plan.success and plan.bound == "hull"
    assert V.check_free_space(problem, plan).passed


def test_robots_exactly_on_a_wall_are_accepted():
    """Clearance 0 up to rounding (a robot on the boundary) is inside, within 1e-9 of the
    workspace's size; 1e-6 outside is refused naming the robot."""
    q = PAPER_Q0.copy()
    q[0] = [2.0, 7.0 - 1e-17]  # on the line y = 7 - 0 (the bounds' top after the shift below)
    data = {"abstraction": "variance", "robots": {"positions": q.tolist()}, "horizon": {"T": 1.0},
            "target": {"mu": [5.0, 5.0], "sigma": 1.0}, "workspace": {"bounds": [[2.0, 20.0], [3.0, 9.0]]}}
    problem = gp.problem_from_dict(data)  # robots at x = 2 (robot 7) and y = 3 (robot 2) lie on walls
    assert problem.workspace.clearance(problem.q0).min() <= 0
    assert gp.plan(problem).success
    data["robots"]["positions"][7] = [2.0 - 1e-6, 7.0]
    with pytest.raises(gp.ProblemFileError, match=r"robots: .*robot 7"):
        gp.problem_from_dict(data)


# ----------------------------------------------------------------------------- issue: say what went wrong
def test_iteration_limit_is_its_own_error():
    """Three IPOPT iterations cannot plan the paper's tunnel (it takes 8): the error says so and what
    to do, instead of calling the mission infeasible."""
    problem = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    problem = problem.replace(solver=problem.solver.replace(max_iter=3))
    with pytest.raises(gp.IterationLimitError, match=r"raise solver\.max_iter \(now 3\)"):
        gp.plan(problem)
    plan = gp.plan(problem, raise_on_failure=False)
    assert plan.status == "iteration_limit" and not plan.success


def test_targets_that_cannot_be_reached_are_named_before_solving():
    base = free_space("covariance", K=6).to_dict()
    base["workspace"] = {"bounds": [[-2.0, 22.0], [-8.0, 12.0]],
                         "corridor": [[[-2.0, -8.0], [12.0, -8.0], [12.0, 12.0], [-2.0, 12.0]],
                                      [[6.0, -2.2], [22.0, -2.2], [22.0, 2.2], [6.0, 2.2]]]}
    outside = {**base, "target": {"mu": [30.0, 0.0], "Sigma": [[0.5, 0], [0, 0.5]]}}
    with pytest.raises(gp.ProblemFileError, match=r"target\.mu: \[30\.0, 0\.0\] lies outside workspace\.bounds"):
        gp.problem_from_dict(outside)
    # Sigma so large that even the thinnest formation with these moments (std 2.65 along y, and at
    # least std / sqrt(N - 1) of reach) cannot fit the strip of half-width 2.2 at x = 20
    wide = {**base, "target": {"mu": [20.0, 0.0], "Sigma": [[0.3, 0], [0, 60.0]]}}
    with pytest.raises(gp.InfeasibleProblemError, match=r"target: the formation .* fits in no free cell"):
        gp.plan(gp.problem_from_dict(wide))
    # a target formation that overlaps a disc for every orientation
    disc = {**base, "target": {"mu": [16.0, 0.0], "Sigma": [[0.5, 0], [0, 0.5]]}}
    disc["workspace"] = {**base["workspace"], "discs": [{"center": [16.0, 0.3], "radius": 0.5}]}
    with pytest.raises(gp.InfeasibleProblemError, match=r"target: .*cannot be clear of workspace\.discs\[0\]"):
        gp.plan(gp.problem_from_dict(disc))


def test_an_obstacle_inside_the_start_formation_is_named_before_solving():
    """The plan keeps a line between the group and each obstacle from t = 0 (sec. 3.3's
    separating-line constraint), so a disc inside the robots' hull (a robot stuck inside the
    formation, in a re-plan) is infeasible by construction: refused at once, naming the disc
    (IPOPT needed 0.33 s on paper_tunnel, 10.6 s on s_bend, to report a local infeasibility)."""
    mission = gp.missions.load("paper_tunnel")
    ws = mission.workspace
    rock = gp.Disc([5.1, 5.7], 0.3, name="rock")  # the robots' mean; robot 0 is 0.71 m away
    blocked = mission.replace(workspace=gp.Workspace(bounds=ws.bounds, corridor=ws.cells, discs=[rock]))
    with pytest.raises(gp.InfeasibleProblemError, match=r"obstacles constraint at t = 0: rock meets the robots' "
                                                        r"convex hull \(0\.4 too close"):
        gp.GroupOCP(blocked).solve()
    # the same disc beside the formation (clear of the hull by 0.5 m) is planned around
    beside = gp.Disc([0.0, 3.0], 0.3, name="rock")
    assert gp.plan(mission.replace(workspace=gp.Workspace(bounds=ws.bounds, corridor=ws.cells,
                                                          discs=[beside]))).success


def test_equalities_and_the_speed_margin_are_reported():
    """The target's and the step maps' equalities appear in the margins (as residuals), and the
    speed limit keeps a relative margin of 1e-6: no robot exceeds it at all (exact per robot)."""
    problem = free_space("covariance", K=8, constraints={"max_speed": 8.0})
    plan = gp.plan(problem)
    assert {"target", "step map symmetry", "speed"} <= set(plan.margins)
    assert abs(plan.margins["target"]["min"]) <= 1e-7
    v = plan.robot_velocities(plan.times[:-1])
    assert np.sqrt((v**2).sum(axis=2)).max() <= 8.0


def test_library_calls_validate_their_arguments():
    problem = free_space("variance", K=4)
    with pytest.raises(gp.InputError, match="mission must be a groupplan.Mission"):
        gp.plan(None)
    with pytest.raises(gp.InputError, match=r"horizon\.T must be >= 1e-06; got -1"):
        problem.replace(T=-1.0)
    with pytest.raises(gp.InputError, match="unknown field"):
        problem.replace(horizon=3)


# ----------------------------------------------------------------------------- the planner is an object
def test_a_built_program_is_solved_again_without_a_rebuild():
    """A perturbed start, a new target and a new horizon re-solve the built program (one build);
    each answer equals a fresh plan of the changed mission to IPOPT's tolerance."""
    problem = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    ocp = gp.GroupOCP(problem)
    first = ocp.solve()
    q = problem.q0 + np.random.default_rng(1).normal(scale=0.02, size=problem.q0.shape)
    again = ocp.solve(start=q)
    moved = ocp.solve(target=gp.Target(mu=[15.0, 0.5], sigma=0.5))
    longer = ocp.solve(T=2.5)
    assert ocp.builds == 1 and not again.info["rebuilt"] and first.info["rebuilt"]
    assert again.energy == pytest.approx(gp.plan(problem.replace(robots=q)).energy, rel=1e-6)
    assert moved.energy == pytest.approx(gp.plan(problem.replace(target=gp.Target(mu=[15.0, 0.5], sigma=0.5))).energy,
                                         rel=1e-6)
    assert longer.T == 2.5 and longer.energy < first.energy  # more time, less energy (energy ~ 1/T)


@pytest.mark.xdist_group("gather_spread_20")  # the tests of that plan share a worker: it is made once
def test_separation_is_certified_for_every_pair_at_every_t():
    """gather_spread: the closest pair over every interval, by brute force over all 1770 pairs and
    the exact minimum of each pair's quadratic, is at least the separation."""
    problem, plan = _gather_spread_at_20_intervals()
    dev = problem.q0 - problem.q0.mean(axis=0)
    worst = min(gp.pairs.all_pairs_minimum(dev, plan.Phi[j], plan.Phi[j + 1])[1].min() for j in range(plan.K))
    assert worst >= problem.constraints.separation * (1 - 1e-9)
    assert plan.margins["separation (every pair, every t)"]["min"] >= -1e-9


def _hull_rows_of(plan, mission):
    """Independent of the program: every hull vertex of the start, moved by the plan's maps, against
    its interval's cell at both knots; returns the least ``b - a . x - robot_radius``."""
    from scipy.spatial import ConvexHull

    dev = mission.q0 - mission.q0.mean(axis=0)
    hull = dev[ConvexHull(dev).vertices]
    cells = mission.workspace.free_cells
    worst = np.inf
    for j in range(plan.K):
        cell = cells[plan.cells[j]]
        for k in (j, j + 1):
            x = plan.mu[k] + hull @ plan.Phi[k].T
            worst = min(worst, float(np.min(cell.b[None] - x @ cell.A.T)) - mission.robot_radius)
    return worst


def _s_bend_speed_limited():
    """s_bend at 40 intervals with a speed limit of 9."""
    mission = gp.load_problem(PROBLEMS / "s_bend.toml")
    return mission.replace(solver=mission.solver.replace(intervals=40),
                           constraints=mission.constraints.replace(max_speed=9.0))


@functools.lru_cache(maxsize=None)
def _every_vertex_held():
    """The plan of _s_bend_speed_limited with every hull vertex held (the slots capped at the
    hull's), made once for both widths below: the same mission and program, so the same plan."""
    import groupplan.planner.enclosure as enclosure

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(enclosure, "VERTEX_SLOTS", 64)  # capped at the hull's slots: every vertex
        return gp.GroupOCP(_s_bend_speed_limited()).solve()


@pytest.mark.xdist_group("s_bend_every_vertex")  # both widths share a worker: the plan they compare with is made once
@pytest.mark.parametrize("width", [1, 2])
def test_a_few_held_vertices_give_the_plan_with_every_vertex_held(monkeypatch, width):
    """The program holds only a few hull vertices per row group (a cell face, an interval's speed)
    and checks the rest after each solve. Here the first slots are made the least binding vertices
    (the warm start would pick the right ones), so the rounds must find and swap in the binding
    ones: with one or two held vertices the plan equals the one with every vertex held (rel 1e-6 in
    energy; 1e-4 in the maps and means: at an optimum the energy is flat to first order, so a solver
    tolerance of 1e-8 pins the variables to about its square root), and the reported corridor and
    speed margins are the least over every vertex, computed here from the plan alone."""
    import groupplan.planner.enclosure as enclosure

    mission = _s_bend_speed_limited()
    full = _every_vertex_held()
    monkeypatch.setattr(enclosure, "VERTEX_SLOTS", width)
    choose = enclosure.HullEnclosure.slot_values
    calls = []

    def worst_first(self, rows, hull, band=None):
        calls.append(1)
        return choose(self, -rows if len(calls) == 1 else rows, hull, band)

    monkeypatch.setattr(enclosure.HullEnclosure, "slot_values", worst_first)
    few = gp.GroupOCP(mission).solve()
    assert few.info["solves"] >= 2  # the first slots did not hold
    assert few.success and few.energy == pytest.approx(full.energy, rel=1e-6)
    assert np.abs(few.Phi - full.Phi).max() < 1e-4 and np.abs(few.mu - full.mu).max() < 1e-4
    independent = _hull_rows_of(few, mission)
    assert independent >= -1e-9
    # the margin is relative to the robot radius plus the built-in safety (1e-7 of the workspace)
    assert few.margins["corridor"]["min"] == pytest.approx(independent - 1e-7 * mission.workspace.extent, abs=1e-9)
    dev = mission.q0 - mission.q0.mean(axis=0)
    v = (np.diff(few.mu, axis=0)[:, None, :] + np.einsum("kij,nj->kni", np.diff(few.Phi, axis=0), dev)) / np.diff(few.times)[:, None, None]
    fastest = float(np.sqrt(np.einsum("kni,kni->kn", v, v)).max())
    assert fastest <= 9.0 * (1 + 1e-8)
    assert few.margins["speed"]["min"] == pytest.approx(full.margins["speed"]["min"], abs=1e-6)


def _four_obstacles(bound="hull", min_eigenvalue=None):
    """The free-space mission with a disc and a polygon by the way and two discs far from it."""
    extra = {} if min_eigenvalue is None else {"min_eigenvalue": min_eigenvalue}
    data = free_space("covariance", K=12, constraints={"bound": bound, **extra}).to_dict()
    data["workspace"] = {"bounds": [[-5.0, 25.0], [-10.0, 15.0]],
                         "discs": [{"center": [10.0, 4.0], "radius": 1.5}, {"center": [22.0, -8.0], "radius": 0.5},
                                   {"center": [-3.0, 12.0], "radius": 0.5}],
                         "polygons": [[[8.0, -3.0], [12.0, -3.0], [11.0, 0.5], [8.5, 0.0]]]}
    data["robot_radius"] = 0.1
    return gp.problem_from_dict(data)


@functools.lru_cache(maxsize=None)
def _a_line_for_every_obstacle(bound):
    """The plan of _four_obstacles with a line for every (obstacle, interval), made once per bound
    (the hull's for both slot counts below: the same mission and program, so the same plan)."""
    import groupplan.planner.lines as lines

    mission = _four_obstacles(bound, min_eigenvalue=1e-3 if bound == "invariant" else None)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(lines, "LINE_SLOTS", 4)
        return gp.GroupOCP(mission).solve()


@pytest.mark.xdist_group("four_obstacles_every_line")  # one worker: the plans compared with are made once
@pytest.mark.parametrize("slots, bound", [(1, "hull"), (2, "hull"), (1, "invariant")])
def test_lines_for_the_nearest_obstacles_give_the_plan_with_a_line_for_every_obstacle(monkeypatch, slots, bound):
    """Four obstacles, each interval holding lines for only one or two of them: the first lines
    are given to the farthest obstacles (the warm start would pick the nearest), so the rounds
    must move them to the two by the way. The plan equals the one with a line for every
    (obstacle, interval) (rel 1e-8 in energy, 1e-6 in the maps: measured 5e-10), the per-robot
    check of verify (every robot's segment against every obstacle, independent of the program)
    passes, and the obstacle margin names an obstacle. For the hull and for the rho* ellipse
    (whose support function the distance bound uses).

    The ellipse's plan is made with a floor of 1e-3 on lambda_min(Sigma) (the default is 0.022
    here): from the first round's wrong lines the group passes through the disc and the polygon,
    and pushed back out it squeezes to the default floor, a second local optimum (739.70 against
    719.47) once the floor held exactly; before, its rows let lambda_min under it on one axis and
    the rounds slid past (docs/design.md sec. 6). The lines are what is tested here."""
    import groupplan.planner.lines as lines

    mission = _four_obstacles(bound, min_eigenvalue=1e-3 if bound == "invariant" else None)
    every = _a_line_for_every_obstacle(bound)
    monkeypatch.setattr(lines, "LINE_SLOTS", slots)
    choose = lines.ObstacleLines.choose
    calls = []

    def farthest_first(self, gap):
        calls.append(1)
        return choose(self, -gap if len(calls) == 1 else gap)

    monkeypatch.setattr(lines.ObstacleLines, "choose", farthest_first)
    ocp = gp.GroupOCP(mission)
    few = ocp.solve()
    assert few.info["solves"] > every.info["solves"] and ocp.lines.slots == slots  # the first lines did not hold
    assert few.energy == pytest.approx(every.energy, rel=1e-8)
    assert np.abs(few.Phi - every.Phi).max() < 1e-6 and np.abs(few.mu - every.mu).max() < 1e-6
    assert V.check_free_space(mission, few).passed
    assert few.margins["obstacles"]["where"].startswith("workspace.")


def test_an_obstacle_whose_line_the_rounds_cannot_settle_is_no_plan(monkeypatch):
    """With the rounds cut to one and the first lines given to the farthest obstacles, the group
    crosses an obstacle that holds no line: that is no plan (SolverError naming the obstacle and
    the interval), not an 'optimal' one."""
    import groupplan.planner.lines as lines
    import groupplan.planner.ocp as ocp_module

    monkeypatch.setattr(lines, "LINE_SLOTS", 1)
    monkeypatch.setattr(ocp_module, "ROUNDS", 1)
    choose = lines.ObstacleLines.choose
    monkeypatch.setattr(lines.ObstacleLines, "choose", lambda self, gap: choose(self, -gap))
    with pytest.raises(gp.SolverError, match=r"obstacles: after 1 rounds workspace\.(discs|polygons)\[0\] may overlap "
                                             r"the group's set by [0-9.e-]+ at t = [0-9.]+\.\.[0-9.]+ "):
        gp.GroupOCP(_four_obstacles()).solve()


def test_a_re_solve_takes_its_pairs_from_the_motion_it_starts_at():
    """gather_spread re-solved from a slightly perturbed start: the pairs held at the knots are the
    closest along the previous plan (where IPOPT starts), so one solve certifies the separation,
    and the plan equals a fresh plan of the perturbed mission (rel 1e-6)."""
    mission = gp.load_problem(PROBLEMS / "gather_spread.toml")
    ocp = gp.GroupOCP(mission)
    ocp.solve()
    q = mission.q0 + np.random.default_rng(3).normal(scale=1e-3, size=mission.q0.shape)
    again = ocp.solve(start=q)
    assert again.info["solves"] == 1 and not again.info["rebuilt"]
    assert again.margins["separation (every pair, every t)"]["min"] >= -1e-9
    assert again.energy == pytest.approx(gp.plan(mission.replace(robots=q)).energy, rel=1e-6)


def _re_solves(carry):
    """obstacle_field planned, then re-solved from two starts perturbed by ~1 % of the spread (as
    ``groupplan bench missions`` does); with ``carry=False`` every re-solve starts from the bare
    separation."""
    mission = gp.missions.load("obstacle_field")
    ocp = gp.GroupOCP(mission)
    ocp.solve()
    rng = np.random.default_rng(7)
    spread = float(np.sqrt(np.trace(np.cov(mission.q0.T))))
    out = []
    for _ in range(2):
        q = mission.q0 + rng.normal(scale=0.01 * spread / np.sqrt(mission.n_robots) + 1e-3, size=mission.q0.shape)
        if not carry:
            ocp._last_targets = None
        out.append(ocp.solve(start=q))
    return out


def test_a_warm_re_solve_starts_from_the_raised_pair_targets():
    """Where a slotted pair dips between knots, the rounds raise those knots' separation targets.
    A re-solve from the last solution starts from them too (the dips of a nearby start are
    nearly the same): each re-solve takes one round (22 and 21 iterations), where starting from
    the bare separation took two (44 and 35), and its separation is certified over every
    interval (the exact minimum, groupplan.pairs). Measured over 8 such re-solves: 253
    iterations against 350 (K = 40), 343 against 379 (K = 20)."""
    for again in _re_solves(carry=True):
        assert again.info["solves"] == 1 and not again.info["rebuilt"]
        assert again.margins["separation (every pair, every t)"]["min"] >= -1e-9


@pytest.mark.slow  # six solves of a 40-robot mission with obstacles, two from scratch: about 7 s
def test_carried_pair_targets_give_the_same_re_solves():
    """The re-solves from carried targets cost what the re-solves from the bare separation cost,
    within 2e-5 (the dip rounds' own resolution: they raise a target by 1.5 times the dip, so
    two routes to a certified plan differ at that level; 2.4e-6 and 6.9e-6 here, at most 6.6e-5
    over 8 re-solves at K = 20, mostly cheaper), and every one is certified."""
    carried, bare = _re_solves(carry=True), _re_solves(carry=False)
    for a, b in zip(carried, bare):
        assert b.info["solves"] >= 2
        assert a.energy == pytest.approx(b.energy, rel=2e-5)
        assert min(a.margins["separation (every pair, every t)"]["min"],
                   b.margins["separation (every pair, every t)"]["min"]) >= -1e-9


@pytest.mark.slow  # three solves of a 40-robot mission with obstacles: about 3 s
def test_a_separation_the_rounds_cannot_certify_is_no_plan(monkeypatch):
    """obstacle_field squeezes 40 robots so that more pairs bind than the first program's pair slots
    hold: after one round (the budget, cut here to 1) its closest pair over the intervals comes
    to about 0.05 m, 0.15 m under the 0.2 m separation. That is no plan (SolverError naming the separation
    and the shortfall), not an 'inaccurate' success; a shortfall within the stated slack is
    'inaccurate' with one warning that names the separation, not IPOPT."""
    import warnings

    import groupplan.planner.ocp as ocp_module

    mission = gp.missions.load("obstacle_field")
    mission = mission.replace(solver=mission.solver.replace(intervals=10))
    monkeypatch.setattr(ocp_module, "ROUNDS", 1)
    ocp = gp.GroupOCP(mission)  # built once, solved three times from the geodesic
    with pytest.raises(gp.SolverError, match=r"separation: .* closer than 0\.2") as info:
        ocp.solve()
    assert not isinstance(info.value, gp.IterationLimitError)
    plan = ocp.solve(warm_start="geodesic", raise_on_failure=False)
    short = -plan.margins["separation (every pair, every t)"]["min"]
    assert not plan.success and short > 0.01  # independently: the pair certificate below
    dev = mission.q0 - mission.q0.mean(axis=0)
    worst = min(gp.pairs.all_pairs_minimum(dev, plan.Phi[j], plan.Phi[j + 1])[1].min() for j in range(plan.K))
    assert worst == pytest.approx(0.2 - short, abs=1e-9)
    monkeypatch.setattr(ocp_module, "SEPARATION_SLACK", 1.0)  # any shortfall within the slack
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        plan = ocp.solve(warm_start="geodesic")
    assert plan.status == "inaccurate" and ocp.builds == 1
    assert [str(w.message).split(":")[0] for w in seen] == ["separation"]


def test_the_program_does_not_grow_with_n():
    """The same formation (a square grid in the same square) of 100 and 1600 robots through the same
    L-corridor with a separation: the same program, variable for variable and row for row (the
    hull has 4 vertices either way and the pair slots are capped), and both plans certified."""
    sizes = []
    for side in (10, 40):
        xs = np.linspace(0.0, 3.0, side)
        q = np.array([[x, y] for x in xs for y in xs])
        data = {"abstraction": "covariance", "robots": {"positions": q.tolist()}, "horizon": {"T": 4.0},
                "target": {"mu": [3.5, 12.0], "Sigma": [[0.2, 0], [0, 0.2]]},
                "workspace": {"bounds": [[-1, 8], [-1, 15]], "corridor": [[[-1, -1], [8, -1], [8, 4], [-1, 4]],
                                                                           [[2, -1], [5, -1], [5, 15], [2, 15]]]},
                "constraints": {"separation": 0.03}, "solver": {"intervals": 12}}
        ocp = gp.GroupOCP(gp.problem_from_dict(data))
        plan = ocp.solve()
        assert plan.success and plan.margins["separation (every pair, every t)"]["min"] >= -1e-9
        sizes.append((ocp.nlp.nx, ocp.nlp.ng))
    assert sizes[0] == sizes[1]


def test_obstacles_are_cleared_by_every_robot():
    """A disc and a convex polygon between the start and the goal: each is cleared through a
    separating line per interval; the exact per-robot segment check and the tracked run agree."""
    data = free_space("covariance", K=12).to_dict()
    data["workspace"] = {"bounds": [[-5.0, 25.0], [-10.0, 15.0]], "discs": [{"center": [10.0, 4.0], "radius": 1.5}],
                         "polygons": [[[8.0, -3.0], [12.0, -3.0], [11.0, 0.5], [8.5, 0.0]]]}
    data["robot_radius"] = 0.1
    problem = gp.problem_from_dict(data)
    plan = gp.plan(problem)
    # margins are slacks beyond the built-in safety of 1e-7 of the workspace size (30 m here); IPOPT meets
    # rows to 1e-8 of it, so the true clearance is positive
    assert plan.margins["obstacles"]["min"] >= -1e-8 * 30 - 1e-12
    assert V.check_free_space(problem, plan).passed and V.check_separation(problem, plan).passed
    run = gp.track(problem, plan)
    assert run.passed and run.min_clearance > 0


def _moved_obstacle_field():
    """obstacle_field with its obstacles moved by up to 0.5 m, separation 0.252 and another jitter
    seed (one of 20 random variants; 6 of them were refused as infeasible from the first route)."""
    text = (PROBLEMS / "obstacle_field.toml").read_text()
    for old, new in (("seed = 7", "seed = 210"), ("center = [5.0, 4.5]", "center = [5.474, 4.769]"),
                     ("center = [9.5, 9.0]", "center = [9.103, 8.476]"),
                     ("[[6.5, 1.0], [10.0, 1.5], [9.0, 5.0], [6.8, 4.0]]",
                      "[[6.325, 1.355], [9.825, 1.855], [8.825, 5.355], [6.625, 4.355]]"),
                     ("[[2.0, 7.0], [5.5, 8.0], [4.5, 11.5], [1.5, 10.0]]",
                      "[[2.329, 6.878], [5.829, 7.878], [4.829, 11.378], [1.829, 9.878]]"),
                     ("separation = 0.2", "separation = 0.252")):
        assert old in text
        text = text.replace(old, new)
    import tomllib

    return gp.problem_from_dict(tomllib.loads(text))


@pytest.mark.slow
def test_a_mission_refused_from_the_first_route_plans_from_a_wider_one():
    """The moved obstacle field: from the first route around the obstacles IPOPT declared the
    mission infeasible (Infeasible_Problem_Detected after 376 iterations, the previous main), as
    the group cannot squeeze through the gap that route takes; it plans from the route with twice
    the room. Checked independently of the program's rows: every robot's exact positions sampled
    along the plan clear every obstacle (Workspace.clearance), and the exact closest pair over
    every interval (Plan.closest_pair) keeps the separation (IPOPT's tolerance on the rows, 1e-8
    of the 17 m workspace)."""
    mission = _moved_obstacle_field()
    plan = gp.GroupOCP(mission).solve()
    assert plan.success and plan.info["routes"] == 2
    times = np.linspace(0.0, plan.T, 801)
    pts = plan.robot_positions(times).reshape(-1, 2)
    assert mission.workspace.clearance(pts, mission.robot_radius).min() >= -1e-7
    closest = plan.closest_pair()
    assert closest["exact"] and closest["distance"] >= mission.constraints.separation * (1 - 1e-6)


def test_an_infeasible_verdict_among_obstacles_is_tried_again_from_wider_routes(monkeypatch):
    """The rerouting mechanism on a small mission: the first solve is made to come back infeasible;
    the planner starts again from the geodesic along a route with ROUTE_WIDENING[0] times the room
    (a route farther from the obstacles), returns that plan (verify's per-robot check of every
    obstacle passes), adds up the attempts' iterations, and counts the routes. Without obstacles there is no
    second route, and the refusal says how many routes were tried."""
    import groupplan.planner.ocp as ocp_module

    mission = _four_obstacles()
    real = ocp_module.GroupOCP._solve_rounds
    seen = []

    def first_infeasible(self, mission, st, cell_of, mu_w, warm_start, rebuilt):
        plan = real(self, mission, st, cell_of, mu_w, warm_start, rebuilt)
        seen.append((mu_w.copy(), plan.iterations))
        if len(seen) == 1:
            plan.status, plan.ipopt_status = "infeasible", "Infeasible_Problem_Detected"
        return plan

    monkeypatch.setattr(ocp_module.GroupOCP, "_solve_rounds", first_infeasible)
    again = gp.GroupOCP(mission).solve()
    assert len(seen) == 2 and again.info["routes"] == 2 and again.success
    assert again.iterations == seen[0][1] + seen[1][1]
    clear = [mission.workspace.clearance(mu_w, 0.0).min() for mu_w, _ in seen]
    assert clear[1] > clear[0]  # the second route keeps farther from the obstacles
    assert V.check_free_space(mission, again).passed

    def always_infeasible(self, *args):
        plan = real(self, *args)
        plan.status, plan.ipopt_status = "infeasible", "Infeasible_Problem_Detected"
        return plan

    monkeypatch.setattr(ocp_module.GroupOCP, "_solve_rounds", always_infeasible)
    with pytest.raises(gp.InfeasibleProblemError, match=r"IPOPT started from 3 routes around the obstacles"):
        gp.GroupOCP(mission).solve()
    seen.clear()
    monkeypatch.setattr(ocp_module.GroupOCP, "_solve_rounds", first_infeasible)
    free = gp.GroupOCP(free_space("covariance")).solve(raise_on_failure=False)
    assert len(seen) == 1 and free.info["routes"] == 1 and free.status == "infeasible"


def test_progress_reports_every_iteration_and_the_objective():
    """The progress callback: called at IPOPT's start point and after every iteration (iterations
    + 1 calls, numbered from 1), and the last objective times N is the plan's objective (the
    callback reports the energy per robot in the mission's units)."""
    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    seen = []
    plan = gp.plan(mission, progress=lambda i, f: seen.append((i, f)))
    assert [i for i, _ in seen] == list(range(1, plan.iterations + 2))
    assert seen[-1][1] * mission.n_robots == pytest.approx(plan.objective, rel=1e-12)


def test_an_acceptable_but_not_optimal_plan_warns():
    """IPOPT stopping at its 'acceptable' level (forced here through solver.ipopt) is reported as
    status 'inaccurate' with a warning, never as optimal."""
    problem = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    loose = problem.replace(solver=problem.solver.replace(max_iter=6, ipopt={"acceptable_tol": 1e3,
                                                                             "acceptable_iter": 1}))
    with pytest.warns(UserWarning, match="acceptable but not optimal"):
        plan = gp.plan(loose, raise_on_failure=False)
    assert plan.status == "inaccurate" and plan.ipopt_status == "Solved_To_Acceptable_Level"


def test_unknown_ipopt_options_are_refused():
    with pytest.raises(gp.InputError, match=r"solver\.ipopt\.max_itr: not an IPOPT option"):
        gp.SolverOptions(ipopt={"max_itr": 3})
    with pytest.raises(gp.InputError, match=r"solver\.ipopt\.mu_init must be a number"):
        gp.SolverOptions(ipopt={"mu_init": "small"})


def test_an_option_value_ipopt_refuses_is_bad_input_naming_it():
    """A string option passes the allow-list by type only; IPOPT itself refuses a value it does not
    know (a linear solver this build lacks). That was reported as 'IPOPT returned Invalid_Option
    (status 'failed') after 10878976 iterations; try more solver.intervals' (an iteration count
    IPOPT never set, and advice that cannot help): now bad input naming the option."""
    tunnel = gp.missions.load("paper_tunnel")
    bad = tunnel.replace(solver=tunnel.solver.replace(ipopt={"linear_solver": "ma27"}))
    with pytest.raises(gp.InputError, match=r"solver\.ipopt: IPOPT refused .*linear_solver = 'ma27'") as err:
        gp.plan(bad)
    assert "iterations" not in str(err.value) and err.value.key == "solver.ipopt"


# ----------------------------------------------------------------------------- units
def _in_units(doc, c):
    """A problem document with every length multiplied by c (a mission written in other units):
    positions, spacings, means, bounds, cells, obstacles, radius, separation, speed; spreads by
    c^2. Time is unchanged, so every plan's energy is c^2 times the original's."""
    import copy

    out = copy.deepcopy(doc)
    sc = lambda x: (np.asarray(x, dtype=float) * c).tolist()  # noqa: E731
    grid = out["robots"].get("grid")
    if grid is not None:
        grid.update(origin=sc(grid["origin"]), spacing=grid["spacing"] * c)
        if "jitter" in grid:
            grid["jitter"] *= c
    else:
        out["robots"]["positions"] = sc(out["robots"]["positions"])
    for state in [out["target"]] + out.get("waypoints", []):
        state["mu"] = sc(state["mu"])
        for key in ("Sigma", "sigma"):
            if key in state:
                state[key] = (np.asarray(state[key], dtype=float) * c * c).tolist()
    ws = out["workspace"]
    for key in ("bounds", "corridor", "polygons"):
        if key in ws:
            ws[key] = sc(ws[key])
    ws["discs"] = [{"center": sc(d["center"]), "radius": d["radius"] * c} for d in ws.get("discs", [])]
    out["robot_radius"] = out.get("robot_radius", 0.0) * c
    for key in ("separation", "max_speed", "grouping"):
        if key in out.get("constraints", {}):
            out["constraints"][key] *= c
    return out


@pytest.mark.parametrize("name, c", [pytest.param("s_bend", 1e-3, marks=pytest.mark.slow),
                                     pytest.param("s_bend", 1e3, marks=pytest.mark.slow),
                                     ("paper_tunnel", 1e-3),
                                     pytest.param("obstacle_field", 1e-2, marks=pytest.mark.slow)])
def test_a_mission_in_other_units_is_the_same_plan(name, c):
    """The same mission in kilometres (c = 1e-3), hectometres (1e-2) or millimetres (1e3) is the
    same problem: its plan is the metre plan scaled (energy x c^2 to 1e-7, every robot's knots x c
    to the solver's tolerance), and its tracked run keeps every promise. The planner solves in a
    unit of length of its own (a power of ten near the workspace's extent / 20); IPOPT's
    tolerances are absolute, and before it the same s_bend in kilometres stopped at the iteration
    limit and obstacle_field in hectometres was refused as infeasible."""
    import tomllib

    doc = tomllib.loads((PROBLEMS / f"{name}.toml").read_text())
    metres, scaled = gp.problem_from_dict(doc), gp.problem_from_dict(_in_units(doc, c))
    a, b = gp.plan(metres), gp.plan(scaled)
    assert b.success
    assert b.energy == pytest.approx(a.energy * c * c, rel=1e-7)
    # the energy is flat at an optimum, so the knots agree only to about the square root of the
    # solver's tolerance (1e-8) times the motion's size: 1e-4 of the extent (measured: 9.5e-4 m of
    # s_bend's 36 m in kilometres, with the energies equal to 1e-10; 1e-14 m for the others)
    gap = np.abs(b.knot_positions() / c - a.knot_positions()).max()
    assert gap < 1e-4 * metres.workspace.extent, gap
    run = gp.track(scaled, b)
    assert run.passed, [p.line() for p in run.promises if not p.kept]
    assert run.min_clearance >= 0 and run.closest_pair >= scaled.constraints.separation * (1 - 1e-9)


def test_rows_laid_out_knot_by_knot_are_a_loop_of_rows():
    """NLP.knot_rows (one block, columns = knots) against the loop of eq / geq calls it replaces,
    and the planner's traced per-knot builder against the abstraction's rows knot by knot: the
    same row values to the bit at a random point, the same tags (family, where, slice, equality,
    unit), for mixed equalities and inequalities with units."""
    import casadi as ca

    from groupplan.planner.nlp import NLP

    def build(vectorised):
        nlp = NLP()
        x = nlp.var("x", 3, 4, unit=10.0)
        block = ca.vertcat(x[0, :] - x[1, :], x[1, :] * x[2, :], ca.sqrt(x[2, :] ** 2 + 1), x[0, :] ** 3)
        where = lambda j: ("knot", j + 1)  # noqa: E731
        if vectorised:
            nlp.knot_rows(block, [(1, "sym", True, 1.0, where), (2, "pos", False, 10.0, where),
                                  (1, "cube", False, 1e3, where)])
        else:
            for j in range(4):
                nlp.eq(block[0, j], "sym", where(j))
                nlp.geq(block[1:3, j], "pos", where(j), unit=10.0)
                nlp.geq(block[3, j], "cube", where(j), unit=1e3)
        comp = nlp.compile(ca.sumsqr(x), {"print_level": 0, "sb": "yes"})
        g = ca.Function("g", [comp.X], [comp.G])(np.random.default_rng(3).normal(size=12))
        return np.asarray(g).ravel(), [(t.family, t.where, t.start, t.stop, t.equality, t.unit) for t in nlp.tags]

    (g_loop, tags_loop), (g_block, tags_block) = build(False), build(True)
    assert np.array_equal(g_loop, g_block) and tags_loop == tags_block

    mission = free_space("covariance", K=12)
    ocp = gp.GroupOCP(mission)
    ocp.solve()
    comp, ab = ocp._compiled, mission.abstraction
    x = np.random.default_rng(5).normal(size=comp.X.numel())
    p = np.random.default_rng(4).normal(size=comp.P.numel())
    g = np.asarray(ca.Function("g", [comp.X, comp.P], [comp.G])(x, p)).ravel()
    step = [t for t in ocp.nlp.tags if t.family == "step map"]
    floor = float(p[ocp.nlp.params["floor"].start])
    F0 = ocp.nlp.params["F0"].read(p)
    det_floor = 0.5 * floor**2 / (np.linalg.det(F0) ** 2 + 1e-300)
    Phi = ocp._decode(mission, gp.planner.ocp.Start.of(mission, mission.q0), x)[2]
    assert len(step) == 2 * 12
    for t in step:
        j = t.where[1]
        _, geqs = ab.step_rows(Phi[j], Phi[j + 1], det_floor)
        i = [u for u in step if u.where == t.where].index(t)
        assert g[t.start] == pytest.approx(geqs[i], rel=1e-12, abs=1e-12)


def test_the_program_builder_reads_back_in_the_missions_units():
    """A variable with a unit and rows with units: IPOPT sees x / unit and rows / unit, and
    everything read back is in the given units. min (x - a)^2 s.t. x <= b, x in mm-sized numbers
    with unit 1e-3: the solution is b (the bound binds), the row's slack 0 at b, the objective
    (b - a)^2: to 1e-7 of the unit (IPOPT stops within about that of an active bound, in the
    scaled numbers it sees)."""
    from groupplan.planner.nlp import NLP

    a, b = 3e-3, 2e-3
    nlp = NLP()
    x = nlp.var("x", 1, unit=1e-3)
    nlp.geq(b - x, "cap", ("cap", 0), unit=1e-3)
    comp = nlp.compile((x - a) ** 2, {"print_level": 0, "sb": "yes", "tol": 1e-10}, objective_unit=1e-6)
    sol = comp.solve(comp.initial({"x": 0.0}), [])
    assert sol.status == "optimal"
    assert nlp.blocks["x"].read(sol.x)[0, 0] == pytest.approx(b, abs=1e-10)
    assert abs(sol.x[0] - 2.0) < 1e-7  # what IPOPT saw: millimetres
    assert sol.f == pytest.approx((b - a) ** 2, rel=1e-6)
    slack, _ = comp.families(sol.g)["cap"]
    assert abs(slack[0]) < 1e-10 and abs(slack[0] - (b - nlp.blocks["x"].read(sol.x)[0, 0])) < 1e-15
    assert nlp.blocks["x"].flat(np.array([[5e-3]]))[0] == pytest.approx(5.0)


def test_a_cold_solver_shares_the_program_and_takes_its_own_options():
    """``cold_options`` build a second IPOPT solver on the same derivative functions: asked to be
    cold, a solve runs with those options (here an iteration limit of 0: IPOPT stops at the start
    point), otherwise with the first ones; both solve the same program (the same optimum of
    min (x - 1)^2 + (y - 2)^2 s.t. x + y <= 1: (0, 1), to IPOPT's tolerance)."""
    from groupplan.planner.nlp import NLP

    nlp = NLP()
    x, y = nlp.var("x", 1), nlp.var("y", 1)
    nlp.geq(1 - x - y, "cap", ("cap", 0))
    comp = nlp.compile((x - 1) ** 2 + (y - 2) ** 2, {"print_level": 0, "sb": "yes", "tol": 1e-10},
                       cold_options={"max_iter": 0})
    x0 = comp.initial({"x": 0.3, "y": 0.2})
    warm, cold = comp.solve(x0, []), comp.solve(x0, [], cold=True)
    assert warm.status == "optimal" and np.allclose(warm.x, [0.0, 1.0], atol=1e-8)
    assert cold.status == "iteration_limit" and cold.iterations == 0
    # the cold solver's derivatives are the first solver's own objects (hash: CasADi's pointer),
    # handed over, not built again as a separately compiled program's are
    other = nlp.compile((x - 1) ** 2 + (y - 2) ** 2, {"print_level": 0, "sb": "yes"})
    for name in ("nlp_jac_g", "nlp_hess_l", "nlp_grad_f"):
        assert hash(comp.cold_solver.get_function(name)) == hash(comp.solver.get_function(name))
        assert hash(other.solver.get_function(name)) != hash(comp.solver.get_function(name))
    plain = NLP()
    plain.var("x", 1)
    assert plain.compile(plain.blocks["x"].sym ** 2, {"print_level": 0, "sb": "yes"}).cold_solver is None


def test_ipopt_begins_cold_only_without_multipliers(monkeypatch):
    """Which solver takes each round (ocp.MU_INIT): the first round of a first plan and of a warm
    start from a Plan (no multipliers) is cold; every round that starts from a solution with its
    multipliers (a re-solve, the rounds after the first) is warm. A mu_init of the caller's is
    IPOPT's in every solve (no cold solver)."""
    from groupplan.planner import nlp as nlp_module

    seen = []
    solve = nlp_module.Compiled.solve

    def spy(self, *args, cold=False, **kwargs):
        seen.append((cold, kwargs.get("lam_g0") is not None))
        return solve(self, *args, cold=cold, **kwargs)

    monkeypatch.setattr(nlp_module.Compiled, "solve", spy)
    mission = gp.load_problem(PROBLEMS / "gather_spread.toml")
    ocp = gp.GroupOCP(mission)
    first = ocp.solve()
    q = mission.q0 + np.random.default_rng(3).normal(scale=0.01, size=mission.q0.shape)
    ocp.solve(start=q)
    ocp.solve(warm_start=first)
    assert len(seen) >= 3 and all(cold != multipliers for cold, multipliers in seen)
    assert seen[0] == (True, False) and (False, True) in seen
    own = mission.replace(solver=mission.solver.replace(ipopt={"mu_init": 1e-4}))
    ocp = gp.GroupOCP(own)
    ocp.solve()
    assert ocp._compiled.cold_solver is None


def test_a_leg_ends_in_a_cell_its_formation_fits_in():
    """paper_tunnel with the target moved to (17, 0) inside the tunnel cell (x <= 19) and spread
    back to the start's sigma 7.3: that formation is 6 m tall and cannot be in the 4.4 m tunnel,
    only in the room beyond. The schedule used to end the plan in the first cell along the chain
    that holds the target *point* (the tunnel) and the mission was refused as infeasible (by
    0.98 on the target spread); the leg now ends in a cell the formation fits in. Checked on the
    plan's robots, exactly (verify's plan checks: every robot's segment in the free space)."""
    base = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    mission = base.replace(target=gp.Target(mu=[17.0, 0.0], sigma=7.3))
    plan = gp.plan(mission)
    assert plan.success and plan.cells[-1] == len(mission.workspace.free_cells) - 1
    for check in (V.check_target, V.check_free_space, V.check_separation):
        result = check(mission, plan)
        assert result.passed, result.detail


def test_a_given_schedule_is_checked_against_the_corridor():
    """GroupOCP.solve(schedule=...) took any cells: [2] * 40 (the start is in cell 0) returned an
    'optimal' plan whose first interval flies through the wall (knot 0 is no variable, so no row
    kept interval 0 in its cell); 0.7 was truncated to cell 0; strings were a raw ValueError."""
    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    ocp = gp.GroupOCP(mission)
    plan = ocp.solve()
    for bad, named in (([2] * 40, "does not hold the start"), ([0.7] * 40, "whole cell index"),
                       (["a"] * 40, "whole cell index"), ([0] * 39, "for each of the 40 intervals"),
                       ([0] * 20 + [2] * 20, "which do not overlap")):
        with pytest.raises(gp.InputError, match=named):
            ocp.solve(schedule=bad)
    again = ocp.solve(schedule=plan.cells.tolist())
    assert again.energy == pytest.approx(plan.energy, rel=1e-9)


def test_a_minimum_time_plan_at_its_lower_bound_is_tracked():
    """With T_min binding IPOPT's T sits below T_min by its bound tolerance (4.9e-8 relative at
    T_min = 4.999); the horizon checks took 1e-9 and refused to track the plan (exit 2)."""
    base = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    mission = base.replace(T=None, T_bounds=(3.0, 5.0), cost="time",
                           constraints={**base.constraints.to_dict(), "max_speed": 8.0})
    plan = gp.plan(mission)
    assert plan.T == pytest.approx(3.0, rel=1e-6)
    assert plan.mismatch(mission) is None
    assert V.check_horizon(mission, plan).passed


def test_bounds_far_outside_the_corridor_change_nothing():
    """The free space is the corridor's cells clipped to the bounds: bounds 10^6 m wide around
    paper_tunnel's 24 m corridor leave it unchanged, so the plan must be the same (relative 1e-9).
    The planner's unit of length and every tolerance came from the bounds' size: 2.6 % more
    energy at 10^5, no plan at 10^6."""
    base = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    ws = base.workspace
    wide = gp.Workspace(bounds=[[-1e6, 1e6], [-1e6, 1e6]], corridor=[c.vertices for c in ws.cells])
    assert wide.extent == ws.extent
    plan = gp.plan(base.replace(workspace=wide))
    assert plan.energy == pytest.approx(gp.plan(base).energy, rel=1e-9)


@pytest.mark.parametrize("half_width", [10.0, 55.0, 1000.0])
def test_a_small_formation_in_a_large_field_is_the_geodesic(half_width):
    """Five robots 0.7 m across, free space of growing size: the plan is the closed-form
    geodesic (N W2^2 / T, sec. 4) at every size, relative 1e-7 (IPOPT's tol 1e-8). The planner's
    unit followed the field alone (10 m at 110 m): the formation's non-degeneracy rows were of
    order 1e-6 and IPOPT called the geodesic infeasible (exit 3), and verify's open-space
    reference failed the same way (full_state_free, exit 1)."""
    q = np.array([[0.0, 0.0], [1.0, 0.2], [0.3, 1.0], [-0.6, 0.7], [0.5, -0.8]])
    mission = gp.Mission(q, gp.Target(mu=[10.0, 0.0], Sigma=0.4 * np.eye(2)), 4.0,
                         gp.Workspace(bounds=[[-half_width, half_width + 10], [-half_width, half_width]]))
    plan = gp.plan(mission)
    w2 = gp.geodesic_energy(mission.g0, mission.target.vector(mission.abstraction), 4.0, 5, 2, mission.abstraction)
    assert plan.energy == pytest.approx(w2, rel=1e-7)


def test_solve_arguments_are_checked():
    """warm_start 'foo' or 3 was ignored, a plan of another mission taken, 'previous' before any
    solve an AttributeError, a non-function progress a SolverError from inside IPOPT."""
    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    ocp = gp.GroupOCP(mission)
    with pytest.raises(gp.InputError, match="needs a solution of this same program"):
        ocp.solve(warm_start="previous")
    other = gp.plan(gp.load_problem(PROBLEMS / "gather_spread.toml"), intervals=40)
    for kwargs, named in ((dict(warm_start="foo"), "warm_start must be"), (dict(warm_start=3), "warm_start must be"),
                          (dict(warm_start=other), "warm_start is a plan for 60 robots"),
                          (dict(verbose="no"), "verbose must be true or false"),
                          (dict(raise_on_failure="x"), "raise_on_failure must be true or false"),
                          (dict(progress=3), "progress must be a function")):
        with pytest.raises(gp.InputError, match=named):
            ocp.solve(**kwargs)
    assert ocp.solve().success and ocp.solve(warm_start="previous").success


def test_the_default_floor_does_not_refuse_a_group_asked_to_shrink_tenfold():
    """Nine robots on a 10 m grid gather to a 0.8 m one in open space: the target's lambda_min
    0.1067 was under the default floor, 1e-2 of the start's (16.67), so a clearly feasible mission
    was refused ('no plan can end there'). The default is 1e-2 of the smallest lambda_min of the
    start and the states asked for now; the plan ends on the target and stays above the floor."""
    q = np.array([[5.0 * i, 5.0 * j] for i in range(3) for j in range(3)])
    mission = gp.Mission(q, gp.Target(mu=[5.0, 5.0], Sigma=0.1067 * np.eye(2)), 10.0,
                         gp.Workspace(bounds=[[-2.0, 12.0], [-2.0, 12.0]]), robot_radius=0.1)
    from groupplan.planner.precheck import mission_floor

    assert mission_floor(mission, np.cov(q.T, bias=True)) == pytest.approx(1e-2 * 0.1067, rel=1e-12)
    plan = gp.plan(mission)
    assert plan.success and plan.margins["degeneracy"]["min"] >= 0
    end = plan.Phi[-1] @ plan.Sigma0 @ plan.Phi[-1].T
    assert np.allclose(end, 0.1067 * np.eye(2), atol=1e-9) and np.allclose(plan.mu[-1], [5.0, 5.0], atol=1e-9)


def test_a_target_wider_than_the_grouping_bound_is_refused_before_solving():
    """Under an ellipse bound the planner holds the ellipse's diameter 2 sqrt(rho lambda_max) under
    the grouping bound at every knot, and the target's spread fixes it at the end: a 3 x 3 grid
    (0.6 m) to Sigma = 0.24 I with grouping 2 m under 'worst_case' (rho = N - 1 = 8: width 2.77)
    ground through 3000 IPOPT iterations (34 s) and advised raising solver.max_iter. It is refused
    before IPOPT runs, naming the grouping and the width; a bound over the width passes the check."""
    import time

    from groupplan.planner import precheck
    from groupplan.planner.ocp import Start

    q = np.array([[0.6 * i, 0.6 * j] for i in range(3) for j in range(3)])
    ws = gp.Workspace(bounds=[[-3.0, 14.0], [-3.0, 14.0]])
    tgt = gp.Target(mu=[10.0, 10.0], Sigma=0.24 * np.eye(2))
    width = 2 * np.sqrt(gp.containment_rho(q, "covariance", "worst_case") * 0.24)
    assert width == pytest.approx(2 * np.sqrt(8 * 0.24), rel=1e-12)
    mission = gp.Mission(q, tgt, 10.0, ws, robot_radius=0.1, constraints=gp.Constraints(grouping=2.0, bound="worst_case"))
    t0 = time.perf_counter()
    with pytest.raises(gp.InfeasibleProblemError, match=rf"target: constraints.grouping = 2 is less than the width of "
                                                        rf"the group's 'worst_case' ellipse there, .* = {width:.4g}"):
        gp.plan(mission)
    assert time.perf_counter() - t0 < 5.0  # refused before the solve (the solve took 34 s)
    ok = mission.replace(constraints=gp.Constraints(grouping=1.1 * width, bound="worst_case"))
    st = Start.of(ok, ok.q0)
    precheck.check_states(ok, st, gp.GroupOCP(ok)._enclosure(ok, st))  # no refusal


def test_a_grouping_bound_over_an_isotropic_ellipse_plans():
    """The same 3 x 3 grid keeping Sigma = 0.24 I (isotropic all the way) with grouping 1.1 times
    its 'worst_case' width: feasible (the start's own motion, translated, keeps it), but the row
    was 2 sqrt(rho lambda_max) through a square root with a kink at an isotropic Sigma, and IPOPT
    stopped at 3000 iterations. Written as c I - Sigma positive semidefinite (its principal minors)
    it plans, and every knot's ellipse is within the bound."""
    q = np.array([[0.6 * i, 0.6 * j] for i in range(3) for j in range(3)])
    width = 2 * np.sqrt(8 * 0.24)
    mission = gp.Mission(q, gp.Target(mu=[10.0, 10.0], Sigma=0.24 * np.eye(2)), 10.0,
                         gp.Workspace(bounds=[[-3.0, 14.0], [-3.0, 14.0]]), robot_radius=0.1,
                         constraints=gp.Constraints(grouping=1.1 * width, bound="worst_case"))
    plan = gp.plan(mission)
    assert plan.success
    lam_max = np.linalg.eigvalsh(plan.Phi @ plan.Sigma0 @ np.swapaxes(plan.Phi, 1, 2))[:, -1]
    assert np.all(2 * np.sqrt(plan.rho * lam_max) <= 1.1 * width * (1 + 1e-9))


def test_paper_tunnel_ten_thousand_km_from_the_origin_is_the_same_plan():
    """Every coordinate of paper_tunnel moved by 1e7 m: the means were IPOPT variables of 1e7 m
    (in the planner's unit, ~4e5), whose steps IPOPT measures relative to their size, and it
    stopped with Search_Direction_Becomes_Too_Small after 15 iterations. The means are offsets
    from the workspace's centre now: the plan's energy is the one at the origin to 1e-9
    (measured 1.8e-10; IPOPT stops at its acceptable level, the rows' rounding at 1e7 m being
    ~1e-9 m), and at 1e6 m to 1e-10 (measured 7e-12)."""
    import warnings

    from groupplan.fullstate import _shifted

    mission = gp.missions.load("paper_tunnel")
    ref = gp.plan(mission).energy
    for offset, tol in ((1e6, 1e-10), (1e7, 1e-9)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the acceptable level's warning
            far = gp.plan(_shifted(mission, [offset, offset]))
        assert far.success and far.energy == pytest.approx(ref, rel=tol), offset
