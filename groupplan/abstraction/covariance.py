"""Mean and covariance: g = [mu, upper triangle of Sigma row by row] (eq. 8; 5-D in the plane).

The decoupled minimum-norm law is ``u_i = mu_dot + A d_i`` with A symmetric and
``A Sigma + Sigma A = Sigma_dot`` (docs/design.md sec. 2). For d = 2 this is eq. (13) with the
coefficients b_ij of eq. (14)-(19), of which eq. (18) is misprinted in the paper.

Correction of the paper
-----------------------
The printed ``b23 = -sigma1 sigma2 / (4 (sigma1 + sigma3)(sigma1 sigma3 - sigma2^2))`` is half the
value that the minimum-norm solution (the QP) requires; the correct coefficient is
``b23 = -2 sigma1 sigma2 / (4 (sigma1 + sigma3)(sigma1 sigma3 - sigma2^2))``, the mirror image of
eq. (15) under the swap x <-> y (sigma1 <-> sigma3). With the printed value, eq. (13) violates
``dphi u = g_dot`` whenever ``sigma2 != 0`` and ``sigma2_dot`` or ``sigma3_dot`` is non-zero.
:func:`paper_gain_2d` implements eq. (13)-(19) with the corrected eq. (18) (``printed=True``
gives the printed one, for the record).
"""

import numpy as np

from .._validate import as_array, as_float_array, as_vector, check_choice
from ..errors import DegenerateConfigurationError, InputError
from .base import DEGENERACY_TOLERANCE, Abstraction, lambda_min_2x2

__all__ = ["Covariance", "paper_gain_2d", "lyapunov_gain", "LAW_METHODS"]

#: Ways to compute the gain A: eq. (13)-(19) (d = 2 only) or the dimension-free Lyapunov form.
LAW_METHODS = ("auto", "closed_form", "lyapunov")
#: Above this condition number of Sigma the gain is refined against the positions themselves:
#: Sigma's entries carry an absolute rounding error ~eps lambda_max, so any gain computed from
#: Sigma alone loses ~log10(cond) digits in the thin direction.
REFINE_CONDITION = 1e4
#: Default floor of lambda_min(Sigma) in plans, relative to the start's: a formation squeezed flatter
#: than this is physically a pile-up, and numerically near the degenerate set of eq. (12).
DEFAULT_FLOOR = 1e-2
#: Smallest eigenvalue of a plan's step map Phi_{j+1} Phi_j^{-1} (one interval shrinks by <= 1000x).
STEP_FLOOR = 1e-3

_TRIU = {d: np.triu_indices(d) for d in (1, 2, 3)}


def _symmetric(S, name, d=None, *, definite=False):
    """S as a finite symmetric (d, d) float array (to 1e-12 of its size); with ``definite``,
    positive definite."""
    arr = as_float_array(S, name)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or (d is not None and arr.shape[0] != d) or \
            not 1 <= arr.shape[0] <= 3:
        want = f"({d}, {d})" if d is not None else "(d, d) with d = 1, 2 or 3"
        raise InputError(f"{name} must have shape {want}; got {arr.shape}")
    arr = as_array(arr, arr.shape, name)
    if np.abs(arr - arr.T).max() > 1e-12 * max(1.0, float(np.abs(arr).max())):
        raise InputError(f"{name} must be symmetric; got {arr.tolist()}")
    if definite:
        low = float(np.linalg.eigvalsh(arr)[0])
        if not low > 0:
            raise InputError(f"{name} must be positive definite; its smallest eigenvalue is {low:.6g}")
    return 0.5 * (arr + arr.T)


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
    return _paper_gain_2d(_symmetric(Sigma, "Sigma", 2, definite=True), as_vector(Sigma_dot, 3, "Sigma_dot"),
                          printed=printed)


def _paper_gain_2d(Sigma, Sigma_dot, *, printed=False):
    """:func:`paper_gain_2d` on checked arguments (the law's own path)."""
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
    """Symmetric A with ``A Sigma + Sigma A = Sigma_dot``, any dimension (docs/design.md sec. 2).

    Solved in the eigenbasis ``Sigma = V diag(l) V^T``: ``A = V [(V^T Sigma_dot V)_jk / (l_j + l_k)] V^T``.
    Sigma must be symmetric positive definite and Sigma_dot symmetric, of one size.
    """
    Sigma = _symmetric(Sigma, "Sigma", definite=True)
    return _lyapunov_gain(Sigma, _symmetric(Sigma_dot, "Sigma_dot", Sigma.shape[0]))


def _lyapunov_gain(Sigma, Sigma_dot):
    """:func:`lyapunov_gain` on checked arguments (the law's own path)."""
    lam, V = np.linalg.eigh(Sigma)
    C = V.T @ Sigma_dot @ V
    A = V @ (C / (lam[:, None] + lam[None, :])) @ V.T
    return 0.5 * (A + A.T)


class Covariance(Abstraction):
    """Mean and covariance of the robots: g = [mu, Sigma upper triangle] (eq. 8).

    ``Covariance(2)`` is the paper's 5-D abstraction; ``Covariance(3)`` the 9-D one of spatial
    robots. Degenerate (not a submersion) where the robots are collinear (d = 2) or coplanar
    (d = 3), eq. (12).
    """

    name = "covariance"
    spread_key = "Sigma"
    preserves_shape = False
    #: :meth:`floor_rows` holds lambda_min only up to the square root of IPOPT's tolerance: the
    #: planner checks it after each solve and raises the knots' floors where it falls short.
    floor_inexact = True
    #: :meth:`floor_rows`: (equality, power of length) of each row.
    floor_row_kinds = ((False, 2), (False, 2), (False, 4))
    #: What the non-degeneracy floor bounds (in margins and messages).
    floor_label = "lambda_min(Sigma)"

    @property
    def size(self):
        return self.dim + self.dim * (self.dim + 1) // 2

    def component_names(self):
        d = self.dim
        return ["mu_x", "mu_y", "mu_z"][:d] + [f"S{j + 1}{k + 1}" for j, k in zip(*_TRIU[d])]

    def pack(self, mu, Sigma):
        mu = np.asarray(mu, dtype=float)
        return np.concatenate([mu, np.asarray(Sigma, dtype=float)[_TRIU[self.dim]]])

    def pack_many(self, mu, Sigma):
        iu = _TRIU[self.dim]
        return np.concatenate([np.asarray(mu, float), np.asarray(Sigma, float)[:, iu[0], iu[1]]], axis=1)

    def unpack(self, g):
        d = self.dim
        g = np.asarray(g, dtype=float)
        Sigma = np.zeros((d, d))
        Sigma[_TRIU[d]] = g[d:]
        return g[:d], Sigma + np.triu(Sigma, 1).T

    def pack_spread(self, mu, S):
        return self.pack(mu, S)

    def spread_of(self, Sigma):
        return np.asarray(Sigma, dtype=float)

    def spread_valid(self, S):
        if self.dim == 2:  # closed form: no LAPACK call on the simulation's hot path
            (s1, s2), (_, s3) = np.asarray(S).tolist()
            if s1 > 0 and s1 * s3 - s2 * s2 > 0:
                return True, ""
        lam = np.linalg.eigvalsh(S)
        if lam[0] > 0:
            return True, ""
        return False, f"Sigma must be positive definite; got eigenvalues {np.round(lam, 12).tolist()}"

    def check_nondegenerate(self, mu, Sigma, name="q"):
        super().check_nondegenerate(mu, Sigma, name)
        sigma = float(np.trace(Sigma))
        if Sigma.shape == (2, 2):  # closed-form eigenvalue, no LAPACK call
            (s1, s2), (_, s3) = Sigma.tolist()
            lam_min = lambda_min_2x2(s1, s2, s3)
        else:
            lam_min = float(np.linalg.eigvalsh(Sigma)[0])
        ratio = lam_min / sigma
        if not ratio > DEGENERACY_TOLERANCE:
            what = "collinear" if self.dim == 2 else "coplanar"
            raise DegenerateConfigurationError(
                f"{name}: degenerate for the covariance abstraction (robots {what}): "
                f"lambda_min(Sigma)/trace(Sigma) = {ratio:.3g}, expected > {DEGENERACY_TOLERANCE:g}")

    def jacobian(self, q):
        n_rob, d = q.shape
        _, _, dev = self.moments(q)
        J = np.zeros((self.size, n_rob, d))
        for a in range(d):
            J[a, :, a] = 1.0
        for row, (j, k) in enumerate(zip(*_TRIU[d]), start=d):
            # d Sigma_jk / d q_i^a = (delta_aj d_i^k + delta_ak d_i^j) / N (the mean terms sum to 0)
            J[row, :, j] += dev[:, k]
            J[row, :, k] += dev[:, j]
        return J.reshape(self.size, n_rob * d) / n_rob

    def velocity_from_cross(self, mean_u, M):
        return self.pack(mean_u, M + M.T)

    def whitening(self, Sigma):
        # w_i = L^{-1} (q_i - mu) with Sigma = L L^T: m_i = |w_i|^2 (a sum of squares, never negative)
        return np.linalg.inv(np.linalg.cholesky(Sigma))

    def gain(self, mu, S, g_dot, *, method="auto"):
        check_choice(method, LAW_METHODS, "method")
        d = self.dim
        g_dot = as_vector(g_dot, self.size, "g_dot")
        if method == "closed_form" and d != 2:
            raise InputError(f"method='closed_form' (eq. 13) exists for d = 2 only; got d = {d}")
        if d == 2 and method != "lyapunov":
            return g_dot[:d], _paper_gain_2d(S, g_dot[2:])
        _, Sd = self.unpack(np.concatenate([np.zeros(d), g_dot[d:]]))
        return g_dot[:d], _lyapunov_gain(S, Sd)

    def velocities_from_moments(self, mu, Sigma, dev, g_dot, *, method="auto"):
        """The law's velocities, computed accurately for ill-conditioned groups.

        Sigma's entries carry an absolute rounding error ~eps lambda_max, so its smallest
        eigenvalue, and any gain computed from Sigma alone, is off by ~eps cond(Sigma) relative;
        and ``u = D A`` with a gain A ~ 1/lambda_min cancels large terms. Both miss
        ``dphi(q) u = g_dot`` by up to ~1e-5 at cond 1e10. Above :data:`REFINE_CONDITION` the
        deviations are instead rotated into Sigma's eigenbasis V (accurate to eps) and re-centred,
        ``E = D V - mean``, which carries the thin direction to ~eps sqrt(cond); the Lyapunov
        equation is solved against ``Sigma_E = E^T E / N`` in that basis (diagonal up to rounding,
        so a fixed-point sweep over the off-diagonal converges at once) and the velocities
        assembled there, ``u = mu_dot + (E A_E) V^T``, without cancellation. The result is as
        accurate as a least-squares solve of the Jacobian equation (tested to cond 1e10).
        """
        from .._kernels import affine_rows, row_mean

        mu_dot, A = self.gain(mu, Sigma, g_dot, method=method)
        if self.dim == 2:  # closed-form eigenvalues: no LAPACK call on the well-conditioned path
            (s1, s2), (_, s3) = Sigma.tolist()
            lam_min = lambda_min_2x2(s1, s2, s3)
            well = s1 + s3 - lam_min <= REFINE_CONDITION * lam_min
        else:
            lam = np.linalg.eigvalsh(Sigma)
            well = lam[-1] <= REFINE_CONDITION * lam[0]
        if well:
            # the computed deviations average to the rounding of mu, not to 0: centre the law on them
            return affine_rows(dev, A, mu_dot - row_mean(dev) @ A)
        lam, V = np.linalg.eigh(Sigma)
        _, Sd = self.unpack(np.concatenate([np.zeros(self.dim), np.asarray(g_dot, float)[self.dim:]]))
        E = dev @ V
        E -= E.mean(axis=0)
        SE = E.T @ E / dev.shape[0]
        C = V.T @ Sd @ V
        diag = np.diag(SE)
        denom = diag[:, None] + diag[None, :]
        off = SE - np.diag(diag)
        At = C / denom
        for _ in range(3):  # A SE + SE A = C with SE = diag + off, |off| ~ eps |SE|
            At = (C - off @ At - At @ off) / denom
        At = 0.5 * (At + At.T)
        return (E @ At) @ V.T + mu_dot

    def energy_rate(self, g, g_dot, n_robots):
        mu, Sigma = self.unpack(self.check_state(g))
        mu_dot, A = self.gain(mu, Sigma, g_dot)
        return float(n_robots * (mu_dot @ mu_dot + np.trace(A @ Sigma @ A)))

    def support(self, S, rho, directions):
        a = np.atleast_2d(np.asarray(directions, dtype=float))
        return np.sqrt(rho * np.einsum("ij,jk,ik->i", a, S, a))

    def enclosing_root(self, S, rho):
        return np.sqrt(rho) * np.linalg.cholesky(np.asarray(S)[:2, :2])

    def support_expr(self, P, F0, A_cols):
        import casadi as ca

        W = F0.T @ (P.T @ A_cols)  # |F0^T P^T a| = sqrt(a^T Sigma a)
        return ca.sqrt(ca.sum1(W**2).T + 1e-16)

    def support_values(self, P, F0, U):
        W = np.einsum("ji,klj,dl->kdi", F0, P, U)  # F0^T P_k^T u_d
        return np.sqrt(np.einsum("kdi,kdi->kd", W, W))

    def transport_map(self, S0, S1):
        from ..geodesic import spd_sqrt

        R = spd_sqrt(S0)
        Ri = np.linalg.inv(R)
        T = Ri @ spd_sqrt(R @ S1 @ R) @ Ri
        return 0.5 * (T + T.T)

    def spread_distance2(self, S0, S1):
        from ..geodesic import spd_sqrt

        R = spd_sqrt(S0)
        return float(np.trace(S0 + S1 - 2.0 * spd_sqrt(R @ S1 @ R)))

    def moved_spread(self, S0, M):
        return M @ S0 @ M.T

    def moved_spread_rate(self, S0, M, dM):
        return dM @ S0 @ M.T + M @ S0 @ dM.T

    # ------------------------------------------------------------------ planner
    @property
    def n_phi(self):
        return self.dim * self.dim

    def phi_matrix(self, p):
        import casadi as ca

        return ca.reshape(p, self.dim, self.dim).T  # p holds Phi row by row

    def phi_vector(self, M):
        return np.asarray(M, dtype=float).ravel()

    def phi_values(self, values):
        values = np.asarray(values, dtype=float)
        return values.reshape(values.shape[0], self.dim, self.dim)

    def step_rows(self, P_a, P_b, det_floor):
        """M = P_b P_a^{-1} is symmetric positive definite iff G = P_a^T P_b = P_a^T M P_a is: G
        symmetric, ``G_00 > 0`` and ``det G > 0``. Kept off the singular set, without restricting
        plans: ``G_00 >= 1e-3 (P_a^T P_a)_00`` (implied by lambda_min(M) >= 1e-3: no interval shrinks
        the group by more than 1000x) and ``det G >= det_floor``, with det_floor half of what the
        non-degeneracy floor already implies (det Phi_k >= floor / sqrt(det Sigma_0))."""
        G = P_a.T @ P_b
        H = P_a.T @ P_a
        return [G[0, 1] - G[1, 0]], [G[0, 0] - STEP_FLOOR * H[0, 0], G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0] - det_floor]

    def spread_rows(self, P, F0, S_target):
        import casadi as ca

        W = P @ F0
        Sk = W @ W.T
        S_target = np.asarray(S_target, dtype=float)
        return ca.vertcat(Sk[0, 0], Sk[0, 1], Sk[1, 1]), np.array([S_target[0, 0], S_target[0, 1], S_target[1, 1]])

    def floor_value(self, Sigma0, min_eigenvalue, spreads=()):
        """The floor on lambda_min(Sigma): ``min_eigenvalue``, or by default :data:`DEFAULT_FLOOR`
        of the smallest lambda_min among the start's Sigma0 and the mission's ``spreads`` (its
        target's and waypoints' Sigma): a group asked to shrink 10x is not refused by a floor
        set from its start alone."""
        if min_eigenvalue is not None:
            return float(min_eigenvalue)
        lam = min([float(np.linalg.eigvalsh(Sigma0)[0])] + [float(np.linalg.eigvalsh(np.asarray(S, float))[0])
                                                            for S in spreads])
        return DEFAULT_FLOOR * lam

    def floor_rows(self, P, F0, floor):
        """``Sigma_k - floor I`` positive semidefinite: every principal minor >= 0, both diagonal
        entries less the floor and the determinant (in the units of Sigma and Sigma^2). Where both
        eigenvalues are near the floor the determinant is a product of two small numbers, and
        IPOPT's tolerance on it lets lambda_min under the floor by up to its square root (5e-4 on
        a 0.2 floor, measured): the planner checks lambda_min itself and raises the knot's floor
        where it falls short (:attr:`floor_inexact`). (The leading minors alone, S11 - f and the
        determinant, are Sylvester's test for definiteness, not semidefiniteness: at S11 = f any
        S22 passed, and plans came out with lambda_min 20-70 % under the floor.)"""
        W = P @ F0
        Sk = W @ W.T
        return [Sk[0, 0] - floor, Sk[1, 1] - floor, (Sk[0, 0] - floor) * (Sk[1, 1] - floor) - Sk[0, 1] ** 2]

    def floor_margins(self, Phi, Sigma0, floor):
        """``lambda_min(Phi_k Sigma0 Phi_k^T) - floor`` at every knot (Phi (K + 1, 2, 2)): what
        :meth:`floor_rows` holds, in the units of Sigma."""
        Phi = np.asarray(Phi, float)
        return np.linalg.eigvalsh(Phi @ np.asarray(Sigma0, float)[:2, :2] @ np.swapaxes(Phi, 1, 2))[:, 0] - floor

    def lambda_min(self, Sigma):
        (s1, s2), (_, s3) = np.asarray(Sigma)[:2, :2].tolist()
        return lambda_min_2x2(s1, s2, s3) if self.dim == 2 else float(np.linalg.eigvalsh(Sigma)[0])

