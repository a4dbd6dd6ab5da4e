"""What a closed-loop run recorded, and its round trip through an NPZ file."""

import json
import math
from dataclasses import dataclass, field, fields

import numpy as np

from ..abstraction import as_abstraction
from ..errors import SavedResultError
from .faults import Faults

__all__ = ["SimulationResult", "RUN_FORMAT"]

#: Format of a run saved with :meth:`SimulationResult.to_npz`.
RUN_FORMAT = "groupplan.run/2"


@dataclass
class SimulationResult:
    """Everything a closed-loop run recorded.

    Attributes
    ----------
    t : (K + 1,) ndarray
        Control instants, the last one the final time.
    g : (K + 1, n) ndarray
        Realised group state at the control instants (over the robots present).
    g_broadcast : (K, n) ndarray
        The group state the robots received (noisy, delayed).
    g_dot_cmd : (K, n) ndarray
        Commanded group velocity the robots received.
    g_dot_realised : (K, n) ndarray
        ``dphi(q) u`` at the control instant, from the robots' actual velocities.
    energy : (K + 1,) ndarray
        Cumulative ``integral sum_i |u_i|^2 dt``.
    step_t : (S + 1,) ndarray
        Integration instants.
    margin : (S + 1,) ndarray
        Containment margin ``1 - sqrt(max_i m_i / rho)`` of the worst robot at each integration
        instant, in the ellipse (covariance) or circle (variance) of scale rho about the realised
        (mu, Sigma).
    monitors : dict of name -> (S + 1,) ndarray
        The values of the run's monitors at the integration instants (free-space clearance,
        separation, ...), and ``summaries``: their worst value, when, and how many broke them.
    speed_max : (N,) ndarray
        Largest speed of each robot over the run.
    positions : (K + 1, R, d) ndarray
        Positions of the recorded robots ``robot_ids`` at the control instants.
    robot_ids : (R,) ndarray
    snapshot_t : (M,) ndarray
        Instants at which every robot's position was kept.
    snapshots : (M, N, d) float32 ndarray
    q_final : (N, d) ndarray
    present : (N,) bool ndarray
        Robots still present (reporting) at the end.
    stuck : (N,) bool ndarray
        Robots that ignored commands (a fault).
    speed : (S + 1,) ndarray
        The fastest robot's speed at each integration step.
    abstraction, rho, bound, n_robots, control_period, dt, integrator, hold, faults
        The settings the run used.
    """

    t: np.ndarray
    g: np.ndarray
    g_broadcast: np.ndarray
    g_dot_cmd: np.ndarray
    g_dot_realised: np.ndarray
    energy: np.ndarray
    step_t: np.ndarray
    margin: np.ndarray
    speed_max: np.ndarray
    positions: np.ndarray
    robot_ids: np.ndarray
    q_final: np.ndarray
    present: np.ndarray
    rho: float
    bound: str
    abstraction: object
    n_robots: int
    control_period: float
    dt: float
    integrator: str
    faults: Faults = field(default_factory=Faults)
    hold: str = "group"
    monitors: dict = field(default_factory=dict)
    summaries: dict = field(default_factory=dict)
    snapshot_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    snapshots: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2), np.float32))
    stuck: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def energy_total(self):
        """Total robot energy ``integral sum |u_i|^2 dt`` over the run."""
        return float(self.energy[-1])

    @property
    def min_margin(self):
        """Worst containment margin over every robot and every integration instant."""
        return float(self.margin.min())

    @property
    def g_final(self):
        return self.g[-1]

    @property
    def monitor(self):
        """The free-space clearance record, if the run had one (NaN otherwise)."""
        return self.monitors.get("free space", np.full(self.step_t.size, np.nan))

    def __repr__(self):
        return (f"SimulationResult({self.abstraction.name}, N={self.n_robots}, t = 0..{self.t[-1]:g}, "
                f"Tc={self.control_period:g}, hold={self.hold!r}, energy={self.energy_total:.6g}, "
                f"min_margin={self.min_margin:.3g}, present={int(self.present.sum())})")

    # ------------------------------------------------------------------ NPZ
    def to_npz(self, path):
        """Write every field to an NPZ file (a path or a binary file object; the inverse of
        :meth:`from_npz`)."""
        arrays = {}
        meta = {"format": RUN_FORMAT, "abstraction": self.abstraction.name, "dim": self.abstraction.dim,
                "faults": self.faults.to_dict(), "summaries": self.summaries,
                "monitor_names": sorted(self.monitors)}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("abstraction", "faults", "summaries", "monitors"):
                continue
            if isinstance(value, np.ndarray):
                arrays[f.name] = value
            else:
                meta[f.name] = value
        for name, values in self.monitors.items():
            arrays[f"monitor:{name}"] = np.asarray(values)
        arrays["meta"] = np.array(json.dumps(meta, default=float))
        if hasattr(path, "write"):
            np.savez_compressed(path, **arrays)
            return
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def from_npz(cls, path):
        """Read a run written by :meth:`to_npz`.

        Raises
        ------
        SavedResultError
            Naming the file: not an NPZ of a run, truncated, a missing field, wrong shapes.
        """
        import zipfile

        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
            raise SavedResultError(f"{path}: not a readable run file ({type(exc).__name__}: {exc})") from exc
        try:
            meta = json.loads(str(data.pop("meta")))
            if not isinstance(meta, dict):
                raise SavedResultError(f"{path}: its meta field holds {type(meta).__name__} {str(meta)[:40]!r}; "
                                       f"expected the run's description (a JSON object)")
            if meta.get("format") != RUN_FORMAT:
                raise SavedResultError(f"{path}: format {meta.get('format')!r}; expected {RUN_FORMAT!r}")
            monitors = {name: data.pop(f"monitor:{name}") for name in meta["monitor_names"]}
            kwargs = {f.name: data[f.name] for f in fields(cls) if f.name in data}
            for key in ("rho", "bound", "n_robots", "control_period", "dt", "integrator", "hold"):
                kwargs[key] = meta[key]
            result = cls(abstraction=as_abstraction(meta["abstraction"], meta["dim"]),
                         faults=Faults.from_dict(meta["faults"]), summaries=meta["summaries"], monitors=monitors,
                         **kwargs)
        except SavedResultError:
            raise
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise SavedResultError(f"{path}: incomplete or inconsistent run file (missing or bad field {exc})") from exc
        for name in ("t", "g", "g_broadcast", "g_dot_cmd", "g_dot_realised", "energy", "step_t", "margin", "speed_max",
                     "positions", "q_final", "snapshot_t", "snapshots", "speed", *[f"monitor:{m}" for m in monitors]):
            value = monitors[name[8:]] if name.startswith("monitor:") else getattr(result, name)
            if not (isinstance(value, np.ndarray) and value.dtype.kind in "fiu"):
                raise SavedResultError(f"{path}: field {name!r} holds {getattr(value, 'dtype', type(value).__name__)}; "
                                       f"expected numbers")
        for name in ("control_period", "dt", "rho"):
            value = getattr(result, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise SavedResultError(f"{path}: meta {name!r} is {value!r}; expected a finite number > 0")
        if not isinstance(result.summaries, dict):
            raise SavedResultError(f"{path}: meta 'summaries' is {type(result.summaries).__name__}; expected an object")
        K = result.t.size - 1
        n = result.abstraction.size
        d, ids = result.abstraction.dim, np.asarray(result.robot_ids)
        N, S, M = result.n_robots, result.step_t.shape, result.snapshot_t.size
        finite = lambda *a: all(bool(np.isfinite(x).all()) for x in a)  # noqa: E731
        checks = [("t", result.t.ndim == 1 and K >= 1 and finite(result.t) and bool(np.all(np.diff(result.t) > 0))),
                  ("g", finite(result.g)), ("energy", finite(result.energy)),
                  ("step_t", result.step_t.ndim == 1 and finite(result.step_t) and bool(np.all(np.diff(result.step_t) > 0))),
                  ("g_broadcast", result.g_broadcast.shape == (K, n)), ("g_dot_cmd", result.g_dot_cmd.shape == (K, n)),
                  ("g_dot_realised", result.g_dot_realised.shape == (K, n)),
                  ("speed", result.speed.shape in (S, (0,))), ("speed_max", result.speed_max.shape == (N,)),
                  ("present", result.present.shape == (N,) and result.present.dtype == bool),
                  ("stuck", result.stuck.shape in ((N,), (0,)) and result.stuck.dtype == bool),
                  ("snapshot_t", result.snapshot_t.ndim == 1 and finite(result.snapshot_t)
                   and bool(np.all(np.diff(result.snapshot_t) > 0))),
                  ("snapshots", result.snapshots.shape in ((M, N, d), (0, 0, d)) and finite(result.snapshots)),
                  *[(f"monitor:{m}", v.shape == S) for m, v in monitors.items()],
                  ("g", result.g.shape == (K + 1, n)), ("energy", result.energy.shape == (K + 1,)),
                  ("margin", result.margin.shape == result.step_t.shape),
                  ("positions", result.positions.shape == (K + 1, ids.size, d)
                   and bool(np.isfinite(result.positions).all())),
                  ("robot_ids", ids.ndim == 1 and ids.dtype.kind in "iu" and np.unique(ids).size == ids.size
                   and (ids.size == 0 or 0 <= ids.min() and ids.max() < result.n_robots)),
                  ("q_final", result.q_final.shape == (result.n_robots, d) and finite(result.q_final))]
        for name, ok in checks:
            if not ok:
                raise SavedResultError(f"{path}: field {name!r} is inconsistent (its shape, its values, or against "
                                       f"the other fields: at least two increasing times, one row per recorded robot, "
                                       f"finite positions, distinct robot ids below n_robots)")
        return result
