"""Closed-loop missions under faults: detection of stuck and lost robots, stuck robots as
obstacles, the infeasible re-plan path, and one seeded run per fault model."""

import math
import subprocess
import sys

import numpy as np
import pytest

import groupplan as gp


@pytest.fixture(scope="module")
def tunnel():
    return gp.missions.load("paper_tunnel")


def kinds(result):
    return [(i, kind) for _, i, kind in result.detections]


def test_nothing_is_detected_without_faults_and_the_rest_of_the_plan_is_reproduced(tunnel):
    """Re-planning every 0.25 s from an unperturbed state, keeping the earlier plan's cell
    schedule, gives back the rest of the same plan (Bellman): energy 1 to 1e-9 of the plan."""
    result = gp.execute(tunnel, replan_every=0.25, deadline=math.inf)
    assert result.passed and not result.detections and len(result.replans) == 8
    assert result.energy / result.nominal_energy == pytest.approx(1.0, abs=1e-9)


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_no_false_detection_under_noise_and_delay(tunnel):
    """Broadcast noise 0.02 and a 3-period delay make the robots' velocities differ from what the
    node expects, but not by the detection threshold: nobody is declared stuck or lost."""
    for seed in range(3):
        result = gp.execute(tunnel, replan_every=0.25, buffer=0.03,
                            faults=gp.Faults(broadcast_noise=0.02, delay=3, seed=seed), deadline=math.inf)
        assert result.detections == []


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_a_robot_stuck_from_the_start_is_declared_after_the_set_number_of_periods(tunnel):
    for periods in (1, 3):
        result = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(stuck=(9,)),
                            detection=gp.Detection(periods=periods), deadline=math.inf)
        assert kinds(result) == [(9, "stuck")]
        assert result.detections[0][0] == pytest.approx(periods * 0.01, abs=1e-9)


def test_a_robot_stuck_mid_run_is_declared_after_it_stops_and_avoided(tunnel):
    """Robot 4 (the formation's outermost, at (9, 6)) stops at t = 0.3 s: declared stuck at
    t = 0.31 s (one period of mismatch), it becomes a disc obstacle, the others re-plan around
    it and reach the target, never closer to it than the separation. (No wall-clock deadline: on a
    loaded machine a re-plan around the new obstacle can miss 0.25 s, the old plan stays in force
    and the run holds; that path has its own tests.)"""
    result = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(stuck=(4,), stuck_at=0.3), deadline=math.inf)
    t, robot, kind = result.detections[0]
    assert (robot, kind) == (4, "stuck") and t == pytest.approx(0.31, abs=1e-9)
    assert any(r["reason"] == "detection" for r in result.replans)
    assert result.target_error <= 1e-3
    assert result.closest_pair >= tunnel.constraints.separation - 1e-6  # the stuck robot included
    # it is still where it stopped: on the nominal plan at the first period >= 0.3 s (the
    # unperturbed tracking error is below 1e-6 m), metres away from its planned end
    plan = gp.plan(tunnel)
    at_stop, at_end = plan.robot_positions([0.3, plan.T])[:, 4]
    assert np.linalg.norm(result.q_final[4] - at_stop) <= 1e-3
    assert np.linalg.norm(result.q_final[4] - at_end) >= 1.0
    names = {p.name for p in result.broken}
    assert names == {"robots"}  # only the declared fault


def test_a_lost_robot_is_declared_at_once_and_the_rest_reach_the_target(tunnel):
    result = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(dropouts=((0.6, (2, 5, 7)),)), deadline=math.inf)
    assert kinds(result) == [(2, "lost"), (5, "lost"), (7, "lost")]
    assert all(abs(t - 0.6) < 1e-9 for t, _, _ in result.detections)
    assert result.counted.sum() == 7 and result.target_error <= 1e-3
    robots = next(p for p in result.promises if p.name == "robots")
    assert not robots.kept and "3 robots lost" in robots.detail


def test_a_stuck_robot_inside_the_formation_makes_the_re_plan_infeasible_and_the_group_is_held(tunnel, tmp_path):
    """Robot 0 (5, 5) sits inside the formation: no line separates the others' hull from it, so the
    re-planned mission is infeasible; the group is held where it is (it stops) instead of
    pretending, and the run fails naming the constraint. The command line exits 1."""
    result = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(stuck=(0,), stuck_at=0.3), deadline=math.inf)
    assert result.held and "obstacles constraint" in result.hold_reason and "stuck robot 0" in result.hold_reason
    assert not result.passed and result.min_clearance > 0
    res = subprocess.run([sys.executable, "-m", "groupplan", "track", gp.missions.path("paper_tunnel"), "--replan",
                          "0.25", "--stuck", "0.1", "--stuck-at", "0.3", "--out", tmp_path], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 1
    assert "robot 0 declared stuck" in res.stderr and "re-plan at t = 0.35" in res.stderr.splitlines()[-1]


@pytest.mark.slow
def test_the_group_pauses_from_a_stuck_declaration_until_a_re_plan_avoids_it():
    """s_bend's thin formation flies at up to about 3 m/s with 0.35 m between robots; seven robots
    stop dead at t = 0.698 s and the next knot is 0.8 s. Following the old plan until then drove
    robot 27 to within 0.051 m of stuck robot 28. Paused at the declaration (t = 0.71 s, one period
    of mismatch), the separation is kept; declared after 3 periods (t = 0.73 s) the pair loses what
    the robots flew meanwhile (0.336 m). The re-plan, infeasible (stuck robot 16 inside the hull),
    is refused by the start check in milliseconds instead of seconds of IPOPT."""
    mission = gp.missions.load("s_bend")
    faults = gp.Faults(stuck=(16, 21, 28, 29, 31, 34, 35), stuck_at=0.6981112645761138)
    result = gp.execute(mission, replan_every=1.0, buffer=0.05, faults=faults, deadline=math.inf)
    assert {i for _, i, _ in result.detections} == set(faults.stuck)
    assert all(abs(t - 0.71) < 1e-9 for t, _, _ in result.detections)
    assert result.held and "stuck robot 16 meets the robots' convex hull" in result.hold_reason
    assert result.replans[-1]["seconds"] < 0.5
    assert result.closest_pair >= mission.constraints.separation and result.min_clearance > 0
    # 3 periods of 0.01 s at the closing speed: the pair loses at most ~0.015 m of its 0.35 m
    slow = gp.execute(mission, replan_every=1.0, buffer=0.05, faults=faults, detection=gp.Detection(periods=3),
                      deadline=math.inf)
    assert all(abs(t - 0.73) < 1e-9 for t, _, _ in slow.detections) and slow.held
    assert 0.33 < slow.closest_pair < mission.constraints.separation


def test_a_scheduled_re_plan_that_fails_leaves_the_old_plan_in_force(tunnel, monkeypatch):
    """Every re-plan after the first plan fails (the solver made to raise). Without a detection
    nothing new is in the old plan's way, so it stays in force: the run is the nominal plan tracked
    (energy ratio 1 to 1e-9, every promise kept). After a detection the old plan would fly the
    group into the stuck robot: the group is held and the run fails, naming the failure."""
    solve = gp.GroupOCP.solve
    calls = []

    def failing(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            return solve(self, *args, **kwargs)
        raise gp.InfeasibleProblemError("the corridor constraint (made to fail by the test)")

    monkeypatch.setattr(gp.GroupOCP, "solve", failing)
    result = gp.execute(tunnel, replan_every=0.25, deadline=math.inf)
    assert [r["status"] for r in result.replans[1:]] == ["infeasible"] * 7  # at 0.25, 0.5, ..., 1.75 s
    assert not any(r["used"] for r in result.replans[1:])
    assert result.passed and not result.held
    assert result.energy / result.nominal_energy == pytest.approx(1.0, abs=1e-9)
    calls.clear()
    stuck = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(stuck=(4,), stuck_at=0.3), deadline=math.inf)
    assert stuck.held and "made to fail by the test" in stuck.hold_reason and not stuck.passed


@pytest.mark.slow
@pytest.mark.parametrize("faults, seed", [
    pytest.param({"stuck": 0.2}, 1, id="stuck"),
    pytest.param({"lost": 0.3}, 0, id="lost"),
    pytest.param({"noise": 0.02, "delay": 3}, 0, id="noise-delay"),
    pytest.param({"stuck": 0.2, "lost": 0.3, "noise": 0.02, "delay": 3}, 7, id="all-three"),
])
def test_one_seeded_run_per_fault_model_is_safe_and_on_target(faults, seed):
    """A seeded run of each fault model of the campaign (paper_tunnel, re-planning every 0.25 s
    with 0.03 m of extra separation and the campaign's estimator; re-plans never late, so the run
    is the same on any machine): every counted robot in the free space at every step, the
    separation kept (stuck robots included), the counted group on target. The seeds are ones whose
    stuck robots are on the formation's edge (one inside it cannot be avoided, see above):
    `groupplan bench faults` reports how often that happens (README)."""
    from groupplan.bench import BUFFER, ESTIMATOR_GAIN, REPLAN_EVERY

    row = gp.campaign.execute(gp.campaign.Run("paper_tunnel", seed=seed, faults=faults, replan=REPLAN_EVERY["paper_tunnel"],
                                              buffer=BUFFER["paper_tunnel"], estimator_gain=ESTIMATOR_GAIN,
                                              deadline=math.inf))
    assert row["safe"] and row["reached"], row


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_a_broadcast_that_noise_takes_outside_g_is_ignored_not_a_crash(tunnel):
    """At the tunnel the variance falls to about 0.03 m^2; broadcast noise 0.3 makes it negative in
    many periods. Such a broadcast is no group state (eq. 34 needs sigma > 0): the robots keep the
    last one they could use, the count is reported, and the run is judged by its promises (here it
    breaks them) instead of raising an input error mid-run."""
    result = gp.execute(tunnel, replan_every=0.25, faults=gp.Faults(broadcast_noise=0.3, seed=1), deadline=math.inf)
    assert result.rejected_broadcasts > 0
    assert result.summary_row()["rejected_broadcasts"] == result.rejected_broadcasts
    clean = gp.execute(tunnel, replan_every=0.25, deadline=math.inf)
    assert clean.rejected_broadcasts == 0


def test_execute_validates_its_arguments(tunnel):
    with pytest.raises(gp.InputError, match="replan_every must be > 0"):
        gp.execute(tunnel, replan_every=-1.0)
    # 1e-9 s was rounded to one knot (0.05 s) and reported as "every 1e-09 s"; 100 s (T = 2)
    # meant no re-plan at all, silently
    for bad in (1e-9, 0.07, 100.0):
        with pytest.raises(gp.InputError, match=r"replan_every must be a whole number of the plan's knot spacing "
                                                r"0\.05 s, from 0\.05 s to T = 2 s"):
            gp.execute(tunnel, replan_every=bad)
    with pytest.raises(gp.InputError, match="Detection.periods"):
        gp.Detection(periods=0)
    # 250 periods of 0.01 s (2.5 s) outlast the 2 s run: no robot could ever be declared, and the
    # run was executed as if detection were on
    with pytest.raises(gp.InputError, match=r"detection.periods = 250 control periods of 0\.01 s \(2\.5 s\) outlast "
                                            r"the run \(T = 2 s\)") as err:
        gp.execute(tunnel, replan_every=0.5, detection=gp.Detection(periods=250))
    assert err.value.key == "detection.periods"
    for bad in (0.0, -0.5, 1.5, float("nan"), "0.1", True):
        with pytest.raises(gp.InputError, match="Estimator.gain"):
            gp.Estimator(bad)
    with pytest.raises(gp.InputError, match="estimator must be a groupplan.Estimator; got float"):
        gp.execute(tunnel, estimator=0.2)
    # the tunnel's robots start 1.0 apart (radius 0.1): a 1.0 m buffer plans them with a 0.6 m
    # radius. That was reported as the mission's own fault ("robots ... overlap ... less than 2
    # robot_radius"), naming nothing the user set
    with pytest.raises(gp.InputError, match=r"buffer = 1 m .* makes the mission invalid: .*overlap") as err:
        gp.execute(tunnel, replan_every=0.5, buffer=1.0)
    assert err.value.key == "buffer"


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_when_no_robot_is_left_the_run_is_held_and_fails_naming_it_not_a_crash(tunnel, tmp_path):
    """Every robot lost at t = 0.5 s, or every robot stuck: there is no group left to measure or
    re-plan (the moments of no robots are undefined). The run holds, fails naming why, and the
    command line exits 1 with one line."""
    for faults in (gp.Faults(dropouts=((0.5, tuple(range(10))),)), gp.Faults(stuck=tuple(range(10)), stuck_at=0.5)):
        result = gp.execute(tunnel, replan_every=0.25, faults=faults, deadline=math.inf)
        assert result.held and "no robots left" in result.hold_reason and not result.passed
        assert {p.name for p in result.broken} >= {"robots", "target"}
    res = subprocess.run([sys.executable, "-m", "groupplan", "track", gp.missions.path("paper_tunnel"), "--replan",
                          "0.25", "--dropout", "0.5:0.96", "--out", tmp_path], capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and "no robots left" in res.stderr.splitlines()[-1] and "Traceback" not in res.stderr


def test_a_control_period_that_does_not_divide_the_knot_spacing_is_refused(tunnel):
    """paper_tunnel's knots are 0.05 s apart: re-plans start on knots, so the control period must
    divide that spacing (0.03 s would end the run at 2.01 s; 0.2 s has no period per knot)."""
    for bad in (0.03, 0.2):
        with pytest.raises(gp.InputError, match=r"control_period = .* must divide the knot spacing 0\.05"):
            gp.execute(tunnel, control_period=bad)
    assert gp.execute(tunnel, control_period=0.025, deadline=math.inf).passed


def test_execute_keeps_the_speed_limit_and_says_when_it_breaks(tunnel):
    """A limit 0.1 % above the plan's fastest robot does not change the plan, and the nominal run
    keeps it; broadcast noise 0.05 adds feedback of order K_mu x 0.05 m/s, which breaks it."""
    plan = gp.plan(tunnel)
    fastest = float(np.linalg.norm(plan.robot_velocities(plan.times[:-1]), axis=-1).max())
    limited = tunnel.replace(constraints=tunnel.constraints.replace(max_speed=1.001 * fastest))
    nominal = gp.execute(limited, deadline=math.inf)
    assert nominal.passed and "speed" in {p.name for p in nominal.promises}
    noisy = gp.execute(limited, faults=gp.Faults(broadcast_noise=0.05, seed=0), deadline=math.inf)
    speed = next(p for p in noisy.promises if p.name == "speed")
    assert not speed.kept and speed.worst < 0


@pytest.mark.slow  # plans and tracks (or runs the command line twice): a few seconds
def test_a_missed_waypoint_breaks_the_run_although_the_target_is_reached():
    """gather_spread's gate is a waypoint on G at t = 6 s. The plan flies through the shipped gate;
    judged against a mission whose gate is 1 m to the side, both track and execute reach the
    target and must fail on the waypoint (the plan does not pass the moved gate)."""
    mission = gp.missions.load("gather_spread")
    plan = gp.plan(mission)
    (w,) = mission.waypoints
    moved = mission.replace(waypoints=[gp.Waypoint(w.t, mu=w.mu + [0.0, 1.0], Sigma=w.Sigma, name=w.name)])
    run = gp.track(moved, plan)
    names = {p.name for p in run.broken}
    assert names == {"waypoints"}, run.broken
    kept = gp.track(mission, plan)
    assert kept.passed and next(p for p in kept.promises if p.name == "waypoints").worst >= -1e-3


@pytest.mark.slow  # s_bend with a re-plan around the stuck robot: about 5 s
def test_a_stuck_robot_is_avoided_by_the_separation_not_only_by_its_radius():
    """s_bend: radius 0.05 m, separation 0.35 m. The run's separation promise counts the stuck
    robots, so the disc a stuck robot becomes must keep a robot planned clear of it (centre at
    least disc radius + robot radius away) at the separation: radius >= 0.35 - 0.05 = 0.30 m, not
    the robot's radius plus the 0.05 m margin (0.10 m, which allowed 0.15 m). Robot 0 is a corner
    of the 12 x 3 grid, stuck at t = 1 s; the others re-plan around it (no wall-clock deadline:
    the re-plan around the larger disc takes 1-2 s here, which would miss a 1 s deadline on a
    loaded machine and leave the group paused, a different test)."""
    mission = gp.missions.load("s_bend")
    result = gp.execute(mission, replan_every=1.0, faults=gp.Faults(stuck=(0,), stuck_at=1.0), deadline=math.inf)
    ((centre, radius, robot),) = result.obstacles
    sep, r = mission.constraints.separation, mission.robot_radius
    assert robot == 0 and radius + r >= sep - 1e-9
    assert result.closest_pair >= sep - mission.workspace.tolerance, result
    assert {p.name for p in result.broken} == {"robots"}  # only the declared fault


@pytest.mark.slow  # plans and executes gather_spread twice: a few seconds
def test_an_executed_run_is_judged_at_its_waypoints():
    """gather_spread's gate (t = 6 s): reached by the nominal run (kept, to the target tolerance);
    with every robot lost at t = 1 s there is no group to pass it, and the waypoint promise breaks
    (a group state of no robots is not a pass)."""
    mission = gp.missions.load("gather_spread")
    nominal = gp.execute(mission, deadline=math.inf)
    gate = next(p for p in nominal.promises if p.name == "waypoints")
    # the gate's W2 distance, relative to the mission's scale (15.3 m): measured 1.6e-8 m, 1.0e-9
    assert nominal.passed and gate.kept and gate.worst >= -1e-8
    gone = gp.execute(mission, faults=gp.Faults(dropouts=((1.0, tuple(range(mission.n_robots))),)))
    gate = next(p for p in gone.promises if p.name == "waypoints")
    assert not gate.kept and "no group state" in gate.detail and gone.held


@pytest.mark.slow
def test_noise_and_delay_keep_obstacle_field_in_free_space():
    """The campaign's noise + delay model on obstacle_field (seed 0, re-planning every 0.5 s with
    0.05 m of buffer, re-plans never late): every robot stays in the free space and the group
    reaches its target. Before, the robots left it by 6 cm: the delayed command kept the old
    velocity past the plan's turns around the obstacles (now predicted to the robots' time), and
    every re-plan dropped the buffer's 2.5 cm from the walls and obstacles (now kept, as much of it
    as the robots have at the re-plan)."""
    row = gp.campaign.execute(gp.campaign.Run("obstacle_field", seed=0, faults={"noise": 0.02, "delay": 3},
                                              replan=0.5, buffer=0.05, deadline=math.inf))
    assert row["safe"] and row["reached"], row
    assert row["min_clearance"] > 0.01


def _buffered_tunnel_run(tunnel, buffer=0.03):
    """A run of the tunnel as execute starts it with ``buffer`` (first plan made, no period run),
    re-planning every 25 knots."""
    from groupplan.execution import Detection, _Run, _buffered
    from groupplan.planner import plan as plan_mission

    planned = _buffered(tunnel, buffer)
    run = _Run(planned, plan_mission(planned), gp.Faults(), 0.01, gp.Gains(2.0, 2.0, abstraction=tunnel.abstraction),
               Detection(), 25, math.inf)
    run.true_radius, run.buffer = tunnel.robot_radius, buffer
    run.q = run.q.copy()
    return run


def test_a_re_plan_of_robots_closer_than_the_buffer_is_a_valid_mission(tunnel):
    """A re-plan asks for as much of the buffer as the robots have. When the closest pair has less
    than the buffered separation, the re-plan's separation drops towards the mission's own, and
    the buffered robot radius must drop with it (a mission refuses a separation below two radii):
    the paper tunnel's separation is exactly two radii, so its re-plans failed with 'must be >= 2
    robot_radius' whenever noise had brought two robots within separation + buffer."""
    run = _buffered_tunnel_run(tunnel)
    run.q[1] = run.q[0] + [0.21, 0.0]  # closer than 0.23 (separation + buffer), farther than 0.2
    rest = run._remaining(0.0)
    # the pair's distance less the slack a re-plan leaves (execution.BUFFER_SLACK of the buffer)
    from groupplan.execution import BUFFER_SLACK

    assert rest.constraints.separation == pytest.approx(0.21 - BUFFER_SLACK * 0.03, abs=1e-8)
    assert 2 * rest.robot_radius <= rest.constraints.separation
    assert rest.robot_radius >= tunnel.robot_radius


@pytest.mark.slow  # the buffered obstacle_field plan and seven re-plans: about 30 s
def test_obstacle_field_under_noise_and_delay_re_plans_and_stays_in_free_space():
    """The campaign's noise + delay run of obstacle_field, seed 19 (re-plans never late), with the
    campaign's estimator. Two faults found there, each with its own test below or here:

    * a re-plan asked for all of the buffered separation the robots had (a 1e-9 m hair below the
      measured closest pair): the pair starts on its bound, and when it is approaching, the rows
      between the first two knots cannot stop the dip: "after 8 rounds a pair still comes 3.06e-06
      closer than 0.248732", three of seven re-plans refused. Now a re-plan leaves
      ``execution.BUFFER_SLACK`` of the buffer as room;
    * broadcast noise of 0.02 moved robots up to 4.4 cm from the plan, more than the 2.5 cm
      clearance buffer (a robot 1.1 mm outside the free space at t = 1.23). The robots' estimator
      (gain 0.05) averages it."""
    row_run = gp.campaign.Run("obstacle_field", seed=19, faults={"noise": 0.02, "delay": 3}, replan=0.5,
                              buffer=0.05, deadline=math.inf)
    from groupplan.campaign import _document, _faults
    from groupplan.problem import problem_from_dict

    mission = problem_from_dict(_document(row_run), source="seed 19")
    faults = _faults(row_run, mission, np.random.default_rng(19))
    result = gp.execute(mission, replan_every=0.5, faults=faults, buffer=0.05, deadline=math.inf,
                        estimator=gp.Estimator(0.05))
    refused = [(r["t"], r.get("error", "")) for r in result.replans if r["status"] not in ("optimal", "skipped")]
    assert not refused, refused
    assert len(result.replans) == 8  # the start and one every 0.5 s of the 4 s mission, t = 0.5 .. 3.5
    # the margin left of the 2.5 cm clearance buffer: measured 2.1 cm tracking the first plan
    assert result.passed and result.min_clearance > 0.005, result.promises


def test_an_estimator_without_noise_changes_nothing(tunnel):
    """The estimate is predicted by the law's own affine step, which is exact for robots that obey
    (Euler moves every robot by q -> M q + c, so mu -> M mu + c and Sigma -> M Sigma M^T): without
    noise the estimate is g itself and the run is the run without an estimator, to rounding."""
    plain = gp.execute(tunnel, replan_every=0.5)
    averaged = gp.execute(tunnel, replan_every=0.5, estimator=gp.Estimator(0.05))
    assert averaged.passed
    assert averaged.energy == pytest.approx(plain.energy, rel=1e-9)
    assert np.max(np.abs(averaged.g - plain.g)) < 1e-9


def test_the_estimate_averages_white_broadcast_noise_by_the_gains_factor(tunnel):
    """A constant-gain estimator with an exact prediction has an error e' = (1 - a) M e + a n with
    M ~ I (one control period's step): its variance is a / (2 - a) of the broadcast noise's
    (1/9 at a = 0.2, a standard deviation 1/3 of it). Measured over the tunnel run's 200
    periods x 5 components (after the first 20 periods, while the start's averaging settles); 25 %
    tolerance for a sample whose terms are correlated over about 1 / a periods."""
    from groupplan.execution import Detection, _Run
    from groupplan.planner import plan as plan_mission

    plan = plan_mission(tunnel)
    sigma, a = 0.02, 0.2
    run = _Run(tunnel, plan, gp.Faults(broadcast_noise=sigma, seed=3), 0.01, gp.Gains(2.0, 2.0,
               abstraction=tunnel.abstraction), Detection(), 0, math.inf, gp.Estimator(a))
    errors = []
    for k in range(int(round(tunnel.T / 0.01))):
        g = run.period(k)
        errors.append(run.g_hat - g)
    ratio = np.std(np.array(errors)[20:]) / sigma
    assert ratio == pytest.approx(math.sqrt(a / (2 - a)), rel=0.25)


@pytest.mark.parametrize("delay", [3, 8])
def test_with_a_delay_the_estimate_is_exact_without_noise_and_restarts_for_a_new_group(tunnel, delay):
    """The broadcast measured d periods ago corrects the estimate for that period, which the law's
    maps of the d periods since then move on to now: without noise the estimate is g itself at
    every period, whatever the delay. (Before, the correction was compared with a prediction that
    had not seen the corrections since and was applied d + 1 times: at delay 8 and gain 0.2 the
    estimate's error grew to about 400.) After a loss the broadcasts still in flight are of the
    old group: the estimate waits for one of the new group, then is exact again."""
    from groupplan.execution import Detection, _Run
    from groupplan.planner import plan as plan_mission

    plan = plan_mission(tunnel)
    faults = gp.Faults(delay=delay, dropouts=((0.8, (3,)),))
    run = _Run(tunnel, plan, faults, 0.01, gp.Gains(2.0, 2.0, abstraction=tunnel.abstraction), Detection(), 0,
               math.inf, gp.Estimator(0.2))
    errors, waited = [], 0
    for k in range(int(round(tunnel.T / 0.01))):
        g = run.period(k)
        if run.g_hat is not None and run.lagged is not None and run.est_group == (~run.declared).tobytes():
            errors.append(np.max(np.abs(run.g_hat - g)))
        elif k >= 80:  # the loss is declared at t = 0.8, before that period's measurement
            waited += 1
    assert run.detections == [(pytest.approx(0.8), 3, "lost")]
    assert waited == delay  # the periods whose newest broadcast was of the old group
    assert max(errors) < 1e-9  # the maps are exact: rounding only


def test_a_scheduled_re_plan_that_would_lower_the_buffer_is_skipped(tunnel):
    """A scheduled re-plan asks for as much of the buffer as the robots have; when that is less
    than the plan in force was made with, the plan in force stays (it keeps more margin, and
    nothing new is in its way): re-planning would ratchet the buffer down each time noise brings
    a robot close. A re-plan after a detection is still made, with what the robots have."""
    # without faults the robots keep their buffer (their closest pair and radius ride on its
    # bound): no re-plan is skipped. (Before, the slack was counted against the robots: re-plans
    # at 1.25, 1.5 and 1.75 s were skipped, "robot radius 0.1137 < 0.115", with 0.0152 of room.)
    nominal = gp.execute(tunnel, replan_every=0.25, buffer=0.03, deadline=math.inf)
    assert nominal.passed and [r["status"] for r in nominal.replans[1:]] == ["optimal"] * 7
    run = _buffered_tunnel_run(tunnel)
    run._replan(0.0, "schedule")  # the start: all of the buffer is there
    assert run.replans[-1]["status"] == "optimal" and run.replans[-1]["used"]
    run.q[1] = run.q[0] + [0.21, 0.0]  # closer than 0.23 (separation + buffer), farther than 0.2
    before = run.plan
    run._replan(0.0, "schedule")
    entry = run.replans[-1]
    assert entry["status"] == "skipped" and not entry["used"] and run.plan is before
    assert "closest pair 0.21 < 0.23" in entry["error"], entry
    # after a detection the re-plan is made with what the robots have (here the tunnel cannot hold
    # a formation whose closest pair may only shrink to 0.207: the planner says so, not the skip)
    run._replan(0.0, "detection")
    entry = run.replans[-1]
    assert entry["status"] == "infeasible" and "must stay >= 0.207" in entry["error"], entry


def test_wrong_argument_types_are_named_before_planning(tunnel):
    """A dict for faults or detection and a tuple for gains were AttributeErrors (after the first
    plan, for the gains); a fault after the run's end passed as a clean run."""
    for kwargs, named in ((dict(detection={"periods": 2}), "detection must be a groupplan.Detection"),
                          (dict(faults={"stuck": [1]}), "faults must be a groupplan.Faults"),
                          (dict(gains=(2, 2)), "gains must be a groupplan.Gains"),
                          (dict(faults=gp.Faults(stuck=(1,), stuck_at=100.0)), "at or after the end of the run")):
        with pytest.raises(gp.InputError, match=named):
            gp.execute(tunnel, replan_every=0.25, **kwargs)
    with pytest.raises(gp.InputError, match="faults.seed must be a whole number"):  # at construction now
        gp.Faults(broadcast_noise=0.01, seed=-1)


def test_an_executed_run_measures_the_eigenvalue_floor(tunnel):
    """With constraints.min_eigenvalue the closed loop watches lambda_min of the counted robots'
    covariance every control period. At 0.1 the tunnel's plans squeeze the group onto the floor
    (measured: lambda_min 0.100001 at the narrowest): kept, by less than 1e-4."""
    floor = tunnel.replace(constraints={**tunnel.constraints.to_dict(), "min_eigenvalue": 0.1})
    result = gp.execute(floor, replan_every=0.5)
    flat = next(p for p in result.promises if p.name == "degeneracy")
    assert flat.kept and result.passed and 0 <= flat.worst < 1e-4
