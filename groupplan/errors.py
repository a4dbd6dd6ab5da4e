"""Exceptions raised by groupplan.

Every class subclasses a built-in, so callers can catch either the groupplan
class or the built-in one (``except ValueError`` catches bad input).
"""

__all__ = [
    "GroupPlanError",
    "InputError",
    "DegenerateConfigurationError",
    "ProblemFileError",
    "SolverError",
    "InfeasibleProblemError",
    "SimulationError",
]


class GroupPlanError(Exception):
    """Base class of every error raised by groupplan."""


class InputError(GroupPlanError, ValueError):
    """An argument has the wrong shape, type or value."""


class DegenerateConfigurationError(InputError):
    """The robots are coincident or (for the covariance abstraction) collinear.

    The group map phi is then not a submersion (paper sec. 3.1, eq. 12) and the
    minimum-norm control is undefined. The message reports the measured
    quantity, for example ``lambda_min(Sigma)/trace(Sigma)``.
    """


class ProblemFileError(InputError):
    """A problem file is malformed: names the file, the key and the problem."""


class SolverError(GroupPlanError, RuntimeError):
    """A numerical solver failed; the message gives its status."""


class InfeasibleProblemError(SolverError):
    """A planning problem has no solution; the message names the constraint."""


class SimulationError(GroupPlanError, RuntimeError):
    """A closed-loop simulation became invalid (NaN, blow-up, degenerate Sigma).

    The message names the time and the cause.
    """
