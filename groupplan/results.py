"""Results on disk: whole, checked, and belonging together.

* Every file is written to a temporary name in the same folder and renamed into place, so an
  interrupt or a full disk never leaves a partial file under a final name (the error names the
  file).
* An output folder holds the results of one run: :func:`prepare_folder` removes the project's own
  result files (the names in :data:`RESULT_FILES`, never anything else) left by an earlier run;
  ``summary.json`` is written last and lists the files of the run, and readers require it.
* ``plan.json`` has a format version, is validated against ``plan_schema.json`` and carries the
  mission by content, so a copied result folder still works; a tampered or truncated file is
  refused naming the file and the field.
"""

import json
import math
import os
import pathlib
import stat
import tempfile
from importlib import resources

from .errors import InputError, SavedResultError

__all__ = ["RESULT_FILES", "prepare_folder", "write_atomic", "write_json", "write_plan", "read_plan",
           "read_json", "check_plan_document", "write_summary", "read_summary", "SUMMARY_FORMAT"]

#: The files groupplan writes into an output folder (and removes from a reused one).
RESULT_FILES = ("plan.json", "group.csv", "robots.csv", "robots.npz", "run.npz", "snapshots.png", "group_state.png",
                "animation.gif", "plan.png", "final.csv", "verify.json", "summary.json")
#: The files a folder's results are read from (figures can be drawn again by 'groupplan show').
DATA_FILES = ("plan.json", "group.csv", "robots.csv", "robots.npz", "run.npz", "verify.json")
SUMMARY_FORMAT = "groupplan.summary/2"
_UMASK = os.umask(0)
os.umask(_UMASK)
#: Largest saved result file read.
MAX_RESULT_BYTES = 512 * 1024 * 1024


def prepare_folder(out, inputs=()):
    """Create ``out`` if needed and remove groupplan's own result files from an earlier run;
    refuse when one of the run's ``inputs`` (a problem file) is such a file."""
    out = pathlib.Path(out)
    for given in inputs:
        path = pathlib.Path(given)
        if path.name in RESULT_FILES and path.resolve().parent == out.resolve():
            raise InputError(f"{path}: the problem file is named like a result this run writes into {out}/ (it "
                             f"would be replaced): rename it or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output folder: {exc.strerror}") from exc
    if not out.is_dir():
        raise InputError(f"{out}: not a folder")
    for name in RESULT_FILES:
        path = out / name
        if path.is_file() or path.is_symlink():
            path.unlink()
    for path in out.glob(".groupplan-*.tmp"):
        path.unlink()
    return out


def write_atomic(path, write):
    """Write a file through ``write(fh)`` on a temporary file, then rename it into place."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".groupplan-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes the file private; results are ordinary files
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise OSError(exc.errno, f"cannot write {path.name}: {exc.strerror}", str(path)) from exc
        raise
    return path


def write_json(path, data):
    """``data`` as JSON at ``path`` (atomically); non-finite floats are written as null (JSON has
    no NaN), so a check that measured NaN is still reported."""
    text = json.dumps(_finite(data), indent=1, allow_nan=False, default=_default).encode()
    return write_atomic(path, lambda fh: fh.write(text))


def _default(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite(obj):
    """``obj`` with non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _not_a_number(text):
    raise ValueError(f"{text} is not a number")


def _finite_float(text):
    """A JSON number as a float: one beyond a float's range (1e999 reads as inf) is refused."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:40]} is beyond a float's range")
    return value


def _bounded_int(text):
    """A JSON whole number, refused beyond a float's range (about 1e308: any field that is a
    number is read as a float somewhere); a smaller one too big for its field is that field's
    check's to refuse, by name."""
    digits = len(text.lstrip("-"))
    if digits > 308:
        raise ValueError(f"the whole number {text[:20]}... ({digits} digits) is beyond a float's range")
    return int(text)


def read_json(path, what):
    """A JSON document from a regular file of sane size; errors name the file."""
    path = pathlib.Path(path)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise SavedResultError(f"{path}: cannot read the {what}: {exc.strerror}") from exc
    if not stat.S_ISREG(info.st_mode):
        raise SavedResultError(f"{path}: cannot read the {what}: not a regular file")
    if info.st_size > MAX_RESULT_BYTES:
        raise SavedResultError(f"{path}: the {what} is {info.st_size:,} bytes; at most {MAX_RESULT_BYTES:,}")
    try:
        text = path.read_bytes().decode("utf-8")
        return json.loads(text, parse_constant=_not_a_number, parse_float=_finite_float, parse_int=_bounded_int)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SavedResultError(f"{path}: not a valid {what} ({type(exc).__name__}: {str(exc)[:200]})") from exc


def _plan_schema():
    return json.loads(resources.files("groupplan").joinpath("plan_schema.json").read_text())


def check_plan_document(data, source):
    """Validate a saved plan against ``plan_schema.json``; the error names the field."""
    import jsonschema

    if not isinstance(data, dict):
        raise SavedResultError(f"{source}: not a saved plan (a JSON object); got {type(data).__name__}")
    base = jsonschema.Draft202012Validator
    checker = base.TYPE_CHECKER.redefine("integer", lambda _c, x: isinstance(x, int) and not isinstance(x, bool))
    validator = jsonschema.validators.extend(base, type_checker=checker)(_plan_schema())
    err = jsonschema.exceptions.best_match(validator.iter_errors(data))
    if err is not None:
        field = ".".join(str(p) for p in err.absolute_path) or "(top level)"
        raise SavedResultError(f"{source}: {field}: {err.message[:300]}")


def write_plan(plan, mission, out):
    """plan.json: the plan, and the mission by content."""
    data = {**plan.to_dict(), "mission": mission.to_dict()}
    return write_json(pathlib.Path(out) / "plan.json", data)


def read_plan(path, *, check_target=True):
    """``(Plan, Mission)`` from a plan.json (or the folder holding it), checked against the
    mission saved with it (:meth:`Plan.mismatch`; with ``check_target`` the plan must also end at
    that mission's target: ``groupplan verify`` and ``track`` leave that to their own checks,
    which name it as a broken promise).

    Raises
    ------
    SavedResultError
        Naming the file and the field: unreadable, not JSON, wrong format, tampered numbers.
    """
    from .planner import Plan
    from .problem import problem_from_dict

    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "plan.json"
    data = read_json(path, "saved plan")
    check_plan_document(data, str(path))
    mission = None
    if "mission" in data:
        try:
            mission = problem_from_dict(data["mission"], source=f"{path}: mission")
        except InputError as exc:
            raise SavedResultError(str(exc)) from exc
    plan = Plan.from_dict(data, source=str(path), q0=mission.q0 if mission is not None else None)
    reason = plan.mismatch(mission, target=check_target) if mission is not None else None
    if reason is not None:  # the saved mission is the plan's own: a mismatch is an edited file
        raise SavedResultError(f"{path}: the plan and its saved mission disagree: {reason}")
    return plan, mission


def write_summary(out, summary):
    """summary.json, written last: the run's figures and the list of its files."""
    return write_json(pathlib.Path(out) / "summary.json", {"format": SUMMARY_FORMAT, **summary})


def read_summary(folder):
    folder = pathlib.Path(folder)
    data = read_json(folder / "summary.json", "results summary")
    if not isinstance(data, dict) or data.get("format") != SUMMARY_FORMAT or not isinstance(data.get("files"), list):
        raise SavedResultError(f"{folder / 'summary.json'}: not a groupplan results summary (format "
                               f"{SUMMARY_FORMAT!r} with a list of files)")
    for name in data["files"]:
        if name not in RESULT_FILES:
            raise SavedResultError(f"{folder}: summary.json lists {name!r}, which groupplan does not write")
        if name in DATA_FILES and not (folder / name).is_file():
            raise SavedResultError(f"{folder}: summary.json lists {name!r}, which is missing: the folder is incomplete")
    for key in ("plan", "track", "verify", "execute"):
        if key in data and not isinstance(data[key], dict):
            raise SavedResultError(f"{folder / 'summary.json'}: {key!r} must be a table of results; got "
                                   f"{type(data[key]).__name__}")
    return data
