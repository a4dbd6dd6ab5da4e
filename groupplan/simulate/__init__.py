"""The N-robot closed loop: group node, hold strategies, integrators, monitors and records.

:func:`simulate` runs it; :class:`Faults` describes what goes wrong; :class:`SimulationResult`
is what it recorded (``to_npz`` / ``from_npz``).
"""

from .faults import Faults
from .hold import HOLDS, GroupHold, VelocityHold
from .integrators import INTEGRATORS, RK4, Euler
from .monitors import Clearance, Containment, Degeneracy, Grouping, Monitor, Separation
from .result import RUN_FORMAT, SimulationResult
from .run import DEFAULT_RECORDED, GroupNode, Recorder, simulate

__all__ = ["simulate", "Faults", "SimulationResult", "GroupNode", "Recorder", "VelocityHold", "GroupHold", "RK4",
           "Euler", "Monitor", "Containment", "Clearance", "Separation", "Grouping", "HOLDS", "INTEGRATORS", "RUN_FORMAT",
           "DEFAULT_RECORDED"]
