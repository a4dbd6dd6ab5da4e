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
    """Coefficients (6, 2) of the C2 blend from the incoming line (position p0 at tau = 0,
    velocity v0) to the outgoing one (velocity v1), over tau in [0, 2d], zero acceleration at both
    ends. Its velocity is v0 + (v1 - v0) s(tau / 2d) with s the smoothstep 10u^3 - 15u^4 + 6u^5."""
    T = 2.0 * d
    dv = v1 - v0
    c = np.zeros((6, 2))
    c[0], c[1] = p0, v0
    # integral of dv * (10 u^3 - 15 u^4 + 6 u^5), u = tau / T
    c[4] = dv * 10 / 4 / T**3
    c[5] = dv * -15 / 5 / T**4
    extra = dv * 6 / 6 / T**5
    return c, extra  # the tau^6 coefficient comes separately (degree 6 <= 7)


def segments(plan, q0=None, *, robots=None, smooth=None):
    """Per robot, its trajectory as polynomial segments: a list of ``(durations (S,), coefficients
    (S, 8, 2))`` with ``position(tau) = sum_k c[k] tau^k`` from each segment's start.

    ``smooth``: the blend half-width d in seconds (at most half the shortest interval), or None
    for the exact piecewise-linear plan.
    """
    knots = plan.knot_positions(q0)  # (K + 1, N, 2)
    vel = plan.robot_velocities(plan.times[:-1], q0)  # (K, N, 2)
    ids = _robots(plan, robots, knots.shape[1])
    h = np.diff(plan.times)
    if smooth is not None:
        d = float(smooth)
        if not (0 < d <= 0.5 * h.min() * (1 + 1e-9)):
            raise InputError(f"smooth must be a blend half-width in (0, {0.5 * h.min():g}] s (half the shortest "
                             f"interval); got {smooth!r}")
    out = []
    for i in ids:
        durs, coefs = [], []
        if smooth is None:
            for j in range(plan.K):
                c = np.zeros((8, 2))
                c[0], c[1] = knots[j, i], vel[j, i]
                durs.append(h[j])
                coefs.append(c)
        else:
            for j in range(plan.K):
                start = plan.times[j] + (d if j else 0.0)
                end = plan.times[j + 1] - (d if j < plan.K - 1 else 0.0)
                c = np.zeros((8, 2))
                c[0] = knots[j, i] + (start - plan.times[j]) * vel[j, i]
                c[1] = vel[j, i]
                durs.append(end - start)
                coefs.append(c)
                if j < plan.K - 1:  # the blend around knot j + 1
                    p0 = knots[j + 1, i] - d * vel[j, i]
                    c6, extra = _quintic_blend(p0, vel[j, i], vel[j + 1, i], d)
                    c = np.zeros((8, 2))
                    c[:6] = c6
                    c[6] = extra
                    durs.append(2 * d)
                    coefs.append(c)
        out.append((np.array(durs), np.array(coefs)))
    return ids, out


def evaluate_segments(durations, coefficients, times):
    """Positions (M, 2) of a piecewise polynomial at the given times (an independent evaluator
    of the exported rows: Horner's rule on each segment)."""
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    t = np.asarray(times, dtype=float)
    j = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(durations) - 1)
    tau = t - starts[j]
    out = np.zeros((t.size, coefficients.shape[2]))
    for k in range(coefficients.shape[1] - 1, -1, -1):
        out = out * tau[:, None] + coefficients[j, k]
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


def check_smoothed(plan, mission, ids, trajs, samples_per_interval=40):
    """Deviation from the plan, acceleration, free-space clearance and closest pair of smoothed
    trajectories on a dense time grid (the planner's guarantees do not cover the blends)."""
    from scipy.spatial import cKDTree

    times = np.linspace(0.0, plan.T, plan.K * samples_per_interval + 1)
    exact = plan.robot_positions(times, mission.q0)[:, ids]  # (M, R, 2)
    smooth = np.stack([evaluate_segments(d, c, times) for d, c in trajs], axis=1)
    dev = float(np.max(np.linalg.norm(smooth - exact, axis=2)))
    clearance = min(float(mission.workspace.clearance(p, mission.robot_radius).min()) for p in smooth)
    closest = min(float(cKDTree(p).query(p, k=2)[0][:, 1].min()) for p in smooth) if len(ids) > 1 else np.inf
    return dev, clearance, closest


def crazyswarm(plan, mission, out, *, robots=None, z=1.0, yaw=0.0, smooth=None):
    """Write one Crazyswarm trajectory CSV per robot into folder ``out``.

    Parameters
    ----------
    plan : Plan
    mission : Mission
        The plan's mission (its robots, workspace and separation).
    out : path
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

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name, value in (("z", z), ("yaw", yaw)):
        if not np.isfinite(value):
            raise InputError(f"{name} must be finite; got {value!r}")
    ids, trajs = segments(plan, mission.q0, robots=robots, smooth=smooth)
    width = max(3, len(str(mission.n_robots - 1)))
    files = []
    for i, (durs, coefs) in zip(ids, trajs):
        rows = np.zeros((len(durs), 33))
        rows[:, 0] = durs
        rows[:, 1:9] = coefs[:, :, 0]
        rows[:, 9:17] = coefs[:, :, 1]
        rows[:, 17] = z
        rows[:, 25] = yaw
        name = f"robot_{i:0{width}d}.csv"
        write_atomic(out / name, lambda fh, rows=rows: np.savetxt(fh, rows, delimiter=",", fmt="%.17g",
                                                                  header=CRAZYSWARM_HEADER, comments=""))
        files.append(name)
    jump, t_jump, who = velocity_jumps(plan, mission.q0)
    report = {"files": files, "max_velocity_jump": jump, "jump_t": t_jump, "jump_robot": who}
    if smooth is not None:
        dev, clear, closest = check_smoothed(plan, mission, ids, trajs)
        report.update(SmoothingReport(half_width=float(smooth), max_jump=jump, max_acceleration=15 / 16 * jump / smooth,
                                      max_deviation=dev, min_clearance=clear, closest_pair=closest).to_dict())
    return report


def knot_table(plan, mission, path, *, robots=None):
    """The knots of every (selected) robot: ``t, robot, x, y, vx, vy`` (s, -, m, m, m/s, m/s), with
    the velocity of the segment that starts at the knot (zero at T). CSV, or NPZ for a path ending
    in .npz (large N)."""
    from .results import write_atomic

    path = pathlib.Path(path)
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
