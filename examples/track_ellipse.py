"""A rotating, stretching ellipse tracked by the covariance abstraction (eq. 13, 24-27).

The reference turns the ellipse by 90 degrees and stretches its long axis 4x while its centre moves on
an arc of radius 10; the robots start displaced from it (mu off by (1, -1), Sigma 1.5x too large) and the
feedback K_mu = 3 I, k_sigma = 3 pulls them on. Prints the tracking error at the start, after
1 s and at the end, and the energy spent.

    python examples/track_ellipse.py --out out
"""

import argparse
import pathlib

import numpy as np

import groupplan as gp

T_FINAL = 4.0


def ellipse(t):
    """(mu, Sigma, mu_dot, Sigma_dot) of the reference at time t."""
    th, dth = 0.5 * np.pi * t / T_FINAL, 0.5 * np.pi / T_FINAL
    a, da = 0.4 + 1.2 * t / T_FINAL, 1.2 / T_FINAL
    b = 0.15
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    dR = dth * np.array([[-np.sin(th), -np.cos(th)], [np.cos(th), -np.sin(th)]])
    D, dD = np.diag([a, b]), np.diag([da, 0.0])
    S = R @ D @ R.T
    dS = dR @ D @ R.T + R @ dD @ R.T + R @ D @ dR.T
    mu = np.array([10.0 * np.sin(t / 2.5), 10.0 * (1 - np.cos(t / 2.5))])
    dmu = np.array([4.0 * np.cos(t / 2.5), 4.0 * np.sin(t / 2.5)])
    return mu, S, dmu, dS


def reference():
    def g(t):
        mu, S, _, _ = ellipse(t)
        return np.r_[mu, S[0, 0], S[0, 1], S[1, 1]]

    def g_dot(t):
        _, _, dmu, dS = ellipse(t)
        return np.r_[dmu, dS[0, 0], dS[0, 1], dS[1, 1]]

    return gp.FunctionReference(g, g_dot, d=2, abstraction="covariance")


def run(out_dir=None, *, n_robots=300, seed=1):
    rng = np.random.default_rng(seed)
    ref = reference()
    mu0, S0, _, _ = ellipse(0.0)
    q0 = mu0 + rng.normal(size=(n_robots, 2)) @ np.linalg.cholesky(S0).T
    faults = gp.Faults(initial_offset=[1.0, -1.0], initial_scale=np.sqrt(1.5))  # Sigma 1.5x
    result = gp.simulate(q0, gp.Track(ref, gp.Gains(3.0, 3.0, d=2, abstraction="covariance")), T_FINAL,
                         control_period=0.01, faults=faults)
    err = np.array([np.abs(result.g[k] - ref(t)).max() for k, t in enumerate(result.t)])
    k1 = int(round(1.0 / 0.01))
    numbers = {"error_0": float(err[0]), "error_1s": float(err[k1]), "error_end": float(err[-1]),
               "energy": result.energy_total, "min_margin": result.min_margin,
               "consistency": ref.check_consistency(np.linspace(0, T_FINAL, 9))}
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        gp.plot.snapshot_figure(result, count=6, reference=ref, title="Tracking a rotating, stretching ellipse").savefig(
            out / "track_ellipse.png", dpi=120)
        gp.plot.group_state_figure(result, reference=ref).savefig(out / "track_ellipse_g.png", dpi=110)
    return numbers


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="folder for the figures")
    args = parser.parse_args(argv)
    numbers = run(args.out)
    for key, value in numbers.items():
        print(f"{key:>12}: {value:.6g}")
    return numbers


if __name__ == "__main__":
    main()
