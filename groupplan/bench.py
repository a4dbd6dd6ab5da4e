"""Benchmarks, run as scripts: ``groupplan bench law | plan | missions | geodesic`` (or
``python -m groupplan.bench ...``).

Every figure is a median over repeats, and every ratio is between two timings taken in the same
run, side by side, so that a shared or noisy machine affects both alike. ``--quick`` runs each
benchmark on a small size once (the tests use it to keep the scripts alive).
"""

import argparse
import pathlib
import sys
import time
import warnings

import numpy as np

from .errors import InputError
from .mission import MAX_ROBOTS

__all__ = ["median_time", "bench_law", "bench_plan", "bench_missions", "bench_geodesic", "bench_controller", "main"]

def median_time(fn, *, repeats=7, min_time=0.05):
    """Median wall time of ``fn()`` in seconds over ``repeats`` batches of >= ``min_time`` each."""
    fn()  # warm up (allocations, imports, caches)
    inner = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        if time.perf_counter() - t0 >= min_time or inner >= 1 << 20:
            break
        inner *= 2
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return float(np.median(samples))


def _cloud(n, d, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)) @ np.array([[2.0, 0.0], [1.2, 0.6]])[:d, :d] + 3.0


def bench_law(sizes_qp=(100, 1_000, 10_000), size_large=1_000_000, *, repeats=7, qp_repeats=3, out=sys.stdout):
    """Closed-form law vs the OSQP cross-check, and the law at large N against a numpy copy."""
    from .abstraction import group_state
    from .control import apply_law, decoupled_velocity, law_gain, qp_velocity

    rows = []
    g_dot = np.array([0.5, -0.3, 0.2, 0.1, -0.4])
    print(f"{'N':>9} {'closed form [s]':>16} {'OSQP QP [s]':>13} {'QP/closed':>10}", file=out)
    for n in sizes_qp:
        q = _cloud(n, 2)
        t_cf = median_time(lambda: decoupled_velocity(q, g_dot), repeats=repeats)
        t_qp = median_time(lambda: qp_velocity(q, g_dot), repeats=qp_repeats, min_time=0.0)
        rows.append({"N": n, "closed_form_s": t_cf, "qp_s": t_qp, "ratio": t_qp / t_cf})
        print(f"{n:>9} {t_cf:>16.3e} {t_qp:>13.3e} {t_qp / t_cf:>10.0f}", file=out)
    q = _cloud(size_large, 2)
    buf = np.empty_like(q)
    g = group_state(q).vector
    gain = law_gain(g, g_dot, 2, "covariance")
    t_copy = median_time(lambda: np.copyto(buf, q), repeats=repeats)
    t_step = median_time(lambda: apply_law(q, *gain, out=buf), repeats=repeats)
    t_node = median_time(lambda: group_state(q), repeats=repeats)
    t_full = median_time(lambda: decoupled_velocity(q, g_dot), repeats=repeats)
    print(f"\nN = {size_large}: medians of {repeats} batches", file=out)
    print(f"  numpy copy of the (N, 2) positions          {t_copy:.3e} s   1.00x", file=out)
    print(f"  robots' law step, given the broadcast       {t_step:.3e} s   {t_step / t_copy:.2f}x copy", file=out)
    print(f"  group node: g = phi(q)                      {t_node:.3e} s   {t_node / t_copy:.2f}x copy", file=out)
    print(f"  decoupled_velocity(q, g_dot) (node + law)   {t_full:.3e} s   {t_full / t_copy:.2f}x copy", file=out)
    rows.append({"N": size_large, "copy_s": t_copy, "step_s": t_step, "node_s": t_node, "full_s": t_full,
                 "step_over_copy": t_step / t_copy})
    return rows


def _timed_plans(mission, repeats, perturb=0.01):
    """First plans (a new GroupOCP each: build + solve) and re-solves of one built program from
    perturbed starts: medians, and the last plan."""
    from .planner import GroupOCP

    firsts, builds, solves, resolves, iters = [], [], [], [], []
    rng = np.random.default_rng(7)
    for _ in range(repeats):
        t0 = time.perf_counter()
        ocp = GroupOCP(mission)
        plan = ocp.solve()
        firsts.append(time.perf_counter() - t0)
        builds.append(plan.build_time)
        solves.append(plan.solve_time)
        iters.append(plan.iterations)
    spread = float(np.sqrt(np.trace(np.cov(mission.q0.T))))
    for _ in range(repeats):
        q = mission.q0 + rng.normal(scale=perturb * spread / np.sqrt(mission.n_robots) + 1e-3, size=mission.q0.shape)
        t0 = time.perf_counter()
        again = ocp.solve(start=q)
        resolves.append(time.perf_counter() - t0)
        assert not again.info["rebuilt"]
    return {"first_s": float(np.median(firsts)), "build_s": float(np.median(builds)),
            "solve_s": float(np.median(solves)), "resolve_s": float(np.median(resolves)),
            "iterations": int(np.median(iters)), "plan": plan}


def bench_missions(names=None, *, repeats=3, track=True, out=sys.stdout):
    """Every shipped mission: first plan (build + solve) and re-solve from a perturbed start,
    medians side by side, then the tracked run's realised/planned energy and safety."""
    from .problem import load_problem
    from .tracking import track as track_plan

    from . import missions

    paths = [missions.path(n) for n in (missions.names() if names is None else names)]
    print(f"{'mission':<16} {'N':>7} {'abstr.':>6} {'energy':>11} {'first [s]':>9} {'(build':>7} {'solve)':>7} "
          f"{'re-solve [s]':>12} {'ratio':>6} {'realised/plan':>13} {'closest':>8} {'clearance':>9} {'passed':>6}",
          file=out)
    rows = []
    for path in paths:
        mission = load_problem(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = _timed_plans(mission, repeats)
        plan = r.pop("plan")
        row = {"mission": mission.name, "N": mission.n_robots, "energy": plan.energy, **r,
               "resolve_over_first": r["resolve_s"] / r["first_s"]}
        if track:
            run = track_plan(mission, plan)
            row.update(ratio=run.energy_ratio, closest=run.closest_pair, clearance=run.min_clearance, passed=run.passed)
        rows.append(row)
        print(f"{mission.name:<16} {mission.n_robots:>7} {mission.abstraction.name[:5]:>6} {plan.energy:>11.6g} "
              f"{r['first_s']:>9.3f} {r['build_s']:>7.3f} {r['solve_s']:>7.3f} {r['resolve_s']:>12.3f} "
              f"{row['resolve_over_first']:>6.2f} {row.get('ratio', np.nan):>13.9f} {row.get('closest', np.nan):>8.4g} "
              f"{row.get('clearance', np.nan):>9.4g} {str(row.get('passed', '-')):>6}", file=out)
    print(f"\nmedians of {repeats}; first = a new program built and solved; re-solve = the built program from a "
          f"start perturbed by ~1 % of the spread, warm", file=out)
    return rows


def bench_plan(sizes=(10, 20, 1000), *, repeats=3, out=sys.stdout):
    """Planning time against N on one mission with separation (an L-shaped corridor): the program
    is the same size for every N (hull and pair slots are capped), only the O(N log N) start
    preparation and the certificate of the pairs grow."""
    from .mission import Constraints, Mission, SolverOptions, Target
    from .geometry import Workspace

    ws = Workspace(bounds=[[-1, 9], [-1, 15]], corridor=[[[-1, -1], [9, -1], [9, 4], [-1, 4]],
                                                         [[3, -1], [7, -1], [7, 15], [3, 15]]])
    print(f"{'N':>7} {'first [s]':>10} {'build [s]':>10} {'solve [s]':>10} {'re-solve [s]':>13} {'iterations':>10} "
          f"{'energy/N':>10}", file=out)
    rows = []
    for n in sizes:
        side = int(np.ceil(np.sqrt(n)))
        xs = np.linspace(0.0, 3.0, side)
        q = np.array([[x, y] for x in xs for y in xs])[:n]
        mission = Mission(q, Target(mu=[5.0, 12.0], Sigma=[[0.4, 0.0], [0.0, 0.4]]), 4.0, ws,
                          constraints=Constraints(separation=0.5 * 3.0 / max(side - 1, 1)),
                          solver=SolverOptions(intervals=20), name=f"L corridor, N = {n}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = _timed_plans(mission, repeats)
        plan = r.pop("plan")
        rows.append({"N": n, **r, "energy_per_robot": plan.energy / n})
        print(f"{n:>7} {r['first_s']:>10.3f} {r['build_s']:>10.3f} {r['solve_s']:>10.3f} {r['resolve_s']:>13.3f} "
              f"{r['iterations']:>10} {plan.energy / n:>10.4f}", file=out)
    return rows


def bench_geodesic(Ks=(1, 2, 5, 10, 20, 40), out=sys.stdout):
    """Free-space plans against the closed-form geodesic energy N W2^2 / T, for growing K."""
    from .control import energy_rate
    from .geodesic import Geodesic, geodesic_energy
    from .planner import plan as plan_mission
    from .problem import problem_from_dict

    q0 = [[5, 5], [5, 4], [4, 3], [6, 7], [9, 6], [7, 8], [3, 4], [2, 7], [4, 4], [6, 9]]
    targets = {"covariance": ({"mu": [15.0, 2.0], "Sigma": [[0.6, 0.3], [0.3, 0.4]]}, [15.0, 2.0, 0.6, 0.3, 0.4]),
               "variance": ({"mu": [15.0, 0.0], "sigma": 0.4}, [15.0, 0.0, 0.4])}
    print("The plan's affine-map parametrisation contains the geodesic, so its error is rounding for every K.\n"
          "For contrast, the last column interpolates g (Sigma) linearly between the same knots: a naive\n"
          "discretisation on G, whose exact energy (Simpson, 400 points per interval) converges like 1/K^2.", file=out)
    print(f"{'abstraction':<12} {'K':>4} {'plan energy':>16} {'N W2^2/T':>16} {'plan error':>11} {'g-linear error':>15}",
          file=out)
    rows = []
    for ab, (target, g1) in targets.items():
        for K in Ks:
            problem = problem_from_dict({"abstraction": ab, "robots": {"positions": q0}, "horizon": {"T": 2.0},
                                         "target": target, "workspace": {"bounds": [[-100, 100], [-100, 100]]},
                                         "solver": {"intervals": K, "tol": 1e-10}})
            energy = plan_mission(problem).energy
            exact = geodesic_energy(problem.g0, g1, 2.0, 10, 2, ab)
            geo = Geodesic(problem.g0, g1, 2.0, d=2, abstraction=ab)
            knots = np.linspace(0, 2.0, K + 1)
            lin = 0.0
            for a, b in zip(knots[:-1], knots[1:]):
                ga, gb = geo(a), geo(b)
                rate = (gb - ga) / (b - a)
                s = np.linspace(0, 1, 401)
                w = np.ones(401)
                w[1:-1:2], w[2:-1:2] = 4, 2
                vals = [energy_rate(ga + si * (gb - ga), rate, 10, 2, ab) for si in s]
                lin += (b - a) / 1200 * float(np.dot(w, vals))
            rows.append({"abstraction": ab, "K": K, "plan_error": abs(energy - exact) / exact,
                         "linear_error": (lin - exact) / exact})
            print(f"{ab:<12} {K:>4} {energy:>16.10f} {exact:>16.10f} {abs(energy - exact) / exact:>11.1e} "
                  f"{(lin - exact) / exact:>15.2e}", file=out)
    return rows


def bench_controller(sizes=(10, 100, 10_000), *, calls=2000, out=sys.stdout):
    """``Controller.step`` (the group node and every robot's law, one call per control period):
    median and 99th percentile in microseconds, and the rate that sustains."""
    from . import missions
    from .behaviors import Gains
    from .controller import Controller
    from .planner import plan as plan_mission

    mission = missions.load("paper_tunnel")
    plan = plan_mission(mission)
    ctrl = Controller(plan, gains=Gains(2.0, 2.0, abstraction=mission.abstraction))
    rng = np.random.default_rng(0)
    print(f"{'N':>7} {'median [us]':>12} {'p99 [us]':>10} {'rate [kHz]':>11}", file=out)
    rows = []
    for n in sizes:
        q = mission.q0 if n == mission.n_robots else rng.normal(size=(n, 2)) * 2 + mission.q0.mean(axis=0)
        for _ in range(20):
            ctrl.step(0.5, q)
        samples = np.empty(calls)
        for k in range(calls):
            t0 = time.perf_counter()
            ctrl.step(0.5 + 1e-4 * k, q)
            samples[k] = time.perf_counter() - t0
        med, p99 = float(np.median(samples)) * 1e6, float(np.percentile(samples, 99)) * 1e6
        rows.append({"N": n, "median_us": med, "p99_us": p99})
        print(f"{n:>7} {med:>12.1f} {p99:>10.1f} {1e3 / med:>11.2f}", file=out)
    return rows


def _disc_mission(n, seed=2026):
    """swarm_100k's corridor with n robots from the same seeded uniform disc."""
    from . import missions

    base = missions.load("swarm_100k")
    rng = np.random.default_rng(seed)
    r, th = 3.0 * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    return base.replace(robots=np.column_stack([r * np.cos(th), r * np.sin(th)]), name=f"swarm, N = {n}")


def bench_large(n=1_000_000, *, seconds=2.0, control_period=0.01, end_to_end=True, out=sys.stdout):
    """Large swarms: ``groupplan plan swarm_100k.toml`` end to end, and one closed-loop step at
    N = 10^6 with its monitors (containment, free-space clearance) against a numpy copy of the
    positions, with the breakdown per part of the loop and the peak memory of the run."""
    import subprocess
    import tempfile
    import tracemalloc

    from .behaviors import Gains, Track
    from .planner import plan as plan_mission
    from .simulate import Clearance
    from .simulate.hold import hold_of
    from .simulate.integrators import integrator_of
    from .simulate.run import ClosedLoop

    rows = {}
    if end_to_end:
        from . import missions

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-m", "groupplan", "plan", str(missions.path("swarm_100k")), "--out",
                                  tmp, "--no-animation", "--quiet"], capture_output=True, text=True)
            rows["swarm_100k_end_to_end_s"] = time.perf_counter() - t0
        print(f"groupplan plan swarm_100k.toml --no-animation (plan, track, verify, figures): "
              f"{rows['swarm_100k_end_to_end_s']:.1f} s (exit {res.returncode})", file=out)
    mission = _disc_mission(n)
    plan = plan_mission(mission)
    ab = mission.abstraction
    steps = int(round(seconds / control_period))

    def loop():
        return ClosedLoop(mission.q0.copy(), Track(plan, Gains(2.0, 2.0, abstraction=ab)), ab,
                          hold_of("velocity", ab, integrator_of("rk4"), "auto"), control_period, 1, steps,
                          faults=__import__("groupplan").Faults(), stuck=np.zeros(n, bool), drops=[], rho=plan.rho or 1.0,
                          record=np.linspace(0, n - 1, 1000).astype(int), snapshots=0,
                          monitors=[Clearance(mission.workspace, mission.robot_radius, n)])

    t0 = time.perf_counter()
    loop().period(0)  # loads (or, the first time on a machine, compiles) the kernels: once a process
    t_first = time.perf_counter() - t0
    run = loop()
    t0 = time.perf_counter()
    for k in range(steps):
        run.period(k)
    per_step = (time.perf_counter() - t0) / steps
    buf = np.empty_like(mission.q0)
    t_copy = median_time(lambda: np.copyto(buf, mission.q0))
    print(f"\nN = {n}: {steps} closed-loop steps (control period {control_period:g} s, velocity hold, monitors: "
          f"containment and free-space clearance)", file=out)
    print(f"  first step of the process     {t_first * 1e3:8.1f} ms   (compiled kernels: "
          f"{'used, loaded or compiled once' if run.compiled else 'not used'})", file=out)
    print(f"  numpy copy of the positions   {t_copy * 1e3:8.3f} ms", file=out)
    print(f"  one closed-loop step          {per_step * 1e3:8.3f} ms   {per_step / t_copy:6.1f}x copy (mean of "
          f"{steps})", file=out)
    parts = {"node": "node (moments, broadcast)", "law": "law" + (" + integrator + containment" if run.compiled
                                                                   else ""),
             "integrator": "integrator", "monitors": "monitors" + (" (clearance)" if run.compiled else ""),
             "recorder": "recorder"}
    for part, label in parts.items():
        if part == "integrator" and run.compiled:
            continue  # fused into the law's pass
        share = run.timers.get(part, 0.0) / steps
        print(f"    {label:<40} {share * 1e3:8.3f} ms   {share / t_copy:6.1f}x copy", file=out)
    tracemalloc.start()
    run = loop()
    base = tracemalloc.get_traced_memory()[0]
    tracemalloc.reset_peak()
    for k in range(min(steps, 50)):
        run.period(k)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    print(f"  peak memory of the run (numpy allocations, tracemalloc; the kernels' own scratch, "
          f"{_kernel_scratch(n) / 2**10:.0f} KiB, is outside its view): {peak / 2**20:.0f} MiB = "
          f"{peak / mission.q0.nbytes:.1f}x the positions array ({mission.q0.nbytes / 2**20:.0f} MiB)", file=out)
    rows.update(copy_s=t_copy, step_s=per_step, step_over_copy=per_step / t_copy,
                breakdown={k: v / steps for k, v in run.timers.items()}, peak_over_positions=peak / mission.q0.nbytes)
    return rows


def _kernel_scratch(n):
    """Bytes the compiled step kernels allocate (six block buffers), whatever N."""
    from . import _fast

    return 8 * 6 * _fast.BLOCK if _fast.available(n) else 0


FAULT_MODELS = {"stuck 20 %": {"stuck": 0.2}, "lost 30 %": {"lost": 0.3},
                "noise 0.02 + delay 3": {"noise": 0.02, "delay": 3},
                "all three": {"stuck": 0.2, "lost": 0.3, "noise": 0.02, "delay": 3},
                "stuck 20 %, 3-period": {"stuck": 0.2}}
#: Control periods of mismatch before a robot is declared stuck, per fault model (default 1):
#: the last model measures what a slower detection costs.
DETECT_PERIODS = {"stuck 20 %, 3-period": 3}
#: Seconds between scheduled re-plans in the fault campaign, per mission (about 8 re-plans a run).
REPLAN_EVERY = {"paper_tunnel": 0.25, "s_bend": 1.0, "obstacle_field": 0.5}
#: Extra separation the re-planning runs plan with (m): paper_tunnel's target leaves its closest
#: pair only 0.034 m above the separation (eq. 34 fixes the final formation), so it gets 0.03.
BUFFER = {"paper_tunnel": 0.03, "s_bend": 0.05, "obstacle_field": 0.05}
#: The re-planning runs' estimator gain (:class:`groupplan.Estimator`): white broadcast noise of
#: 0.02 took obstacle_field's robots 2.5-4.4 cm outside the free space open loop (30 seeds), more
#: than its 2.5 cm clearance buffer; averaged at 0.05 (variance 0.026 of the broadcast's), seed 19
#: tracking the buffered plan keeps 2.0 cm of the buffer (0.92 cm at gain 0.2).
ESTIMATOR_GAIN = 0.05


def bench_faults(missions=("paper_tunnel", "s_bend", "obstacle_field"), *, runs=30, scheduler=None, workers=2,
                 buffer=0.05, out=sys.stdout):
    """The fault campaign on Dask: for every mission and fault model, ``runs`` seeded runs tracked
    open-loop and executed with re-planning and fault detection (planning with ``buffer`` m more
    separation and robot diameter), side by side."""
    from . import campaign

    jobs = []
    for name in missions:
        for model, faults in FAULT_MODELS.items():
            for seed in range(runs):
                for replan in (None, REPLAN_EVERY.get(name, 0.5)):
                    if replan is None and model in DETECT_PERIODS:
                        continue  # detection is part of re-planning: open loop is the first row's
                    jobs.append(campaign.Run(name, seed=seed, faults=faults, replan=replan,
                                             buffer=BUFFER.get(name, buffer) if replan else 0.0,
                                             detect_periods=DETECT_PERIODS.get(model, 1),
                                             estimator_gain=ESTIMATOR_GAIN if replan else 1.0,
                                             label=f"{model} | {'re-plan' if replan else 'open loop'}"))
    t0 = time.perf_counter()
    step = max(1, len(jobs) // 20)

    def progress(done, total):  # about every 5 %, on stderr (the table goes to out)
        if done % step == 0 or done == total:
            print(f"groupplan bench faults: {done}/{total} runs done, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)

    rows = campaign.run_all(jobs, scheduler=scheduler, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    print(f"{len(rows)} runs in {wall:.0f} s on {'the cluster at ' + scheduler if scheduler else f'{workers} local workers'}",
          file=out)
    print(f"{'mission':<15} {'faults':<22} {'mode':<10} {'runs':>4} {'reached':>8} {'safe':>6} {'energy/plan':>11} "
          f"{'held':>5} {'missed':>6} {'re-plan med [s]':>15} {'p99 [s]':>8}", file=out)
    summary = []
    for name in missions:
        for model in FAULT_MODELS:
            for mode in ("open loop", "re-plan"):
                sel = [r for r in rows if r.get("mission", name) == name and r["label"] == f"{model} | {mode}"]
                if not sel:
                    continue
                ok = [r for r in sel if r.get("status") != "error"]  # an error (bad input) is neither
                reached = sum(bool(r.get("reached", r.get("target_error", 1.0) <= 1e-3)) for r in ok) / len(sel)
                safe = sum(bool(r.get("safe", "free space" not in r.get("broken", "") and
                                           "separation" not in r.get("broken", ""))) for r in ok) / len(sel)
                ratio = np.nanmedian([r.get("energy_ratio", np.nan) for r in sel])
                held = sum(r.get("status") == "held" for r in sel)
                missed = sum(r.get("missed_deadlines", 0) for r in sel)
                times = [r.get("replan_median_s", np.nan) for r in sel if np.isfinite(r.get("replan_median_s", np.nan))]
                tails = [r.get("replan_p99_s", np.nan) for r in sel if np.isfinite(r.get("replan_p99_s", np.nan))]
                med = float(np.median(times)) if times else np.nan
                p99 = float(np.max(tails)) if tails else np.nan
                summary.append(dict(mission=name, faults=model, mode=mode, runs=len(sel), reached=reached, safe=safe,
                                    energy_ratio=ratio, held=held, missed=missed, replan_median_s=med, replan_p99_s=p99))
                print(f"{name:<15} {model:<22} {mode:<10} {len(sel):>4} {100 * reached:>7.0f}% {100 * safe:>5.0f}% "
                      f"{ratio:>11.3f} {held:>5} {missed:>6} {med:>15.3f} {p99:>8.3f}", file=out)
    return rows, summary


def _at_least(low, high=None):
    """An argparse type: a whole number in [low, high], refused with a one-line message otherwise."""
    want = f"a whole number >= {low}" + (f" and <= {high:,}" if high is not None else "")

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}; got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {want}; got {value}")
        return value

    return parse


def _writable_file(path):
    """Refuse an output file that cannot be written, before a campaign of minutes runs."""
    import os

    p = pathlib.Path(path)
    if p.is_dir():
        raise InputError(f"--csv {path}: is a directory; give a file name")
    parent = p.parent if str(p.parent) else pathlib.Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise InputError(f"--csv {path}: cannot write there ({parent} is not a writable folder)")


def main(argv=None):
    from .cli import OneLineParser

    parser = OneLineParser(prog="groupplan bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="which", required=True)
    law = sub.add_parser("law", help="closed-form law vs the QP, and against a numpy copy at large N")
    law.add_argument("--repeats", type=_at_least(1, 1000), help="timed repeats per size (median; default 7)")
    law.add_argument("--large", type=_at_least(2, MAX_ROBOTS), help="N for the large-N row (default 10^6)")
    pl = sub.add_parser("plan", help="planning time against N on an L-corridor with separation")
    pl.add_argument("--repeats", type=_at_least(1, 1000), help="timed repeats per size (median; default 3)")
    pl.add_argument("--sizes", type=_at_least(3, 10**6), nargs="+", help="robot counts (default 10 20 1000)")
    mi = sub.add_parser("missions", help="first plan and re-solve of every shipped mission, then its tracked run")
    mi.add_argument("--repeats", type=_at_least(1, 1000), help="timed repeats per mission (median; default 3)")
    mi.add_argument("names", nargs="*", help="missions (default: every problems/*.toml)")
    sub.add_parser("geodesic", help="free-space plans vs the closed-form geodesic, for growing K")
    fa = sub.add_parser("faults", help="the fault campaign on Dask: open loop vs re-planning, per fault model")
    fa.add_argument("--runs", type=_at_least(1, 10_000), help="seeded runs per mission, fault model and mode "
                                                                "(default 30)")
    fa.add_argument("--missions", nargs="+", default=["paper_tunnel", "s_bend", "obstacle_field"],
                    help="shipped missions (default: paper_tunnel s_bend obstacle_field)")
    fa.add_argument("--scheduler", help="address of a dask.distributed scheduler (default: a LocalCluster)")
    fa.add_argument("--workers", type=_at_least(1), default=2, help="LocalCluster worker processes")
    fa.add_argument("--csv", help="also write every run's row to this CSV")
    fa.add_argument("--quick", action="store_true", help="paper_tunnel, 2 runs per model")
    lg = sub.add_parser("large", help="swarm_100k end to end; one closed-loop step at N = 10^6 vs a copy; memory")
    lg.add_argument("--quick", action="store_true", help="N = 10^5, no end-to-end run")
    ct = sub.add_parser("controller", help="Controller.step at N = 10, 100, 10^4: median and p99")
    ct.add_argument("--quick", action="store_true", help="200 calls instead of 2000")
    for p in (law, pl, mi):
        p.add_argument("--quick", action="store_true", help="small sizes, one repeat (a smoke run)")
    geo = sub.choices["geodesic"]
    geo.add_argument("--quick", action="store_true", help="K = 1, 5 only")
    args = parser.parse_args(argv)
    from . import missions

    if getattr(args, "quick", False):  # --quick sets the sizes and repeats itself: nothing given is ignored
        given = [f"--{k}" for k in ("large", "sizes", "repeats", "runs") if getattr(args, k, None) is not None]
        if given:
            raise InputError(f"{', '.join(given)}: not with --quick (it sets its own sizes and repeats)")
    defaults = {"law": {"repeats": 7, "large": 1_000_000}, "plan": {"repeats": 3, "sizes": [10, 20, 1000]},
                "missions": {"repeats": 3}, "faults": {"runs": 30}}
    for key, value in defaults.get(args.which, {}).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if getattr(args, "csv", None):
        _writable_file(args.csv)
    for name in getattr(args, "missions", None) or getattr(args, "names", None) or ():
        missions.path(name)  # an unknown mission is refused before anything runs
    if args.which == "law":
        if args.quick:
            bench_law((100,), 10_000, repeats=1, qp_repeats=1)
        else:
            bench_law(size_large=args.large, repeats=args.repeats)
    elif args.which == "plan":
        bench_plan((10, 20) if args.quick else tuple(args.sizes), repeats=1 if args.quick else args.repeats)
    elif args.which == "missions":
        bench_missions(args.names or (["paper_tunnel"] if args.quick else None), repeats=1 if args.quick else args.repeats)
    elif args.which == "faults":
        from . import campaign

        rows, _ = bench_faults(["paper_tunnel"] if args.quick else args.missions, runs=2 if args.quick else args.runs,
                               scheduler=args.scheduler, workers=args.workers)
        if args.csv:
            campaign.write_csv(rows, args.csv)
    elif args.which == "large":
        bench_large(100_000 if args.quick else 1_000_000, seconds=0.5 if args.quick else 2.0, end_to_end=not args.quick)
    elif args.which == "controller":
        bench_controller(calls=200 if args.quick else 2000)
    else:
        bench_geodesic((1, 5) if args.quick else (1, 2, 5, 10, 20, 40))
    return 0


if __name__ == "__main__":
    sys.exit(main())
