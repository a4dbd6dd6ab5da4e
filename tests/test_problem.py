"""Problem files: every shipped mission validates; each kind of mistake gives one error that
names the file, the key and the problem."""

import json
import pathlib

import jsonschema
import pytest
import tomllib

import groupplan as gp

PROBLEMS = pathlib.Path(__file__).resolve().parent.parent / "problems"
SHIPPED = sorted(PROBLEMS.glob("*.toml"))

BASE = """
abstraction = "covariance"
[robots]
positions = [[0, 0], [1, 0], [0, 1], [1, 1.2]]
[horizon]
T = 2.0
[target]
mu = [5.0, 0.0]
Sigma = [[0.3, 0.0], [0.0, 0.3]]
[workspace]
bounds = [[-2.0, 8.0], [-3.0, 3.0]]
"""


def test_schema_ships_and_is_valid():
    schema = gp.problem_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["additionalProperties"] is False


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_problems_validate(path):
    assert {p.stem for p in SHIPPED} >= {"paper_tunnel", "s_bend", "obstacle_field", "gather_spread", "swarm_100k"}
    jsonschema.validate(tomllib.loads(path.read_text()), gp.problem_schema())
    problem = gp.load_problem(path)
    assert problem.n_robots >= 10 and problem.dim == 2


def write(tmp_path, text):
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return path


BAD = [
    pytest.param(BASE.replace("T = 2.0", "T = 2.0\nTT = 3"), r"horizon: unknown key\(s\) \('TT' was unexpected\)", id="unknown-key"),
    pytest.param(BASE + "\n[solver]\nintervals = 'many'\n", r"solver\.intervals: 'many' is not of type 'integer'", id="wrong-type"),
    pytest.param(BASE.replace('abstraction = "covariance"', 'abstraction = "covarience"'), r"abstraction: 'covarience' is not one of", id="bad-enum"),
    pytest.param(BASE + "discs = [{ center = [4.0, 2.0], radius = -1.0 }]\n", r"workspace\.discs\[0\]\.radius: -1\.0 is less than or equal to the minimum of 0", id="negative-radius"),
    pytest.param(BASE.replace("abstraction", "robot_radius = -0.1\nabstraction"), r"robot_radius: -0\.1 is less than the minimum of 0", id="negative-robot-radius"),
    pytest.param(BASE + "polygons = [[[3, -1], [3, 1], [4, 1], [4, -1]]]\n", r"workspace\.polygons\[0\]: vertices are in clockwise order", id="clockwise"),
    pytest.param(BASE + "polygons = [[[3, -1], [5, -1], [4, 0], [5, 1], [3, 1]]]\n", r"workspace\.polygons\[0\]: not convex: vertex 2 is a reflex", id="non-convex"),
    pytest.param(BASE + "polygons = [[[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]]\n", r"robots: initial configuration already outside the free space: robot 0", id="start-in-obstacle"),
    pytest.param(BASE.replace("Sigma = [[0.3, 0.0], [0.0, 0.3]]", "Sigma = [[0.3, 0.5], [0.5, 0.3]]"), r"target\.Sigma: must be symmetric positive definite", id="sigma-not-spd"),
    pytest.param(BASE.replace("Sigma = [[0.3, 0.0], [0.0, 0.3]]", "sigma = 0.6"), r"target\.sigma: the covariance abstraction takes Sigma", id="sigma-for-covariance"),
    pytest.param(BASE + "\n[[waypoints]]\nt = 0.77\nmu = [2.0, 0.0]\n", r"waypoints\[0\]\.t: must fall on a knot: a multiple of T/intervals = 0\.05", id="waypoint-off-knot"),
    pytest.param(BASE + "corridor = [[[-2, -3], [2, -3], [2, 3], [-2, 3]], [[3, -1], [8, -1], [8, 1], [3, 1]]]\n", r"workspace\.corridor\[1\]: does not overlap cell 0", id="cells-apart"),
    pytest.param(BASE.replace("positions = [[0, 0], [1, 0], [0, 1], [1, 1.2]]", "positions = [[0, 0], [1, 1], [2, 2], [3, 3]]"), r"robots: .*lambda_min\(Sigma\)/trace\(Sigma\)", id="collinear-robots"),
    pytest.param(BASE.replace("T = 2.0", "T_min = 1.0\nT_max = 3.0"), r"horizon: a free horizon \(T_min, T_max\) needs cost = \"time\"", id="free-T-needs-time"),
    pytest.param(BASE + "\n[constraints]\nseparation = 2.0\ngrouping = 1.0\n", r"constraints: separation \(2\) must be smaller than grouping \(1\)", id="sep-above-grouping"),
    pytest.param(BASE.replace("[robots]\n", "[robots]\ncount = 10\n"), r"robots:", id="positions-and-count"),
    pytest.param("abstraction = ", r"not valid TOML", id="bad-toml"),
    pytest.param(BASE.replace("positions = [[0, 0], [1, 0], [0, 1], [1, 1.2]]",
                              "grid = { origin = [0, 0], shape = [2, 2], spacing = 1.0 }\nseed = 3"),
                 r"robots\.seed: a grid without jitter has nothing to draw", id="seed-without-jitter"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_problem_files(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(gp.ProblemFileError, match=message) as info:
        gp.load_problem(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)  # one line


def test_missing_file():
    with pytest.raises(gp.ProblemFileError, match="cannot read the problem file"):
        gp.load_problem("/nonexistent/mission.toml")


def test_generated_robots_are_seeded(tmp_path):
    text = BASE.replace("positions = [[0, 0], [1, 0], [0, 1], [1, 1.2]]", "count = 500\nseed = 3\nbox = [[0, 1], [-1, 1]]")
    a = gp.load_problem(write(tmp_path, text)).q0
    b = gp.load_problem(write(tmp_path, text)).q0
    assert a.shape == (500, 2) and (a == b).all()
    assert a[:, 0].min() >= 0 and a[:, 0].max() <= 1


def test_schema_file_is_plain_json():
    path = pathlib.Path(gp.__file__).parent / "problem_schema.json"
    assert json.loads(path.read_text())["title"].startswith("groupplan")


def test_too_few_robots_says_how_many_are_needed():
    """Two robots were refused as "robots.positions: [[0, 0], [1, 0]] is too short", not saying
    what is enough."""
    data = {"abstraction": "variance", "robots": {"positions": [[0, 0], [1, 0]]}, "horizon": {"T": 1},
            "target": {"mu": [1, 1], "sigma": 1}, "workspace": {"bounds": [[-5, 5], [-5, 5]]}}
    with pytest.raises(gp.ProblemFileError, match=r"robots\.positions: at least 3 entries; got 2"):
        gp.problem_from_dict(data)
