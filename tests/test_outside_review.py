"""Missions and inputs from an outside review (none of them shipped), each a defect it found.

verify's local-optimum check: nine robots between wall slabs, where the formation turns through
the gaps and its closest pairs dip between knots. Their plans are local optima; a re-solve from
them without a box around the plan reached other local optima (maps rotated by up to 0.65),
3.9e-4 and 6.8e-4 cheaper, and the check called the plans none, so `groupplan plan` exited 1 on
feasible missions. A target region reaching far past the bounds was refused as infeasible."""

import copy
import tomllib

import numpy as np
import pytest

import groupplan as gp
from groupplan.planner.result import exact_energy
from groupplan.simulate import SimulationResult, monitors
from groupplan.problem import mission_from_document
from groupplan.verify import LOCAL_OPTIMUM_TOLERANCE, LOCAL_RADIUS, check_local_optimum

U_OBSTACLE = """
name = "u_obstacle"
abstraction = "covariance"
robot_radius = 0.1
[robots]
grid = { origin = [0.0, 0.0], shape = [3, 3], spacing = 0.5 }
[horizon]
T = 20.0
[target]
mu = [10.0, 0.5]
Sigma = [[0.17, 0.0], [0.0, 0.17]]
[workspace]
bounds = [[-3.0, 16.0], [-8.0, 9.0]]
polygons = [
  [[7.0, -3.0], [8.0, -3.0], [8.0, 4.0], [7.0, 4.0]],
  [[8.0, 3.0], [12.0, 3.0], [12.0, 4.0], [8.0, 4.0]],
  [[8.0, -3.0], [12.0, -3.0], [12.0, -2.0], [8.0, -2.0]],
]
[constraints]
separation = 0.3
"""

SLALOM = """
name = "slalom"
abstraction = "covariance"
robot_radius = 0.1
[robots]
grid = { origin = [0.0, -0.5], shape = [3, 3], spacing = 0.5 }
[horizon]
T = 20.0
[target]
mu = [24.0, 0.0]
Sigma = [[0.17, 0.0], [0.0, 0.17]]
[workspace]
bounds = [[-2.0, 27.0], [-6.0, 6.0]]
polygons = [
  [[5.0, -6.0], [6.0, -6.0], [6.0, 2.0], [5.0, 2.0]],
  [[11.0, -2.0], [12.0, -2.0], [12.0, 6.0], [11.0, 6.0]],
  [[17.0, -6.0], [18.0, -6.0], [18.0, 2.0], [17.0, 2.0]],
]
[constraints]
separation = 0.3
max_speed = 5.0
"""


@pytest.mark.slow  # each mission: a plan (two rounds) and a local re-solve from it, ~5 s
@pytest.mark.parametrize("text", [U_OBSTACLE, SLALOM], ids=["u_obstacle", "slalom"])
def test_a_plan_whose_pairs_dip_between_knots_passes_the_local_optimum_check(text):
    """The check re-solves within LOCAL_RADIUS of the plan: it stays (measured: 2.3e-8 lower on
    u_obstacle, 3.1e-7 higher on slalom, IPOPT's tolerance on a few rounds), under the check's
    1e-4. Before the box: 6.8e-4 and 3.9e-4 lower, failed."""
    mission = mission_from_document(tomllib.loads(text))
    plan = gp.plan(mission)
    assert plan.margins["separation (every pair, every t)"]["min"] >= -1e-9
    check = check_local_optimum(mission, plan)
    assert check.passed, check.detail
    assert abs(check.value) <= LOCAL_OPTIMUM_TOLERANCE


@pytest.mark.slow  # a plan of u_obstacle and two re-solves from it, ~6 s
def test_a_local_solve_keeps_every_variable_in_its_box():
    """GroupOCP.local_solve from a plan moved off its optimum (the means of knots 10-30 shifted
    by 0.3 m): the re-solve's means stay within LOCAL_RADIUS of the moved plan's (in the
    program's unit of length, 1 m here, relative where a mean is over one unit),
    to IPOPT's bound relaxation (1e-8 relative), and it is cheaper than the moved plan (it went
    downhill); the unboxed re-solve from the same plan goes further than the box."""
    mission = mission_from_document(tomllib.loads(U_OBSTACLE))
    plan = gp.plan(mission)
    mu = plan.mu.copy()
    mu[10:31] += np.array([0.0, 0.3])
    moved = copy.copy(plan)
    moved.mu = mu
    moved.energy = exact_energy(plan.times, mu, plan.Phi, plan.Sigma0, plan.n_robots)
    ocp = gp.GroupOCP(mission, intervals=plan.K)
    local = ocp.local_solve(moved, LOCAL_RADIUS)
    assert local.success
    # IPOPT relaxes a bound by 1e-8 of its size (bound_relax_factor): 1e-7 of a mean is room for that
    reach = LOCAL_RADIUS * np.maximum(ocp.unit, np.abs(mu[1:])) + 1e-7 * np.maximum(1.0, np.abs(mu[1:]))
    assert np.all(np.abs(local.mu[1:] - mu[1:]) <= reach)
    assert local.energy < moved.energy
    free = ocp.solve(warm_start=moved, schedule=list(plan.cells))
    assert np.abs(free.mu[1:] - mu[1:]).max() > 2 * LOCAL_RADIUS


@pytest.mark.parametrize("far", [20.0, 1e4, 1e9])
def test_a_target_region_reaching_past_the_bounds_plans_as_its_part_inside(far):
    """A target region from x = 6 to x = far (4 m tall) in bounds 15 m wide: the bounds hold the
    group anyway, so the mission is the region cut at x = 12. It was refused as infeasible at
    1e4 (the warm start aimed at the region's centre, 5 km away) and hit IPOPT's iteration limit
    at 1e9; now every one plans the same as the region cut at the bounds (the same program: the
    same energy to the last digit), its inscribed radius (the target's tolerance) the cut one's."""
    region = [[6.0, 0.0], [far, 0.0], [far, 4.0], [6.0, 4.0]]
    q0 = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.9], [0.2, 1.5]]
    ws = gp.Workspace(bounds=[[-3.0, 12.0], [-3.0, 6.0]])
    mission = gp.Mission(q0, gp.Target(region=region), 10.0, ws, robot_radius=0.1)
    cut = gp.Mission(q0, gp.Target(region=[[6.0, 0.0], [12.0, 0.0], [12.0, 4.0], [6.0, 4.0]]), 10.0, ws,
                     robot_radius=0.1)
    assert np.allclose(sorted(map(tuple, mission.target.region.vertices)), sorted(map(tuple, cut.target.region.vertices)))
    plan, reference = gp.plan(mission), gp.plan(cut)
    assert plan.energy == reference.energy


def _cli(*args, cwd):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "groupplan", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.mark.parametrize("flags, said", [
    (["--out", ""], "argument --out: an empty folder name"),
    (["--out", "   "], "argument --out: an empty folder name"),
    (["--out", "fresh", "--intervals", "0"], "argument --intervals: must be in [1, 1000]; got 0"),
    (["--out", "fresh", "--intervals", "\u0665"], "argument --intervals: must be a whole number"),
])
def test_a_bad_out_or_intervals_writes_nothing(tmp_path, flags, said):
    """`--out ""` planned into the working directory (and would have removed an earlier run's
    files there); `--intervals 0` was refused only after the output folder had been made. Now
    both are usage errors: one line, exit 2, and the folder is as it was (empty)."""
    res = _cli("plan", gp.missions.path("paper_tunnel"), "--no-track", *flags, cwd=tmp_path)
    assert res.returncode == 2
    assert said in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, said", [
    (("a", 2), "K_mu must be a finite positive number or a finite (2, 2) matrix; got 'a'"),
    ((1.0, "b"), "k_sigma must be a positive number"),
    (([[1, 0], [0, 1]], [1, "x"]), "k_sigma must be a positive number"),
    ((float("nan"), 2), "K_mu must be a finite positive number"),
])
def test_gains_that_are_not_numbers_are_named(args, said):
    """gp.Gains("a", 2) raised numpy's ValueError ("could not convert string to float"), and a
    NaN gain printed a numpy RuntimeWarning before the InputError: now one InputError naming
    the gain and what it must be, and no warning (warnings are errors here)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(gp.InputError) as info:
            gp.Gains(*args)
    assert said in str(info.value)


@pytest.mark.parametrize("path", [None, 5, 2.5])
def test_load_problem_of_no_path_is_named(path):
    """gp.load_problem(None) and (5) raised pathlib's TypeError."""
    with pytest.raises(gp.ProblemFileError, match=rf"load_problem needs the problem file's path \(str or "
                                                  rf"os.PathLike\); got {type(path).__name__}"):
        gp.load_problem(path)


@pytest.mark.parametrize("option", ["max_cpu_time", "max_wall_time"])
def test_a_time_limit_is_named_as_the_limit_that_stopped_ipopt(option):
    """With solver.ipopt.max_cpu_time = 1e-9 the error said "raise solver.max_iter (now 3000)"
    after 0 iterations: it now names the time limit that stopped IPOPT and its value."""
    mission = gp.missions.load("paper_tunnel")
    mission = mission.replace(solver=mission.solver.replace(ipopt={option: 1e-9}))
    with pytest.raises(gp.IterationLimitError, match=rf"raise solver\.ipopt\.{option} \(now 1e-09 s\)"):
        gp.plan(mission)


def test_a_saved_plan_with_another_robot_count_names_the_count(tmp_path):
    """A saved plan.json of 4 robots with n_robots edited to 5 was refused as "energy: ... does
    not match the planned motion's exact energy": the count is what is wrong, and the energy (of
    the motion for 4 robots, exactly 4/5 of the one for 5) says so even without the mission."""
    import json

    from groupplan.results import read_plan, write_plan

    mission = gp.Mission([[0.0, 0.0], [1.0, 0.0], [0.5, 0.9], [0.2, 1.5]], gp.Target(mu=[6.0, 1.0], Sigma=np.eye(2) * 0.2),
                         10.0, gp.Workspace(bounds=[[-3.0, 12.0], [-3.0, 6.0]]), robot_radius=0.1)
    plan = gp.plan(mission)
    write_plan(plan, mission, tmp_path)
    data = json.loads((tmp_path / "plan.json").read_text())
    data["n_robots"] = 5
    (tmp_path / "plan.json").write_text(json.dumps(data))
    with pytest.raises(gp.SavedResultError, match=r"n_robots: 5 robots, but its mission has 4"):
        read_plan(tmp_path)
    del data["mission"]
    (tmp_path / "plan.json").write_text(json.dumps(data))
    with pytest.raises(gp.SavedResultError, match=r"n_robots: 5 does not match the plan's energy .* for 4 robots"):
        read_plan(tmp_path)


def test_more_robots_than_their_box_holds_are_refused_by_area():
    """count = 10^7 robots of radius 0.1 m drawn in a 2 m box took 78 s (and 1.1 GB) to be
    refused by the k-d tree's closest pair, silently. Discs that do not overlap cover at most
    the box that holds them (their centres' bounding box grown by the radius): 10^5 of them here
    cover 3142 m^2 against at most 4.84, refused before any tree is built."""
    q = np.random.default_rng(1).uniform(0.0, 2.0, size=(100_000, 2))
    with pytest.raises(gp.InputError, match=r"robots: 100,000 robots of radius 0.1 must overlap: their discs cover "
                                            r"3142, more than the 4\.8\d* of the box that holds them"):
        gp.Mission(q, gp.Target(mu=[5.0, 5.0], Sigma=np.eye(2) * 0.5), 10.0,
                   gp.Workspace(bounds=[[-1.0, 12.0], [-1.0, 12.0]]), robot_radius=0.1)


@pytest.mark.slow  # a plan and a tracked run of 10 s at 0.01 s: about 3 s
def test_a_clearance_that_is_a_lower_bound_says_so():
    """Three robots that stay 2.6 m or more from every wall: the free-space monitor evaluates
    robots that far only now and then (a lower bound in between: the distance to a wall is
    1-Lipschitz), so the run's worst clearance, 2.63, was under the true one (2.8: robot 0 at the
    start, 3 m from the lower wall, minus its radius) and reported as if exact. Now the run says it is a lower
    bound (and by how much it can be under: never above the truth), in its summary too; the
    true value is recomputed here from the recorded positions (every robot, every control
    instant) with the workspace's exact clearance."""
    mission = gp.Mission([[0.0, 0.0], [1.0, 0.0], [0.5, 0.9]], gp.Target(mu=[10.0, 5.0], Sigma=[[0.6, 0.25], [0.25, 0.3]]),
                         10.0, gp.Workspace(bounds=[[-3.0, 14.0], [-3.0, 9.0]]), robot_radius=0.2)
    run = gp.track(mission, gp.plan(mission))
    q = run.simulation.positions  # (instants, robots, 2): all three robots are recorded
    assert q.shape[1] == 3
    true = float(min(mission.workspace.clearance(p, 0.2).min() for p in q))
    assert not run.min_clearance_exact and run.summary()["min_clearance_exact"] is False
    assert run.min_clearance <= true and true == pytest.approx(2.8, abs=1e-9)


def test_json_output_says_why_there_is_no_summary(tmp_path):
    """With --json a failed run wrote nothing to stdout (only the stderr line), so a caller that
    parses stdout could not tell a refused mission from a crash. Now stdout holds the error as
    JSON: its exit code, the error's kind and the same message as the stderr line."""
    import json

    bad = tmp_path / "bad.toml"
    bad.write_text(gp.missions.path("paper_tunnel").read_text().replace("T = ", "T = -"))
    res = _cli("plan", bad, "--out", tmp_path / "o", "--json", cwd=tmp_path)
    assert res.returncode == 2
    error = json.loads(res.stdout)["error"]
    assert error["exit_code"] == 2 and error["kind"] == "ProblemFileError"
    assert res.stderr.strip() == f"groupplan: {error['message']}"
    missing = _cli("verify", tmp_path / "none.toml", "--json", cwd=tmp_path)
    assert missing.returncode == 2 and json.loads(missing.stdout)["error"]["exit_code"] == 2


M1_DISC = """
name = "m1_disc"
abstraction = "covariance"
robot_radius = 0.1
[robots]
grid = { origin = [0.0, 0.0], shape = [4, 3], spacing = 0.6 }
[horizon]
T = 3.0
[target]
mu = [10.0, 1.0]
Sigma = [[0.5, 0.1], [0.1, 0.4]]
[workspace]
bounds = [[-2.0, 13.0], [-4.0, 6.0]]
discs = [ { center = [5.0, 0.8], radius = 1.0 } ]
[constraints]
separation = 0.25
max_speed = 6.0
[solver]
intervals = 20
"""


@pytest.mark.slow  # a closed loop with re-planning: about 4 s
def test_execute_sees_a_robot_cross_an_obstacle_between_two_instants():
    """gp.execute (track --replan) checked the free space at the control instants only: with a
    0.15 s period and broadcast noise, robot 8 of this mission cuts the disc's edge between
    t = 1.8 and 1.95 s, 9.8 mm deep, and the run passed ("every promise kept", worst clearance
    +1.0 cm at the instants). Each robot holds its velocity over a period, so its way is a
    segment, tested exactly: now the free-space promise breaks there. The depth is checked
    independently: the exact distance from every robot's segment to the disc (a closed form:
    the nearest point of a segment to the centre), over the positions recorded at every instant."""
    import math

    from groupplan import execution

    mission = mission_from_document(tomllib.loads(M1_DISC))
    seen = []
    monitor = execution._Run._monitor

    def spy(run, t):
        seen.append((t, run.q.copy(), (~run.declared & run.reporting).copy()))
        return monitor(run, t)

    execution._Run._monitor = spy
    try:
        result = gp.execute(mission, replan_every=3.0, control_period=0.15, buffer=0.03, deadline=math.inf,
                            faults=gp.Faults(broadcast_noise=0.0015, seed=0))
    finally:
        execution._Run._monitor = monitor
    centre, reach = np.array([5.0, 0.8]), 1.0 + 0.1
    worst = np.inf
    for (t0, a, k0), (t1, b, k1) in zip(seen, seen[1:]):
        if t1 > t0:
            e = b - a
            s = np.clip(np.einsum("ij,ij->i", centre - a, e) / np.einsum("ij,ij->i", e, e), 0, 1)
            d = np.linalg.norm(a + s[:, None] * e - centre, axis=1) - reach
            worst = min(worst, float(d[k0 & k1].min()))
    assert worst == pytest.approx(-0.0098, abs=5e-4)
    free = next(p for p in result.promises if p.name == "free space")
    assert not free.kept and not result.passed
    assert free.worst == pytest.approx(worst, abs=2e-4)  # 65 samples along the segment: within 2e-4 of the exact depth
    assert "between t = 1.8 and 1.95" in free.detail


def test_pairs_between_finds_the_closest_approach_of_robots_moving_straight():
    """monitors.pairs_between (execute's separation between two instants) against brute force:
    every pair's difference sampled at 4001 points of the step (straight motion: the closest
    approach is within the pair's relative step / 4000 <= 0.85 / 4000 of a sample), 100 robots
    with steps up to 0.3 m. The k-d tree's reach plus twice the longest step cannot miss a pair."""
    rng = np.random.default_rng(5)
    p0 = rng.uniform(0, 7, size=(100, 2))
    p1 = p0 + rng.uniform(-0.3, 0.3, size=p0.shape)
    d, i, j, s = monitors.pairs_between(p0, p1, 0.5)
    t = np.linspace(0, 1, 4001)[:, None, None]
    a, b = np.triu_indices(100, 1)
    best = np.inf
    for chunk in np.array_split(np.arange(a.size), 10):
        v0, v1 = p0[a[chunk]] - p0[b[chunk]], p1[a[chunk]] - p1[b[chunk]]
        best = min(best, float(np.linalg.norm((1 - t) * v0 + t * v1, axis=2).min()))
    assert d <= best + 1e-12 and d == pytest.approx(best, abs=0.85 / 4000)
    assert np.linalg.norm((1 - s) * (p0[i] - p0[j]) + s * (p1[i] - p1[j])) == pytest.approx(d, rel=1e-12)


def test_a_re_solve_with_a_new_horizon_keeps_the_waypoints_times():
    """GroupOCP.solve(T=5) of a 6 s mission with a waypoint at t = 3 reached the waypoint at
    t = 2.5 (its knot, 15 of 30, scaled with T) and called the plan optimal, 7.5 % cheaper than a
    fresh plan of the 5 s mission (another problem). The waypoint's time is absolute: the re-solve
    now puts it on knot 18 (3 s of 5 at 30 intervals), rebuilds, and equals a fresh plan of the
    changed mission (the same program from its own warm start: 1e-6 relative), its waypoint met
    at t = 3 (plan.sample, 1e-6 of the spread). A T that puts no knot at t = 3 is refused."""
    ws = gp.Workspace(bounds=[[-2.0, 12.0], [-4.0, 4.0]])
    q0 = np.array([[x, y] for x in (0.0, 0.6, 1.2, 1.8) for y in (-0.6, 0.0, 0.6)])
    wp = gp.Waypoint(3.0, mu=[6.0, 0.0], Sigma=np.diag([0.4, 0.1]))
    target = gp.Target(mu=[10.0, 0.0], Sigma=np.diag([0.3, 0.3]))
    mission = gp.Mission(q0, target, 6.0, ws, waypoints=[wp], robot_radius=0.1, solver={"intervals": 30})
    ocp = gp.GroupOCP(mission)
    ocp.solve()
    again = ocp.solve(T=5.0)
    assert again.info["rebuilt"] and again.T == 5.0
    fresh = gp.plan(mission.replace(T=5.0))
    assert again.energy == pytest.approx(fresh.energy, rel=1e-6)
    mu, S = gp.unpack(again.sample([3.0])[0], 2, "covariance")
    assert np.allclose(mu, [6.0, 0.0], atol=1e-6) and np.allclose(S, np.diag([0.4, 0.1]), atol=1e-6)
    with pytest.raises(gp.InputError, match=r"waypoints\[0\]\.t: must fall on a knot: a multiple of T/intervals = "
                                            r"0\.156667; got 3"):
        ocp.solve(T=4.7)


@pytest.fixture(scope="module")
def planned_tunnel(tmp_path_factory):
    """paper_tunnel planned by the command line (--no-track), once for the tests that edit a copy."""
    folder = tmp_path_factory.mktemp("planned") / "p"
    res = _cli("plan", gp.missions.path("paper_tunnel"), "--out", folder, "--no-track", "--quiet", cwd=folder.parent)
    assert res.returncode == 0, res.stderr
    return folder


@pytest.mark.xdist_group("planned_tunnel")  # the tests of that folder share a worker: it is planned once
@pytest.mark.parametrize("edit, check", [
    ({"max_speed": 1.0}, "plan_speed"),
    ({"grouping": 2.0}, "plan_grouping"),
])
def test_export_refuses_a_plan_that_breaks_a_promise_of_its_saved_mission(planned_tunnel, tmp_path, edit, check):
    """export checked only the free space and the separation: a plan.json whose saved mission
    asks for a speed limit (or a grouping bound) the plan breaks was exported, exit 0. Every plan
    check of verify runs first now: exit 1 naming the check, and nothing is written."""
    import json
    import shutil

    plan_dir = tmp_path / "p"
    shutil.copytree(planned_tunnel, plan_dir)
    data = json.loads((plan_dir / "plan.json").read_text())
    data["mission"].setdefault("constraints", {}).update(edit)
    (plan_dir / "plan.json").write_text(json.dumps(data))
    res = _cli("export", plan_dir, "--format", "csv", "--out", tmp_path / "e", cwd=tmp_path)
    assert res.returncode == 1 and f"nothing exported: {check}" in res.stderr
    assert not (tmp_path / "e").exists() or list((tmp_path / "e").iterdir()) == []


def test_a_control_period_that_misses_a_waypoint_is_refused():
    """track judged a waypoint at the control instant nearest its time: with a 0.4 s period a
    waypoint at t = 3 was judged at t = 2.8, and a run that met it (W2 5.6e-4 m at t = 3) was
    reported as missing it by 0.33 m. A period whose instants miss a waypoint is now refused,
    naming the waypoint; one that divides its time (0.5 s here) is accepted."""
    ws = gp.Workspace(bounds=[[-2.0, 12.0], [-4.0, 4.0]])
    q0 = np.array([[x, y] for x in (0.0, 0.6, 1.2) for y in (-0.6, 0.0, 0.6)])
    wp = gp.Waypoint(3.0, mu=[6.0, 0.0], Sigma=np.diag([0.4, 0.1]))
    mission = gp.Mission(q0, gp.Target(mu=[10.0, 0.0], Sigma=np.diag([0.3, 0.3])), 6.0, ws, waypoints=[wp],
                         robot_radius=0.1, solver={"intervals": 30})
    plan = gp.plan(mission)
    with pytest.raises(gp.InputError, match=r"control_period = 0\.4 s: waypoints\[0\] at t = 3 s is no control "
                                            r"instant"):
        gp.track(mission, plan, control_period=0.4)
    assert gp.track(mission, plan, control_period=0.5).passed


@pytest.mark.parametrize("kwargs", [{"buffer": 0.5}, {"estimator_gain": 0.05}, {"detect_periods": 50},
                                    {"deadline": 1.0}])
def test_a_campaign_run_refuses_re_planning_options_without_re_planning(kwargs):
    """gp.campaign.Run(mission, buffer=0.5) without replan gave the same row as without the
    buffer (the options act on re-planning only) while the row recorded them; the command line
    refuses these flags without --replan, and so does Run now."""
    with pytest.raises(gp.InputError, match=rf"Run\.{next(iter(kwargs))}: only with Run\.replan"):
        gp.campaign.Run("paper_tunnel", **kwargs)
    gp.campaign.Run("paper_tunnel", replan=0.5, **kwargs)  # with re-planning they are taken


def test_library_arguments_that_were_misread():
    """simulate(monitors=[1, 2]) raised AttributeError from inside the run; verify(full_state="no")
    read the string as true and ran the slow comparison; a progress function that raised was
    swallowed, IPOPT stopped and a SolverError advised more intervals (CasADi printed the
    traceback). Now an InputError each for the first two, and the caller's own error for the last,
    after which the program solves again as before."""
    mission = gp.missions.load("paper_tunnel")
    with pytest.raises(gp.InputError, match=r"monitors must be a sequence of groupplan\.simulate\.monitors\.Monitor"):
        gp.simulate(mission.q0, gp.Track(gp.plan(mission)), 0.1, monitors=[1, 2])
    ocp = gp.GroupOCP(mission)
    plan = ocp.solve()
    with pytest.raises(gp.InputError, match=r"full_state must be true or false; got 'no'"):
        gp.verify(mission, plan, full_state="no")

    def progress(i, objective):
        raise KeyError("the caller's own")

    with pytest.raises(KeyError, match="the caller's own"):
        ocp.solve(progress=progress)
    assert ocp.solve().energy == pytest.approx(plan.energy, rel=1e-9)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    mission = gp.missions.load("paper_tunnel")
    run = gp.track(mission, gp.plan(mission), faults=gp.Faults(dropouts=((1.0, (3,)),)))
    path = tmp_path_factory.mktemp("run") / "run.npz"
    with open(path, "wb") as fh:
        run.simulation.to_npz(fh)
    return path


@pytest.mark.parametrize("name, change", [
    ("present", lambda z: {"present": z["present"][:3]}),
    ("speed", lambda z: {"step_t": z["step_t"][:5], "margin": z["margin"][:5]}),
    ("energy", lambda z: {"energy": np.array(["a"] * z["energy"].size)}),
    ("g", lambda z: {"g": np.where(np.arange(z["g"].size).reshape(z["g"].shape) == 3, np.nan, z["g"])}),
    ("snapshots", lambda z: {"snapshots": z["snapshots"][:, :3]}),
    ("snapshot_t", lambda z: {"snapshot_t": z["snapshot_t"][::-1]}),
    ("g_broadcast", lambda z: {"g_broadcast": z["g_broadcast"][:5]}),
    ("t", lambda z: {"t": z["t"][:, None]}),
])
def test_a_tampered_run_file_is_refused_naming_the_field(saved_run, tmp_path, name, change):
    """`groupplan show` of a run.npz with `present` cut to 3 robots or `step_t` cut to 5 entries
    failed with an internal error (exit 4: IndexError, ValueError), and strings as energies, NaN
    in g, snapshots of the wrong robots or reversed snapshot times were drawn. Every field is
    checked now (kind, shape, finiteness, order): a SavedResultError naming the file and the field."""
    z = dict(np.load(saved_run))
    np.savez(tmp_path / "run.npz", **{**z, **change(z)})
    with pytest.raises(gp.SavedResultError, match=rf"run\.npz: field '{name}' "):
        SimulationResult.from_npz(tmp_path / "run.npz")
    SimulationResult.from_npz(saved_run)  # the untouched file reads


@pytest.mark.slow  # a closed loop with re-planning every second: about 4 s
def test_a_kept_promise_of_an_executed_run_does_not_read_as_broken():
    """track --replan's summary said "a counted robot left the free space (robot 11 at ...)" and
    "closest pair 0.25 < 0.25" for promises it kept. Each detail now says what happened: on
    s_bend without faults every promise is kept and each detail reads so."""
    result = gp.execute(gp.missions.load("s_bend"), replan_every=1.0, deadline=float("inf"))
    by_name = {p.name: p for p in result.promises}
    assert all(p.kept for p in result.promises)
    assert by_name["free space"].detail.startswith("every counted robot in the free space; the closest clearance")
    assert " >= " in by_name["separation"].detail and " < " not in by_name["separation"].detail


@pytest.mark.xdist_group("planned_tunnel")  # the tests of that folder share a worker: it is planned once
def test_a_saved_plan_with_a_huge_mean_is_refused_in_one_line(planned_tunnel, tmp_path):
    """A plan.json with a mean of 1e300 was refused (exit 2) after a warning line (numpy's
    overflow in the energy's squares): two lines. Its numbers are bounded as a mission's are."""
    import json
    import shutil

    plan_dir = tmp_path / "p"
    shutil.copytree(planned_tunnel, plan_dir)
    data = json.loads((plan_dir / "plan.json").read_text())
    data["mu"][3][0] = 1e300
    (plan_dir / "plan.json").write_text(json.dumps(data))
    res = _cli("export", plan_dir, "--format", "csv", "--out", tmp_path / "e", cwd=tmp_path)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "mu: values must be finite with magnitude <= 1e+09; got up to 1e+300" in res.stderr


def test_the_separation_monitor_sees_two_robots_pass_between_two_steps():
    """Two robots 0.61 m apart at both steps, passing within 0.1 m of each other on the straight
    way between: the monitor only saw the steps' 0.61 m. Their difference moves from (-0.6, 0.1) to (0.6, 0.1) (robot 1 minus robot 0), so the closest
    approach is 0.1 exactly, at the middle; a third robot far away changes nothing."""
    sep = monitors.Separation(0.3, 1e-9)
    q0 = np.array([[0.0, 0.0], [-0.6, 0.1], [5.0, 5.0]])
    q1 = np.array([[0.0, 0.0], [0.6, 0.1], [5.0, 5.0]])
    sep(0.0, q0, None)
    sep(0.1, q1, None)
    assert sep.worst == pytest.approx(0.1 - 0.3, abs=1e-12)
    assert sep.pairs == {(0, 1)} and "between two steps" in sep.where
