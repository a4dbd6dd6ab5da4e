"""Closed-loop simulation of N robots under the decoupled law (paper sec. 3.3, 4; docs/design.md sec. 7).

Every control period the group node computes ``g = phi(q)`` over the robots still present,
evaluates the behaviour and broadcasts ``(g, g_dot_cmd)``: O(1) numbers, whatever N. Between
broadcasts every robot moves by the hold strategy (:mod:`groupplan.simulate.hold`): it holds the
velocity it computed, or keeps applying the law with the broadcast extrapolated along the
broadcast velocity, integrated by RK4 or Euler with step ``dt``. The robots are rows of one array
throughout: one vectorised pass a step, whatever N.

Nothing is hidden: a NaN, a blow-up or a degenerate Sigma during the run stops it with a
:class:`SimulationError` that names the time and the cause; a degenerate *start* is bad input.
"""

import numpy as np

from .._validate import as_positions, as_positive, check_choice
from ..abstraction import BOUND_MODES, LAW_METHODS, as_abstraction, containment_rho
from ..errors import DegenerateConfigurationError, InputError, SimulationError
from .faults import Faults
from .hold import hold_of
from .integrators import integrator_of
from .monitors import Containment
from .result import SimulationResult

__all__ = ["simulate", "GroupNode", "Recorder", "DEFAULT_RECORDED"]

#: Robots whose trajectories are recorded when ``record`` is not given: all up to this N.
DEFAULT_RECORDED = 1000


class GroupNode:
    """The group node: measures g over the robots present, adds the broadcast's faults (noise,
    delay) and evaluates the behaviour."""

    def __init__(self, abstraction, behavior, faults, n_robots):
        self.abstraction, self.behavior, self.faults = abstraction, behavior, faults
        self.rng = np.random.default_rng(faults.seed)
        self.history = []

    def measure(self, t, q, present, where):
        """``(q_present, mu, Sigma, deviations)``; raises :class:`SimulationError` on an invalid state."""
        ab = self.abstraction
        qa = q if present.all() else q[present]
        if qa.shape[0] < ab.dim + 1:
            raise SimulationError(f"t = {t:.6g}: only {qa.shape[0]} robots left, need >= {ab.dim + 1}")
        mu, Sigma, dev = ab.moments(qa)
        if not (np.isfinite(mu).all() and np.isfinite(Sigma).all()) or np.trace(Sigma) > 1e30:
            raise SimulationError(f"t = {t:.6g}: robot positions blew up (non-finite or > 1e15) {where}")
        try:
            ab.check_nondegenerate(mu, Sigma, name="the robots' configuration")
        except DegenerateConfigurationError as exc:
            raise SimulationError(f"t = {t:.6g}: degenerate configuration {where}: {exc}") from exc
        return qa, mu, Sigma, dev

    def broadcast(self, t, g):
        """``(t_b, g_b, cmd_b)``: what the robots receive at t (noisy, delayed)."""
        f = self.faults
        g_meas = g + (self.rng.normal(scale=f.broadcast_noise, size=g.size) if f.broadcast_noise else 0.0)
        cmd = np.asarray(self.behavior(t, g_meas), dtype=float)
        if cmd.shape != (g.size,) or not np.isfinite(cmd).all():
            raise SimulationError(f"t = {t:.6g}: behaviour returned {cmd.tolist()}, expected {g.size} finite numbers")
        self.history.append((t, g_meas, cmd))
        keep = len(self.history) - 1 - f.delay
        out = self.history[max(0, keep)]
        del self.history[: max(0, keep)]
        return out


class Recorder:
    """What a run keeps, and when (like diffrax's SaveAt): the group at every control instant,
    the recorded robots at every control instant, every robot at the snapshot instants, the
    containment margin and the monitors at every integration step."""

    def __init__(self, n_per, n_sub, Tc, h, ids, n_robots, d, n, snapshot_t):
        self.t = np.arange(n_per + 1) * Tc
        self.g = np.empty((n_per + 1, n))
        self.g_broadcast = np.empty((n_per, n))
        self.g_dot_cmd = np.empty((n_per, n))
        self.g_dot_realised = np.empty((n_per, n))
        self.energy = np.zeros(n_per + 1)
        self.step_t = np.arange(n_per * n_sub + 1) * h
        self.margin = np.empty(n_per * n_sub + 1)
        self.ids = ids
        self.positions = np.empty((n_per + 1, ids.size, d))
        self.speed_max = np.zeros(n_robots)
        self.snapshot_t = np.asarray(snapshot_t, dtype=float)
        self.snapshots = np.full((self.snapshot_t.size, n_robots, d), np.nan, dtype=np.float32)
        self._snap_step = np.round(self.snapshot_t / h).astype(int)
        self.h = h

    def control(self, k, g, q):
        self.g[k] = g
        self.positions[k] = q[self.ids]

    def step(self, s, q):
        for m in np.flatnonzero(self._snap_step == s):
            self.snapshots[m] = q


def _recorded(record, n_rob):
    if record is None:
        return np.arange(n_rob) if n_rob <= DEFAULT_RECORDED else np.linspace(0, n_rob - 1, DEFAULT_RECORDED).astype(int)
    if np.ndim(record) == 0:
        if isinstance(record, bool) or not isinstance(record, (int, np.integer)) or record < 0:
            raise InputError(f"record must be a robot count >= 0 or robot indices; got {record!r}")
        return np.linspace(0, n_rob - 1, min(int(record), n_rob)).astype(int) if record else np.zeros(0, int)
    ids = np.unique(np.asarray(record, dtype=int))
    if ids.size and (ids.min() < 0 or ids.max() >= n_rob):
        raise InputError(f"record indices must lie in [0, {n_rob - 1}]; got {ids.min()}..{ids.max()}")
    return ids


def simulate(q0, behavior, t_final, *, control_period=0.01, dt=None, integrator="rk4", faults=None,
             bound="invariant", record=None, method="auto", progress=None, monitors=(), hold="group",
             snapshots=0):
    """Run N robots in closed loop under a group behaviour.

    Parameters
    ----------
    q0 : (N, d) array_like
        Initial positions.
    behavior : callable ``(t, g) -> g_dot``
        A :class:`~groupplan.Stabilize` or :class:`~groupplan.Track` (anything with an
        ``abstraction`` attribute).
    t_final : float
        A whole number of control periods.
    control_period : float, keyword-only
        Period of the group node's broadcast.
    dt : float, optional, keyword-only
        Integration (and monitoring) step; ``control_period / dt`` a whole number. Default: the
        control period.
    integrator : {"rk4", "euler"}, keyword-only
        For ``hold="group"`` (a held velocity is integrated exactly).
    faults : Faults, optional, keyword-only
    bound : {"invariant", "worst_case", "paper"}, keyword-only
        Enclosing set the containment margin is measured in; rho* of ``"invariant"`` is taken from
        the initial configuration.
    record : int or sequence of int, optional, keyword-only
        Robots recorded at every control instant: their indices, or how many (evenly spaced).
        Default: all of them for N <= 1000, else 1000.
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        How the robots compute the gain A.
    progress : callable ``(fraction) -> None``, optional, keyword-only
        Called after every control period.
    monitors : sequence of monitors, keyword-only
        Callables ``monitor(t, q_present, ids_present) -> float`` checked at every integration
        step (:mod:`groupplan.simulate.monitors`); their records are in ``result.monitors``.
    hold : {"group", "velocity"}, keyword-only
        What the robots do between broadcasts (:mod:`groupplan.simulate.hold`).
    snapshots : int, keyword-only
        Evenly spaced instants at which every robot's position is kept (float32).

    Returns
    -------
    SimulationResult

    Raises
    ------
    InputError
        Bad arguments, or a degenerate initial configuration.
    SimulationError
        The run became invalid: non-finite positions, a degenerate configuration, or a broadcast
        group state outside G. The message names the time and the cause.
    """
    q = as_positions(q0, "q0").copy(order="C")
    n_rob, d = q.shape
    if not callable(behavior) or not hasattr(behavior, "abstraction"):
        raise InputError(f"behavior must be callable (t, g) -> g_dot with an abstraction attribute (groupplan.Stabilize "
                         f"or groupplan.Track); got {type(behavior).__name__}")
    ab = as_abstraction(behavior.abstraction)
    if ab.dim != d:
        raise InputError(f"behavior is for d = {ab.dim}; q0 has shape {q.shape}")
    check_choice(bound, BOUND_MODES, "bound")
    check_choice(method, LAW_METHODS, "method")
    stepper = integrator_of(integrator)
    holder = hold_of(hold, ab, stepper, method)
    Tc = as_positive(control_period, "control_period")
    h = Tc if dt is None else as_positive(dt, "dt")
    n_sub = int(round(Tc / h))
    if n_sub < 1 or abs(n_sub * h - Tc) > 1e-9 * Tc:
        raise InputError(f"control_period / dt must be a whole number; got {Tc} / {h} = {Tc / h:.6g}")
    t_final = as_positive(t_final, "t_final")
    n_per = int(round(t_final / Tc))
    if abs(n_per * Tc - t_final) > 1e-9 * max(1.0, t_final):
        raise InputError(f"t_final must be a whole number of control periods; got {t_final} / {Tc} = {t_final / Tc:.6g}")
    faults = Faults() if faults is None else faults
    if not isinstance(faults, Faults):
        raise InputError(f"faults must be a groupplan.Faults; got {type(faults).__name__}")
    stuck, drops = faults.checked(n_rob, d)
    q = faults.apply_initial(q)
    rho = containment_rho(q, ab, bound)  # raises DegenerateConfigurationError (bad input) at t = 0
    ids = _recorded(record, n_rob)
    if isinstance(snapshots, bool) or not isinstance(snapshots, (int, np.integer)) or snapshots < 0:
        raise InputError(f"snapshots must be a whole number >= 0; got {snapshots!r}")
    rec = Recorder(n_per, n_sub, Tc, h, ids, n_rob, d, ab.size, np.linspace(0.0, n_per * Tc, int(snapshots)))
    containment = Containment(ab, rho, n_rob)
    node = GroupNode(ab, behavior, faults, n_rob)
    present = np.ones(n_rob, bool)
    stuck_now = np.zeros(n_rob, bool)
    energy, drop_k = 0.0, 0
    every = np.arange(n_rob)
    monitor_values = {m.name: np.full(n_per * n_sub + 1, np.nan) for m in monitors}

    def watch(s, tau, qa, mu, Sigma):
        idx = None if qa.shape[0] == n_rob else every[present]
        rec.margin[s] = containment.measure(tau, qa, idx, mu, Sigma)
        for m in monitors:
            monitor_values[m.name][s] = m(tau, qa, idx)
        rec.step(s, q)

    for k in range(n_per):
        t = k * Tc
        while drop_k < len(drops) and drops[drop_k][0] <= t + 1e-12 * Tc:
            present[drops[drop_k][1]] = False
            drop_k += 1
        if not stuck_now.any() and stuck.any() and t >= faults.stuck_at - 1e-12 * Tc:
            stuck_now = stuck
        moving = present & ~stuck_now
        qa, mu, Sigma, dev = node.measure(t, q, present, "at the group node")
        g_true = ab.pack(mu, Sigma)
        rec.control(k, g_true, q)
        t_b, g_b, cmd_b = node.broadcast(t, g_true)
        rec.g_broadcast[k], rec.g_dot_cmd[k] = g_b, cmd_b
        all_move = moving.all()
        qm = q if all_move else q[moving]
        motion = holder.prepare(t, t_b, g_b, cmd_b, qm)
        u = np.zeros_like(q)
        u[moving] = motion.velocities(qm, t)
        rec.g_dot_realised[k] = ab.realised_velocity(dev, u[present])
        for j in range(n_sub):
            s = k * n_sub + j
            tau = t + j * h
            if j:
                qa, mu, Sigma, _ = node.measure(tau, q, present, "during the control period")
            watch(s, tau, qa, mu, Sigma)
            qm = q if all_move else q[moving]
            q_next, e = motion.advance(qm, tau, h)
            energy += e
            speed = motion.speed
            if all_move:
                np.maximum(rec.speed_max, speed, out=rec.speed_max)
                q = q_next
            else:
                rec.speed_max[moving] = np.maximum(rec.speed_max[moving], speed)
                q[moving] = q_next
        rec.energy[k + 1] = energy
        if progress is not None:
            progress((k + 1) / n_per)

    t_end = n_per * Tc
    qa, mu, Sigma, _ = node.measure(t_end, q, present, "at the final time")
    rec.control(n_per, ab.pack(mu, Sigma), q)
    watch(n_per * n_sub, t_end, qa, mu, Sigma)
    summaries = {m.name: m.summary() for m in (containment, *monitors)}
    return SimulationResult(
        t=rec.t, g=rec.g, g_broadcast=rec.g_broadcast, g_dot_cmd=rec.g_dot_cmd, g_dot_realised=rec.g_dot_realised,
        energy=rec.energy, step_t=rec.step_t, margin=rec.margin, speed_max=rec.speed_max, positions=rec.positions,
        robot_ids=ids, q_final=q, present=present.copy(), rho=rho, bound=bound, abstraction=ab, n_robots=n_rob,
        control_period=Tc, dt=h, integrator=stepper.name, faults=faults, hold=holder.name, monitors=monitor_values,
        summaries=summaries, snapshot_t=rec.snapshot_t, snapshots=rec.snapshots, stuck=stuck.copy())
