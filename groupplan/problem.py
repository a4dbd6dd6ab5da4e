"""Mission files (TOML): one front end that builds a :class:`~groupplan.Mission`.

A file is read only if it is a regular file of at most :data:`MAX_FILE_BYTES` (a FIFO or a device
is refused before it is opened), decoded as UTF-8 (a byte-order mark is accepted), parsed, then
checked in three layers, each error one :class:`~groupplan.ProblemFileError` that names the file
and the key:

1. every number is finite with magnitude <= 1e9 (JSON Schema lets NaN through every range check);
2. the JSON Schema shipped with the package (``groupplan/problem_schema.json``,
   :func:`problem_schema`): unknown keys, types (a whole number must be written as one: ``20``,
   not ``20.0``), ranges and documented size limits;
3. the mission objects' own validation (convex polygons, overlapping cells, robots inside the
   free space and not overlapping, positive definite targets, waypoints on knots).

Robots described by a generator (a count in a box or disc, or a grid) are counted before they are
generated, so an absurd count is refused without allocating it.
"""

import json
import math
import os
import pathlib
import stat
import tomllib
from importlib import resources

import numpy as np

from .errors import InputError, ProblemFileError
from .geometry import Workspace
from .mission import MAX_ROBOTS, Constraints, Mission, SolverOptions, Target, TrackingOptions, Waypoint

__all__ = ["Problem", "load_problem", "problem_from_dict", "problem_schema", "MAX_FILE_BYTES", "MAX_DEPTH"]

#: The mission object a problem file builds (the name problem files have always used).
Problem = Mission
#: Largest problem file read.
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of tables and arrays accepted (real missions need 4).
MAX_DEPTH = 16
#: Largest magnitude of any number in a problem file.
MAX_NUMBER = 1e9
#: Largest magnitude of a whole number (a seed may exceed :data:`MAX_NUMBER`): 2^53, the last
#: one a float holds exactly (TOML and JSON whole numbers have no size limit of their own).
MAX_WHOLE = 2**53


def problem_schema():
    """The JSON Schema of the problem-file format (a dict)."""
    return json.loads(resources.files("groupplan").joinpath("problem_schema.json").read_text())


def _read_text(path):
    """The file's text, refusing what is not a regular file of sane size or not UTF-8."""
    try:
        info = os.stat(path)
    except OSError as exc:
        raise ProblemFileError(f"{path}: cannot read the problem file: {exc.strerror}") from exc
    if not stat.S_ISREG(info.st_mode):
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file (a device, FIFO or socket)"
        raise ProblemFileError(f"{path}: cannot read the problem file: it is {kind}")
    if info.st_size > MAX_FILE_BYTES:
        raise ProblemFileError(f"{path}: the problem file is {info.st_size:,} bytes; at most {MAX_FILE_BYTES:,} "
                               f"(a documented limit)")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ProblemFileError(f"{path}: cannot read the problem file: {exc.strerror}") from exc
    if len(data) > MAX_FILE_BYTES:
        raise ProblemFileError(f"{path}: the problem file is larger than {MAX_FILE_BYTES:,} bytes")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ProblemFileError(f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save "
                               f"the problem file as UTF-8") from exc


def load_problem(path: "str | os.PathLike") -> Mission:
    """Read, validate and build a :class:`~groupplan.Mission` from a TOML mission file.

    Raises
    ------
    ProblemFileError
        One error naming the file, the key and what is wrong.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ProblemFileError(f"load_problem needs the problem file's path (str or os.PathLike); got "
                               f"{type(path).__name__}")
    path = pathlib.Path(path)
    text = _read_text(path)
    if not text.strip():
        raise ProblemFileError(f"{path}: the problem file is empty")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError as exc:
        raise ProblemFileError(f"{path}: tables or arrays nested too deeply (at most {MAX_DEPTH} levels)") from exc
    return problem_from_dict(data, source=str(path))


def _key(path_parts):
    out = ""
    for p in path_parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _plain(value, path, depth=0):
    """A copy of the parsed document with numpy arrays and scalars turned into lists and numbers,
    every number checked finite and of sane magnitude, and the nesting depth limited."""
    if depth > MAX_DEPTH:
        raise InputError(f"{_key(path)}: nested too deeply (at most {MAX_DEPTH} levels)", key=_key(path))
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "c":
            raise InputError(f"{_key(path)}: must be real; got complex values", key=_key(path))
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise InputError(f"{_key(path)}: keys must be strings; got {k!r}", key=_key(path))
            out[k] = _plain(v, [*path, k], depth + 1)
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(v, [*path, i], depth + 1) for i, v in enumerate(value)]
    if isinstance(value, complex):
        raise InputError(f"{_key(path)}: must be real; got {value!r}", key=_key(path))
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_WHOLE:
        digits = len(str(abs(value))) if abs(value) < 10**4000 else "over 4000"
        raise InputError(f"{_key(path)}: must have magnitude <= {MAX_NUMBER:g}; got a whole number of {digits} digits",
                         key=_key(path))
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InputError(f"{_key(path)}: must be a finite number; got {value}", key=_key(path))
        if abs(value) > MAX_NUMBER:
            raise InputError(f"{_key(path)}: must have magnitude <= {MAX_NUMBER:g}; got {value:g}", key=_key(path))
    return value


def _validator():
    import jsonschema

    base = jsonschema.Draft202012Validator
    # a whole number must be written as one: JSON Schema's "integer" also accepts 20.0
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _checker, inst: isinstance(inst, int) and not isinstance(inst, bool))
    return jsonschema.validators.extend(base, type_checker=checker)(problem_schema())


def _describe(schema, path):
    """The description of the schema node at a document path (for error messages)."""
    node = schema
    for part in path:
        node = node.get("items", {}) if isinstance(part, int) else node.get("properties", {}).get(part, {})
        if "$ref" in node:
            node = schema["$defs"][node["$ref"].split("/")[-1]]
    return node.get("description", "")


def _schema_error(data, source):
    import jsonschema

    errors = sorted(_validator().iter_errors(data), key=lambda e: (len(e.absolute_path), list(map(str, e.absolute_path))))
    if not errors:
        return None
    # an unknown key is the likeliest mistake (a typo) and explains the others: report it first
    unknown = [e for e in errors if e.validator == "additionalProperties"]
    err = unknown[0] if unknown else jsonschema.exceptions.best_match(errors)
    msg = err.message
    if len(msg) > 300:
        msg = msg[:300] + "..."
    if err.validator == "additionalProperties":
        msg = msg.replace("Additional properties are not allowed", "unknown key(s)")
    if err.validator in ("oneOf", "anyOf", "not"):
        keys = sorted(err.instance) if isinstance(err.instance, dict) else err.instance
        described = _describe(problem_schema(), list(err.absolute_path))
        msg = f"this combination of keys is not allowed: {keys}" + (f"; expected: {described}" if described else "")
    if err.validator == "maxLength":
        msg = f"at most {err.validator_value:,} characters (a documented limit); got {len(err.instance):,}"
    if err.validator in ("minItems", "maxItems") and isinstance(err.instance, list):
        bound = "at least" if err.validator == "minItems" else "at most"
        described = _describe(problem_schema(), list(err.absolute_path))
        msg = (f"{bound} {err.validator_value} entries; got {len(err.instance)}" +
               (f" ({described})" if described else ""))
    return ProblemFileError(f"{source}: {_key(err.absolute_path)}: {msg}")


def _robot_positions(rob):
    """Initial positions from the robots table (generators counted before they run)."""
    if "positions" in rob:
        if len({len(p) for p in rob["positions"]}) != 1:
            raise InputError("robots.positions: every position must have the same number of coordinates",
                             key="robots.positions")
        q0 = np.asarray(rob["positions"], dtype=float)
        if q0.shape[1] != 2:
            raise InputError(f"robots.positions: planning is planar: positions must be (x, y); got {q0.shape[1]} "
                             f"coordinates", key="robots.positions")
        return q0
    if "grid" in rob:
        gcfg = rob["grid"]
        nx, ny = gcfg["shape"]
        if nx * ny > MAX_ROBOTS:
            raise InputError(f"robots.grid.shape: {nx} x {ny} = {nx * ny:,} robots; at most {MAX_ROBOTS:,} (a "
                             f"documented limit)", key="robots.grid.shape")
        xs, ys = np.meshgrid(np.arange(nx) * gcfg["spacing"], np.arange(ny) * gcfg["spacing"])
        q0 = np.column_stack([xs.ravel(), ys.ravel()]) + np.asarray(gcfg["origin"], float)
        if gcfg.get("jitter", 0) > 0:
            if "seed" not in rob:  # a seed was taken as 0, silently
                raise InputError("robots.seed: a jittered grid is drawn at random and needs a seed (robots.seed = 0, "
                                 "say), so that the file gives the same robots every time", key="robots.seed")
            q0 = q0 + np.random.default_rng(rob["seed"]).uniform(-gcfg["jitter"], gcfg["jitter"], q0.shape)
        elif "seed" in rob:
            raise InputError("robots.seed: a grid without jitter has nothing to draw (give robots.grid.jitter, or "
                             "drop the seed)", key="robots.seed")
        return q0
    rng = np.random.default_rng(rob["seed"])
    n = rob["count"]
    if "box" in rob:
        (x0, x1), (y0, y1) = rob["box"]
        if not (x0 < x1 and y0 < y1):
            raise InputError(f"robots.box: must be [[xmin, xmax], [ymin, ymax]] with min < max; got {rob['box']}",
                             key="robots.box")
        return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
    c, r = np.asarray(rob["disc"]["center"], float), rob["disc"]["radius"]
    rad = r * np.sqrt(rng.uniform(0, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    return c + np.column_stack([rad * np.cos(th), rad * np.sin(th)])


def mission_from_document(data):
    """Build a Mission from a schema-valid document (raises InputError with the key)."""
    rob = data["robots"]
    q0 = _robot_positions(rob)
    ws = data["workspace"]
    workspace = Workspace(bounds=ws["bounds"], corridor=ws.get("corridor", []),
                          discs=[{"center": d["center"], "radius": d["radius"]} for d in ws.get("discs", [])],
                          polygons=ws.get("polygons", []))
    hz = data["horizon"]
    T = hz.get("T")
    T_bounds = (hz["T_min"], hz["T_max"]) if "T_min" in hz else None
    solver = SolverOptions(**data.get("solver", {}))
    return Mission(
        q0, Target(**data["target"]), T, workspace, abstraction=data["abstraction"],
        constraints=Constraints(**data.get("constraints", {})),
        waypoints=[Waypoint(**w, name=f"waypoints[{k}]") for k, w in enumerate(data.get("waypoints", []))],
        robot_radius=data.get("robot_radius", 0.0), cost=data.get("cost", "energy"), T_bounds=T_bounds,
        solver=solver, tracking=TrackingOptions(**data.get("tracking", {})), name=data.get("name", "mission"),
        description=data.get("description", ""), robots_spec=None if "positions" in rob else dict(rob))


def problem_from_dict(data: dict, *, source: str = "<dict>") -> Mission:
    """Validate a parsed problem (the dict a TOML file gives; numpy arrays are accepted) and build
    a :class:`~groupplan.Mission`.

    Raises
    ------
    ProblemFileError
        ``"{source}: {key}: {what is wrong}"``, one line.
    """
    if not isinstance(data, dict):
        raise ProblemFileError(f"{source}: a problem is a table (dict) of keys; got {type(data).__name__}")
    try:
        plain = _plain(data, [])
    except InputError as exc:
        raise ProblemFileError(f"{source}: {exc}", key=exc.key) from exc
    err = _schema_error(plain, source)
    if err is not None:
        raise err
    if "name" not in plain and source != "<dict>":
        plain["name"] = pathlib.Path(source).stem
    try:
        return mission_from_document(plain)
    except InputError as exc:
        key = exc.key
        msg = str(exc)
        raise ProblemFileError(f"{source}: {msg}" if key and msg.startswith(key.split("[")[0].split(".")[0])
                               else f"{source}: {key or '(mission)'}: {msg}", key=key) from exc
