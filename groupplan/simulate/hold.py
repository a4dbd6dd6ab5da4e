"""What the robots do between broadcasts: the hold strategies.

At every control instant each robot receives the group node's broadcast ``(g_b, g_dot_cmd)``
(computed at t_b <= t when the broadcast is delayed). A hold turns it into the robots' motion
until the next broadcast:

* :class:`VelocityHold`: every robot computes its velocity once, from its own position and the
  broadcast extrapolated to now, ``g_b + (t - t_b) g_dot_cmd``, and holds it: it moves on a
  straight line at constant speed. A planned motion is exactly this between knots, so with the
  knots on control instants the plan is realised exactly (no integration error at all).
* :class:`GroupHold`: every robot keeps applying the law to its own position with the broadcast
  extrapolated along the broadcast velocity (a first-order hold on G), integrated by RK4 or Euler.
  Exact for the paper's piecewise-constant fields on G.
"""

import numpy as np

from .. import _fast
from .._kernels import affine_rows
from .._validate import check_choice
from ..errors import SimulationError

__all__ = ["VelocityHold", "GroupHold", "hold_of", "HOLDS"]


def _power(P, r, mean, scatter, count):
    """``sum_i |q_i P + r|^2`` over robots with the given mean, scatter ``sum e_i e_i^T`` and count."""
    v = mean @ P + r
    return float(np.trace(P.T @ scatter @ P) + count * (v @ v))


def _state_at(abstraction, g_b, cmd_b, lag, t):
    """The broadcast extrapolated by ``lag``, as (mu, S); refuses a state outside G."""
    mu, S = abstraction.unpack(g_b + lag * cmd_b)
    ok, _ = abstraction.spread_valid(S)
    if not ok:
        why = (f"extrapolated over {lag:.6g} s (the broadcast's delay and the control period) is outside G (its "
               f"spread is not positive definite): reduce faults.delay, faults.broadcast_noise or the control period"
               if lag else "is outside G (its spread is not positive definite): reduce faults.broadcast_noise")
        raise SimulationError(f"t = {t:.6g}: the broadcast group state {why}")
    return mu, S


class VelocityHold:
    """Every robot holds the velocity it computed at the broadcast (straight lines; exact for plans)."""

    name = "velocity"

    def __init__(self, abstraction, integrator=None, method="auto"):
        self.abstraction, self.method = abstraction, method
        self._u = None  # the compiled path's velocity buffer, reused from period to period

    def _affine(self, t, t_b, g_b, cmd_b):
        """``(A, c)`` of the velocities ``u_i = q_i A + c`` every robot computes at t."""
        mu, S = _state_at(self.abstraction, g_b, cmd_b, t - t_b, t)
        mu_dot, A = self.abstraction.gain(mu, S, cmd_b, method=self.method)
        return A, mu_dot - mu @ A

    def prepare(self, t, t_b, g_b, cmd_b, q_moving):
        return _HeldVelocity(affine_rows(q_moving, *self._affine(t, t_b, g_b, cmd_b)))

    def step_compiled(self, t, t_b, g_b, cmd_b, q, mu_q, W, containment, h, speed2_max, keep):
        """The first step of a control period for every robot (d = 2, N large) by the compiled
        kernel, in place: the velocities as :meth:`prepare`, the containment form about the robots'
        own moments (whitening W, :class:`~groupplan.simulate.Containment`), their speeds and the
        move; ``keep``: the velocities are kept (in a reused buffer) for the period's later steps."""
        A, c = self._affine(t, t_b, g_b, cmd_b)
        if keep and (self._u is None or self._u.shape != q.shape):
            self._u = np.empty_like(q)
        return _CompiledHeldVelocity(q, A, c, mu_q, W, containment, h, speed2_max, self._u if keep else None)


class _HeldVelocity:
    def __init__(self, u):
        from .._kernels import row_norms2

        self.u = u
        self.speed2 = row_norms2(u)  # squared speeds: the square root is taken only of the maximum
        self.power = float(self.speed2.sum())
        self.top = float(np.sqrt(self.speed2.max())) if self.speed2.size else 0.0

    def velocities(self, q_moving, tau):
        return self.u

    def advance(self, q_moving, tau, h, out=None):
        """Positions after h, and the energy spent; ``self.moved`` is the farthest any robot went."""
        if out is None:
            out = np.empty_like(q_moving)
        np.multiply(self.u, h, out=out)
        out += q_moving
        self.moved = h * self.top
        return out, h * self.power


class _CompiledHeldVelocity:
    def __init__(self, q, A, c, mu_q, W, containment, h, speed2_max, u):
        self.u, self.containment = u, containment
        out = _fast.held_step(q, A, c, mu_q, W, containment.bound, containment.outside, h, speed2_max, u)
        self.worst, self.at, self.power, top2, self.mean_u, self.cross = out
        self.top = float(np.sqrt(top2))

    def substep(self, q, mu_q, W, h):
        """A later step of the period: ``(worst normalised spread, its robot)`` before the move."""
        return _fast.held_substep(q, self.u, mu_q, W, self.containment.bound, self.containment.outside, h)


class GroupHold:
    """Every robot applies the law with the broadcast extrapolated along the broadcast velocity."""

    name = "group"

    def __init__(self, abstraction, integrator, method="auto"):
        self.abstraction, self.integrator, self.method = abstraction, integrator, method

    def prepare(self, t, t_b, g_b, cmd_b, q_moving):
        ab, method = self.abstraction, self.method

        def gain_at(tau):
            mu, S = _state_at(ab, g_b, cmd_b, tau - t_b, tau)
            mu_dot, A = ab.gain(mu, S, cmd_b, method=method)
            return A, mu_dot - mu @ A

        return _Integrated(gain_at, self.integrator, ab)


class _Integrated:
    def __init__(self, gain_at, integrator, abstraction):
        self.gain_at, self.integrator, self.abstraction = gain_at, integrator, abstraction
        self.speed2, self.top = None, 0.0

    def velocities(self, q_moving, tau):
        A, c = self.gain_at(tau)
        return affine_rows(q_moving, A, c)

    def advance(self, q_moving, tau, h, out=None):
        M, b, stages = self.integrator.step_map(self.gain_at, tau, h)
        n = q_moving.shape[0]
        if n:
            mean, Sigma, _ = self.abstraction.moments(q_moving)
            scatter = n * Sigma
            energy = h * sum(w * _power(P, r, mean, scatter, n) for w, P, r in stages)
        else:
            energy = 0.0
        from .._kernels import row_norms2

        _, A0, c0 = stages[0]
        self.speed2 = row_norms2(affine_rows(q_moving, A0, c0))
        self.top = float(np.sqrt(self.speed2.max())) if self.speed2.size else 0.0
        q_next = affine_rows(q_moving, M, b, out)
        # how far the farthest robot went (not speed x h: the velocity changes within the step)
        self.moved = float(np.sqrt(row_norms2(q_next - q_moving).max())) if n else 0.0
        return q_next, energy


HOLDS = {"velocity": VelocityHold, "group": GroupHold}


def hold_of(spec, abstraction, integrator, method):
    """A hold object from a name ("velocity", "group")."""
    if isinstance(spec, (VelocityHold, GroupHold)):
        return spec
    return HOLDS[check_choice(spec, tuple(HOLDS), "hold")](abstraction, integrator, method)
