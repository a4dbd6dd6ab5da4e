"""Group behaviours: vector fields on G (paper sec. 3.3, eq. 20-27; DESIGN.md sec. 7).

A *behaviour* maps ``(t, g)`` to the commanded group velocity ``g_dot``; the robots realise it
with the decoupled law (:mod:`groupplan.control`). A *reference* is a trajectory on G: anything
with ``ref(t) -> g_d(t)`` and ``ref.rate(t) -> g_dot_d(t)`` (and the attributes ``abstraction``
and ``dim``). :class:`FunctionReference` wraps two callables, :class:`PiecewiseConstantField` is
the paper's hand-made field of sec. 4.1, and a planned :class:`~groupplan.planner.Plan` is one too.
"""

import numpy as np

from ._validate import as_vector, check_abstraction, check_space
from .abstraction import unpack, vector_size
from .errors import InputError

__all__ = [
    "Gains",
    "Stabilize",
    "Track",
    "FunctionReference",
    "PiecewiseConstantField",
    "check_group_vector",
]


def check_group_vector(g, d, abstraction, name="g"):
    """A valid point of G: finite, and Sigma positive definite (or sigma > 0)."""
    g = as_vector(g, vector_size(d, abstraction), name)
    _, S = unpack(g, d, abstraction)
    if abstraction == "variance":
        if not S > 0:
            raise InputError(f"{name}: sigma must be positive; got {S!r}")
    else:
        lam = np.linalg.eigvalsh(S)
        if not lam[0] > 0:
            raise InputError(
                f"{name}: Sigma must be positive definite; got eigenvalues {np.round(lam, 12).tolist()}"
            )
    return g


class Gains:
    """Feedback gains of eq. (20)-(27): ``K = blockdiag(K_mu, diag(k_sigma))``.

    Parameters
    ----------
    K_mu : float or (d, d) array_like
        Symmetric positive definite gain on the mean (a float k means k I).
    k_sigma : float or (n - d,) array_like
        Positive gain(s) on the covariance entries (``k_sigma1..3`` of eq. 21-23) or on sigma.
    d : int
    abstraction : {"covariance", "variance"}
    """

    def __init__(self, K_mu, k_sigma, *, d, abstraction):
        check_space(d, abstraction)
        K = np.asarray(K_mu, dtype=float)
        if K.ndim == 0:
            K = float(K) * np.eye(d)
        if K.shape != (d, d) or not np.isfinite(K).all():
            raise InputError(f"K_mu must be a positive number or a finite ({d}, {d}) matrix; got shape {K.shape}")
        if not np.allclose(K, K.T, rtol=0, atol=1e-12 * max(1.0, np.abs(K).max())):
            raise InputError(f"K_mu must be symmetric; got {K.tolist()}")
        lam = np.linalg.eigvalsh(K)
        if not lam[0] > 0:
            raise InputError(f"K_mu must be positive definite; got eigenvalues {lam.tolist()}")
        m = vector_size(d, abstraction) - d
        ks = np.asarray(k_sigma, dtype=float)
        ks = np.full(m, float(ks)) if ks.ndim == 0 else ks
        if ks.shape != (m,) or not (np.isfinite(ks).all() and (ks > 0).all()):
            raise InputError(f"k_sigma must be a positive number or {m} positive numbers; got {np.asarray(k_sigma).tolist()}")
        self.K_mu, self.k_sigma, self.dim, self.abstraction = K, ks, d, abstraction
        self.matrix = np.zeros((d + m, d + m))
        self.matrix[:d, :d] = K
        self.matrix[d:, d:] = np.diag(ks)

    def __repr__(self):
        return f"Gains(K_mu={self.K_mu.tolist()}, k_sigma={self.k_sigma.tolist()})"


def _gains(gains, d, abstraction):
    if gains is None or isinstance(gains, Gains):
        if gains is not None and (gains.dim, gains.abstraction) != (d, abstraction):
            raise InputError(
                f"gains are for d = {gains.dim}, {gains.abstraction!r}; expected d = {d}, {abstraction!r}"
            )
        return gains
    if isinstance(gains, dict):
        unknown = set(gains) - {"K_mu", "k_sigma"}
        if unknown:
            raise InputError(f"gains: unknown keys {sorted(unknown)}; expected 'K_mu' and 'k_sigma'")
        return Gains(gains.get("K_mu", 1.0), gains.get("k_sigma", 1.0), d=d, abstraction=abstraction)
    raise InputError(f"gains must be a Gains, a dict with K_mu and k_sigma, or None; got {type(gains).__name__}")


class Stabilize:
    """Stabilisation to a point of G, eq. (20)-(23): ``g_dot = K (g_target - g)``.

    Globally asymptotically stable (Proposition 3), with the Lyapunov function
    ``V = |g_target - g|^2 / 2`` of eq. (31) non-increasing.
    """

    def __init__(self, g_target, gains, *, d, abstraction):
        check_abstraction(abstraction)
        self.dim, self.abstraction = d, abstraction
        self.g_target = check_group_vector(g_target, d, abstraction, "g_target")
        self.gains = _gains(gains, d, abstraction)
        if self.gains is None:
            raise InputError("Stabilize needs gains (K_mu symmetric positive definite, k_sigma > 0)")

    def __call__(self, t, g):
        return self.gains.matrix @ (self.g_target - g)

    def lyapunov(self, g):
        """V of eq. (31), for one g (n,) or many (..., n)."""
        e = np.asarray(g) - self.g_target
        return 0.5 * np.sum(e * e, axis=-1)


class Track:
    """Tracking of a reference, eq. (24)-(27): ``g_dot = K (g_d(t) - g) + g_dot_d(t)``.

    ``gains=None`` gives pure feed-forward ``g_dot = g_dot_d(t)``, as in the paper's example.
    """

    def __init__(self, reference, gains=None):
        for attr in ("rate", "abstraction", "dim"):
            if not hasattr(reference, attr) or not callable(reference):
                raise InputError(
                    "reference must be callable as ref(t) -> g_d and have rate(t), abstraction and dim "
                    f"(see groupplan.FunctionReference); got {type(reference).__name__}"
                )
        self.reference = reference
        self.dim, self.abstraction = reference.dim, reference.abstraction
        self.gains = _gains(gains, self.dim, self.abstraction)

    def __call__(self, t, g):
        g_dot = np.asarray(self.reference.rate(t), dtype=float)
        if self.gains is None:
            return g_dot
        return self.gains.matrix @ (np.asarray(self.reference(t), dtype=float) - g) + g_dot


class FunctionReference:
    """A reference from two callables ``g_d(t)`` and ``g_dot_d(t)``.

    They must be consistent (``g_dot_d`` the derivative of ``g_d``); :meth:`check_consistency`
    measures it by central differences.
    """

    def __init__(self, g_d, g_dot_d, *, d, abstraction):
        check_space(d, abstraction)
        if not (callable(g_d) and callable(g_dot_d)):
            raise InputError("g_d and g_dot_d must be callables of t")
        self._g, self._g_dot = g_d, g_dot_d
        self.dim, self.abstraction = d, abstraction
        self._n = vector_size(d, abstraction)

    def __call__(self, t):
        return as_vector(self._g(t), self._n, "g_d(t)")

    def rate(self, t):
        return as_vector(self._g_dot(t), self._n, "g_dot_d(t)")

    def check_consistency(self, times, h=1e-6):
        """Max over ``times`` of |(g_d(t+h) - g_d(t-h))/2h - g_dot_d(t)|."""
        return max(float(np.abs((self(t + h) - self(t - h)) / (2 * h) - self.rate(t)).max()) for t in times)


class PiecewiseConstantField:
    """Constant group velocity on each interval, as in the paper's example (sec. 4.1).

    ``g(t)`` passes through ``states[k]`` at ``times[k]``; on ``[times[k], times[k+1])`` the rate
    is ``(states[k+1] - states[k]) / (times[k+1] - times[k])``; after the last time g is held.

    Parameters
    ----------
    times : (K + 1,) array_like
        Increasing.
    states : (K + 1, n) array_like
        Valid points of G (for the variance abstraction sigma > 0; for the covariance one SPD,
        and Sigma stays SPD in between since it is a convex combination).
    d : int
    abstraction : {"covariance", "variance"}
    """

    def __init__(self, times, states, *, d, abstraction):
        check_space(d, abstraction)
        times = np.asarray(times, dtype=float)
        states = np.asarray(states, dtype=float)
        n = vector_size(d, abstraction)
        if times.ndim != 1 or times.size < 2 or not np.all(np.diff(times) > 0) or not np.isfinite(times).all():
            raise InputError(f"times must be a finite increasing sequence of >= 2 values; got {times.tolist()}")
        if states.shape != (times.size, n):
            raise InputError(f"states must have shape ({times.size}, {n}); got {states.shape}")
        for k, s in enumerate(states):
            check_group_vector(s, d, abstraction, f"states[{k}]")
        self.times, self.states = times, states
        self.rates = np.diff(states, axis=0) / np.diff(times)[:, None]
        self.dim, self.abstraction = d, abstraction

    def _segment(self, t):
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.rates.shape[0] - 1))

    def __call__(self, t):
        if t >= self.times[-1]:
            return self.states[-1].copy()
        if t <= self.times[0]:
            return self.states[0].copy()
        k = self._segment(t)
        return self.states[k] + (t - self.times[k]) * self.rates[k]

    def rate(self, t):
        if t >= self.times[-1] or t < self.times[0]:
            return np.zeros(self.states.shape[1])
        return self.rates[self._segment(t)].copy()
