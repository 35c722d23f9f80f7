"""Free-surface detection strategies (Dirichlet P = 0 particles).

A detector returns an int8 flag per particle (1 = surface). Fluid and wall particles are
tested; dummy particles never enter the PPE and are never flagged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np

from ..operators import DUMMY


@dataclass
class SurfaceContext:
    number_density: np.ndarray  # n* with the number-density radius
    kind: np.ndarray
    n0: float  # n0 of the number-density radius
    threshold: float  # beta


@nb.njit(cache=True)
def _density_below(n, kind, limit, out):
    for i in range(n.shape[0]):
        out[i] = 1 if (kind[i] != DUMMY and n[i] < limit) else 0


def number_density_surface(ctx: SurfaceContext) -> np.ndarray:
    """Paper eq. (10): surface where n*_i < beta n0 (Koshizuka & Oka 1996, beta = 0.97)."""
    out = np.empty(ctx.kind.shape[0], dtype=np.int8)
    _density_below(ctx.number_density, ctx.kind, ctx.threshold * ctx.n0, out)
    return out


SURFACE_DETECTORS: dict[str, Callable[[SurfaceContext], np.ndarray]] = {
    "number-density": number_density_surface,
}
