"""Group abstractions phi: Q -> G and their public functions (paper sec. 3.1, 4).

:class:`Covariance` and :class:`Variance` own the mathematics; the functions here are the
public boundary, where an abstraction may still be given by name (``"covariance"``,
``"variance"``): :func:`as_abstraction` turns the name into an object once, and nothing below
compares names again.
"""

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_positions, check_choice
from ..errors import InputError
from .base import COINCIDENCE_TOLERANCE, DEGENERACY_TOLERANCE, Abstraction, GroupState, moments
from .covariance import LAW_METHODS, Covariance, lyapunov_gain, paper_gain_2d
from .variance import Variance

__all__ = [
    "Abstraction",
    "Covariance",
    "Variance",
    "GroupState",
    "as_abstraction",
    "group_state",
    "jacobian",
    "vector_size",
    "pack",
    "unpack",
    "mahalanobis",
    "containment_rho",
    "containment_margin",
    "moments",
    "paper_gain_2d",
    "lyapunov_gain",
    "BOUND_MODES",
    "LAW_METHODS",
    "DEGENERACY_TOLERANCE",
    "COINCIDENCE_TOLERANCE",
]

#: Containment bounds of docs/design.md sec. 5, as a scale rho of the enclosing set.
BOUND_MODES = ("paper", "worst_case", "invariant")

_BY_NAME = {"covariance": Covariance, "variance": Variance}


def as_abstraction(abstraction: "Abstraction | str", d: int | None = None) -> Abstraction:
    """An :class:`Abstraction` from an instance or a name.

    Parameters
    ----------
    abstraction : Abstraction or {"covariance", "variance"}
    d : int, optional
        Spatial dimension; required with a name, checked against an instance.
    """
    if isinstance(abstraction, Abstraction):
        if d is not None and abstraction.dim != d:
            raise InputError(f"abstraction {abstraction!r} is for d = {abstraction.dim}; the robots have d = {d}")
        return abstraction
    check_choice(abstraction, tuple(_BY_NAME), "abstraction")
    return _BY_NAME[abstraction](2 if d is None else d)


def group_state(q: ArrayLike, abstraction: "Abstraction | str" = "covariance", *, check: bool = True) -> GroupState:
    """Group state g = phi(q): mean and covariance of the robot positions.

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions, d = 2 or 3, N >= d + 1, finite, real.
    abstraction : Abstraction or {"covariance", "variance"}
        Group vector returned by :attr:`GroupState.vector`: ``[mu, Sigma upper triangle]``
        (eq. 8) or ``[mu, sigma]`` (eq. 33).
    check : bool, keyword-only
        Raise :class:`~groupplan.DegenerateConfigurationError` where phi is not a submersion
        (collinear or coincident robots for the covariance abstraction, coincident robots for the
        variance abstraction; coincidence is relative to the robots' distance from the origin).

    Returns
    -------
    GroupState
    """
    q = as_positions(q)
    return as_abstraction(abstraction, q.shape[1]).group_state(q, check=check)


def jacobian(q: ArrayLike, abstraction: "Abstraction | str" = "covariance") -> np.ndarray:
    """Tangent map dphi(q), eq. (12) and its d = 3 analogue, (n, N*d).

    Rows in group-vector order; columns ``x1, y1[, z1], x2, y2, ...``.
    """
    q = as_positions(q)
    return as_abstraction(abstraction, q.shape[1]).jacobian(q)


def vector_size(d: int, abstraction: "Abstraction | str") -> int:
    """Length n of the group vector: d + d(d+1)/2 (covariance) or d + 1 (variance)."""
    return as_abstraction(abstraction, d).size


def pack(mu: ArrayLike, Sigma: ArrayLike, abstraction: "Abstraction | str") -> np.ndarray:
    """Group vector ``g`` from ``mu`` (d,) and a symmetric ``Sigma`` (d, d) in the package's row
    order (a state, or a rate ``(mu_dot, Sigma_dot)``: definiteness is :func:`unpack`'s check)."""
    from .._validate import as_array
    from .covariance import _symmetric

    mu = as_array(mu, (None,), "mu")
    return as_abstraction(abstraction, mu.size).pack(mu, _symmetric(Sigma, "Sigma", mu.size))


def unpack(g: ArrayLike, d: int, abstraction: "Abstraction | str") -> tuple:
    """Split a group vector (a point of G: a positive definite spread) into ``(mu, S)``: S is
    Sigma (d, d) or sigma (a float)."""
    ab = as_abstraction(abstraction, d)
    return ab.unpack(ab.check_state(g, "g"))


def mahalanobis(q: ArrayLike, mu: ArrayLike, Sigma: ArrayLike) -> np.ndarray:
    """Squared normalised distances ``m_i = d_i^T Sigma^{-1} d_i``, (N,), for a mean mu (d,) and a
    symmetric positive definite Sigma (d, d)."""
    from .._validate import as_array
    from .covariance import _symmetric

    q = as_positions(q)
    d = q.shape[1]
    return Covariance(d).normalised_spread(q, as_array(mu, (d,), "mu"), _symmetric(Sigma, "Sigma", d, definite=True))


def containment_rho(q: ArrayLike, abstraction: "Abstraction | str" = "covariance", mode: str = "invariant") -> float:
    """Scale rho of the ellipse or circle that holds every robot (docs/design.md sec. 5).

    Every robot lies in ``{mu + d : d^T Sigma^{-1} d <= rho}`` (covariance abstraction) or in the
    circle of radius ``sqrt(rho sigma)`` about mu (variance abstraction).

    Parameters
    ----------
    q : (N, d) array_like
        Robot positions (for ``"invariant"``, the initial configuration).
    abstraction : Abstraction or {"covariance", "variance"}
    mode : {"paper", "worst_case", "invariant"}
        ``"paper"``: rho = N, the bound ``|d_i| <= sqrt(N sigma)`` of sec. 4 (loose).
        ``"worst_case"``: rho = N - 1, tight for any configuration (Samuelson's inequality).
        ``"invariant"``: rho* = the largest normalised spread of ``q``; the decoupled law moves
        the robots by an affine map, so the bound then holds for all t exactly.

    Returns
    -------
    float
    """
    check_choice(mode, BOUND_MODES, "mode")
    q = as_positions(q)
    ab = as_abstraction(abstraction, q.shape[1])
    n = q.shape[0]
    if mode == "paper":
        return float(n)
    if mode == "worst_case":
        return float(n - 1)
    mu, Sigma, _ = ab.moments(q)
    ab.check_nondegenerate(mu, Sigma)
    return float(ab.normalised_spread(q, mu, Sigma).max())


def containment_margin(q: ArrayLike, rho: float, abstraction: "Abstraction | str" = "covariance") -> float:
    """Relative margin ``1 - sqrt(max_i m_i / rho)`` of the worst robot inside the set.

    Positive when every robot is strictly inside the ellipse (circle) of scale ``rho`` about the
    group's own (mu, Sigma); for the variance abstraction it is the fraction of the radius
    ``sqrt(rho sigma)`` left between the outermost robot and the circle.
    """
    q = as_positions(q)
    ab = as_abstraction(abstraction, q.shape[1])
    if not (isinstance(rho, (int, float, np.floating, np.integer)) and rho > 0 and np.isfinite(rho)):
        raise InputError(f"rho must be a positive number; got {rho!r}")
    mu, Sigma, _ = ab.moments(q)
    ab.check_nondegenerate(mu, Sigma)
    return float(1.0 - np.sqrt(ab.normalised_spread(q, mu, Sigma).max() / rho))
