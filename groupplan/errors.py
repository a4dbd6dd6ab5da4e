"""Exceptions raised by groupplan.

Every class subclasses a built-in, so callers can catch either the groupplan class or the
built-in one (``except ValueError`` catches every kind of bad input, ``except RuntimeError``
every solver or simulation failure).
"""

__all__ = [
    "GroupPlanError",
    "InputError",
    "DegenerateConfigurationError",
    "ProblemFileError",
    "SavedResultError",
    "SolverError",
    "InfeasibleProblemError",
    "IterationLimitError",
    "SimulationError",
    "MissingDependencyError",
]


class GroupPlanError(Exception):
    """Base class of every error raised by groupplan."""


class InputError(GroupPlanError, ValueError):
    """An argument has the wrong shape, type or value.

    ``key`` is the dotted path of the offending field when the error comes from a mission
    (``"target.Sigma"``, ``"workspace.discs[1].radius"``), so that a problem file can name it.
    """

    def __init__(self, message, *, key=None):
        super().__init__(message)
        self.key = key


class DegenerateConfigurationError(InputError):
    """The robots are coincident or (for the covariance abstraction) collinear.

    The group map phi is then not a submersion (paper sec. 3.1, eq. 12) and the minimum-norm
    control is undefined. The message reports the measured quantity, for example
    ``lambda_min(Sigma)/trace(Sigma)``.
    """


class ProblemFileError(InputError):
    """A problem file is malformed: the message names the file, the key and the problem."""


class SavedResultError(InputError):
    """A saved result (plan.json, run.npz, summary.json) is missing, truncated or inconsistent."""


class SolverError(GroupPlanError, RuntimeError):
    """A numerical solver failed; the message gives its status and what to try."""


class InfeasibleProblemError(SolverError):
    """A planning problem has no solution; the message names the constraint, where and when."""


class IterationLimitError(SolverError):
    """IPOPT stopped at its iteration (or time) limit before converging: not a proof of
    infeasibility. Raise ``solver.max_iter`` (or give more intervals)."""


class SimulationError(GroupPlanError, RuntimeError):
    """A closed-loop simulation became invalid (NaN, blow-up, degenerate Sigma).

    The message names the time and the cause.
    """


class MissingDependencyError(GroupPlanError, ImportError):
    """An optional dependency is not installed; the message names the extra that brings it
    (``pip install "groupplan[campaign]"``)."""
