"""Mean and variance: g = [mu, sigma] with sigma = trace(Sigma) (eq. 33; 3-D in the plane).

The decoupled minimum-norm law is eq. (34): ``u_i = mu_dot + (sigma_dot / (2 sigma)) d_i``, a pure
scaling about the moving mean, so the formation keeps its shape and orientation (Proposition 4).
The map is a submersion unless every robot coincides: collinear robots are allowed.
"""

import numpy as np

from .._validate import as_vector, check_choice
from .base import Abstraction
from .covariance import LAW_METHODS

__all__ = ["Variance"]


class Variance(Abstraction):
    """Mean and variance of the robots: g = [mu, sigma] (eq. 33).

    The enclosing set is the circle (sphere) of radius ``sqrt(rho sigma)`` about mu.
    """

    name = "variance"
    spread_key = "sigma"
    preserves_shape = True
    #: :meth:`floor_rows` holds the floor exactly (phi >= floor is linear).
    floor_inexact = False
    #: :meth:`floor_rows`: (equality, power of length) of each row (phi - floor: a pure number).
    floor_row_kinds = ((False, 0),)
    #: What the non-degeneracy floor bounds (in margins and messages): the scale of the map.
    floor_label = "phi"

    @property
    def size(self):
        return self.dim + 1

    def component_names(self):
        return ["mu_x", "mu_y", "mu_z"][: self.dim] + ["sigma"]

    def pack(self, mu, Sigma):
        return np.concatenate([np.asarray(mu, dtype=float), [float(np.trace(Sigma))]])

    def pack_many(self, mu, Sigma):
        return np.concatenate([np.asarray(mu, float), np.trace(Sigma, axis1=1, axis2=2)[:, None]], axis=1)

    def unpack(self, g):
        g = np.asarray(g, dtype=float)
        return g[: self.dim], float(g[self.dim])

    def pack_spread(self, mu, S):
        return np.concatenate([np.asarray(mu, dtype=float), [float(S)]])

    def spread_of(self, Sigma):
        return float(np.trace(Sigma))

    def spread_valid(self, S):
        if S > 0:
            return True, ""
        return False, f"sigma must be positive; got {S!r}"

    def jacobian(self, q):
        n_rob, d = q.shape
        _, _, dev = self.moments(q)
        J = np.zeros((self.size, n_rob, d))
        for a in range(d):
            J[a, :, a] = 1.0
        J[d] = 2.0 * dev
        return J.reshape(self.size, n_rob * d) / n_rob

    def velocity_from_cross(self, mean_u, M):
        return np.concatenate([mean_u, [2.0 * float(np.trace(M))]])

    def whitening(self, Sigma):
        return np.eye(self.dim) / np.sqrt(np.trace(Sigma))

    def gain(self, mu, S, g_dot, *, method="auto"):
        check_choice(method, LAW_METHODS, "method")
        g_dot = as_vector(g_dot, self.size, "g_dot")
        if not S > 0:
            from ..errors import InputError

            raise InputError(f"sigma in g must be positive; got {S!r}")
        return g_dot[: self.dim], (g_dot[self.dim] / (2.0 * S)) * np.eye(self.dim)  # eq. (34)

    def energy_rate(self, g, g_dot, n_robots):
        mu, sigma = self.unpack(self.check_state(g))
        g_dot = as_vector(g_dot, self.size, "g_dot")
        mu_dot = g_dot[: self.dim]
        return float(n_robots * (mu_dot @ mu_dot + g_dot[self.dim] ** 2 / (4.0 * sigma)))

    def support(self, S, rho, directions):
        a = np.atleast_2d(np.asarray(directions, dtype=float))
        return np.sqrt(rho * S) * np.linalg.norm(a, axis=1)

    def enclosing_root(self, S, rho):
        return np.sqrt(rho * float(S)) * np.eye(2)

    def support_expr(self, P, F0, A_cols):
        import casadi as ca

        # the circle of radius sqrt(sigma) = phi |F0|_F: its reach along a is that times |a|
        return ca.sqrt(ca.sumsqr(F0) + 1e-16) * P[0, 0] * ca.sqrt(ca.sum1(A_cols**2).T + 1e-16)

    def support_values(self, P, F0, U):
        return np.sqrt(np.sum(np.asarray(F0) ** 2)) * P[:, 0, 0][:, None] * np.linalg.norm(U, axis=1)[None]

    def enclosing_set_name(self):
        return "circle" if self.dim == 2 else "sphere"

    def transport_map(self, S0, S1):
        return np.sqrt(S1 / S0) * np.eye(self.dim)

    def spread_distance2(self, S0, S1):
        return float((np.sqrt(S1) - np.sqrt(S0)) ** 2)

    def moved_spread(self, S0, M):
        return float(M[0, 0] ** 2 * S0)

    def moved_spread_rate(self, S0, M, dM):
        return float(2.0 * M[0, 0] * dM[0, 0] * S0)

    # ------------------------------------------------------------------ planner
    @property
    def n_phi(self):
        return 1

    def phi_matrix(self, p):
        import casadi as ca

        return p[0] * ca.DM.eye(self.dim)

    def phi_vector(self, M):
        return np.array([float(np.asarray(M)[0, 0])])

    def phi_values(self, values):
        values = np.asarray(values, dtype=float).reshape(-1)
        return values[:, None, None] * np.eye(self.dim)

    def step_rows(self, P_a, P_b, det_floor):
        return [], []  # a positive scale: every step map is a positive multiple of I

    def spread_rows(self, P, F0, S_target):
        import casadi as ca

        return ca.sumsqr(P @ F0), np.array([float(S_target)])

    def floor_value(self, Sigma0, min_eigenvalue, spreads=()):
        """The floor on the scale phi: sigma >= 1e-4 sigma0 by default (phi >= 1e-2), or
        ``lambda_min(phi^2 Sigma0) >= min_eigenvalue``. (``spreads``, the mission's states'
        sigma, do not move the default: eq. 34 only scales the start.)"""
        if min_eigenvalue is None:
            return 1e-2
        lam0 = float(np.linalg.eigvalsh(Sigma0)[0])
        if lam0 <= 0:
            from ..errors import InfeasibleProblemError

            raise InfeasibleProblemError("constraints.min_eigenvalue: the robots are collinear and eq. (34) keeps "
                                         "them so (lambda_min(Sigma) stays 0); use the covariance abstraction")
        return float(np.sqrt(min_eigenvalue / lam0))

    def floor_margins(self, Phi, Sigma0, floor):
        """``phi_k - floor`` at every knot (Phi (K + 1, 2, 2) = phi_k I): what :meth:`floor_rows` holds."""
        return np.asarray(Phi, float)[:, 0, 0] - floor

    def floor_rows(self, P, F0, floor):
        return [P[0, 0] - floor]

    def lambda_min(self, Sigma):
        return float(np.linalg.eigvalsh(Sigma)[0])
