"""Trajectories out, in the formats robot stacks read.

Each robot's planned motion is piecewise linear in t: a straight segment at constant velocity
between knots. It is exported as

* Crazyswarm / Crazyflie high-level-commander CSV (:func:`crazyswarm`): one file per robot,
  ``robot_007.csv`` for the robot with 0-based index 7 in the mission, header
  ``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``, one row per segment with the
  polynomial coefficients of that segment in the time since the segment's start; altitude and
  yaw constant (the user's choice); metres, seconds, radians;
* a plain table of the knots (:func:`knot_table`, CSV or NPZ): ``t, robot, x, y, vx, vy`` with
  the velocity of the segment that starts there (the motion is exactly linear in between).

Velocity jumps at knots: a quadrotor cannot change velocity instantly. :func:`velocity_jumps`
reports the largest jump; ``smooth=`` replaces each corner by a blend over ``[t_k - d, t_k + d]``,
a polynomial of degree 6 whose velocity follows the smoothstep from one segment's velocity to the
next (position, velocity and zero acceleration match at both ends: C2). Its acceleration is at
most ``(15 / 16) |dv| / d`` and it passes ``(5 / 32) |dv| d`` from the corner. The planner's every-t
guarantees hold for the straight segments only, so a smoothed trajectory is checked against the
free space and the separation on a dense time grid, and its worst values are reported
(:class:`SmoothingReport`).
"""

import pathlib
import re
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["crazyswarm", "knot_table", "velocity_jumps", "segments", "evaluate_segments", "SmoothingReport",
           "CRAZYSWARM_HEADER"]

CRAZYSWARM_HEADER = "Duration," + ",".join(f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8))


def _robots(plan, robots, n):
    if robots is None:
        return np.arange(n)
    ids = np.unique(np.asarray(robots))
    if ids.dtype.kind not in "iu" or ids.size == 0 or ids.min() < 0 or ids.max() >= n:
        raise InputError(f"robots must be robot indices in [0, {n - 1}]; got {robots!r}")
    return ids.astype(int)


def velocity_jumps(plan, q0=None):
    """Largest velocity change at a knot over every robot: ``(|dv| max, knot time, robot)``."""
    v = plan.robot_velocities(plan.times[:-1], q0)  # (K, N, 2)
    dv = np.linalg.norm(np.diff(v, axis=0), axis=2) if plan.K > 1 else np.zeros((0, v.shape[1]))
    if dv.size == 0:
        return 0.0, float("nan"), None
    k, i = np.unravel_index(int(np.argmax(dv)), dv.shape)
    return float(dv[k, i]), float(plan.times[k + 1]), int(i)


def _quintic_blend(p0, v0, v1, d):
    """Coefficients (7, ...) of the C2 blend from the incoming line (position p0 at tau = 0,
    velocity v0) to the outgoing one (velocity v1), over tau in [0, 2d], zero acceleration at both
    ends: velocity v0 + dv (10 u^3 - 15 u^4 + 6 u^5), u = tau / 2d, integrated once. Arrays of
    any shape (..., 2) blend element by element."""
    T = 2.0 * d
    dv = v1 - v0
    c = np.zeros((7, *np.shape(p0)))
    c[0], c[1] = p0, v0
    c[4] = dv * 10 / 4 / T**3
    c[5] = dv * -15 / 5 / T**4
    c[6] = dv * 6 / 6 / T**5
    return c


def segments(plan, q0=None, *, robots=None, smooth=None):
    """Every (selected) robot's trajectory as polynomial segments, all robots at once:
    ``(ids (R,), durations (S,), coefficients (S, 8, R, 2))`` with
    ``position(tau) = sum_k c[k] tau^k`` from each segment's start (the segments' durations are
    the same for every robot).

    ``smooth``: the blend half-width d in seconds (at most half the shortest interval), or None
    for the exact piecewise-linear plan (S = K); smoothed, S = 2K - 1 (a line, then a blend
    around each inner knot).
    """
    knots = plan.knot_positions(q0)  # (K + 1, N, 2)
    ids = _robots(plan, robots, knots.shape[1])
    knots = knots[:, ids]
    vel = plan.robot_velocities(plan.times[:-1], q0)[:, ids]  # (K, R, 2)
    h = np.diff(plan.times)
    K = plan.K
    if smooth is None:
        coefs = np.zeros((K, 8, *knots.shape[1:]))
        coefs[:, 0], coefs[:, 1] = knots[:-1], vel
        return ids, h, coefs
    d = float(smooth)
    # the blend's coefficient of tau^k grows like 1 / d^(k - 1): below a thousandth of an
    # interval they are no longer numbers a robot's trajectory table can hold (1e-300 gave inf)
    low, high = 1e-3 * h.min(), 0.5 * h.min()
    if not (low * (1 - 1e-9) <= d <= high * (1 + 1e-9)):
        raise InputError(f"smooth must be a blend half-width in [{low:g}, {high:g}] s (a thousandth to half of the "
                         f"shortest interval); got {smooth!r}")
    cut_in = np.r_[0.0, np.full(K - 1, d)]  # each line starts d after its knot (the first at t = 0)
    cut_out = np.r_[np.full(K - 1, d), 0.0]  # and ends d before the next (the last at T)
    coefs = np.zeros((2 * K - 1, 8, *knots.shape[1:]))
    coefs[0::2, 0] = knots[:-1] + cut_in[:, None, None] * vel
    coefs[0::2, 1] = vel
    blend = _quintic_blend(knots[1:-1] - d * vel[:-1], vel[:-1], vel[1:], d)  # (7, K - 1, R, 2)
    coefs[1::2, :7] = np.moveaxis(blend, 0, 1)
    durations = np.empty(2 * K - 1)
    durations[0::2] = h - cut_in - cut_out
    durations[1::2] = 2 * d
    return ids, durations, coefs


def evaluate_segments(durations, coefficients, times, *, derivative=0):
    """Positions (M, ...) of a piecewise polynomial (coefficients (S, 8, ...)) at the given
    times, or its ``derivative``-th derivative: Horner's rule on each segment."""
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    t = np.asarray(times, dtype=float)
    j = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(durations) - 1)
    tau = (t - starts[j]).reshape(-1, *([1] * (coefficients.ndim - 2)))
    c = coefficients
    for _ in range(derivative):
        c = c[:, 1:] * np.arange(1, c.shape[1]).reshape(1, -1, *([1] * (c.ndim - 2)))
    out = np.zeros((t.size, *c.shape[2:]))
    for k in range(c.shape[1] - 1, -1, -1):
        out = out * tau + c[j, k]
    return out


@dataclass
class SmoothingReport:
    """What smoothing did to the plan, measured on a dense grid (every robot)."""

    half_width: float
    max_jump: float
    max_acceleration: float
    max_deviation: float
    min_clearance: float
    closest_pair: float

    def to_dict(self):
        return dict(self.__dict__)


#: Robot positions a block of instants of :func:`check_smoothed` holds at once (about 16 MiB).
CHECK_BLOCK_POSITIONS = 1 << 20
#: Up to this many (selected robot, robot) pairs an instant, the closest pair is one array
#: operation over a block of instants; above, a k-d tree an instant.
CHECK_BRUTE_PAIRS = 1 << 14


def check_smoothed(plan, mission, ids, durations, coefs, half_width, samples_per_interval=40):
    """Deviation from the plan, acceleration, free-space clearance and closest pair of smoothed
    trajectories on a dense time grid (the planner's guarantees do not cover the blends), plus
    the middle of every blend (where its acceleration peaks). The selected robots are checked
    against every robot of the mission, smoothed the same way (so exports in batches add up),
    in blocks of instants of at most :data:`CHECK_BLOCK_POSITIONS` positions (memory O(N))."""
    from scipy.spatial import cKDTree

    mids = np.cumsum(durations)[0::2][:-1] + 0.5 * durations[1::2]
    times = np.union1d(np.linspace(0.0, plan.T, plan.K * samples_per_interval + 1), mids)
    every = ids.size == mission.n_robots
    all_coefs = coefs if every else segments(plan, mission.q0, smooth=half_width)[2]
    n = mission.n_robots
    # every pair of one instant at once while that is small; else a k-d tree an instant
    brute = ids.size * n <= CHECK_BRUTE_PAIRS
    block = max(1, CHECK_BLOCK_POSITIONS // (n * (ids.size if brute else 1)))
    dev, clearance, closest = 0.0, np.inf, np.inf
    for a in range(0, times.size, block):
        t = times[a:a + block]
        p_all = evaluate_segments(durations, all_coefs, t)  # (M, N, 2)
        p = p_all if every else p_all[:, ids]
        dev = max(dev, float(np.max(np.linalg.norm(p - plan.robot_positions(t, mission.q0)[:, ids], axis=-1))))
        clearance = min(clearance, float(mission.workspace.clearance(p.reshape(-1, 2), mission.robot_radius).min()))
        if n < 2:
            continue
        if brute:
            dist = np.linalg.norm(p[:, :, None, :] - p_all[:, None, :, :], axis=-1)  # (M, R, N)
            dist[:, np.arange(ids.size), ids] = np.inf  # a robot and itself
            closest = min(closest, float(dist.min()))
        else:
            for p_t, q_t in zip(p_all, p):
                closest = min(closest, float(cKDTree(p_t).query(q_t, k=2)[0][:, 1].min()))
    acc = evaluate_segments(durations, coefs, mids, derivative=2)  # (B, R, 2)
    accel = float(np.max(np.linalg.norm(acc, axis=-1))) if acc.size else 0.0
    return dev, accel, clearance, closest


def _check_inputs(plan, mission):
    from .mission import Mission
    from .planner import Plan

    if not isinstance(plan, Plan):
        raise InputError(f"plan must be a groupplan.Plan; got {type(plan).__name__}")
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a groupplan.Mission; got {type(mission).__name__}")
    reason = plan.mismatch(mission)
    if reason is not None:
        raise InputError(reason)


def crazyswarm(plan, mission, out, *, robots=None, z=1.0, yaw=0.0, smooth=None):
    """Write one Crazyswarm trajectory CSV per robot into folder ``out``.

    Parameters
    ----------
    plan : Plan
    mission : Mission
        The plan's mission (its robots, workspace and separation).
    out : path
        A folder (created if needed). Files ``robot_<n>.csv`` an earlier export left there are
        removed first, so the folder holds this export's robots only (nothing else is touched).
    robots : sequence of int, optional
        Robot indices to export (default all).
    z, yaw : float
        The constant altitude (m) and yaw (rad) of every segment.
    smooth : float, optional
        Blend half-width (s) at the knots (see the module docstring); None: the exact plan.

    Returns
    -------
    dict
        ``files``, ``max_velocity_jump`` (m/s, of the plan), and for a smoothed export the
        :class:`SmoothingReport` figures.
    """
    from .results import write_atomic

    _check_inputs(plan, mission)
    if not isinstance(out, (str, pathlib.Path)):
        raise InputError(f"out must be a folder path; got {type(out).__name__}")
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: not a folder (the export writes one file per robot into it)")
    out.mkdir(parents=True, exist_ok=True)
    from ._validate import as_real

    z = as_real(z, "z (the altitude, m)")  # finite and at most MAX_MAGNITUDE, as every length of a mission
    yaw = as_real(yaw, "yaw (rad)", low=-2 * np.pi, high=2 * np.pi)
    ids, durations, coefs = segments(plan, mission.q0, robots=robots, smooth=smooth)
    width = max(3, len(str(mission.n_robots - 1)))
    table = np.zeros((len(ids), len(durations), 33))  # per robot: duration, x, y, z, yaw coefficient blocks
    table[:, :, 0] = durations
    table[:, :, 1:9] = np.moveaxis(coefs[:, :, :, 0], 2, 0)
    table[:, :, 9:17] = np.moveaxis(coefs[:, :, :, 1], 2, 0)
    table[:, :, 17] = z
    table[:, :, 25] = yaw
    files = []
    for old in out.glob("robot_*.csv"):  # an earlier export's robots (and only those): never a mix of two
        if re.fullmatch(r"robot_\d+\.csv", old.name) and old.is_file():
            old.unlink()
    for i, rows in zip(ids, table):  # the files themselves, one per robot
        name = f"robot_{i:0{width}d}.csv"
        write_atomic(out / name, lambda fh, rows=rows: np.savetxt(fh, rows, delimiter=",", fmt="%.17g",
                                                                  header=CRAZYSWARM_HEADER, comments=""))
        files.append(name)
    jump, t_jump, who = velocity_jumps(plan, mission.q0)
    report = {"files": files, "max_velocity_jump": jump, "jump_t": t_jump, "jump_robot": who}
    if smooth is not None:
        dev, accel, clear, closest = check_smoothed(plan, mission, ids, durations, coefs, float(smooth))
        report.update(SmoothingReport(half_width=float(smooth), max_jump=jump, max_acceleration=accel,
                                      max_deviation=dev, min_clearance=clear, closest_pair=closest).to_dict())
    return report


def knot_table(plan, mission, path, *, robots=None):
    """The knots of every (selected) robot: ``t, robot, x, y, vx, vy`` (s, -, m, m, m/s, m/s), with
    the velocity of the segment that starts at the knot (zero at T). CSV, or NPZ for a path ending
    in .npz (large N)."""
    from .results import write_atomic

    _check_inputs(plan, mission)
    if not isinstance(path, (str, pathlib.Path)):
        raise InputError(f"path must be a file path; got {type(path).__name__}")
    path = pathlib.Path(path)
    if path.is_dir():
        raise InputError(f"{path}: a folder; give the file to write (.csv, or .npz for large N)")
    path.parent.mkdir(parents=True, exist_ok=True)
    knots = plan.knot_positions(mission.q0)
    vel = np.concatenate([plan.robot_velocities(plan.times[:-1], mission.q0), np.zeros((1,) + knots.shape[1:])])
    ids = _robots(plan, robots, knots.shape[1])
    k = np.repeat(np.arange(plan.K + 1), ids.size)
    table = np.column_stack([plan.times[k], np.tile(ids, plan.K + 1), knots[:, ids].reshape(-1, 2),
                             vel[:, ids].reshape(-1, 2)])
    if path.suffix == ".npz":
        write_atomic(path, lambda fh: np.savez_compressed(fh, t=plan.times, robot=ids, position=knots[:, ids],
                                                          velocity=vel[:, ids], units=np.array("s, -, m, m/s")))
    else:
        write_atomic(path, lambda fh: np.savetxt(
            fh, table, delimiter=",", fmt=["%.17g", "%d", "%.17g", "%.17g", "%.17g", "%.17g"], comments="",
            header="# groupplan plan knots: t in s, robot index, x and y in m, vx and vy in m/s (the velocity of "
                   "the straight segment that starts at the knot; the motion is linear in between)\n"
                   "t,robot,x,y,vx,vy"))
    return path
