"""Per-step diagnostics of the fluid, computed in one compiled pass.

``neg_frac`` is the share of fluid particles whose raw PPE pressure (before any clamping) is
below zero: the metric of the target paper's Table 3 (mps-notes section 4.3).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .operators import FLUID, WALL

# Column order of diagnostics.csv; the first ten are the documented core columns.
COLUMNS = ("time", "step", "n_fluid", "front_x", "p_min", "p_max", "neg_frac", "ppe_iterations",
           "ppe_residual", "courant", "neg_frac_inner", "n_surface", "n_unconnected", "collisions",
           "n_outside", "neg_frac_with_walls")


@nb.njit(cache=True)
def fluid_summary(pos, vel, kind, pressure_raw, surface):
    """(n_fluid, front_x, p_min, p_max, n_negative, n_negative_inner, n_inner, max |u|,
    n_wall, n_negative_wall); the wall counts are of WALL particles (solved in the PPE)."""
    n, d = pos.shape
    count = 0
    front = -np.inf
    pmin = np.inf
    pmax = -np.inf
    neg = 0
    neg_inner = 0
    inner = 0
    umax2 = 0.0
    walls = 0
    neg_walls = 0
    for i in range(n):
        if kind[i] == WALL:
            walls += 1
            if pressure_raw[i] < 0.0:
                neg_walls += 1
        if kind[i] != FLUID:
            continue
        count += 1
        if pos[i, 0] > front:
            front = pos[i, 0]
        p = pressure_raw[i]
        pmin = min(pmin, p)
        pmax = max(pmax, p)
        if surface[i] == 0:
            inner += 1
            if p < 0.0:
                neg_inner += 1
        if p < 0.0:
            neg += 1
        u2 = 0.0
        for k in range(d):
            u2 += vel[i, k] * vel[i, k]
        umax2 = max(umax2, u2)
    return count, front, pmin, pmax, neg, neg_inner, inner, np.sqrt(umax2), walls, neg_walls


@nb.njit(cache=True)
def speed_and_outside(pos, vel, kind, lo, hi):
    """(index of the fastest fluid particle or -1, its speed, fluid particles outside the
    box lo..hi)."""
    n, d = pos.shape
    fastest = -1
    best = -1.0
    outside = 0
    for i in range(n):
        if kind[i] != FLUID:
            continue
        u2 = 0.0
        out = False
        for k in range(d):
            u2 += vel[i, k] * vel[i, k]
            if pos[i, k] < lo[k] or pos[i, k] > hi[k]:
                out = True
        if u2 > best:
            best = u2
            fastest = i
        if out:
            outside += 1
    return fastest, np.sqrt(max(best, 0.0)), outside


def diagnostics_row(particles, stats, dt: float, spacing: float,
                    summary: tuple | None = None) -> tuple:
    """One row of diagnostics.csv, in :data:`COLUMNS` order; ``summary`` is
    :func:`fluid_summary`'s result if already computed (the GPU step reduces it on the
    device)."""
    if summary is None:
        summary = fluid_summary(particles.position, particles.velocity, particles.kind,
                                particles.pressure_raw, particles.surface)
    count, front, pmin, pmax, neg, neg_inner, inner, umax, walls, neg_walls = summary
    frac = neg / count if count else 0.0
    frac_inner = neg_inner / inner if inner else 0.0
    # The paper does not say whether its Table 3 counts wall particles too (issue 14).
    frac_walls = (neg + neg_walls) / (count + walls) if count + walls else 0.0
    return (stats.time, stats.step, count, front, pmin, pmax, frac, stats.ppe_iterations,
            stats.ppe_residual, umax * dt / spacing, frac_inner, stats.n_surface,
            stats.unconnected, stats.collisions, stats.outside, frac_walls)
