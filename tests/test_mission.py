"""Missions in code (numpy in, validation included), the controller for a real loop, and the
plan's per-robot evaluation."""

import re

import numpy as np
import pytest

import groupplan as gp
from conftest import PAPER_Q0


def corridor():
    return gp.Workspace(bounds=[[-2, 22], [-8, 12]],
                        corridor=[np.array([[-2, -8], [12, -8], [12, 12], [-2, 12]]),
                                  np.array([[6, -2.2], [19, -2.2], [19, 2.2], [6, 2.2]])])


def test_a_mission_from_numpy_equals_the_one_from_a_file():
    mission = gp.Mission(PAPER_Q0, gp.Target(mu=np.array([15.0, 0.0]), sigma=np.float64(0.4)), 2.0, corridor(),
                         abstraction="variance", robot_radius=0.1)
    again = gp.problem_from_dict(mission.to_dict())
    assert np.array_equal(again.q0, mission.q0) and again.constraints.separation == 0.2
    assert gp.plan(again).energy == pytest.approx(gp.plan(mission).energy, rel=1e-9)
    # problem_from_dict accepts numpy arrays anywhere in the document
    data = mission.to_dict()
    data["robots"] = {"positions": PAPER_Q0}
    data["target"]["mu"] = np.array([15.0, 0.0])
    assert gp.problem_from_dict(data).n_robots == 10


BAD = [
    pytest.param(dict(robots=np.zeros((2, 2))), "robots must have shape", id="too-few-robots"),
    pytest.param(dict(robots=PAPER_Q0 + 1j), "robots must be a numeric", id="complex"),
    pytest.param(dict(T=0.0), r"horizon\.T must be >= 1e-06", id="zero-T"),
    pytest.param(dict(T=5e-324), r"horizon\.T must be >= 1e-06", id="subnormal-T"),  # overflowed the energy
    pytest.param(dict(T=float("nan")), r"horizon\.T must be a finite number", id="nan-T"),
    pytest.param(dict(robot_radius=-1.0), "robot_radius must be >= 0", id="negative-radius"),
    pytest.param(dict(constraints=gp.Constraints(separation=0.1), robot_radius=0.1),
                 r"constraints\.separation: must be >= 2 robot_radius = 0\.2 .*robot_radius = 0\.1", id="separation-small"),
    pytest.param(dict(constraints={"separation": 0.1, "sepration": 1}), r"constraints: unknown key", id="typo"),
    pytest.param(dict(target=gp.Target(mu=[15, 0], Sigma=np.eye(2))), r"target\.Sigma: the variance abstraction takes "
                                                                      r"sigma", id="wrong-spread"),
    pytest.param(dict(target=gp.Target(mu=[50, 0], sigma=0.4)), r"target\.mu: \[50\.0, 0\.0\] lies outside",
                 id="target-outside"),
    pytest.param(dict(target=gp.Target(region=[[100, 100], [101, 100], [101, 101], [100, 101]])),
                 r"target\.region: lies outside workspace\.bounds", id="region-outside"),  # went to IPOPT, exit 3
    pytest.param(dict(robots=PAPER_Q0 * 0 + PAPER_Q0[:1]), "degenerate", id="coincident"),
    pytest.param(dict(solver={"intervals": 40.0}), r"solver\.intervals must be a whole number", id="float-intervals"),
    pytest.param(dict(tracking={"control_period": 1e-9}), r"tracking\.control_period: .*integration steps",
                 id="tiny-period"),
    # IPOPT used to run on these and answer "probably infeasible" (exit 3)
    pytest.param(dict(waypoints=[{"t": 1.0, "mu": [6, 0]}, {"t": 1.0, "mu": [8, 0]}]),
                 r"waypoints\[1\]\.t: waypoints\[0\] is at the same time t = 1", id="waypoints-same-t"),
    pytest.param(dict(name="tunnel\x1b[2J"), r"name: control characters are not allowed", id="escape-in-name"),
    pytest.param(dict(name="two\nlines"), r"name: control characters are not allowed", id="newline-in-name"),
    pytest.param(dict(waypoints=[{"t": 1e-12, "mu": [6, 0]}]), r"waypoints\[0\]\.t: must be a knot strictly between",
                 id="waypoint-at-the-start"),
]


@pytest.mark.parametrize("change, message", BAD)
def test_bad_missions_name_the_field(change, message):
    args = dict(robots=PAPER_Q0, target=gp.Target(mu=[15, 0], sigma=0.4), T=2.0, workspace=corridor(),
                abstraction="variance")
    args.update(change)
    with pytest.raises(gp.InputError, match=message):
        gp.Mission(args.pop("robots"), args.pop("target"), args.pop("T"), args.pop("workspace"), **args)


def test_missions_are_immutable_and_replace_validates():
    mission = gp.missions.load("paper_tunnel")
    with pytest.raises(AttributeError, match="immutable"):
        mission.T = 3.0
    longer = mission.replace(T=3.0)
    assert longer.T == 3.0 and mission.T == 2.0
    bigger = mission.replace(robot_radius=0.11)  # the defaulted separation follows the radius
    assert bigger.constraints.separation == pytest.approx(0.22)
    assert "10 robots" in repr(mission) and "array(" not in repr(mission) and len(repr(mission)) < 400


def test_ipopt_options_from_a_file_and_a_warm_start_from_a_plan(tmp_path):
    text = gp.missions.path("paper_tunnel").read_text() + '\n[solver.ipopt]\nmu_strategy = "adaptive"\n'
    path = tmp_path / "m.toml"
    path.write_text(text)
    mission = gp.load_problem(path)
    assert mission.solver.ipopt == {"mu_strategy": "adaptive"}
    first = gp.plan(mission)
    warm = gp.plan(mission, warm_start=first)
    assert warm.energy == pytest.approx(first.energy, rel=1e-7) and warm.iterations <= first.iterations


@pytest.mark.parametrize("option, value, named", [
    ("max_cpu_time", 0.0, "must be > 0"),  # IPOPT refused it mid-build: an internal error (exit 4)
    ("linear_solver", "mumps\nX", "must be one of"),  # a line break reached IPOPT's option parser
    ("hessian_approximation", "bfgs", "must be one of ['exact', 'limited-memory']"),
    ("bound_frac", 0.7, "must be <= 0.5"),
    ("print_level", 13, "must be <= 12"),
])
def test_ipopt_option_values_are_checked_against_ipopts_own(option, value, named):
    with pytest.raises(gp.InputError, match=re.escape(named)) as err:
        gp.SolverOptions(ipopt={option: value})
    assert f"solver.ipopt.{option}" in str(err.value) and "\n" not in str(err.value)


def test_a_limited_memory_hessian_plans_or_says_why():
    """hessian_approximation = "limited-memory" is allowed: IPOPT then has no Hessian function for
    the second (cold-start) solver to share, which was a KeyError-like internal error. It now
    solves (paper_tunnel: L-BFGS stops without converging, a status, not a crash)."""
    mission = gp.missions.load("paper_tunnel")
    mission = mission.replace(solver=mission.solver.replace(ipopt={"hessian_approximation": "limited-memory"},
                                                            max_iter=50))
    plan = gp.plan(mission, raise_on_failure=False)
    assert plan.status in ("optimal", "inaccurate", "iteration_limit", "failed")


def test_plan_evaluation_is_vectorised_and_consistent():
    mission = gp.missions.load("paper_tunnel")
    plan = gp.plan(mission)
    times = np.random.default_rng(2).uniform(0, plan.T, 50)
    assert np.allclose(plan.sample(times), np.array([plan(t) for t in times]), rtol=0, atol=1e-14)
    q = plan.robot_positions(times)
    assert q.shape == (50, 10, 2)
    # the robots' moments are the plan's group state (independent: numpy's mean and trace of cov)
    assert np.allclose(q.mean(axis=1), plan.sample(times)[:, :2], atol=1e-12)
    assert np.allclose(np.var(q, axis=1).sum(axis=1), plan.sample(times)[:, 2], atol=1e-12)
    h = 1e-7
    inner = plan.times[:-1] + 0.4 * np.diff(plan.times)
    fd = (plan.robot_positions(inner + h) - plan.robot_positions(inner - h)) / (2 * h)
    assert np.allclose(fd, plan.robot_velocities(inner), atol=1e-6)
    assert "array(" not in repr(plan) and "Plan(optimal" in repr(plan)


def test_the_controller_flies_the_plan():
    """Controller.step on the robots' exact positions, held for 10 ms, reproduces the plan (the
    knots are control instants); the per-robot form from the broadcast equals the vectorised one."""
    mission = gp.missions.load("paper_tunnel")
    plan = gp.plan(mission)
    ctrl = gp.Controller(plan, gains=gp.Gains(2.0, 2.0, abstraction="variance"))
    q = mission.q0.copy()
    for k in range(200):
        t = k * 0.01
        u = ctrl.step(t, q)
        if k == 50:
            g, g_dot = ctrl.broadcast(t, q)
            per = np.array([gp.Controller.robot_command(q[i], g, g_dot, "variance") for i in range(10)])
            assert np.allclose(per, u, rtol=1e-12, atol=1e-12)
        q = q + 0.01 * u
    assert np.allclose(q, plan.robot_positions([plan.T])[0], atol=1e-9)
    with pytest.raises(gp.InputError, match="reference must be a Plan"):
        gp.Controller(None)
