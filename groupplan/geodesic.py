"""Free-space optimum in closed form: the Bures-Wasserstein geodesic (docs/design.md sec. 4).

With no constraints, the minimum-energy motion from (mu0, Sigma0) to (mu1, Sigma1) in time T is
McCann's interpolation between the Gaussians: every robot moves on a straight line at constant
speed, ``d_i(t) = M(t) d_i(0)`` with ``M(t) = (1 - t/T) I + (t/T) T_map`` and

    T_map = S0^{-1/2} (S0^{1/2} S1 S0^{1/2})^{1/2} S0^{-1/2},
    W2^2  = |mu1 - mu0|^2 + trace(S0 + S1 - 2 (S0^{1/2} S1 S0^{1/2})^{1/2}),
    energy = N W2^2 / T.

For the variance abstraction the same holds with ``sqrt(sigma)`` moving linearly: the robots
scale about the moving mean.
"""

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_positive, as_real, as_whole
from .abstraction import as_abstraction

__all__ = ["spd_sqrt", "transport_map", "wasserstein2_squared", "geodesic_energy", "Geodesic"]


def spd_sqrt(S):
    """Symmetric square root of a symmetric positive (semi)definite matrix."""
    lam, V = np.linalg.eigh(S)
    return (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T


def transport_map(S0, S1):
    """The SPD matrix T with ``T S0 T = S1`` (the optimal linear transport map)."""
    S0 = np.asarray(S0, dtype=float)
    return as_abstraction("covariance", S0.shape[0]).transport_map(S0, np.asarray(S1, dtype=float))


def wasserstein2_squared(g0: ArrayLike, g1: ArrayLike, d: int, abstraction) -> float:
    """Squared 2-Wasserstein distance between the group states' Gaussians (W2^2).

    For the variance abstraction, ``|mu1 - mu0|^2 + (sqrt(sigma1) - sqrt(sigma0))^2``: the
    distance when the shape is kept (eq. 34).
    """
    ab = as_abstraction(abstraction, d)
    mu0, S0 = ab.unpack(ab.check_state(g0, "g0"))
    mu1, S1 = ab.unpack(ab.check_state(g1, "g1"))
    return float(np.sum((mu1 - mu0) ** 2)) + ab.spread_distance2(S0, S1)


def geodesic_energy(g0: ArrayLike, g1: ArrayLike, T: float, n_robots: int, d: int, abstraction) -> float:
    """Minimum total robot energy ``N W2^2 / T`` of any motion from g0 to g1 in time T."""
    n_robots = as_whole(n_robots, "n_robots", low=1)
    return n_robots * wasserstein2_squared(g0, g1, d, abstraction) / as_positive(T, "T")


class Geodesic:
    """The closed-form minimum-energy trajectory on G, usable as a reference.

    ``geo(t) -> g_d(t)``, ``geo.rate(t) -> g_dot_d(t)``, ``geo.affine(t) -> (mu(t), M(t))`` with
    every robot at ``mu(t) + M(t) d_i(0)``.
    """

    def __init__(self, g0, g1, T, *, d=2, abstraction="covariance"):
        self.abstraction = ab = as_abstraction(abstraction, d)
        self.g0 = ab.check_state(g0, "g0")
        self.g1 = ab.check_state(g1, "g1")
        self.T = as_positive(T, "T")
        self.mu0, self.S0 = ab.unpack(self.g0)
        self.mu1, S1 = ab.unpack(self.g1)
        self.T_map = ab.transport_map(self.S0, S1)

    @property
    def dim(self):
        return self.abstraction.dim

    def affine(self, t):
        """``(mu(t), M(t))``; t before 0 or after T is the start or the end (the robots hold)."""
        s = float(np.clip(as_real(t, "t") / self.T, 0.0, 1.0))
        return (1 - s) * self.mu0 + s * self.mu1, (1 - s) * np.eye(self.dim) + s * self.T_map

    def __call__(self, t):
        mu, M = self.affine(t)
        return self.abstraction.pack_spread(mu, self.abstraction.moved_spread(self.S0, M))

    def rate(self, t):
        t = as_real(t, "t")
        if t < 0 or t >= self.T:
            return np.zeros(self.abstraction.size)
        _, M = self.affine(t)
        dmu = (self.mu1 - self.mu0) / self.T
        dM = (self.T_map - np.eye(self.dim)) / self.T
        return self.abstraction.pack_spread(dmu, self.abstraction.moved_spread_rate(self.S0, M, dM))

    def energy(self, n_robots):
        return geodesic_energy(self.g0, self.g1, self.T, n_robots, self.dim, self.abstraction)
