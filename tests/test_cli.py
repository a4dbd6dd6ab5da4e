"""The command line as a user runs it: outputs written whole, honest exit codes, one-line errors."""

import json
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

import groupplan as gp

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_tunnel.toml"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "groupplan", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def last_line(res):
    return res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ""


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = run("plan", PAPER, "--out", out, "--json")
    return out, res


@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_plan_writes_everything_and_verifies(planned):
    out, res = planned
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["plan"]["status"] == "optimal" and summary["track"]["passed"]
    assert all(summary["verify"].values())
    for name in ("plan.json", "group.csv", "robots.csv", "run.npz", "snapshots.png", "group_state.png",
                 "animation.gif", "verify.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert set(json.loads((out / "summary.json").read_text())["files"]) == {p.name for p in out.iterdir()} - {"summary.json"}
    assert (out / "robots.csv").read_text().splitlines()[1] == "t,robot,x,y"
    rows = np.loadtxt(out / "robots.csv", delimiter=",", skiprows=2)
    assert rows.shape[1] == 4 and set(np.unique(rows[:, 1]).astype(int)) == set(range(10))
    # the tracked positions at t = 2 are the plan's: mu = (15, 0), sigma = 0.4
    last = rows[rows[:, 0] == rows[:, 0].max()][:, 2:]
    assert np.allclose(last.mean(axis=0), [15, 0], atol=1e-9)
    assert np.var(last, axis=0).sum() == pytest.approx(0.4, abs=1e-9)
    plan = json.loads((out / "plan.json").read_text())
    assert plan["format"] == "groupplan.plan/2" and plan["mission"]["name"] == "paper_tunnel"
    assert not list(out.glob(".groupplan-*"))  # no temporary file left behind


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_track_and_show_reuse_the_saved_plan(planned, tmp_path):
    out, _ = planned
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "k4", "--K-mu", "4", "--no-animation", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["track"]["energy_ratio"] == pytest.approx(1.0, abs=1e-9)
    # the integrator matters for robots that hold the group state only: with the default velocity
    # hold it was accepted and ignored (energy ratio 1 to 1e-9 either way)
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "euler", "--integrator", "euler", "--no-figures")
    assert res.returncode == 2 and "--integrator: only with --hold group" in res.stderr
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "euler", "--hold", "group", "--integrator", "euler",
              "--no-figures", "--json")
    assert res.returncode in (0, 1) and json.loads(res.stdout)["track"]["energy_ratio"] == pytest.approx(1.0, abs=1e-2)
    res = run("track", PAPER, "--plan", out, "--out", tmp_path / "drop", "--dropout", "1.0:half", "--no-figures")
    assert res.returncode == 2 and "--dropout must be TIME:FRACTION" in res.stderr
    # a copied folder still works (the mission travels in plan.json), and show redraws the figures
    copied = tmp_path / "copied"
    shutil.copytree(tmp_path / "k4", copied)
    (copied / "snapshots.png").unlink()
    res = run("show", copied, "--no-animation")
    assert res.returncode == 0, res.stderr
    assert (copied / "snapshots.png").stat().st_size > 10_000


def test_bad_input_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('abstraction = "covariance"\n[robots]\npositions = [[0, 0], [1, 0], [0, 1]]\nspeed = 3\n')
    res = run("plan", bad, "--out", tmp_path / "o")
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "Traceback" not in res.stderr
    assert str(bad) in res.stderr and "robots" in res.stderr


@pytest.mark.parametrize("flags, named", [
    (["--control-period", "1e-7"], "integration steps"),  # ran for minutes (2e7 steps)
    (["--dt", "1e-8"], "integration steps"),
    (["--control-period", "3"], "must not exceed the horizon T = 2"),  # tracked past T, exit 1
    (["--K-mu", "1e9"], "K_mu must have magnitude <= 1e+06"),  # the run blew up, exit 1
    (["--K-mu", "nan"], "got nan"),
    (["--k-sigma", "1e7"], "k_sigma must be a positive number <= 1e+06"),
])
def test_tracking_flags_keep_the_mission_files_limits(cli, tmp_path, flags, named):
    """The command line's tracking settings go through the limits a mission file's [tracking]
    table gets, before anything is planned: exit 2, one line naming the setting."""
    code, out, err = cli("plan", PAPER, "--out", tmp_path / "o", "--no-figures", "--no-verify", *flags)
    assert code == 2, err
    assert err.strip().count("\n") == 0 and named in err
    assert not (tmp_path / "o" / "plan.json").exists()  # refused before planning


def test_json_output_is_json_when_the_mission_asks_for_ipopts_log(cli, tmp_path):
    """IPOPT's log (solver.verbose) went to stdout ahead of the --json summary, which then did not
    parse; it goes to stderr now."""
    path = tmp_path / "loud.toml"
    path.write_text(PAPER.read_text().replace("[solver]", "[solver]\nverbose = true", 1))
    assert gp.load_problem(path).solver.verbose
    code, out, err = cli("plan", path, "--out", tmp_path / "o", "--json", "--no-track")
    assert code == 0, err
    assert json.loads(out)["plan"]["status"] == "optimal"
    assert "Ipopt" in err


@pytest.mark.slow
def test_no_plan_is_exit_3_naming_the_constraint(tmp_path):
    text = PAPER.read_text() + "\n[constraints]\nmax_speed = 2.0\n"
    path = tmp_path / "slow.toml"
    path.write_text(text)
    res = run("plan", path, "--out", tmp_path / "o", "--quiet")
    assert res.returncode == 3, res.stderr
    assert "Traceback" not in res.stderr and "no plan" in res.stderr
    assert "constraint" in res.stderr and "t = " in res.stderr


def test_missing_plan_file_is_bad_input(tmp_path):
    res = run("track", PAPER, "--plan", tmp_path / "nothing.json", "--out", tmp_path / "o")
    assert res.returncode == 2 and "cannot read the saved plan" in res.stderr


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_verify_command_exit_status(planned):
    out, _ = planned
    res = run("verify", PAPER, "--plan", out, "--json", "--no-full-state")
    assert res.returncode == 0, res.stderr
    checks = set(json.loads(res.stdout)["verify"])
    assert {"plan_target", "plan_free_space", "plan_energy", "qp_vs_closed_form", "null_space", "decoupling",
            "run_free_space", "run_target"} <= checks


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_a_run_that_breaks_a_promise_exits_1_and_says_which(planned, tmp_path):
    """Noise, a delay and 10 % stuck robots: whatever breaks (here the containment and the target)
    gives exit 1 and a last line that names the promise, the count, the worst value and the time;
    summary.json records it and the figures do not call the run tracked."""
    out, _ = planned
    res = run("track", PAPER, "--plan", out, "--out", tmp_path, "--noise", "0.02", "--delay", "1", "--stuck", "0.1",
              "--no-animation")
    assert res.returncode == 1, res.stderr
    line = last_line(res)
    assert "broken" in line and "worst" in line and "limit" in line
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["track"]["passed"] is False
    assert any(not p["kept"] for p in summary["track"]["promises"].values())


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_a_wall_across_the_tunnel_exits_1(planned, tmp_path):
    out, _ = planned
    walled = tmp_path / "walled.toml"
    text = PAPER.read_text()
    bounds = next(line for line in text.splitlines() if line.startswith("bounds = "))
    walled.write_text(text.replace(bounds, bounds + "\npolygons = [[[12.3, -2.5], [12.6, -2.5], [12.6, 2.5], [12.3, 2.5]]]"))
    res = run("track", walled, "--plan", out, "--out", tmp_path / "o", "--no-figures")
    assert res.returncode == 1, res.stderr
    assert "free space broken" in last_line(res) and "robots ever outside the free space" in last_line(res)


@pytest.mark.slow
def test_failed_check_exit_1(tmp_path):
    """30 % of the robots stuck: the others cannot realise the plan; exit 1, and the table says
    which checks failed."""
    res = run("plan", PAPER, "--out", tmp_path, "--stuck", "0.3", "--no-figures", "--no-full-state")
    assert res.returncode == 1
    assert "FAIL" in res.stdout and "run_" in res.stdout


def _tamper(src, tmp_path, change):
    data = json.loads((src / "plan.json").read_text())
    change(data)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("change, field", [
    pytest.param(lambda d: d.update(status="failed"), "status 'failed'", id="failed-status"),
    pytest.param(lambda d: d.update(mu=d["mu"][:-3]), "mu", id="short-mu"),
    pytest.param(lambda d: d.update(Phi=[[[1.0, 0.0]]] * len(d["times"])), "Phi", id="wrong-shape"),
    pytest.param(lambda d: d.update(energy=d["energy"] * 0.5), "energy", id="energy-not-the-motion"),
    pytest.param(lambda d: d.update(format="groupplan.plan/1"), "format", id="old-format"),
    pytest.param(lambda d: d["Phi"].__setitem__(5, [[1.0, 2.0], [0.5, 1.0]]), "Phi", id="singular-phi"),
])
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_tampered_plans_are_refused_naming_the_field(planned, tmp_path, change, field):
    out, _ = planned
    path = _tamper(out, tmp_path, change)
    res = run("track", PAPER, "--plan", path, "--out", tmp_path / "o")
    assert res.returncode == 2, res.stderr
    assert field in res.stderr and str(path) in res.stderr and res.stderr.strip().count("\n") == 0


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_non_json_numbers_and_truncated_files_are_refused(planned, tmp_path):
    out, _ = planned
    text = (out / "plan.json").read_text()
    bad = tmp_path / "inf.json"
    bad.write_text(text.replace(f'"energy": {json.loads(text)["energy"]}', '"energy": Infinity'))
    res = run("track", PAPER, "--plan", bad, "--out", tmp_path / "o")
    assert res.returncode == 2 and "Infinity" in res.stderr
    cut = tmp_path / "cut.json"
    cut.write_text(text[: len(text) // 2])
    res = run("track", PAPER, "--plan", cut, "--out", tmp_path / "o")
    assert res.returncode == 2 and str(cut) in res.stderr
    folder = tmp_path / "folder"
    shutil.copytree(out, folder)
    (folder / "run.npz").write_bytes((folder / "run.npz").read_bytes()[:100])
    res = run("show", folder, "--no-animation")
    assert res.returncode == 2 and "run.npz" in res.stderr


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_a_moved_target_passes_track_but_fails_verify(planned, tmp_path):
    """A saved plan whose final mean moved by (3, 3), its energy recomputed: consistent enough to be
    tracked, but verify compares the plan with the mission and exits 1 naming plan_target."""
    from groupplan.planner import exact_energy

    out, _ = planned

    def move(d):
        mu = np.array(d["mu"])
        mu[-1] += 3.0
        d["mu"] = mu.tolist()
        d["energy"] = exact_energy(np.array(d["times"]), mu, np.array(d["Phi"]), np.array(d["Sigma0"]), d["n_robots"])
        d.pop("g_knots")  # written for readers and checked against the motion: a consistent edit drops it

    path = _tamper(out, tmp_path, move)
    res = run("verify", PAPER, "--plan", path, "--no-full-state")
    assert res.returncode == 1 and "plan_target" in last_line(res)


@pytest.mark.slow
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_a_reused_folder_holds_one_run(planned, tmp_path):
    """Planning B with --no-track into A's folder removes A's run and verification; show then
    draws B's planned motion alone (plan.png), not B's plan with A's robots (it used to refuse
    a folder without a run)."""
    out, _ = planned
    folder = tmp_path / "reused"
    shutil.copytree(out, folder)
    (folder / "notes.txt").write_text("mine")
    res = run("plan", ROOT / "problems" / "s_bend.toml", "--out", folder, "--no-track", "--quiet")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "plan.json", "summary.json"]
    res = run("show", folder)
    assert res.returncode == 0 and "plan.png (the planned motion; no tracked run" in res.stdout
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "plan.json", "plan.png", "summary.json"]
    assert (folder / "notes.txt").read_text() == "mine"  # nothing but groupplan's own files is touched


def test_unwritable_output_is_bad_input(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = run("plan", PAPER, "--out", blocker / "out", "--quiet")
    assert res.returncode == 2 and "Traceback" not in res.stderr


def test_version():
    res = run("--version")
    assert res.returncode == 0 and res.stdout.startswith("groupplan 0.")


@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_options_that_do_not_apply_are_refused_not_ignored(planned, tmp_path, cli):
    """Each of these was silently ignored (or crashed with exit 4, --smooth with a knot table):
    one line naming the option and exit 2 now."""
    out, _ = planned
    cases = [
        (("export", out, "--format", "csv", "--smooth", "0.05", "--out", tmp_path / "e"), "--smooth"),
        (("track", PAPER, "--replan", "0.25", "--dt", "0.001", "--out", tmp_path / "r"), "--dt"),
        (("track", PAPER, "--replan", "0.25", "--plan", out, "--out", tmp_path / "r"), "--plan"),
        (("track", PAPER, "--replan", "0.25", "--hold", "group", "--out", tmp_path / "r"), "--hold"),
        (("track", PAPER, "--replan", "0.25", "--no-figures", "--out", tmp_path / "r"), "--no-figures: not with --replan"),
        (("track", PAPER, "--plan", out, "--buffer", "0.03", "--out", tmp_path / "t"), "--buffer"),
        (("track", PAPER, "--plan", out, "--detect-periods", "3", "--out", tmp_path / "t"), "--detect-periods"),
        # 1.9 s periods would end the 2 s run at 3.8 s (refused before planning)
        (("plan", PAPER, "--control-period", "1.9", "--out", tmp_path / "p"), "--control-period = 1.9 s must divide the plan's horizon T = 2 s"),
        # 300 periods of 0.01 s outlast the 2 s run: detection could never declare a robot
        (("track", PAPER, "--replan", "0.5", "--detect-periods", "300", "--out", tmp_path / "r"), "--detect-periods = 300"),
        (("track", PAPER, "--plan", out, "--no-predict", "--out", tmp_path / "t"), "--no-predict"),
        (("track", PAPER, "--plan", out, "--estimator-gain", "0.05", "--out", tmp_path / "t"), "--estimator-gain"),
    ]
    for args, named in cases:
        code, _, err = cli(*args)
        assert code == 2 and named in err, (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.slow  # plans and tracks (or runs the command line twice): a few seconds
def test_replan_json_is_json_and_plan_without_tracking_promises_nothing(tmp_path):
    res = run("track", PAPER, "--replan", "0.5", "--json", "--K-mu", "3", "--estimator-gain", "0.2", "--noise", "0.01",
              "--out", tmp_path / "r")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)  # the whole of stdout, strict JSON (no NaN, no trailing line)
    assert summary["execute"]["passed"] and summary["execute"]["gains"] == {"K_mu": [[3.0, 0.0], [0.0, 3.0]], "k_sigma": [2.0]}
    assert summary["execute"]["estimator_gain"] == 0.2 and summary["execute"]["buffer"] == 0.0
    res = run("plan", PAPER, "--out", tmp_path / "p", "--no-track")
    assert res.returncode == 0 and "every promise kept" not in res.stdout and "not tracked" in res.stdout


@pytest.mark.slow  # executes or tracks whole runs: over a second
@pytest.mark.xdist_group("planned")  # one worker makes the planned folder (13 s), not each
def test_no_predict_applies_a_delayed_command_as_received(planned, tmp_path, cli):
    """--no-predict reaches the run: with a 5-period delay the paper tunnel's robots, applying the
    late command as received, miss the target (exit 1, named); predicted (the default) they reach it
    (the promises that still break, the separation without a buffer, are the same in both)."""
    out, _ = planned
    code, stdout, stderr = cli("track", PAPER, "--plan", out, "--delay", "5", "--no-predict", "--out", tmp_path / "late")
    assert code == 1 and "target broken" in stdout + stderr
    code, stdout, stderr = cli("track", PAPER, "--plan", out, "--delay", "5", "--out", tmp_path / "predicted")
    assert code == 1 and "target broken" not in stdout + stderr and "separation broken" in stdout + stderr


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A tracked paper_tunnel folder (no verification, no figures), made in this process."""
    from groupplan.cli import main

    out = tmp_path_factory.mktemp("tracked")
    assert main(["plan", str(PAPER), "--out", str(out), "--no-verify", "--no-figures", "--quiet"]) == 0
    return out


def _edited(src, dst, name, edit):
    shutil.copytree(src, dst)
    if name == "plan.json" or name == "summary.json":
        data = json.loads((dst / name).read_text())
        edit(data)
        (dst / name).write_text(json.dumps(data))
    else:
        with np.load(dst / name) as z:
            data = {k: z[k] for k in z.files}
        edit(data)
        np.savez(dst / name, **data)
    return dst


@pytest.mark.xdist_group("tracked")  # the tests of the tracked folder share a worker: it is made once
@pytest.mark.parametrize("name, edit, commands, named", [
    ("plan.json", lambda d: d["mission"]["target"].update(mu=[16.0, 0.0]), ("show", "export"),
     "plan ends at g = [15.0, 0.0"),
    ("plan.json", lambda d: d.update(cells=[99] * len(d["cells"])), ("show", "export", "track"), "plan's cells"),
    ("plan.json", lambda d: d.update(zzz=1), ("show", "export"), "Additional properties are not allowed"),
    ("plan.json", lambda d: d.update(status="infeasible"), ("export",), "only a successful plan"),
    # g_knots were written and never read: a negative variance in them passed every command
    ("plan.json", lambda d: d["g_knots"][1].__setitem__(2, -1.0), ("show", "export", "track"), "g_knots: are not"),
    ("plan.json", lambda d: d.update(iterations=10**30), ("show", "export"), "iterations: must be a whole number"),
    ("run.npz", lambda d: d.update(robot_ids=d["robot_ids"] + 10**9), ("show",), "'robot_ids' is inconsistent"),
    ("run.npz", lambda d: d.update(positions=d["positions"][:, :3]), ("show",), "'positions' is inconsistent"),
    ("run.npz", lambda d: d.update(positions=d["positions"] * np.nan), ("show",), "'positions' is inconsistent"),
    # a meta that is not an object was an AttributeError (exit 4)
    ("run.npz", lambda d: d.update(meta=np.array("5")), ("show",), "its meta field holds int '5'"),
    ("summary.json", lambda d: d.update(track="x"), ("show",), "'track' must be a table"),
])
def test_edited_results_are_bad_input_for_every_command(cli, tracked, tmp_path, name, edit, commands, named):
    """Saved results that were edited (or mixed up) are refused by every command that reads them:
    exit 2 and one line naming the file and what disagrees. Before, show and export took an edited
    mission, a plan with cells the mission does not have or an unknown key (exit 0), and a run of
    other robots crashed show (IndexError, exit 4)."""
    folder = _edited(tracked, tmp_path / "edited", name, edit)
    for command in commands:
        args = {"show": ("show", folder, "--no-animation"), "export": ("export", folder, "--out", tmp_path / "x"),
                "track": ("track", PAPER, "--plan", folder, "--out", tmp_path / "t", "--no-figures")}[command]
        code, _, err = cli(*args)
        assert code == 2, (command, err)
        assert err.strip().count("\n") == 0 and named in err, (command, err)


@pytest.mark.xdist_group("tracked")  # the tests of the tracked folder share a worker: it is made once
def test_show_refuses_a_run_of_another_mission(cli, tracked):
    """show --problem with another mission drew this run in that mission's workspace (exit 0)."""
    code, _, err = cli("show", tracked, "--problem", ROOT / "problems" / "gather_spread.toml", "--no-animation")
    assert code == 2 and "not a run of" in err and "plan is for 10 robots" in err


@pytest.mark.parametrize("flags, named", [
    (["--stuck-at", "1.0"], "--stuck-at: only with --stuck"),
    (["--stuck", "0.2", "--stuck-at", "100"], "--stuck-at: 100 s is at or after the end of the run (T = 2 s)"),
    (["--dropout", "100:0.2"], "--dropout: 100 s is at or after the end of the run (T = 2 s)"),
    (["--seed", "3"], "--seed: only with --noise"),
    (["--noise", "0.1", "--seed", "-1"], "--seed must be a whole number >= 0"),
    (["--integrator", "euler"], "--integrator: only with --hold group"),
    (["--noise", "0.1", "--no-track"], "--noise: tracking options, not with --no-track"),
    (["--stuck", "0.04"], "--stuck 0.04 of 10 robots is no robot"),  # ran as a clean run, exit 0
    (["--dropout", "1.0:0.3", "--dropout", "1.5:0.3"], "take some robots twice"),  # lost 3, not 6
])
def test_options_that_would_do_nothing_are_refused(cli, tmp_path, flags, named):
    """Accepted and ignored before (exit 0): a fault that starts after the run, a seed of no noise,
    an integrator the velocity hold does not use, noise on a run that is not tracked."""
    code, _, err = cli("plan", PAPER, "--out", tmp_path / "o", "--no-figures", "--no-verify", *flags)
    assert code == 2 and named in err and err.strip().count("\n") == 0, err


@pytest.mark.xdist_group("tracked")  # the tests of the tracked folder share a worker: it is made once
def test_export_refuses_crazyswarm_options_for_a_knot_table(cli, tracked, tmp_path):
    code, _, err = cli("export", tracked, "--out", tmp_path / "x", "--format", "csv", "--z", "5")
    assert code == 2 and "--z: only with --format crazyswarm" in err


def test_a_problem_file_named_like_a_result_is_not_overwritten(cli, tmp_path):
    """plan w/plan.json --out w replaced the problem file with the plan, without a word."""
    folder = tmp_path / "w"
    folder.mkdir()
    problem = folder / "plan.json"  # TOML content: load_problem goes by content, not by name
    problem.write_text(PAPER.read_text())
    before = problem.read_text()
    code, _, err = cli("plan", problem, "--out", folder, "--no-track")
    assert code == 2 and "named like a result" in err
    assert problem.read_text() == before


def _rotated(d):
    """Every map but the first turned by 10 degrees, the energy recomputed (self-consistent)."""
    from groupplan.planner import exact_energy

    c, s = np.cos(0.17), np.sin(0.17)
    Phi = np.array(d["Phi"])
    Phi[1:] = np.array([[c, -s], [s, c]]) @ Phi[1:]
    d["Phi"] = Phi.tolist()
    d["energy"] = exact_energy(np.array(d["times"]), np.array(d["mu"]), Phi, np.array(d["Sigma0"]), d["n_robots"])


@pytest.mark.xdist_group("tracked")  # the tests of the tracked folder share a worker: it is made once
@pytest.mark.parametrize("edit, named", [
    (_rotated, "is not symmetric positive definite"),  # the run then broke the separation (exit 1)
    # a variance plan stretched along x at one knot (symmetric step maps, but no longer phi I)
    (lambda d: d["Phi"][5][0].__setitem__(0, 1.01 * d["Phi"][5][0][0]), "a scale times the identity"),
])
def test_a_plan_the_law_cannot_realise_is_refused_on_load(cli, tracked, tmp_path, edit, named):
    folder = _edited(tracked, tmp_path / "edited", "plan.json", edit)
    code, _, err = cli("verify", PAPER, "--plan", folder, "--no-full-state")
    assert code == 2 and named in err, err


@pytest.mark.xdist_group("tracked")  # the tests of the tracked folder share a worker: it is made once
def test_tracking_into_the_plans_own_folder_never_loses_the_plan(tmp_path, cli, tracked):
    """``track --plan DIR --out DIR``: the folder was cleaned before the plan was checked against
    the mission and before the run, so a refused mission (another robot count) or a run that
    failed (noise that puts the broadcasts outside G) left DIR empty, its plan.json deleted. Now
    the plan is checked first (exit 2, nothing touched) and written back before the run."""
    out, folder = tracked, tmp_path / "pt"  # a plan and its run (plan --no-verify --no-figures), only read here
    shutil.copytree(out, folder)
    before = (folder / "plan.json").read_bytes()
    other = ROOT / "problems" / "s_bend.toml"
    code, _, err = cli("track", other, "--plan", folder, "--out", folder)
    assert code == 2 and "not a plan of s_bend" in err and len(err.strip().splitlines()) == 1
    assert (folder / "plan.json").read_bytes() == before and (folder / "run.npz").is_file()  # untouched
    code, _, err = cli("track", PAPER, "--plan", folder, "--out", folder, "--noise", "1e9", "--quiet")
    assert code != 0 and "outside" in err
    again = gp.results.read_plan(folder)[0]
    assert again.energy == gp.results.read_plan(out)[0].energy  # the plan it read is still there


def test_a_warning_is_one_line(cli, tmp_path, monkeypatch):
    """A Python warning (an inaccurate plan, say) was printed with its file, line number and source
    line: three lines of stderr, even with --quiet. It is one line, 'groupplan: warning: ...'."""
    import warnings

    import groupplan.cli as cli_module

    def cmd(args, rep):
        warnings.warn("IPOPT stopped at an acceptable but not optimal point", stacklevel=2)
        return 0

    monkeypatch.setattr(cli_module, "cmd_show", cmd)
    code, _, err = cli("show", tmp_path, "--no-animation")
    assert code == 0 and err == "groupplan: warning: IPOPT stopped at an acceptable but not optimal point\n"
