"""A planned group trajectory: :class:`Plan`, evaluable at any t, for the group and every robot.

Between knots the plan is linear in (mu, Phi): every robot moves on a straight segment at
constant speed, ``q_i(t) = mu(t) + Phi(t) d_i(0)``, and ``Sigma(t) = Phi(t) Sigma_0 Phi(t)^T``.
"""

import math

import numpy as np

from .._validate import MAX_MAGNITUDE, as_positions, as_whole
from ..abstraction import as_abstraction
from ..errors import InputError, SavedResultError

__all__ = ["Plan", "exact_energy", "PLAN_FORMAT"]

#: Format of a plan saved with :meth:`Plan.to_dict` (plan.json).
PLAN_FORMAT = "groupplan.plan/2"
SUCCESS = ("optimal", "inaccurate")
#: Up to this many robots the closest pair of a plan is computed exactly (a lower bound above).
EXACT_PAIRS_BELOW = 20_000
#: Most times one call evaluates the plan at.
MAX_TIMES = 10_000_000
#: Most robot positions (or velocities) one call returns: 10^8 of them are 1.5 GiB.
MAX_POSITIONS = 100_000_000


def exact_energy(times, mu, Phi, Sigma0, n_robots):
    """Exact robot energy of the piecewise-linear affine motion (robots at constant velocity)."""
    h = np.diff(times)
    dmu = np.diff(mu, axis=0)
    dP = np.diff(Phi, axis=0)
    spread = np.einsum("kij,jl,kil->k", dP, Sigma0, dP)
    return float(n_robots * np.sum((np.sum(dmu**2, axis=1) + spread) / h))


class Plan:
    """A planned group trajectory.

    ``plan(t) -> g_d(t)`` and ``plan.rate(t) -> g_dot_d(t)`` (the exact derivative of the
    piecewise-linear affine map), so a Plan is a reference for :class:`groupplan.Track`. After T
    the plan holds its final state. :meth:`sample` evaluates many times at once;
    :meth:`robot_positions` / :meth:`robot_velocities` give every robot's planned motion.

    Attributes
    ----------
    times : (K + 1,) ndarray
    mu : (K + 1, 2) ndarray
    Phi : (K + 1, 2, 2) ndarray
        Affine map of the robots' deviations at the knots (``Phi_0 = I``).
    Sigma0 : (2, 2) ndarray
    abstraction : Abstraction
    n_robots : int
    energy : float
        Exact total robot energy of the planned motion, ``integral sum_i |u_i|^2 dt``.
    status : str
        ``optimal``, ``inaccurate``, ``infeasible``, ``iteration_limit`` or ``failed``.
    margins : dict
        Smallest slack of every constraint family (length units; > 0 satisfied; equalities as
        minus their largest residual), with where and when.
    cells : (K,) int ndarray
        Corridor cell of each interval.
    bound : str
        The enclosing set the constraints were written on (``"hull"``, ``"invariant"``, ...).
    build_time, solve_time : float
        Seconds to build the program (0 when it was reused) and for IPOPT.
    info : dict
        ``solves`` (IPOPT solves in the last attempt's rounds), ``separation_rounds``,
        ``routes`` (warm-start routes tried among obstacles: 1, or more after an infeasible
        verdict), ``rebuilt`` / ``builds``, ``pair_slots``, ``line_slots``, ``hull_vertices``,
        ``hull_exact``, and ``failure`` (which check failed, where) when there is no plan.
    """

    def __init__(self, *, times, mu, Phi, Sigma0, abstraction, n_robots, energy, status, ipopt_status="",
                 iterations=0, build_time=0.0, solve_time=0.0, margins=None, cells=None, bound="hull", rho=None,
                 objective=math.nan, info=None, q0=None):
        self.times = np.asarray(times, dtype=float)
        self.mu = np.asarray(mu, dtype=float)
        self.Phi = np.asarray(Phi, dtype=float)
        self.Sigma0 = np.asarray(Sigma0, dtype=float)
        self.abstraction = as_abstraction(abstraction, 2)
        self.n_robots = int(n_robots)
        self.energy = float(energy)
        self.status = status
        self.ipopt_status = ipopt_status
        self.iterations = int(iterations)
        self.build_time = float(build_time)
        self.solve_time = float(solve_time)
        self.margins = margins or {}
        self.cells = np.zeros(len(self.times) - 1, int) if cells is None else np.asarray(cells, dtype=int)
        self.bound = bound
        self.rho = rho
        self.objective = float(objective)
        self.info = info or {}
        self._q0 = None if q0 is None else np.asarray(q0, dtype=float)

    # ------------------------------------------------------------------ basics
    @property
    def T(self):
        return float(self.times[-1])

    @property
    def K(self):
        return len(self.times) - 1

    @property
    def dim(self):
        return self.abstraction.dim

    @property
    def success(self):
        return self.status in SUCCESS

    def horizon_offset(self, mission):
        """``(offset, tolerance)``: how far (s) the plan's T is from the mission's fixed T or
        outside its bounds, and what is allowed (1e-9 relative for a fixed T; 1e-6 for a free one,
        whose T at a bound is IPOPT's, within its bound tolerance of 1e-8 relative)."""
        if mission.T is not None:
            return abs(self.T - mission.T), 1e-9 * mission.T
        lo, hi = mission.T_bounds
        return max(lo - self.T, self.T - hi, 0.0), 1e-6 * lo

    def mismatch(self, mission, *, target=False):
        """Why this plan is not a plan of ``mission`` (None if it is one): another number of
        robots or abstraction, another start (the robots' moments), another horizon, a corridor
        cell the mission does not have; with ``target``, a successful plan that does not end at
        the mission's target state (relative 1e-6)."""
        ab = mission.abstraction
        if self.abstraction != ab or self.n_robots != mission.n_robots:
            return (f"plan is for {self.n_robots} robots, {self.abstraction.name!r}; the mission has "
                    f"{mission.n_robots}, {ab.name!r}")
        mu0, Sigma0, _ = ab.moments(mission.q0)
        scale = max(1.0, float(np.abs(mu0).max()), float(np.trace(Sigma0)))
        if not (np.allclose(self.mu[0], mu0, rtol=0, atol=1e-9 * scale) and np.allclose(self.Sigma0, Sigma0, rtol=0, atol=1e-9 * scale)):
            return (f"plan starts at mu = {np.round(self.mu[0], 6).tolist()}, but the mission's robots are at "
                    f"mu = {np.round(mu0, 6).tolist()} (or their covariance differs): the plan was made for another "
                    f"configuration")
        off, tol = self.horizon_offset(mission)
        if off > tol:
            wanted = f"T = {mission.T:g}" if mission.T is not None else f"T in {list(mission.T_bounds)}"
            return (f"plan reaches its target at t = {self.T:g}; the mission's horizon is {wanted}: the plan was made "
                    f"for another horizon")
        cells = np.asarray(self.cells)
        n_cells = len(mission.workspace.free_cells)
        if cells.shape != (self.K,) or (cells.size and not (0 <= cells.min() and cells.max() < n_cells)):
            return (f"plan's cells must give one of the mission's {n_cells} corridor cells for each of its {self.K} "
                    f"intervals; got {cells.tolist()[:12]}")
        tgt = mission.target
        if target and self.success and tgt.has_state:
            end = ab.pack_spread(self.mu[-1], ab.spread_of(self.Phi[-1] @ self.Sigma0 @ self.Phi[-1].T))
            want = tgt.vector(ab)
            if np.linalg.norm(end - want) > 1e-6 * max(1.0, float(np.linalg.norm(want))):
                return (f"plan ends at g = {np.round(end, 6).tolist()}, not at the mission's target "
                        f"{np.round(want, 6).tolist()}")
        return None

    @property
    def knot_spacing(self):
        """Smallest time between knots."""
        return float(np.min(np.diff(self.times)))

    def __repr__(self):
        return (f"Plan({self.status}, {self.abstraction.name}, N={self.n_robots}, K={self.K}, T={self.T:g}, "
                f"energy={self.energy:.6g}, bound={self.bound!r}, solve={self.solve_time:.3g} s)")

    # ------------------------------------------------------------------ evaluation
    def _times(self, times, name="times"):
        """``times`` as a 1-D float array of at most :data:`MAX_TIMES` finite numbers."""
        try:
            t = np.asarray(times, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be numbers (seconds); got {type(times).__name__}") from None
        if t.ndim > 1 or t.size > MAX_TIMES:
            raise InputError(f"{name} must be one time or a 1-D sequence of at most {MAX_TIMES:,}; got shape "
                             f"{t.shape}")
        if not np.all(np.isfinite(t)):
            raise InputError(f"{name} must be finite; got {t.ravel()[~np.isfinite(t.ravel())][:3].tolist()}")
        return t

    def _one_time(self, t):
        if np.ndim(t) != 0:
            raise InputError(f"t must be one time (s); got shape {np.shape(t)}: use sample(times) for many")
        return self._times(t, "t")

    def _locate(self, t):
        """Interval index j, fraction s and length h for times t (array); a time before 0 or after T
        is the plan's start or end (the robots hold there)."""
        t = np.clip(self._times(t), 0.0, self.T)
        # a t within rounding of a knot belongs to the interval that starts there
        tol = 1e-9 * self.knot_spacing
        j = np.clip(np.searchsorted(self.times, t + tol, side="right") - 1, 0, self.K - 1)
        h = self.times[j + 1] - self.times[j]
        return j, (t - self.times[j]) / h, h

    def affine_many(self, times):
        """``(mu (M, 2), Phi (M, 2, 2))`` at many times: robots at ``mu + Phi d_i(0)``."""
        j, s, _ = self._locate(times)
        s = np.atleast_1d(s)
        j = np.atleast_1d(j)
        mu = (1 - s)[:, None] * self.mu[j] + s[:, None] * self.mu[j + 1]
        Phi = (1 - s)[:, None, None] * self.Phi[j] + s[:, None, None] * self.Phi[j + 1]
        return mu, Phi

    def affine(self, t):
        """``(mu(t), Phi(t))``: robots at ``mu(t) + Phi(t) d_i(0)``."""
        mu, Phi = self.affine_many([float(self._one_time(t))])
        return mu[0], Phi[0]

    def sample(self, times):
        """Group states at many times, (M, n): vectorised, ``plan.sample(t)[k] == plan(t[k])``."""
        mu, Phi = self.affine_many(times)
        return self.abstraction.pack_many(mu, Phi @ self.Sigma0 @ np.swapaxes(Phi, 1, 2))

    def sample_rates(self, times):
        """Group velocities at many times, (M, n) (zero outside [0, T))."""
        t = np.atleast_1d(self._times(times))
        j, s, h = self._locate(t)
        Phi = (1 - s)[:, None, None] * self.Phi[j] + s[:, None, None] * self.Phi[j + 1]
        dmu = (self.mu[j + 1] - self.mu[j]) / h[:, None]
        dP = (self.Phi[j + 1] - self.Phi[j]) / h[:, None, None]
        S0 = self.Sigma0
        dS = dP @ S0 @ np.swapaxes(Phi, 1, 2) + Phi @ S0 @ np.swapaxes(dP, 1, 2)
        out = self.abstraction.pack_many(dmu, dS)
        out[(t >= self.T) | (t < 0)] = 0.0
        return out

    def __call__(self, t):
        return self.sample([float(self._one_time(t))])[0]

    def rate(self, t):
        return self.sample_rates([float(self._one_time(t))])[0]

    def knots(self):
        """Group vectors at the knots, (K + 1, n)."""
        return self.sample(self.times)

    # ------------------------------------------------------------------ the robots
    def _deviations(self, q0):
        if q0 is None:
            if self._q0 is None:
                raise InputError("this plan does not hold its robots' start positions (it was loaded from a file): "
                                 "pass q0, the mission's robots")
            q0 = self._q0
        q0 = as_positions(q0, "q0", dims=(self.dim,))
        mu0, Sigma0, dev = self.abstraction.moments(q0)
        scale = max(1.0, float(np.abs(mu0).max()), float(np.trace(Sigma0)))
        if not (np.allclose(mu0, self.mu[0], rtol=0, atol=1e-9 * scale) and np.allclose(Sigma0, self.Sigma0, rtol=0, atol=1e-9 * scale)):
            raise InputError(f"q0 has mean {np.round(mu0, 6).tolist()} and another covariance than the plan's start "
                             f"(mean {np.round(self.mu[0], 6).tolist()}): give start positions with the plan's moments")
        return dev

    def robot_positions(self, times, q0=None):
        """Every robot's planned position, (M, N, 2), at the given times.

        ``q0``: start positions with the plan's start moments (default: the mission's robots).
        """
        dev = self._deviations(q0)
        self._check_size(times, dev)
        mu, Phi = self.affine_many(times)
        return mu[:, None, :] + np.einsum("nj,mij->mni", dev, Phi)

    def _check_size(self, times, dev):
        n = np.atleast_1d(self._times(times)).size * dev.shape[0]
        if n > MAX_POSITIONS:
            raise InputError(f"{n:,} robot positions asked for ({dev.shape[0]:,} robots x "
                             f"{n // max(dev.shape[0], 1):,} times); at most {MAX_POSITIONS:,} at once (about "
                             f"{MAX_POSITIONS * 16 / 2**30:.0f} GiB): ask for fewer times per call")

    def robot_velocities(self, times, q0=None):
        """Every robot's planned velocity, (M, N, 2) (constant within an interval; zero after T)."""
        dev = self._deviations(q0)
        self._check_size(times, dev)
        t = np.atleast_1d(self._times(times))
        j, _, h = self._locate(t)
        dmu = (self.mu[j + 1] - self.mu[j]) / h[:, None]
        dP = (self.Phi[j + 1] - self.Phi[j]) / h[:, None, None]
        v = dmu[:, None, :] + np.einsum("nj,mij->mni", dev, dP)
        v[(t >= self.T) | (t < 0)] = 0.0
        return v

    def knot_positions(self, q0=None):
        """Every robot at every knot, (K + 1, N, 2): the segments' end points."""
        return self.robot_positions(self.times, q0)

    def closest_pair(self, q0=None, *, exact_below=EXACT_PAIRS_BELOW):
        """The closest pair of robots over the whole plan: ``{"distance", "t", "pair", "exact"}``.

        Exact (the minimum over t of every pair's distance within every interval, certified by
        :func:`groupplan.pairs.closest_pairs`) up to ``exact_below`` robots; above, a certified
        lower bound ``l_min(0) min_t sigma_min(Phi(t))`` (every pair vector is at least l_min long
        at t = 0 and no map shrinks a vector by more than its smallest singular value).
        """
        from scipy.spatial import cKDTree

        from ..pairs import closest_pairs

        as_whole(exact_below, "exact_below", low=0)
        dev = self._deviations(q0)
        if dev.shape[0] <= exact_below:
            best = (np.inf, np.nan, None)
            for j in range(self.K):
                pairs, m, s, bound = closest_pairs(dev, self.Phi[j], self.Phi[j + 1], count=1)
                i = int(np.argmin(m))
                if m[i] < best[0]:
                    t = self.times[j] + s[i] * (self.times[j + 1] - self.times[j])
                    best = (float(m[i]), float(t), (int(pairs[i, 0]), int(pairs[i, 1])))
            return {"distance": best[0], "t": best[1], "pair": best[2], "exact": True}
        dist, idx = cKDTree(dev).query(dev, k=2)
        l_min = float(dist[:, 1].min())
        worst, t_worst = np.inf, 0.0
        for j in range(self.K):
            for a in np.linspace(0.0, 1.0, 65):
                smin = float(np.linalg.svd((1 - a) * self.Phi[j] + a * self.Phi[j + 1], compute_uv=False)[-1])
                if smin < worst:
                    worst, t_worst = smin, self.times[j] + a * (self.times[j + 1] - self.times[j])
        # sigma_min is 1-Lipschitz in the matrix: between grid points it can drop by |dPhi| / 128
        drop = max(float(np.linalg.norm(self.Phi[j + 1] - self.Phi[j], 2)) for j in range(self.K)) / 128
        return {"distance": l_min * max(worst - drop, 0.0), "t": float(t_worst), "pair": None, "exact": False}

    # ------------------------------------------------------------------ saving
    def to_dict(self):
        """JSON-ready description (plan.json); :meth:`from_dict` rebuilds it."""
        return {"format": PLAN_FORMAT, "status": self.status, "ipopt_status": self.ipopt_status,
                "abstraction": self.abstraction.name, "n_robots": self.n_robots, "T": self.T, "energy": self.energy,
                "objective": self.objective if math.isfinite(self.objective) else None,
                "iterations": self.iterations, "build_time": self.build_time, "solve_time": self.solve_time,
                "bound": self.bound, "rho": self.rho, "times": self.times.tolist(), "mu": self.mu.tolist(),
                "Phi": self.Phi.tolist(), "Sigma0": self.Sigma0.tolist(), "cells": self.cells.tolist(),
                "margins": self.margins, "g_knots": self.knots().tolist(), "info": _jsonable(self.info)}

    @classmethod
    def from_dict(cls, data, *, source="plan", q0=None):
        """Rebuild a Plan saved with :meth:`to_dict`, checking every field.

        Raises
        ------
        SavedResultError
            Naming the field: a wrong format, shapes, non-finite numbers, knots out of order, a
            first map other than the identity, a non-positive-definite Sigma0, an energy that
            does not match the motion.
        """
        from .. import results

        results.check_plan_document(data, source)

        def bad(field, what):
            raise SavedResultError(f"{source}: {field}: {what}")

        times = np.asarray(data["times"], float)
        K = times.size - 1
        mu = np.asarray(data["mu"], float)
        Phi = np.asarray(data["Phi"], float)
        Sigma0 = np.asarray(data["Sigma0"], float)
        for field, value, limit in (("times", times, MAX_MAGNITUDE), ("mu", mu, MAX_MAGNITUDE), ("Phi", Phi, MAX_MAGNITUDE),
                                    ("Sigma0", Sigma0, MAX_MAGNITUDE**2)):
            # the bounds a mission's numbers have (a mean of 1e300 overflowed the energy's squares
            # into a warning line before the refusal)
            if value.size and not np.abs(value).max() <= limit:
                bad(field, f"values must be finite with magnitude <= {limit:g}; got up to {np.abs(value).max():g}")
        if K < 1 or not np.all(np.diff(times) > 0) or times[0] != 0.0:
            bad("times", "must start at 0 and increase, with at least 2 knots")
        if mu.shape != (K + 1, 2):
            bad("mu", f"must have shape ({K + 1}, 2) to match times; got {mu.shape}")
        if Phi.shape != (K + 1, 2, 2):
            bad("Phi", f"must have shape ({K + 1}, 2, 2) to match times; got {Phi.shape}")
        if not np.allclose(Phi[0], np.eye(2), rtol=0, atol=1e-12):
            bad("Phi", "the first map must be the identity (the plan starts at the robots' own configuration)")
        if np.any(np.linalg.det(Phi) <= 0):
            bad("Phi", f"every map must have a positive determinant; knot {int(np.argmin(np.linalg.det(Phi)))} "
                       f"does not")
        if Sigma0.shape != (2, 2) or not np.allclose(Sigma0, Sigma0.T) or np.linalg.eigvalsh(Sigma0)[0] < 0:
            bad("Sigma0", "must be a symmetric positive semidefinite 2 x 2 matrix")
        # the decoupled law realises a plan exactly when every step map Phi_{j+1} Phi_j^-1 is
        # symmetric positive definite, i.e. G_j = Phi_j^T Phi_{j+1} is (docs/design.md sec. 6;
        # the planner's plans: asymmetry <= 1.3e-10 relative on every shipped mission)
        G = np.einsum("kji,kjl->kil", Phi[:-1], Phi[1:])
        scale = np.maximum(np.abs(G).max(axis=(1, 2)), 1e-300)
        asym = np.abs(G - np.swapaxes(G, 1, 2)).max(axis=(1, 2)) / scale
        lam = np.linalg.eigvalsh(0.5 * (G + np.swapaxes(G, 1, 2)))[:, 0]
        if asym.max() > 1e-6 or lam.min() <= 0:
            j = int(np.argmax(asym)) if asym.max() > 1e-6 else int(np.argmin(lam))
            bad("Phi", f"the step map of interval {j} is not symmetric positive definite (asymmetry {asym[j]:.2g}, "
                       f"smallest eigenvalue {lam[j]:.3g}): the decoupled law cannot realise this plan (an edited "
                       f"or rotated plan?)")
        if data["abstraction"] == "variance":
            off = np.abs(Phi[:, 0, 1]) + np.abs(Phi[:, 1, 0]) + np.abs(Phi[:, 0, 0] - Phi[:, 1, 1])
            if off.max() > 1e-9 * np.abs(Phi).max():
                bad("Phi", f"the variance abstraction's maps are a scale times the identity; knot "
                           f"{int(np.argmax(off))} is not")
        cells = np.asarray(data.get("cells", np.zeros(K)), int)
        if cells.shape != (K,):
            bad("cells", f"must have {K} entries; got {cells.shape}")
        if abs(float(data["T"]) - times[-1]) > 1e-9 * times[-1]:
            bad("T", f"{data['T']} does not match the last knot time {times[-1]}")
        n = int(data["n_robots"])
        if q0 is not None and np.shape(q0)[0] != n:
            bad("n_robots", f"{n} robots, but its mission has {np.shape(q0)[0]} (q0; an edited file?)")
        energy = exact_energy(times, mu, Phi, Sigma0, n)
        robots = float(data["energy"]) / max(energy / n, 1e-300)  # the robots the saved energy is of
        if round(robots) >= 1 and round(robots) != n and math.isclose(robots, round(robots), rel_tol=1e-6):
            bad("n_robots", f"{n} does not match the plan's energy {data['energy']}, which is the planned motion's "
                            f"for {round(robots)} robots (an edited file?)")
        if not math.isclose(energy, float(data["energy"]), rel_tol=1e-6, abs_tol=1e-9):
            bad("energy", f"{data['energy']} does not match the planned motion's exact energy {energy:.9g}")
        iterations = data.get("iterations", 0)
        if isinstance(iterations, bool) or not isinstance(iterations, int) or not 0 <= iterations <= 10**9:
            bad("iterations", f"must be a whole number of IPOPT iterations; got {str(iterations)[:40]}")
        plan = cls(times=times, mu=mu, Phi=Phi, Sigma0=Sigma0, abstraction=data["abstraction"],
                   n_robots=int(data["n_robots"]), energy=float(data["energy"]), status=data["status"],
                   ipopt_status=data.get("ipopt_status", ""), iterations=iterations,
                   build_time=float(data.get("build_time", 0.0)), solve_time=float(data.get("solve_time", 0.0)),
                   margins=data.get("margins", {}), cells=cells, bound=data.get("bound", "hull"), rho=data.get("rho"),
                   objective=float(data["objective"]) if data.get("objective") is not None else math.nan,
                   info=data.get("info", {}), q0=q0)
        if "g_knots" in data:  # written for readers of the file: it must be the motion's own group states
            try:
                g = np.asarray(data["g_knots"], float)
            except (TypeError, ValueError):
                g = None
            want = plan.knots()
            if g is None or g.shape != want.shape or not np.allclose(g, want, rtol=1e-9, atol=1e-9 * np.abs(want).max()):
                bad("g_knots", "are not the group states of the planned motion (mu and Phi with Sigma0): an edited file?")
        return plan


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
