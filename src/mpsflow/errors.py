"""Exception types that the CLI turns into one-line messages and exit codes.

``CaseError`` is a user's mistake in a case file or on the command line (exit 2).
``SimulationError`` is a run that failed on valid input (exit 3): a PPE solve that did
not converge, non-finite values, particles escaping the domain.
"""


class MPSFlowError(Exception):
    """Base class for errors with a user-facing one-line message."""


class CaseError(MPSFlowError):
    """Invalid case definition or command-line input."""


class SimulationError(MPSFlowError):
    """The simulation could not continue on a valid case."""


class PressureSolveError(SimulationError):
    """The pressure Poisson equation did not converge."""


class RunInterrupted(MPSFlowError):
    """SIGINT or SIGTERM: the current step finished, outputs were flushed and checkpointed."""
