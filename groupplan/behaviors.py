"""Group behaviours: vector fields on G (paper sec. 3.3, eq. 20-27; docs/design.md sec. 7).

A *behaviour* maps ``(t, g)`` to the commanded group velocity ``g_dot``; the robots realise it
with the decoupled law (:mod:`groupplan.control`). A *reference* is a trajectory on G: anything
with ``ref(t) -> g_d(t)``, ``ref.rate(t) -> g_dot_d(t)`` and an ``abstraction`` attribute.
:class:`FunctionReference` wraps two callables, :class:`PiecewiseConstantField` is the paper's
hand-made field of sec. 4.1; a planned :class:`~groupplan.Plan` and a :class:`~groupplan.Geodesic`
are references too.
"""

import numpy as np

from ._validate import MAX_GAIN, as_vector
from .abstraction import as_abstraction
from .errors import InputError

__all__ = ["Gains", "Stabilize", "Track", "FunctionReference", "PiecewiseConstantField"]


def _floats(value, name, expected):
    """``value`` as a float array, or an InputError naming it (a string or an object numpy cannot
    read as numbers raised numpy's own ValueError or TypeError)."""
    if isinstance(value, (str, bytes)):
        raise InputError(f"{name} must be {expected}; got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be {expected}; got {str(value)[:80]}") from exc


class Gains:
    """Feedback gains of eq. (20)-(27): ``K = blockdiag(K_mu, diag(k_sigma))``.

    Parameters
    ----------
    K_mu : float or (d, d) array_like
        Symmetric positive definite gain on the mean (a float k means k I).
    k_sigma : float or (n - d,) array_like
        Positive gain(s) on the covariance entries (``k_sigma1..3`` of eq. 21-23) or on sigma.
    d : int, keyword-only
    abstraction : Abstraction or {"covariance", "variance"}, keyword-only
    """

    def __init__(self, K_mu, k_sigma, *, d=2, abstraction="covariance"):
        ab = as_abstraction(abstraction, d)
        K = _floats(K_mu, "K_mu", f"a finite positive number or a finite ({d}, {d}) matrix")
        if K.ndim == 0:
            K = float(K) * np.eye(d)
        if K.shape != (d, d) or not np.isfinite(K).all():
            raise InputError(f"K_mu must be a finite positive number or a finite ({d}, {d}) matrix; got "
                             f"{np.asarray(K_mu).tolist()}")
        if not np.allclose(K, K.T, rtol=0, atol=1e-12 * max(1.0, np.abs(K).max())):
            raise InputError(f"K_mu must be symmetric; got {K.tolist()}")
        lam = np.linalg.eigvalsh(K)
        if not lam[0] > 0:
            raise InputError(f"K_mu must be positive definite; got eigenvalues {lam.tolist()}")
        if lam[-1] > MAX_GAIN:
            raise InputError(f"K_mu must have magnitude <= {MAX_GAIN:g} (as a mission file's gains); got "
                             f"eigenvalues up to {lam[-1]:g}")
        m = ab.size - d
        ks = _floats(k_sigma, "k_sigma", f"a positive number <= {MAX_GAIN:g} or {m} of them")
        ks = np.full(m, float(ks)) if ks.ndim == 0 else ks
        if ks.shape != (m,) or not (np.isfinite(ks).all() and (ks > 0).all() and (ks <= MAX_GAIN).all()):
            raise InputError(f"k_sigma must be a positive number <= {MAX_GAIN:g} or {m} of them; got "
                             f"{np.asarray(k_sigma).tolist()}")
        self.K_mu, self.k_sigma, self.abstraction = K, ks, ab
        self.matrix = np.zeros((ab.size, ab.size))
        self.matrix[:d, :d] = K
        self.matrix[d:, d:] = np.diag(ks)

    @property
    def dim(self):
        return self.abstraction.dim

    def __repr__(self):
        return f"Gains(K_mu={self.K_mu.tolist()}, k_sigma={self.k_sigma.tolist()}, abstraction={self.abstraction!r})"


def as_gains(gains, abstraction):
    """A :class:`Gains` for ``abstraction`` from Gains, a dict ``{K_mu, k_sigma}``, or None."""
    if gains is None:
        return None
    if isinstance(gains, Gains):
        if gains.abstraction != abstraction:
            raise InputError(f"gains are for {gains.abstraction!r}; expected {abstraction!r}")
        return gains
    if isinstance(gains, dict):
        unknown = set(gains) - {"K_mu", "k_sigma"}
        if unknown:
            raise InputError(f"gains: unknown keys {sorted(unknown)}; expected 'K_mu' and 'k_sigma'")
        return Gains(gains.get("K_mu", 1.0), gains.get("k_sigma", 1.0), d=abstraction.dim, abstraction=abstraction)
    raise InputError(f"gains must be a Gains, a dict with K_mu and k_sigma, or None; got {type(gains).__name__}")


class Stabilize:
    """Stabilisation to a point of G, eq. (20)-(23): ``g_dot = K (g_target - g)``.

    Globally asymptotically stable (Proposition 3), with the Lyapunov function
    ``V = |g_target - g|^2 / 2`` of eq. (31) non-increasing.
    """

    def __init__(self, g_target, gains, *, d=2, abstraction="covariance"):
        self.abstraction = as_abstraction(abstraction, d)
        self.g_target = self.abstraction.check_state(g_target, "g_target")
        self.gains = as_gains(gains, self.abstraction)
        if self.gains is None:
            raise InputError("Stabilize needs gains (K_mu symmetric positive definite, k_sigma > 0)")

    @property
    def dim(self):
        return self.abstraction.dim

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
        if not (callable(reference) and callable(getattr(reference, "rate", None))
                and hasattr(reference, "abstraction")):
            raise InputError("reference must be callable as ref(t) -> g_d and have rate(t) and an abstraction "
                             f"(see groupplan.FunctionReference); got {type(reference).__name__}")
        self.reference = reference
        self.abstraction = as_abstraction(reference.abstraction, getattr(reference, "dim", None))
        self.gains = as_gains(gains, self.abstraction)

    @property
    def dim(self):
        return self.abstraction.dim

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

    def __init__(self, g_d, g_dot_d, *, d=2, abstraction="covariance"):
        self.abstraction = as_abstraction(abstraction, d)
        if not (callable(g_d) and callable(g_dot_d)):
            raise InputError("g_d and g_dot_d must be callables of t")
        self._g, self._g_dot = g_d, g_dot_d

    @property
    def dim(self):
        return self.abstraction.dim

    def __call__(self, t):
        return as_vector(self._g(t), self.abstraction.size, "g_d(t)")

    def rate(self, t):
        return as_vector(self._g_dot(t), self.abstraction.size, "g_dot_d(t)")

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
        Valid points of G (for the covariance abstraction Sigma stays SPD in between since it is a
        convex combination).
    d : int, keyword-only
    abstraction : Abstraction or {"covariance", "variance"}, keyword-only
    """

    def __init__(self, times, states, *, d=2, abstraction="covariance"):
        self.abstraction = ab = as_abstraction(abstraction, d)
        times = np.asarray(times, dtype=float)
        states = np.asarray(states, dtype=float)
        if times.ndim != 1 or times.size < 2 or not np.all(np.diff(times) > 0) or not np.isfinite(times).all():
            raise InputError(f"times must be a finite increasing sequence of >= 2 values; got {times.tolist()}")
        if states.shape != (times.size, ab.size):
            raise InputError(f"states must have shape ({times.size}, {ab.size}); got {states.shape}")
        for k, s in enumerate(states):
            ab.check_state(s, f"states[{k}]")
        self.times, self.states = times, states
        self.rates = np.diff(states, axis=0) / np.diff(times)[:, None]

    @property
    def dim(self):
        return self.abstraction.dim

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
