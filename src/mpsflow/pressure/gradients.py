"""Pressure-gradient models, chosen by ``scheme.gradient``.

* ``standard``: the paper's eq. (6) with P_i as reference.
* ``minimum-pressure``: eq. (6) with P-hat_i (Koshizuka et al. 1998): every pair repulsive.
* ``cmps``: the CMPS pair term as printed, (P_i + P_j) - (P-hat_i + P-hat_j) (Khayyer & Gotoh
  2008, Coastal Eng. J. 50, 179-207): antisymmetric, so linear momentum is conserved, but
  **defective**: for a linear pressure on a lattice P_i - P-hat_i is the same for every inner
  particle, so the sum vanishes and hydrostatic pressure holds no weight (mps-notes 3.2). Kept to
  reproduce that finding; no preset uses it.
* ``symmetric``: the pair term P_i + P_j, OpenMps's reading of CMPS. Antisymmetric (momentum
  conserved to round-off), exact for a linear pressure where the kernel has full support
  (sum_j r_ij w_ij / r_ij^2 = 0 there), and repulsive for every pair when P >= 0 (the pressure
  used is clamped), which is what the P-hat of CMPS is for.
* ``corrected``: P-hat form with the corrective matrix (GC; Khayyer & Gotoh 2011, J. Comput.
  Phys. 230, 3093-3118): C_i sum_j (P_j - P-hat_i) ...; exact on a full lattice only.
* ``corrected-difference``: the corrective matrix with P_j - P_i: exact for any linear pressure, also
  where the kernel is cut by the free surface or a wall (first-order consistency), but
  without the repulsion of P-hat.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .. import operators as ops


def _p_hat(pos, pressure, kind, nl, re, work):
    ops.minimum_neighbour_pressure(pos, pressure, kind, nl.indptr, nl.indices, re, work)
    return work


def standard_gradient(pos, pressure, kind, nl, re, n0, work, out):
    ops.pressure_gradient(pos, pressure, pressure, kind, nl.indptr, nl.indices, re, n0, out)


def minimum_pressure_gradient(pos, pressure, kind, nl, re, n0, work, out):
    ops.minimum_pressure_gradient(pos, pressure, kind, nl.indptr, nl.indices, re, n0, out)


def cmps_gradient(pos, pressure, kind, nl, re, n0, work, out):
    p_hat = _p_hat(pos, pressure, kind, nl, re, work)
    ops.cmps_pressure_gradient(pos, pressure, p_hat, kind, nl.indptr, nl.indices, re, n0, out)


def symmetric_gradient(pos, pressure, kind, nl, re, n0, work, out):
    work[:] = 0.0  # reference 0: c_ij = P_j + P_i
    ops.cmps_pressure_gradient(pos, pressure, work, kind, nl.indptr, nl.indices, re, n0, out)


def corrected_difference_gradient(pos, pressure, kind, nl, re, n0, work, out):
    ops.corrected_pressure_gradient(pos, pressure, pressure, kind, nl.indptr, nl.indices, re,
                                    n0, out)


def corrected_gradient(pos, pressure, kind, nl, re, n0, work, out):
    p_hat = _p_hat(pos, pressure, kind, nl, re, work)
    ops.corrected_pressure_gradient(pos, pressure, p_hat, kind, nl.indptr, nl.indices, re, n0,
                                    out)


def extrapolation_floor(scheme) -> float:
    """The least pressure ``operators.extrapolated_wall_pressure`` gives a wall particle: 0
    where the pressure used is clamped (a film on the wall is then not pulled up it), none
    (-inf) without clamping, and none with ``"extrapolated-wet"``, whose negative values mark
    the dry walls that :func:`dry_walls_left_out` leaves out."""
    if scheme.wall_pressure == "extrapolated-wet" or not scheme.clamp_negative_pressure:
        return -np.inf
    return 0.0


def dry_walls_left_out(kind, felt, out):
    """The particle kinds the gradient sees under ``wall_pressure = "extrapolated-wet"``:
    ``kind`` with every wall particle whose extrapolated pressure ``felt`` is negative (it
    lies above the contact line: the hydrostatic extension of its fluid neighbours' pressure
    falls below the surface's P = 0) turned into a dummy, which every gradient model skips
    (``operators.non_dummy_weight``), the corrective matrix's moments included. Holding those
    particles at P = 0 instead (``"extrapolated"`` with clamping) bends the pressure field
    above a corner of wall and free surface, and the P_j - P_i gradient then pushes the corner
    particle off the wall and down (docs/sloshing.md, "The water at the wall sinks"); a
    negative value would pull a film up the wall. Returns ``out``."""
    np.copyto(out, kind)
    out[(kind == ops.WALL) & (felt < 0.0)] = ops.DUMMY
    return out


GRADIENTS: dict[str, Callable[..., None]] = {
    "standard": standard_gradient,
    "minimum-pressure": minimum_pressure_gradient,
    "cmps": cmps_gradient,
    "symmetric": symmetric_gradient,
    "corrected": corrected_gradient,
    "corrected-difference": corrected_difference_gradient,
}
