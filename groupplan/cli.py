"""The command line: ``groupplan plan | track | verify | show | export | bench`` (also ``python -m groupplan``).

Exit codes:

* 0: done, every promise kept and no check failed (a check that could not measure, the
  full-state reference without a feasible motion in its time, is n/a in the table and named on
  the last line);
* 1: a promise of the plan broke in the tracked run (a robot left the free space, the separation
  or the containment broke, the target was missed, a robot was lost), or a verification check
  failed: the last line says which, for how many, the worst value and when;
* 2: bad input (a problem file, a saved result, an option): one line naming the file and the key;
* 3: no plan: the mission is infeasible, or the solver failed (the constraint, where and when);
* 4: an internal error (a bug): one line; ``GROUPPLAN_DEBUG=1`` shows the traceback.

Every result file is written to a temporary name and renamed into place; a reused output folder
loses groupplan's own files from an earlier run first, and ``summary.json`` is written last.
"""

import argparse
import contextlib
import os
import pathlib
import sys
import time
import warnings

import numpy as np

from . import __version__
from .errors import GroupPlanError, InputError, SavedResultError, SimulationError, SolverError
from .mission import MAX_INTERVALS

EXIT_OK, EXIT_BROKEN, EXIT_INPUT, EXIT_NO_PLAN, EXIT_INTERNAL = 0, 1, 2, 3, 4
#: Above this many robots, trajectories are written as NPZ instead of CSV.
CSV_MAX_ROBOTS = 1000


class _Reporter:
    """Progress on stderr for long work; silent with --quiet or --json."""

    def __init__(self, quiet):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self._last = -1

    def say(self, msg):
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def iterations(self, label):
        """A one-line IPOPT progress report (every 10 iterations off a terminal)."""
        def report(k, objective):
            if self.quiet:
                return
            if self.tty:
                print(f"\r{label}: IPOPT iteration {k}, energy per robot {objective:.6g}", end="", file=sys.stderr,
                      flush=True)
            elif k % 10 == 0:
                print(f"{label}: IPOPT iteration {k}, energy per robot {objective:.6g}", file=sys.stderr, flush=True)

        return report

    def fraction(self, label):
        def report(frac):
            if self.quiet:
                return
            pct = int(100 * frac)
            if self.tty:
                print(f"\r{label} {pct:3d}%", end="" if frac < 1 else "\n", file=sys.stderr, flush=True)
            elif pct // 25 != self._last // 25 or frac >= 1:
                print(f"{label} {pct:3d}%", file=sys.stderr, flush=True)
            self._last = pct

        self._last = -1
        return report


class _Broken(Exception):
    """A promise broke or a check failed: exit 1 with this line."""


# --------------------------------------------------------------------------- writing results
def write_execution(result, mission, out):
    """``track --replan``'s data: group.csv (the counted robots' group state at every control
    instant; re-planned, so no one plan beside it) and final.csv (every robot's last position,
    and whether it was still counted: not declared lost or stuck)."""
    from .results import write_atomic

    names = mission.abstraction.component_names()
    rows = np.column_stack([result.t, result.g])
    write_atomic(out / "group.csv", lambda fh: np.savetxt(
        fh, rows, delimiter=",", fmt="%.12g", comments="",
        header="# groupplan group.csv (track --replan): t in s, the counted robots' mean in m and spread in m^2\n"
               + ",".join(["t", *names])))
    table = np.column_stack([np.arange(result.q_final.shape[0]), result.q_final, result.counted.astype(int)])
    write_atomic(out / "final.csv", lambda fh: np.savetxt(
        fh, table, delimiter=",", fmt=["%d", "%.12g", "%.12g", "%d"], comments="",
        header="# groupplan final.csv (track --replan): robot index, last x and y in m, 1 if still counted\n"
               "robot,x,y,counted"))
    return ["group.csv", "final.csv"]


def write_run(run, plan, out):
    """group.csv, robots.csv or robots.npz, and run.npz (everything ``show`` needs)."""
    from .results import write_atomic

    sim = run.simulation
    names = sim.abstraction.component_names()
    gd = plan.sample(sim.t)
    header = ",".join(["t", *names, *[f"{c}_d" for c in names], "energy"])
    rows = np.column_stack([sim.t, sim.g, gd, sim.energy])
    write_atomic(out / "group.csv", lambda fh: np.savetxt(
        fh, rows, delimiter=",", fmt="%.12g", comments="",
        header="# groupplan group.csv: t in s, mean in m, spread in m^2, energy in m^2/s; *_d: the plan\n" + header))
    if sim.n_robots <= CSV_MAX_ROBOTS:
        k = np.repeat(np.arange(sim.t.size), sim.robot_ids.size)
        table = np.column_stack([sim.t[k], np.tile(sim.robot_ids, sim.t.size), sim.positions.reshape(-1, 2)])
        write_atomic(out / "robots.csv", lambda fh: np.savetxt(
            fh, table, delimiter=",", fmt=["%.12g", "%d", "%.12g", "%.12g"], comments="",
            header="# groupplan robots.csv: t in s, robot index, x and y in m\nt,robot,x,y"))
        robots_file = "robots.csv"
    else:
        # a subset of the robots at every control instant, and every robot at a few instants
        write_atomic(out / "robots.npz", lambda fh: np.savez_compressed(
            fh, t=sim.t, robot=sim.robot_ids, positions=sim.positions, all_t=sim.snapshot_t,
            all_positions=sim.snapshots))
        robots_file = "robots.npz"
    write_atomic(out / "run.npz", sim.to_npz)
    return [robots_file, "group.csv", "run.npz"]


def write_figures(sim, plan, mission, out, *, animation=True, passed=True):
    from . import plot
    from .results import write_atomic

    title = f"{mission.name}: planned on G, tracked by every robot" if passed else \
        f"{mission.name}: run that broke a promise (see summary.json)"
    fig = plot.snapshot_figure(sim, count=8, reference=plan, title=title, workspace=mission.workspace,
                               target=mission.target)
    write_atomic(out / "snapshots.png", lambda fh: fig.savefig(fh, format="png", dpi=120))
    fig = plot.group_state_figure(sim, reference=plan, separation=mission.constraints.separation,
                                  max_speed=mission.constraints.max_speed)
    write_atomic(out / "group_state.png", lambda fh: fig.savefig(fh, format="png", dpi=110))
    files = ["snapshots.png", "group_state.png"]
    if animation:
        write_atomic(out / "animation.gif", lambda fh: plot.animation(sim, fh, reference=plan,
                                                                      workspace=mission.workspace))
        files.append("animation.gif")
    return files


# --------------------------------------------------------------------------- sub-commands
def _faults(args, n_robots):
    from .simulate import Faults

    def spread(frac, flag):
        count = int(round(frac * n_robots))
        if count == 0:  # a fault of no robot would run as a clean run and pass
            raise InputError(f"{flag} {frac:g} of {n_robots} robots is no robot; give at least {0.5 / n_robots:.3g}")
        return tuple(np.unique(np.round(np.linspace(0, n_robots - 1, count)).astype(int)).tolist())

    stuck = ()
    if args.stuck:
        if not 0 <= args.stuck < 1:
            raise InputError(f"--stuck must be a fraction in [0, 1); got {args.stuck}")
        stuck = spread(args.stuck, "--stuck")
    dropouts = ()
    for spec in args.dropout or ():
        try:
            when, frac = (float(x) for x in spec.split(":"))
        except ValueError as exc:
            raise InputError(f"--dropout must be TIME:FRACTION (for example 1.0:0.2); got {spec!r}") from exc
        if not 0 < frac < 1:
            raise InputError(f"--dropout fraction must lie in (0, 1); got {frac}")
        dropouts += ((when, spread(frac, "--dropout")),)
    lost = [i for _, ids in dropouts for i in ids]
    if len(set(lost)) != len(lost):  # the robots of a fraction are spread evenly: two dropouts overlap
        raise InputError(f"--dropout: the dropouts {', '.join(args.dropout)} take some robots twice (each takes an "
                         f"evenly spread fraction); give one dropout per time with the fraction it loses")
    for name in ("noise", "K_mu", "k_sigma", "control_period", "dt"):
        value = getattr(args, name, None)
        if value is not None and not (np.isfinite(value) and value >= 0):
            raise InputError(f"--{name.replace('_', '-')} must be a finite non-negative number; got {value}")
    if args.delay < 0:
        raise InputError(f"--delay must be a whole number of control periods >= 0; got {args.delay}")
    if not args.predict and not args.delay:
        raise InputError("--no-predict applies to a delayed broadcast only: give --delay PERIODS too")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be a whole number >= 0; got {args.seed}")
    return Faults(broadcast_noise=args.noise, delay=args.delay, predict=args.predict, stuck=stuck,
                  stuck_at=args.stuck_at or 0.0, dropouts=dropouts, seed=args.seed or 0)


def _gains(args, mission):
    """The mission's gains with --K-mu / --k-sigma in their place where given."""
    from .behaviors import Gains

    cfg = mission.tracking
    return Gains(args.K_mu if args.K_mu is not None else cfg.K_mu,
                 args.k_sigma if args.k_sigma is not None else cfg.k_sigma, d=2, abstraction=mission.abstraction)


def _track(mission, plan, args, rep):
    from .tracking import track

    t0 = time.perf_counter()
    run = track(mission, plan, control_period=args.control_period, dt=args.dt, gains=_gains(args, mission),
                faults=_faults(args, mission.n_robots), hold=args.hold or "velocity",
                integrator=args.integrator or "rk4", progress=rep.fraction("tracking"))
    rep.say(f"tracked {mission.n_robots} robots in {time.perf_counter() - t0:.1f} s (control period "
            f"{run.simulation.control_period:g} s{', exact' if run.exact else ''}): energy {run.energy:.6g} "
            f"({run.energy_ratio:.6f} of the plan), worst clearance {'' if run.min_clearance_exact else 'at least '}"
            f"{run.min_clearance:.4g}, robots ever outside "
            f"{run.robots_outside}" + (f", closest pair {run.closest_pair:.4g}" if np.isfinite(run.closest_pair) else ""))
    return run


def _check_tracking_args(args, mission):
    """The tracking flags, checked before anything is planned (the same limits as the mission
    file's settings; :func:`groupplan.track` checks them again against the plan)."""
    from .mission import check_run_budget
    from .tracking import dividing_period, run_steps

    _gains(args, mission)
    faults = _faults(args, mission.n_robots)
    T = mission.T if mission.T is not None else mission.T_bounds[1]
    pointless = [(args.stuck_at is not None and not args.stuck, "--stuck-at: only with --stuck FRACTION"),
                 (args.seed is not None and not args.noise, "--seed: only with --noise STD (it seeds the noise)"),
                 (args.integrator is not None and (args.hold or "velocity") == "velocity",
                  "--integrator: only with --hold group (robots that hold their velocity move on exact straight "
                  "lines)")]
    for given, message in pointless:
        if given:
            raise InputError(message)
    faults.check_times(T, names={"stuck_at": "--stuck-at", "dropouts": "--dropout"})
    for name in ("control_period", "dt"):
        value = getattr(args, name, None)
        if value is not None and not value > 0:
            raise InputError(f"--{name.replace('_', '-')} must be a positive number of seconds; got {value}")
    check_run_budget(T, mission.n_robots, args.control_period, args.dt, pairs=mission.constraints.separation is not None)
    if mission.T is not None and getattr(args, "replan", None) is None:
        # the period and step track will use (the knots are T / intervals apart), checked before
        # anything is planned: one that does not divide T, or a run too long to watch
        run_steps(mission, mission.T, dividing_period(mission.T / mission.solver.intervals), args.control_period,
                  args.dt, names={"control_period": "--control-period", "dt": "--dt"})


def _tracking_flags(args):
    """The tracking options given on the command line (their defaults are None, 0 or off)."""
    flags = {"--control-period": args.control_period, "--dt": args.dt, "--K-mu": args.K_mu, "--k-sigma": args.k_sigma,
             "--hold": args.hold, "--noise": args.noise, "--delay": args.delay, "--no-predict": not args.predict,
             "--stuck": args.stuck, "--stuck-at": args.stuck_at, "--dropout": args.dropout,
             "--integrator": args.integrator, "--seed": args.seed}
    return [flag for flag, value in flags.items() if value not in (None, 0, 0.0, False, [])]


def _plan_summary(plan):
    d = plan.to_dict()
    out = {k: d[k] for k in ("status", "energy", "T", "build_time", "solve_time", "iterations", "margins", "bound")}
    out["closest_pair"] = plan.closest_pair() if plan._q0 is not None else None
    return out


def _outputs(run, plan, mission, out, args, rep):
    """Run files and figures; returns the file names."""
    files = write_run(run, plan, out)
    if not args.no_figures:
        rep.say("writing figures")
        files += write_figures(run.simulation, plan, mission, out, animation=not args.no_animation, passed=run.passed)
    return files


def _verify(mission, plan, run, args, rep, out=None):
    from .results import write_json
    from .verify import verify

    report = verify(mission, plan, run, full_state=not args.no_full_state, progress=lambda m: rep.say(f"verify: {m}"))
    if out is not None:
        write_json(out / "verify.json", report.to_dict())
    return report


def _finish(summary, report, run, args, out, label):
    """summary.json last, the table, and the last line: which promise broke, or that all held."""
    from .results import write_summary

    if out is not None:
        write_summary(out, summary)
    # the plan's own failures first (they explain the run's), then the run's broken promises
    broken = ([f"check {c.name} failed: measured {c.value:.6g} (tolerance {c.tolerance:.3g}): {c.detail}"
               for c in report.failed if not c.name.startswith("run_")] if report is not None else []) + \
             ([p.line() for p in run.broken] if run is not None else [])
    if args.json:
        print(_json(summary), file=args.json_stream)
    elif report is not None:
        print(report.table())
    if broken:
        raise _Broken(f"{len(broken)} promise(s)/check(s) broken; first: {broken[0]}")
    if not args.json:
        kept = "every promise kept" if run is not None else "not tracked (--no-track): no promise checked on a run"
        unmeasured = [c.name for c in report.inconclusive] if report is not None else []
        if unmeasured:
            kept += f"; not measured (n/a in the table): {', '.join(unmeasured)}"
        print(f"{label}; {kept}{'; results in ' + str(out) + '/' if out is not None else ''}")
    return EXIT_OK


def _json(summary):
    """The summary as strict JSON (a non-finite figure, such as the energy ratio of a plan of
    zero energy, is null)."""
    import json

    from .results import _finite

    return json.dumps(_finite(summary), allow_nan=False, default=float)


def cmd_plan(args, rep):
    from .planner import plan as plan_mission
    from .problem import load_problem
    from .results import prepare_folder, write_plan

    mission = load_problem(args.problem)
    if args.intervals is not None:  # every check below (the tracking period's too) sees this K
        mission = mission.replace(solver=mission.solver.replace(intervals=args.intervals))
    if not args.no_track:
        _check_tracking_args(args, mission)
    else:
        given = _tracking_flags(args)
        if given:
            raise InputError(f"{', '.join(given)}: tracking options, not with --no-track")
    out = prepare_folder(args.out, inputs=(args.problem,))
    rep.say(f"planning {mission.name}: {mission.n_robots} robots, {mission.abstraction.name} abstraction, "
            f"K = {args.intervals or mission.solver.intervals}")
    plan = plan_mission(mission, intervals=args.intervals, progress=rep.iterations("planning"))
    summary = {"problem": mission.name, "plan": _plan_summary(plan), "files": ["plan.json"]}
    pair = summary["plan"]["closest_pair"]
    rep.say(f"plan {plan.status}: energy {plan.energy:.6g}, T = {plan.T:.4g}, build {plan.build_time:.2f} s, "
            f"solve {plan.solve_time:.2f} s ({plan.iterations} iterations, bound {plan.bound!r}), closest pair "
            f"{'' if pair['exact'] else '>= '}{pair['distance']:.4g} at t = {pair['t']:.4g}")
    write_plan(plan, mission, out)
    run = report = None
    if not args.no_track:
        run = _track(mission, plan, args, rep)
        summary["files"] += _outputs(run, plan, mission, out, args, rep)
        summary["track"] = run.summary()
        if not args.no_verify:
            report = _verify(mission, plan, run, args, rep, out)
            summary["files"].append("verify.json")
            summary["verify"] = {c.name: c.passed for c in report.checks}
    return _finish(summary, report, run, args, out, f"{mission.name}: plan {plan.status}, energy {plan.energy:.6g}")


def _saved_plan(args, mission):
    from .results import read_plan

    plan, saved = read_plan(args.plan, check_target=False)  # verify / track report a missed target themselves
    if not plan.success:
        raise InputError(f"{args.plan}: the saved plan has status {plan.status!r}; only a successful plan can be tracked")
    reason = plan.mismatch(mission)  # here, before an output folder (perhaps the plan's own) is cleaned
    if reason is not None:
        raise InputError(f"{args.plan}: not a plan of {mission.name}: {reason}")
    return plan, saved


def cmd_execute(args, rep, mission):
    """``track --replan``: the closed loop with fault detection and receding-horizon re-planning."""
    from .execution import Detection, Estimator, check_timing, execute
    from .results import prepare_folder, write_summary

    not_here = [flag for flag, given in (("--plan", args.plan), ("--dt", args.dt is not None),
                                         ("--hold", args.hold is not None), ("--integrator", args.integrator is not None))
                if given]
    if not_here:
        raise InputError(f"{', '.join(not_here)}: not with --replan (it plans itself, and its robots hold their "
                         f"velocity over each control period)")
    no_figures = [flag for flag, given in (("--no-figures", args.no_figures), ("--no-animation", args.no_animation))
                  if given]
    if no_figures:  # accepted and meaningless before
        raise InputError(f"{', '.join(no_figures)}: not with --replan (it draws no figures: it writes group.csv, "
                         f"final.csv and summary.json, with its promises, detections and re-plans)")
    _check_tracking_args(args, mission)
    detection = Detection(periods=args.detect_periods)
    check_timing(mission, control_period=args.control_period, replan_every=args.replan, detection=detection,
                 names={"detection.periods": "--detect-periods"})  # before anything is planned or printed
    out = prepare_folder(args.out, inputs=(args.problem,))
    rep.say(f"executing {mission.name}: re-planning every {args.replan:g} s, detecting stuck and lost robots")
    gains = _gains(args, mission)
    result = execute(mission, replan_every=args.replan, faults=_faults(args, mission.n_robots),
                     control_period=args.control_period, buffer=args.buffer, gains=gains, detection=detection,
                     estimator=Estimator(args.estimator_gain))
    for t, robot, kind in result.detections:
        rep.say(f"  t = {t:.4g} s: robot {robot} declared {kind}")
    for r in result.replans[1:]:
        rep.say(f"  t = {r['t']:.4g} s: re-plan ({r['reason']}, {r['n']} robots) {r['status']} in {r['seconds']:.3f} s"
                f"{' MISSED its deadline' if r['missed'] else ''}{': ' + r['error'] if r['status'] == 'skipped' else ''}")
    if result.rejected_broadcasts:
        rep.say(f"  {result.rejected_broadcasts} broadcasts outside G (noise) ignored by the robots")
    row = result.summary_row()
    summary = {"problem": mission.name, "execute": {**row, "gains": {"K_mu": gains.K_mu.tolist(),
                                                                     "k_sigma": gains.k_sigma.tolist()},
                                                     "estimator_gain": args.estimator_gain, "buffer": args.buffer,
                                                     "detections": [list(d) for d in result.detections],
                                                     "replans": result.replans,
                                                     "promises": {p.name: p.to_dict() for p in result.promises}},
               "files": write_execution(result, mission, out)}
    write_summary(out, summary)
    if args.json:
        print(_json(summary), file=args.json_stream)
    if result.broken:
        raise _Broken(f"{len(result.broken)} promise(s) broken; first: {result.broken[0].line()}")
    if not args.json:
        median = f" (median {row['replan_median_s']:.3f} s)" if row["replans"] else ""
        skipped = f", {row['skipped']} skipped (the plan in force kept more buffer)" if row["skipped"] else ""
        print(f"executed {mission.name}: every promise kept; {row['replans']} re-plans{median}{skipped}")
    return EXIT_OK


def cmd_track(args, rep):
    from .problem import load_problem
    from .results import prepare_folder, write_plan

    mission = load_problem(args.problem)
    if args.replan is not None:
        return cmd_execute(args, rep, mission)
    only = [flag for flag, given in (("--buffer", args.buffer), ("--detect-periods", args.detect_periods != 1),
                                     ("--estimator-gain", args.estimator_gain != 1.0)) if given]
    if only:
        raise InputError(f"{', '.join(only)}: only with --replan SECONDS (re-planning under faults)")
    if not args.plan:
        raise InputError("track needs --plan DIR (a saved plan), or --replan SECONDS to plan and re-plan as it goes")
    _check_tracking_args(args, mission)
    plan, _ = _saved_plan(args, mission)
    out = prepare_folder(args.out, inputs=(args.problem,))
    # the plan first, so that the folder is self-contained for 'groupplan show', and so that a run
    # into the plan's own folder that fails keeps the plan it read
    write_plan(plan, mission, out)
    run = _track(mission, plan, args, rep)
    files = ["plan.json", *_outputs(run, plan, mission, out, args, rep)]
    summary = {"problem": mission.name, "plan": _plan_summary(plan), "track": run.summary(), "files": files}
    if not args.json:
        for p in run.promises:
            rep.say(f"  {p.line()}")
    return _finish(summary, None, run, args, out, f"tracked: energy {run.energy:.6g} ({run.energy_ratio:.6f} of the plan)")


def cmd_verify(args, rep):
    from .planner import plan as plan_mission
    from .problem import load_problem
    from .tracking import track

    mission = load_problem(args.problem)
    if args.plan:
        plan, _ = _saved_plan(args, mission)
    else:
        rep.say(f"planning {mission.name}")
        plan = plan_mission(mission)
    rep.say("tracking")
    run = track(mission, plan, progress=rep.fraction("tracking"))
    report = _verify(mission, plan, run, args, rep)
    summary = {"problem": mission.name, "verify": report.to_dict()}
    return _finish(summary, report, run, args, None, f"{mission.name}: no check failed")


def cmd_show(args, rep):
    from .problem import load_problem
    from .results import read_plan, read_summary
    from .simulate import SimulationResult

    out = pathlib.Path(args.dir)
    summary = read_summary(out)
    plan, mission = read_plan(out)
    if args.problem:
        mission = load_problem(args.problem)
        reason = plan.mismatch(mission)
        if reason is not None:  # the figures would draw this run in another mission's workspace
            raise InputError(f"{out}: not a run of {args.problem}: {reason}")
    if mission is None:
        raise InputError(f"{out}/plan.json holds no mission; give --problem")
    if "run.npz" not in summary["files"]:  # planned with --no-track: the planned motion (no GIF either way)
        return _show_plan(plan, mission, out)
    sim = SimulationResult.from_npz(out / "run.npz")
    if sim.n_robots != mission.n_robots or sim.robot_ids.size and sim.robot_ids.max() >= mission.n_robots:
        raise SavedResultError(f"{out / 'run.npz'}: a run of {sim.n_robots} robots (ids up to "
                               f"{int(sim.robot_ids.max()) if sim.robot_ids.size else 0}); the mission has "
                               f"{mission.n_robots}")
    passed = summary.get("track", {}).get("passed", True)
    files = write_figures(sim, plan, mission, out, animation=not args.no_animation, passed=passed)
    print(f"figures written to {out}/: {', '.join(files)}")
    return EXIT_OK


def _show_plan(plan, mission, out):
    """A folder with a plan and no tracked run (``plan --no-track``): the planned motion, plan.png."""
    from . import plot
    from .results import write_atomic

    fig = plot.plan_figure(plan, mission.q0, workspace=mission.workspace, target=mission.target,
                           title=f"{mission.name}: planned motion (not tracked)")
    write_atomic(out / "plan.png", lambda fh: fig.savefig(fh, format="png", dpi=120))
    print(f"figures written to {out}/: plan.png (the planned motion; no tracked run in the folder)")
    return EXIT_OK


def _robot_list(spec, n):
    """``0,3,5-9`` -> [0, 3, 5, 6, 7, 8, 9]: indices in [0, n - 1], each once."""
    out = []
    for part in spec.split(","):
        a, dash, b = part.strip().partition("-")
        try:
            if not (a.isascii() and b.isascii()):  # int() reads any script's digits: '١' was robot 1
                raise ValueError(part)
            lo, hi = int(a), int(b) if dash else int(a)
        except ValueError as exc:
            raise InputError(f"--robots must be indices and ranges such as 0,3,5-9; got {spec!r}") from exc
        if not 0 <= lo <= hi < n:  # checked before a range is expanded (0-99999999999 filled the memory)
            raise InputError(f"--robots: {part.strip()!r} is not a robot index or an increasing range of them in "
                             f"[0, {n - 1}]")
        out.extend(range(lo, hi + 1))
    if len(set(out)) != len(out):
        raise InputError(f"--robots lists a robot more than once: {spec!r}")
    return out


def _check_exported_plan(plan, mission):
    """A saved plan is exported only if its own robots keep every promise of its mission (verify's
    plan checks: horizon, target and waypoints, free space, energy, and lambda_min, separation,
    speed and grouping where the mission sets them); else exit 1 naming the check, before any
    file is written."""
    from .verify import plan_checks

    for c in plan_checks(mission, plan):
        if not c.passed:
            raise _Broken(f"the saved plan breaks its own promise, nothing exported: {c.name}: {c.detail}")


def cmd_export(args, rep):
    from . import export
    from .results import read_plan

    plan, mission = read_plan(args.plan_dir)
    if mission is None:
        raise InputError(f"{args.plan_dir}: the saved plan holds no mission to export the robots of")
    if not plan.success:
        raise InputError(f"{args.plan_dir}: the plan has status {plan.status!r}: only a successful plan is exported")
    if args.smooth is not None and args.format != "crazyswarm":
        raise InputError(f"--smooth: only with --format crazyswarm (the {args.format} knot table is the plan's own "
                         f"straight segments)")
    flat = [flag for flag, value in (("--z", args.z), ("--yaw", args.yaw)) if value is not None]
    if flat and args.format != "crazyswarm":
        raise InputError(f"{', '.join(flat)}: only with --format crazyswarm (the {args.format} knot table is planar)")
    robots = _robot_list(args.robots, mission.n_robots) if args.robots is not None else None
    _check_exported_plan(plan, mission)
    out = pathlib.Path(args.out)
    if args.format == "crazyswarm":
        report = export.crazyswarm(plan, mission, out, robots=robots, z=1.0 if args.z is None else args.z,
                                    yaw=0.0 if args.yaw is None else args.yaw, smooth=args.smooth)
    else:
        path = export.knot_table(plan, mission, out / f"plan_knots.{'npz' if args.format == 'npz' else 'csv'}",
                                 robots=robots)
        report = {"files": [path.name], "max_velocity_jump": export.velocity_jumps(plan, mission.q0)[0]}
    print(f"exported {len(report['files'])} file(s) to {out}/; largest velocity jump at a knot "
          f"{report['max_velocity_jump']:.4g} m/s")
    if args.smooth is not None:
        print(f"smoothed over +-{args.smooth:g} s: deviation from the plan <= {report['max_deviation']:.4g} m, "
              f"acceleration <= {report['max_acceleration']:.4g} m/s^2, clearance {report['min_clearance']:.4g} m, "
              f"closest pair {report['closest_pair']:.4g} m (dense-grid check)")
        sep = mission.constraints.separation or 0.0
        if report["min_clearance"] < -mission.workspace.tolerance or report["closest_pair"] < sep:
            for name in report["files"]:  # no unsafe trajectory is left where a loader would find it
                (out / name).unlink(missing_ok=True)
            raise _Broken(f"the smoothed trajectories break a promise the plan kept: clearance "
                          f"{report['min_clearance']:.4g} m, closest pair {report['closest_pair']:.4g} m (separation "
                          f"{sep:g} m): use a smaller --smooth (their files were removed)")
    return EXIT_OK


def _tracking_options(p):
    g = p.add_argument_group("tracking")
    g.add_argument("--control-period", type=float, help="seconds between broadcasts (default: the problem's, else "
                                                         "the largest <= 0.01 s dividing the knot spacing)")
    g.add_argument("--dt", type=float, help="integration and monitoring step (default: control period / 4)")
    g.add_argument("--K-mu", dest="K_mu", type=float, help="feedback gain on the mean")
    g.add_argument("--k-sigma", dest="k_sigma", type=float, help="feedback gain on the spread")
    g.add_argument("--hold", choices=["velocity", "group"], help="what robots do between broadcasts (default velocity)")
    g.add_argument("--noise", type=float, default=0.0, help="std of noise on the broadcast g")
    g.add_argument("--delay", type=int, default=0, help="broadcast delay in control periods")
    g.add_argument("--no-predict", dest="predict", action="store_false",
                   help="apply a delayed broadcast's command as received (default: the robots predict it to their "
                        "own time and evaluate the plan there)")
    g.add_argument("--stuck", type=float, default=0.0, help="fraction of robots that ignore commands")
    g.add_argument("--stuck-at", dest="stuck_at", type=float, help="when they start to (s; default 0, with --stuck)")
    g.add_argument("--dropout", action="append", metavar="TIME:FRACTION",
                   help="a fraction of the robots stops reporting at TIME (repeatable)")
    g.add_argument("--integrator", choices=["rk4", "euler"], help="the robots' integrator (group hold; default rk4)")
    g.add_argument("--seed", type=int, help="seed of the noise (default 0, with --noise)")


def _folder(text):
    """An output folder's name: not empty (an empty --out wrote into the working directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty folder name; give a folder, e.g. --out out")
    return text


def _whole(low, high):
    """A whole number in [low, high], ASCII digits only (int() also reads other scripts' digits)."""
    def parse(text):
        t = text.strip()
        digits = t[1:] if t[:1] in "+-" else t
        if not (digits.isascii() and digits.isdigit()):
            raise argparse.ArgumentTypeError(f"must be a whole number; got {text!r}")
        value = int(t)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in [{low}, {high}]; got {value}")
        return value
    return parse


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (what was wrong, where to look) and
    exit 2, like every other refused input; ``--help`` still prints the full usage."""

    def error(self, message):
        self.exit(EXIT_INPUT, f"{self.prog}: {message} (see '{self.prog} --help')\n")


def build_parser():
    parser = OneLineParser(prog="groupplan", description="Plan and control large groups of robots as one.")
    parser.add_argument("--version", action="version", version=f"groupplan {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--quiet", action="store_true", help="no progress messages")
    common.add_argument("--json", action="store_true", help="machine-readable output (implies --quiet)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plan", parents=[common], help="plan a mission, track it, verify, write everything")
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", required=True, type=_folder,
                   help="output folder (groupplan's own files from an earlier run are removed)")
    p.add_argument("--intervals", type=_whole(1, MAX_INTERVALS), help="number of intervals K (default: the problem's)")
    p.add_argument("--no-track", action="store_true", help="stop after planning")
    p.add_argument("--no-verify", action="store_true", help="skip the verification")
    p.add_argument("--no-full-state", action="store_true", help="skip the full-state optimum comparison")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--no-animation", action="store_true", help="write no GIF")
    _tracking_options(p)
    p.set_defaults(run=cmd_plan)

    p = sub.add_parser("track", parents=[common], help="track a saved plan with other settings (faults, gains, period)")
    p.add_argument("problem")
    p.add_argument("--plan", help="plan.json (or the folder holding it)")
    p.add_argument("--replan", type=float, metavar="SECONDS",
                   help="plan, then re-plan every SECONDS (a whole number of the plan's knot spacing, at most T) from "
                        "the measured group, dropping lost robots and avoiding stuck ones (no --plan needed)")
    p.add_argument("--buffer", type=float, default=0.0, metavar="M",
                   help="with --replan: plan with M metres more separation and robot diameter (room for noise)")
    p.add_argument("--detect-periods", dest="detect_periods", type=int, default=1, metavar="N",
                   help="with --replan: control periods of velocity mismatch before a robot is declared stuck "
                        "(default 1)")
    p.add_argument("--estimator-gain", dest="estimator_gain", type=float, default=1.0, metavar="G",
                   help="with --replan: the robots average the broadcast group state with this gain in (0, 1] "
                        "(default 1: each broadcast as received; 0.05 averages broadcast noise)")
    p.add_argument("--out", required=True, type=_folder)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-animation", action="store_true")
    _tracking_options(p)
    p.set_defaults(run=cmd_track)

    p = sub.add_parser("verify", parents=[common], help="verify a plan against the mission, the law, its optimality")
    p.add_argument("problem")
    p.add_argument("--plan", help="a saved plan.json (default: plan the problem)")
    p.add_argument("--no-full-state", action="store_true")
    p.set_defaults(run=cmd_verify)

    p = sub.add_parser("show", parents=[common], help="figures from saved results")
    p.add_argument("dir", help="a folder written by 'groupplan plan' or 'groupplan track'")
    p.add_argument("--problem", help="problem file (default: the mission saved in plan.json)")
    p.add_argument("--no-animation", action="store_true")
    p.set_defaults(run=cmd_show)

    p = sub.add_parser("export", parents=[common], help="every robot's planned trajectory, for a robot stack")
    p.add_argument("plan_dir", help="a folder (or plan.json) written by 'groupplan plan'")
    p.add_argument("--format", choices=["crazyswarm", "csv", "npz"], default="crazyswarm",
                   help="Crazyswarm polynomial CSVs (one per robot), or the knots as one CSV / NPZ")
    p.add_argument("--out", required=True, type=_folder, help="output folder")
    p.add_argument("--robots", help="robot indices, e.g. 0,3,5-9 (default: all)")
    p.add_argument("--z", type=float, help="constant altitude [m] (crazyswarm; default 1)")
    p.add_argument("--yaw", type=float, help="constant yaw [rad] (crazyswarm; default 0)")
    p.add_argument("--smooth", type=float, help="blend the velocity jumps at the knots over +-SMOOTH s (C2), "
                                                "checked against the free space and the separation")
    p.set_defaults(run=cmd_export)

    # listed for --help only: main() hands "bench ..." to groupplan.bench before parsing
    sub.add_parser("bench", help="benchmarks: law, plan, missions, geodesic (see 'groupplan bench --help')")
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"groupplan: warning: {message}", file=sys.stderr, flush=True)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:  # the benchmark script has its own options, --help included
        from . import bench

        def run():
            return bench.main(argv[1:])
    else:
        args = build_parser().parse_args(argv)
        rep = _Reporter(getattr(args, "quiet", False) or getattr(args, "json", False))
        args.json_stream = sys.stdout

        def run():
            if not getattr(args, "json", False):
                return args.run(args, rep)
            # stdout holds the JSON alone: anything else printed there (IPOPT's log, when the
            # mission asks for it, comes through Python's stdout) goes to stderr
            with contextlib.redirect_stdout(sys.stderr):
                return args.run(args, rep)
    wants_json = argv[:1] != ["bench"] and getattr(args, "json", False)

    def fail(code, line, exc):
        """The one line on stderr; with --json also the error as JSON on stdout (a caller that
        reads stdout learns why there is no summary)."""
        print(f"groupplan: {line}", file=sys.stderr)
        if wants_json:
            print(_json({"error": {"exit_code": code, "kind": type(exc).__name__, "message": line}}))
        return code

    try:
        with warnings.catch_warnings():  # a warning is one line too, without Python's file and source line
            warnings.showwarning = _one_line_warning
            return run()
    except _Broken as exc:  # the summary (with --json) is out already
        print(f"groupplan: {exc}", file=sys.stderr)
        return EXIT_BROKEN
    except (SolverError, SimulationError, np.linalg.LinAlgError) as exc:
        if isinstance(exc, SolverError):
            return fail(EXIT_NO_PLAN, f"no plan: {exc}", exc)
        return fail(EXIT_BROKEN, str(exc), exc)
    except GroupPlanError as exc:  # bad input is named as such (InputError); any other ValueError is a bug
        return fail(EXIT_INPUT, str(exc), exc)
    except OSError as exc:
        return fail(EXIT_INPUT, f"{exc.filename}: {exc.strerror or exc}" if exc.filename else str(exc), exc)
    except KeyboardInterrupt as exc:
        return fail(130, "interrupted (no partial result file was left under its final name)", exc)
    except Exception as exc:  # noqa: BLE001 - a bug: one line, its own code, the traceback on request
        if os.environ.get("GROUPPLAN_DEBUG"):
            raise
        return fail(EXIT_INTERNAL, f"internal error: {type(exc).__name__}: {exc} (set GROUPPLAN_DEBUG=1 for the "
                                   f"traceback, and please report it)", exc)


if __name__ == "__main__":
    sys.exit(main())
