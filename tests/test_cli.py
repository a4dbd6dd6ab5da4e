"""The command line as a user runs it: outputs written, exit codes, one-line errors."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_tunnel.toml"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "groupplan", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = run("plan", PAPER, "--out", out, "--json")
    return out, res


def test_plan_writes_everything_and_verifies(planned):
    out, res = planned
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["plan"]["status"] == "optimal"
    assert all(summary["verify"].values())
    for name in ("plan.json", "group.csv", "robots.csv", "run.npz", "snapshots.png", "group_state.png",
                 "animation.gif", "verify.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    rows = np.loadtxt(out / "robots.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 4 and set(np.unique(rows[:, 1]).astype(int)) == set(range(10))
    # the tracked positions at t = 2 are the plan's: mu = (15, 0), sigma = 0.4
    last = rows[rows[:, 0] == rows[:, 0].max()][:, 2:]
    assert np.allclose(last.mean(axis=0), [15, 0], atol=1e-6)
    assert np.var(last, axis=0).sum() == pytest.approx(0.4, abs=1e-6)
    verify = json.loads((out / "verify.json").read_text())
    assert verify["full_state_free"]["passed"] and verify["qp_vs_closed_form"]["value"] < 1e-8


def test_track_and_show_reuse_the_saved_plan(planned, tmp_path):
    out, _ = planned
    res = run("track", PAPER, "--plan", out, "--out", tmp_path, "--K-mu", "4", "--no-animation", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["energy_ratio"] == pytest.approx(1.0, abs=1e-6)
    # Euler with the same (velocity-holding) robots is exact too: robots move on straight lines
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "euler", "--integrator", "euler",
              "--no-figures", "--json")
    assert res.returncode == 0 and json.loads(res.stdout)["energy_ratio"] == pytest.approx(1.0, abs=1e-6)
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "drop", "--dropout", "1.0:half", "--no-figures")
    assert res.returncode == 2 and "--dropout must be TIME:FRACTION" in res.stderr
    res = run("show", tmp_path, "--problem", PAPER, "--no-animation")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "snapshots.png").exists()


def test_bad_input_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('abstraction = "covariance"\n[robots]\npositions = [[0, 0], [1, 0], [0, 1]]\nspeed = 3\n')
    res = run("plan", bad, "--out", tmp_path / "o")
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "Traceback" not in res.stderr
    assert str(bad) in res.stderr and "robots" in res.stderr


def test_solver_failure_exit_3_names_the_constraint(tmp_path):
    text = (ROOT / "problems" / "gather_spread.toml").read_text().replace("separation = 0.1", "separation = 0.3")
    text = text[:text.index("[[waypoints]]")] + text[text.index("[target]"):]
    path = tmp_path / "tight.toml"
    path.write_text(text)
    res = run("plan", path, "--out", tmp_path / "o", "--quiet")
    assert res.returncode == 3
    assert "Traceback" not in res.stderr
    assert "constraint" in res.stderr and "t = " in res.stderr


def test_missing_plan_file_is_bad_input(tmp_path):
    res = run("track", PAPER, "--plan", tmp_path / "nothing.json", "--out", tmp_path / "o")
    assert res.returncode == 2 and "cannot read the saved plan" in res.stderr


def test_verify_command_exit_status(planned):
    out, _ = planned
    res = run("verify", PAPER, "--plan", out, "--json", "--no-full-state")
    assert res.returncode == 0, res.stderr
    assert set(json.loads(res.stdout)) == {"qp_vs_closed_form", "null_space", "decoupling", "safety"}


def test_failed_check_exit_1(tmp_path):
    """30 % of the robots stuck: the others cannot realise the plan, and the safety check (energy
    realised/planned within 1 %) fails: exit 1, with the table saying which check."""
    res = run("plan", PAPER, "--out", tmp_path, "--stuck", "0.3", "--no-figures", "--quiet")
    assert res.returncode == 1
    assert "FAIL" in res.stdout and "safety" in res.stdout


def test_unwritable_output_is_bad_input(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = run("plan", PAPER, "--out", blocker / "out", "--quiet")
    assert res.returncode == 2 and "Traceback" not in res.stderr
