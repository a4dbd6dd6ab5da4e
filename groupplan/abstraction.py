"""The group abstraction phi: Q -> G and its tangent map (paper sec. 3.1, 4).

Conventions, fixed here for the whole package (DESIGN.md sec. 1):

* positions ``q`` are an ``(N, d)`` array, one robot per row, d = 2 or 3;
* ``mu = mean(q)``, ``Sigma = (1/N) sum (q_i - mu)(q_i - mu)^T`` (eq. 6-7), ``sigma = trace(Sigma)``
  (eq. 33), ``d_i = q_i - mu``;
* the group vector ``g`` is ``[mu, upper triangle of Sigma row by row]`` for the
  ``"covariance"`` abstraction (``[mu_x, mu_y, s1, s2, s3]`` in the plane, eq. 8) and
  ``[mu, sigma]`` for the ``"variance"`` abstraction.
"""

import math
from dataclasses import dataclass

import numpy as np

from ._validate import as_positions, as_vector, check_abstraction, check_choice
from .errors import DegenerateConfigurationError, InputError

__all__ = [
    "GroupState",
    "group_state",
    "jacobian",
    "vector_size",
    "pack",
    "unpack",
    "mahalanobis",
    "normalised_spread",
    "check_nondegenerate",
    "containment_rho",
    "containment_margin",
    "BOUND_MODES",
    "DEGENERACY_TOLERANCE",
]

#: Names of the containment bounds of DESIGN.md sec. 5.
BOUND_MODES = ("paper", "worst_case", "invariant")

#: Configurations with ``lambda_min(Sigma)/trace(Sigma)`` (covariance abstraction) or
#: ``sigma/(sigma + |mu|^2)`` (variance abstraction) below this are degenerate. Far below
#: anything a real formation has, far above rounding noise of the moments.
DEGENERACY_TOLERANCE = 1e-10


def vector_size(d, abstraction):
    """Length n of the group vector: d + d(d+1)/2 (covariance) or d + 1 (variance)."""
    check_abstraction(abstraction)
    return d + (d * (d + 1) // 2 if abstraction == "covariance" else 1)


_TRIU = {d: np.triu_indices(d) for d in (1, 2, 3)}


def _triu(d):
    return _TRIU[d] if d in _TRIU else np.triu_indices(d)


def pack(mu, Sigma, abstraction):
    """Group vector ``g`` from ``mu`` (d,) and ``Sigma`` (d, d) in the package's row order."""
    check_abstraction(abstraction)
    mu = np.asarray(mu, dtype=float)
    Sigma = np.asarray(Sigma, dtype=float)
    if abstraction == "variance":
        return np.concatenate([mu, [np.trace(Sigma)]])
    return np.concatenate([mu, Sigma[_triu(mu.size)]])


def unpack(g, d, abstraction):
    """Split a group vector into ``(mu, S)``.

    ``S`` is the (d, d) matrix Sigma for the covariance abstraction and the scalar
    sigma for the variance abstraction.
    """
    check_abstraction(abstraction)
    g = as_vector(g, vector_size(d, abstraction), "g")
    mu = g[:d]
    if abstraction == "variance":
        return mu, float(g[d])
    Sigma = np.zeros((d, d))
    Sigma[_triu(d)] = g[d:]
    Sigma = Sigma + np.triu(Sigma, 1).T
    return mu, Sigma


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
    abstraction : {"covariance", "variance"}
        Which group vector :attr:`vector` returns.
    """

    mu: np.ndarray
    Sigma: np.ndarray
    n_robots: int
    abstraction: str

    @property
    def dim(self):
        """Spatial dimension d."""
        return self.mu.size

    @property
    def sigma(self):
        """Variance ``trace(Sigma)``, eq. (33)."""
        return float(np.trace(self.Sigma))

    @property
    def vector(self):
        """Group vector g, (n,) in the package's row order."""
        return pack(self.mu, self.Sigma, self.abstraction)

    def __repr__(self):
        return (
            f"GroupState(abstraction={self.abstraction!r}, n_robots={self.n_robots}, "
            f"mu={np.array2string(self.mu, precision=4)}, "
            f"Sigma={np.array2string(self.Sigma, precision=4).replace(chr(10), '')})"
        )


def _moments(q):
    """``(mu, Sigma, q - mu)`` by two passes (stable for clouds far from the origin).

    numpy's axis-0 reductions and broadcasts over a trailing axis of length 2 are slow (strided
    inner loops); for d = 2 the rows are viewed as complex numbers, which makes the sum and the
    subtraction contiguous and several times faster at large N. Same arithmetic, same result.
    """
    n, d = q.shape
    if d == 2 and q.flags.c_contiguous:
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


def check_nondegenerate(mu, Sigma, abstraction, name="q"):
    """Raise DegenerateConfigurationError if phi is not a submersion at (mu, Sigma)."""
    if abstraction == "covariance" and Sigma.shape == (2, 2):
        (s1, s2), (_, s3) = Sigma.tolist()
        sigma = s1 + s3
    else:
        sigma = float(np.trace(Sigma))
    if abstraction == "covariance":
        if Sigma.shape == (2, 2):  # closed-form eigenvalue, no LAPACK call
            det = s1 * s3 - s2 * s2
            lam_min = det / (0.5 * sigma + math.hypot(0.5 * (s1 - s3), s2)) if det > 0 else 0.0
        else:
            lam_min = float(np.linalg.eigvalsh(Sigma)[0])
        ratio = lam_min / sigma if sigma > 0 else 0.0
        if not ratio > DEGENERACY_TOLERANCE:
            raise DegenerateConfigurationError(
                f"{name} is degenerate for the covariance abstraction (robots collinear or "
                f"coincident): lambda_min(Sigma)/trace(Sigma) = {ratio:.3g}, expected > "
                f"{DEGENERACY_TOLERANCE:g}"
            )
    else:
        scale = sigma + float(mu @ mu)
        ratio = sigma / scale if scale > 0 else 0.0
        if not ratio > DEGENERACY_TOLERANCE:
            raise DegenerateConfigurationError(
                f"{name} is degenerate for the variance abstraction (robots coincident): "
                f"sigma/(sigma + |mu|^2) = {ratio:.3g}, expected > {DEGENERACY_TOLERANCE:g}"
            )


def group_state(q, abstraction="covariance", *, check=True):
    """Group state g = phi(q): mean and covariance of the robot positions.

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions, d = 2 or 3, N >= d + 1, finite.
    abstraction : {"covariance", "variance"}
        Group vector returned by :attr:`GroupState.vector`: ``[mu, Sigma upper triangle]``
        (eq. 8) or ``[mu, sigma]`` (eq. 33).
    check : bool, keyword-only
        Raise :class:`DegenerateConfigurationError` on a configuration where phi is not a
        submersion (collinear or coincident robots for the covariance abstraction,
        coincident robots for the variance abstraction).

    Returns
    -------
    GroupState
    """
    check_abstraction(abstraction)
    q = as_positions(q)
    mu, Sigma, _ = _moments(q)
    if check:
        check_nondegenerate(mu, Sigma, abstraction)
    return GroupState(mu=mu, Sigma=Sigma, n_robots=q.shape[0], abstraction=abstraction)


def jacobian(q, abstraction="covariance"):
    """Tangent map dphi(q) of the group abstraction, eq. (12) and its d = 3 analogue.

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions.
    abstraction : {"covariance", "variance"}

    Returns
    -------
    (n, N*d) ndarray
        Rows in group-vector order; columns ``x1, y1[, z1], x2, y2, ...``.
    """
    check_abstraction(abstraction)
    q = as_positions(q)
    n_rob, d = q.shape
    _, _, dev = _moments(q)
    J = np.zeros((vector_size(d, abstraction), n_rob, d))
    for a in range(d):
        J[a, :, a] = 1.0
    if abstraction == "variance":
        J[d] = 2.0 * dev
    else:
        for row, (j, k) in enumerate(zip(*_triu(d)), start=d):
            # d Sigma_jk / d q_i^a = (delta_aj d_i^k + delta_ak d_i^j) / N (the mean terms sum to 0)
            J[row, :, j] += dev[:, k]
            J[row, :, k] += dev[:, j]
    return J.reshape(J.shape[0], n_rob * d) / n_rob


def mahalanobis(q, mu, Sigma):
    """Squared normalised distances ``m_i = d_i^T Sigma^{-1} d_i``, (N,)."""
    dev = np.asarray(q, dtype=float) - mu
    L = np.linalg.cholesky(Sigma)
    z = np.linalg.solve(L, dev.T)
    return np.einsum("ij,ij->j", z, z)


def normalised_spread(q, mu, Sigma, abstraction):
    """The per-robot quantity whose maximum the containment bounds limit, (N,).

    Covariance: ``m_i = d_i^T Sigma^{-1} d_i`` (ellipse); variance: ``|d_i|^2 / sigma`` (circle),
    with ``d_i = q_i - mu``.
    """
    if abstraction == "covariance":
        return mahalanobis(q, mu, Sigma)
    dev = np.asarray(q, dtype=float) - mu
    return np.einsum("ij,ij->i", dev, dev) / np.trace(Sigma)


def _normalised_spread(q, abstraction):
    mu, Sigma, _ = _moments(q)
    return normalised_spread(q, mu, Sigma, abstraction)


def containment_rho(q, abstraction="variance", mode="invariant"):
    """Scale rho of the circle or ellipse that holds every robot (DESIGN.md sec. 5).

    Every robot lies in ``{mu + d : d^T Sigma^{-1} d <= rho}`` (covariance abstraction) or in
    the circle of radius ``sqrt(rho sigma)`` about mu (variance abstraction).

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions (for ``"invariant"``, the initial configuration).
    abstraction : {"covariance", "variance"}
    mode : {"paper", "worst_case", "invariant"}
        ``"paper"``: rho = N, the bound ``|d_i| <= sqrt(N sigma)`` of sec. 4 (loose).
        ``"worst_case"``: rho = N - 1, tight for any configuration (Samuelson's inequality).
        ``"invariant"``: rho* = max_i of the normalised spread of ``q``; the decoupled law moves
        the robots by an affine map, so the bound holds for all t exactly (DESIGN.md sec. 5).

    Returns
    -------
    float
    """
    check_abstraction(abstraction)
    check_choice(mode, BOUND_MODES, "mode")
    q = as_positions(q)
    n = q.shape[0]
    if mode == "paper":
        return float(n)
    if mode == "worst_case":
        return float(n - 1)
    mu, Sigma, _ = _moments(q)
    check_nondegenerate(mu, Sigma, abstraction)
    return float(_normalised_spread(q, abstraction).max())


def containment_margin(q, rho, abstraction="variance"):
    """Relative margin ``1 - sqrt(max_i m_i / rho)`` of the worst robot inside the set.

    Positive when every robot is strictly inside the circle/ellipse of scale ``rho`` about the
    group's own (mu, Sigma); for the variance abstraction it is the fraction of the radius
    ``sqrt(rho sigma)`` left between the outermost robot and the circle.
    """
    check_abstraction(abstraction)
    q = as_positions(q)
    if not rho > 0:
        raise InputError(f"rho must be positive; got {rho!r}")
    mu, Sigma, _ = _moments(q)
    check_nondegenerate(mu, Sigma, abstraction)
    return float(1.0 - np.sqrt(normalised_spread(q, mu, Sigma, abstraction).max() / rho))
