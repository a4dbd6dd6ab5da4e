"""The command line: ``groupplan plan | track | verify | show | bench`` (also ``python -m groupplan``).

Exit codes: 0 done, 1 a verification check failed, 2 bad input (one clear line, no traceback),
3 solver failure (the status and the violated constraint named), 4 an internal error (a bug: one
line; ``GROUPPLAN_DEBUG=1`` shows the traceback).
"""

import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

from .errors import GroupPlanError, InputError, SimulationError, SolverError

EXIT_OK, EXIT_CHECK, EXIT_INPUT, EXIT_SOLVER, EXIT_INTERNAL = 0, 1, 2, 3, 4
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


# --------------------------------------------------------------------------- writing results
def write_plan(plan, problem, out):
    data = {"problem": {"name": problem.name, "source": str(pathlib.Path(problem.source).resolve())}, **plan.to_dict()}
    (out / "plan.json").write_text(json.dumps(data, indent=1))


def read_plan(path):
    from .planner import Plan

    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "plan.json"
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the saved plan: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not a saved plan (invalid JSON: {exc.msg})") from exc
    try:
        return Plan.from_dict(data), data.get("problem", {})
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a saved plan (missing or bad field {exc})") from exc


def write_run(run, plan, problem, out):
    """group.csv, robots.csv or robots.npz, and run.npz (everything ``show`` needs)."""
    sim = run.simulation
    names = ["mu_x", "mu_y"] + (["sigma"] if sim.abstraction == "variance" else ["s1", "s2", "s3"])
    gd = np.array([plan(t) for t in sim.t])
    with open(out / "group.csv", "w") as fh:
        fh.write(",".join(["t", *names, *[f"{c}_d" for c in names], "energy"]) + "\n")
        for k, t in enumerate(sim.t):
            fh.write(",".join(f"{v:.12g}" for v in (t, *sim.g[k], *gd[k], sim.energy[k])) + "\n")
    if problem.n_robots <= CSV_MAX_ROBOTS:
        with open(out / "robots.csv", "w") as fh:
            fh.write("t,robot,x,y\n")
            for k, t in enumerate(sim.t):
                for j, rid in enumerate(sim.robot_ids):
                    x, y = sim.positions[k, j]
                    fh.write(f"{t:.12g},{rid},{x:.12g},{y:.12g}\n")
        robots_file = "robots.csv"
    else:
        # a subset of the robots at every control instant, and every robot at a few instants
        np.savez_compressed(out / "robots.npz", t=sim.t, robot=sim.robot_ids, positions=sim.positions,
                            all_t=run.snapshot_t, all_positions=run.snapshots)
        robots_file = "robots.npz"
    np.savez_compressed(out / "run.npz", t=sim.t, g=sim.g, energy=sim.energy, step_t=sim.step_t, margin=sim.margin,
                        monitor=sim.monitor, positions=sim.positions, robot_ids=sim.robot_ids, rho=sim.rho,
                        abstraction=sim.abstraction, bound=sim.bound, g_dot_cmd=sim.g_dot_cmd,
                        g_broadcast=sim.g_broadcast, g_dot_realised=sim.g_dot_realised, q_final=sim.q_final,
                        present=sim.present, speed_max=sim.speed_max, hold=sim.hold, integrator=sim.integrator)
    return robots_file


def _load_run(path):
    from .simulate import SimulationResult

    z = np.load(path, allow_pickle=False)
    return SimulationResult(t=z["t"], g=z["g"], g_broadcast=z["g_broadcast"], g_dot_cmd=z["g_dot_cmd"],
                            g_dot_realised=z["g_dot_realised"], energy=z["energy"], step_t=z["step_t"],
                            margin=z["margin"], speed_max=z["speed_max"], positions=z["positions"],
                            robot_ids=z["robot_ids"], q_final=z["q_final"], present=z["present"], rho=float(z["rho"]),
                            bound=str(z["bound"]), abstraction=str(z["abstraction"]), n_robots=len(z["speed_max"]),
                            control_period=float(z["t"][1] - z["t"][0]), dt=float(z["step_t"][1] - z["step_t"][0]),
                            integrator=str(z["integrator"]), monitor=z["monitor"], hold=str(z["hold"]))


def write_figures(sim, plan, problem, out, *, animation=True):
    from . import plot

    ws = problem.workspace
    geom = {"obstacles": [p.vertices for p in ws.polygons], "discs": [(d.center, d.radius) for d in ws.discs],
            "cells": [c.vertices for c in ws.cells]}
    plot.snapshot_figure(sim, count=8, reference=plan, title=f"{problem.name}: planned on G, tracked by every robot",
                         **geom).savefig(out / "snapshots.png", dpi=120)
    fig = plot.group_state_figure(sim, reference=plan)
    fig.savefig(out / "group_state.png", dpi=110)
    files = ["snapshots.png", "group_state.png"]
    if animation:
        plot.animation(sim, out / "animation.gif", reference=plan, **geom)
        files.append("animation.gif")
    return files


# --------------------------------------------------------------------------- sub-commands
def _load(path):
    from .problem import load_problem

    return load_problem(path)


def _faults(args, n_robots):
    from .simulate import Faults

    stuck = ()
    if args.stuck:
        if not 0 <= args.stuck < 1:
            raise InputError(f"--stuck must be a fraction in [0, 1); got {args.stuck}")
        count = int(round(args.stuck * n_robots))
        stuck = tuple(np.unique(np.round(np.linspace(0, n_robots - 1, count)).astype(int)).tolist())
    dropouts = ()
    for spec in args.dropout or ():
        try:
            when, frac = (float(x) for x in spec.split(":"))
        except ValueError as exc:
            raise InputError(f"--dropout must be TIME:FRACTION (for example 1.0:0.2); got {spec!r}") from exc
        if not 0 < frac < 1:
            raise InputError(f"--dropout fraction must lie in (0, 1); got {frac}")
        count = int(round(frac * n_robots))
        dropouts += ((when, np.unique(np.round(np.linspace(0, n_robots - 1, count)).astype(int)).tolist()),)
    return Faults(broadcast_noise=args.noise, delay=args.delay, stuck=stuck, dropouts=dropouts, seed=args.seed)


def _track(problem, plan, args, rep):
    from .behaviors import Gains
    from .tracking import track

    gains = None
    if args.K_mu is not None or args.k_sigma is not None:
        cfg = problem.tracking
        gains = Gains(args.K_mu if args.K_mu is not None else cfg["K_mu"],
                      args.k_sigma if args.k_sigma is not None else cfg["k_sigma"], d=2, abstraction=problem.abstraction)
    t0 = time.perf_counter()
    run = track(problem, plan, control_period=args.control_period, dt=args.dt, gains=gains,
                faults=_faults(args, problem.n_robots), hold=args.hold, integrator=args.integrator,
                progress=rep.fraction("tracking"))
    rep.say(f"tracked {problem.n_robots} robots in {time.perf_counter() - t0:.1f} s: energy {run.energy:.6g} "
            f"({run.energy_ratio:.6f} of the plan), worst clearance {run.min_clearance:.4g}, "
            f"robots ever outside {run.robots_outside}")
    return run


def cmd_plan(args, rep):
    from .planner import plan as plan_mission
    from .verify import verify

    problem = _load(args.problem)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rep.say(f"planning {problem.name}: {problem.n_robots} robots, {problem.abstraction} abstraction, "
            f"K = {args.intervals or problem.solver['intervals']}")
    plan = plan_mission(problem, intervals=args.intervals)
    rep.say(f"plan {plan.status}: energy {plan.energy:.6g}, T = {plan.T:.4g}, build {plan.build_time:.2f} s, "
            f"solve {plan.solve_time:.2f} s ({plan.iterations} iterations)")
    write_plan(plan, problem, out)
    summary = {"problem": problem.name, "plan": {k: plan.to_dict()[k] for k in
                                                 ("status", "energy", "T", "build_time", "solve_time", "iterations", "margins")},
               "files": ["plan.json"]}
    code = EXIT_OK
    if not args.no_track:
        run = _track(problem, plan, args, rep)
        summary["files"].append(write_run(run, plan, problem, out))
        summary["files"] += ["group.csv", "run.npz"]
        summary["track"] = {"energy": run.energy, "energy_ratio": run.energy_ratio, "min_clearance": run.min_clearance,
                            "robots_outside": run.robots_outside, "min_margin": run.min_margin,
                            "tracking_error": run.tracking_error}
        if not args.no_figures:
            rep.say("writing figures")
            summary["files"] += write_figures(run.simulation, plan, problem, out, animation=not args.no_animation)
        if not args.no_verify:
            report = verify(problem, plan, run, full_state=not args.no_full_state, progress=lambda m: rep.say(f"verify: {m}"))
            (out / "verify.json").write_text(json.dumps(report.to_dict(), indent=1))
            summary["files"].append("verify.json")
            summary["verify"] = {c.name: c.passed for c in report.checks}
            if not args.json:
                print(report.table())
            code = EXIT_OK if report.passed else EXIT_CHECK
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{problem.name}: plan {plan.status}, energy {plan.energy:.6g}; results in {out}/")
    return code


def cmd_track(args, rep):
    problem = _load(args.problem)
    plan, _ = read_plan(args.plan)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = _track(problem, plan, args, rep)
    write_plan(plan, problem, out)  # so that the folder is self-contained for 'groupplan show'
    files = ["plan.json", write_run(run, plan, problem, out), "group.csv", "run.npz"]
    if not args.no_figures:
        files += write_figures(run.simulation, plan, problem, out, animation=not args.no_animation)
    summary = {"energy": run.energy, "energy_ratio": run.energy_ratio, "min_clearance": run.min_clearance,
               "robots_outside": run.robots_outside, "min_margin": run.min_margin,
               "tracking_error": run.tracking_error, "files": files}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary) if args.json else
          f"tracked: energy {run.energy:.6g} ({run.energy_ratio:.6f} of the plan), worst clearance "
          f"{run.min_clearance:.4g}, robots ever outside {run.robots_outside}; results in {out}/")
    return EXIT_OK


def cmd_verify(args, rep):
    from .planner import plan as plan_mission
    from .tracking import track
    from .verify import verify

    problem = _load(args.problem)
    if args.plan:
        plan, _ = read_plan(args.plan)
    else:
        rep.say(f"planning {problem.name}")
        plan = plan_mission(problem)
    rep.say("tracking")
    run = track(problem, plan, progress=rep.fraction("tracking"))
    report = verify(problem, plan, run, full_state=not args.no_full_state, progress=lambda m: rep.say(f"verify: {m}"))
    print(json.dumps(report.to_dict(), indent=1) if args.json else report.table())
    return EXIT_OK if report.passed else EXIT_CHECK


def cmd_show(args, rep):
    out = pathlib.Path(args.dir)
    plan, meta = read_plan(out)
    if not (out / "run.npz").exists():
        raise InputError(f"{out}: no run.npz (plan with tracking, or run 'groupplan track', first)")
    problem = _load(args.problem or meta.get("source", ""))
    sim = _load_run(out / "run.npz")
    files = write_figures(sim, plan, problem, out, animation=not args.no_animation)
    print(f"figures written to {out}/: {', '.join(files)}")
    return EXIT_OK


def _tracking_options(p):
    g = p.add_argument_group("tracking")
    g.add_argument("--control-period", type=float, help="seconds between broadcasts (default: the problem's)")
    g.add_argument("--dt", type=float, help="integration step (default: control period / 4)")
    g.add_argument("--K-mu", dest="K_mu", type=float, help="feedback gain on the mean")
    g.add_argument("--k-sigma", dest="k_sigma", type=float, help="feedback gain on the spread")
    g.add_argument("--hold", choices=["velocity", "group"], default="velocity", help="what robots do between broadcasts")
    g.add_argument("--noise", type=float, default=0.0, help="std of noise on the broadcast g")
    g.add_argument("--delay", type=int, default=0, help="broadcast delay in control periods")
    g.add_argument("--stuck", type=float, default=0.0, help="fraction of robots that ignore commands")
    g.add_argument("--dropout", action="append", metavar="TIME:FRACTION",
                   help="a fraction of the robots leaves at TIME (repeatable)")
    g.add_argument("--integrator", choices=["rk4", "euler"], default="rk4", help="the robots' integrator")
    g.add_argument("--seed", type=int, default=0, help="seed of the noise")


def build_parser():
    parser = argparse.ArgumentParser(prog="groupplan", description="Plan and control large groups of robots as one.")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--quiet", action="store_true", help="no progress messages")
    common.add_argument("--json", action="store_true", help="machine-readable output (implies --quiet)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plan", parents=[common], help="plan a mission, track it with the decoupled law, verify, write everything")
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--intervals", type=int, help="number of intervals K (default: the problem's)")
    p.add_argument("--no-track", action="store_true", help="stop after planning")
    p.add_argument("--no-verify", action="store_true", help="skip the verification")
    p.add_argument("--no-full-state", action="store_true", help="skip the full-state optimum comparison")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--no-animation", action="store_true", help="write no GIF")
    _tracking_options(p)
    p.set_defaults(run=cmd_plan)

    p = sub.add_parser("track", parents=[common], help="re-run a saved plan with other settings (faults, gains, integrator)")
    p.add_argument("problem")
    p.add_argument("--plan", required=True, help="plan.json (or the folder holding it)")
    p.add_argument("--out", required=True)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-animation", action="store_true")
    _tracking_options(p)
    p.set_defaults(run=cmd_track)

    p = sub.add_parser("verify", parents=[common], help="verify the minimum-energy claim and the tracked run's safety")
    p.add_argument("problem")
    p.add_argument("--plan", help="a saved plan.json (default: plan the problem)")
    p.add_argument("--no-full-state", action="store_true")
    p.set_defaults(run=cmd_verify)

    p = sub.add_parser("show", parents=[common], help="figures from saved results")
    p.add_argument("dir", help="a folder written by 'groupplan plan' or 'groupplan track'")
    p.add_argument("--problem", help="problem file (default: the one recorded in plan.json)")
    p.add_argument("--no-animation", action="store_true")
    p.set_defaults(run=cmd_show)

    # listed for --help only: main() hands "bench ..." to groupplan.bench before parsing
    sub.add_parser("bench", help="benchmarks: law, plan, missions, geodesic (see 'groupplan bench --help')")
    return parser


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:  # the benchmark script has its own options, --help included
        from . import bench

        return bench.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    rep = _Reporter(getattr(args, "quiet", False) or getattr(args, "json", False))
    try:
        return args.run(args, rep)
    except (SolverError, SimulationError, np.linalg.LinAlgError) as exc:
        print(f"groupplan: {exc}", file=sys.stderr)
        return EXIT_SOLVER
    except (GroupPlanError, ValueError) as exc:
        print(f"groupplan: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:
        print(f"groupplan: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("groupplan: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug: one line, its own code, the traceback on request
        if os.environ.get("GROUPPLAN_DEBUG"):
            raise
        print(f"groupplan: internal error: {type(exc).__name__}: {exc} (set GROUPPLAN_DEBUG=1 for the traceback, "
              f"and please report it)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
