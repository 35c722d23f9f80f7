"""Case builders: initial particle lattices for the built-in geometries.

The tank follows the textbook sample code mps.c (Koshizuka et al. 2014; mps-notes section 1.11):
lattice sites at integer multiples of l0, the first wall layer at x = 0 (back wall) and y = 0
(bottom), the interior x = l0 .. W, y > 0 empty except for the fluid, the tank open at the top.
Two WALL layers (solved in the PPE) surround the interior and the remaining layers are DUMMY
(number density only); the outer columns' top rows are WALL as in mps.c. The total layer count
comes from the largest radius (``DerivedConstants.boundary_layers``).
"""

from __future__ import annotations

import math

import numpy as np

from .config import CaseConfig, DamBreakGeometry, HydrostaticGeometry
from .errors import CaseError
from .particles import DUMMY, FLUID, WALL, Particles


def _cells(length: float, l0: float) -> int:
    """Number of lattice steps in ``length`` (tolerant to round-off such as 0.25/0.025)."""
    return int(math.floor(length / l0 + 1e-6))


def tank_with_fluid(l0: float, tank_width: float, tank_height: float, fluid_width: float,
                    fluid_height: float, layers: int, wall_layers: int = 2) -> Particles:
    """Open tank with a rectangular fluid block against the back wall and the bottom."""
    nx, ny = _cells(tank_width, l0), _cells(tank_height, l0)
    fx, fy = _cells(fluid_width, l0), _cells(fluid_height, l0)
    if fx < 1 or fy < 1:
        raise CaseError(f"particles.spacing = {l0} yields no fluid particle")
    ix, iy = np.meshgrid(np.arange(-(layers - 1), nx + layers + 1),
                         np.arange(-(layers - 1), ny + 1), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    kind = np.full(ix.shape, -1, dtype=np.int8)
    # Dummy region: every layer around the interior, up to the tank top.
    in_box = (ix >= -(layers - 1)) & (ix <= nx + layers) & (iy >= -(layers - 1)) & (iy <= ny)
    kind[in_box] = DUMMY
    # Wall region: the wall_layers layers next to the interior.
    in_wall = ((ix >= -(wall_layers - 1)) & (ix <= nx + wall_layers)
               & (iy >= -(wall_layers - 1)) & (iy <= ny))
    kind[in_wall] = WALL
    # The top rows of the outer columns are WALL (as in mps.c): there the wall is cut anyway.
    kind[in_box & (iy > ny - wall_layers)] = WALL
    interior = (ix >= 1) & (ix <= nx) & (iy >= 1)
    kind[interior] = -1
    fluid = (ix >= 1) & (ix <= fx) & (iy >= 1) & (iy <= fy)
    kind[fluid] = FLUID
    keep = kind >= 0
    # Fluid first, then walls, then dummies: easier to read in outputs.
    order = np.lexsort((iy[keep], ix[keep], kind[keep]))
    pos = np.stack([ix[keep], iy[keep]], axis=1).astype(np.float64)[order] * l0
    kinds = kind[keep][order]
    return Particles(position=pos, velocity=np.zeros_like(pos), kind=kinds)


def build_particles(case: CaseConfig) -> Particles:
    """Initial particles of a case."""
    derived = case.derived()
    g, l0 = case.geometry, case.particles.spacing
    if case.dim != 2:
        raise CaseError(f"dim = {case.dim}: only 2D geometries are built so far")
    if isinstance(g, DamBreakGeometry):
        return tank_with_fluid(l0, g.tank_width, g.tank_height, g.column_width, g.column_height,
                               derived.boundary_layers, derived.wall_layers)
    if isinstance(g, HydrostaticGeometry):
        return tank_with_fluid(l0, g.tank_width, g.tank_height, g.tank_width, g.water_depth,
                               derived.boundary_layers, derived.wall_layers)
    raise CaseError(f"geometry.kind = {g.kind!r} has no builder")
