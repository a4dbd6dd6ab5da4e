"""groupplan: plan and control large groups of robots as one.

N robots are abstracted to a group state g (mean and covariance, or mean and variance) on a
manifold whose dimension does not grow with N; trajectories are planned on that manifold and
tracked by every robot with the decoupled minimum-energy law.

Everything a user needs is reachable as ``groupplan.X``; the modules are the architecture:
``abstraction`` (Covariance, Variance), ``control`` (the law), ``behaviors`` (eq. 20-27),
``geodesic`` (the free-space optimum), ``geometry``, ``mission`` and ``problem`` (missions in code
and in files), ``planner`` (the OCP on G), ``simulate`` (the closed loop), ``tracking``,
``verify``, ``fullstate``, ``results``, ``plot``, ``cli``.
"""

from . import campaign as campaign
from . import export as export
from . import missions as missions
from . import plot as plot
from .abstraction import BOUND_MODES as BOUND_MODES
from .abstraction import Abstraction as Abstraction
from .abstraction import Covariance as Covariance
from .abstraction import GroupState as GroupState
from .abstraction import Variance as Variance
from .abstraction import as_abstraction as as_abstraction
from .abstraction import containment_margin as containment_margin
from .abstraction import containment_rho as containment_rho
from .abstraction import group_state as group_state
from .abstraction import jacobian as jacobian
from .abstraction import mahalanobis as mahalanobis
from .abstraction import pack as pack
from .abstraction import unpack as unpack
from .abstraction import vector_size as vector_size
from .behaviors import FunctionReference as FunctionReference
from .behaviors import Gains as Gains
from .behaviors import PiecewiseConstantField as PiecewiseConstantField
from .behaviors import Stabilize as Stabilize
from .behaviors import Track as Track
from .controller import Controller as Controller
from .control import decoupled_velocity as decoupled_velocity
from .control import energy_rate as energy_rate
from .control import group_velocity as group_velocity
from .control import law_gain as law_gain
from .control import lyapunov_gain as lyapunov_gain
from .control import paper_gain_2d as paper_gain_2d
from .control import qp_velocity as qp_velocity
from .control import robot_energy as robot_energy
from .control import robot_velocity as robot_velocity
from .errors import DegenerateConfigurationError as DegenerateConfigurationError
from .errors import GroupPlanError as GroupPlanError
from .errors import InfeasibleProblemError as InfeasibleProblemError
from .errors import InputError as InputError
from .errors import IterationLimitError as IterationLimitError
from .errors import MissingDependencyError as MissingDependencyError
from .errors import ProblemFileError as ProblemFileError
from .errors import SavedResultError as SavedResultError
from .errors import SimulationError as SimulationError
from .errors import SolverError as SolverError
from .execution import Detection as Detection
from .execution import Estimator as Estimator
from .execution import ExecutionResult as ExecutionResult
from .execution import execute as execute
from .fullstate import full_state_optimum as full_state_optimum
from .geodesic import Geodesic as Geodesic
from .geodesic import geodesic_energy as geodesic_energy
from .geodesic import wasserstein2_squared as wasserstein2_squared
from .geometry import ConvexPolygon as ConvexPolygon
from .geometry import Disc as Disc
from .geometry import Workspace as Workspace
from .mission import Constraints as Constraints
from .mission import Mission as Mission
from .mission import SolverOptions as SolverOptions
from .mission import Target as Target
from .mission import TrackingOptions as TrackingOptions
from .mission import Waypoint as Waypoint
from .planner import GroupOCP as GroupOCP
from .planner import Plan as Plan
from .planner import plan as plan
from .problem import Problem as Problem
from .problem import load_problem as load_problem
from .problem import problem_from_dict as problem_from_dict
from .problem import problem_schema as problem_schema
from .simulate import Faults as Faults
from .simulate import SimulationResult as SimulationResult
from .simulate import simulate as simulate
from .tracking import Promise as Promise
from .tracking import TrackResult as TrackResult
from .tracking import track as track
from .verify import VerificationReport as VerificationReport
from .verify import verify as verify

__version__ = "0.2.0"
