"""The abstract interface of a group abstraction phi: Q -> G (paper sec. 3.1).

An :class:`Abstraction` owns all of the mathematics that differs between "mean and covariance"
and "mean and variance": the size and row order of the group vector g, its validity, the
moments of the robots, the Jacobian dphi, the gain of the decoupled law, the energy metric, the
set that holds every robot, the free-space transport map, and how the planner parametrises the
robots' affine map. Everything else in the package calls these methods and never asks which
abstraction it has.

Conventions, fixed here for the whole package (docs/design.md sec. 1):

* positions ``q`` are an ``(N, d)`` array, one robot per row, d = 2 or 3;
* ``mu = mean(q)``, ``Sigma = (1/N) sum (q_i - mu)(q_i - mu)^T`` (eq. 6-7), ``sigma = trace(Sigma)``
  (eq. 33), ``d_i = q_i - mu``;
* a state's "spread" ``S`` is the (d, d) matrix Sigma for the covariance abstraction and the
  number sigma for the variance abstraction.
"""

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .._validate import as_positions, as_vector
from ..errors import DegenerateConfigurationError, InputError

__all__ = ["Abstraction", "GroupState", "DEGENERACY_TOLERANCE", "COINCIDENCE_TOLERANCE"]

#: Configurations with ``lambda_min(Sigma)/trace(Sigma)`` below this are collinear for the
#: covariance abstraction: far below any real formation, far above rounding of the moments.
DEGENERACY_TOLERANCE = 1e-10
#: Robots are coincident when their spread ``sqrt(sigma)`` is below this fraction of their
#: distance from the origin (float64 resolves positions to ~2e-16 of their magnitude; the
#: factor leaves four orders of magnitude for the rounding of the moments).
COINCIDENCE_TOLERANCE = 1e-12


def moments(q):
    """``(mu, Sigma, q - mu)`` of an (N, d) array by two passes (stable far from the origin).

    numpy's axis-0 reductions over a trailing axis of length 2 are strided and slow; for d = 2
    the rows are viewed as complex numbers, which makes the sum and the subtraction contiguous
    and several times faster at large N. Same arithmetic, same result.
    """
    n, d = q.shape
    if d == 2 and q.flags.c_contiguous and q.dtype == np.float64:
        z = q.view(np.complex128).reshape(n)
        m = z.sum() / n  # pairwise summation
        mu = np.array([m.real, m.imag])
        dz = z - m
        x, y = dz.real, dz.imag
        sxy = float(np.dot(x, y)) / n
        Sigma = np.array([[float(np.dot(x, x)) / n, sxy], [sxy, float(np.dot(y, y)) / n]])
        return mu, Sigma, dz.view(np.float64).reshape(n, 2)
    mu = q.mean(axis=0)
    dev = q - mu
    Sigma = (dev.T @ dev) / n
    return mu, 0.5 * (Sigma + Sigma.T), dev


def lambda_min_2x2(s1, s2, s3):
    """Smallest eigenvalue of [[s1, s2], [s2, s3]] without cancellation in the smaller root."""
    tr = s1 + s3
    det = s1 * s3 - s2 * s2
    if not det > 0:
        return 0.0
    return det / (0.5 * tr + math.hypot(0.5 * (s1 - s3), s2))


@dataclass(frozen=True)
class GroupState:
    """A point g on the group manifold, computed from robot positions.

    Attributes
    ----------
    mu : (d,) ndarray
        Mean of the positions, eq. (6).
    Sigma : (d, d) ndarray
        Covariance of the positions, eq. (7) (normalised by N, as in the paper).
    n_robots : int
        Number of robots N the state was computed over.
    abstraction : Abstraction
        Which group vector :attr:`vector` returns.
    """

    mu: np.ndarray
    Sigma: np.ndarray
    n_robots: int
    abstraction: "Abstraction"

    @property
    def dim(self):
        """Spatial dimension d."""
        return self.mu.size

    @property
    def sigma(self):
        """Variance ``trace(Sigma)``, eq. (33)."""
        return float(np.trace(self.Sigma))

    @property
    def spread(self):
        """The abstraction's spread S: Sigma (covariance) or sigma (variance)."""
        return self.abstraction.spread_of(self.Sigma)

    @property
    def vector(self):
        """Group vector g, (n,) in the package's row order."""
        return self.abstraction.pack(self.mu, self.Sigma)

    def __repr__(self):
        return (f"GroupState({self.abstraction.name!r}, n_robots={self.n_robots}, "
                f"mu={np.array2string(self.mu, precision=4)}, "
                f"Sigma={np.array2string(self.Sigma, precision=4).replace(chr(10), '')})")


class Abstraction(ABC):
    """A group abstraction of robots in R^d (d = 2 or 3).

    Subclasses: :class:`~groupplan.Covariance` (mean and covariance, eq. 8) and
    :class:`~groupplan.Variance` (mean and variance, eq. 33). Instances are small immutable
    value objects: ``Covariance(2) == Covariance(2)``.
    """

    #: Name used in problem files and results ("covariance" or "variance").
    name = ""
    #: The key of a state's spread in missions and problem files ("Sigma" or "sigma").
    spread_key = ""
    #: Whether the decoupled law only scales the formation (eq. 34: shape and orientation kept,
    #: every distance scales with one factor) rather than mapping it by a general linear map.
    preserves_shape = False

    def __init__(self, d=2):
        if isinstance(d, bool) or d not in (2, 3):
            raise InputError(f"d must be 2 or 3; got {d!r}")
        self.dim = int(d)

    # ------------------------------------------------------------------ value semantics
    def __eq__(self, other):
        return type(self) is type(other) and self.dim == other.dim

    def __hash__(self):
        return hash((type(self).__name__, self.dim))

    def __repr__(self):
        return f"{type(self).__name__}({self.dim})"

    def __str__(self):
        return self.name

    # ------------------------------------------------------------------ the group vector
    @property
    @abstractmethod
    def size(self):
        """Length n of the group vector."""

    @abstractmethod
    def component_names(self):
        """Names of the entries of g, in order (for CSV headers and figures)."""

    @abstractmethod
    def pack(self, mu, Sigma):
        """Group vector g from ``mu`` (d,) and ``Sigma`` (d, d)."""

    @abstractmethod
    def pack_many(self, mu, Sigma):
        """Group vectors (M, n) from means (M, d) and covariances (M, d, d)."""

    @abstractmethod
    def unpack(self, g):
        """``(mu, S)`` from a group vector; S is the spread (see the module docstring)."""

    @abstractmethod
    def pack_spread(self, mu, S):
        """Group vector g from ``mu`` and a spread S (or a spread's rate: the map is linear)."""

    @abstractmethod
    def spread_of(self, Sigma):
        """The spread S of a covariance matrix: Sigma itself, or its trace."""

    @abstractmethod
    def spread_valid(self, S):
        """``(ok, detail)``: is S the spread of a point of G (SPD matrix, positive number)?"""

    def check_state(self, g, name="g"):
        """A valid point of G: finite, the right size, and a positive definite spread."""
        g = as_vector(g, self.size, name)
        ok, detail = self.spread_valid(self.unpack(g)[1])
        if not ok:
            raise InputError(f"{name}: {detail}")
        return g

    # ------------------------------------------------------------------ the robots
    def moments(self, q):
        """``(mu, Sigma, q - mu)`` of the robots (two passes)."""
        return moments(q)

    def check_nondegenerate(self, mu, Sigma, name="q"):
        """Raise :class:`DegenerateConfigurationError` where phi is not a submersion.

        Coincidence is judged relative to the robots' distance from the origin, so a spread of
        10 far from the origin (at 5e6, say) is a spread, not rounding noise.
        """
        sigma = float(np.trace(Sigma))
        scale = float(np.sqrt(mu @ mu))
        if not (sigma > 1e-200 and math.sqrt(sigma) > COINCIDENCE_TOLERANCE * scale):
            raise DegenerateConfigurationError(
                f"{name}: degenerate for the {self.name} abstraction (robots coincident): spread "
                f"sqrt(sigma) = {math.sqrt(max(sigma, 0.0)):.3g} at distance {scale:.3g} from the origin, expected "
                f"> {COINCIDENCE_TOLERANCE:g} of it")

    def group_state(self, q, *, check=True, name="q"):
        """:class:`GroupState` of positions ``q`` (N, d)."""
        q = as_positions(q, name, dims=(self.dim,))
        mu, Sigma, _ = self.moments(q)
        if check:
            self.check_nondegenerate(mu, Sigma, name)
        return GroupState(mu=mu, Sigma=Sigma, n_robots=q.shape[0], abstraction=self)

    @abstractmethod
    def jacobian(self, q):
        """Tangent map dphi(q), (n, N*d): rows in group-vector order, columns x1, y1, x2, ..."""

    def realised_velocity(self, dev, u):
        """``dphi(q) u`` from the deviations ``dev = q - mu`` and robot velocities u (N, d)."""
        from .._kernels import cross_moments, row_mean

        M = cross_moments(np.ascontiguousarray(dev), np.ascontiguousarray(u)) / dev.shape[0]
        return self.velocity_from_cross(row_mean(u), M)

    @abstractmethod
    def velocity_from_cross(self, mean_u, M):
        """``dphi(q) u`` from the robots' mean velocity and ``M = (q - mu)^T u / N`` (d, d)."""

    @abstractmethod
    def whitening(self, Sigma):
        """(d, d) matrix W with the containment quantity ``m_i = |W (q_i - mu)|^2``."""

    def normalised_spread(self, q, mu, Sigma):
        """Per-robot quantity whose maximum the containment bounds limit, (N,):
        ``|W (q_i - mu)|^2`` with W from :meth:`whitening` (one paired-row pass, one norm pass)."""
        from .._kernels import affine_rows, row_norms2

        W = self.whitening(Sigma)
        q = np.ascontiguousarray(q, dtype=float)
        return row_norms2(affine_rows(q, W.T, -(mu @ W.T)))

    # ------------------------------------------------------------------ the decoupled law
    @abstractmethod
    def gain(self, mu, S, g_dot, *, method="auto"):
        """``(mu_dot, A)`` of the decoupled law ``u_i = mu_dot + A (q_i - mu)`` at (mu, S)."""

    def velocities_from_moments(self, mu, Sigma, dev, g_dot, *, method="auto"):
        """The law's velocities u (N, d) from the robots' moments and deviations (the node's view)."""
        from .._kernels import affine_rows, row_mean

        mu_dot, A = self.gain(mu, self.spread_of(Sigma), g_dot, method=method)
        # the computed deviations average to the rounding of mu, not to 0: centre the law on them
        return affine_rows(dev, A, mu_dot - row_mean(dev) @ A)

    @abstractmethod
    def energy_rate(self, g, g_dot, n_robots):
        """Total robot power ``sum_i |u_i|^2`` of the decoupled law, from (g, g_dot) alone."""

    # ------------------------------------------------------------------ geometry of the group
    @abstractmethod
    def support(self, S, rho, directions):
        """Support function of ``{mu + x : x in E}`` minus ``a^T mu``, for the unit rows ``a`` of
        ``directions`` (m, d): how far the enclosing set of scale rho reaches along each."""

    def outline(self, mu, S, rho, num=180):
        """Points (num, d = 2) on the boundary of the enclosing set of scale rho about (mu, S)."""
        th = np.linspace(0, 2 * np.pi, num)
        circle = np.column_stack([np.cos(th), np.sin(th)])
        return np.asarray(mu)[:2] + circle @ self.enclosing_root(S, rho).T

    @abstractmethod
    def enclosing_root(self, S, rho):
        """A matrix R (2 x 2) with the enclosing set = mu + R (unit disc)."""

    @abstractmethod
    def support_expr(self, P, F0, A_cols):
        """Planner: the unit enclosing set's reach along the columns of A at a knot with map P,
        a CasADi column (rho excluded)."""

    @abstractmethod
    def support_values(self, P, F0, U):
        """Numeric twin of :meth:`support_expr`: the unit set's reach (K, D) along each row of U
        (D, 2) at maps P (K, 2, 2)."""

    def enclosing_set_name(self):
        return "ellipse" if self.dim == 2 else "ellipsoid"

    # ------------------------------------------------------------------ free-space optimum
    @abstractmethod
    def transport_map(self, S0, S1):
        """The SPD matrix T with ``T . S0 = S1`` (the linear map of the Wasserstein geodesic)."""

    @abstractmethod
    def moved_spread_rate(self, S0, M, dM):
        """Time derivative of :meth:`moved_spread` when M moves with velocity dM."""

    @abstractmethod
    def spread_distance2(self, S0, S1):
        """The spread part of W2^2 between two states."""

    @abstractmethod
    def moved_spread(self, S0, M):
        """Spread of the robots after the linear map M: ``M Sigma0 M^T`` or ``M00^2 sigma0``."""

    # ------------------------------------------------------------------ the planner's parametrisation
    @property
    @abstractmethod
    def n_phi(self):
        """Number of planner variables of the affine map Phi at one knot."""

    @abstractmethod
    def phi_matrix(self, p):
        """Phi (d, d) as a CasADi expression of the knot's ``n_phi`` variables ``p``."""

    @abstractmethod
    def phi_vector(self, M):
        """The ``n_phi`` variables of a numeric (d, d) map M (for warm starts)."""

    @abstractmethod
    def phi_values(self, values):
        """Numeric Phi (K + 1, d, d) from the solved variables (K + 1, n_phi)."""

    @abstractmethod
    def step_rows(self, P_a, P_b, det_floor):
        """``(equalities, inequalities)``: the step map ``P_b P_a^{-1}`` is symmetric positive
        definite, which is exactly a motion the decoupled law makes."""

    @abstractmethod
    def spread_rows(self, P, F0, S_target):
        """``(expression, value)``: the spread at a knot with map P equals ``S_target``."""

    @abstractmethod
    def floor_rows(self, P, F0, lam_floor):
        """Rows >= 0 keeping ``lambda_min(Sigma) >= lam_floor`` (non-degeneracy) at a knot with map
        P (up to IPOPT's tolerance where :attr:`floor_inexact`: then checked after each solve)."""

    @abstractmethod
    def floor_margins(self, Phi, Sigma0, floor):
        """How far each knot's map (Phi (K + 1, d, d)) keeps above ``floor``: the exact quantity
        :meth:`floor_rows` holds (>= 0 where it holds)."""

    def check_planar(self, what="planning"):
        if self.dim != 2:
            raise InputError(f"{what} is planar: the abstraction must have d = 2; got {self!r}")
