"""PPE source terms b_i (right-hand side of A P = b, with A = -Laplacian, scaled by rho).

The system solved is  -<Lap P>_i + rho kappa/dt^2 P_i = b_i  on inner particles, so every
source is written with the sign "compression gives positive pressure". A source is a function
of a :class:`SourceContext` returning b for every particle (only inner rows are used).

* ``standard``: the paper's eq. (9) with relaxation, b = rho gamma (n* - n0)/(dt^2 n0).
* ``tanaka-masunaga``: velocity divergence plus a small density term on n^k
  (Tanaka & Masunaga 2010; as in the Koshizuka-lab code, mps-notes 3.4).
* ``kondo-koshizuka``: second and first time differences of n plus a spring term
  (Kondo & Koshizuka 2011; mps-notes 3.5).
* ``khayyer-gotoh``: higher-order source HS (analytic Dn/Dt) with the error-compensating terms
  ECS (Khayyer & Gotoh 2009, 2011; mps-notes 3.6).
* ``truncation-aware`` and ``truncation-aware-density``: this project's remedy for the paper's
  cause (see :func:`truncation_aware_source`); the first measures the change over the step by
  the velocity divergence, the second by n* - n^k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .. import operators as ops


@dataclass
class SourceContext:
    number_density: np.ndarray  # n* at r* (number-density radius)
    n0: float  # n0 of the number-density radius
    dt: float
    density: float  # rho
    relaxation: float  # gamma of the chosen source
    # Fields used by the other sources; None where the stepper did not provide them.
    n_start: np.ndarray | None = None  # n^k at the start of the step
    n_previous: np.ndarray | None = None  # n^(k-1)
    neighbour_count: np.ndarray | None = None  # N* within the number-density radius
    full_count: int = 0  # N0 of the lattice
    pos: np.ndarray | None = None  # r*
    vel: np.ndarray | None = None  # u*
    indptr: np.ndarray | None = None
    indices: np.ndarray | None = None
    re_number_density: float = 0.0
    re_laplacian: float = 0.0
    n0_laplacian: float = 0.0
    rate_start: np.ndarray | None = None  # (Dn/Dt)^k at the start of the step
    kk_alpha: float = 1.0
    kk_beta: float = 1.0
    divergence: str = "standard"  # "corrected": the divergence with the corrective matrix
    kind: np.ndarray | None = None  # particle kinds (the corrected divergence reads them)


def _divergence(ctx: SourceContext) -> np.ndarray:
    """<div u*> at the Laplacian radius (as in the Koshizuka-lab code), standard or corrected."""
    div = np.empty_like(ctx.number_density)
    if ctx.divergence == "corrected":
        ops.corrected_velocity_divergence(ctx.pos, ctx.vel, ctx.kind, ctx.indptr, ctx.indices,
                                          ctx.re_laplacian, ctx.n0_laplacian, div)
    else:
        ops.velocity_divergence(ctx.pos, ctx.vel, ctx.indptr, ctx.indices, ctx.re_laplacian,
                                ctx.n0_laplacian, div)
    return div


def standard_source(ctx: SourceContext) -> np.ndarray:
    """Eq. (9) with relaxation: b_i = rho gamma (n*_i - n0) / (dt^2 n0)."""
    return (ctx.density * ctx.relaxation / (ctx.dt * ctx.dt * ctx.n0)) * (
        ctx.number_density - ctx.n0)


def tanaka_masunaga_source(ctx: SourceContext) -> np.ndarray:
    """b_i = -rho <div u*>_i / dt + gamma rho (n^k_i - n0)/(n0 dt^2)  (gamma = 0.01 in the
    Koshizuka-lab input; the divergence uses the Laplacian radius and its n0)."""
    div = _divergence(ctx)
    return (-ctx.density / ctx.dt) * div + (
        ctx.density * ctx.relaxation / (ctx.n0 * ctx.dt * ctx.dt)) * (ctx.n_start - ctx.n0)


def kondo_koshizuka_source(ctx: SourceContext) -> np.ndarray:
    """b_i = rho [alpha (n* - 2n^k + n^(k-1)) + beta (n^k - n^(k-1)) + gamma (n^k - n0)]
    / (dt^2 n0). With alpha = beta = 1 the first two terms are n* - n^k, the change of n over
    the step; gamma then corrects the accumulated density error (coefficients unverified)."""
    n_star, nk, nkm1 = ctx.number_density, ctx.n_start, ctx.n_previous
    return (ctx.density / (ctx.dt * ctx.dt * ctx.n0)) * (
        ctx.kk_alpha * (n_star - 2.0 * nk + nkm1) + ctx.kk_beta * (nk - nkm1)
        + ctx.relaxation * (nk - ctx.n0))


def khayyer_gotoh_source(ctx: SourceContext) -> np.ndarray:
    """HS + ECS. HS: b = rho/(n0 dt) (Dn/Dt)* with the analytic rate at r*, u*.
    ECS (added with the same sign convention): |(n^k - n0)/n0| rho/(n0 dt) (Dn/Dt)^k
    + |dt (Dn/Dt)^k / n0| rho/dt^2 (n^k - n0)/n0, i.e. rho/(n0 dt) [|e| (Dn/Dt)^k +
    |(Dn/Dt)^k| e] with e = (n^k - n0)/n0: the structure of mps-notes 3.6 and of OpenMps's
    ComputeErrorCorrection (which cites Khayyer & Gotoh 2011); the paper's print is not
    checked here."""
    rate = np.empty_like(ctx.number_density)
    ops.number_density_rate(ctx.pos, ctx.vel, ctx.indptr, ctx.indices, ctx.re_number_density,
                            rate)
    rho, dt, n0 = ctx.density, ctx.dt, ctx.n0
    hs = rho / (n0 * dt) * rate
    deviation = (ctx.n_start - n0) / n0
    ecs = (np.abs(deviation) * rho / (n0 * dt) * ctx.rate_start
           + np.abs(dt * ctx.rate_start / n0) * rho / (dt * dt) * deviation)
    return hs + ecs


def truncation_aware_source(ctx: SourceContext) -> np.ndarray:
    """The paper's cause, removed: near the free surface n < n0 because the kernel is cut by
    the surface, not because the fluid expanded, yet eq. (9) reads that deficit as tension.

    Split eq. (9)'s deficit n* - n0 into the change over the step, n* - n^k (compression or
    expansion happening now), and the deficit at the start of the step, n^k - n0:

        b = rho / (dt^2 n0) [ (n*_i - n^k_i) + gamma (n^k_i - n0) H_i ],

    with H_i = 1 where the kernel has full support (N*_i >= N0) and H_i = 0 where it is
    truncated (N*_i < N0). Inside the fluid this is eq. (9) with the density-error term relaxed
    by gamma (gamma = 1 gives eq. 9 exactly); at a truncated kernel the start-of-step deficit is
    geometry, not compression, and drives no pressure. A compressed truncated particle
    (n^k > n0) keeps its correction: H_i = 1 wherever n^k > n0.
    """
    full = (ctx.neighbour_count >= ctx.full_count) | (ctx.n_start > ctx.n0)
    return (ctx.density / (ctx.dt * ctx.dt * ctx.n0)) * (
        (ctx.number_density - ctx.n_start)
        + ctx.relaxation * (ctx.n_start - ctx.n0) * full)


def truncation_aware_divergence_source(ctx: SourceContext) -> np.ndarray:
    """The truncation-aware split with the change over the step measured by the velocity
    divergence (as Tanaka & Masunaga) instead of n* - n^k:
    b = -rho <div u*>/dt + rho gamma (n^k - n0) H_i / (dt^2 n0), H_i as in
    :func:`truncation_aware_source`."""
    div = _divergence(ctx)
    full = (ctx.neighbour_count >= ctx.full_count) | (ctx.n_start > ctx.n0)
    return (-ctx.density / ctx.dt) * div + (
        ctx.density * ctx.relaxation / (ctx.dt * ctx.dt * ctx.n0)) * (ctx.n_start - ctx.n0) * full


SOURCE_TERMS: dict[str, Callable[[SourceContext], np.ndarray]] = {
    "standard": standard_source,
    "tanaka-masunaga": tanaka_masunaga_source,
    "kondo-koshizuka": kondo_koshizuka_source,
    "khayyer-gotoh": khayyer_gotoh_source,
    "truncation-aware": truncation_aware_divergence_source,
    "truncation-aware-density": truncation_aware_source,
}

# Sources that need (Dn/Dt)^k at the start of the step.
NEEDS_START_RATE = {"khayyer-gotoh"}
# Sources that read n^k / n^(k-1): the stepper skips computing them for the others.
NEEDS_START_DENSITY = set(SOURCE_TERMS) - {"standard"}
