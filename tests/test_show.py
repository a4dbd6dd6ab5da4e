"""Figures of a plan without a tracked run (`groupplan plan --no-track`, then `groupplan show`)."""

import numpy as np

import groupplan as gp


def test_the_plan_figure_draws_the_planned_robots_where_the_plan_puts_them(tmp_path):
    """plan_figure's robots at each of its instants are the plan's own affine map of the start
    (Plan.robot_positions, an independent path: mu(t) + Phi(t) (q_i - mu_0)); at t = 0 they are
    the mission's robots themselves, at T the plan's final positions. Exact to rounding (1e-12 m)."""
    mission = gp.missions.load("paper_tunnel")
    plan = gp.plan(mission)
    fig = gp.plot.plan_figure(plan, mission.q0, workspace=mission.workspace, target=mission.target, count=5)
    ax = fig.axes[0]
    drawn = [c.get_offsets() for c in ax.collections if c.get_label() == "planned robots" or c.get_label().startswith("_")]
    drawn = [d for d in drawn if len(d) == mission.n_robots]
    assert len(drawn) == 5
    assert np.allclose(drawn[0], mission.q0, rtol=0, atol=1e-12)
    expected = plan.robot_positions(np.linspace(0.0, plan.T, 5), mission.q0)
    for d, e in zip(drawn, expected):
        assert np.allclose(d, e, rtol=0, atol=1e-12)
    fig.savefig(tmp_path / "plan.png")
    assert (tmp_path / "plan.png").stat().st_size > 10_000
