"""Classical algebraic multigrid over MPI ranks: the one-process hierarchy of
:mod:`mpsflow.pressure.multigrid`, distributed by rows (``solver.mpi_method = "cg-amg"``).

Each rank coarsens the block of its own rows and columns with the one-process set-up
(Ruge-Stuben splitting and classical interpolation from PyAMG's kernels), with one change:
every row coupled to another rank's rows stays a coarse point (:func:`_interpolation`). The
interpolation P is then block diagonal over the ranks, and the Galerkin operator P^T A P of
the whole matrix has two kinds of blocks: a rank's own block P_i^T A_ii P_i, computed
locally, and the couplings across the cuts P_i^T A_ij P_j, computed from the rows of P_j that
the owners send for the ghost columns of each level. Every level is the Galerkin operator of
the whole matrix, as on one process.

The rows at the cuts do not coarsen, so the levels stop shrinking once they are most of a
level (or at ``COARSEST_ROWS`` rows over all ranks); that coarsest level of all ranks is then
gathered onto every rank as one sparse matrix, which each rank factors (SuperLU) and solves
alike (agglomeration, as hypre and GAMG gather their coarse levels onto fewer processes;
above ``COARSE_DIRECT_ROWS`` rows, one V-cycle of the one-process hierarchy built on it).

The cycle is the one-process V(1,1) cycle, with Gauss-Seidel hybrid across the ranks as it is
across the threads' row blocks on one process: each rank sweeps its rows with the other
ranks' values of before the sweep (exchanged first), forward before restriction and backward
after prolongation, which keeps the cycle symmetric and CG applicable. As on one process the
cycle runs in float64 or, with ``solver.cycle_precision = "float32"``, in float32 (stored
levels, vectors and the values its exchanges carry); CG runs in float64. Per cycle a level
exchanges ghost values twice (for the residual after the pre-smoothing, and before the
post-smoothing); the coarsest level is one all-gather.

Limits: the gathered coarsest level holds the rows at every cut (in 2D about the column's
height in spacings times a few layers per cut), so with many ranks it grows with their count,
and every rank solves it; beyond some tens of ranks it would have to be coarsened further
across the ranks.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..config import SolverSettings
from ..pressure.multigrid import (CSR, Hierarchy, _diagonal, _forward_sweep_from_zero,
                                  _hybrid_gauss_seidel, _matvec, _residual)

# Coarsening stops when the levels hold this many rows over all ranks, when a level keeps
# more than STALLED of the rows of the one before on some rank (the rows at the cuts stay
# coarse), after MAX_LEVELS levels, or at a level of at most ``gather_rows`` rows over all
# ranks (solver.mpi_gather_rows) where the rows coupled across the cuts are more than
# CUT_SHARE of some rank's rows: there the hybrid Gauss-Seidel sweep treats those rows as
# Jacobi does, a poor smoother, and the exact solve of the gathered level costs less than the
# iterations it saves. On the million-particle column on 2 ranks (benchmarks/mpi_scaling.py)
# CG took 7.4 iterations a step with the levels coarsened down to 3,134 rows, and 6.0 (one
# process: 5.9) with 18,349 rows gathered.
COARSEST_ROWS = 512
STALLED = 0.75
MAX_LEVELS = 12
GATHER_ROWS = SolverSettings.model_fields["mpi_gather_rows"].default
CUT_SHARE = 0.05
# ... and only where the gathered level's LU factors hold at most GATHER_FILL times the finest
# level's entries per rank (the mean over the ranks): a V-cycle passes over those entries
# about six times, the factored solve once over its factors. Measured on 2 ranks: the
# million-particle column's 18,131 gathered rows have factors of 0.45 times a rank's finest
# entries (gathered: 6.0 CG iterations a step instead of 7.4); the 56,864-particle dam break's
# 14,303 rows 7.9 times, and the 109,346-particle 3D dam break's 13,612 rows 28 times (its
# step took 215 ms with them gathered against 110 ms with the levels coarsened on,
# benchmarks/mpi_profile.py --size 3d:0.01); those two coarsen on.
GATHER_FILL = 1.0
COARSE_DIRECT_ROWS = 50_000  # the gathered coarsest level is factored up to this size
# The rule that keeps cg-amg as good as one process's hierarchy (see _interpolation); False
# only to measure what it does (tests/mpi/amg_check.py).
KEEP_CUT_ROWS_COARSE = True
THETA = 0.25  # classical strength threshold, as on one process


class IndexHalo:
    """The values of a distributed vector at other ranks' indices: ``needed`` are global
    indices (sorted, none of this rank's), ``offsets`` every rank's first index (size + 1
    values). :meth:`fetch` returns their current values in ``needed``'s order (one
    all-to-all)."""

    # Totals over every IndexHalo of this process (the step's traffic, mpi_scaling.py).
    bytes_sent = 0
    fetches = 0

    def __init__(self, comm, offsets: np.ndarray, needed: np.ndarray):
        self.comm = comm
        size = comm.Get_size()
        needed = np.asarray(needed, dtype=np.int64)
        owner = np.searchsorted(offsets, needed, side="right") - 1
        self.recv_counts = np.bincount(owner, minlength=size).astype(np.int64)
        requests = [needed[owner == r] - offsets[r] for r in range(size)]
        asked = comm.alltoall(requests)
        self.send_index = np.concatenate([np.asarray(a, dtype=np.int64) for a in asked]) \
            if asked else np.zeros(0, dtype=np.int64)
        self.send_counts = np.array([len(a) for a in asked], dtype=np.int64)
        self.send_displ = np.concatenate([[0], np.cumsum(self.send_counts)[:-1]])
        self.recv_displ = np.concatenate([[0], np.cumsum(self.recv_counts)[:-1]])
        self.n = needed.shape[0]
        self._send = {}  # a send buffer per dtype of x

    def fetch(self, x: np.ndarray) -> np.ndarray:
        """The values in x's dtype (float64 or float32)."""
        kind = _mpi_type(x.dtype)
        send = self._send.get(x.dtype)
        if send is None:
            send = self._send[x.dtype] = np.empty(self.send_index.shape[0], x.dtype)
        np.take(x, self.send_index, out=send)
        out = np.empty(self.n, x.dtype)
        self.comm.Alltoallv([send, (self.send_counts, self.send_displ), kind],
                            [out, (self.recv_counts, self.recv_displ), kind])
        IndexHalo.bytes_sent += send.nbytes
        IndexHalo.fetches += 1
        return out


def _offsets(comm, n: int) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(comm.allgather(int(n)))]).astype(np.int64)


def _compact(m: sp.csr_matrix) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray]:
    """(rows with entries, those rows with columns renumbered 0.. over the columns present,
    the columns present): a coupling block kept only where it is not empty."""
    m = sp.csr_matrix(m)
    m.eliminate_zeros()
    rows = np.flatnonzero(np.diff(m.indptr)).astype(np.int64)
    kept = m[rows]
    columns, local = np.unique(kept.indices, return_inverse=True)
    compact = sp.csr_matrix((kept.data, local.astype(np.int32), kept.indptr),
                            shape=(rows.shape[0], columns.shape[0]))
    return rows, compact, columns.astype(np.int64)


class _Coupling:
    """A level's couplings to other ranks' rows: the rows that have any, their entries on
    compact ghost columns, and the halo that brings those columns' values."""

    def __init__(self, comm, offsets, rows, block, columns):
        self.rows, self.block, self.columns = rows, block, columns
        self.halo = IndexHalo(comm, offsets, columns)

    def rounded(self, dtype) -> "_Coupling":
        """The same coupling (the same halo) with its entries in ``dtype``."""
        twin = object.__new__(_Coupling)
        twin.rows, twin.columns, twin.halo = self.rows, self.columns, self.halo
        twin.block = self.block.astype(dtype)
        return twin

    @classmethod
    def from_global(cls, comm, offsets, m: sp.csr_matrix) -> "_Coupling":
        rows, block, columns = _compact(m)
        return cls(comm, offsets, rows, block, columns)

    def subtract(self, x: np.ndarray, b: np.ndarray) -> None:
        """b[rows] -= A_off x_ghost, the ghosts' values fetched from their owners."""
        ghosts = self.halo.fetch(x)
        if self.rows.shape[0]:
            b[self.rows] -= self.block @ ghosts


def _owners_rows(comm, offsets, p: sp.csr_matrix, coarse_offset: int,
                 wanted: np.ndarray, coarse_total: int) -> sp.csr_matrix:
    """The rows ``wanted`` (global fine indices of other ranks, sorted) of the block-diagonal
    P, with global coarse columns: each owner sends its rows of P, its columns shifted by its
    coarse offset. ``wanted`` is sorted and the owners hold consecutive ranges, so the rows
    come back in rank order = ``wanted``'s order."""
    size = comm.Get_size()
    owner = np.searchsorted(offsets, wanted, side="right") - 1
    asked = comm.alltoall([wanted[owner == r] - offsets[r] for r in range(size)])
    replies = []
    for local in asked:
        rows = p[np.asarray(local, dtype=np.int64)]
        rows.indices = rows.indices.astype(np.int64) + coarse_offset
        replies.append(sp.csr_matrix((rows.data, rows.indices, rows.indptr),
                                     shape=(rows.shape[0], coarse_total)))
    answers = comm.alltoall(replies)
    return sp.csr_matrix(sp.vstack(answers, format="csr"), shape=(wanted.shape[0],
                                                                  coarse_total))


def _interpolation(a: sp.csr_matrix, cut_rows: np.ndarray) -> sp.csr_matrix | None:
    """Classical interpolation of a rank's block (the one-process set-up: classical strength
    theta = 0.25, RS splitting, modified classical interpolation), with every row coupled
    across a cut kept coarse. P is then block diagonal over the ranks and no fine point needs
    a value from another rank. Coarsening each block on its own instead, the fine points on
    either side of a cut are interpolated as if the cut were a Dirichlet boundary, the coarse
    levels miss the smooth errors across it, and the iterations grow with the size (a
    120 x 120 Poisson matrix in 2 and 3 slabs: 20 and 23 CG iterations against 8 on one
    process; with the rows at the cut kept coarse, 8; tests/mpi/amg_check.py). None when the splitting
    leaves no coarse or no fine point."""
    from pyamg.classical import split
    from pyamg.strength import classical_strength_of_connection

    from ..pressure.multigrid import _classical_interpolation

    a = sp.csr_matrix(a)
    a.sort_indices()
    strength = classical_strength_of_connection(a, theta=THETA)
    splitting = split.RS(strength)
    if KEEP_CUT_ROWS_COARSE:
        splitting[cut_rows] = 1
    coarse_points = int(splitting.sum())
    if coarse_points in (0, len(splitting)):
        return None
    return sp.csr_matrix(_classical_interpolation(a, strength, splitting))


def _gathered(comm, a: sp.csr_matrix, off: sp.csr_matrix, offsets) -> sp.csr_matrix:
    """A level of every rank (own blocks ``a``, couplings ``off`` by global column) gathered
    onto every rank as one sparse matrix, in the same order on every rank."""
    own, cross = a.tocoo(), off.tocoo()
    start = int(offsets[comm.rank])
    parts = comm.allgather((np.concatenate([own.row, cross.row]) + start,
                            np.concatenate([own.col + start, cross.col]),
                            np.concatenate([own.data, cross.data])))
    total = int(offsets[-1])
    gathered = sp.csr_matrix((np.concatenate([q[2] for q in parts]),
                              (np.concatenate([q[0] for q in parts]),
                               np.concatenate([q[1] for q in parts]))), shape=(total, total))
    gathered.sum_duplicates()
    gathered.sort_indices()
    return gathered


def _factored(gathered: sp.csr_matrix, fill_limit: float | None = None):
    """The solve of the gathered level's sparse LU factors (SuperLU is deterministic: every
    rank gets the same factors and solutions), or None where the factors hold more than
    ``fill_limit`` entries."""
    from scipy.sparse.linalg import splu

    if fill_limit is not None and gathered.nnz > fill_limit:
        return None  # the factors hold at least the matrix's entries: refused unfactored
    lu = splu(gathered.tocsc(), permc_spec="MMD_AT_PLUS_A")
    if fill_limit is not None and lu.L.nnz + lu.U.nnz > fill_limit:
        return None
    return lu.solve


def _mpi_type(dtype):
    """The MPI datatype of a float32 or float64 buffer."""
    from mpi4py import MPI

    return MPI.FLOAT if np.dtype(dtype) == np.float32 else MPI.DOUBLE


def _rounded(m: CSR, dtype) -> CSR:
    """m with its values in ``dtype`` (m itself where they are already)."""
    return m if m.data.dtype == dtype else m._replace(data=m.data.astype(dtype))


def _any(comm, flag: bool) -> bool:
    """Whether ``flag`` holds on any rank (so that every rank decides alike)."""
    from mpi4py import MPI

    return bool(comm.allreduce(int(flag), op=MPI.MAX))


class DistributedHierarchy:
    """One rank's part of the hierarchy (see the module's notes): per level its own block
    (CSR and diagonal), its couplings across the cuts, P and R = P^T of its rows; and the
    gathered coarsest level's solver."""

    def __init__(self, comm, block: sp.csr_matrix, off: sp.csr_matrix,
                 gather_rows: int | None = None, precision=np.float64):
        self.comm = comm
        self.precision = precision  # of the cycle (CG, in linalg, stays float64)
        gather_rows = GATHER_ROWS if gather_rows is None else gather_rows
        n = block.shape[0]
        if _any(comm, n == 0):
            raise np.linalg.LinAlgError("a rank without PPE rows")
        offsets = _offsets(comm, n)
        self.blocks, self.diagonals, self.couplings = [None], [None], [None]
        self.P, self.R = [], []
        off = sp.csr_matrix(off)  # global columns
        a = sp.csr_matrix(block)
        self.sizes = [n]
        # The factors of an early-gathered level may hold up to GATHER_FILL times the finest
        # level's entries per rank (the mean over the ranks).
        fill_limit = GATHER_FILL * comm.allreduce(a.nnz + off.nnz) / comm.Get_size()
        coupling = _Coupling.from_global(comm, offsets, off)
        self.coarse_solve = None
        self.gather_refused = False  # a level was gathered early and its factors were too big
        while True:
            # (every condition is global or reduced, so every rank takes the same branch)
            last = _any(comm, len(self.sizes) >= MAX_LEVELS) or offsets[-1] <= COARSEST_ROWS
            if (not last and offsets[-1] <= gather_rows
                    and _any(comm, coupling.rows.shape[0] > CUT_SHARE * a.shape[0])):
                solve = _factored(_gathered(comm, a, off, offsets), fill_limit)
                if solve is not None:
                    self.coarse_solve, last = solve, True
                else:  # its factors would cost more than its V-cycle: coarsen on
                    gather_rows, self.gather_refused = 0, True
            p = None if last else _interpolation(a, coupling.rows)
            if not last and _any(comm, p is None or p.shape[1] > STALLED * a.shape[0]):
                last = True
            if last:
                break
            if len(self.sizes) > 1:  # (the finest level smooths with today's matrix)
                csr = _rounded(CSR.from_scipy(a), precision)
                diag = np.zeros(a.shape[0], precision)
                _diagonal(csr.indptr, csr.indices, csr.data, diag)
                if _any(comm, not np.all(diag > 0.0)):
                    raise np.linalg.LinAlgError("a coarse level has a non-positive diagonal")
                self.blocks.append(csr)
                self.diagonals.append(diag)
                self.couplings.append(coupling.rounded(precision))
            self.P.append(_rounded(CSR.from_scipy(p), precision))
            self.R.append(_rounded(CSR.from_scipy(p.T.tocsr()), precision))
            # The next level: P_i^T A_ii P_i here, and P_i^T A_ij P_j with P_j's rows from
            # their owners.
            coarse_offsets = _offsets(comm, p.shape[1])
            coarse_total = int(coarse_offsets[-1])
            rows, compact, columns = _compact(off)
            ghost_p = _owners_rows(comm, offsets, p, int(coarse_offsets[comm.rank]), columns,
                                   coarse_total)
            off = sp.csr_matrix(p[rows].T.tocsr() @ (compact @ ghost_p),
                                shape=(p.shape[1], coarse_total))
            a = sp.csr_matrix(p.T.tocsr() @ (a @ p))
            offsets = coarse_offsets
            coupling = _Coupling.from_global(comm, offsets, off)
            self.sizes.append(a.shape[0])
        self.depth = len(self.sizes)  # (1: a small matrix, solved whole on every rank)
        if self.coarse_solve is None:
            # The coarsest level of every rank, gathered onto every rank as one sparse
            # matrix: factored up to COARSE_DIRECT_ROWS rows; a larger one (many cuts) is
            # solved by one V-cycle of the one-process hierarchy built on it (an inexact
            # coarse solve, still symmetric).
            gathered = _gathered(comm, a, off, offsets)
            if gathered.shape[0] <= COARSE_DIRECT_ROWS:
                self.coarse_solve = _factored(gathered)
            else:
                coarse_matrix = CSR.from_scipy(gathered)
                self.coarse_solve = Hierarchy.build(gathered, precision=precision
                                                    ).preconditioner(coarse_matrix)
        self.coarse_offsets = offsets

    def preconditioner(self, block: CSR, finest: "_Coupling"):
        """z = M^-1 r, one V-cycle whose finest level smooths with today's block and
        couplings ``finest`` (the coarse levels are those of the build, as on one process).
        The z returned is valid until the next call."""
        comm = self.comm
        depth = self.depth
        low = self.precision
        block = _rounded(block, low)  # today's finest level, rounded once for this solve
        diag0 = np.zeros(block.size, low)
        _diagonal(block.indptr, block.indices, block.data, diag0)
        if _any(comm, not np.all(diag0 > 0.0)):
            raise np.linalg.LinAlgError("a row without a positive diagonal")
        blocks = [block] + self.blocks[1:]
        diagonals = [diag0] + self.diagonals[1:]
        couplings = [finest.rounded(low)] + self.couplings[1:]
        sizes = self.sizes
        coarse = self.coarse_offsets
        counts = np.diff(coarse)
        gathered = np.empty(int(coarse[-1]), low)
        kind = _mpi_type(low)
        coarse_solve = self.coarse_solve
        frozen = [np.empty(m, low) for m in sizes[:-1]]
        rhs = [np.empty(m, low) for m in sizes[:-1]]
        b = [np.empty(m, low) for m in sizes]
        x = [np.empty(m, low) for m in sizes]
        res = [np.empty(m, low) for m in sizes]
        z = np.empty(sizes[0])
        mine = slice(int(coarse[comm.rank]), int(coarse[comm.rank + 1]))

        def apply(r: np.ndarray) -> np.ndarray:
            b[0][:] = r  # rounded to the cycle's precision
            for k in range(depth - 1):  # down: pre-smooth from zero, restrict the residual
                a = blocks[k]
                _forward_sweep_from_zero(a.indptr, a.indices, a.data, diagonals[k], x[k], b[k])
                _residual(a.indptr, a.indices, a.data, x[k], b[k], res[k])
                couplings[k].subtract(x[k], res[k])
                rk = self.R[k]
                _matvec(rk.indptr, rk.indices, rk.data, res[k], b[k + 1])
            comm.Allgatherv(b[depth - 1], [gathered, (counts, coarse[:-1]), kind])
            x[depth - 1][:] = coarse_solve(gathered)[mine]
            for k in range(depth - 2, -1, -1):  # up: prolong, then post-smooth backwards
                pk = self.P[k]
                _matvec(pk.indptr, pk.indices, pk.data, x[k + 1], res[k])
                x[k] += res[k]
                np.copyto(rhs[k], b[k])
                couplings[k].subtract(x[k], rhs[k])
                a = blocks[k]
                _hybrid_gauss_seidel(a.indptr, a.indices, a.data, diagonals[k], x[k], rhs[k],
                                     frozen[k], True)
            z[:] = x[0]
            return z

        return apply
