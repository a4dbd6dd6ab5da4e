"""The decoupled minimum-energy law and its QP cross-check (paper sec. 3.2, 4; docs/design.md sec. 2-3).

For a desired group velocity ``g_dot`` the minimum-norm robot velocities solving
``dphi(q) u = g_dot`` are, for every robot,

    u_i = mu_dot + A (q_i - mu),   A symmetric,   A Sigma + Sigma A = Sigma_dot,

which needs only the robot's own position and the broadcast ``(g, g_dot)``: the law is
decoupled (Proposition 1). For the variance abstraction ``A = sigma_dot / (2 sigma) I``
(eq. 34). The gain itself belongs to the abstraction (:meth:`Abstraction.gain`); this module
applies it to the robots and checks it against a QP.
"""

import math

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_positions, as_vector, check_choice, check_finite_positions
from .abstraction import (
    LAW_METHODS,
    Abstraction,
    GroupState,
    as_abstraction,
    lyapunov_gain,
    paper_gain_2d,
)
from ._kernels import affine_rows
from .errors import InputError, SolverError

__all__ = [
    "decoupled_velocity",
    "robot_velocity",
    "law_gain",
    "paper_gain_2d",
    "lyapunov_gain",
    "apply_law",
    "affine_rows",
    "group_velocity",
    "robot_energy",
    "energy_rate",
    "qp_velocity",
    "LAW_METHODS",
]


def law_gain(g: ArrayLike, g_dot: ArrayLike, d: int, abstraction: "Abstraction | str", *,
             method: str = "auto") -> tuple:
    """Broadcast quantities of the decoupled law: ``(mu, mu_dot, A)``.

    Every robot computes ``u_i = mu_dot + A (q_i - mu)`` from these and its own ``q_i``.

    Parameters
    ----------
    g, g_dot : (n,) array_like
        Group state and desired group velocity, in group-vector order.
    d : int
        Spatial dimension.
    abstraction : Abstraction or {"covariance", "variance"}
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        ``"closed_form"`` is eq. (13)-(19) (corrected) for d = 2 and eq. (34) for the variance
        abstraction; ``"lyapunov"`` the dimension-free form; ``"auto"`` the closed form where
        there is one.
    """
    ab = as_abstraction(abstraction, d)
    mu, S = ab.unpack(ab.check_state(g, "g"))
    mu_dot, A = ab.gain(mu, S, g_dot, method=method)
    return mu, mu_dot, A


def apply_law(q, mu, mu_dot, A, out=None):
    """``u_i = mu_dot + A (q_i - mu)`` for every row of ``q`` at once (A symmetric).

    Written as ``q A + (mu_dot - A mu)`` so that it reads ``q`` once and writes ``u`` once.
    """
    return affine_rows(q, A, mu_dot - mu @ A, out)


def decoupled_velocity(q: ArrayLike, g_dot: ArrayLike, abstraction: "Abstraction | str" = "covariance", *,
                       g: ArrayLike | None = None, method: str = "auto") -> np.ndarray:
    """Minimum-norm robot velocities realising ``g_dot``, eq. (13) / (34), vectorised.

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions.
    g_dot : (n,) array_like
        Desired group velocity, in :attr:`GroupState.vector` order.
    abstraction : Abstraction or {"covariance", "variance"}
    g : (n,) array_like, optional, keyword-only
        Broadcast group state. When omitted it is computed from ``q``, and for ill-conditioned
        covariances the gain is refined against the positions (as accurate as a least-squares
        solve of the Jacobian equation).
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        See :func:`law_gain`.

    Returns
    -------
    (N, d) ndarray
        ``u`` with ``dphi(q) u = g_dot`` and ``sum |u_i|^2`` minimal.
    """
    q = as_positions(q, check_finite=g is not None)
    ab = as_abstraction(abstraction, q.shape[1])
    if g is None:
        mu, Sigma, dev = ab.moments(q)
        if not math.isfinite(sum(mu.tolist()) + sum(Sigma.ravel().tolist())):
            check_finite_positions(q)  # sums propagate NaN/inf: only then look for the culprit
            raise InputError("q: its moments overflow (positions too large for float64)")
        ab.check_nondegenerate(mu, Sigma)
        return ab.velocities_from_moments(mu, Sigma, dev, g_dot, method=method)
    return apply_law(q, *law_gain(g, g_dot, q.shape[1], ab, method=method))


def robot_velocity(q_i: ArrayLike, g: ArrayLike, g_dot: ArrayLike, abstraction: "Abstraction | str" = "covariance", *,
                   method: str = "auto") -> np.ndarray:
    """The law as robot i runs it: from its own position and the broadcast ``(g, g_dot)`` only.

    Parameters
    ----------
    q_i : (d,) array_like
        This robot's position.
    g, g_dot : (n,) array_like
        Broadcast group state and group velocity.

    Returns
    -------
    (d,) ndarray
    """
    q_i = np.asarray(q_i)
    if q_i.dtype.kind not in "iuf" or q_i.ndim != 1 or q_i.size not in (2, 3) or not np.isfinite(q_i).all():
        raise InputError(f"q_i must be a finite real vector of length 2 or 3; got {q_i!r}")
    mu, mu_dot, A = law_gain(g, g_dot, q_i.size, abstraction, method=method)
    return mu_dot + A @ (q_i.astype(float) - mu)


def group_velocity(q: ArrayLike, u: ArrayLike, abstraction: "Abstraction | str" = "covariance") -> np.ndarray:
    """Realised group velocity ``dphi(q) u`` from robot velocities, without forming dphi."""
    q = as_positions(q)
    ab = as_abstraction(abstraction, q.shape[1])
    u = np.asarray(u, dtype=float)
    if u.shape != q.shape:
        raise InputError(f"u must have the shape of q, {q.shape}; got {u.shape}")
    check_finite_positions(u, "u")
    _, _, dev = ab.moments(q)
    return ab.realised_velocity(dev, u)


def energy_rate(g: ArrayLike, g_dot: ArrayLike, n_robots: int, d: int, abstraction: "Abstraction | str") -> float:
    """Total robot power ``sum_i |u_i|^2`` of the decoupled law, from (g, g_dot) alone.

    ``N (|mu_dot|^2 + trace(A Sigma A))`` (covariance; the Bures-Wasserstein metric) or
    ``N (|mu_dot|^2 + sigma_dot^2 / (4 sigma))`` (variance), docs/design.md sec. 3.
    """
    if isinstance(n_robots, bool) or not (isinstance(n_robots, (int, np.integer)) and n_robots >= 1):
        raise InputError(f"n_robots must be a whole number >= 1; got {n_robots!r}")
    return as_abstraction(abstraction, d).energy_rate(g, g_dot, int(n_robots))


def robot_energy(gs: GroupState, g_dot: ArrayLike) -> float:
    """Sum over robots of ``|u_i|^2`` for the decoupled law realising ``g_dot`` at ``gs``.

    Parameters
    ----------
    gs : GroupState
    g_dot : (n,) array_like
        In ``gs.vector`` order.

    Returns
    -------
    float
        Equals ``g_dot^T (dphi dphi^T)^{-1} g_dot`` (docs/design.md sec. 3).
    """
    if not isinstance(gs, GroupState):
        raise InputError(f"gs must be a GroupState (from groupplan.group_state); got {type(gs).__name__}")
    return gs.abstraction.energy_rate(gs.vector, g_dot, gs.n_robots)


_QP_SOLVERS = ("OSQP", "CLARABEL")


def _osqp_polish_option():
    """OSQP renamed ``polish`` to ``polishing`` in version 1.0."""
    import osqp

    major = int(str(getattr(osqp, "__version__", "1")).split(".")[0])
    return {"polishing": True} if major >= 1 else {"polish": True}


def qp_velocity(q: ArrayLike, g_dot: ArrayLike, abstraction: "Abstraction | str" = "covariance", *, solver: str = "OSQP",
                tol: float = 1e-10, return_info: bool = False):
    """Minimum-norm velocities from the QP ``min sum |u_i|^2  s.t.  dphi(q) u = g_dot``.

    An independent check of :func:`decoupled_velocity`, solved with cvxpy. OSQP's default
    tolerances (1e-3) are far too loose for a cross-check: they are tightened to ``tol`` and the
    solution is polished (an exact solve of the KKT system on the active set). Each constraint
    row is divided by its norm and the unknowns by the size of the right-hand side, which leaves
    the solution unchanged and keeps the problem of order one for any N and any unit of length.

    Parameters
    ----------
    q : (N, d) array_like
    g_dot : (n,) array_like
    abstraction : Abstraction or {"covariance", "variance"}
    solver : {"OSQP", "CLARABEL"}, keyword-only
    tol : float, keyword-only
        Absolute and relative tolerance handed to the solver.
    return_info : bool, keyword-only
        Also return a dict with the solver's status and solve time.

    Returns
    -------
    (N, d) ndarray, or ((N, d) ndarray, dict)
    """
    import cvxpy as cp

    check_choice(solver, _QP_SOLVERS, "solver")
    q = as_positions(q)
    ab = as_abstraction(abstraction, q.shape[1])
    n_rob, d = q.shape
    g_dot = as_vector(g_dot, ab.size, "g_dot")
    # each row divided by its norm and the velocities by the size of the right-hand side: the
    # same solution, and a problem of order one at any N and any unit (at 1e-6 m the covariance
    # rows were of order 1e-6 and OSQP called the QP infeasible)
    J = ab.jacobian(q)
    norms = np.linalg.norm(J, axis=1)
    norms[norms == 0] = 1.0
    J, rhs = J / norms[:, None], g_dot / norms
    scale = float(np.abs(rhs).max())
    if scale == 0.0:
        zero = np.zeros((n_rob, d))
        return (zero, {"status": "optimal", "solver": solver, "solve_time": 0.0}) if return_info else zero
    u = cp.Variable(n_rob * d)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u)), [J @ u == rhs / scale])
    if solver == "OSQP":
        opts = dict(eps_abs=tol, eps_rel=tol, max_iter=200_000, **_osqp_polish_option())
    else:
        opts = dict(tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol)
    try:
        prob.solve(solver=solver, **opts)
    except cp.error.SolverError as exc:
        raise SolverError(f"QP cross-check: {solver} failed ({exc}); try solver='CLARABEL'") from exc
    if prob.status != cp.OPTIMAL or u.value is None:
        raise SolverError(f"QP cross-check: {solver} returned status {prob.status!r}, expected 'optimal'")
    sol = scale * u.value.reshape(n_rob, d)
    if return_info:
        return sol, {"status": prob.status, "solver": solver, "solve_time": prob.solver_stats.solve_time}
    return sol

