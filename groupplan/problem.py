"""Mission files (TOML), validated on load against the JSON Schema shipped with the package.

The schema (``groupplan/problem_schema.json``, :func:`problem_schema`) is the one source of truth
for the format: unknown keys, wrong types and out-of-range numbers are rejected by ``jsonschema``
with the key's path. What a schema cannot say (convexity and order of polygons, overlapping
corridor cells, an initial configuration already outside the free space, a target covariance that
is not positive definite) is checked here. Every error is one :class:`ProblemFileError` that
names the file, the key and the problem.
"""

import json
import pathlib
import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from .abstraction import containment_rho, group_state
from .errors import DegenerateConfigurationError, InputError, ProblemFileError
from .geometry import ConvexPolygon, Disc, Workspace, box

__all__ = ["Problem", "load_problem", "problem_from_dict", "problem_schema"]


def problem_schema():
    """The JSON Schema of the problem-file format (a dict)."""
    return json.loads(resources.files("groupplan").joinpath("problem_schema.json").read_text())


@dataclass
class Problem:
    """A validated mission. Built by :func:`load_problem` or :func:`problem_from_dict`.

    Attributes
    ----------
    q0 : (N, 2) ndarray
        Initial robot positions.
    abstraction : {"covariance", "variance"}
    robot_radius : float
    T : float or None
        Fixed horizon; None when free (then ``T_bounds``).
    T_bounds : (float, float) or None
    target : dict
        ``mu`` (2,) and ``Sigma`` (2, 2) / ``sigma`` when a state is given, ``region`` a ConvexPolygon.
    waypoints : list of dict
        ``t`` and any of ``mu``, ``Sigma``/``sigma``, ``region``.
    workspace : Workspace
    constraints : dict
        ``bound``, ``grouping``, ``separation``, ``min_eigenvalue``, ``max_speed`` (None when off).
    cost : {"energy", "time"}
    solver : dict
        ``intervals``, ``max_iter``, ``tol``, ``verbose``.
    tracking : dict
        ``control_period``, ``dt``, ``K_mu``, ``k_sigma``.
    """

    name: str
    source: str
    q0: np.ndarray
    abstraction: str
    robot_radius: float
    T: float | None
    T_bounds: tuple | None
    target: dict
    waypoints: list
    workspace: Workspace
    constraints: dict
    cost: str
    solver: dict
    tracking: dict
    description: str = ""
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def n_robots(self):
        return self.q0.shape[0]

    @property
    def dim(self):
        return self.q0.shape[1]

    @property
    def g0(self):
        return group_state(self.q0, self.abstraction).vector

    @property
    def rho(self):
        """Scale of the enclosing set used by the constraints (DESIGN.md sec. 5)."""
        return containment_rho(self.q0, self.abstraction, self.constraints["bound"])

    def replace(self, **changes):
        """A copy with some fields replaced (for example another ``q0`` or ``solver``)."""
        import dataclasses

        return dataclasses.replace(self, **changes)


def load_problem(path):
    """Read, validate and build a :class:`Problem` from a TOML mission file.

    Raises
    ------
    ProblemFileError
        One error naming the file, the key and what is wrong.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ProblemFileError(f"{path}: cannot read the problem file: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: not valid TOML: {exc}") from exc
    return problem_from_dict(data, source=str(path))


def _describe(schema, path):
    """The description of the schema node at a document path (for error messages)."""
    node = schema
    for part in path:
        if isinstance(part, int):
            node = node.get("items", {})
        else:
            node = node.get("properties", {}).get(part, {})
        if "$ref" in node:
            node = schema["$defs"][node["$ref"].split("/")[-1]]
    return node.get("description", "")


def _key(path_parts):
    out = ""
    for p in path_parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def problem_from_dict(data, *, source="<dict>"):
    """Validate a parsed problem (the dict a TOML file gives) and build a :class:`Problem`."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(problem_schema())
    errors = sorted(validator.iter_errors(data), key=lambda e: (len(e.absolute_path), list(map(str, e.absolute_path))))
    if errors:
        # an unknown key is the likeliest mistake (a typo) and explains the others: report it first
        unknown = [e for e in errors if e.validator == "additionalProperties"]
        err = unknown[0] if unknown else jsonschema.exceptions.best_match(errors)
        msg = err.message
        if err.validator == "additionalProperties":
            msg = msg.replace("Additional properties are not allowed", "unknown key(s)")
        if err.validator in ("oneOf", "anyOf", "not"):
            keys = sorted(err.instance) if isinstance(err.instance, dict) else err.instance
            described = _describe(problem_schema(), list(err.absolute_path))
            msg = f"this combination of keys is not allowed: {keys}" + (f"; expected: {described}" if described else "")
        raise ProblemFileError(f"{source}: {_key(err.absolute_path)}: {msg}")

    def fail(key, problem):
        raise ProblemFileError(f"{source}: {key}: {problem}")

    def polygon(verts, key):
        try:
            return ConvexPolygon(verts, name=key)
        except InputError as exc:
            fail(key, str(exc).split(": ", 1)[1])

    # ---- robots
    rob = data["robots"]
    if "positions" in rob:
        if len({len(p) for p in rob["positions"]}) != 1:
            fail("robots.positions", "every position must have the same number of coordinates")
        q0 = np.asarray(rob["positions"], dtype=float)
    elif "grid" in rob:
        gcfg = rob["grid"]
        nx, ny = gcfg["shape"]
        xs, ys = np.meshgrid(np.arange(nx) * gcfg["spacing"], np.arange(ny) * gcfg["spacing"])
        q0 = np.column_stack([xs.ravel(), ys.ravel()]) + np.asarray(gcfg["origin"], float)
        if gcfg.get("jitter", 0) > 0:
            q0 = q0 + np.random.default_rng(rob.get("seed", 0)).uniform(-gcfg["jitter"], gcfg["jitter"], q0.shape)
    else:
        rng = np.random.default_rng(rob["seed"])
        n = rob["count"]
        if "box" in rob:
            (x0, x1), (y0, y1) = rob["box"]
            if not (x0 < x1 and y0 < y1):
                fail("robots.box", f"must be [[xmin, xmax], [ymin, ymax]] with min < max; got {rob['box']}")
            q0 = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
        else:
            c, r = np.asarray(rob["disc"]["center"], float), rob["disc"]["radius"]
            rad = r * np.sqrt(rng.uniform(0, 1, n))
            th = rng.uniform(0, 2 * np.pi, n)
            q0 = c + np.column_stack([rad * np.cos(th), rad * np.sin(th)])
    if q0.shape[1] != 2:
        fail("robots.positions", f"planning is planar: positions must be (x, y); got {q0.shape[1]} coordinates")
    abstraction = data["abstraction"]
    try:
        group_state(q0, abstraction)
    except DegenerateConfigurationError as exc:
        fail("robots", str(exc))
    radius = float(data.get("robot_radius", 0.0))

    # ---- horizon
    hz = data["horizon"]
    if "T" in hz:
        T, T_bounds = float(hz["T"]), None
    else:
        if not hz["T_min"] < hz["T_max"]:
            fail("horizon", f"T_min must be < T_max; got {hz['T_min']} and {hz['T_max']}")
        T, T_bounds = None, (float(hz["T_min"]), float(hz["T_max"]))

    # ---- workspace
    ws = data["workspace"]
    (x0, x1), (y0, y1) = ws["bounds"]
    if not (x0 < x1 and y0 < y1):
        fail("workspace.bounds", f"must be [[xmin, xmax], [ymin, ymax]] with min < max; got {ws['bounds']}")
    cells = [polygon(c, f"workspace.corridor[{k}]") for k, c in enumerate(ws.get("corridor", []))]
    for k in range(len(cells) - 1):
        centre, r_in = cells[k].intersection_centroid(cells[k + 1])
        if centre is None:
            fail(f"workspace.corridor[{k + 1}]", f"does not overlap cell {k}: consecutive cells must overlap")
    discs = [Disc(np.asarray(d["center"], float), float(d["radius"]), name=f"workspace.discs[{k}]")
             for k, d in enumerate(ws.get("discs", []))]
    polys = [polygon(p, f"workspace.polygons[{k}]") for k, p in enumerate(ws.get("polygons", []))]
    workspace = Workspace(bounds=box(x0, x1, y0, y1, "workspace.bounds"), cells=cells, discs=discs, polygons=polys)
    clearance = workspace.clearance(q0, radius)
    if clearance.min() < 0:
        i = int(np.argmin(clearance))
        fail("robots", f"initial configuration already outside the free space: robot {i} at "
                       f"{np.round(q0[i], 6).tolist()} (radius {radius}) is {-clearance[i]:.4g} outside "
                       f"the corridor/bounds or inside an obstacle")

    # ---- target and waypoints
    def state(entry, key):
        out = {}
        if "mu" in entry:
            out["mu"] = np.asarray(entry["mu"], float)
        if abstraction == "variance" and "Sigma" in entry:
            fail(f"{key}.Sigma", "the variance abstraction takes sigma (a number), not Sigma")
        if abstraction == "covariance" and "sigma" in entry:
            fail(f"{key}.sigma", "the covariance abstraction takes Sigma (a 2x2 matrix), not sigma")
        if "sigma" in entry:
            out["sigma"] = float(entry["sigma"])
        if "Sigma" in entry:
            S = np.asarray(entry["Sigma"], float)
            if not np.allclose(S, S.T) or np.linalg.eigvalsh(0.5 * (S + S.T))[0] <= 0:
                fail(f"{key}.Sigma", f"must be symmetric positive definite; got {S.tolist()}")
            out["Sigma"] = 0.5 * (S + S.T)
        if "region" in entry:
            out["region"] = polygon(entry["region"], f"{key}.region")
        return out

    target = state(data["target"], "target")
    if "mu" in target and ("sigma" not in target and "Sigma" not in target) and "region" not in target:
        fail("target", f"a target mean needs its spread too: give {'sigma' if abstraction == 'variance' else 'Sigma'}, or a region")
    if T is None and data.get("cost", "energy") != "time":
        fail("horizon", "a free horizon (T_min, T_max) needs cost = \"time\"")
    if data.get("cost") == "time" and "max_speed" not in data.get("constraints", {}):
        fail("constraints.max_speed", "minimum-time planning needs a speed limit (constraints.max_speed)")
    solver = {"intervals": 40, "max_iter": 3000, "tol": 1e-8, "verbose": False, **data.get("solver", {})}
    waypoints = []
    for k, w in enumerate(data.get("waypoints", [])):
        wp = {"t": float(w["t"]), **state(w, f"waypoints[{k}]")}
        if T is None:
            fail(f"waypoints[{k}]", "waypoints need a fixed horizon T")
        if not wp["t"] < T:
            fail(f"waypoints[{k}].t", f"must lie inside (0, T = {T}); got {wp['t']}")
        knot = wp["t"] / T * solver["intervals"]  # checked again in plan() when intervals is overridden
        if abs(knot - round(knot)) > 1e-9:
            fail(f"waypoints[{k}].t", f"must fall on a knot: a multiple of T/intervals = {T / solver['intervals']:.6g}; got {wp['t']}")
        waypoints.append(wp)

    constraints = {"bound": "invariant", "grouping": None, "separation": None, "min_eigenvalue": None,
                   "max_speed": None, **data.get("constraints", {})}
    tracking = {"control_period": 0.01, "dt": None, "K_mu": 2.0, "k_sigma": 2.0, **data.get("tracking", {})}
    problem = Problem(
        name=data.get("name", pathlib.Path(source).stem), source=source, q0=q0, abstraction=abstraction,
        robot_radius=radius, T=T, T_bounds=T_bounds, target=target, waypoints=waypoints, workspace=workspace,
        constraints=constraints, cost=data.get("cost", "energy"), solver=solver, tracking=tracking,
        description=data.get("description", ""), raw=data)
    sep, grp = constraints["separation"], constraints["grouping"]
    if sep is not None and grp is not None and sep >= grp:
        fail("constraints", f"separation ({sep}) must be smaller than grouping ({grp})")
    if sep is not None and sep < 2 * radius:
        fail("constraints.separation", f"must be >= 2 robot_radius = {2 * radius} so that robots cannot touch; got {sep}")
    return problem
