"""The paper's tunnel example (sec. 4.1, Fig. 2), reproduced.

Ten robots gather in 1 s into a circle of radius 2 about (10, 0) in front of a tunnel, then pass
it in 1 s to (15, 0), with the paper's two constant vector fields on the 3-D group manifold
[mu, sigma] and every robot running eq. (34).

The paper does not give the tunnel's geometry. Here it is the strip 12 <= x <= 13 between walls
at y = +-2.2: the paper's circle of radius sqrt(N sigma) = 2 passes it with 0.2 to spare; the
circle of radius sqrt(rho* sigma) (rho* = 2.10, docs/design.md sec. 5), which holds every robot just as
surely, has radius 0.92 and would pass a tunnel less than half as wide.

    python examples/paper_tunnel.py --out out
"""

import argparse
import pathlib

import numpy as np

import groupplan as gp

Q0 = np.array([[5, 5], [5, 4], [4, 3], [6, 7], [9, 6], [7, 8], [3, 4], [2, 7], [4, 4], [6, 9]], dtype=float)
TUNNEL_X = (12.0, 13.0)
TUNNEL_HALF_WIDTH = 2.2
WALLS = [
    [(TUNNEL_X[0], TUNNEL_HALF_WIDTH), (TUNNEL_X[1], TUNNEL_HALF_WIDTH), (TUNNEL_X[1], 4.0), (TUNNEL_X[0], 4.0)],
    [(TUNNEL_X[0], -4.0), (TUNNEL_X[1], -4.0), (TUNNEL_X[1], -TUNNEL_HALF_WIDTH), (TUNNEL_X[0], -TUNNEL_HALF_WIDTH)],
]


def paper_reference():
    """The two constant fields of sec. 4.1 as a piecewise-constant reference on [mu, sigma]."""
    g0 = gp.group_state(Q0, "variance").vector
    return gp.PiecewiseConstantField([0.0, 1.0, 2.0], [g0, [10.0, 0.0, 0.4], [15.0, 0.0, 0.4]], d=2,
                                     abstraction="variance")


def worst_wall_clearance(result):
    """Smallest distance from a recorded robot inside the tunnel's x-range to a wall (> 0: clear)."""
    x, y = result.positions[..., 0], result.positions[..., 1]
    inside = (x >= TUNNEL_X[0]) & (x <= TUNNEL_X[1])
    return float(np.min(TUNNEL_HALF_WIDTH - np.abs(y[inside]))) if inside.any() else np.inf


def run(out_dir=None, *, dt=1e-3, control_period=0.01):
    """Simulate the example; write the figure if ``out_dir``; return the key numbers."""
    ref = paper_reference()
    result = gp.simulate(Q0, gp.Track(ref), 2.0, control_period=control_period, dt=dt, bound="paper")
    rho_star = gp.containment_rho(Q0, "variance", "invariant")
    k1 = int(round(1.0 / control_period))
    sigma = result.g[:, 2]
    circle_margin = np.sqrt(len(Q0) * sigma) - np.max(
        np.linalg.norm(result.positions - result.g[:, None, :2], axis=2), axis=1)
    numbers = {
        "mu0": result.g[0, :2].tolist(),
        "sigma0": float(result.g[0, 2]),
        "g_at_1s": result.g[k1].tolist(),
        "g_at_2s": result.g[-1].tolist(),
        "rho_star": rho_star,
        "paper_radius_at_1s": float(np.sqrt(len(Q0) * sigma[k1])),
        "tight_radius_at_1s": float(np.sqrt(rho_star * sigma[k1])),
        "min_margin_paper_circle": result.min_margin,
        "min_circle_clearance": float(circle_margin.min()),
        "min_wall_clearance": worst_wall_clearance(result),
        "energy": result.energy_total,
    }
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        fig = gp.plot.snapshot_figure(
            result, count=8, obstacles=WALLS,
            rhos={"paper: radius sqrt(N sigma)": float(len(Q0)), f"tight: radius sqrt(rho* sigma), rho* = {rho_star:.2f}": rho_star},
            title="Paper sec. 4.1: 10 robots through a tunnel, eq. (34)")
        fig.savefig(out / "paper_tunnel.png", dpi=130)
        numbers["figure"] = str(out / "paper_tunnel.png")
    return numbers


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out", help="folder for the figure (default: out)")
    args = parser.parse_args(argv)
    numbers = run(args.out)
    for key, value in numbers.items():
        print(f"{key:>26}: {value}")
    return numbers


if __name__ == "__main__":
    main()
