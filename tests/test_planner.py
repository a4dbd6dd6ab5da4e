"""The planner against closed forms (the Bures-Wasserstein geodesic, minimum time of a
translation), the paper's hand-made fields (sec. 4.1), and tracked runs of every shipped mission."""

import functools
import pathlib

import numpy as np
import pytest
from scipy.spatial.distance import pdist

import groupplan as gp
from conftest import PAPER_Q0

PROBLEMS = pathlib.Path(__file__).resolve().parent.parent / "problems"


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
    """DESIGN.md sec. 4: in free space the optimum is the Bures-Wasserstein geodesic with energy
    N W2^2 / T. The plan's piecewise-linear affine map with symmetric steps contains the geodesic
    exactly, so the error is at IPOPT's tolerance for every K (measured <= 1e-9 relative), not a
    discretisation error that needs large K."""
    errors = []
    for K in (1, 2, 5, 10, 20):
        problem = free_space(abstraction, K=K)
        g1 = gp.pack(problem.target["mu"], problem.target.get("Sigma", np.eye(2) * problem.target.get("sigma", 0) / 2),
                     abstraction) if abstraction == "covariance" else np.r_[problem.target["mu"], problem.target["sigma"]]
        plan = gp.plan(problem)
        assert plan.status == "optimal"
        exact = gp.geodesic_energy(problem.g0, g1, 2.0, 10, 2, abstraction)
        errors.append(abs(plan.energy - exact) / exact)
        geo = gp.Geodesic(problem.g0, g1, 2.0, d=2, abstraction=abstraction)
        for t in np.linspace(0, 2, 13):
            assert np.abs(plan(t) - geo(t)).max() <= 1e-6
            assert np.abs(plan.rate(t) - geo.rate(t)).max() <= 1e-5 or t == 2.0
    assert max(errors) <= 1e-8


def test_geodesic_energy_is_the_full_state_minimum():
    """DESIGN.md sec. 4: the minimum over *all* robot motions (IPOPT over the 2N coordinates, from
    robots standing still) equals N W2^2 / T and the group plan's energy; the tracked run spends it."""
    problem = free_space("covariance", K=4)
    plan = gp.plan(problem)
    g1 = gp.pack(problem.target["mu"], problem.target["Sigma"], "covariance")
    still = np.repeat(PAPER_Q0[None], 5, axis=0)
    full = gp.full_state_optimum(problem, 4, warm_start=still)
    exact = gp.geodesic_energy(problem.g0, g1, 2.0, 10, 2, "covariance")
    assert full["success"]
    assert full["energy"] == pytest.approx(exact, rel=1e-8)
    assert plan.energy == pytest.approx(exact, rel=1e-8)
    assert gp.track(problem, plan).energy == pytest.approx(exact, rel=1e-8)


def test_waypoints_follow_an_intervals_override():
    """A waypoint at t = 3 of a 6 s mission sits on knot 30 of 60 and knot 60 of 120; with 20
    intervals t = 3 is knot 10; with 25 it is no knot at all, which is an input error."""
    problem = gp.load_problem(PROBLEMS / "gather_spread.toml")
    with pytest.raises(gp.InputError, match=r"waypoints\[0\]\.t = 3\.0 is not a knot for intervals = 25"):
        gp.plan(problem, intervals=25)
    with pytest.raises(gp.InputError, match="intervals must be a whole number"):
        gp.plan(problem, intervals=2.7)
    plan = gp.plan(problem, intervals=120)
    assert np.allclose(plan(3.0), [10.0, 0.0, 0.5, 0.0, 0.1], atol=1e-6)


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
    assert np.allclose(run.simulation.g[-1], [10.0, 0.0, 1.0], atol=1e-9)
    assert run.energy == pytest.approx(gp.geodesic_energy(problem.g0, [10, 0, 1], 1.0, 6, 2, "variance"), rel=1e-8)
    with pytest.raises(gp.ProblemFileError, match="lambda_min"):
        gp.problem_from_dict({**data, "abstraction": "covariance", "target": {"mu": [10, 0], "Sigma": [[1, 0], [0, 1]]}})


def test_track_rejects_a_plan_for_other_robots():
    problem = free_space("variance", K=5)
    plan = gp.plan(problem)
    other = problem.replace(q0=problem.q0 + 1.0)
    with pytest.raises(gp.InputError, match="the plan was made for another configuration"):
        gp.track(other, plan)


def test_rate_is_the_derivative_of_the_plan():
    _, plan, _ = _tracked("obstacle_field")
    h = 1e-6
    # inside the intervals: the rate jumps at the knots, where the plan has corners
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


PAPER_FIELDS_ENERGY = 865.0968476  # the two constant fields of sec. 4.1, in closed form (test_simulate)


def test_paper_tunnel_mission():
    """Sec. 4.1's robots and tunnel, planned optimally: cheaper than the paper's hand-made fields
    (865.1) and dearer than free space (N W2^2 / T = 673.9, the tunnel costs the difference)."""
    problem, plan, run = _tracked("paper_tunnel")
    free = gp.geodesic_energy(problem.g0, [15, 0, 0.4], 2.0, 10, 2, "variance")
    assert free < plan.energy < PAPER_FIELDS_ENERGY
    assert run.robots_outside == 0 and run.min_clearance > 0
    assert run.energy == pytest.approx(plan.energy, rel=1e-2)
    assert np.allclose(run.simulation.g[-1], [15, 0, 0.4], atol=1e-6)


@pytest.mark.parametrize("name", ["obstacle_field", "gather_spread", "s_bend"])
def test_shipped_missions_tracked(name):
    """Zero robots ever outside free space (checked for every robot at every integration step,
    exact distances), realised energy within 1 % of the plan (measured: within 2e-4), and the
    separation constraint met by every recorded pair at every control instant."""
    problem, plan, run = _tracked(name)
    assert plan.success
    assert run.robots_outside == 0 and run.min_clearance > 0
    assert abs(run.energy_ratio - 1) <= 1e-2
    sep = problem.constraints["separation"]
    if sep is not None:
        closest = min(pdist(q).min() for q in run.simulation.positions)
        assert closest >= sep * (1 - 1e-6)
    if name == "gather_spread":  # the waypoint: the tight formation in the gate at t = 3
        assert np.allclose(plan(3.0), [10.0, 0.0, 0.5, 0.0, 0.1], atol=1e-6)


def test_s_bend_variance_is_infeasible_and_says_why():
    problem = gp.load_problem(PROBLEMS / "s_bend.toml")
    data = dict(problem.raw)
    data["abstraction"] = "variance"
    data["target"] = {"mu": problem.raw["target"]["mu"], "sigma": 3.1458333333333335}
    # the circle that holds the thin formation is already wider than the corridor at t = 0
    with pytest.raises(gp.InfeasibleProblemError, match=r"containment at t = 0: the initial enclosing circle.*"
                                                        r"workspace\.corridor\[0\].*covariance abstraction"):
        gp.plan(gp.problem_from_dict(data))
    # started in a wide hall instead, the circle still cannot shrink enough: separation forbids it
    data["workspace"] = {**data["workspace"], "corridor": [[[-4.0, -3.0], [5.0, -3.0], [5.0, 3.0], [-4.0, 3.0]],
                                                           *data["workspace"]["corridor"]]}
    with pytest.raises(gp.InfeasibleProblemError, match=r"separation vs containment: workspace\.corridor\[1\] has "
                                                        r"inscribed radius 1\.7.*radius 1\.957"):
        gp.plan(gp.problem_from_dict(data))


def test_swarm_100k_mission():
    """N = 10^5 through a corridor: plans (the OCP does not grow with N) and tracks with every
    robot inside the free space at every step."""
    problem, plan, run = _tracked("swarm_100k")
    assert problem.n_robots == 100_000
    assert run.robots_outside == 0 and run.min_clearance > 0
    assert abs(run.energy_ratio - 1) <= 1e-2
    # every robot kept at 11 instants; the last one is the plan's target state
    assert run.snapshots.shape == (11, 100_000, 2) and np.isfinite(run.snapshots).all()
    final = gp.group_state(run.snapshots[-1].astype(float))
    assert np.allclose(final.mu, problem.target["mu"], atol=1e-4)
    assert np.allclose(final.Sigma, problem.target["Sigma"], atol=1e-4)  # float32 storage


def test_infeasible_mission_names_constraint_cell_and_time():
    """gather_spread with a separation of 0.3: the gate (half-width 1) is then too narrow."""
    problem = gp.load_problem(PROBLEMS / "gather_spread.toml")
    data = dict(problem.raw)
    data["constraints"] = {**data["constraints"], "separation": 0.3}
    data["waypoints"] = []
    with pytest.raises(gp.InfeasibleProblemError) as info:
        gp.plan(gp.problem_from_dict(data))
    msg = str(info.value)
    assert "constraint" in msg and "t = " in msg and ("corridor" in msg or "separation" in msg)


def test_initial_set_outside_first_cell_is_named():
    """The paper's bound sqrt(N sigma) at t = 0 is a circle of radius 8.5: it does not fit the
    tunnel mission's first cell, and the error says so and what to do."""
    problem = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    data = dict(problem.raw)
    data["constraints"] = {"bound": "paper"}
    with pytest.raises(gp.InfeasibleProblemError, match=r"containment at t = 0.*leaves workspace\.corridor\[0\].*'invariant'"):
        gp.plan(gp.problem_from_dict(data))


def test_plan_round_trips_through_json():
    plan = gp.plan(free_space("variance", K=5))
    again = gp.Plan.from_dict(plan.to_dict())
    for t in (0.0, 0.3, 1.7, 2.0):
        assert np.allclose(again(t), plan(t)) and np.allclose(again.rate(t), plan.rate(t))


def test_target_region_and_worst_case_bound():
    """A target region instead of a state: the final ellipse (bound N - 1, Samuelson) lies inside
    it, and the plan costs no more than a feasible candidate in closed form: the geodesic to the
    region's centre with the start's shape scaled to fit (DESIGN.md sec. 4)."""
    region = [[12.0, -3.0], [20.0, -3.0], [20.0, 5.0], [12.0, 5.0]]
    problem = free_space("covariance", K=6, target={"region": region}, constraints={"bound": "worst_case"})
    plan = gp.plan(problem)
    assert problem.rho == 9.0
    mu, Sigma = gp.unpack(plan(plan.T), 2, "covariance")
    poly = gp.geometry.ConvexPolygon(region)
    reach = np.sqrt(9.0 * np.einsum("ij,jk,ik->i", poly.A, Sigma, poly.A))
    assert np.all(poly.A @ mu + reach <= poly.b + 1e-6)
    S0 = gp.group_state(PAPER_Q0).Sigma
    c = 4.0 / (3.0 * np.sqrt(np.linalg.eigvalsh(S0)[-1]))  # sqrt(9 lambda_max(c^2 S0)) = 4, the half-width
    candidate = gp.geodesic_energy(problem.g0, gp.pack([16.0, 1.0], c**2 * S0, "covariance"), 2.0, 10, 2, "covariance")
    assert plan.energy <= candidate * (1 + 1e-9)
