"""PPE source terms b_i (right-hand side of A P = b, with A = -Laplacian, scaled by rho).

The system solved is  -<Lap P>_i + rho kappa/dt^2 P_i = b_i  on inner particles, so a source
of the paper's eq. (9) form reads  b_i = rho gamma (n*_i - n0) / (dt^2 n0):
compression (n* > n0) gives positive pressure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass
class SourceContext:
    number_density: np.ndarray  # n* (number-density radius)
    n0: float
    dt: float
    density: float  # rho
    relaxation: float  # gamma


def standard_source(ctx: SourceContext) -> np.ndarray:
    """Eq. (9) with relaxation: b_i = rho gamma (n*_i - n0) / (dt^2 n0)."""
    return (ctx.density * ctx.relaxation / (ctx.dt * ctx.dt * ctx.n0)) * (
        ctx.number_density - ctx.n0)


SOURCE_TERMS: dict[str, Callable[[SourceContext], np.ndarray]] = {
    "standard": standard_source,
}
