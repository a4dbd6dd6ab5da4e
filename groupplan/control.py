"""The decoupled minimum-energy law and its QP cross-check (paper sec. 3.2, 4; DESIGN.md sec. 2-3).

For a desired group velocity ``g_dot`` the minimum-norm robot velocities solving
``dphi(q) u = g_dot`` are, for every robot,

    u_i = mu_dot + A (q_i - mu),   A symmetric,   A Sigma + Sigma A = Sigma_dot,

which needs only the robot's own position and the broadcast ``(g, g_dot)``: the law is
decoupled (Proposition 1). For the variance abstraction ``A = sigma_dot / (2 sigma) I``
(eq. 34).

Correction of the paper
-----------------------
Eq. (18) is misprinted. The printed ``b23 = -sigma1 sigma2 / (4 (sigma1 + sigma3)(sigma1 sigma3 - sigma2^2))``
is half the value that the minimum-norm solution (the QP) requires; the correct coefficient is
``b23 = -2 sigma1 sigma2 / (4 (sigma1 + sigma3)(sigma1 sigma3 - sigma2^2))``, the mirror image of
eq. (15) under the swap x <-> y (sigma1 <-> sigma3). With the printed value, eq. (13) violates
``dphi u = g_dot`` whenever ``sigma2 != 0`` and ``sigma2_dot`` or ``sigma3_dot`` is non-zero.
:func:`paper_gain_2d` implements eq. (13)-(19) with the corrected eq. (18) (``printed=True``
gives the printed one, for the record); the tests check both against the QP.
"""

import math

import numpy as np

from ._validate import as_positions, as_vector, check_abstraction, check_choice, check_finite_positions
from .abstraction import GroupState, _moments, check_nondegenerate, pack, unpack, vector_size
from .errors import InputError, SolverError

__all__ = [
    "decoupled_velocity",
    "robot_velocity",
    "law_gain",
    "paper_gain_2d",
    "lyapunov_gain",
    "apply_law",
    "group_velocity",
    "robot_energy",
    "energy_rate",
    "qp_velocity",
    "LAW_METHODS",
]

#: Ways to compute the gain A: eq. (13)-(19) (d = 2, covariance only) or the Lyapunov form.
LAW_METHODS = ("auto", "closed_form", "lyapunov")


def paper_gain_2d(Sigma, Sigma_dot, *, printed=False):
    """Gain matrix A of eq. (13) with the coefficients b_ij of eq. (14)-(19).

    Parameters
    ----------
    Sigma : (2, 2) array_like
        Covariance ``[[s1, s2], [s2, s3]]``.
    Sigma_dot : (3,) array_like
        ``[s1_dot, s2_dot, s3_dot]``.
    printed : bool, keyword-only
        Use eq. (18) as printed (``b23 = -s1 s2 / den``), which is wrong; the default uses the
        corrected ``b23 = -2 s1 s2 / den`` (see the module docstring).

    Returns
    -------
    (2, 2) ndarray
        ``A`` with ``u_i = mu_dot + A (q_i - mu)``.
    """
    # Python floats: this is O(1) work, and numpy scalar arithmetic would dominate it
    (s1, s2), (_, s3) = np.asarray(Sigma, dtype=float).tolist()
    ds1, ds2, ds3 = np.asarray(Sigma_dot, dtype=float).tolist()
    den = 4.0 * (s1 + s3) * (s1 * s3 - s2 * s2)
    if not den > 0:
        raise InputError(f"Sigma must be positive definite for eq. (13); got [[{s1}, {s2}], [{s2}, {s3}]]")
    b11 = (-s2 * s2 + s1 * s3 + s3 * s3) / den  # (14)
    b12 = -2.0 * s2 * s3 / den  # (15)
    b13 = s2 * s2 / den  # (16)
    b22 = 4.0 * s1 * s3 / den  # (17)
    b23 = (-1.0 if printed else -2.0) * s1 * s2 / den  # (18), corrected
    b33 = (s1 * s1 - s2 * s2 + s1 * s3) / den  # (19)
    a11 = 2.0 * (b11 * ds1 + b12 * ds2 + b13 * ds3)
    a12 = b12 * ds1 + b22 * ds2 + b23 * ds3
    a22 = 2.0 * (b13 * ds1 + b23 * ds2 + b33 * ds3)
    return np.array([[a11, a12], [a12, a22]])


def lyapunov_gain(Sigma, Sigma_dot):
    """Symmetric A with ``A Sigma + Sigma A = Sigma_dot``, any dimension (DESIGN.md sec. 2).

    Solved in the eigenbasis ``Sigma = V diag(l) V^T``:
    ``A = V [(V^T Sigma_dot V)_jk / (l_j + l_k)] V^T``.
    """
    lam, V = np.linalg.eigh(Sigma)
    C = V.T @ Sigma_dot @ V
    A = V @ (C / (lam[:, None] + lam[None, :])) @ V.T
    return 0.5 * (A + A.T)


def law_gain(g, g_dot, d, abstraction, *, method="auto"):
    """Broadcast quantities of the decoupled law: ``(mu, mu_dot, A)``.

    Every robot computes ``u_i = mu_dot + A (q_i - mu)`` from these and its own ``q_i``.

    Parameters
    ----------
    g, g_dot : (n,) array_like
        Group state and desired group velocity, in group-vector order.
    d : int
        Spatial dimension.
    abstraction : {"covariance", "variance"}
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        ``"closed_form"`` is eq. (13)-(19) (corrected) for d = 2 and eq. (34) for the variance
        abstraction; ``"lyapunov"`` the dimension-free form; ``"auto"`` the closed form where
        there is one.
    """
    from .behaviors import check_group_vector

    check_abstraction(abstraction)
    mu, S = unpack(check_group_vector(g, d, abstraction, "g"), d, abstraction)
    return _gain(mu, S, g_dot, abstraction, method)


def _gain(mu, S, g_dot, abstraction, method):
    """:func:`law_gain` from an unpacked state (S = Sigma or sigma)."""
    check_choice(method, LAW_METHODS, "method")
    d = mu.size
    g_dot = as_vector(g_dot, vector_size(d, abstraction), "g_dot")
    mu_dot = g_dot[:d]
    if abstraction == "variance":
        if not S > 0:
            raise InputError(f"sigma in g must be positive; got {S!r}")
        return mu, mu_dot, (g_dot[d] / (2.0 * S)) * np.eye(d)  # eq. (34)
    if method == "closed_form" and d != 2:
        raise InputError(f"method='closed_form' (eq. 13) exists for d = 2 only; got d = {d}")
    if method in ("auto", "closed_form") and d == 2:
        return mu, mu_dot, paper_gain_2d(S, g_dot[2:])
    _, Sd = unpack(np.concatenate([np.zeros(d), g_dot[d:]]), d, abstraction)
    return mu, mu_dot, lyapunov_gain(S, Sd)


def _pair_block(A):
    """``kron(I_2, A)`` without np.kron's overhead."""
    d = A.shape[0]
    B = np.zeros((2 * d, 2 * d))
    B[:d, :d] = A
    B[d:, d:] = A
    return B


def apply_law(q, mu, mu_dot, A, out=None):
    """``u_i = mu_dot + A (q_i - mu)`` for every row of ``q`` at once (A symmetric).

    Written as ``q A + (mu_dot - A mu)`` so that it reads ``q`` once and writes ``u`` once.
    BLAS multiplies an (N, d) by a (d, d) matrix poorly for d = 2 or 3; pairs of rows are
    multiplied as one (N/2, 2d) block by ``kron(I_2, A)`` instead, and for d = 2 the offset is
    added through a complex view (a contiguous pass). Same arithmetic, about 4x faster at N = 10^6.
    """
    return affine_rows(q, A, mu_dot - mu @ A, out)


def affine_rows(q, M, c, out=None):
    """``q M + c`` for an (N, d) array q, a (d, d) matrix M and a (d,) offset c, fast.

    See :func:`apply_law` for why rows are paired. ``out`` may be given (not overlapping q).
    """
    n, d = q.shape
    if out is None:
        out = np.empty_like(q, order="C")
    if n < 2 or not (q.flags.c_contiguous and out.flags.c_contiguous):
        np.matmul(q, M, out=out)
        out += c
        return out
    m = n - n % 2
    np.matmul(q[:m].reshape(m // 2, 2 * d), _pair_block(M), out=out[:m].reshape(m // 2, 2 * d))
    if m < n:
        np.matmul(q[m:], M, out=out[m:])
    if d == 2:
        flat = out.view(np.complex128).reshape(n)
        flat += complex(c[0], c[1])
    else:
        out += c
    return out


def decoupled_velocity(q, g_dot, abstraction="covariance", *, g=None, method="auto"):
    """Minimum-norm robot velocities realising ``g_dot``, eq. (13) / (34), vectorised.

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions.
    g_dot : (n,) array_like
        Desired group velocity, in :attr:`GroupState.vector` order.
    abstraction : {"covariance", "variance"}
    g : (n,) array_like, optional, keyword-only
        Broadcast group state; computed from ``q`` when omitted.
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        See :func:`law_gain`.

    Returns
    -------
    (N, d) ndarray
        ``u`` with ``dphi(q) u = g_dot`` and ``sum |u_i|^2`` minimal.
    """
    check_abstraction(abstraction)
    q = as_positions(q, check_finite=g is not None)
    d = q.shape[1]
    if g is None:
        mu, Sigma, _ = _moments(q)
        if not math.isfinite(sum(mu.tolist()) + sum(Sigma.ravel().tolist())):
            check_finite_positions(q)  # sums propagate NaN/inf: only then look for the culprit
            raise InputError("q: its moments overflow (positions too large for float64)")
        check_nondegenerate(mu, Sigma, abstraction)
        gain = _gain(mu, Sigma if abstraction == "covariance" else float(np.trace(Sigma)), g_dot,
                     abstraction, method)
    else:
        gain = law_gain(g, g_dot, d, abstraction, method=method)
    return apply_law(q, *gain)


def robot_velocity(q_i, g, g_dot, abstraction="covariance", *, method="auto"):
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
    q_i = np.asarray(q_i, dtype=float)
    if q_i.ndim != 1 or q_i.size not in (2, 3) or not np.isfinite(q_i).all():
        raise InputError(f"q_i must be a finite vector of length 2 or 3; got {np.shape(q_i)}")
    gain = law_gain(g, g_dot, q_i.size, abstraction, method=method)
    return apply_law(q_i[None, :], *gain)[0]


def group_velocity(q, u, abstraction="covariance"):
    """Realised group velocity ``dphi(q) u`` from robot velocities, without forming dphi."""
    check_abstraction(abstraction)
    q = as_positions(q)
    u = np.asarray(u, dtype=float)
    if u.shape != q.shape:
        raise InputError(f"u must have the shape of q, {q.shape}; got {u.shape}")
    check_finite_positions(u, "u")
    mu, _, dev = _moments(q)
    mu_dot = u.mean(axis=0)
    M = dev.T @ u / q.shape[0]
    return pack(mu_dot, M + M.T, abstraction)


def energy_rate(g, g_dot, n_robots, d, abstraction):
    """Total robot power ``sum_i |u_i|^2`` of the decoupled law, from (g, g_dot) alone.

    ``N (|mu_dot|^2 + trace(A Sigma A))`` (covariance; Bures-Wasserstein metric) or
    ``N (|mu_dot|^2 + sigma_dot^2 / (4 sigma))`` (variance), DESIGN.md sec. 3.
    """
    if not (isinstance(n_robots, (int, np.integer)) and n_robots >= 1):
        raise InputError(f"n_robots must be a whole number >= 1; got {n_robots!r}")
    mu, mu_dot, A = law_gain(g, g_dot, d, abstraction)
    _, S = unpack(g, d, abstraction)
    Sigma = S if abstraction == "covariance" else None
    if Sigma is None:
        spread = float(g_dot[d]) ** 2 / (4.0 * S)
    else:
        spread = float(np.trace(A @ Sigma @ A))
    return float(n_robots * (mu_dot @ mu_dot + spread))


def robot_energy(gs, g_dot):
    """Sum over robots of ``|u_i|^2`` for the decoupled law realising ``g_dot`` at ``gs``.

    Parameters
    ----------
    gs : GroupState
    g_dot : (n,) array_like
        In ``gs.vector`` order (``gs.abstraction``).

    Returns
    -------
    float
        Equals ``g_dot^T (dphi dphi^T)^{-1} g_dot`` (DESIGN.md sec. 3).
    """
    if not isinstance(gs, GroupState):
        raise InputError(f"gs must be a GroupState (from groupplan.group_state); got {type(gs).__name__}")
    return energy_rate(gs.vector, g_dot, gs.n_robots, gs.dim, gs.abstraction)


_QP_SOLVERS = ("OSQP", "CLARABEL")


def _osqp_polish_option():
    """OSQP renamed ``polish`` to ``polishing`` in version 1.0."""
    import osqp

    major = int(str(getattr(osqp, "__version__", "1")).split(".")[0])
    return {"polishing": True} if major >= 1 else {"polish": True}


def qp_velocity(q, g_dot, abstraction="covariance", *, solver="OSQP", tol=1e-10, return_info=False):
    """Minimum-norm velocities from the QP ``min sum |u_i|^2  s.t.  dphi(q) u = g_dot``.

    An independent check of :func:`decoupled_velocity`, solved with cvxpy. OSQP's default
    tolerances (1e-3) are far too loose for a cross-check: they are tightened to ``tol`` and
    the solution is polished (an exact solve of the KKT system on the active set). The
    constraint rows are scaled by N, which leaves the solution unchanged and keeps the
    problem well scaled for any N.

    Parameters
    ----------
    q : (N, d) array_like
    g_dot : (n,) array_like
    abstraction : {"covariance", "variance"}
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

    from .abstraction import jacobian

    check_abstraction(abstraction)
    check_choice(solver, _QP_SOLVERS, "solver")
    q = as_positions(q)
    n_rob, d = q.shape
    g_dot = as_vector(g_dot, vector_size(d, abstraction), "g_dot")
    J = jacobian(q, abstraction) * n_rob
    u = cp.Variable(n_rob * d)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(u)), [J @ u == g_dot * n_rob])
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
    sol = u.value.reshape(n_rob, d)
    if return_info:
        stats = prob.solver_stats
        return sol, {"status": prob.status, "solver": solver, "solve_time": stats.solve_time}
    return sol
