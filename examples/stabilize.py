"""Stabilisation to a point of G (eq. 20-23, Proposition 3) from random initial configurations.

Each run starts 200 robots at a random cloud and drives (mu, Sigma) to one target with
K_mu = 2 I, k_sigma = 2 under the decoupled law (eq. 13). Prints, per run, the final error, the
largest increase of the Lyapunov function V of eq. (31) (<= 0: never increases) and the worst
distance of a robot from the target mean against Proposition 2's bound.

    python examples/stabilize.py --runs 10 --out out
"""

import argparse
import pathlib

import numpy as np

import groupplan as gp

TARGET = np.array([0.0, 0.0, 2.0, 0.8, 1.0])  # mu = (0, 0), Sigma = [[2, .8], [.8, 1]]


def run(out_dir=None, *, runs=10, n_robots=200, t_final=8.0, seed=0):
    rng = np.random.default_rng(seed)
    behaviour = gp.Stabilize(TARGET, gp.Gains(2.0, 2.0, d=2, abstraction="covariance"), d=2, abstraction="covariance")
    rows = []
    last = None
    for _ in range(runs):
        M = rng.normal(size=(2, 2)) * rng.uniform(0.3, 4.0)
        q0 = rng.normal(size=(n_robots, 2)) @ M + rng.uniform(-30, 30, size=2)
        result = gp.simulate(q0, behaviour, t_final, control_period=0.01, record=n_robots)
        V = behaviour.lyapunov(result.g)
        # Proposition 2 with M_mu, M_sigma from V(0): |q_i - mu_d| <= sqrt(N (s1d + s3d + 2 sqrt(2 L))) + sqrt(2 L)
        L = V[0]
        bound = np.sqrt(n_robots * (TARGET[2] + TARGET[4] + 2 * np.sqrt(2 * L))) + np.sqrt(2 * L)
        worst = np.linalg.norm(result.positions - TARGET[:2], axis=2).max()
        rows.append({"final_error": float(np.abs(result.g[-1] - TARGET).max()),
                     "max_V_increase": float(np.diff(V).max()), "V0": float(V[0]),
                     "worst_distance": float(worst), "prop2_bound": float(bound),
                     "energy": result.energy_total})
        last = result
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        fig = gp.plot.group_state_figure(last, reference=lambda t: TARGET)
        fig.savefig(out / "stabilize.png", dpi=110)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--out", default=None, help="folder for a figure of the last run")
    args = parser.parse_args(argv)
    rows = run(args.out, runs=args.runs)
    print(f"{'final error':>12} {'max dV':>10} {'worst |q-mu_d|':>15} {'Prop. 2 bound':>14} {'energy':>10}")
    for r in rows:
        print(f"{r['final_error']:>12.2e} {r['max_V_increase']:>10.2e} {r['worst_distance']:>15.2f} "
              f"{r['prop2_bound']:>14.2f} {r['energy']:>10.1f}")
    return rows


if __name__ == "__main__":
    main()
