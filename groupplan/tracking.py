"""Tracking a plan with N robots: the plan's g_d(t) through the decoupled law (eq. 24-27).

``groupplan.track(problem, plan)`` runs the closed loop of :func:`groupplan.simulate` with the
plan as reference and the problem's gains, and measures what the plan promised: the realised
energy against ``plan.energy``, and every robot's clearance from the free space's boundary at
every integration step.
"""

import warnings
from dataclasses import dataclass

import numpy as np

from .abstraction import _moments
from .behaviors import Gains, Track
from .errors import InputError
from .simulate import Faults, SimulationResult, simulate

__all__ = ["TrackResult", "track"]


@dataclass
class TrackResult:
    """Outcome of :func:`track`.

    Attributes
    ----------
    simulation : SimulationResult
    energy : float
        Realised ``integral sum_i |u_i|^2 dt``.
    plan_energy : float
    energy_ratio : float
        ``energy / plan_energy``.
    min_clearance : float
        Smallest clearance of any robot's disc from the free space's boundary over every robot and
        every integration step (> 0: all robots always in free space).
    robots_outside : int
        How many robots were ever outside the free space.
    min_margin : float
        Worst containment margin in the enclosing set (:attr:`SimulationResult.min_margin`).
    tracking_error : float
        Largest |g(t) - g_d(t)| over the control instants.
    snapshot_t : (S,) ndarray
        Times at which every robot's position was kept.
    snapshots : (S, N, 2) float32 ndarray
        Every robot's position at ``snapshot_t`` (``simulation.positions`` holds a subset of the
        robots at every control instant; this holds all of them at a few instants).
    """

    simulation: SimulationResult
    energy: float
    plan_energy: float
    energy_ratio: float
    min_clearance: float
    robots_outside: int
    min_margin: float
    tracking_error: float
    snapshot_t: np.ndarray
    snapshots: np.ndarray


def track(problem, plan, *, control_period=None, dt=None, gains=None, faults=None, integrator="rk4",
          hold="velocity", record=None, snapshots=11, progress=None):
    """Track ``plan`` with the problem's robots under the decoupled law.

    Parameters
    ----------
    problem : Problem
    plan : Plan
    control_period, dt : float, optional, keyword-only
        Default: the problem's ``tracking`` settings (dt defaults to control_period / 4).
    gains : Gains, optional, keyword-only
        Default: ``K_mu`` and ``k_sigma`` of the problem's ``tracking`` section.
    faults : Faults, optional, keyword-only
    integrator : {"rk4", "euler"}, keyword-only
    hold : {"velocity", "group"}, keyword-only
        Between broadcasts each robot holds its velocity (default: a plan moves every robot at
        constant velocity between knots, so this is exact when the knots are control instants),
        or applies the law with the extrapolated g (see :func:`groupplan.simulate`).

    record : int or sequence of int, optional, keyword-only
        Robots recorded at every control instant (see :func:`groupplan.simulate`).
    snapshots : int, keyword-only
        Evenly spaced instants at which every robot's position is kept.

    Returns
    -------
    TrackResult
    """
    if plan.abstraction != problem.abstraction or plan.n_robots != problem.n_robots:
        raise InputError(f"plan is for {plan.n_robots} robots, {plan.abstraction!r}; the problem has "
                         f"{problem.n_robots}, {problem.abstraction!r}")
    mu0, Sigma0, _ = _moments(problem.q0)
    scale = max(1.0, float(np.abs(mu0).max()), float(np.trace(Sigma0)))
    if not (np.allclose(plan.mu[0], mu0, atol=1e-9 * scale) and np.allclose(plan.Sigma0, Sigma0, atol=1e-9 * scale)):
        raise InputError(f"plan starts at mu = {np.round(plan.mu[0], 6).tolist()}, but the problem's robots are at "
                         f"mu = {np.round(mu0, 6).tolist()} (or their covariance differs): the plan was made for "
                         f"another configuration")
    cfg = problem.tracking
    Tc = float(control_period if control_period is not None else cfg["control_period"])
    step = dt if dt is not None else (cfg["dt"] if cfg["dt"] is not None else Tc / 4)
    if gains is None:
        gains = Gains(cfg["K_mu"], cfg["k_sigma"], d=2, abstraction=problem.abstraction)
    n_per = int(np.ceil(plan.T / Tc - 1e-9))
    knot_periods = np.diff(plan.times) / Tc
    if hold == "velocity" and np.abs(knot_periods - np.round(knot_periods)).max() > 1e-6:
        warnings.warn(f"the plan's knots ({plan.times[1] - plan.times[0]:.6g} apart) are not control instants "
                      f"(control period {Tc:.6g}): the robots' held velocities change mid-period, and the "
                      f"feedback corrects the difference; choose a control period that divides the knot spacing "
                      f"for exact tracking", stacklevel=2)
    ws, radius = problem.workspace, problem.robot_radius
    ever_out = np.zeros(problem.n_robots, bool)

    snap_t = np.linspace(0.0, n_per * Tc, max(int(snapshots), 0))
    snaps = np.full((snap_t.size, problem.n_robots, 2), np.nan, dtype=np.float32)

    def clearance(t, q):
        c = ws.clearance(q, radius)
        if q.shape[0] == ever_out.size:
            ever_out[c < 0] = True
            hit = np.flatnonzero(np.abs(snap_t - t) <= 0.5 * step * (1 - 1e-9))
            if hit.size:
                snaps[hit[0]] = q
        return float(c.min())

    run = simulate(problem.q0, Track(plan, gains), n_per * Tc, control_period=Tc, dt=step,
                   integrator=integrator, hold=hold, faults=faults if faults is not None else Faults(),
                   bound=problem.constraints["bound"], record=record, progress=progress, monitor=clearance)
    err = max(float(np.abs(g - plan(t)).max()) for g, t in zip(run.g, run.t))
    return TrackResult(simulation=run, energy=run.energy_total, plan_energy=plan.energy,
                       energy_ratio=run.energy_total / plan.energy if plan.energy > 0 else np.nan,
                       min_clearance=float(np.nanmin(run.monitor)), robots_outside=int(ever_out.sum()),
                       min_margin=run.min_margin, tracking_error=err, snapshot_t=snap_t, snapshots=snaps)
