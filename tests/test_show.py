"""Figures of a plan without a tracked run (`groupplan plan --no-track`, then `groupplan show`)."""

import numpy as np

import groupplan as gp


def test_the_plan_figure_draws_the_planned_robots_where_the_plan_puts_them(tmp_path):
    """plan_figure's robots at each of its instants are the plan's own affine map of the start
    mu(t) + Phi(t) (q_i - mu_0), recomputed here from the knots by linear interpolation; at t = 0
    they are the mission's robots themselves. Exact to rounding (1e-12 m)."""
    mission = gp.missions.load("paper_tunnel")
    plan = gp.plan(mission)
    fig = gp.plot.plan_figure(plan, mission.q0, workspace=mission.workspace, target=mission.target, count=5)
    ax = fig.axes[0]
    drawn = [c.get_offsets() for c in ax.collections
             if c.get_label() == "planned robots" or c.get_label().startswith("_")]
    drawn = [d for d in drawn if len(d) == mission.n_robots]
    assert len(drawn) == 5
    assert np.allclose(drawn[0], mission.q0, rtol=0, atol=1e-12)
    # mu(t) + Phi(t) (q_i - mu_0), mu and Phi linear between the knots, interpolated here entry by
    # entry (np.interp) rather than by the plan's own robot_positions, which the figure calls
    times = np.linspace(0.0, plan.T, 5)
    mu = np.stack([np.interp(times, plan.times, plan.mu[:, i]) for i in range(2)], axis=1)
    Phi = np.stack([[np.interp(times, plan.times, plan.Phi[:, i, j]) for j in range(2)]
                    for i in range(2)]).transpose(2, 0, 1)
    dev = mission.q0 - mission.q0.mean(axis=0)
    for k, d in enumerate(drawn):
        assert np.allclose(d, mu[k] + dev @ Phi[k].T, rtol=0, atol=1e-12)
    fig.savefig(tmp_path / "plan.png")
    assert (tmp_path / "plan.png").stat().st_size > 10_000


def test_track_replan_writes_the_group_state_and_every_robots_last_position(tmp_path):
    """`track --replan` wrote summary.json only. Now group.csv (the counted robots' group state
    at every control instant) and final.csv (every robot's last position, and whether it was still
    counted). Checked against each other and the summary: the last row of group.csv is the
    abstraction's moments of the counted robots in final.csv (a recomputation from the positions,
    1e-9 m), and the robots not counted are the ones the summary says were declared lost. (The
    run loses 2 of 10 robots, so it exits 1: a lost robot breaks the 'robots' promise.)"""
    import json
    import subprocess
    import sys

    mission = gp.missions.load("paper_tunnel")
    res = subprocess.run([sys.executable, "-m", "groupplan", "track", str(gp.missions.path("paper_tunnel")),
                          "--replan", "0.5", "--dropout", "1.0:0.2", "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and "2 robots lost" in res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["files"] == ["group.csv", "final.csv"]
    group = np.loadtxt(tmp_path / "group.csv", delimiter=",", skiprows=2)
    final = np.loadtxt(tmp_path / "final.csv", delimiter=",", skiprows=2)
    assert final.shape == (mission.n_robots, 4)
    lost = sorted(int(r) for _, r, kind in summary["execute"]["detections"] if kind == "lost")
    assert sorted(np.flatnonzero(final[:, 3] == 0).tolist()) == lost
    counted = final[final[:, 3] == 1, 1:3]
    mu = counted.mean(axis=0)
    Sigma = (counted - mu).T @ (counted - mu) / len(counted)  # the paper's moments (1/N)
    assert np.allclose(group[-1, 1:], mission.abstraction.pack(mu, Sigma), rtol=0, atol=1e-9)
    assert group[-1, 0] == mission.T
