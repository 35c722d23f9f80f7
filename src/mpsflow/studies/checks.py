"""Validation cases beyond the dam breaks, each in its own module, registered here.

A :class:`ValidationCheck` names a built-in case, how to run it at a level (coarse = 1,
medium = 2, fine = 4: the factor dividing l0 and dt), and how to score a finished run against
its reference (experiment or theory) with tolerances fixed before the runs. ``mpsflow
validate`` runs every registered check next to its own dam-break cases. A module exports its
check as ``CHECK``, or several as ``CHECKS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..config import CaseConfig


@dataclass(frozen=True)
class ValidationCheck:
    """One validation case.

    * ``name``: the built-in case it runs;
    * ``overrides(factor)``: case overrides at a level (spacing, dt, end time, instruments);
    * ``score(directory, case)``: a list of check rows {quantity, value, tolerance, passed,
      note?} and a dict of metrics for the convergence table;
    * ``plot(runs, figures_dir)``: optional, figures of all levels' runs [(level, case,
      directory)], returns the files written;
    * ``refinement``: how much l0 shrinks from the coarse to the medium level (and, but for
      marin-3d, from medium to fine), 2 unless a check says otherwise (a 3D case may take about
      sqrt(2): halving l0 there multiplies the work by 16).
    """

    name: str
    overrides: Callable[[int], dict[str, Any]]
    score: Callable[[Path, CaseConfig], tuple[list[dict], dict[str, float]]]
    plot: Callable[[list[tuple[str, CaseConfig, Path]], Path], list[Path]] | None = None
    refinement: float = 2.0


def registered_checks() -> list[ValidationCheck]:
    """Every validation check of the package, in report order (imported lazily)."""
    checks: list[ValidationCheck] = []
    for module in ("sloshing", "wave_flume", "gate", "roll_impact", "marin3d"):
        try:
            mod = __import__(f"mpsflow.studies.{module}", fromlist=["CHECK"])
        except ModuleNotFoundError as err:
            if err.name != f"mpsflow.studies.{module}":
                raise
            continue
        checks.extend(getattr(mod, "CHECKS", None) or [mod.CHECK])
    return checks
