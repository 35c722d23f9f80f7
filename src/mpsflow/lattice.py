"""Reference sums over the initial square (2D) or cubic (3D) particle lattice.

The standard MPS method normalises its operators with the particle number density n0 and the
Laplacian constant lambda of a particle inside a perfect lattice (Koshizuka & Oka 1996; the target
paper's eqs. 5 and 8). Both are computed here from the lattice itself, once per radius, so that no
derived constant is ever typed by hand. Lengths are in units of the spacing l0.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


def weight(r: np.ndarray | float, re: float) -> np.ndarray:
    """The MPS weight function of the paper's eq. (4): re/r - 1 for 0 < r < re, else 0."""
    r = np.asarray(r, dtype=float)
    out = np.zeros_like(r)
    inside = (r > 0.0) & (r < re)
    out[inside] = re / r[inside] - 1.0
    return out


def _lattice_offsets(radius: float, dim: int) -> np.ndarray:
    reach = int(math.ceil(radius)) + 1
    axis = np.arange(-reach, reach + 1, dtype=float)
    grid = np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), axis=-1)
    return grid.reshape(-1, dim)


@dataclass(frozen=True)
class LatticeSums:
    """n0, lambda and neighbour count N0 of a bulk lattice particle (lengths in units of l0)."""

    n0: float
    lam: float  # lambda / l0**2
    count: int


def lattice_sums(re: float, dim: int, max_depth: int | None = None) -> LatticeSums:
    """Sums of eq. (5) and eq. (8) over a lattice, centre particle excluded.

    ``re`` is in units of l0. With ``max_depth`` = k the lattice is cut by a flat free surface
    k rows above the particle (only neighbours whose last offset component is <= k are kept),
    which gives the layer-wise n/n0 below a free surface (mps-notes section 4.2).
    """
    if dim not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dim}")
    offsets = _lattice_offsets(re, dim)
    dist = np.linalg.norm(offsets, axis=1)
    keep = (dist > 0.0) & (dist < re)
    if max_depth is not None:
        keep &= offsets[:, -1] <= max_depth
    w = re / dist[keep] - 1.0
    n0 = float(w.sum())
    lam = float((dist[keep] ** 2 * w).sum() / n0) if n0 > 0 else 0.0
    return LatticeSums(n0=n0, lam=lam, count=int(keep.sum()))


@functools.lru_cache(maxsize=64)
def higher_order_laplacian_sum(re: float, dim: int) -> float:
    """sum_j re/r_j^3 over a bulk lattice particle's neighbours (``re`` in l0, result in 1/l0^2):
    the diagonal of a fully supported row of the higher-order Laplacian (HL, Khayyer & Gotoh
    2010, 2012) is (5 - d)/n0 times this."""
    offsets = _lattice_offsets(re, dim)
    r = np.linalg.norm(offsets, axis=1)
    r = r[(r > 0.0) & (r < re)]
    return float((re / r ** 3).sum())


def surface_layer_ratio(re: float, dim: int, depth: int) -> tuple[float, float]:
    """(n/n0, N/N0) of a lattice particle ``depth`` rows below a flat free surface (0 = top row)."""
    bulk = lattice_sums(re, dim)
    cut = lattice_sums(re, dim, max_depth=depth)
    return cut.n0 / bulk.n0, cut.count / bulk.count


def required_boundary_layers(max_radius: float) -> int:
    """Wall + dummy layers so that the outer PPE wall layer has full kernel support.

    With two PPE wall layers, the outer one needs floor(re/l0) layers behind it
    (mps-notes section 1.8): at least 2 + floor(re/l0) layers in total. ``max_radius`` is in
    units of l0; a radius that is an exact multiple of l0 needs no extra layer since w(re) = 0.
    """
    return 2 + int(math.floor(max_radius - 1e-12))
