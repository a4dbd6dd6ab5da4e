"""Integrators of the robots' affine velocity field ``q' = q A(t) + c(t)``, one affine map a step.

The robots' law is affine in their own position, so one RK4 (or Euler) step is an affine map
``q_i -> q_i M + b`` whose (d, d) matrix M and offset b are composed from the stage gains: every
robot applies the same map, in one vectorised pass. This is RK4 exactly, with O(N) work per step
instead of four law evaluations.
"""

import numpy as np

from .._validate import check_choice

__all__ = ["RK4", "Euler", "integrator_of", "INTEGRATORS"]


class RK4:
    """Classical fourth-order Runge-Kutta, composed as one affine map per step."""

    name = "rk4"

    def step_map(self, gain_at, t, h):
        """``(M, b, stages)`` of one step from t to t + h; ``stages`` are ``(weight, P, r)`` with the
        stage velocities ``k_s = q P_s + r_s`` for the positions q at the start of the step."""
        A1, c1 = gain_at(t)
        eye = np.eye(A1.shape[0])
        stages = [(1.0 / 6.0, A1, c1)]
        A2, c2 = gain_at(t + 0.5 * h)
        P, r = (eye + 0.5 * h * A1) @ A2, 0.5 * h * c1 @ A2 + c2
        stages.append((2.0 / 6.0, P, r))
        P, r = (eye + 0.5 * h * P) @ A2, 0.5 * h * r @ A2 + c2  # stage 3: the same instant as stage 2
        stages.append((2.0 / 6.0, P, r))
        A4, c4 = gain_at(t + h)
        P, r = (eye + h * P) @ A4, h * r @ A4 + c4
        stages.append((1.0 / 6.0, P, r))
        M = eye + h * sum(w * P for w, P, _ in stages)
        b = h * sum(w * r for w, _, r in stages)
        return M, b, stages


class Euler:
    """Forward Euler (first order), for comparison."""

    name = "euler"

    def step_map(self, gain_at, t, h):
        A1, c1 = gain_at(t)
        return np.eye(A1.shape[0]) + h * A1, h * c1, [(1.0, A1, c1)]


INTEGRATORS = {"rk4": RK4, "euler": Euler}


def integrator_of(spec):
    """An integrator object from an instance or a name ("rk4", "euler")."""
    if isinstance(spec, (RK4, Euler)):
        return spec
    return INTEGRATORS[check_choice(spec, tuple(INTEGRATORS), "integrator")]()
