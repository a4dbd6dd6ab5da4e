"""From planning code to robots: an L-corridor mission built from numpy arrays, planned, re-planned
from a perturbed start on the same built program, flown by a 100 Hz controller against a simulated
swarm whose positions are measured with noise, and exported as Crazyswarm trajectories.

    python examples/l_corridor_controller.py --out out/l_corridor

Units: metres, seconds.
"""

import argparse
import pathlib
import time

import numpy as np

import groupplan as gp


def l_mission():
    """Ten drones (radius 0.1 m) in the first leg of an L-shaped corridor, to the top of the second."""
    q0 = np.array([[0.8 + 0.6 * i, 1.0 + 0.8 * j] for i in range(5) for j in range(2)])
    corridor = [np.array([[0.0, 0.0], [11.0, 0.0], [11.0, 3.0], [0.0, 3.0]]),   # along x
                np.array([[7.0, 0.0], [11.0, 0.0], [11.0, 10.0], [7.0, 10.0]])]  # then up
    ws = gp.Workspace(bounds=[[0.0, 11.0], [0.0, 10.0]], corridor=corridor)
    return gp.Mission(q0, gp.Target(mu=[9.0, 8.0], Sigma=np.diag([0.4, 0.4])), 3.0, ws,
                      robot_radius=0.1, constraints=gp.Constraints(separation=0.3),
                      solver=gp.SolverOptions(intervals=12), name="l_corridor")


def fly(mission, plan, *, rate=100.0, noise=0.01, seed=0):
    """The controller at ``rate`` Hz against simulated robots that hold the commanded velocity for
    one period; the controller sees every position with Gaussian noise of std ``noise`` (m)."""
    rng = np.random.default_rng(seed)
    ctrl = gp.Controller(plan, gains=gp.Gains(2.0, 2.0))
    Tc = 1.0 / rate
    steps = int(round(plan.T / Tc))
    q = mission.q0.copy()
    clearance, closest, step_us = np.inf, np.inf, []
    from scipy.spatial.distance import pdist

    for k in range(steps):
        measured = q + rng.normal(scale=noise, size=q.shape)
        t0 = time.perf_counter()
        u = ctrl.step(k * Tc, measured)
        step_us.append((time.perf_counter() - t0) * 1e6)
        q = q + Tc * u
        clearance = min(clearance, float(mission.workspace.clearance(q, mission.robot_radius).min()))
        closest = min(closest, float(pdist(q).min()))
    final = gp.group_state(q)
    return {"final_mean_error": float(np.linalg.norm(final.mu - mission.target.mu)),
            "final_Sigma_error": float(np.abs(final.Sigma - mission.target.Sigma).max()),
            "min_clearance": clearance, "closest_pair": closest,
            "step_median_us": float(np.median(step_us)), "step_p99_us": float(np.percentile(step_us, 99))}


def run(out_dir=None):
    mission = l_mission()
    ocp = gp.GroupOCP(mission)
    plan = ocp.solve()
    rng = np.random.default_rng(1)
    moved = ocp.solve(start=mission.q0 + rng.normal(scale=0.03, size=mission.q0.shape))
    numbers = {"energy": plan.energy, "replanned_energy": moved.energy, "builds": ocp.builds,
               "replan_rebuilt": moved.info["rebuilt"], "closest_planned": plan.closest_pair()["distance"]}
    numbers.update(fly(mission, plan))
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        report = gp.export.crazyswarm(plan, mission, out / "crazyswarm", z=1.0)
        numbers["files"] = [str(out / "crazyswarm" / f) for f in report["files"]]
        numbers["max_velocity_jump"] = report["max_velocity_jump"]
    return numbers


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/l_corridor", help="folder for the Crazyswarm CSVs")
    args = parser.parse_args(argv)
    numbers = run(args.out)
    for key, value in numbers.items():
        if key != "files":
            print(f"{key:>20}: {value}")
    return numbers


if __name__ == "__main__":
    main()
