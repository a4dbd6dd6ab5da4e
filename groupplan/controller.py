"""A plan's feedback controller for a real control loop (eq. 24-27 with the decoupled law).

    ctrl = gp.Controller(plan, gains=gp.Gains(2.0, 2.0))
    while running:                       # e.g. at 100 Hz
        q = measure_positions()          # (N, 2): every robot, as the group node sees them
        u = ctrl.step(t, q)              # (N, 2): the velocity to command to each robot

The group node's job and the robots' are also available apart, for robots that compute their
own command: the node broadcasts ``(g, g_dot) = ctrl.broadcast(t, q)`` (O(1) numbers, whatever
N) and each robot runs ``gp.Controller.robot_command(q_i, g, g_dot, abstraction)`` on its own
position (eq. 13 / 34).
"""

import numpy as np

from ._validate import as_positions, as_real
from .abstraction import as_abstraction
from .behaviors import as_gains
from .control import robot_velocity
from .errors import InputError

__all__ = ["Controller"]


class Controller:
    """Feedback controller that tracks a plan (or any reference on G) with the decoupled law.

    Parameters
    ----------
    reference : Plan or reference
        Anything with ``reference(t) -> g_d``, ``reference.rate(t) -> g_dot_d`` and an
        ``abstraction``; a :class:`~groupplan.Plan` typically.
    gains : Gains or dict or None, keyword-only
        ``K`` of eq. (24)-(27); None gives pure feed-forward (exact when the robots start on the
        plan and nothing disturbs them).
    method : {"auto", "closed_form", "lyapunov"}, keyword-only
        How the gain A is computed.
    """

    def __init__(self, reference, *, gains=None, method="auto"):
        if not (callable(reference) and callable(getattr(reference, "rate", None))
                and hasattr(reference, "abstraction")):
            raise InputError(f"reference must be a Plan or a reference with rate(t) and an abstraction; got "
                             f"{type(reference).__name__}")
        self.reference = reference
        self.abstraction = as_abstraction(reference.abstraction, getattr(reference, "dim", None))
        self.gains = as_gains(gains, self.abstraction)
        self.method = method
        self._K = None if self.gains is None else self.gains.matrix

    def __repr__(self):
        return f"Controller({self.reference!r}, gains={self.gains!r})"

    def command(self, t, g):
        """``g_dot_cmd = K (g_d(t) - g) + g_dot_d(t)`` (eq. 24-27) for a measured group state g."""
        t = as_real(t, "t")
        g_dot = np.asarray(self.reference.rate(t), dtype=float)
        if self._K is None:
            return g_dot
        return self._K @ (np.asarray(self.reference(t), dtype=float) - g) + g_dot

    def broadcast(self, t, q):
        """The group node's step: ``(g, g_dot_cmd)`` from every robot's measured position (N, d)."""
        ab = self.abstraction
        mu, Sigma, _ = ab.moments(as_positions(q, dims=(ab.dim,)))
        g = ab.pack(mu, Sigma)
        return g, self.command(t, g)

    def step(self, t, q):
        """Every robot's velocity (N, d) at time t from their measured positions q (N, d).

        One pass of moments and one of the law over the robots' array; no per-robot loop.
        """
        ab = self.abstraction
        q = as_positions(q, dims=(ab.dim,))
        mu, Sigma, dev = ab.moments(q)
        ab.check_nondegenerate(mu, Sigma)
        g_dot = self.command(t, ab.pack(mu, Sigma))
        return ab.velocities_from_moments(mu, Sigma, dev, g_dot, method=self.method)

    @staticmethod
    def robot_command(q_i, g, g_dot, abstraction="covariance", *, method="auto"):
        """One robot's velocity (d,) from its own position and the broadcast (g, g_dot) alone."""
        return robot_velocity(q_i, g, g_dot, abstraction, method=method)

