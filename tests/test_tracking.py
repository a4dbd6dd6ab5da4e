"""Tracking a plan: exact by default, and every promise checked on the run, faults or not.

Each broken promise must be reported with what broke, for how many robots, the worst value and
when; the monitors' figures are checked against an independent recomputation from the recorded
robot positions."""

import copy
import pathlib

import numpy as np
import pytest
from scipy.spatial.distance import pdist

import groupplan as gp

PROBLEMS = pathlib.Path(__file__).resolve().parent.parent / "problems"


def squeeze_mission(T=5.0, K=40):
    """16 robots (a 4 x 4 grid, spacing 0.5) squeezed close to the separation 0.15 at the end: the
    final vertical spread 0.03 puts the rows 0.5 sqrt(0.03 / 0.3125) = 0.155 apart."""
    xs = np.arange(4) * 0.5
    q = np.array([[x, y] for x in xs for y in xs])
    return gp.Mission(q, gp.Target(mu=[6.0, 0.75], Sigma=[[0.12, 0.0], [0.0, 0.03]]), T,
                      gp.Workspace(bounds=[[-2, 10], [-3, 4]]), constraints=gp.Constraints(separation=0.15),
                      solver=gp.SolverOptions(intervals=K))


@pytest.fixture(scope="module")
def squeeze():
    mission = squeeze_mission()
    return mission, gp.plan(mission)


@pytest.mark.xdist_group("squeeze")  # the tests of the squeeze plan share a worker: it is made once
def test_default_control_period_divides_the_knot_spacing(squeeze):
    """Knots 0.125 s apart: the default period is the largest <= 0.01 s that divides it,
    0.125 / 13; the robots' held velocities then change only at knots and the run realises the
    plan exactly: energy ratio 1 to 1e-9, the closest pair is the plan's certified minimum."""
    mission, plan = squeeze
    run = gp.track(mission, plan)
    assert run.simulation.control_period == pytest.approx(0.125 / 13, rel=1e-12)
    assert run.exact and run.passed
    assert abs(run.energy_ratio - 1) <= 1e-9
    certified = plan.margins["separation (every pair, every t)"]["min"] + 0.15
    assert run.closest_pair >= certified - 1e-9


@pytest.mark.xdist_group("squeeze")  # the tests of the squeeze plan share a worker: it is made once
def test_a_forced_period_is_checked_not_trusted(squeeze):
    """A forced period of 0.01 s does not divide the knot spacing: the run is not exact, and what
    it promises is measured rather than assumed. The separation monitor (every integration step)
    is never more optimistic than an independent recomputation at the recorded control instants."""
    mission, plan = squeeze
    run = gp.track(mission, plan, control_period=0.01)
    assert not run.exact
    recorded = min(pdist(q).min() for q in run.simulation.positions) - 0.15
    sep = next(p for p in run.promises if p.name == "separation")
    assert sep.worst <= recorded + 1e-12
    # this plan's closest pair is at t = T (0.15492, exact per interval), where the feedback has
    # pulled the robots onto the target: kept, and the run's pair within 1e-6 m of the plan's
    # (measured 2e-9; the mid-period velocity changes move the robots by O(|dv| Tc) in between)
    closest = plan.closest_pair()
    assert closest["t"] == pytest.approx(plan.T) and sep.kept and sep.count == 0
    assert run.closest_pair == pytest.approx(closest["distance"], abs=1e-6)
    # (a period of 0.1875 s, 1.5 knot spacings, broke the separation and the target here: its run
    # ended at 5.0625 s, driven past the plan; such periods are refused now, and periods that do
    # divide T, up to 1 s, keep every promise on this mission)


@pytest.mark.xdist_group("squeeze")  # the tests of the squeeze plan share a worker: it is made once
def test_a_control_period_that_does_not_divide_the_horizon_is_refused(squeeze):
    """T = 5 s: 1.9 s periods would end the run at 5.7 s, the robots driven on past the plan (a
    free-space mission's run reported 'every promise kept' 6.75 m from its target, having flown
    1.9 T); the period must divide T, and the message names a divisor near it."""
    mission, plan = squeeze
    for bad, end, use in ((1.9, "5.7", "1.66666667"), (0.3, "5.1", "0.294117647")):
        with pytest.raises(gp.InputError, match=rf"control_period = {bad:g} s must divide the plan's horizon T = 5 s "
                                                rf"\(the run would end at {end} s\): use {use} s") as err:
            gp.track(mission, plan, control_period=bad)
        assert err.value.key == "control_period"
    assert gp.track(mission, plan, control_period=5.0 / 3).simulation.control_period == pytest.approx(5.0 / 3)


def test_the_target_tolerance_is_relative_to_the_group_not_to_the_workspace_or_the_travel():
    """The target tolerance (1e-3) was relative to the workspace's size: in a 200 km box a group
    that travels 8 m met its target 200 m away; then to the mission's scale with its travel in
    it: a 30 km mission (3 x 3 grid, spacing 3 m) met its target 17 m away, seven group widths
    off. It is relative to the group's own size now (its start's and target's spread, as W2
    distances from a point, and the robot radius)."""
    q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.4]])
    mission = gp.Mission(q, gp.Target(mu=[8.0, 0.5], Sigma=[[0.2, 0.0], [0.0, 0.2]]), 2.0,
                         gp.Workspace(bounds=[[-1e5, 1e5], [-1e5, 1e5]]))
    spread0 = np.sqrt(np.trace(np.cov(q.T, bias=True)))  # W2 distance of the start's spread from a point
    assert spread0 > np.sqrt(0.4) and gp.tracking.mission_scale(mission) == pytest.approx(spread0, rel=1e-12)
    error, detail = gp.tracking.state_error(mission, mission.target, np.array([9.0, 0.5]), 0.2 * np.eye(2), q)
    assert error == pytest.approx(1.0 / spread0, rel=1e-9) and error > gp.tracking.TARGET_TOLERANCE
    assert "W2 distance 1 m" in detail
    grid = np.array([[3.0 * i, 3.0 * j] for i in range(3) for j in range(3)])
    far = gp.Mission(grid, gp.Target(mu=[30020.0, 3.0], Sigma=6.0 * np.eye(2)), 2000.0,
                     gp.Workspace(bounds=[[-10.0, 30040.0], [-200.0, 200.0]]), robot_radius=0.05)
    error, _ = gp.tracking.state_error(far, far.target, np.array([30003.0, 3.0]), 6.0 * np.eye(2), grid)
    assert error == pytest.approx(17.0 / np.sqrt(12.0), rel=1e-9)  # the target's spread sqrt(tr 6 I) is the scale


@pytest.fixture(scope="module")
def tunnel():
    mission = gp.load_problem(PROBLEMS / "paper_tunnel.toml")
    return mission, gp.plan(mission)


@pytest.fixture(scope="module")
def tunnel_run(tunnel):
    """The shipped tunnel plan tracked as planned (no faults, the default period), made once for
    the tests that read that run."""
    mission, plan = tunnel
    return gp.track(mission, plan)


def test_a_wall_across_the_tunnel_breaks_the_free_space_promise(tunnel):
    """The same plan tracked in a workspace with a wall across the tunnel: the run reports the
    robots that entered the wall, the worst penetration and when, and fails."""
    mission, plan = tunnel
    data = mission.to_dict()
    data["workspace"]["polygons"] = [[[12.3, -2.5], [12.6, -2.5], [12.6, 2.5], [12.3, 2.5]]]
    walled = gp.problem_from_dict(data)
    run = gp.track(walled, plan)
    free = next(p for p in run.promises if p.name == "free space")
    assert not run.passed and not free.kept
    inside = [i for i in range(mission.n_robots)
              if (walled.workspace.polygons[0].distance(run.simulation.positions[:, i]) < 0).any()]
    assert free.count >= len(inside) >= 1  # every step is checked, the recorded instants are a subset
    assert free.worst < 0 and 1.0 < free.t < 2.0
    assert f"{free.count} robots ever outside the free space" in free.line()


def test_faults_that_break_promises_are_failures(tunnel):
    """30 % stuck robots: the others cannot keep the formation affine, so the containment
    invariant breaks, and the run says how many robots left the set, by how much and when."""
    mission, plan = tunnel
    run = gp.track(mission, plan, faults=gp.Faults(stuck=(0, 3, 6)))
    assert not run.passed
    names = {p.name for p in run.broken}
    assert names & {"containment", "target", "free space"}
    for p in run.broken:
        assert np.isfinite(p.worst) and p.worst < p.limit


def test_a_safe_faulty_run_passes(tunnel):
    """The group starts 7 cm off its plan (a fault): every robot still applies one affine law, the
    formation keeps its shape (separation and containment as planned), the feedback brings it back
    (K = 2: e^{-4} of the offset left at T), and it stays clear of the walls: the run passes."""
    mission, plan = tunnel
    run = gp.track(mission, plan, faults=gp.Faults(initial_offset=(0.05, 0.05)))
    assert run.passed, [p.line() for p in run.broken]
    assert not run.exact and run.tracking_error >= 0.05 - 1e-9  # the fault acts: g starts 0.05 off


@pytest.mark.xdist_group("tunnel_run")  # the tests of the tunnel's nominal run share a worker: it is made once
def test_promises_are_booleans_in_json(tunnel_run):
    """The target promise's kept was a numpy bool and the command line's JSON wrote it as 1.0; its
    detail said "missed the target" when the target was reached."""
    import json

    run = tunnel_run
    target = json.loads(json.dumps(run.summary(), default=float))["promises"]["target"]
    assert target["kept"] is True and target["detail"].startswith("reached the target")


def test_lost_robots_are_a_broken_promise(tunnel):
    mission, plan = tunnel
    run = gp.track(mission, plan, faults=gp.Faults(dropouts=((1.0, (2, 5)),)))
    robots = next(p for p in run.promises if p.name == "robots")
    assert not robots.kept and robots.count == 2 and "[2, 5]" in robots.detail


def test_track_refuses_what_it_cannot_track(tunnel):
    mission, plan = tunnel
    failed = gp.plan(mission.replace(solver=mission.solver.replace(max_iter=2)), raise_on_failure=False)
    with pytest.raises(gp.InputError, match="status 'iteration_limit'"):
        gp.track(mission, failed)
    with pytest.raises(gp.InputError, match="plan must be a groupplan.Plan"):
        gp.track(mission, None)
    # a delay as long as the run: no broadcast arrives; it was a SimulationError blaming the noise
    with pytest.raises(gp.InputError, match="faults.delay: 300 control periods is the whole run"):
        gp.track(mission, plan, faults=gp.Faults(delay=300))
    # a plan for another horizon reached its target at its own T and the run kept every promise
    with pytest.raises(gp.InputError, match="plan reaches its target at t = 2; the mission's horizon is T = 3"):
        gp.track(mission.replace(T=3.0), plan)


def test_a_delayed_broadcast_is_predicted_to_the_robots_time(tunnel):
    """Robots that hold the plan and a clock predict a 5-period-old g to their own time and
    evaluate the plan's command there: the feed-forward is current and only the measurement is
    late. Applied as received instead, the command keeps the old velocity for 5 periods after
    each change of the plan's (piecewise-constant) velocity: the paper tunnel then misses its
    target (1.48 % of the group's size against a tolerance of 1 %; 0.89 % with 3 periods);
    predicted, it lands 30x closer. Both runs are the same except for Faults.predict."""
    mission, plan = tunnel
    late = gp.track(mission, plan, faults=gp.Faults(delay=5, predict=False), snapshots=0)
    predicted = gp.track(mission, plan, faults=gp.Faults(delay=5), snapshots=0)
    assert "target" in [p.name for p in late.broken]
    assert "target" not in [p.name for p in predicted.broken]
    assert predicted.target_error < 0.05 * late.target_error
    assert gp.Faults(delay=3).predict and gp.Faults.from_dict(gp.Faults(delay=3, predict=False).to_dict()).predict is False
    with pytest.raises(gp.InputError, match="faults.predict"):
        gp.track(mission, plan, faults=gp.Faults(delay=3, predict="yes"), snapshots=0)


@pytest.mark.xdist_group("zigzag")  # with test_planner's test of its plan: one worker, the plan made once
def test_a_run_under_the_eigenvalue_floor_breaks_its_promise():
    """constraints.min_eigenvalue was a plan constraint only: a tracked run never measured it
    (a run at lambda_min 0.06 against 0.2 reported 'every promise kept'). The zig-zag plan keeps
    lambda_min >= 0.2; judged against 0.25 its run must break the 'degeneracy' promise, and the
    monitor (every integration step) is never more optimistic than lambda_min recomputed from the
    recorded robots at the control instants."""
    import test_planner

    mission, plan = test_planner._zigzag_plan()
    run = gp.track(mission, plan, control_period=0.05)  # divides the knot spacing 0.75 s
    flat = next(p for p in run.promises if p.name == "degeneracy")
    assert run.passed and flat.kept and flat.worst >= -1e-6 * 0.2
    stricter = mission.replace(constraints={**mission.constraints.to_dict(), "min_eigenvalue": 0.25})
    run = gp.track(stricter, plan, control_period=0.05)
    flat = next(p for p in run.promises if p.name == "degeneracy")
    lam = min(np.linalg.eigvalsh(np.cov(q.T, bias=True))[0] for q in run.simulation.positions)
    assert not flat.kept and not run.passed and flat.count > 0
    assert flat.worst <= lam - 0.25 + 1e-12 and lam < 0.2 + 1e-4


def _offset_mission(offset):
    """Five robots past a disc, every coordinate moved by ``offset`` along x (UTM-sized numbers)."""
    q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.4]]) + [offset, 0.0]
    box = [[offset - 2.0, offset + 10.0], [-4.0, 5.0]]
    return gp.Mission(q, gp.Target(mu=[offset + 8.0, 0.5], Sigma=[[0.2, 0.0], [0.0, 0.2]]), 2.0,
                      gp.Workspace(bounds=box, discs=[gp.Disc([offset + 4.0, 3.5], 0.8)]), robot_radius=0.05,
                      constraints=gp.Constraints(separation=0.2), solver=gp.SolverOptions(intervals=20))


def test_a_mission_far_from_the_origin_keeps_its_promises():
    """The same mission at x = 0 and x = 1e6 (a UTM easting): at 1e6 its run was 'broken', the
    group 5e-9 outside its own ellipse against a tolerance of 1e-9 (the rounding of coordinates
    of that size, not a fault); the tolerances now include that rounding. The plan is the same
    (energy to 1e-9: the offset costs about 10 digits of the positions' 16)."""
    near = _offset_mission(0.0)
    far = _offset_mission(1e6)
    a, b = gp.plan(near), gp.plan(far)
    assert b.energy == pytest.approx(a.energy, rel=1e-9)
    run = gp.track(far, b)
    assert run.passed, [p.line() for p in run.broken]


def test_a_file_step_that_does_not_divide_the_default_period_names_the_key(tunnel):
    """``[tracking] dt = 0.5`` without a control period: the default period is 0.01 s, and the
    message was "control_period / dt must be a whole number; got 0.009999999999999986 / 0.5",
    naming no key. It names tracking.dt, the period it met and why that period."""
    mission, plan = tunnel
    odd = mission.replace(tracking={"dt": 0.03})
    with pytest.raises(gp.InputError, match=r"tracking\.dt = 0\.03 s must divide the control period, 0\.01 s here") as err:
        gp.track(odd, plan)
    assert err.value.key == "tracking.dt"


def test_a_plan_with_knots_off_one_grid_is_refused_at_the_default_period(tunnel):
    """The planner's knots are uniform; a plan whose interior knots are moved by +-0.013 s (the
    same path, every plan check passes) has no period <= 0.01 s that puts every knot on a control
    instant: at the default period its run was silently inexact (no energy promise, and the
    velocity held across a knot). It is refused now, naming the knots; a control period given
    explicitly still tracks it (inexactly, and said so: exact=False)."""
    mission, plan = tunnel
    moved = copy.copy(plan)
    moved.times = plan.times.copy()
    moved.times[1:-1] += 0.013 * np.where(np.arange(1, plan.K) % 2, 1.0, -1.0)
    with pytest.raises(gp.InputError, match=r"knots are not on one grid .* give control_period"):
        gp.track(mission, moved)
    run = gp.track(mission, moved, control_period=0.01, snapshots=0)
    assert not run.exact and "energy" not in [p.name for p in run.promises]


@pytest.mark.xdist_group("tunnel_run")  # the tests of the tunnel's nominal run share a worker: it is made once
def test_a_corner_cut_between_two_steps_breaks_the_free_space_promise(tunnel, tunnel_run):
    """paper_tunnel's knots 24-26 moved by (0.401, 0.166): at every integration step each robot is
    in the free space, but robot 9 cuts the tunnel's corner by ~1 mm between two steps (the
    plan's exact segment test, plan_free_space, sees it: 0.0139 of interval 25 outside). The run
    said 'kept'. Between two steps a robot moves straight (the velocity hold), so the monitor
    tests that segment exactly for the robots whose two clearances do not rule a cut out (by
    1-Lipschitz continuity, (c0 + c1 - |step|) / 2 bounds it below): broken now, robot 9 named.
    The shipped plan's run keeps the promise."""
    import importlib

    from groupplan.planner import exact_energy

    check_free_space = importlib.import_module("groupplan.verify").check_free_space
    mission, plan = tunnel
    bent = copy.copy(plan)
    bent.mu = plan.mu.copy()
    bent.mu[24:27] += [0.401, 0.166]
    bent.energy = exact_energy(bent.times, bent.mu, bent.Phi, bent.Sigma0, bent.n_robots)
    assert not check_free_space(mission, bent).passed
    run = gp.track(mission, bent, snapshots=0)
    free = next(p for p in run.promises if p.name == "free space")
    assert not free.kept and free.count >= 1 and "robot 9" in free.detail
    assert free.worst < 0 and 1.25 - 0.02 <= free.t <= 1.25 + 0.03
    assert next(p for p in tunnel_run.promises if p.name == "free space").kept


def test_a_delay_too_long_to_extrapolate_names_the_delay_not_the_noise(tunnel):
    """With an 8-period delay applied as received (predict=False, no noise) the broadcast
    extrapolated over 0.08 s leaves G at t = 1.2: the message blamed faults.broadcast_noise, which
    was not set; it names the lag and the delay now."""
    mission, plan = tunnel
    with pytest.raises(gp.SimulationError, match=r"extrapolated over 0.08 s .* reduce faults.delay"):
        gp.track(mission, plan, faults=gp.Faults(delay=8, predict=False), snapshots=0)
