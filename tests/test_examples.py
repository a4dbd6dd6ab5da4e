"""The example scripts, run as a user would (headless), with their key numbers asserted."""

import importlib.util
import pathlib

import numpy as np
import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.xdist_group("figures")  # the examples that draw share a worker: matplotlib loads once
def test_paper_tunnel(tmp_path):
    """Sec. 4.1: mu(0) = (5.1, 5.7), sigma(0) = 7.3; (10, 0, 0.4) at 1 s, (15, 0, 0.4) at 2 s;
    the paper's radius is 2 at 1 s (sqrt(10 * 0.4)), the tight one sqrt(2.10 * 0.4) = 0.92."""
    n = load("paper_tunnel").run(tmp_path)
    assert np.allclose(n["mu0"], [5.1, 5.7]) and n["sigma0"] == pytest.approx(7.3)
    assert np.allclose(n["g_at_1s"], [10, 0, 0.4], atol=1e-6)
    assert np.allclose(n["g_at_2s"], [15, 0, 0.4], atol=1e-6)
    assert n["paper_radius_at_1s"] == pytest.approx(2.0, abs=1e-6)
    assert n["tight_radius_at_1s"] == pytest.approx(np.sqrt(2.0959 * 0.4), abs=1e-4)
    assert n["min_margin_paper_circle"] > 0 and n["min_circle_clearance"] > 0
    assert n["min_wall_clearance"] > 0  # no recorded robot touches the tunnel walls
    assert (tmp_path / "paper_tunnel.png").stat().st_size > 10_000


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_stabilize(tmp_path):
    rows = load("stabilize").run(tmp_path, runs=3)
    for r in rows:
        assert r["final_error"] <= 1e-4
        assert r["max_V_increase"] <= 1e-12 * r["V0"]
        assert r["worst_distance"] <= r["prop2_bound"]
    assert (tmp_path / "stabilize.png").exists()


@pytest.mark.xdist_group("figures")  # the examples that draw share a worker: matplotlib loads once
def test_track_ellipse(tmp_path):
    n = load("track_ellipse").run(tmp_path)
    assert n["error_0"] > 0.5  # it really starts displaced
    assert n["error_1s"] <= 0.1 * n["error_0"]  # exp(-3) = 0.05
    assert n["error_end"] <= 5e-3
    assert n["consistency"] <= 1e-6  # the reference's rate is its derivative
    assert (tmp_path / "track_ellipse.png").exists() and (tmp_path / "track_ellipse_g.png").exists()


@pytest.mark.slow  # executes or tracks whole runs: over a second
def test_faults():
    rows = load("faults").run()
    assert rows["stuck 20%"]["error"] <= 1e-4
    assert rows["nominal tracking"]["error"] <= 1e-10
    assert 1e-3 < rows["noise 0.02 + delay 3"]["error"] <= 0.05
    assert rows["dropout 25% at 3 s"]["jump"] > 0.05 and rows["dropout 25% at 3 s"]["error"] <= 1e-4


def test_readme_library_snippet_runs():
    """README's library example is run as written (its own asserts are part of the test)."""
    import re

    text = (EXAMPLES.parent / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has a python example"
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102 - the project's own README
    assert namespace["run"].passed and namespace["plan"].success


def test_l_corridor_controller(tmp_path):
    """The planning-code-to-robots example: built from numpy arrays, re-planned without a rebuild,
    flown at 100 Hz with 1 cm measurement noise (on target to 2 mm, inside the free space; the
    separation, tight in the plan, dips by at most 2 mm under the noise), and its Crazyswarm files
    read back to the plan within 1e-9 m by numpy's polynomial evaluator."""
    from numpy.polynomial import polynomial

    import groupplan as gp

    ex = load("l_corridor_controller")
    n = ex.run(tmp_path)
    assert n["builds"] == 1 and not n["replan_rebuilt"]
    assert n["final_mean_error"] <= 2e-3 and n["min_clearance"] > 0
    assert n["closest_pair"] >= 0.3 - 2e-3 and n["closest_planned"] >= 0.3 - 1e-9
    assert n["step_median_us"] < 1000  # >= 1 kHz
    mission = ex.l_mission()
    plan = gp.plan(mission)
    times = np.linspace(0, plan.T, 37)
    expected = plan.robot_positions(times)
    for i, path in enumerate(sorted(n["files"])):
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        starts = np.concatenate([[0.0], np.cumsum(rows[:, 0])])
        for t, want in zip(times, expected[:, i]):
            j = min(int(np.searchsorted(starts, t, side="right") - 1), len(rows) - 1)
            got = [polynomial.polyval(t - starts[j], rows[j, 1 + 8 * a:9 + 8 * a]) for a in (0, 1)]
            assert np.abs(np.array(got) - want).max() <= 1e-9


@pytest.mark.slow  # plans and tracks an obstacle_field variant: several seconds
def test_obstacle_field_variants():
    """Variant 4 is the planner test's moved obstacle field (the same obstacles and separation,
    drawn from the example's seed): the example builds it, and variant 10 plans from the first
    route and is tracked with every promise kept."""
    example = load("obstacle_field_variants")
    four = example.variant(4)
    assert four.constraints.separation == pytest.approx(0.252)
    assert [o.centre.tolist() for o in four.workspace.obstacles[:2]] == [[5.474, 4.769], [9.103, 8.476]]
    rows = example.run([10])
    assert rows[0]["passed"] and rows[0]["routes"] == 1 and rows[0]["status"] == "optimal"
