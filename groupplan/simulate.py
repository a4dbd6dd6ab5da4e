"""Closed-loop simulation of N robots under the decoupled law (paper sec. 3.3, 4; DESIGN.md sec. 7).

Every control period ``control_period`` the group node computes ``g = phi(q)`` over the robots
still present, evaluates the behaviour, and broadcasts ``(g, g_dot_cmd)``: O(1) numbers, whatever
N. Between broadcasts every robot applies the decoupled law to its own position, with the
broadcast group state extrapolated along the broadcast velocity,
``g_b(t) = g + (t - t_b) g_dot_cmd`` (a first-order hold). Without faults the realised g then
moves exactly along that line, so the closed loop on G is the forward-Euler discretisation of the
behaviour with step ``control_period``, and each robot's motion is integrated by RK4 (or Euler)
with step ``dt``.

The robots' law is affine in their own position, ``u_i = q_i A(t) + c(t)``, so one RK4 step is an
affine map ``q_i -> q_i M + b`` whose (d, d) matrix M and offset b are composed from the four stage
gains; every robot applies the same map, in one vectorised pass. This is RK4 exactly, with O(N)
work per step instead of four law evaluations. The energy ``integral sum_i |u_i|^2 dt`` is
integrated with the same RK4 weights from the moments of the moving robots, which the affine map
propagates exactly.

Faults (:class:`Faults`): noise on the broadcast g, a broadcast delay of k periods, stuck robots
(they ignore commands), robots dropping out at given times, an initial displacement. Nothing is
hidden: a NaN, a blow-up or a degenerate Sigma stops the run with a :class:`SimulationError`
that names the time and the cause.
"""

from dataclasses import dataclass, field

import numpy as np

from ._validate import as_positions, as_positive, check_choice
from .abstraction import (
    BOUND_MODES,
    _moments,
    check_nondegenerate,
    containment_rho,
    normalised_spread,
    pack,
    unpack,
    vector_size,
)
from .control import LAW_METHODS, _gain, affine_rows, group_velocity
from .errors import DegenerateConfigurationError, InputError, SimulationError

__all__ = ["Faults", "SimulationResult", "simulate", "INTEGRATORS", "HOLDS"]

INTEGRATORS = ("rk4", "euler")
HOLDS = ("group", "velocity")

#: Robots whose trajectories are recorded when ``record`` is not given: all up to this N.
DEFAULT_RECORDED = 1000


@dataclass(frozen=True)
class Faults:
    """Faults and non-ideal conditions of a closed-loop run (each off by default).

    Attributes
    ----------
    broadcast_noise : float
        Standard deviation of zero-mean Gaussian noise added to every entry of the broadcast g
        (group-vector units: length for mu, length^2 for the covariance entries).
    delay : int
        The broadcast computed at period k reaches the robots at period k + delay.
    stuck : sequence of int
        Robots that ignore every command (u = 0); they still count in g.
    dropouts : sequence of (float, sequence of int)
        ``(time, robots)``: these robots leave at the first control instant >= time; g is then
        computed over the others.
    initial_offset : (d,) array_like or None
        Added to every initial position (a displacement of mu from the reference).
    initial_scale : float
        Initial deviations from the mean are multiplied by this (a displacement of Sigma).
    seed : int
        Seed of the noise generator.
    """

    broadcast_noise: float = 0.0
    delay: int = 0
    stuck: tuple = ()
    dropouts: tuple = ()
    initial_offset: object = None
    initial_scale: float = 1.0
    seed: int = 0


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
        instant, in the ellipse (covariance) or circle (variance) of scale ``rho`` about the
        realised (mu, Sigma) (:func:`groupplan.containment_margin`).
    speed_max : (N,) ndarray
        Largest speed of each robot, sampled at the start of every integration step.
    positions : (K + 1, R, d) ndarray
        Positions of the recorded robots ``robot_ids`` at the control instants.
    robot_ids : (R,) ndarray
    q_final : (N, d) ndarray
    present : (N,) bool ndarray
        Robots still present at the end.
    rho, bound, abstraction, n_robots, control_period, dt, integrator
        The settings the run used.
    monitor : (S + 1,) ndarray
        Values of the ``monitor`` callable at the integration instants (NaN without one).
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
    abstraction: str
    n_robots: int
    control_period: float
    dt: float
    integrator: str
    faults: Faults = field(default_factory=Faults)
    monitor: np.ndarray | None = None
    hold: str = "group"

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


def _check_faults(faults, n_robots, d):
    if faults is None:
        return Faults(), np.zeros(n_robots, bool), []
    if not isinstance(faults, Faults):
        raise InputError(f"faults must be a groupplan.Faults; got {type(faults).__name__}")
    as_positive(faults.broadcast_noise, "faults.broadcast_noise", allow_zero=True)
    if not isinstance(faults.delay, (int, np.integer)) or faults.delay < 0:
        raise InputError(f"faults.delay must be a whole number of control periods >= 0; got {faults.delay!r}")
    as_positive(faults.initial_scale, "faults.initial_scale")

    if not isinstance(faults.seed, (int, np.integer)) or isinstance(faults.seed, bool):
        raise InputError(f"faults.seed must be a whole number; got {faults.seed!r}")
    for name in ("stuck", "dropouts"):
        if not isinstance(getattr(faults, name), (list, tuple, range, np.ndarray)):
            raise InputError(f"faults.{name} must be a sequence; got {getattr(faults, name)!r}")

    def robots(ids, what):
        arr = np.asarray(ids)
        if arr.size and (arr.dtype.kind not in "iu" or arr.ndim != 1):
            raise InputError(f"{what} must be a sequence of robot indices (whole numbers); got {ids!r}")
        ids = arr.astype(int) if arr.size else np.zeros(0, int)
        if ids.size and (ids.min() < 0 or ids.max() >= n_robots):
            raise InputError(f"{what} must be robot indices in [0, {n_robots - 1}]; got {ids.tolist()}")
        return ids

    stuck = np.zeros(n_robots, bool)
    stuck[robots(faults.stuck, "faults.stuck")] = True
    drops = []
    for k, entry in enumerate(faults.dropouts):
        try:
            time, ids = entry
        except (TypeError, ValueError) as exc:
            raise InputError(f"faults.dropouts[{k}] must be (time, robot indices); got {entry!r}") from exc
        drops.append((as_positive(time, f"faults.dropouts[{k}] time", allow_zero=True),
                      robots(ids, f"faults.dropouts[{k}] robots")))
    return faults, stuck, sorted(drops, key=lambda x: x[0])


def _rk4_affine(gain_at, t, h, integrator):
    """Affine one-step map ``q -> q M + b`` of RK4 (or Euler) for ``q' = q A(t) + c(t)``.

    Returns ``(M, b, stages)`` with ``stages`` the list of ``(weight, P, r)``: the stage
    velocities are ``k_s = q P_s + r_s`` for the positions q at the start of the step.
    """
    A1, c1 = gain_at(t)
    eye = np.eye(A1.shape[0])
    if integrator == "euler":
        return eye + h * A1, h * c1, [(1.0, A1, c1)]
    stages = [(1.0 / 6.0, A1, c1)]
    P, r = A1, c1
    A2, c2 = gain_at(t + 0.5 * h)
    P, r = (eye + 0.5 * h * P) @ A2, 0.5 * h * r @ A2 + c2
    stages.append((2.0 / 6.0, P, r))
    A3, c3 = A2, c2  # same instant as stage 2
    P, r = (eye + 0.5 * h * P) @ A3, 0.5 * h * r @ A3 + c3
    stages.append((2.0 / 6.0, P, r))
    A4, c4 = gain_at(t + h)
    P, r = (eye + h * P) @ A4, h * r @ A4 + c4
    stages.append((1.0 / 6.0, P, r))
    M = eye + h * sum(w * P for w, P, _ in stages)
    b = h * sum(w * r for w, _, r in stages)
    return M, b, stages


def _power(P, r, mean, scatter, count):
    """``sum_i |q_i P + r|^2`` over robots with the given mean, scatter ``sum e_i e_i^T`` and count."""
    v = mean @ P + r
    return float(np.trace(P.T @ scatter @ P) + count * (v @ v))


def simulate(q0, behavior, t_final, *, control_period=0.01, dt=None, integrator="rk4", faults=None,
             bound="invariant", record=None, method="auto", progress=None, monitor=None, hold="group"):
    """Run N robots in closed loop under a group behaviour.

    Parameters
    ----------
    q0 : (N, d) array_like
        Initial positions.
    behavior : callable ``(t, g) -> g_dot``
        A :class:`~groupplan.Stabilize` or :class:`~groupplan.Track` (anything with ``dim`` and
        ``abstraction`` attributes).
    t_final : float
        A whole number of control periods.
    control_period : float, keyword-only
        Period of the group node's broadcast.
    dt : float, optional, keyword-only
        Integration step; ``control_period / dt`` must be a whole number. Defaults to
        ``control_period``.
    integrator : {"rk4", "euler"}, keyword-only
    faults : Faults, optional, keyword-only
    bound : {"invariant", "worst_case", "paper"}, keyword-only
        Which enclosing set the containment margin is measured in (DESIGN.md sec. 5); rho* of
        ``"invariant"`` is taken from the initial configuration.
    record : int or sequence of int, optional, keyword-only
        Robots whose positions are recorded: their indices, or how many (evenly spaced). Default:
        all of them for N <= 1000, else 1000.
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        How the robots compute the gain A (:func:`groupplan.law_gain`).
    progress : callable ``(fraction) -> None``, optional, keyword-only
        Called after every control period.
    hold : {"group", "velocity"}, keyword-only
        What the robots do between broadcasts. ``"group"``: apply the law to their own position
        with the broadcast g extrapolated along the broadcast g_dot (exact for piecewise-constant
        fields on G, as in the paper's example). ``"velocity"``: every robot holds the velocity it
        computed at the broadcast, moving on a straight line (exact for planned trajectories, whose
        robots move at constant velocity between knots, when the knots are control instants).
    monitor : callable ``(t, q_present) -> float``, optional, keyword-only
        Called at every integration instant with the positions of the robots present (one
        array); its values are recorded in ``result.monitor`` (for example the worst clearance
        of any robot from the free space's boundary).

    Returns
    -------
    SimulationResult

    Raises
    ------
    SimulationError
        The run became invalid: non-finite positions, a degenerate configuration, or a broadcast
        group state outside G. The message names the time and the cause.
    """
    q = as_positions(q0, "q0").copy()
    n_rob, d = q.shape
    for attr in ("dim", "abstraction"):
        if not hasattr(behavior, attr) or not callable(behavior):
            raise InputError(f"behavior must be callable (t, g) -> g_dot with dim and abstraction attributes "
                             f"(groupplan.Stabilize or groupplan.Track); got {type(behavior).__name__}")
    abstraction = behavior.abstraction
    if behavior.dim != d:
        raise InputError(f"behavior is for d = {behavior.dim}; q0 has shape {q.shape}")
    check_choice(integrator, INTEGRATORS, "integrator")
    check_choice(bound, BOUND_MODES, "bound")
    check_choice(method, LAW_METHODS, "method")
    check_choice(hold, HOLDS, "hold")
    Tc = as_positive(control_period, "control_period")
    h = Tc if dt is None else as_positive(dt, "dt")
    n_sub = int(round(Tc / h))
    if n_sub < 1 or abs(n_sub * h - Tc) > 1e-9 * Tc:
        raise InputError(f"control_period / dt must be a whole number; got {Tc} / {h} = {Tc / h:.6g}")
    t_final = as_positive(t_final, "t_final")
    n_per = int(round(t_final / Tc))
    if abs(n_per * Tc - t_final) > 1e-9 * max(1.0, t_final):
        raise InputError(f"t_final must be a whole number of control periods; got {t_final} / {Tc} = {t_final / Tc:.6g}")
    faults, stuck, drops = _check_faults(faults, n_rob, d)

    if faults.initial_offset is not None:
        off = np.asarray(faults.initial_offset, dtype=float)
        if off.shape != (d,) or not np.isfinite(off).all():
            raise InputError(f"faults.initial_offset must be a finite vector of length {d}; got {off.tolist()}")
        q += off
    if faults.initial_scale != 1.0:
        mu0 = q.mean(axis=0)
        q = mu0 + faults.initial_scale * (q - mu0)
    try:
        rho = containment_rho(q, abstraction, bound)
    except DegenerateConfigurationError as exc:
        raise SimulationError(f"t = 0: initial configuration is degenerate: {exc}") from exc

    if record is None:
        ids = np.arange(n_rob) if n_rob <= DEFAULT_RECORDED else np.linspace(0, n_rob - 1, DEFAULT_RECORDED).astype(int)
    elif np.ndim(record) == 0:
        count = int(record)
        if count < 0 or count != record:
            raise InputError(f"record must be a robot count >= 0 or robot indices; got {record!r}")
        ids = np.linspace(0, n_rob - 1, min(count, n_rob)).astype(int) if count else np.zeros(0, int)
    else:
        ids = np.unique(np.asarray(record, dtype=int))
        if ids.size and (ids.min() < 0 or ids.max() >= n_rob):
            raise InputError(f"record indices must lie in [0, {n_rob - 1}]; got {ids.min()}..{ids.max()}")

    n = vector_size(d, abstraction)
    rng = np.random.default_rng(faults.seed)
    present = np.ones(n_rob, bool)
    rec_t = np.arange(n_per + 1) * Tc
    rec_g = np.empty((n_per + 1, n))
    rec_gb = np.empty((n_per, n))
    rec_cmd = np.empty((n_per, n))
    rec_real = np.empty((n_per, n))
    rec_E = np.zeros(n_per + 1)
    step_t = np.arange(n_per * n_sub + 1) * h
    margin = np.empty(n_per * n_sub + 1)
    monitored = np.full(n_per * n_sub + 1, np.nan)
    speed_max = np.zeros(n_rob)
    positions = np.empty((n_per + 1, ids.size, d))
    history = []
    energy = 0.0
    drop_k = 0
    q_next = np.empty_like(q)

    def node_state(t, where):
        """The group node's view: (mu, Sigma) over the robots present; raises on a bad state."""
        qa = q if present.all() else q[present]
        if qa.shape[0] < d + 1:
            raise SimulationError(f"t = {t:.6g}: only {qa.shape[0]} robots left, need >= {d + 1}")
        mu, Sigma, _ = _moments(qa)
        if not (np.isfinite(mu).all() and np.isfinite(Sigma).all()) or np.trace(Sigma) > 1e30:
            raise SimulationError(f"t = {t:.6g}: robot positions blew up (non-finite or > 1e15) {where}")
        try:
            check_nondegenerate(mu, Sigma, abstraction, name="the robots' configuration")
        except DegenerateConfigurationError as exc:
            raise SimulationError(f"t = {t:.6g}: degenerate configuration {where}: {exc}") from exc
        return qa, mu, Sigma

    def measure_margin(t, qa, mu, Sigma):
        m = normalised_spread(qa, mu, Sigma, abstraction)
        r = rho if bound == "invariant" else float(qa.shape[0] - (bound == "worst_case"))
        val = 1.0 - np.sqrt(m.max() / r)
        if not np.isfinite(val):
            raise SimulationError(f"t = {t:.6g}: containment margin is not finite (positions NaN)")
        return val

    for k in range(n_per):
        t = k * Tc
        while drop_k < len(drops) and drops[drop_k][0] <= t + 1e-12 * Tc:
            present[drops[drop_k][1]] = False
            drop_k += 1
        moving = present & ~stuck
        moving_is_present = not (stuck & present).any()
        qa, mu, Sigma = node_state(t, "at the group node")
        g_true = pack(mu, Sigma, abstraction)
        rec_g[k] = g_true
        positions[k] = q[ids]
        g_meas = g_true + (rng.normal(scale=faults.broadcast_noise, size=n) if faults.broadcast_noise else 0.0)
        cmd = np.asarray(behavior(t, g_meas), dtype=float)
        if cmd.shape != (n,) or not np.isfinite(cmd).all():
            raise SimulationError(f"t = {t:.6g}: behaviour returned {cmd.tolist()}, expected {n} finite numbers")
        history.append((t, g_meas, cmd))
        t_b, g_b, cmd_b = history[max(0, len(history) - 1 - faults.delay)]
        del history[: max(0, len(history) - 1 - faults.delay)]
        rec_gb[k], rec_cmd[k] = g_b, cmd_b

        mu_b0 = mu_dot_b = A_b = None
        if hold == "velocity":
            mu_b0, S_b0 = unpack(g_b, d, abstraction)
            if abstraction == "variance" and not S_b0 > 0 or abstraction == "covariance" and not np.linalg.eigvalsh(S_b0)[0] > 0:
                raise SimulationError(f"t = {t:.6g}: the broadcast group state is outside G (Sigma not positive "
                                      f"definite); reduce faults.broadcast_noise")
            _, mu_dot_b, A_b = _gain(mu_b0, S_b0, cmd_b, abstraction, method)

        def gain_at(tau, t_b=t_b, g_b=g_b, cmd_b=cmd_b, mu_b0=mu_b0, mu_dot_b=mu_dot_b, A_b=A_b):
            if hold == "velocity":
                # every robot holds u_i(t_b): the group is at mu_b + s mu_dot, (I + s A) Sigma_b (I + s A),
                # and the law there is A (I + s A)^{-1}
                B = np.eye(d) + (tau - t_b) * A_b
                if np.linalg.det(B) <= 0:
                    raise SimulationError(f"t = {tau:.6g}: robots holding their velocities would cross (the commanded "
                                          f"contraction is too fast for the control period); shorten the control period")
                A = A_b @ np.linalg.inv(B)
                A = 0.5 * (A + A.T)
                return A, mu_dot_b - (mu_b0 + (tau - t_b) * mu_dot_b) @ A
            mu_p, S_p = unpack(g_b + (tau - t_b) * cmd_b, d, abstraction)
            if abstraction == "variance":
                ok = S_p > 0
            else:
                ok = np.linalg.eigvalsh(S_p)[0] > 0
            if not ok:
                raise SimulationError(
                    f"t = {tau:.6g}: the broadcast group state, extrapolated along the broadcast velocity, left G "
                    f"(Sigma not positive definite); reduce faults.broadcast_noise or the control period, or use "
                    f"hold='velocity'")
            mu_b, mu_dot, A = _gain(mu_p, S_p, cmd_b, abstraction, method)
            return A, mu_dot - mu_b @ A

        for j in range(n_sub):
            s = k * n_sub + j
            tau = t + j * h
            if j:
                qa, mu, Sigma = node_state(tau, "during the control period")
            margin[s] = measure_margin(tau, qa, mu, Sigma)
            if monitor is not None:
                monitored[s] = monitor(tau, qa)
            M, b, stages = _rk4_affine(gain_at, tau, h, integrator)
            if moving_is_present:  # reuse the node's moments: the same robots
                qm, mm, scatter = qa, mu, qa.shape[0] * Sigma
            else:
                qm = q[moving]
                mm, Sm, _ = _moments(qm) if qm.shape[0] else (np.zeros(d), np.zeros((d, d)), None)
                scatter = qm.shape[0] * Sm
            _, A0, c0 = stages[0]
            v = affine_rows(qm, A0, c0)  # the robots' velocities at tau
            if j == 0:
                u = v
                if not moving_is_present or not present.all():
                    u = np.zeros_like(q)
                    u[moving] = v
                    u = u[present]
                rec_real[k] = group_velocity(qa, u, abstraction)
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))
            energy += h * sum(w * _power(P, r, mm, scatter, qm.shape[0]) for w, P, r in stages)
            if moving.all():
                np.maximum(speed_max, speed, out=speed_max)
                affine_rows(q, M, b, out=q_next)
                q, q_next = q_next, q
            else:
                speed_max[moving] = np.maximum(speed_max[moving], speed)
                q[moving] = affine_rows(qm, M, b)
        rec_E[k + 1] = energy
        if progress is not None:
            progress((k + 1) / n_per)

    t_end = n_per * Tc
    qa, mu, Sigma = node_state(t_end, "at the final time")
    rec_g[n_per] = pack(mu, Sigma, abstraction)
    positions[n_per] = q[ids]
    margin[-1] = measure_margin(t_end, qa, mu, Sigma)
    if monitor is not None:
        monitored[-1] = monitor(t_end, qa)
    return SimulationResult(
        t=rec_t, g=rec_g, g_broadcast=rec_gb, g_dot_cmd=rec_cmd, g_dot_realised=rec_real, energy=rec_E,
        step_t=step_t, margin=margin, speed_max=speed_max, positions=positions, robot_ids=ids, q_final=q,
        present=present.copy(), rho=rho, bound=bound, abstraction=abstraction, n_robots=n_rob,
        control_period=Tc, dt=h, integrator=integrator, faults=faults, monitor=monitored, hold=hold,
    )
