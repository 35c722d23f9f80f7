"""Pressure: free-surface detection, PPE source terms, assembly and linear solvers.

Each variant is a named strategy registered in its module (``SURFACE_DETECTORS``,
``SOURCE_TERMS``, ``SOLVERS``) and chosen by name in the case file.
"""

from .assembly import PPESystem, assemble_ppe
from .solvers import SOLVERS, SolveResult, solve
from .sources import SOURCE_TERMS, SourceContext
from .surface import SURFACE_DETECTORS, SurfaceContext

__all__ = [
    "PPESystem", "assemble_ppe", "SOLVERS", "SolveResult", "solve", "SOURCE_TERMS",
    "SourceContext", "SURFACE_DETECTORS", "SurfaceContext",
]
