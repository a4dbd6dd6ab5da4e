"""Benchmarks, run as scripts: ``python -m groupplan.bench law`` (or ``groupplan bench law``).

Every figure is a median over repeats, and every ratio is between two timings taken in the same
run, side by side, so that a shared or noisy machine affects both alike.
"""

import argparse
import sys
import time

import numpy as np

__all__ = ["median_time", "bench_law", "main"]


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
    """Closed-form law vs the OSQP cross-check, and the law at large N against a numpy copy.

    Returns a list of row dicts (also printed as a table).
    """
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
    qp_row = rows[len(sizes_qp) - 1]
    print(f"\ntargets: closed form >= 1000x faster than OSQP at N = {qp_row['N']}: {qp_row['ratio']:.0f}x "
          f"({'met' if qp_row['ratio'] >= 1000 else 'NOT met'}); law step within 4x of the copy at "
          f"N = {size_large}: {t_step / t_copy:.2f}x ({'met' if t_step / t_copy <= 4 else 'NOT met'})", file=out)
    return rows


def bench_plan(sizes=(10, 1_000_000), *, repeats=5, out=sys.stdout):
    """Planning time on the same corridor (``problems/swarm_100k.toml``'s geometry) for N robots
    drawn from the same disc: build and solve medians, side by side in one run.

    Only the moments and rho* of the initial configuration depend on N; the optimal-control
    problem on G is the same size for every N.
    """
    import copy

    from .planner import plan as plan_mission
    from .problem import problem_from_dict

    base = _swarm_mission()
    rows = []
    print(f"{'N':>9} {'prepare+build [s]':>18} {'solve [s]':>10} {'total [s]':>10} {'iterations':>11} {'energy/N':>10}", file=out)
    for n in sizes:
        data = copy.deepcopy(base)
        data["robots"] = {"count": n, "seed": 2026, "disc": {"center": [0.0, 0.0], "radius": 3.0}}
        problem = problem_from_dict(data, source=f"<bench N={n}>")
        builds, solves, totals = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = plan_mission(problem)
            totals.append(time.perf_counter() - t0)
            builds.append(result.build_time)
            solves.append(result.solve_time)
        row = {"N": n, "build_s": float(np.median(builds)), "solve_s": float(np.median(solves)),
               "total_s": float(np.median(totals)), "iterations": result.iterations, "energy_per_robot": result.energy / n}
        rows.append(row)
        print(f"{n:>9} {row['build_s']:>18.3f} {row['solve_s']:>10.3f} {row['total_s']:>10.3f} {row['iterations']:>11} "
              f"{row['energy_per_robot']:>10.3f}", file=out)
    print(f"\nratio of total planning time, N = {sizes[-1]} over N = {sizes[0]}: "
          f"{rows[-1]['total_s'] / rows[0]['total_s']:.2f} (medians of {repeats})", file=out)
    return rows


def bench_missions(out=sys.stdout):
    """Plan and track every shipped mission; one row each (the figures of the planner issue)."""
    import pathlib

    from .planner import plan as plan_mission
    from .problem import load_problem
    from .tracking import track

    folder = pathlib.Path(__file__).resolve().parent.parent / "problems"
    print(f"{'mission':<16} {'N':>7} {'abstr.':>6} {'status':>8} {'energy':>12} {'build [s]':>9} {'solve [s]':>9} "
          f"{'realised/plan':>13} {'min clearance':>13} {'outside':>7} {'track [s]':>9}", file=out)
    rows = []
    for path in sorted(folder.glob("*.toml")):
        problem = load_problem(path)
        result = plan_mission(problem)
        t0 = time.perf_counter()
        run = track(problem, result)
        t_track = time.perf_counter() - t0
        rows.append({"mission": problem.name, "energy": result.energy, "ratio": run.energy_ratio,
                     "clearance": run.min_clearance, "outside": run.robots_outside})
        print(f"{problem.name:<16} {problem.n_robots:>7} {problem.abstraction[:5]:>6} {result.status:>8} "
              f"{result.energy:>12.6g} {result.build_time:>9.2f} {result.solve_time:>9.2f} {run.energy_ratio:>13.8f} "
              f"{run.min_clearance:>13.4g} {run.robots_outside:>7} {t_track:>9.1f}", file=out)
    return rows


def bench_geodesic(out=sys.stdout):
    """Free-space plans against the closed-form geodesic energy N W2^2 / T, for growing K."""
    from .geodesic import geodesic_energy
    from .planner import plan as plan_mission
    from .problem import problem_from_dict

    q0 = [[5, 5], [5, 4], [4, 3], [6, 7], [9, 6], [7, 8], [3, 4], [2, 7], [4, 4], [6, 9]]
    targets = {"covariance": ({"mu": [15.0, 2.0], "Sigma": [[0.6, 0.3], [0.3, 0.4]]}, [15.0, 2.0, 0.6, 0.3, 0.4]),
               "variance": ({"mu": [15.0, 0.0], "sigma": 0.4}, [15.0, 0.0, 0.4])}
    from .control import energy_rate
    from .geodesic import Geodesic

    print("The plan's affine-map parametrisation contains the geodesic, so its error is rounding for every K.\n"
          "For contrast, the last column interpolates g (Sigma) linearly between the same knots: a naive\n"
          "discretisation on G, whose exact energy (Simpson, 400 points per interval) converges like 1/K^2.", file=out)
    print(f"{'abstraction':<12} {'K':>4} {'plan energy':>16} {'N W2^2/T':>16} {'plan error':>11} {'g-linear error':>15}",
          file=out)
    for ab, (target, g1) in targets.items():
        for K in (1, 2, 5, 10, 20, 40):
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
            print(f"{ab:<12} {K:>4} {energy:>16.10f} {exact:>16.10f} {abs(energy - exact) / exact:>11.1e} "
                  f"{(lin - exact) / exact:>15.2e}", file=out)


def _swarm_mission():
    import pathlib
    import tomllib

    path = pathlib.Path(__file__).resolve().parent.parent / "problems" / "swarm_100k.toml"
    if path.exists():
        return tomllib.loads(path.read_text())
    raise FileNotFoundError(f"{path}: the benchmark uses the shipped swarm_100k mission's corridor")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m groupplan.bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="which", required=True)
    law = sub.add_parser("law", help="closed-form law vs the QP, and against a numpy copy at large N")
    law.add_argument("--repeats", type=int, default=7)
    law.add_argument("--large", type=int, default=1_000_000, help="N for the large-N row (default 10^6)")
    pl = sub.add_parser("plan", help="planning time at N = 10 and N = 10^6 on the same corridor")
    pl.add_argument("--repeats", type=int, default=5)
    pl.add_argument("--large", type=int, default=1_000_000, help="N for the large row (default 10^6)")
    sub.add_parser("missions", help="plan and track every shipped mission (status, energy, tracking)")
    sub.add_parser("geodesic", help="free-space plans vs the closed-form geodesic, for growing K")
    args = parser.parse_args(argv)
    if args.which == "law":
        bench_law(size_large=args.large, repeats=args.repeats)
    elif args.which == "plan":
        bench_plan((10, args.large), repeats=args.repeats)
    elif args.which == "missions":
        bench_missions()
    else:
        bench_geodesic()
    return 0


if __name__ == "__main__":
    sys.exit(main())
