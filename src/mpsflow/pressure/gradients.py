"""Pressure-gradient models, chosen by ``scheme.gradient``.

* ``standard``: the paper's eq. (6) with P_i as reference.
* ``minimum-pressure``: eq. (6) with P-hat_i (Koshizuka et al. 1998): every pair repulsive.
* ``cmps``: antisymmetric pair terms (Khayyer & Gotoh 2008), momentum-conserving.
* ``corrected``: P-hat form with the corrective matrix (GC; Khayyer & Gotoh 2011), first-order
  consistent.
"""

from __future__ import annotations

from typing import Callable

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


def corrected_gradient(pos, pressure, kind, nl, re, n0, work, out):
    p_hat = _p_hat(pos, pressure, kind, nl, re, work)
    ops.corrected_pressure_gradient(pos, pressure, p_hat, kind, nl.indptr, nl.indices, re, n0,
                                    out)


GRADIENTS: dict[str, Callable[..., None]] = {
    "standard": standard_gradient,
    "minimum-pressure": minimum_pressure_gradient,
    "cmps": cmps_gradient,
    "corrected": corrected_gradient,
}
