"""Verification in-process: every check of the plan against the mission can fail because of the
plan (each is broken here by tampering a plan and kept self-consistent otherwise), and the
full-state reference is at least as strong as the group plan's own constraints."""

import copy
import json
import pathlib

import numpy as np
import pytest

import groupplan as gp
from groupplan.planner import exact_energy

PROBLEMS = pathlib.Path(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def gather():
    mission = gp.load_problem(PROBLEMS / "gather_spread.toml")
    return mission, gp.plan(mission, intervals=20)


@pytest.fixture(scope="module")
def gather_report(gather):
    """gp.verify of the untouched gather plan (no full-state reference), made once for the tests
    that read it."""
    mission, plan = gather
    return gp.verify(mission, plan, full_state=False)


def tampered(plan, *, mu=None, Phi=None, times=None):
    """A copy of the plan with some knots changed and its energy recomputed (self-consistent)."""
    out = copy.copy(plan)
    out.mu = plan.mu.copy() if mu is None else mu
    out.Phi = plan.Phi.copy() if Phi is None else Phi
    out.times = plan.times.copy() if times is None else times
    out.energy = exact_energy(out.times, out.mu, out.Phi, out.Sigma0, out.n_robots)
    return out


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_an_untouched_plan_passes_every_plan_check(gather_report):
    report = gather_report
    for name in ("plan_target", "plan_free_space", "plan_separation", "plan_energy"):
        assert report[name].passed, report[name].detail


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_moved_target_fails_plan_target(gather):
    """The final mean moved by (3, 3), the plan otherwise consistent: only the check that compares
    the planned robots' moments at T with the mission's target can see it."""
    mission, plan = gather
    mu = plan.mu.copy()
    mu[-1] += [3.0, 3.0]
    report = gp.verify(mission, tampered(plan, mu=mu), full_state=False)
    assert not report["plan_target"].passed
    assert "target at t = 12" in report["plan_target"].detail and report["plan_target"].value > 0.1


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_wrong_waypoint_fails_plan_target(gather):
    mission, plan = gather
    Phi = plan.Phi.copy()
    Phi[10] = Phi[10] * 1.01  # the waypoint's knot (t = 6 of 12 with K = 20)
    report = gp.verify(mission, tampered(plan, Phi=Phi), full_state=False)
    assert not report["plan_target"].passed and "waypoints[0] at t = 6" in report["plan_target"].detail


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_segment_through_the_wall_fails_plan_free_space(gather):
    """Knot 7's mean moved 2 m up (the group still consistent): robots' segments leave the corridor
    (the gate's wall). The exact per-robot segment check names the robot and the interval."""
    mission, plan = gather
    mu = plan.mu.copy()
    mu[7] += [0.0, 2.0]
    report = gp.verify(mission, tampered(plan, mu=mu), full_state=False)
    check = report["plan_free_space"]
    assert not check.passed and "leave the free space" in check.detail and "interval" in check.detail


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_squeezed_knot_fails_plan_separation(gather):
    """Knot 12 squeezed to a fifth in both directions: pairs come closer than the separation, at a
    time inside the intervals around that knot."""
    mission, plan = gather
    Phi = plan.Phi.copy()
    Phi[12] = 0.2 * Phi[12]
    check = gp.verify(mission, tampered(plan, Phi=Phi), full_state=False)["plan_separation"]
    assert not check.passed and check.value < mission.constraints.separation
    t = float(check.detail.split("at t = ")[1].split(")")[0])
    assert plan.times[11] < t < plan.times[13]


def test_a_faster_plan_fails_plan_speed():
    """The same motion in half the time doubles every robot's speed past the limit."""
    from conftest import PAPER_Q0

    mission = gp.Mission(PAPER_Q0, gp.Target(mu=[15.0, 2.0], Sigma=[[0.6, 0.3], [0.3, 0.4]]), 2.0,
                         gp.Workspace(bounds=[[-100, 100], [-100, 100]]), constraints=gp.Constraints(max_speed=8.0),
                         solver=gp.SolverOptions(intervals=8))
    plan = gp.plan(mission)
    assert gp.verify(mission, plan, full_state=False)["plan_speed"].passed
    fast = tampered(plan, times=plan.times * 0.5)
    check = gp.verify(mission, fast, full_state=False)["plan_speed"]
    assert not check.passed and check.value > 8.0


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_wrong_energy_fails_plan_energy(gather):
    mission, plan = gather
    cheap = copy.copy(plan)
    cheap.energy = plan.energy * 0.9
    check = gp.verify(mission, cheap, full_state=False)["plan_energy"]
    assert not check.passed and check.value == pytest.approx(1 / 0.9 - 1, rel=1e-6)


def test_the_table_shows_measured_values():
    """A failed row reads as a failure: the measured value, not only the requirement."""
    check = gp.verify.__globals__["Check"]("plan_separation", 0.14991, 0.15, False, "closest pair 0.14991")
    report = gp.VerificationReport([check])
    assert "1.4991e-01" in report.table() and "FAIL" in report.table()


def l_corridor(n=10, separation=None):
    """An L-shaped corridor: a leg along x, then a leg up; the robots start in the first leg."""
    q = np.array([[0.8 + 0.6 * i, 1.0 + 0.8 * j] for i in range(n // 2) for j in range(2)])
    data = {"abstraction": "covariance", "robots": {"positions": q.tolist()}, "horizon": {"T": 3.0},
            "target": {"mu": [9.0, 8.0], "Sigma": [[0.4, 0.0], [0.0, 0.4]]},
            "workspace": {"bounds": [[0.0, 11.0], [0.0, 10.0]],
                          "corridor": [[[0.0, 0.0], [11.0, 0.0], [11.0, 3.0], [0.0, 3.0]],
                                       [[7.0, 0.0], [11.0, 0.0], [11.0, 10.0], [7.0, 10.0]]]},
            "solver": {"intervals": 12}}
    if separation:
        data["constraints"] = {"separation": separation}
    return gp.problem_from_dict(data)


@pytest.mark.slow
def test_full_state_reference_is_per_robot_and_exact_between_knots():
    """On an L-corridor, each robot's own cell schedule lets the full-state optimum cut the corner
    robot by robot: it spends less than the group plan (price > 1), its robots stay in the free
    space on every segment (exact check), and its separation holds over whole intervals (exact
    minimum of every pair's quadratic), not only at the knots."""
    mission = l_corridor(separation=0.3)
    plan = gp.plan(mission)
    best = gp.full_state_optimum(mission, plan.K, constrained=True, warm_start=plan.knot_positions())
    assert best["success"]
    assert best["energy"] < plan.energy
    assert best["separation"] >= 0.3 * (1 - 1e-6)
    knots = best["q"]
    for j in range(plan.K):
        gap, obst = mission.workspace.segments_clearance(knots[j], knots[j + 1], mission.robot_radius)
        assert gap.max() == 0
    report = gp.verify(mission, plan)
    check = report["full_state_constrained"]
    assert check.passed and check.value > 1.0
    assert "a lower bound of the true price" in check.detail


@pytest.mark.slow  # full-state IPOPT solves: about 5 s
def test_the_full_state_reference_scales_with_the_horizon():
    """Time scaling: q(t) -> q(t T0 / T) maps every feasible motion of horizon T0 to one of
    horizon T with the same geometry (paper_tunnel has no speed limit) and energy x T0 / T, so
    the full-state optimum's energy times T is the same at every horizon; relative 1e-9 (IPOPT's
    tolerance 1e-12 on an objective of order one in the energy's unit). The reference used to
    stop early ("search direction too small", the check's ratio NaN, verify.json unwritable) at
    T = 0.2, because its objective was scaled by length only."""
    base = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    plan = gp.plan(base)
    ref = gp.full_state_optimum(base, plan.K, constrained=True, warm_start=plan.knot_positions())
    for T in (0.2, 0.002):
        got = gp.full_state_optimum(base.replace(T=T), plan.K, constrained=True, warm_start=plan.knot_positions())
        assert ref["success"] and got["success"], (T, ref["status"], got["status"])
        assert got["energy"] * T == pytest.approx(ref["energy"] * base.T, rel=1e-9)


def test_a_nan_measurement_is_written_as_null(tmp_path):
    """JSON has no NaN: a check that measured NaN is still written (as null), not an error."""
    import json

    from groupplan.results import write_json

    write_json(tmp_path / "v.json", {"check": {"value": float("nan"), "extra": [np.float64("inf"), 1.0]}})
    assert json.loads((tmp_path / "v.json").read_text()) == {"check": {"value": None, "extra": [None, 1.0]}}


def disc_room():
    """10 robots around a disc in a wide room, variance abstraction, separation 0.2 (2 radii):
    the full-state motion from straight lines first brings pairs together that no row held."""
    data = {"abstraction": "variance", "robot_radius": 0.1,
            "robots": {"grid": {"origin": [0.0, 0.0], "shape": [5, 2], "spacing": 0.5}}, "horizon": {"T": 6.0},
            "target": {"mu": [16.0, 0.25], "sigma": 0.3},
            "workspace": {"bounds": [[-8.0, 24.0], [-12.0, 12.0]],
                          "discs": [{"center": [8.0, 0.5], "radius": 2.0}]},
            "constraints": {"bound": "worst_case"}}
    return gp.problem_from_dict(data)


@pytest.mark.slow  # full-state IPOPT solves: about 5 s
def test_a_full_state_motion_counts_only_if_it_keeps_every_pair_apart():
    """The reference adds pair rows only for the pairs that came close; one round from straight
    lines ends with a pair 0.077 apart (separation 0.2), which used to count as the optimum and
    give a price of 1.0764 against an infeasible motion. Now that round is no success, and the
    rounds go on until the exact closest pair over every interval (groupplan.pairs, a closed
    form per interval) keeps the separation, to 1e-6 relative."""
    mission = disc_room()
    plan = gp.plan(mission)
    one = gp.full_state_optimum(mission, plan.K, constrained=True, rounds=1)
    assert one["status"] == "optimal" and one["separation"] < 0.1
    assert not one["success"]
    full = gp.full_state_optimum(mission, plan.K, constrained=True)
    assert full["success"] and full["separation"] >= 0.2 * (1 - 1e-6)
    assert full["energy"] < plan.energy  # the relaxation's optimum is at most the group plan's


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_no_feasible_reference_is_not_a_verdict(gather, monkeypatch):
    """When neither start converges to a feasible motion, full_state_constrained is n/a: not a
    pass (its value is NaN, the table says n/a) and not a failure of the plan."""
    import importlib

    V = importlib.import_module("groupplan.verify")

    mission, plan = gather
    monkeypatch.setattr(V, "full_state_optimum", lambda m, K, **kw: {
        "energy": 1.0, "status": "iteration_limit", "success": False, "separation": 0.01, "rounds": 2,
        "solve_time": 60.0})
    checks = V._full_state_checks(mission, plan, lambda *a: None)
    check = checks[-1]
    assert check.name == "full_state_constrained" and check.passed is None and np.isnan(check.value)
    assert "no feasible full-state motion" in check.detail and "closest pair 0.01 < 0.15" in check.detail
    report = V.VerificationReport([check])
    assert report.passed and not report.failed and report.inconclusive == [check]
    assert " n/a " in report.table()


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_plan_for_another_horizon_fails_plan_horizon(gather, gather_report):
    """A plan reaching the target at t = 12 verified against the same mission with T = 24 (the
    waypoint at t = 6 still on a knot) used to pass every check (plan_target looked at the
    plan's own T)."""
    mission, plan = gather
    assert gather_report["plan_horizon"].passed
    later = gp.verify(mission.replace(T=2 * mission.T), plan, full_state=False)
    check = later["plan_horizon"]
    assert not check.passed and check.value == pytest.approx(12.0) and "T = 24" in check.detail


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_a_plan_below_the_eigenvalue_floor_fails_plan_degeneracy(gather):
    """constraints.min_eigenvalue was never verified. gather_spread's plan narrows to
    lambda_min(Sigma) = 0.1 at t = 6 (its target spread; planned with the default floor): a
    floor of 0.05 holds, one of 0.2 breaks, by the planned robots' covariance (here from
    Phi(s) Sigma_0 Phi(s)^T, compared with the robots' own sample covariance at that instant)."""
    mission, plan = gather
    c = mission.constraints.to_dict()
    low = gp.verify(mission.replace(constraints={**c, "min_eigenvalue": 0.05}), plan, full_state=False)
    assert low["plan_degeneracy"].passed
    high = gp.verify(mission.replace(constraints={**c, "min_eigenvalue": 0.2}), plan, full_state=False)
    check = high["plan_degeneracy"]
    assert not check.passed
    t = float(check.detail.split("at t = ")[1].split()[0])
    q = plan.robot_positions([t], mission.q0)[0]
    own = np.linalg.eigvalsh(np.cov(q.T, bias=True))[0]  # the robots' own covariance (1/N)
    assert check.value == pytest.approx(own, rel=1e-9)


@pytest.mark.xdist_group("gather")  # the tests of the gather plan share a worker: it is made once
def test_verify_and_export_name_bad_arguments(gather, tmp_path):
    """Raw AttributeError / TypeError / ValueError before; now InputErrors naming the argument."""
    mission, plan = gather
    for kwargs, named in ((dict(samples=-1), "samples must be >= 1"), (dict(run="x"), "run must be a groupplan.TrackResult"),
                          (dict(qp_tolerance=float("nan")), "qp_tolerance must be a finite number")):
        with pytest.raises(gp.InputError, match=named):
            gp.verify(mission, plan, full_state=False, **kwargs)
    with pytest.raises(gp.InputError, match="plan must be a groupplan.Plan"):
        gp.export.crazyswarm(None, mission, tmp_path / "cs")
    (tmp_path / "a_file").write_text("")
    with pytest.raises(gp.InputError, match="not a folder"):
        gp.export.crazyswarm(plan, mission, tmp_path / "a_file")
    with pytest.raises(gp.InputError, match="a folder; give the file"):
        gp.export.knot_table(plan, mission, tmp_path)


def test_the_full_state_optimum_far_from_the_origin_is_the_one_at_the_origin():
    """16 robots translated in free space at x = 5e5 (a UTM easting): the full-state solve,
    started at the answer, stopped with IPOPT's "search direction becomes too small" (its
    tolerances are absolute, the positions have six fewer digits to spare) and verify failed a
    correct plan (exit 1). It is solved about the robots' mean now: the same energy as at the
    origin, N W2^2 / T = 16 * 16^2 / 8 = 512 (to 1e-9), and a success."""
    def mission(x0):
        xs, ys = np.meshgrid(np.arange(4.0), np.arange(4.0))
        q = np.column_stack([xs.ravel(), ys.ravel()]) + [x0 - 1.5, -1.5]
        return gp.Mission(q, gp.Target(mu=[x0 + 16.0, 0.0], Sigma=[[1.25, 0.0], [0.0, 1.25]]), 8.0,
                          gp.Workspace(bounds=[[x0 - 4.0, x0 + 20.0], [-5.0, 5.0]]), solver=gp.SolverOptions(intervals=40))

    near, far = gp.full_state_optimum(mission(0.0), 40), gp.full_state_optimum(mission(5e5), 40)
    assert near["success"] and far["success"]
    assert far["energy"] == pytest.approx(512.0, rel=1e-9) and near["energy"] == pytest.approx(512.0, rel=1e-9)
    assert np.allclose(far["q"] - [5e5, 0.0], near["q"], atol=1e-6)


def test_a_full_state_round_that_changes_nothing_is_not_repeated(monkeypatch):
    """IPOPT is deterministic: a round from the same start, with the same cell schedule and the
    same pairs, is the same program and gives the same answer. From straight lines through
    paper_tunnel's walls IPOPT declares the first round infeasible and adds no pair; the rounds
    used to repeat it seven more times (the same 44 iterations, 708.71, eight times: 4.6 of the
    main job's 15 s). Now the reference stops after that round with the same verdict."""
    from groupplan.planner import nlp

    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    solves = []
    real = nlp.Compiled.solve
    monkeypatch.setattr(nlp.Compiled, "solve", lambda self, *a, **kw: solves.append(1) or real(self, *a, **kw))
    out = gp.full_state_optimum(mission, 40, constrained=True)
    assert out["status"] == "infeasible" and not out["success"]
    assert out["rounds"] == 1 and len(solves) == 1


@pytest.fixture(scope="module")
def tunnel():
    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    return mission, gp.plan(mission)


@pytest.mark.parametrize("offset, moved", [(0.0, 4e-5), (1e6, 0.3), (1e6, 3e-3)])
def test_a_plan_for_a_start_moved_by_more_than_1e_9_of_its_scale_is_refused(tunnel, offset, moved):
    """The start check is 1e-9 of max(1, |mu0|, trace Sigma0), absolute: numpy's default relative
    1e-5 used to dominate it, so a plan for robots 4e-5 m away (metres), or 0.3 m away at
    UTM-sized coordinates (1e6), passed as a plan of the mission. The same plan and mission moved
    together stay one plan."""
    mission, plan = tunnel
    shifted = copy.copy(plan)
    shifted.mu = plan.mu + offset
    from groupplan.fullstate import _shifted

    here = _shifted(mission, [offset, offset]) if offset else mission
    assert shifted.mismatch(here) is None
    away = here.replace(robots=here.q0 + moved)
    assert "plan starts at mu" in shifted.mismatch(away)
    with pytest.raises(gp.InputError, match="plan's start"):
        shifted.robot_positions([0.0], away.q0)


@pytest.mark.parametrize("number", ["1e999", "-1e999", "1" + "0" * 400])
def test_plan_files_with_numbers_beyond_a_float_are_refused(tunnel, tmp_path, number):
    """JSON has no limit on a number's size: 1e999 used to read as infinity (a plan of energy
    inf, then a NaN behaviour, exit 1 instead of 2), a 400-digit whole number as an int that
    overflows later. Both are refused when the file is read, naming the number."""
    from groupplan import results

    mission, plan = tunnel
    results.write_plan(plan, mission, tmp_path)
    text = (tmp_path / "plan.json").read_text()
    energy = json.dumps(json.loads(text)["energy"])
    assert f'"energy": {energy}' in text
    (tmp_path / "plan.json").write_text(text.replace(f'"energy": {energy}', f'"energy": {number}'))
    with pytest.raises(gp.SavedResultError, match="beyond"):
        results.read_plan(tmp_path / "plan.json")


def test_a_duplicate_robot_is_named_with_its_twin():
    """Two robots at one point: the message names both (robots 4 and 7), not a robot and itself
    (the k-d tree's nearest neighbour of a duplicate used to be the point itself)."""
    q = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 2], [3, 0], [3, 3], [2, 2]], float)
    with pytest.raises(gp.InputError, match=r"robots 4 and 7 overlap: 0 apart"):
        gp.Mission(q, gp.Target(mu=[5, 5], sigma=0.5), 2.0, gp.Workspace(bounds=[[-2, 14], [-2, 14]]),
                   abstraction="variance", robot_radius=0.1)


def test_a_plan_far_from_a_local_optimum_fails_plan_local_optimum(tunnel):
    """Nothing bounded a saved plan's energy from above: paper_tunnel's mean path bent by up to
    2 m over knots 1-14 in the open area (energy 713 -> about 975, every robot still in the free
    space, the energy self-consistent) passed every check. IPOPT re-solving the mission from the
    plan itself (same K and cells, every variable within verify.LOCAL_RADIUS of the plan) now
    lowers its energy by a tenth (0.103: it goes downhill as far as the box lets it), and the
    check fails; from the true plan the re-solve stays within 1e-4 (the same plan to ~1e-9 here)."""
    mission, plan = tunnel
    ok = gp.verify(mission, plan, full_state=False)
    row = ok.checks[[c.name for c in ok.checks].index("plan_local_optimum")]
    assert row.passed and row.value <= 1e-6
    mu = plan.mu.copy()
    k = np.arange(1, 15)
    mu[k, 1] += 2.0 * np.sin(np.pi * k / 15)
    bent = tampered(plan, mu=mu)
    assert bent.energy > 1.3 * plan.energy
    report = gp.verify(mission, bent, full_state=False)
    by_name = {c.name: c for c in report.checks}
    assert by_name["plan_free_space"].passed and by_name["plan_energy"].passed
    assert by_name["plan_local_optimum"].passed is False and by_name["plan_local_optimum"].value > 0.05
    assert "not a local optimum" in by_name["plan_local_optimum"].detail
