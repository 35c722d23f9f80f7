"""Assembly of the pressure Poisson equation on the inner particles.

Matrix (mps-notes section 1.6, scaled by rho): for an inner particle i and every non-dummy
neighbour j with r_ij < re_lap,  A_ij = -a w_ij  (j inner)  and  A_ii += a w_ij, with
a = 2d/(lambda n0_lap); then A_ii += rho kappa/dt^2. With the higher-order Laplacian (HL; Khayyer &
Gotoh 2010, Appl. Ocean Res. 32, 124-131, for 2D; Khayyer & Gotoh 2012, Appl. Ocean Res. 37,
120-126, for 3D) a w_ij is replaced by (5 - d) re / (n0_lap r_ij^3): the second radial derivative
of w = re/r - 1 combined with its first, 3 re/r^3 in 2D and 2 re/r^3 in 3D (the same
coefficient as OpenMps's MPS_HL; mps-notes 3.6). Surface particles carry the Dirichlet value
P = 0: their rows are the identity and they are decoupled from the rest, so A is symmetric; it is positive definite once every
connected group of particles touches a Dirichlet particle. Groups that do not (a closed bubble
of inner particles, a droplet with full support) get their diagonal doubled, as in mps.c
(checkBoundaryCondition / increaseDiagonalTerm), which keeps the system non-singular.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import scipy.sparse as sp

from ..lattice import higher_order_laplacian_sum
from .. import operators as _ops
from ..operators import DUMMY, kernel, squared_distance, team_count, team_first
from .multigrid import CSR

PARALLEL = False  # each variant of a kernel sees its own value (see operators.Kernel)
PARTS_MIN_ROWS = 4096  # fewer rows: one thread fills them (a parallel region's start and the
                       # moves cost more than the second thread gains)


@nb.njit(cache=True, inline="always")
def _spread(pos, kind, reached, indptr, indices, re2, i, turn, hi, queue, tail):
    """Mark i's unmarked non-dummy neighbours closer than sqrt(re2); queue those below
    ``turn`` or from ``hi`` on. Returns the queue's new length."""
    for m in range(indptr[i], indptr[i + 1]):
        j = indices[m]
        if reached[j] or kind[j] == DUMMY:
            continue
        if squared_distance(pos, i, j) < re2:
            reached[j] = True
            if j < turn or j >= hi:
                queue[tail] = j
                tail += 1
    return tail


@nb.njit(cache=True)
def _pass_and_flood(pos, kind, reached, indptr, indices, re2, lo, hi, queue):
    """Spread ``reached`` from the particles lo..hi-1 through non-dummy neighbours closer
    than sqrt(re2): one pass over them in index order, in which a particle reached by its turn
    spreads to its neighbours, then a breadth-first flood (``queue``, room for n) from each
    particle this call marked whose turn it will not get here: one of lower index than the
    particle that reached it, or one outside lo..hi (another part's pass, run at the same time,
    may be past it). Every particle marked by the seeds or by a pass thus spreads once, in its
    pass or from a queue, so the parts together give the flood's closure."""
    n = pos.shape[0]
    tail = 0
    for i in range(lo, hi):
        if reached[i]:
            tail = _spread(pos, kind, reached, indptr, indices, re2, i, i, hi, queue, tail)
    head = 0
    while head < tail:  # (every particle marked here is queued: turn n)
        tail = _spread(pos, kind, reached, indptr, indices, re2, queue[head], n, hi, queue,
                       tail)
        head += 1


@nb.njit(cache=True)
def _seeds(kind, surface):
    n = kind.shape[0]
    reached = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if kind[i] != DUMMY and surface[i] == 1:
            reached[i] = True
    return reached


@nb.njit(cache=True)
def _connected_to_surface(pos, kind, surface, indptr, indices, re):
    """Flood fill from every surface particle through non-dummy neighbours within re
    (:func:`_pass_and_flood` over all particles).

    Most particles spread in the pass in index order, which reads the neighbour lists and
    positions in memory order; the lattice order of the cases puts most neighbours of a
    particle close in index, so the queue is short: an eighth of the particles in the
    million-particle column, where the fill took 16 ms against 104 ms for a breadth-first
    flood of every particle from the surface (the same set; benchmarks/flood_fill.py)."""
    reached = _seeds(kind, surface)
    queue = np.empty(pos.shape[0], dtype=np.int32)
    _pass_and_flood(pos, kind, reached, indptr, indices, re * re, 0, pos.shape[0], queue)
    return reached


@kernel
def _connected_in_queues(pos, kind, surface, indptr, indices, re, queue):
    """:func:`_connected_to_surface` on several threads: the particles are cut into one
    contiguous part per row of ``queue`` (parts x particles), and each thread runs
    :func:`_pass_and_flood` over its part with a queue of its own. All share ``reached``: a
    thread that reads a particle as not yet reached while another marks it may queue it too,
    so a particle is at worst visited twice; none is missed, since whoever marks it queues it
    or reaches it in its pass. The reached set is the flood's closure whatever the order, so
    the result is the one-thread fill's. (Each thread marks a particle at most once, so a row
    of ``queue`` never overflows.)"""
    n = pos.shape[0]
    reached = _seeds(kind, surface)
    parts = queue.shape[0]
    re2 = re * re
    for q in nb.prange(parts):
        _pass_and_flood(pos, kind, reached, indptr, indices, re2, q * n // parts,
                        (q + 1) * n // parts, queue[q])
    return reached


@nb.njit(cache=True)
def solved_rows(kind):
    """Row of each particle in the PPE system (-1 for dummies) and the particle of each row.
    Depends on the particle kinds only, so it is computed once per run."""
    n = kind.shape[0]
    row_of = np.empty(n, dtype=np.int32)  # np.empty and a loop: np.full compiles slowly
    count = 0
    for i in range(n):
        row_of[i] = -1
        if kind[i] != DUMMY:
            row_of[i] = count
            count += 1
    particle = np.empty(count, dtype=np.int32)
    for i in range(n):
        if row_of[i] >= 0:
            particle[row_of[i]] = i
    return row_of, particle


@nb.njit(cache=True, inline="always")
def row_entries_at(pos, surface, row_of, indptr, indices, re2, i):
    """Entries of particle i's PPE row: the diagonal, and where i is inner, one per inner
    neighbour with a non-zero weight. Shared with the GPU step (mpsflow.gpu.kernels)."""
    c = 1
    if surface[i] == 0:
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if row_of[j] < 0 or surface[j] != 0:
                continue
            # The same test as _fill_rows: a pair counts only where its weight is non-zero
            # (coincident particles and pairs at r = re get w = 0 and no matrix entry),
            # i.e. where 0 < r^2 < re^2.
            r2 = squared_distance(pos, i, j)
            if r2 > 0.0 and r2 < re2:
                c += 1
    return c


@kernel
def _row_counts(pos, surface, row_of, particle, indptr, indices, re):
    """The entries of each row, :func:`row_entries_at`'s count written out in the loop: called
    through the inlined helper the count took 257 against 92 us at 4,640 particles, one thread
    (``benchmarks/pair_loop_forms.py``); the GPU step keeps the helper."""
    nrow = particle.shape[0]
    re2 = re * re
    counts = np.zeros(nrow, dtype=np.int32)
    # The rows are dealt to teams (operators.TEAMS): the fluid rows, with their full
    # neighbourhoods, come first, the sparser wall rows after them.
    teams, blocks, size = team_count(PARALLEL, nrow)
    for t in nb.prange(teams):
        for blk in range(team_first(t), blocks, teams):
            for r in range(blk * size, min(nrow, (blk + 1) * size)):
                i = particle[r]
                c = 1
                if surface[i] == 0:
                    for m in range(indptr[i], indptr[i + 1]):
                        j = indices[m]
                        if row_of[j] < 0 or surface[j] != 0:
                            continue
                        r2 = squared_distance(pos, i, j)
                        if r2 > 0.0 and r2 < re2:  # the test of row_entries_at, _fill_rows
                            c += 1
                counts[r] = c
    return counts


@kernel
def _fill_rows(pos, kind, surface, row_of, particle, indptr, indices, re, coef, diag_extra,
               dirichlet_diag, reached, higher_order, a_ptr, a_col, a_val):
    """Rows in ascending column order (the neighbour lists are sorted), diagonal included.
    The pair weight is w_ij (eq. 4), or re/r_ij^3 with ``higher_order`` (HL)."""
    nrow = particle.shape[0]
    re2 = re * re
    teams, blocks, size = team_count(PARALLEL, nrow)  # dealt as in _row_counts
    for t in nb.prange(teams):
        for blk in range(team_first(t), blocks, teams):
            for r in range(blk * size, min(nrow, (blk + 1) * size)):
                i = particle[r]
                start = a_ptr[r]
                if surface[i] != 0:  # Dirichlet row: P_i = 0
                    a_col[start] = r
                    a_val[start] = dirichlet_diag
                    continue
                m_out = start
                diag_at = -1
                diag = 0.0
                for m in range(indptr[i], indptr[i + 1]):
                    j = indices[m]
                    if kind[j] == DUMMY:
                        continue
                    r2 = squared_distance(pos, i, j)
                    if not (r2 > 0.0 and r2 < re2):  # exactly the test of _row_counts
                        continue
                    if higher_order:
                        # HL: (5 - d) re / (n0 r^3), with coef = (5 - d) / n0
                        w = re / (r2 * np.sqrt(r2))
                    else:
                        w = max(re / np.sqrt(r2) - 1.0, 0.0)  # eq. (4)
                    diag += coef * w
                    if surface[j] == 0:
                        if diag_at < 0 and j > i:
                            diag_at = m_out
                            m_out += 1
                        a_col[m_out] = row_of[j]
                        a_val[m_out] = -coef * w
                        m_out += 1
                if diag_at < 0:
                    diag_at = m_out
                diag += diag_extra
                if not reached[i]:
                    diag *= 2.0
                a_col[diag_at] = r
                a_val[diag_at] = diag


@nb.njit(cache=True)
def _fill_row_range(pos, kind, surface, row_of, particle, indptr, indices, re, coef,
                    diag_extra, dirichlet_diag, reached, higher_order, a_ptr, a_col, a_val,
                    lo, hi, start, cap):
    """Rows lo .. hi - 1 in one pass, each written where the last ended, from entry ``start``
    on and never at or past entry ``cap``; a_ptr[r + 1] is the end of row r (a_ptr[lo] is the
    caller's). The same entries in the same order as :func:`_fill_rows`, so no counting pass
    (:func:`_row_counts`) is needed. Returns the end, or -1 where a row might not fit (the
    caller then counts first). The test is on the row's bound, 1 + its neighbour count, so the
    loop over the pairs has none.

    The row body is :func:`_fill_rows`'s, written out again: shared through a row helper
    inlined by Numba, the one pass took 46 against 16 us at 584 particles and 512 against
    205 us at 4,640 (``benchmarks/pair_loop_forms.py``; see operators.SHARED_SUMS)."""
    re2 = re * re
    end = start
    for r in range(lo, hi):
        i = particle[r]
        start = end
        if start + 1 + (indptr[i + 1] - indptr[i]) > cap:
            return -1
        if surface[i] != 0:  # Dirichlet row: P_i = 0
            a_col[start] = r
            a_val[start] = dirichlet_diag
            end = start + 1
            a_ptr[r + 1] = end
            continue
        m_out = start
        diag_at = -1
        diag = 0.0
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if kind[j] == DUMMY:
                continue
            r2 = squared_distance(pos, i, j)
            if not (r2 > 0.0 and r2 < re2):
                continue
            if higher_order:
                w = re / (r2 * np.sqrt(r2))
            else:
                w = max(re / np.sqrt(r2) - 1.0, 0.0)
            diag += coef * w
            if surface[j] == 0:
                if diag_at < 0 and j > i:
                    diag_at = m_out
                    m_out += 1
                a_col[m_out] = row_of[j]
                a_val[m_out] = -coef * w
                m_out += 1
        if diag_at < 0:
            diag_at = m_out
            m_out += 1
        diag += diag_extra
        if not reached[i]:
            diag *= 2.0
        a_col[diag_at] = r
        a_val[diag_at] = diag
        end = m_out
        a_ptr[r + 1] = end
    return end


@nb.njit(cache=True)
def _fill_rows_once(pos, kind, surface, row_of, particle, indptr, indices, re, coef,
                    diag_extra, dirichlet_diag, reached, higher_order, a_ptr, a_col, a_val):
    """The one-thread assembly in one pass (:func:`_fill_row_range` over every row). Returns
    the entry count, or -1 where a row might not fit in the arrays."""
    a_ptr[0] = 0
    return _fill_row_range(pos, kind, surface, row_of, particle, indptr, indices, re, coef,
                           diag_extra, dirichlet_diag, reached, higher_order, a_ptr, a_col,
                           a_val, 0, particle.shape[0], 0, a_col.shape[0])


@kernel
def _fill_rows_in_parts(pos, kind, surface, row_of, particle, indptr, indices, re, coef,
                        diag_extra, dirichlet_diag, reached, higher_order, a_ptr, a_col, a_val,
                        split, region):
    """The one-pass assembly on several threads: part k fills rows split[k] .. split[k+1] - 1
    into entries region[k] .. region[k+1] - 1 (:func:`_fill_row_range`), the parts at once;
    then the parts are moved down, one after another, to follow each other. The same arrays
    as :func:`_fill_rows_once` (and so as :func:`_fill_rows`). Returns the entry count, or -1
    where a part's rows might not fit in its region.

    Why: on two threads the counting pass and the fill together took as long as the one-pass
    fill on one (11.5 against 11.3 ms a step at 109,346 particles in 3D); the moves cost one
    copy of the entries after the first part."""
    parts = split.shape[0] - 1
    ends = np.empty(parts, dtype=np.int64)
    for k in nb.prange(parts):
        ends[k] = _fill_row_range(pos, kind, surface, row_of, particle, indptr, indices, re,
                                  coef, diag_extra, dirichlet_diag, reached, higher_order,
                                  a_ptr, a_col, a_val, split[k], split[k + 1], region[k],
                                  region[k + 1])
    for k in range(parts):
        if ends[k] < 0:
            return -1
    a_ptr[0] = 0
    cur = ends[0]
    for k in range(1, parts):
        src = region[k]
        count = ends[k] - src
        for m in range(count):  # forward: the destination never lies above the source
            a_col[cur + m] = a_col[src + m]
            a_val[cur + m] = a_val[src + m]
        shift = src - cur
        for r in range(split[k], split[k + 1]):
            a_ptr[r + 1] -= shift
        cur += count
    return cur


def _parts_of(a_ptr: np.ndarray, nrow: int, capacity: int, parts: int):
    """Rows and regions of :func:`_fill_rows_in_parts`: the rows cut where the last step's
    matrix (``a_ptr``, still in the buffers) had equal shares of the entries, and each part's
    region the same share of the arrays' capacity (a quarter more than last step's entries,
    AssemblyBuffers.take), so every part has the same room to grow."""
    last = int(a_ptr[nrow])
    targets = (last * np.arange(parts + 1)) // parts
    split = np.searchsorted(a_ptr[: nrow + 1], targets).astype(np.int64)
    split[0], split[-1] = 0, nrow
    split = np.maximum.accumulate(split)
    region = (capacity * a_ptr[split].astype(np.float64) / max(last, 1)).astype(np.int64)
    region[0], region[-1] = 0, capacity
    return split, np.maximum.accumulate(region)


@nb.njit(cache=True)
def _inner_rows(surface, particle, reached):
    """(rows of the inner particles, how many of them have no path to a Dirichlet particle),
    in one pass instead of five NumPy calls (a small case's step pays for each)."""
    nrow = particle.shape[0]
    rows = np.empty(nrow, dtype=np.int64)
    count = 0
    unconnected = 0
    for r in range(nrow):
        i = particle[r]
        if surface[i] == 0:
            rows[count] = r
            count += 1
            if not reached[i]:
                unconnected += 1
    return rows[:count], unconnected


@dataclass
class PPESystem:
    """The PPE over every non-dummy particle, in CSR arrays (uint32 indices).

    Surface particles keep their row, diagonal only, with a zero right-hand side (the
    Dirichlet condition P = 0) and no coupling to the other rows, so the system has the same
    size at every step and the multigrid preconditioner can be reused across steps. The inner
    rows alone form the matrix of mps-notes section 1.6 (:attr:`inner_matrix`)."""

    indptr: np.ndarray
    columns: np.ndarray
    values: np.ndarray
    particle: np.ndarray  # particle index of each row
    inner_rows: np.ndarray  # rows of the inner (non-surface) particles
    unconnected: int  # inner particles without a path to a Dirichlet particle

    @property
    def csr(self) -> CSR:
        """The arrays as the compiled solvers take them (no copy)."""
        return CSR(self.indptr, self.columns, self.values)

    @property
    def matrix(self) -> sp.csr_matrix:
        """A SciPy copy (int32 indices), for the SciPy solvers and for inspection."""
        m = self.csr.to_scipy()
        m.has_canonical_format = True
        return m

    @property
    def inner(self) -> np.ndarray:
        """Particle index of each inner row."""
        return self.particle[self.inner_rows]

    @property
    def inner_matrix(self) -> sp.csr_matrix:
        rows = self.inner_rows
        return self.matrix[rows][:, rows].tocsr()


class AssemblyBuffers:
    """Arrays of the PPE kept from one step to the next. Allocating the matrix afresh each step
    costs page faults on first touch (the kernel zeroes every page: about 3 ms a step at 57,000
    particles, serial), since large blocks are mapped fresh (see
    ``simulation.release_freed_memory_promptly``). The value and column arrays grow by a
    quarter when a step needs more; a system assembled into them is valid until the next
    assembly."""

    def __init__(self):
        self.indptr = np.zeros(0, dtype=np.uint32)
        self.columns = np.zeros(0, dtype=np.uint32)
        self.values = np.zeros(0)
        self._queue = np.zeros((0, 0), dtype=np.int32)

    def queue(self, queues: int, n: int) -> np.ndarray:
        """The flood fill's queues on several threads (:func:`_connected_in_queues`)."""
        if self._queue.shape != (queues, n):
            self._queue = np.empty((queues, n), dtype=np.int32)
        return self._queue

    def rows(self, nrow: int) -> np.ndarray:
        if self.indptr.shape[0] != nrow + 1:
            self.indptr = np.zeros(nrow + 1, dtype=np.uint32)
        return self.indptr

    def take(self, nrow: int, nnz: int, headroom: int = 0):
        """Arrays for ``nnz`` entries; the value and column arrays hold at least ``headroom``
        more (the one-pass assembly needs room for a row's bound past the last entry)."""
        self.rows(nrow)
        if self.columns.shape[0] < nnz + headroom:
            capacity = int(1.25 * nnz) + 16 + headroom
            self.columns = np.empty(capacity, dtype=np.uint32)
            self.values = np.empty(capacity)
        return self.indptr, self.columns[:nnz], self.values[:nnz]


def assemble_ppe(pos, kind, surface, indptr, indices, re_lap, n0_lap, lam, density,
                 compressibility, dt, rows=None, buffers: AssemblyBuffers | None = None,
                 laplacian: str = "standard", spacing: float | None = None,
                 reached: np.ndarray | None = None) -> PPESystem:
    """Assemble the PPE; ``rows`` is :func:`solved_rows` (computed here if not given), and
    ``buffers`` the arrays to assemble into (fresh ones if not given). ``laplacian`` is
    "standard" (eq. 7) or "higher-order" (HL, which needs the lattice ``spacing`` l0 for the
    diagonal given to Dirichlet rows). ``reached`` marks the particles with a path to a Dirichlet
    particle (found here if not given; over several ranks the path may cross a cut, and
    :mod:`mpsflow.parallel` finds it).
    The neighbour lists must be sorted by index (as :mod:`mpsflow.neighbors` builds them)."""
    d = pos.shape[1]
    higher_order = laplacian == "higher-order"
    if laplacian not in ("standard", "higher-order"):
        raise ValueError(f"unknown Laplacian model {laplacian!r}")
    coef = (5.0 - d) / n0_lap if higher_order else 2.0 * d / (lam * n0_lap)
    diag_extra = density * compressibility / (dt * dt)
    row_of, particle = solved_rows(kind) if rows is None else rows
    buffers = buffers or AssemblyBuffers()
    threads = _ops._thread_count()
    if reached is None:
        if threads > 1 and pos.shape[0] >= PARTS_MIN_ROWS:
            reached = _connected_in_queues(pos, kind, surface, indptr, indices, re_lap,
                                           buffers.queue(threads, pos.shape[0]))
        else:
            reached = _connected_to_surface(pos, kind, surface, indptr, indices, re_lap)
    nrow = particle.shape[0]
    # Dirichlet rows get the diagonal of a fully supported inner row rather than 1: a particle
    # that changes between surface and inner then keeps the scale of its row, and a multigrid
    # hierarchy built before the change stays a good preconditioner after it.
    if higher_order:
        full = higher_order_laplacian_sum(re_lap / spacing, d) / (spacing * spacing)
        dirichlet_diag = coef * full + diag_extra
    else:
        dirichlet_diag = coef * n0_lap + diag_extra
    nnz = -1
    if buffers.columns.shape[0] > 0:
        # One pass into the arrays of the last step (the counting pass is a tenth of a small
        # case's step); a step that needs more room counts first below. On several threads
        # the rows are cut into one part per thread where the last step's matrix (still in
        # the buffers when the row count is the same) had equal shares of the entries.
        same_rows = buffers.indptr.shape[0] == nrow + 1
        a_ptr = buffers.rows(nrow)
        if threads == 1 or nrow < PARTS_MIN_ROWS or not same_rows:
            nnz = _fill_rows_once(pos, kind, surface, row_of, particle, indptr, indices,
                                  re_lap, coef, diag_extra, dirichlet_diag, reached,
                                  higher_order, a_ptr, buffers.columns, buffers.values)
        else:
            split, region = _parts_of(a_ptr, nrow, buffers.columns.shape[0], threads)
            nnz = _fill_rows_in_parts(pos, kind, surface, row_of, particle, indptr, indices,
                                      re_lap, coef, diag_extra, dirichlet_diag, reached,
                                      higher_order, a_ptr, buffers.columns, buffers.values,
                                      split, region)
        if nnz >= 0:
            a_col, a_val = buffers.columns[:nnz], buffers.values[:nnz]
    if nnz < 0:
        counts = _row_counts(pos, surface, row_of, particle, indptr, indices, re_lap)
        nnz = int(counts.sum(dtype=np.int64))
        # Room for the widest row past the last entry: the next step's one pass then fits
        # unless the matrix itself grew.
        widest = int(np.max(np.diff(indptr))) + 1 if indptr.shape[0] > 1 else 1
        a_ptr, a_col, a_val = buffers.take(nrow, nnz, widest)
        a_ptr[0] = 0
        np.cumsum(counts, out=a_ptr[1:])
        _fill_rows(pos, kind, surface, row_of, particle, indptr, indices, re_lap, coef,
                   diag_extra, dirichlet_diag, reached, higher_order, a_ptr, a_col, a_val)
    inner_rows, unconnected = _inner_rows(surface, particle, reached)
    return PPESystem(indptr=a_ptr, columns=a_col, values=a_val, particle=particle,
                     inner_rows=inner_rows, unconnected=unconnected)
