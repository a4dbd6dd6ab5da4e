"""Campaigns: batches of independent runs (faults, parameter sweeps, Monte Carlo over starts) on Dask.

    runs = [gp.campaign.Run("paper_tunnel", seed=s, faults={"stuck": 0.2}) for s in range(30)]
    rows = gp.campaign.run_all(runs)                       # a LocalCluster on this machine
    rows = gp.campaign.run_all(runs, scheduler="tcp://10.0.0.5:8786")   # an existing cluster
    print(gp.campaign.table(rows))

Each :class:`Run` is a small, picklable description (a mission by name, path or problem dict, a
seed, what to vary), and :func:`execute` is a pure function of it: every random choice (which
robots are stuck, when, the noise, the start's jitter) comes from the seed, so any row can be
replayed alone, ``gp.campaign.execute(gp.campaign.Run(**row["run"]))``, and gives the same
figures (with re-planning, up to the wall clock: a re-plan that misses its deadline on a loaded
machine changes the run; ``deadline=math.inf`` makes such a run independent of it). The batch
runs on dask.distributed (a LocalCluster of processes by default, or the scheduler at ``scheduler``); the results are gathered into one list of rows, in the order of the
runs. To use a cluster: start ``dask scheduler`` on one machine and ``dask worker tcp://HOST:8786``
on the others (each with groupplan installed), then pass ``scheduler="tcp://HOST:8786"`` (or
``groupplan bench faults --scheduler tcp://HOST:8786``).
"""

import copy
import csv
import io
import logging
import math
import re
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import GroupPlanError, InputError, MissingDependencyError
from ._validate import as_positive, as_real, as_whole

__all__ = ["Run", "execute", "run_all", "table", "write_csv", "FAULT_KEYS"]

#: The faults a run may ask for, as fractions and magnitudes (the robots and times drawn from the seed).
FAULT_KEYS = ("stuck", "lost", "noise", "delay")
#: Most local worker processes a campaign starts (each is a Python process with its own solver).
MAX_WORKERS = 256
#: Seconds to wait for a given scheduler to answer.
SCHEDULER_TIMEOUT = 10.0


@dataclass(frozen=True)
class Run:
    """One run of a campaign.

    Parameters
    ----------
    mission : str or dict
        A shipped mission's name (``groupplan.missions.names()``), a problem file's path, or a
        problem dict.
    seed : int
        Seeds every random choice of the run.
    faults : dict
        Any of ``stuck`` (fraction of robots that stop obeying at a random time in the first half
        of the mission), ``lost`` (fraction that stop reporting at a random time), ``noise``
        (standard deviation of the broadcast's noise), ``delay`` (broadcast delay in periods).
    jitter : float
        Each start position moved by Gaussian noise of this standard deviation (Monte Carlo over
        starts; a start that leaves the free space is reported as bad input, not run).
    overrides : dict
        Problem-file keys to change, dotted (``{"horizon.T": 3.0, "solver.intervals": 20}``).
    replan : float or None
        Re-plan every this many seconds (receding horizon, :func:`groupplan.execute`); None:
        track the first plan.
    buffer : float
        With ``replan``: plan with this much more separation and robot diameter (m).
    detect_periods : int
        With ``replan``: control periods of velocity mismatch before a robot is declared stuck
        (:class:`groupplan.Detection`).
    estimator_gain : float
        With ``replan``: the robots' estimator of g (:class:`groupplan.Estimator`; 1: none).
    deadline : float or None
        With ``replan``: wall-clock seconds a re-plan may take (default the re-planning period;
        ``math.inf``: never missed, so the row replays exactly on any machine).
    label : str
    """

    mission: object
    seed: int = 0
    faults: dict = field(default_factory=dict)
    jitter: float = 0.0
    overrides: dict = field(default_factory=dict)
    replan: object = None
    buffer: float = 0.0
    detect_periods: int = 1
    estimator_gain: float = 1.0
    deadline: object = None
    label: str = ""

    def __post_init__(self):
        unknown = set(self.faults) - set(FAULT_KEYS)
        if unknown:
            raise InputError(f"Run.faults: unknown fault(s) {sorted(unknown)}; expected some of {list(FAULT_KEYS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InputError(f"Run.seed must be a whole number >= 0; got {self.seed!r}")
        as_whole(self.detect_periods, "Run.detect_periods", low=1, high=1000)
        if not 0.0 < as_real(self.estimator_gain, "Run.estimator_gain", low=0.0, high=1.0):
            raise InputError(f"Run.estimator_gain must be in (0, 1]; got {self.estimator_gain!r}")
        for key in ("stuck", "lost"):
            if key in self.faults:
                as_real(self.faults[key], f"Run.faults[{key!r}]", low=0.0, high=1.0)
        if "noise" in self.faults:
            as_positive(self.faults["noise"], "Run.faults['noise']", allow_zero=True)
        if "delay" in self.faults:
            as_whole(self.faults["delay"], "Run.faults['delay']", low=0, high=1000)
        as_positive(self.jitter, "Run.jitter", allow_zero=True)
        as_positive(self.buffer, "Run.buffer", allow_zero=True)
        if self.replan is not None:
            as_positive(self.replan, "Run.replan")
        else:  # they act on re-planning only: a run without it would have ignored them
            given = [name for name, value, default in (("buffer", self.buffer, 0.0), ("detect_periods", self.detect_periods, 1),
                                                       ("estimator_gain", self.estimator_gain, 1.0),
                                                       ("deadline", self.deadline, None)) if value != default]
            if given:
                raise InputError(f"Run.{', Run.'.join(given)}: only with Run.replan (re-planning under faults); "
                                 f"this run tracks the first plan")
        if self.deadline is not None and self.deadline != math.inf:
            as_positive(self.deadline, "Run.deadline")
        if not isinstance(self.overrides, dict) or not all(isinstance(k, str) and k for k in self.overrides):
            raise InputError(f"Run.overrides must be a dict of dotted problem-file keys; got {self.overrides!r}")


def _document(run):
    from . import missions
    from .problem import _read_text

    if isinstance(run.mission, dict):
        data = copy.deepcopy(run.mission)
    else:
        import tomllib

        name = str(run.mission)
        path = missions.path(name) if name in missions.names() else name
        data = tomllib.loads(_read_text(path))
    for key, value in run.overrides.items():
        node = data
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(f"Run.overrides: {key!r} goes inside {part!r}, which is a value, not a table")
        node[last] = value
    return data


def _faults(run, mission, rng):
    from .simulate import Faults

    f, n, T = run.faults, mission.n_robots, mission.horizon
    stuck = tuple(sorted(rng.choice(n, int(round(f.get("stuck", 0.0) * n)), replace=False).tolist()))
    lost = rng.choice(n, int(round(f.get("lost", 0.0) * n)), replace=False)
    drops = ((float(rng.uniform(0.1, 0.5) * T), tuple(sorted(lost.tolist()))),) if lost.size else ()
    return Faults(broadcast_noise=float(f.get("noise", 0.0)), delay=int(f.get("delay", 0)), stuck=stuck,
                  stuck_at=float(rng.uniform(0.0, 0.5) * T) if stuck else 0.0, dropouts=drops, seed=run.seed)


def execute(run):
    """Plan and track one run; a row of plain numbers and strings (a pure function of the run)."""
    from .planner import plan as plan_mission
    from .problem import problem_from_dict
    from .tracking import track

    row = {"run": asdict(run), "label": run.label, "seed": run.seed}
    rng = np.random.default_rng(run.seed)
    t0 = time.perf_counter()
    try:
        mission = problem_from_dict(_document(run), source=f"<run {run.label or run.seed}>")
        row["mission"] = mission.name
        if run.jitter:
            mission = mission.replace(robots=mission.q0 + rng.normal(scale=run.jitter, size=mission.q0.shape))
        faults = _faults(run, mission, rng)
        if run.replan is not None:
            from .execution import Detection, Estimator, execute as execute_mission

            result = execute_mission(mission, replan_every=run.replan, faults=faults, buffer=run.buffer,
                                     detection=Detection(periods=run.detect_periods), deadline=run.deadline,
                                     estimator=Estimator(run.estimator_gain))
            row.update(result.summary_row())
        else:
            plan = plan_mission(mission)
            row["plan_s"] = time.perf_counter() - t0
            result = track(mission, plan, faults=faults, snapshots=0)
            row.update(status=plan.status, passed=result.passed, broken=",".join(p.name for p in result.broken),
                       energy_ratio=result.energy_ratio, target_error=result.target_error,
                       min_clearance=result.min_clearance, closest_pair=result.closest_pair,
                       robots_outside=result.robots_outside)
    except Exception as exc:  # noqa: BLE001 - one bad run must not lose the batch; a bug is marked as one
        status = "error" if isinstance(exc, GroupPlanError) else "internal error"
        row.update(status=status, passed=False, broken=type(exc).__name__, error=str(exc)[:300])
    row["seconds"] = time.perf_counter() - t0
    return row


def run_all(runs, *, scheduler=None, workers=2, local=False, progress=None):
    """Execute every run on Dask and gather the rows, in the order of the runs.

    Parameters
    ----------
    runs : sequence of Run
    scheduler : str, optional
        Address of an existing dask.distributed scheduler (``tcp://host:8786``); default a
        LocalCluster of ``workers`` processes on this machine.
    workers : int
    local : bool
        Run in this process, one after another (for debugging; the results are the same).
    progress : callable, optional
        Called as ``progress(done, total)`` each time a run finishes (in completion order).
    """
    runs = list(runs)
    if not all(isinstance(r, Run) for r in runs):
        raise InputError("runs must be groupplan.campaign.Run objects")
    as_whole(workers, "workers", low=1, high=MAX_WORKERS)
    if scheduler is not None and (not isinstance(scheduler, str) or
                                  not re.fullmatch(r"(tcp|tls|ucx|ws|wss)://[^\s:/]+:\d{1,5}", scheduler)):
        raise InputError(f"scheduler must be a dask scheduler address like 'tcp://host:8786'; got {scheduler!r}")
    if local:
        rows = []
        for r in runs:
            rows.append(execute(r))
            if progress is not None:
                progress(len(rows), len(runs))
        return rows
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise MissingDependencyError(
            f"campaigns run on dask.distributed, which is not installed ({exc}): "
            f"pip install \"groupplan[campaign]\", or from Python run_all(..., local=True) runs them one by one "
            f"in this process") from None
    cluster = None
    if scheduler is None:
        # silence_logs: the workers' shutdown chatter (a heartbeat to a scheduler already closing);
        # a task's own error still comes back through its future. dashboard_address ":0": the
        # scheduler's HTTP server on a free port (None still takes 8787, and warns when it is busy)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.CRITICAL)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, ValueError) as exc:  # unreachable, refused, timed out
            raise InputError(f"scheduler {scheduler}: cannot connect within {SCHEDULER_TIMEOUT:g} s "
                             f"({type(exc).__name__}: {exc or 'no answer'})") from None
    try:
        futures = client.map(execute, runs, pure=False)
        if progress is not None:
            for done, _ in enumerate(as_completed(futures), start=1):
                progress(done, len(runs))
        return client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


COLUMNS = ("mission", "label", "seed", "status", "passed", "broken", "energy_ratio", "target_error", "min_clearance",
           "closest_pair", "robots_outside", "seconds")


def table(rows, columns=COLUMNS):
    """The rows as an aligned text table."""
    def cell(v):
        if isinstance(v, float):
            return "nan" if not math.isfinite(v) else f"{v:.6g}"
        return str(v)

    present = [c for c in columns if any(c in r for r in rows)]
    body = [[cell(r.get(c, "")) for c in present] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c) for i, c in enumerate(present)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(present, widths))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths)) for b in body]
    return "\n".join(lines)


def write_csv(rows, path):
    """Every row's plain fields as CSV (the run itself as JSON in the 'run' column, for a replay)."""
    import json

    from .results import write_atomic

    keys = sorted({k for r in rows for k in r})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in r.items()})
    data = buf.getvalue().encode()
    write_atomic(path, lambda fh: fh.write(data))
    return path
