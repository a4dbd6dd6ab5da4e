"""Trajectories out: Crazyswarm CSVs read back by an independent polynomial evaluator, the knot
table, smoothing with its own checks, and the command line."""

import json
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
from numpy.polynomial import polynomial

import groupplan as gp

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def tunnel():
    mission = gp.missions.load("paper_tunnel")
    return mission, gp.plan(mission)


def read_crazyswarm(path):
    """An independent reader: the header's columns, then numpy's polyval per segment."""
    header = path.read_text().splitlines()[0].split(",")
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    col = {name: i for i, name in enumerate(header)}
    starts = np.concatenate([[0.0], np.cumsum(rows[:, col["Duration"]])])

    def position(t):
        j = min(int(np.searchsorted(starts, t, side="right") - 1), len(rows) - 1)
        tau = t - starts[j]
        return np.array([polynomial.polyval(tau, rows[j, [col[f"{a}^{k}"] for k in range(8)]]) for a in "xyz"])

    return header, rows, position


def test_crazyswarm_files_read_back_to_the_plan(tunnel, tmp_path):
    """Every robot's file, evaluated by numpy's polyval at 200 random times, gives the plan's
    robot_positions to 1e-9 m (the coefficients are written with 17 digits), at the chosen z."""
    mission, plan = tunnel
    report = gp.export.crazyswarm(plan, mission, tmp_path, z=1.5)
    assert report["files"] == [f"robot_{i:03d}.csv" for i in range(10)]
    times = np.random.default_rng(0).uniform(0, plan.T, 200)
    expected = plan.robot_positions(times)
    for i, name in enumerate(report["files"]):
        header, rows, position = read_crazyswarm(tmp_path / name)
        assert header == gp.export.CRAZYSWARM_HEADER.split(",") and header[0] == "Duration" and len(header) == 33
        assert rows.shape == (plan.K, 33) and np.isclose(rows[:, 0].sum(), plan.T, rtol=1e-12)
        got = np.array([position(t) for t in times])
        assert np.abs(got[:, :2] - expected[:, i]).max() <= 1e-9
        assert np.all(got[:, 2] == 1.5)


def test_a_subset_of_robots_and_the_knot_table(tunnel, tmp_path):
    mission, plan = tunnel
    report = gp.export.crazyswarm(plan, mission, tmp_path / "cs", robots=[7, 2])
    assert report["files"] == ["robot_002.csv", "robot_007.csv"]
    path = gp.export.knot_table(plan, mission, tmp_path / "knots.csv", robots=[2, 7])
    table = np.loadtxt(path, delimiter=",", skiprows=2)
    assert table.shape == ((plan.K + 1) * 2, 6)
    knots = plan.knot_positions()
    assert np.allclose(table[table[:, 1] == 7][:, 2:4], knots[:, 7], rtol=0, atol=1e-12)
    # the velocity column is the segment's: position(t_k) + h v = position(t_{k+1})
    rows7 = table[table[:, 1] == 7]
    assert np.allclose(rows7[:-1, 2:4] + np.diff(rows7[:, 0])[:, None] * rows7[:-1, 4:6], rows7[1:, 2:4], atol=1e-12)
    npz = gp.export.knot_table(plan, mission, tmp_path / "knots.npz")
    with np.load(npz) as z:
        assert z["position"].shape == (plan.K + 1, 10, 2)
    with pytest.raises(gp.InputError, match=r"robots must be robot indices in \[0, 9\]"):
        gp.export.crazyswarm(plan, mission, tmp_path / "x", robots=[12])


def test_smoothing_is_c2_close_to_the_plan_and_checked(tunnel, tmp_path):
    """Blends of half-width d at the knots: position and velocity continuous at every segment
    boundary (evaluated from the written coefficients), the deviation from the plan within the
    closed-form (5/32) |dv| d, and the report's dense-grid clearance and closest pair."""
    mission, plan = tunnel
    d = 0.01
    report = gp.export.crazyswarm(plan, mission, tmp_path, smooth=d)
    jump = report["max_velocity_jump"]
    assert report["max_deviation"] <= 5 / 32 * jump * d * (1 + 1e-9)
    # the acceleration, read back from every written file with numpy's polyder: the blend's peak
    # (15/16) |dv| / d (the smoothstep's slope 15/8 at its middle, over 2d) for the largest jump
    peak = 0.0
    for name in report["files"]:
        _, rows, _ = read_crazyswarm(tmp_path / name)
        for h, cx, cy in zip(rows[:, 0], rows[:, 1:9], rows[:, 9:17]):
            ax, ay = (polynomial.polyval(0.5 * h, polynomial.polyder(c, 2)) for c in (cx, cy))
            peak = max(peak, float(np.hypot(ax, ay)))
    assert peak == pytest.approx(15 / 16 * jump / d, rel=1e-6)
    assert report["max_acceleration"] == pytest.approx(peak, rel=1e-9)
    _, rows, _ = read_crazyswarm(tmp_path / "robot_004.csv")
    for a in (1, 9):  # x and y blocks
        c = rows[:, a:a + 8]
        ends = np.array([polynomial.polyval(h, ci) for h, ci in zip(rows[:, 0], c)])
        vel_ends = np.array([polynomial.polyval(h, polynomial.polyder(ci)) for h, ci in zip(rows[:, 0], c)])
        assert np.allclose(ends[:-1], c[1:, 0], atol=1e-9)
        assert np.allclose(vel_ends[:-1], c[1:, 1], atol=1e-7)
    # the command line refuses a closest pair below the separation: so must this
    assert report["min_clearance"] > 0 and report["closest_pair"] >= mission.constraints.separation
    # a subset is checked against every robot (exports in batches add up): robot 0 alone, one of
    # the plan's closest pair, still sees robot 1 (alone it had no pair: infinity)
    i, j = plan.closest_pair()["pair"]
    alone = gp.export.crazyswarm(plan, mission, tmp_path / "alone", smooth=d, robots=[i])
    exported = gp.export.crazyswarm(plan, mission, tmp_path / "pair", smooth=d, robots=[i, j])
    assert alone["closest_pair"] == pytest.approx(exported["closest_pair"], abs=1e-12)
    assert alone["closest_pair"] < 1.1 * mission.constraints.separation
    with pytest.raises(gp.InputError, match="smooth must be a blend half-width"):
        gp.export.crazyswarm(plan, mission, tmp_path, smooth=1.0)
    # a blend of 1e-300 s wrote coefficients of inf (the tau^6 one grows like 1 / d^5) and exit 0
    with pytest.raises(gp.InputError, match=r"smooth must be a blend half-width in \[5e-05, 0.025\] s"):
        gp.export.crazyswarm(plan, mission, tmp_path, smooth=1e-300)


@pytest.mark.slow  # plans and tracks (or runs the command line twice): a few seconds
def test_export_command(tmp_path):
    out = tmp_path / "planned"
    res = subprocess.run([sys.executable, "-m", "groupplan", "plan", ROOT / "problems" / "paper_tunnel.toml", "--out",
                          out, "--no-track", "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    res = subprocess.run([sys.executable, "-m", "groupplan", "export", out, "--out", tmp_path / "cs", "--robots",
                          "0,3-4"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "cs").iterdir()) == ["robot_000.csv", "robot_003.csv", "robot_004.csv"]
    assert "largest velocity jump" in res.stdout
    res = subprocess.run([sys.executable, "-m", "groupplan", "export", out, "--out", tmp_path / "x", "--robots",
                          "0,a"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "--robots must be indices" in res.stderr
    assert json.loads((out / "plan.json").read_text())["mission"]["robot_radius"] == 0.1


@pytest.mark.slow  # plans obstacle_field: a few seconds
def test_an_export_replaces_an_earlier_one_and_an_unsafe_one_is_not_left(tunnel, tmp_path, cli):
    """Exporting into a folder another export used left that export's robots beside the new
    ones (robots 5-9 of a 10-robot plan beside a 5-robot one: a loader that globs the folder flies
    two missions); now the folder holds this export's robots only, and nothing else in it is
    touched. A smoothed export that breaks a promise (exit 1) leaves no robot files behind."""
    mission, plan = tunnel
    out = tmp_path / "cs"
    gp.export.crazyswarm(plan, mission, out)
    (out / "notes.txt").write_text("mine")
    gp.export.crazyswarm(plan, mission, out, robots=[2])
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "robot_002.csv"]
    # obstacle_field blended over +-0.05 s (half its knot spacing) cuts a corner 1.2 cm into an obstacle
    from groupplan.results import prepare_folder, write_plan

    field = gp.missions.load("obstacle_field")
    folder = tmp_path / "planned"
    write_plan(gp.plan(field), field, prepare_folder(folder))
    code, _, err = cli("export", folder, "--out", out, "--smooth", "0.05")
    assert code == 1 and "break a promise" in err and "their files were removed" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("spec, named", [
    ("0-99999999999", "is not a robot index or an increasing range"),  # expanded first: MemoryError (exit 4)
    ("", "must be indices and ranges"),  # exported every robot
    ("5-3", "is not a robot index or an increasing range"),  # an empty range, silently nothing
    ("0,0", "more than once"),
    ("10", "in [0, 9]"),
    ("-1", "must be indices"),
    ("\u0661", "must be indices"),  # ARABIC-INDIC DIGIT ONE: int() reads it, and it was robot 1
    ("0-\u0663", "must be indices"),
])
def test_export_robot_lists_are_checked_before_they_are_expanded(spec, named):
    from groupplan.cli import _robot_list

    assert _robot_list("0,3-4, 9", 10) == [0, 3, 4, 9]
    with pytest.raises(gp.InputError, match=re.escape(named)):
        _robot_list(spec, 10)


def test_export_altitude_and_yaw_are_checked(tmp_path):
    mission = gp.missions.load("paper_tunnel")
    plan = gp.plan(mission)
    with pytest.raises(gp.InputError, match="z .* must have magnitude <= 1e"):
        gp.export.crazyswarm(plan, mission, tmp_path, z=1e300)
    with pytest.raises(gp.InputError, match="yaw .* must be <= 6.28"):
        gp.export.crazyswarm(plan, mission, tmp_path, yaw=100.0)


@pytest.fixture(scope="module")
def smoothed_default(tunnel, tmp_path_factory):
    """The smoothed export of robots 2 and 5 with check_smoothed's default blocks and pair
    method, made once for the three ways compared with it below."""
    mission, plan = tunnel
    return gp.export.crazyswarm(plan, mission, tmp_path_factory.mktemp("ref"), smooth=0.01, robots=[2, 5])


@pytest.mark.xdist_group("smoothed_default")  # the three ways share a worker: the default export is made once
@pytest.mark.parametrize("brute_pairs, block", [(0, 7), (10**9, 7), (0, 10**9)])
def test_the_dense_check_is_the_same_in_blocks_and_by_k_d_tree(tunnel, smoothed_default, tmp_path, monkeypatch,
                                                               brute_pairs, block):
    """check_smoothed takes its instants in blocks and the closest pair by one array operation
    (small N) or a k-d tree an instant (large N): every way gives the same figures as the
    default, to the last bit (the same minima over the same positions). The closest pair is
    also the brute-force minimum over every pair at every instant, computed here from the
    written files' coefficients."""
    mission, plan = tunnel
    ref = smoothed_default
    monkeypatch.setattr(gp.export, "CHECK_BRUTE_PAIRS", brute_pairs)
    monkeypatch.setattr(gp.export, "CHECK_BLOCK_POSITIONS", block)
    got = gp.export.crazyswarm(plan, mission, tmp_path / "got", smooth=0.01, robots=[2, 5])
    for key in ("max_deviation", "min_clearance", "closest_pair", "max_acceleration"):
        assert got[key] == ref[key], key
    ids, durations, coefs = gp.export.segments(plan, mission.q0, smooth=0.01)
    mids = np.cumsum(durations)[0::2][:-1] + 0.5 * durations[1::2]
    times = np.union1d(np.linspace(0.0, plan.T, plan.K * 40 + 1), mids)
    p = gp.export.evaluate_segments(durations, coefs, times)  # (M, N, 2)
    d = np.linalg.norm(p[:, [2, 5], None] - p[:, None], axis=-1)
    d[:, 0, 2] = d[:, 1, 5] = np.inf
    assert ref["closest_pair"] == pytest.approx(float(d.min()), rel=1e-12)


def test_a_saved_plan_that_breaks_its_own_promise_is_not_exported(tunnel, tmp_path, cli):
    """export wrote Crazyswarm files for a saved plan whose robots leave the corridor (a knot in
    the tunnel moved 1.5 m sideways, the plan otherwise self-consistent); with --smooth it blamed
    the smoothing. The plan's free space (and separation) are checked first now: exit 1 naming
    the check, and no file written."""
    import copy

    from groupplan import results
    from groupplan.planner import exact_energy

    mission, plan = tunnel
    bad = copy.copy(plan)
    bad.mu = plan.mu.copy()
    k = int(np.argmin(np.abs(plan.mu[:, 0] - 12.5)))
    bad.mu[k, 1] += 1.5
    bad.energy = exact_energy(bad.times, bad.mu, bad.Phi, bad.Sigma0, bad.n_robots)
    (tmp_path / "plan").mkdir()
    results.write_plan(bad, mission, tmp_path / "plan")
    for extra in ((), ("--smooth", "0.01")):
        code, out, err = cli("export", tmp_path / "plan", "--out", tmp_path / "cs", *extra)
        assert code == 1 and "plan_free_space" in err and err.count("\n") == 1, (code, err)
        assert not list((tmp_path / "cs").glob("*.csv")) if (tmp_path / "cs").exists() else True
    (tmp_path / "good").mkdir()
    results.write_plan(plan, mission, tmp_path / "good")
    code, out, err = cli("export", tmp_path / "good", "--out", tmp_path / "ok")
    assert code == 0 and len(list((tmp_path / "ok").glob("robot_*.csv"))) == mission.n_robots
