"""Assembly of the pressure Poisson equation on the inner particles.

Matrix (mps-notes section 1.6, scaled by rho): for an inner particle i and every non-dummy
neighbour j with r_ij < re_lap,  A_ij = -a w_ij  (j inner)  and  A_ii += a w_ij, with
a = 2d/(lambda n0_lap); then A_ii += rho kappa/dt^2. Surface particles carry the Dirichlet value
P = 0 and are moved out of the system, so A is symmetric; it is positive definite once every
connected group of particles touches a Dirichlet particle. Groups that do not (a closed bubble
of inner particles, a droplet with full support) get their diagonal doubled, as in mps.c
(checkBoundaryCondition / increaseDiagonalTerm), which keeps the system non-singular.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import scipy.sparse as sp

from ..operators import DUMMY, squared_distance, weight


@nb.njit(cache=True)
def _inner_rows(kind, surface):
    n = kind.shape[0]
    row_of = np.full(n, -1, dtype=np.int64)
    count = 0
    for i in range(n):
        if kind[i] != DUMMY and surface[i] == 0:
            row_of[i] = count
            count += 1
    inner = np.empty(count, dtype=np.int64)
    for i in range(n):
        if row_of[i] >= 0:
            inner[row_of[i]] = i
    return row_of, inner


@nb.njit(cache=True)
def _connected_to_surface(pos, kind, surface, indptr, indices, re):
    """Flood fill from every surface particle through non-dummy neighbours within re."""
    n, d = pos.shape
    reached = np.zeros(n, dtype=np.bool_)
    queue = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for i in range(n):
        if kind[i] != DUMMY and surface[i] == 1:
            reached[i] = True
            queue[tail] = i
            tail += 1
    while head < tail:
        i = queue[head]
        head += 1
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if reached[j] or kind[j] == DUMMY:
                continue
            r2 = squared_distance(pos, i, j)
            if r2 < re * re:
                reached[j] = True
                queue[tail] = j
                tail += 1
    return reached


@nb.njit(cache=True, parallel=True)
def _row_counts(pos, kind, row_of, inner, indptr, indices, re):
    nrow = inner.shape[0]
    d = pos.shape[1]
    counts = np.zeros(nrow, dtype=np.int64)
    for r in nb.prange(nrow):
        i = inner[r]
        c = 1
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if row_of[j] < 0:
                continue
            # The same test as _fill_rows: a pair counts only where its weight is non-zero
            # (coincident particles and pairs at r = re get w = 0 and no matrix entry).
            if weight(np.sqrt(squared_distance(pos, i, j)), re) > 0.0:
                c += 1
        counts[r] = c
    return counts


@nb.njit(cache=True, parallel=True)
def _fill_rows(pos, kind, row_of, inner, indptr, indices, re, coef, diag_extra, reached,
               a_ptr, a_col, a_val):
    nrow = inner.shape[0]
    d = pos.shape[1]
    for r in nb.prange(nrow):
        i = inner[r]
        start = a_ptr[r]
        m_out = start + 1
        diag = 0.0
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if kind[j] == DUMMY:
                continue
            r2 = squared_distance(pos, i, j)
            w = weight(np.sqrt(r2), re)
            if w == 0.0:
                continue
            diag += coef * w
            if row_of[j] >= 0:
                a_col[m_out] = row_of[j]
                a_val[m_out] = -coef * w
                m_out += 1
        diag += diag_extra
        if not reached[i]:
            diag *= 2.0
        a_col[start] = r
        a_val[start] = diag


@dataclass
class PPESystem:
    matrix: sp.csr_matrix
    inner: np.ndarray  # particle index of each row
    unconnected: int  # inner particles without a path to a Dirichlet particle


def assemble_ppe(pos, kind, surface, indptr, indices, re_lap, n0_lap, lam, density,
                 compressibility, dt) -> PPESystem:
    d = pos.shape[1]
    coef = 2.0 * d / (lam * n0_lap)
    diag_extra = density * compressibility / (dt * dt)
    row_of, inner = _inner_rows(kind, surface)
    reached = _connected_to_surface(pos, kind, surface, indptr, indices, re_lap)
    counts = _row_counts(pos, kind, row_of, inner, indptr, indices, re_lap)
    a_ptr = np.zeros(inner.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=a_ptr[1:])
    a_col = np.empty(a_ptr[-1], dtype=np.int64)
    a_val = np.empty(a_ptr[-1], dtype=np.float64)
    _fill_rows(pos, kind, row_of, inner, indptr, indices, re_lap, coef, diag_extra, reached,
               a_ptr, a_col, a_val)
    nrow = inner.shape[0]
    matrix = sp.csr_matrix((a_val, a_col.astype(np.int32), a_ptr.astype(np.int32)),
                           shape=(nrow, nrow))
    matrix.has_sorted_indices = False
    matrix.sort_indices()
    unconnected = int(nrow - np.count_nonzero(reached[inner])) if nrow else 0
    return PPESystem(matrix=matrix, inner=inner, unconnected=unconnected)
