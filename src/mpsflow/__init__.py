"""mpsflow: incompressible free-surface flow with the MPS (Moving Particle Semi-implicit) method.

Python API, mirroring the command line::

    import mpsflow
    case = mpsflow.load_case("dam-break", {"time.end_time": 0.3})
    summary = mpsflow.run(case, output_dir="runs/db")   # mpsflow run dam-break --out runs/db
    mpsflow.plot("runs/db")                             # mpsflow plot runs/db
"""

from .config import CaseConfig, builtin_cases, load_case
from .errors import CaseError, MPSFlowError, PressureSolveError, SimulationError
from .simulation import Simulation, run_case as run


def plot(run_dir, *args, **kwargs):
    """Figures of a finished run (``mpsflow plot``); matplotlib is imported only here."""
    from .plotting import plot_run

    return plot_run(run_dir, *args, **kwargs)


__version__ = "0.3.0"

__all__ = ["CaseConfig", "builtin_cases", "load_case", "CaseError", "MPSFlowError",
           "PressureSolveError", "SimulationError", "Simulation", "run", "plot", "__version__"]
