"""Hostile input: a corpus of malformed mission files and API arguments.

Every malformed file is a small edit of a valid base mission. The contract for bad input:

* library: ``groupplan.load_problem(path)`` raises ``groupplan.ProblemFileError`` (a ValueError)
  whose one-line message names the file and the offending key, within 10 s;
* command line: ``python -m groupplan plan FILE --out DIR --no-track --quiet`` exits with code 2
  within 30 s and prints exactly one line on stderr (no traceback, no "internal error") that names
  the file and the offending key (a dotted path with [index], e.g. ``workspace.discs[0].center``).

Documented limits these tests rely on: every number in a problem file has magnitude <= 1e9; at
most 10_000_000 robots; solver.intervals <= 1000; at most 100 obstacles (discs + polygons), 100
corridor cells, 64 vertices per polygon and 100 waypoints; at most 1_000_000 integration steps
over the horizon and at most 1e9 robots x steps; name <= 200 characters, description <= 10_000
characters; a problem file is at most 16 MiB of UTF-8 (a leading BOM is allowed).

Library calls run in a forked child (fast: groupplan is already imported) so that a hang, a crash
or a runaway allocation fails one test instead of the whole session; the child and every command
line run get an address-space limit, so that "refuse before any large allocation" is measured
rather than left to the machine's OOM killer.
"""

import copy
import json
import math
import multiprocessing
import os
import pathlib
import re
import resource
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

import groupplan as gp

NAN, INF = math.nan, math.inf
LIB_TIMEOUT = 10.0
CLI_TIMEOUT = 30
#: Address space granted on top of what the process already has (library children), and the
#: total for a command-line run (a normal plan of the base peaks below 1 GiB of address space).
CHILD_EXTRA_AS = 2 * 1024**3
CLI_AS_LIMIT = 4 * 1024**3
DEEP = 100_000


# =========================================================================== TOML writing
class Raw(str):
    """A value written into the TOML text verbatim."""


def toml_value(v):
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def to_toml(doc):
    """Top-level keys first (arrays of tables inline), then one [section] per table."""
    lines = [f"{k} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{k}]")
            lines += [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


DELETE = object()
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _parts(path):
    out = []
    for piece in path.split("."):
        for name, index in _TOKEN.findall(piece):
            out.append(name if name else int(index))
    return out


def edited(doc, *edits):
    """A deep copy of ``doc`` with ``(dotted.path[i], value)`` edits (value DELETE removes the key)."""
    doc = copy.deepcopy(doc)
    for path, value in edits:
        parts = _parts(path)
        node = doc
        for p in parts[:-1]:
            if isinstance(p, str) and p not in node:
                node[p] = {}
            node = node[p]
        if value is DELETE:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value
    return doc


# =========================================================================== the base missions
BASE = {
    "name": "hostile_base",
    "description": "five robots cross a field past one disc",
    "abstraction": "covariance",
    "robot_radius": 0.05,
    "robots": {"positions": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.4]]},
    "horizon": {"T": 2.0},
    "target": {"mu": [8.0, 0.5], "Sigma": [[0.2, 0.0], [0.0, 0.2]]},
    "workspace": {
        "bounds": [[-2.0, 10.0], [-4.0, 5.0]],
        "corridor": [[[-2.0, -4.0], [10.0, -4.0], [10.0, 5.0], [-2.0, 5.0]]],
        "discs": [{"center": [4.0, 3.5], "radius": 0.8}],
    },
    "constraints": {"separation": 0.2, "max_speed": 50.0},
    "solver": {"intervals": 20, "max_iter": 500, "tol": 1e-8},
    "tracking": {"control_period": 0.01, "dt": 0.0025, "K_mu": 2.0, "k_sigma": 2.0},
}
#: The same mission under the variance abstraction (target sigma instead of Sigma).
VARIANCE = edited(BASE, ("abstraction", "variance"), ("target.Sigma", DELETE), ("target.sigma", 0.4))
#: Robots on a jittered 4 x 3 grid (spacing 0.5, jitter 0.05: closest pair >= 0.4).
GRID = edited(BASE, ("robots", {"grid": {"origin": [0.0, 0.0], "shape": [4, 3], "spacing": 0.5, "jitter": 0.05},
                                "seed": 3}))
#: 20 robots drawn uniformly in a box (no radius, no separation: random points can be close).
BOX = edited(BASE, ("robots", {"count": 20, "seed": 3, "box": [[0.0, 1.5], [0.0, 1.5]]}),
             ("robot_radius", 0.0), ("constraints.separation", DELETE))
BASES = {"covariance": BASE, "variance": VARIANCE, "grid": GRID, "box": BOX}


def star(cx, cy, r):
    """A pentagram: 5 points on a circle listed in star order (angles 90, 234, 18, 162, 306 deg).

    Every turn has the same sign (all cross products of consecutive edges are positive), so a
    convexity check that only looks at the signs of the turns takes it for a convex polygon.
    """
    return [[cx + r * math.cos(math.radians(a)), cy + r * math.sin(math.radians(a))] for a in (90, 234, 18, 162, 306)]


def regular(cx, cy, r, n):
    return [[cx + r * math.cos(2 * math.pi * k / n), cy + r * math.sin(2 * math.pi * k / n)] for k in range(n)]


SQUARE = [[6.0, -3.0], [7.0, -3.0], [7.0, -2.0], [6.0, -2.0]]
BIG_CELL = [[-2.0, -4.0], [10.0, -4.0], [10.0, 5.0], [-2.0, 5.0]]


def _consecutive_cross(poly):
    v = np.asarray(poly)
    e = np.roll(v, -1, axis=0) - v
    en = np.roll(e, -1, axis=0)
    return e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]


# =========================================================================== the corpus
@dataclass
class Case:
    make: object          # tmp_path -> path of the problem file
    key: str | None       # substring the message must contain besides the path (None: the path is enough)
    cli: bool = False     # also run through the command line
    accept: bool = False  # a valid file: must load (library) and plan (exit 0)


def doc_file(doc, suffix=".toml"):
    def make(tmp_path):
        path = tmp_path / f"hostile{suffix}"
        path.write_text(to_toml(doc), encoding="utf-8")
        return path
    return make


def bytes_file(data_fn, name="hostile.toml"):
    def make(tmp_path):
        path = tmp_path / name
        path.write_bytes(data_fn())
        return path
    return make


def text_file(text_fn):
    return bytes_file(lambda: text_fn().encode("utf-8"))


def case(id, make, key, *, cli=False, accept=False):
    return pytest.param(Case(make, key, cli, accept), id=id)


def ed(base, *edits):
    return doc_file(edited(BASES[base], *edits))


CORPUS = []

# ---- 1. non-finite numbers (TOML nan, inf, -inf)
NONFINITE = [
    # (id stem, base, path edited, key expected)
    ("T", "covariance", "horizon.T", "horizon.T"),
    ("target-mu", "covariance", "target.mu[0]", "target.mu"),
    ("target-Sigma", "covariance", "target.Sigma[0][0]", "target.Sigma"),
    ("target-sigma", "variance", "target.sigma", "target.sigma"),
    ("positions", "covariance", "robots.positions[1][0]", "robots.positions"),
    ("robot_radius", "covariance", "robot_radius", "robot_radius"),
    ("disc-center", "covariance", "workspace.discs[0].center[1]", "workspace.discs[0].center"),
    ("disc-radius", "covariance", "workspace.discs[0].radius", "workspace.discs[0].radius"),
    ("bounds", "covariance", "workspace.bounds[0][1]", "workspace.bounds"),
    ("grid-jitter", "grid", "robots.grid.jitter", "robots.grid.jitter"),
    ("separation", "covariance", "constraints.separation", "constraints.separation"),
    ("max_speed", "covariance", "constraints.max_speed", "constraints.max_speed"),
    ("solver-tol", "covariance", "solver.tol", "solver.tol"),
    ("K_mu", "covariance", "tracking.K_mu", "tracking.K_mu"),
    ("k_sigma", "covariance", "tracking.k_sigma", "tracking.k_sigma"),
    ("control_period", "covariance", "tracking.control_period", "tracking.control_period"),
    ("dt", "covariance", "tracking.dt", "tracking.dt"),
]
NONFINITE_CLI = {("T", "nan"), ("positions", "-inf"), ("control_period", "inf")}
for stem, base, path, key in NONFINITE:
    for label, value in (("nan", NAN), ("inf", INF), ("-inf", -INF)):
        # an infinite xmin (rather than xmax) still satisfies xmin < xmax
        where = "workspace.bounds[0][0]" if (stem, label) == ("bounds", "-inf") else path
        CORPUS.append(case(f"nonfinite-{stem}-{label}", ed(base, (where, value)), key,
                           cli=(stem, label) in NONFINITE_CLI))
# a target at infinity with a corridor present (this used to hang forever)
CORPUS.append(case("nonfinite-target-mu-inf-with-corridor", ed("covariance", ("target.mu", [INF, 0.5])),
                   "target.mu", cli=True))

# ---- 2. absurd magnitudes (documented: every number has magnitude <= 1e9)
MAGNITUDE = [
    ("T", "horizon.T", "horizon.T"),
    ("positions", "robots.positions[1][0]", "robots.positions"),
    ("target-mu", "target.mu[0]", "target.mu"),
    ("disc-radius", "workspace.discs[0].radius", "workspace.discs[0].radius"),
    ("separation", "constraints.separation", "constraints.separation"),
    ("control_period", "tracking.control_period", "tracking.control_period"),
]
MAGNITUDE_CLI = {("T", "1e150"), ("positions", "1e308"), ("target-mu", "-1e308")}
for stem, path, key in MAGNITUDE:
    for label, value in (("1e150", 1e150), ("1e308", 1e308), ("-1e308", -1e308)):
        CORPUS.append(case(f"magnitude-{stem}-{label}", ed("covariance", (path, value)), key,
                           cli=(stem, label) in MAGNITUDE_CLI))

# whole numbers of any size are valid TOML: one too big for a float (or a C long) is bad input,
# not an internal error (OverflowError used to escape, exit 4)
for stem, path, key in (("T", "horizon.T", "horizon.T"), ("positions", "robots.positions[1][0]", "robots.positions"),
                        ("bounds", "workspace.bounds[0][1]", "workspace.bounds")):
    CORPUS.append(case(f"magnitude-{stem}-int-1e400", ed("covariance", (path, 10**400)), key, cli=stem == "T"))
CORPUS.append(case("magnitude-grid-spacing-int-1e20", ed("grid", ("robots.grid.spacing", 10**20)), "robots.grid.spacing",
                   cli=True))
CORPUS.append(case("magnitude-grid-origin-int-1e400", ed("grid", ("robots.grid.origin", [10**400, 0])),
                   "robots.grid.origin"))


# ---- 3. sizes beyond the documented limits
def _many_discs(n):
    side = math.ceil(math.sqrt(n))
    return [{"center": [5.0 + 4.0 * (k % side) / side, -3.9 + 2.5 * (k // side) / side], "radius": 0.001}
            for k in range(n)]


def _waypoints(n, intervals):
    # on knots of T = 2 with `intervals` intervals, along the straight line to the target
    return [{"t": 2.0 * k / intervals, "mu": [0.5 + 7.5 * k / intervals, 0.45]} for k in range(1, n + 1)]


CORPUS += [
    case("size-robots-count-1e9", ed("box", ("robots.count", 10**9)), "robots.count", cli=True),
    case("size-robots-count-1e12", ed("box", ("robots.count", 10**12)), "robots.count"),
    case("size-grid-shape-1e5x1e5", ed("grid", ("robots.grid.shape", [100_000, 100_000])), "robots.grid.shape"),
    case("size-solver-intervals-5000", ed("covariance", ("solver.intervals", 5000)), "solver.intervals"),
    case("size-solver-intervals-1500", ed("covariance", ("solver.intervals", 1500)), "solver.intervals"),
    case("size-discs-10000", ed("covariance", ("workspace.discs", _many_discs(10_000))), "workspace.discs",
         cli=True),
    case("size-obstacles-101-total", ed("covariance", ("workspace.discs", _many_discs(51)),
                                        ("workspace.polygons", [regular(7.0 + 0.02 * k, -3.0, 0.005, 4)
                                                                for k in range(50)])), "workspace"),
    case("size-corridor-cells-101", ed("covariance", ("workspace.corridor", [BIG_CELL] * 101)), "workspace.corridor"),
    case("size-polygon-65-vertices", ed("covariance", ("workspace.polygons", [regular(6.0, -2.5, 0.5, 65)])),
         "workspace.polygons[0]"),
    case("size-waypoints-101", ed("covariance", ("solver.intervals", 200), ("waypoints", _waypoints(101, 200))),
         "waypoints"),
    case("size-control_period-1e-9", ed("covariance", ("tracking.control_period", 1e-9), ("tracking.dt", DELETE)),
         "tracking.control_period", cli=True),
    case("size-dt-1e-7", ed("covariance", ("tracking.dt", 1e-7)), "tracking.dt"),
    # 50 000 robots x 4000 steps (T = 2, dt = 0.0005) = 2e8 robot-steps, under 1e9 but over the
    # 1e8 of a run that watches a separation (a k-d tree a step: a 200 000-robot run at 8e8 ran for
    # half an hour)
    case("size-robots-times-steps-with-separation",
         ed("grid", ("robots.grid.shape", [250, 200]), ("workspace.bounds", [[-2.0, 130.0], [-4.0, 105.0]]),
            ("workspace.corridor", [[[-2.0, -4.0], [130.0, -4.0], [130.0, 105.0], [-2.0, 105.0]]]),
            ("workspace.discs", DELETE), ("target.mu", [100.0, 50.0]), ("tracking.dt", 0.0005)), "tracking.dt"),
    # 10^6 robots x 4000 steps (T = 2, dt = 0.0005) = 4e9 > 1e9 robot-steps
    case("size-robots-times-steps", ed("box", ("robots.count", 1_000_000), ("tracking.control_period", 0.002),
                                       ("tracking.dt", 0.0005)), "tracking"),
]

# ---- 4. non-integer counts and seeds (JSON Schema's "integer" accepts 20.0)
CORPUS += [
    case("nonint-robots-count-20.0", ed("box", ("robots.count", 20.0)), "robots.count", cli=True),
    case("nonint-robots-seed-1.5", ed("box", ("robots.seed", 1.5)), "robots.seed"),
    case("nonint-robots-seed-3.0", ed("box", ("robots.seed", 3.0)), "robots.seed"),
    case("nonint-grid-seed-3.0", ed("grid", ("robots.seed", 3.0)), "robots.seed"),
    case("nonint-solver-intervals-40.0", ed("covariance", ("solver.intervals", 40.0)), "solver.intervals"),
    case("nonint-solver-max_iter-10.5", ed("covariance", ("solver.max_iter", 10.5)), "solver.max_iter"),
    case("nonint-grid-shape-4.0", ed("grid", ("robots.grid.shape", [4.0, 3])), "robots.grid.shape"),
]

# ---- 5. structure: deep nesting, huge strings
CORPUS += [
    case("struct-deep-array-unknown-key", text_file(lambda: f"x = {'[' * DEEP}{']' * DEEP}\n" + to_toml(BASE)),
         None, cli=True),
    case("struct-deep-array-target-mu",
         ed("covariance", ("target.mu", Raw("[" * DEEP + "]" * DEEP))), None),
    case("struct-deep-inline-tables",
         text_file(lambda: f"x = {'{ a = ' * DEEP}1{' }' * DEEP}\n" + to_toml(BASE)), None),
    case("struct-deep-inline-tables-in-target",
         ed("covariance", ("target.mu", Raw("{ a = " * DEEP + "1" + " }" * DEEP))), None),
    case("struct-name-1MB", ed("covariance", ("name", "x" * 1_000_000)), "name", cli=True),
    case("struct-name-201-chars", ed("covariance", ("name", "n" * 201)), "name"),
    case("struct-description-1MB", ed("covariance", ("description", "d" * 1_000_000)), "description"),
    case("struct-description-10001-chars", ed("covariance", ("description", "d" * 10_001)), "description"),
]


# ---- 6. files that are not problem files
def _fifo(tmp_path):
    path = tmp_path / "pipe.toml"
    os.mkfifo(path)  # nothing ever writes to it
    return path


def _directory(tmp_path):
    path = tmp_path / "a_directory.toml"
    path.mkdir()
    return path


CORPUS += [
    case("file-not-utf8", bytes_file(lambda: b"\xff\xfe\x00garbage"), None, cli=True),
    case("file-latin1", bytes_file(lambda: to_toml(edited(BASE, ("name", "caf\u00e9"))).encode("latin-1")), None,
         cli=True),
    case("file-utf8-bom-accepted", bytes_file(lambda: b"\xef\xbb\xbf" + to_toml(BASE).encode("utf-8")), None,
         cli=True, accept=True),
    case("file-dev-zero", lambda tmp_path: pathlib.Path("/dev/zero"), None, cli=True),
    case("file-fifo", _fifo, None, cli=True),
    case("file-directory", _directory, None, cli=True),
    case("file-empty", bytes_file(lambda: b""), None),
    case("file-20MB-of-comments",
         text_file(lambda: to_toml(BASE) + ("   # padding comment" + " " * 59 + "\n") * (20 * 1024 * 1024 // 80)),
         None, cli=True),
]

# ---- 7. degenerate geometry
CORPUS += [
    case("geom-grid-jitter-nan", ed("grid", ("robots.grid.jitter", NAN)), "robots.grid.jitter"),
    # a jitter without a seed was drawn from seed 0, silently
    case("geom-grid-jitter-no-seed", ed("grid", ("robots.seed", DELETE)), "robots.seed"),
    case("geom-duplicate-polygon", ed("covariance", ("workspace.polygons", [SQUARE, SQUARE])),
         "workspace.polygons[1]", cli=True),
    case("geom-pentagram-obstacle", ed("covariance", ("workspace.polygons", [star(6.0, -2.5, 1.0)])),
         "workspace.polygons[0]", cli=True),
    # a pentagram whose inner pentagon holds the robots, as the only corridor cell
    case("geom-pentagram-corridor-cell-0", ed("covariance", ("workspace.corridor", [star(0.5, 0.5, 3.0)])),
         "workspace.corridor[0]"),
    # a pentagram overlapping the first cell, as the second corridor cell
    case("geom-pentagram-corridor-cell-1", ed("covariance", ("workspace.corridor", [BIG_CELL, star(8.0, 0.5, 1.5)])),
         "workspace.corridor[1]"),
    case("geom-coincident-robots", ed("covariance", ("robot_radius", 0.1),
                                      ("robots.positions", [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0],
                                                            [0.0, 0.0]])), "robots", cli=True),
    case("geom-overlapping-robots", ed("covariance", ("robot_radius", 0.1),
                                       ("robots.positions", [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0],
                                                             [0.1, 0.0]])), "robots"),
    case("geom-disc-radius-0", ed("covariance", ("workspace.discs[0].radius", 0.0)), "workspace.discs[0].radius"),
]

CLI_CORPUS = [p for p in CORPUS if p.values[0].cli]


# =========================================================================== helpers
def _address_space():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _limit_address_space(limit):
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


_CLASSES = {"ProblemFileError": gp.ProblemFileError, "InputError": gp.InputError, "ValueError": ValueError,
            "RuntimeError": RuntimeError}


def _child(conn, fn, limit):
    try:
        _limit_address_space(limit)
        warnings.simplefilter("ignore")
        try:
            value = fn()
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which judges it
            try:
                msg = str(exc)
            except BaseException:  # noqa: BLE001
                msg = "<str() of the exception failed>"
            out = {"kind": "raised", "type": type(exc).__name__, "msg": msg,
                   "is": {name: isinstance(exc, cls) for name, cls in _CLASSES.items()}}
        else:
            out = {"kind": "returned", "type": type(value).__name__, "value": value if isinstance(value, str) else None}
        conn.send(out)
    finally:
        os._exit(0)


def run_isolated(fn, timeout=LIB_TIMEOUT):
    """Call ``fn()`` in a forked child; the outcome as a dict. A hang past ``timeout`` or a crash fails."""
    ctx = multiprocessing.get_context("fork")
    reader, writer = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(writer, fn, _address_space() + CHILD_EXTRA_AS), daemon=True)
    t0 = time.monotonic()
    proc.start()
    writer.close()
    try:
        if not reader.poll(timeout):
            proc.kill()
            proc.join()
            pytest.fail(f"the call did not return or raise within {timeout:g} s (hang)")
        try:
            out = reader.recv()
        except EOFError:
            proc.join()
            pytest.fail(f"the call crashed the process (exit code {proc.exitcode})")
    finally:
        reader.close()
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join()
    elapsed = time.monotonic() - t0
    assert elapsed <= timeout, f"the call took {elapsed:.1f} s (limit {timeout:g} s)"
    return out


def _outcome(out):
    if out["kind"] == "returned":
        return f"returned a {out['type']}"
    return f"raised {out['type']}: {out['msg'][:300]!r}"


def assert_library_refusal(out, path, key):
    assert out["kind"] == "raised", f"load_problem accepted the file: {_outcome(out)}"
    assert out["is"]["ProblemFileError"], f"expected ProblemFileError, {_outcome(out)}"
    msg = out["msg"]
    assert "\n" not in msg.strip(), f"message is not one line: {msg[:300]!r}"
    assert str(path) in msg, f"message does not name the file {path}: {msg[:300]!r}"
    if key is not None:
        assert key in msg.replace(str(path), ""), f"message does not name the key {key!r}: {msg[:300]!r}"


def run_cli(path, tmp_path):
    """``python -m groupplan plan PATH --out tmp_path/out --no-track --quiet``; a timeout fails the test."""
    try:
        return subprocess.run(
            [sys.executable, "-m", "groupplan", "plan", str(path), "--out", str(tmp_path / "out"), "--no-track",
             "--quiet"],
            capture_output=True, encoding="utf-8", errors="replace", timeout=CLI_TIMEOUT,
            stdin=subprocess.DEVNULL, preexec_fn=lambda: _limit_address_space(CLI_AS_LIMIT))
    except subprocess.TimeoutExpired:
        pytest.fail(f"groupplan plan {path} did not finish within {CLI_TIMEOUT} s (hang)")


def assert_clean_refusal(res, path, key):
    err = res.stderr
    shown = f"exit {res.returncode}, stderr {err[:300]!r}"
    assert res.returncode == 2, f"expected exit code 2; {shown}"
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].strip(), f"expected exactly one non-empty stderr line; {shown}"
    line = lines[0]
    assert "Traceback" not in err and "internal error" not in err, shown
    assert str(path) in line, f"stderr does not name the file {path}; {shown}"
    if key is not None:
        assert key in line.replace(str(path), ""), f"stderr does not name the key {key!r}; {shown}"


# =========================================================================== the bases are valid
def test_corpus_is_large_and_covers_the_cli():
    ids = [p.id for p in CORPUS]
    assert len(ids) >= 60 and len(set(ids)) == len(ids)
    assert len(CLI_CORPUS) >= 20
    for prefix in ("nonfinite", "magnitude", "size", "nonint", "struct", "file", "geom"):
        assert any(p.id.startswith(prefix) for p in CLI_CORPUS), prefix


def test_pentagram_fools_a_sign_only_convexity_check():
    cross = _consecutive_cross(star(0.0, 0.0, 1.0))
    assert np.all(cross > 0)


@pytest.mark.parametrize("base", list(BASES))
def test_base_loads(base, tmp_path):
    path = doc_file(BASES[base])(tmp_path)
    problem = run_isolated(lambda: gp.load_problem(path).name)
    assert problem == {"kind": "returned", "type": "str", "value": "hostile_base"}, _outcome(problem)


@pytest.mark.slow
@pytest.mark.parametrize("base", list(BASES))
def test_base_plans(base, tmp_path):
    path = doc_file(BASES[base])(tmp_path)
    res = run_cli(path, tmp_path)
    assert res.returncode == 0, f"exit {res.returncode}: {res.stderr[:500]}"
    assert (tmp_path / "out" / "plan.json").exists()


# =========================================================================== the corpus
@pytest.mark.parametrize("case", CORPUS)
def test_load_problem(case, tmp_path):
    path = case.make(tmp_path)
    out = run_isolated(lambda: type(gp.load_problem(path)).__name__)
    if case.accept:
        assert out["kind"] == "returned", f"a valid file was refused: {_outcome(out)}"
    else:
        assert_library_refusal(out, path, case.key)


@pytest.mark.slow
@pytest.mark.parametrize("case", CLI_CORPUS)
def test_cli_plan(case, tmp_path):
    path = case.make(tmp_path)
    res = run_cli(path, tmp_path)
    if case.accept:
        assert res.returncode == 0, f"a valid file was refused: exit {res.returncode}, stderr {res.stderr[:300]!r}"
    else:
        assert_clean_refusal(res, path, case.key)


# =========================================================================== 8. library API
def _assert_raised(out, cls_name, what):
    assert out["kind"] == "raised", f"{what}: {_outcome(out)}"
    assert out["is"][cls_name], f"{what}: expected {cls_name}, {_outcome(out)}"


def test_plan_of_none_is_an_input_error():
    _assert_raised(run_isolated(lambda: gp.plan(None)), "InputError", "plan(None)")


def test_negative_horizon_is_refused(tmp_path):
    problem = gp.load_problem(doc_file(BASE)(tmp_path))

    def attempt():
        try:
            bad = problem.replace(T=-1.0)
        except gp.InputError:
            return "refused at replace"
        result = gp.plan(bad)
        return f"plan returned status {getattr(result, 'status', None)!r}"

    out = run_isolated(attempt)
    if out["kind"] == "returned":
        assert out["value"] == "refused at replace", f"replace(T=-1.0): {out['value']}"
    else:
        _assert_raised(out, "InputError", "plan(problem.replace(T=-1.0))")


def test_complex_positions_are_refused():
    q = np.array([[0, 0], [1, 0], [0, 1j]]) + 0j
    _assert_raised(run_isolated(lambda: gp.group_state(q)), "InputError", "group_state(complex q)")


def test_variance_far_from_origin_is_not_degenerate():
    q = np.random.default_rng(0).normal(size=(50, 2)) * 10 + 5e6

    def attempt():
        g = gp.group_state(q, "variance")
        assert np.allclose(g.mu, q.mean(axis=0)) and g.sigma > 0
        return "ok"

    out = run_isolated(attempt)
    assert out == {"kind": "returned", "type": "str", "value": "ok"}, _outcome(out)


def test_simulate_collinear_robots_is_an_input_error():
    q = np.column_stack([np.arange(5.0), 2.0 * np.arange(5.0) + 1.0])  # on the line y = 2x + 1
    behavior = gp.Stabilize(np.array([0.0, 0.0, 1.0, 0.0, 1.0]), gp.Gains(2.0, 2.0, d=2, abstraction="covariance"),
                            d=2, abstraction="covariance")
    out = run_isolated(lambda: gp.simulate(q, behavior, 1.0))
    _assert_raised(out, "ValueError", "simulate(collinear q)")
    assert not out["is"]["RuntimeError"], f"simulate(collinear q): {_outcome(out)} (a RuntimeError)"


# ---- the library's own functions, called with wrong arguments: InputError naming the argument
def _tunnel_plan():
    mission = gp.missions.load("paper_tunnel")
    return mission, gp.plan(mission)


_API_PLAN = []


def _plan_call(fn):
    def call():
        if not _API_PLAN:
            _API_PLAN.append(_tunnel_plan())
        return fn(*_API_PLAN[0])
    return call


_I = np.eye(2)
_Q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
_G0 = gp.pack([0.0, 0.0], _I, "covariance")

API_CASES = [
    # raised numpy's LinAlgError, a matmul ValueError or "not enough values to unpack"
    ("lyapunov-strings", lambda: gp.lyapunov_gain("x", "y"), "Sigma must be numeric"),
    ("lyapunov-sizes", lambda: gp.lyapunov_gain(_I, np.eye(3)), "Sigma_dot must have shape (2, 2)"),
    ("paper-gain-matrix-rate", lambda: gp.paper_gain_2d(_I, _I), "Sigma_dot must have shape (3,)"),
    ("mahalanobis-singular", lambda: gp.mahalanobis(_Q, [0.5, 0.5], np.zeros((2, 2))), "Sigma must be positive definite"),
    ("mahalanobis-negative", lambda: gp.mahalanobis(_Q, [0.5, 0.5], -_I), "Sigma must be positive definite"),
    ("mahalanobis-mu-size", lambda: gp.mahalanobis(_Q, [0.5, 0.48, 0.0], _I), "mu must have shape (2,)"),
    ("pack-mu-size", lambda: gp.pack([0, 0, 0], _I, "covariance"), "Sigma must have shape (3, 3)"),
    # returned NaN, or a silently truncated or wrong result
    ("lyapunov-zero", lambda: gp.lyapunov_gain(np.zeros((2, 2)), _I), "Sigma must be positive definite"),
    ("lyapunov-asymmetric", lambda: gp.lyapunov_gain([[1.0, 0.5], [0.0, 1.0]], _I), "Sigma must be symmetric"),
    ("paper-gain-nan-rate", lambda: gp.paper_gain_2d(_I, [np.nan, 0, 0]), "Sigma_dot must be finite"),
    ("paper-gain-asymmetric", lambda: gp.paper_gain_2d([[1.0, 0.5], [0.0, 1.0]], [1, 0, 1]), "Sigma must be symmetric"),
    ("pack-truncates-3x3", lambda: gp.pack([0, 0], np.eye(3), "covariance"), "Sigma must have shape (2, 2)"),
    ("pack-nan-mu", lambda: gp.pack([0, np.nan], _I, "covariance"), "mu must be finite"),
    ("pack-asymmetric", lambda: gp.pack([0, 0], [[1.0, 0.5], [0.0, 1.0]], "covariance"), "Sigma must be symmetric"),
    ("unpack-indefinite", lambda: gp.unpack([0, 0, 1, 0, -1], 2, "covariance"), "g: Sigma must be positive definite"),
    ("geodesic-energy-no-robots", lambda: gp.geodesic_energy(_G0, _G0, 1.0, 0, 2, "covariance"), "n_robots must be >= 1"),
    ("geodesic-energy-negative", lambda: gp.geodesic_energy(_G0, _G0, 1.0, -5, 2, "covariance"), "n_robots must be >= 1"),
    ("geodesic-array-t", lambda: gp.Geodesic(_G0, _G0, 1.0)(np.array([0, 0.5])), "t must be a number"),
    ("geodesic-nan-t", lambda: gp.Geodesic(_G0, _G0, 1.0)(np.nan), "t must be a finite number"),
    ("plan-string-times", _plan_call(lambda m, p: p.robot_positions("a")), "times must be numbers"),
    ("plan-2d-times", _plan_call(lambda m, p: p.robot_positions(np.zeros((2, 2)))), "1-D sequence"),
    ("plan-nan-time", _plan_call(lambda m, p: p(np.nan)), "t must be finite"),
    ("plan-nan-times", _plan_call(lambda m, p: p.robot_positions([np.nan])), "times must be finite"),
    ("plan-array-call", _plan_call(lambda m, p: p(np.array([0.0, 0.5]))), "use sample(times) for many"),
    ("plan-exact-below", _plan_call(lambda m, p: p.closest_pair(exact_below=-1)), "exact_below must be >= 0"),
    # memory: 24 GB and the OOM killer, a 75 GiB allocation
    ("plan-2e8-positions", _plan_call(lambda m, p: p.robot_positions(np.linspace(0, 2, 5_000_000).repeat(4))),
     "at most 10,000,000"),
    ("track-1e9-snapshots", _plan_call(lambda m, p: gp.track(m, p, snapshots=10**9)), "at most 100,000 snapshots"),
    ("controller-nan-t", _plan_call(lambda m, p: gp.Controller(p, gains=gp.Gains(1.0, 1.0, abstraction="variance"))
                                    .step(np.nan, m.q0)), "t must be a finite number"),
    # a ZeroDivisionError, and arguments accepted whatever they were
    ("full-state-no-intervals", _plan_call(lambda m, p: gp.full_state_optimum(m, 0)), "K must be >= 1"),
    ("full-state-nan-time", _plan_call(lambda m, p: gp.full_state_optimum(m, 2, time_limit=np.nan)),
     "time_limit must be a finite number"),
    ("full-state-no-rounds", _plan_call(lambda m, p: gp.full_state_optimum(m, 2, rounds=-1)), "rounds must be >= 1"),
    # faults were checked only when a run used them, and a robot named twice was accepted
    ("faults-stuck-number", lambda: gp.Faults(stuck=-0.5), "faults.stuck must be a sequence"),
    ("faults-nan-noise", lambda: gp.Faults(broadcast_noise=np.nan), "faults.broadcast_noise must be a finite number"),
    ("faults-fractional-delay", lambda: gp.Faults(delay=1.5), "faults.delay must be a whole number"),
    ("faults-offset-string", lambda: gp.Faults(initial_offset="x"), "faults.initial_offset must be a finite vector"),
    ("faults-stuck-twice", _plan_call(lambda m, p: gp.track(m, p, faults=gp.Faults(stuck=(1, 1)))),
     "faults.stuck names a robot more than once"),
]


@pytest.mark.parametrize("call, named", [pytest.param(c, n, id=i) for i, c, n in API_CASES])
def test_public_functions_refuse_bad_arguments_naming_them(call, named):
    """Each of these raised an error from numpy or Python (LinAlgError, IndexError, TypeError,
    ZeroDivisionError, MemoryError), returned NaN, or returned a silently truncated result. Each
    is now the library's InputError naming the argument and what was expected."""
    with pytest.raises(gp.InputError) as err:
        call()
    assert named in str(err.value), str(err.value)
