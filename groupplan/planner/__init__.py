"""Optimal trajectories g_d(t) on the group manifold (CasADi + IPOPT; docs/design.md sec. 3-6).

:class:`GroupOCP` is the mission's optimal-control problem, built once and solved many times;
:func:`plan` builds and solves it once; :class:`Plan` is the result.
"""

from .nlp import STATUSES
from .ocp import GroupOCP, Start, plan
from .result import PLAN_FORMAT, Plan, exact_energy

__all__ = ["GroupOCP", "Plan", "Start", "plan", "exact_energy", "STATUSES", "PLAN_FORMAT"]
