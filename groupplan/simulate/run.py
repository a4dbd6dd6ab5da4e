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

import time

import numpy as np
from numpy.typing import ArrayLike

from .. import _fast
from .._validate import as_positions, as_positive, check_choice
from ..abstraction import BOUND_MODES, LAW_METHODS, as_abstraction, containment_rho
from ..errors import DegenerateConfigurationError, InputError, SimulationError
from .faults import Faults
from .hold import VelocityHold, hold_of
from .integrators import integrator_of
from .monitors import Containment
from .result import SimulationResult

__all__ = ["simulate", "ClosedLoop", "GroupNode", "Recorder", "DEFAULT_RECORDED"]

#: Robots whose trajectories are recorded when ``record`` is not given: all up to this N.
DEFAULT_RECORDED = 1000
#: Most snapshots a run keeps (every robot's position at evenly spaced instants), and most robot
#: positions over all of them (10^8 are 0.8 GB as float32).
MAX_SNAPSHOTS = 100_000
MAX_SNAPSHOT_POSITIONS = 100_000_000


class GroupNode:
    """The group node: measures g over the robots present, adds the broadcast's faults (noise,
    delay) and evaluates the behaviour."""

    def __init__(self, abstraction, behavior, faults, n_robots):
        self.abstraction, self.behavior, self.faults = abstraction, behavior, faults
        self.rng = np.random.default_rng(faults.seed)
        self.history = []

    def measure(self, t, q, present, where, compiled=False):
        """``(q_present, mu, Sigma, deviations)``; raises :class:`SimulationError` on an invalid state.
        ``compiled``: every robot present, moments by the compiled kernel and no deviations (None)."""
        ab = self.abstraction
        qa = q if compiled or present.all() else q[present]
        if qa.shape[0] < ab.dim + 1:
            raise SimulationError(f"t = {t:.6g}: only {qa.shape[0]} robots left, need >= {ab.dim + 1}")
        if compiled:
            (mu, Sigma), dev = _fast.moments(qa), None
        else:
            mu, Sigma, dev = ab.moments(qa)
        if not (np.isfinite(mu).all() and np.isfinite(Sigma).all()) or np.trace(Sigma) > 1e30:
            raise SimulationError(f"t = {t:.6g}: robot positions blew up (non-finite or > 1e15) {where}")
        try:
            ab.check_nondegenerate(mu, Sigma, name="the robots' configuration")
        except DegenerateConfigurationError as exc:
            raise SimulationError(f"t = {t:.6g}: degenerate configuration {where}: {exc}") from exc
        return qa, mu, Sigma, dev

    def broadcast(self, t, g):
        """``(t_b, g_b, cmd_b)``: what the robots act on at t. Noisy and delayed; with
        ``faults.predict`` a delayed g is predicted to t along its broadcast velocity and the
        behaviour evaluated there (t_b = t), as robots that hold the plan and a clock do. A
        prediction outside G is not used (the broadcast is extrapolated as received)."""
        f = self.faults
        g_meas = g + (self.rng.normal(scale=f.broadcast_noise, size=g.size) if f.broadcast_noise else 0.0)
        self.history.append((t, g_meas, self._command(t, g_meas)))
        keep = len(self.history) - 1 - f.delay
        t_b, g_b, cmd_b = self.history[max(0, keep)]
        del self.history[: max(0, keep)]
        if f.predict and t_b < t:  # the robots predict g to now and evaluate the behaviour there
            g_now = g_b + (t - t_b) * cmd_b
            if self.abstraction.spread_valid(self.abstraction.unpack(g_now)[1])[0]:
                return t, g_now, self._command(t, g_now)
        return t_b, g_b, cmd_b

    def _command(self, t, g):
        """The behaviour's command at (t, g); raises :class:`SimulationError` unless it is finite."""
        cmd = np.asarray(self.behavior(t, g), dtype=float)
        if cmd.shape != (g.size,) or not np.isfinite(cmd).all():
            raise SimulationError(f"t = {t:.6g}: behaviour returned {cmd.tolist()}, expected {g.size} finite numbers")
        return cmd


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
        self.speed = np.zeros(n_per * n_sub + 1)  # the fastest robot's speed at each step
        self.ids = ids
        self.positions = np.empty((n_per + 1, ids.size, d))
        self.speed2_max = np.zeros(n_robots)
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


def _checked_monitors(monitors):
    """The monitors as a tuple, each a :class:`~groupplan.simulate.monitors.Monitor` (an int
    failed deep inside the run on its missing ``name``)."""
    from .monitors import Monitor

    items = monitors if isinstance(monitors, (list, tuple)) else None
    if items is None or not all(isinstance(m, Monitor) for m in items):
        raise InputError(f"monitors must be a sequence of groupplan.simulate.monitors.Monitor (Clearance, "
                         f"Separation, ...); got {str(monitors)[:80]}")
    return tuple(items)


def simulate(q0: ArrayLike, behavior, t_final: float, *, control_period: float = 0.01, dt: float | None = None,
             integrator: str = "rk4", faults: Faults | None = None, bound: str = "invariant", record=None,
             method: str = "auto", progress=None, monitors=(), hold: str = "group", snapshots: int = 0) -> SimulationResult:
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
    Tc, n_sub, n_per = _steps(control_period, dt, t_final)
    faults = Faults() if faults is None else faults
    if not isinstance(faults, Faults):
        raise InputError(f"faults must be a groupplan.Faults; got {type(faults).__name__}")
    stuck, drops = faults.checked(n_rob, d)
    q = faults.apply_initial(q)
    rho = containment_rho(q, ab, bound)  # raises DegenerateConfigurationError (bad input) at t = 0
    _check_snapshots(snapshots, n_rob)
    monitors = _checked_monitors(monitors)
    loop = ClosedLoop(q, behavior, ab, holder, Tc, n_sub, n_per, faults=faults, stuck=stuck, drops=drops, rho=rho,
                      record=_recorded(record, n_rob), snapshots=int(snapshots), monitors=monitors)
    for k in range(n_per):
        loop.period(k)
        if progress is not None:
            progress((k + 1) / n_per)
    return loop.result(bound, stepper.name)


def _steps(control_period, dt, t_final):
    """Control period, integration steps per period and periods of the run, each a whole number."""
    Tc = as_positive(control_period, "control_period")
    h = Tc if dt is None else as_positive(dt, "dt")
    n_sub = int(round(Tc / h))
    if n_sub < 1 or abs(n_sub * h - Tc) > 1e-9 * Tc:
        raise InputError(f"dt must divide the control period (a whole number of steps a period); got "
                         f"control_period = {Tc:.9g} s, dt = {h:.9g} s ({Tc / h:.6g} steps)")
    t_final = as_positive(t_final, "t_final")
    n_per = int(round(t_final / Tc))
    if abs(n_per * Tc - t_final) > 1e-9 * max(1.0, t_final):
        raise InputError(f"t_final must be a whole number of control periods; got {t_final} / {Tc} = {t_final / Tc:.6g}")
    return Tc, n_sub, n_per


class ClosedLoop:
    """The closed loop's state between control periods: the robots, who is present and who is
    stuck, the group node, the hold, the recorder and the monitors. :func:`simulate` runs it from
    start to end; a caller can also run it period by period and change its behaviour in between
    (re-planning)."""

    def __init__(self, q, behavior, abstraction, holder, Tc, n_sub, n_per, *, faults, stuck, drops, rho, record,
                 snapshots, monitors):
        n_rob, d = q.shape
        self.q, self.ab, self.holder = q, abstraction, holder
        self.Tc, self.n_sub, self.n_per, self.h = Tc, n_sub, n_per, Tc / n_sub
        self.faults, self.stuck, self.drops, self.drop_k = faults, stuck, drops, 0
        self.node = GroupNode(abstraction, behavior, faults, n_rob)
        self.rec = Recorder(n_per, n_sub, Tc, self.h, record, n_rob, d, abstraction.size,
                            np.linspace(0.0, n_per * Tc, snapshots))
        self.containment = Containment(abstraction, rho, n_rob, tolerance=_containment_tolerance(abstraction, q))
        self.monitors = tuple(monitors)
        self.monitor_values = {m.name: np.full(n_per * n_sub + 1, np.nan) for m in self.monitors}
        self.present = np.ones(n_rob, bool)
        self.stuck_now = np.zeros(n_rob, bool)
        self.energy = 0.0
        self.rho = rho
        self._every = np.arange(n_rob)
        #: Every robot present and moving, velocity hold, d = 2, N >= _fast.MIN_ROBOTS: the compiled
        #: kernels take the step (same formulas, one pass per job; tests compare both paths).
        self.compiled = (isinstance(holder, VelocityHold) and q.dtype == np.float64 and q.flags.c_contiguous
                         and _fast.available(n_rob, d))
        #: Seconds spent in each part of the loop: node, law, integrator, monitors, recorder.
        self.timers = {}

    def _watch(self, s, tau, qa, mu, Sigma, containment=True):
        """The monitors and the recorder at step s, before the robots move (the containment
        margin too, unless the compiled step measures it)."""
        t0 = time.perf_counter()
        idx = None if qa.shape[0] == self.q.shape[0] else self._every[self.present]
        if containment:
            self.rec.margin[s] = self.containment.measure(tau, qa, idx, mu, Sigma)
        for m in self.monitors:
            self.monitor_values[m.name][s] = m(tau, qa, idx)
        self._time("monitors", t0)
        t0 = time.perf_counter()
        self.rec.step(s, self.q)
        self._time("recorder", t0)

    def _faults_at(self, t):
        while self.drop_k < len(self.drops) and self.drops[self.drop_k][0] <= t + 1e-12 * self.Tc:
            self.present[self.drops[self.drop_k][1]] = False
            self.drop_k += 1
        if not self.stuck_now.any() and self.stuck.any() and t >= self.faults.stuck_at - 1e-12 * self.Tc:
            self.stuck_now = self.stuck

    def _broadcast(self, k, t, compiled):
        """Measure g at t, broadcast it (with the faults) and record it."""
        t0 = time.perf_counter()
        qa, mu, Sigma, dev = self.node.measure(t, self.q, self.present, "at the group node", compiled=compiled)
        t_b, g_b, cmd_b = self.node.broadcast(t, self.ab.pack(mu, Sigma))
        self._time("node", t0)
        t0 = time.perf_counter()
        self.rec.control(k, self.ab.pack(mu, Sigma), self.q)
        self.rec.g_broadcast[k], self.rec.g_dot_cmd[k] = g_b, cmd_b
        self._time("recorder", t0)
        return qa, mu, Sigma, dev, (t_b, g_b, cmd_b)

    def period(self, k):
        """One control period: measure, broadcast, and move the robots by the hold for n_sub steps."""
        ab, rec, node, h = self.ab, self.rec, self.node, self.h
        t = k * self.Tc
        self._faults_at(t)
        moving = self.present & ~self.stuck_now
        all_move = moving.all()
        if self.compiled and all_move:
            return self._period_compiled(k, t)
        qa, mu, Sigma, dev, received = self._broadcast(k, t, False)
        t0 = time.perf_counter()
        motion = self.holder.prepare(t, *received, self.q if all_move else self.q[moving])
        if all_move:  # every robot present and moving: no masks, no copies
            u = motion.velocities(self.q, t)
        else:
            u = np.zeros_like(self.q)
            u[moving] = motion.velocities(self.q[moving], t)
            u = u[self.present]
        rec.g_dot_realised[k] = ab.realised_velocity(dev, u)
        self._time("law", t0)
        for j in range(self.n_sub):
            s, tau = k * self.n_sub + j, t + j * h
            if j:
                t0 = time.perf_counter()
                qa, mu, Sigma, _ = node.measure(tau, self.q, self.present, "during the control period")
                self._time("node", t0)
            self._watch(s, tau, qa, mu, Sigma)
            t0 = time.perf_counter()
            q_next, e = motion.advance(self.q if all_move else self.q[moving], tau, h)
            self.energy += e
            rec.speed[s] = motion.top
            for m in self.monitors:
                m.moved(motion.moved)
            if all_move:  # squared speeds until the end (one square root instead of one a step)
                np.maximum(rec.speed2_max, motion.speed2, out=rec.speed2_max)
                self.q = q_next
            else:
                rec.speed2_max[moving] = np.maximum(rec.speed2_max[moving], motion.speed2)
                self.q[moving] = q_next
            self._time("integrator", t0)
        rec.energy[k + 1] = self.energy

    def _period_compiled(self, k, t):
        """:meth:`period` with every robot present and moving under the velocity hold at large N:
        the moments, and then the containment form, the law's velocities, their realised group
        velocity, every robot's speed and the move, each in one compiled pass over the robots
        (:mod:`groupplan._fast`: the same formulas; tests compare the two paths)."""
        ab, rec, h = self.ab, self.rec, self.h
        qa, mu, Sigma, _, received = self._broadcast(k, t, True)
        motion = None
        for j in range(self.n_sub):
            s, tau = k * self.n_sub + j, t + j * h
            if j:
                t0 = time.perf_counter()
                qa, mu, Sigma, _ = self.node.measure(tau, self.q, self.present, "during the control period",
                                                     compiled=True)
                self._time("node", t0)
            self._watch(s, tau, qa, mu, Sigma, containment=False)
            t0 = time.perf_counter()
            W = ab.whitening(Sigma)
            if motion is None:
                motion = self.holder.step_compiled(t, *received, self.q, mu, W, self.containment, h, rec.speed2_max,
                                                   self.n_sub > 1)
                rec.g_dot_realised[k] = ab.velocity_from_cross(motion.mean_u, motion.cross)
                worst, at = motion.worst, motion.at
            else:
                worst, at = motion.substep(self.q, mu, W, h)
            self.energy += h * motion.power
            self._time("law", t0)
            t0 = time.perf_counter()
            rec.margin[s] = self.containment.record(tau, worst, at)
            rec.speed[s] = motion.top
            for m in self.monitors:
                m.moved(h * motion.top)
            self._time("monitors", t0)
        rec.energy[k + 1] = self.energy

    def _time(self, part, t0):
        self.timers[part] = self.timers.get(part, 0.0) + time.perf_counter() - t0

    def result(self, bound, integrator):
        """The final measurement and the :class:`SimulationResult`."""
        ab, rec = self.ab, self.rec
        t_end = self.n_per * self.Tc
        qa, mu, Sigma, _ = self.node.measure(t_end, self.q, self.present, "at the final time")
        rec.control(self.n_per, ab.pack(mu, Sigma), self.q)
        self._watch(self.n_per * self.n_sub, t_end, qa, mu, Sigma)
        if rec.speed.size > 1:
            rec.speed[-1] = rec.speed[-2]  # the last instant has no step after it: show the last speed
        summaries = {m.name: m.summary() for m in (self.containment, *self.monitors)}
        return SimulationResult(
            t=rec.t, g=rec.g, g_broadcast=rec.g_broadcast, g_dot_cmd=rec.g_dot_cmd, g_dot_realised=rec.g_dot_realised,
            energy=rec.energy, step_t=rec.step_t, margin=rec.margin, speed_max=np.sqrt(rec.speed2_max),
            positions=rec.positions,
            robot_ids=rec.ids, q_final=self.q, present=self.present.copy(), rho=self.rho, bound=bound, abstraction=ab,
            n_robots=self.q.shape[0], control_period=self.Tc, dt=self.h, integrator=integrator, faults=self.faults,
            hold=self.holder.name, monitors=self.monitor_values, summaries=summaries, snapshot_t=rec.snapshot_t,
            snapshots=rec.snapshots, stuck=self.stuck.copy(), speed=rec.speed)


def _check_snapshots(snapshots, n_rob):
    if isinstance(snapshots, bool) or not isinstance(snapshots, (int, np.integer)) or snapshots < 0:
        raise InputError(f"snapshots must be a whole number >= 0; got {snapshots!r}")
    if snapshots > MAX_SNAPSHOTS or snapshots * n_rob > MAX_SNAPSHOT_POSITIONS:
        raise InputError(f"snapshots = {snapshots:,} of {n_rob:,} robots; at most {MAX_SNAPSHOTS:,} snapshots and "
                         f"{MAX_SNAPSHOT_POSITIONS:,} robot positions in all (they are kept in memory)")


def _containment_tolerance(abstraction, q):
    """Relative rounding of the containment margin: 1e-9, or what coordinates of the robots'
    magnitude leave of the group's size (64 ulps of the largest coordinate, four times the start's
    to allow for the way, over the start's smallest standard deviation): a group 0.5 m across at
    x = 1e6, as UTM coordinates are, measured 5e-9 outside its own ellipse."""
    _, Sigma, _ = abstraction.moments(q)
    lam = float(np.linalg.eigvalsh(np.atleast_2d(np.asarray(Sigma, float)))[0])
    if not lam > 0:
        return 1e-9
    return max(1e-9, 64 * np.finfo(float).eps * 4 * float(np.abs(q).max()) / np.sqrt(lam))
