"""Compiled conjugate gradients preconditioned with a reusable algebraic-multigrid V-cycle.

The PPE matrix changes a little from one step to the next: particles move by a fraction of
l0 and a few change between surface and inner. Building a multigrid hierarchy costs as much as
several solves, so the hierarchy is built with PyAMG's kernels (classical Ruge-Stuben
coarsening, which suits the MPS Laplacian: an M-matrix) on one step's matrix and reused for the
following steps: the finest level smooths with the current step's matrix, the coarser levels
keep the operators of the build step. The preconditioner is fixed within each solve and
symmetric positive definite (see :func:`_vcycle`), so CG stays exact; a stale hierarchy only
costs iterations, and :class:`ReusedMultigrid` decides when to rebuild it.

The V-cycle runs entirely in Numba: pre-smoothing by one forward, post-smoothing by one backward
Gauss-Seidel sweep (so the cycle is symmetric), Galerkin coarse operators from PyAMG, and a
dense Cholesky solve on the coarsest level. CG works in double precision; the cycle in double
or, with ``solver.cycle_precision = "float32"``, single precision (see
:data:`CYCLE_PRECISIONS`). Gauss-Seidel is applied in fixed blocks of rows, each block sweeping
with the values of the other blocks frozen at the start of the sweep ("hybrid" Gauss-Seidel);
the blocks depend only on the level's size, never on the thread count, so the solution is
bit-identical for any number of threads. Dot products are summed in the same fixed blocks for
the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np
import scipy.sparse as sp

from ..operators import TEAMS, kernel, team_first

PARALLEL = False  # each variant of a kernel sees its own value (see operators.Kernel)

# The precision of the V-cycle (solver.cycle_precision): the hierarchy's values, its work vectors
# and, in float32, a rounded copy of the current matrix's values that the finest level smooths
# with. CG itself (its products, residuals, updates and the convergence test) stays in float64, so
# the tolerance is met by the float64 residual of the float64 system. The preconditioner only has
# to approximate A^-1: the round-off of a single-precision cycle (about 1e-7 of its output) is far
# smaller than the error one V-cycle leaves (it reduces the error by a factor of order 0.1). The
# cycle is memory-bound: its loops stream the matrix entries (4-byte index and value instead of 4
# + 8 bytes) and gather vector entries (half the cache lines). On the captured PPEs of the
# benchmark sizes (benchmarks/mixed_precision_vcycle.py, 1 thread) the solve to 1e-8 took the same
# iterations, its float64 residual agreed to three digits and the solution to 1e-11 of its largest
# value, in less time at every size (docs/speed.md, "The V-cycle in single precision"). Memory is
# about even: the stored values take half the bytes, and the rounded copy of the current matrix
# adds about as much back. The cycle in float32 is symmetric to round-off only; CG's breakdown
# checks and the rebuild-and-repeat of a failed solve (ReusedMultigrid) cover what that could
# cost.
# float64 stays the default because the pressures differ from the float64 cycle's by about 1e-12
# of their largest value, which a free-surface flow amplifies into another splash, and the
# documented runs (docs/, made with float64) would then no longer be what a fresh run prints on
# this machine.
CYCLE_PRECISIONS = {"float64": np.float64, "float32": np.float32}

# Rows per Gauss-Seidel / reduction block (at most MAX_BLOCKS blocks per vector).
_BLOCK_ROWS = 512
_MAX_BLOCKS = 64


@nb.njit(cache=True, inline="always")
def _block_count(n):
    b = n // _BLOCK_ROWS
    if b < 1:
        b = 1
    if b > _MAX_BLOCKS:
        b = _MAX_BLOCKS
    return b


@nb.njit(cache=True)
def _dot_range(a, b, lo, hi):
    s = 0.0
    for i in range(lo, hi):
        s += a[i] * b[i]
    return s


# Each helper below has one body for both variants of :class:`~mpsflow.operators.Kernel`:
# the blocks are summed or swept in a ``prange`` loop where ``PARALLEL`` is true (and there is
# more than one block: a parallel region costs microseconds to start), in a plain loop
# otherwise, with the same blocks and the same order of summation, so both variants give the
# same bits. No separate block kernels: every level of compiled calls is optimised again
# inside its caller, so a shallow chain compiles faster.
#
# The parallel row loops (products, residuals, Gauss-Seidel sweeps) deal their blocks to the
# TEAMS teams of operators (team t takes blocks team_first(t), + TEAMS, ...; with 2 threads one
# takes the even blocks, the other the odd ones) instead of giving each thread a contiguous
# half. The entries are not spread evenly over the rows: the fluid rows, with full
# neighbourhoods, come before the sparser wall rows, and a surface row holds only its
# diagonal. On the 3D column's PPE (109,346 particles) the first half of the blocks held 74 %
# of the entries, and two threads gained 1.42x on a product; dealt, 1.9x
# (benchmarks/thread_ceiling.py --captured 3d:0.01). Only a matrix whose entries are uneven
# in that way is dealt (_uneven): on the 2D column's, where the halves hold 52 % and 48 %,
# contiguous halves were the faster in one sitting (the 2D bench at 56,864 particles: 25.2
# and 25.5 against 26.4 and 28.9 ms a step on two threads). The blocks, and so every value,
# are the same either way. _dot's blocks hold equal rows and so equal work: it keeps the
# halves.
#
# A constant argument of a call between compiled functions is typed as a literal, and the
# callee is compiled once per literal value. So ranges start at ``n - n`` and the sign of
# _apply is chosen by a test that is always true at run time: each helper compiles once.


@kernel
def _dot(a, b):
    n = a.shape[0]
    nb_ = _block_count(n)
    if PARALLEL and nb_ > 1:
        partial = np.zeros(nb_)
        for c in nb.prange(nb_):
            partial[c] = _dot_range(a, b, c * n // nb_, (c + 1) * n // nb_)
        total = 0.0
        for c in range(nb_):
            total += partial[c]
        return total
    if nb_ == 1:
        return _dot_range(a, b, n - n, n)
    total = 0.0
    for c in range(nb_):
        total += _dot_range(a, b, c * n // nb_, (c + 1) * n // nb_)
    return total


@nb.njit(cache=True)
def _uneven(ptr, n, nb_):
    """Whether the first half of the nb_ row blocks holds less than 40 % or more than 60 % of
    the entries: the row loops then deal their blocks to teams (see the note above _dot)."""
    half = ptr[(nb_ // 2) * n // nb_]
    total = ptr[n]
    return 5 * half < 2 * total or 5 * half > 3 * total


@nb.njit(cache=True)
def _residual_range(ptr, idx, val, x, b, r, lo, hi, sign):
    """r = b - A x (sign = -1) or r = A x (sign = +1, b unused) on rows lo..hi."""
    for i in range(lo, hi):
        s = 0.0
        for m in range(ptr[i], ptr[i + 1]):
            s += val[m] * x[idx[m]]
        r[i] = s if sign > 0 else b[i] - s


@kernel
def _apply(ptr, idx, val, x, b, r, sign):
    # Rows are independent: the blocks only share the work among threads.
    n = ptr.shape[0] - 1
    nb_ = _block_count(n)
    if PARALLEL and nb_ > 1:
        if _uneven(ptr, n, nb_):
            for t in nb.prange(TEAMS):  # blocks dealt to teams: see the note above _dot
                for c in range(team_first(t), nb_, TEAMS):
                    _residual_range(ptr, idx, val, x, b, r, c * n // nb_,
                                    (c + 1) * n // nb_, sign)
        else:
            for c in nb.prange(nb_):
                _residual_range(ptr, idx, val, x, b, r, c * n // nb_, (c + 1) * n // nb_,
                                sign)
    else:
        _residual_range(ptr, idx, val, x, b, r, n - n, n, sign)


@kernel
def _matvec(ptr, idx, val, x, y):
    """y = A x for a CSR matrix."""
    _apply(ptr, idx, val, x, x, y, 1 if ptr.shape[0] > 0 else -1)


@kernel
def _residual(ptr, idx, val, x, b, r):
    """r = b - A x."""
    _apply(ptr, idx, val, x, b, r, -1 if ptr.shape[0] > 0 else 1)


@nb.njit(cache=True)
def _gauss_seidel_range(ptr, idx, val, diag, x, b, frozen, lo, hi, backward):
    for t in range(hi - lo):
        i = hi - 1 - t if backward else lo + t
        s = b[i]
        for m in range(ptr[i], ptr[i + 1]):
            j = idx[m]
            if j == i:
                continue
            if lo <= j < hi:
                s -= val[m] * x[j]
            else:
                s -= val[m] * frozen[j]
        x[i] = s / diag[i]


@kernel
def _hybrid_gauss_seidel(ptr, idx, val, diag, x, b, frozen, backward):
    """One Gauss-Seidel sweep on A x = b in fixed row blocks; coupling to rows of other blocks
    uses their values from before the sweep (``frozen``), so the blocks are independent."""
    n = ptr.shape[0] - 1
    nb_ = _block_count(n)
    if nb_ == 1:  # one block: plain Gauss-Seidel, nothing is frozen
        _gauss_seidel_range(ptr, idx, val, diag, x, b, x, n - n, n, backward)
        return
    for i in range(n):  # a loop, not frozen[:] = x: no shape-check code to compile
        frozen[i] = x[i]
    if PARALLEL and _uneven(ptr, n, nb_):
        for t in nb.prange(TEAMS):
            for c in range(team_first(t), nb_, TEAMS):
                _gauss_seidel_range(ptr, idx, val, diag, x, b, frozen, c * n // nb_,
                                    (c + 1) * n // nb_, backward)
    elif PARALLEL:
        for c in nb.prange(nb_):
            _gauss_seidel_range(ptr, idx, val, diag, x, b, frozen, c * n // nb_,
                                (c + 1) * n // nb_, backward)
    else:
        for c in range(nb_):
            _gauss_seidel_range(ptr, idx, val, diag, x, b, frozen, c * n // nb_,
                                (c + 1) * n // nb_, backward)


@nb.njit(cache=True)
def _sweep_from_zero_range(ptr, idx, val, diag, x, b, lo, hi):
    for i in range(lo, hi):
        s = b[i]
        for m in range(ptr[i], ptr[i + 1]):
            j = idx[m]
            if j < i and j >= lo:
                s -= val[m] * x[j]
        x[i] = s / diag[i]


@kernel
def _forward_sweep_from_zero(ptr, idx, val, diag, x, b):
    """The forward hybrid Gauss-Seidel sweep of :func:`_hybrid_gauss_seidel` on an x that is
    zero before it, without the zeroing: only the rows of the same block already swept
    (lo <= j < i) are non-zero then, so only their products are formed. Every term left out
    is an exact zero, so x gets the same values (24 against 35 us on the 4,640-particle dam
    break's matrix, benchmarks/pair_loop_forms.py)."""
    n = ptr.shape[0] - 1
    nb_ = _block_count(n)
    if PARALLEL and nb_ > 1 and _uneven(ptr, n, nb_):
        for t in nb.prange(TEAMS):
            for c in range(team_first(t), nb_, TEAMS):
                _sweep_from_zero_range(ptr, idx, val, diag, x, b, c * n // nb_,
                                       (c + 1) * n // nb_)
    elif PARALLEL and nb_ > 1:
        for c in nb.prange(nb_):
            _sweep_from_zero_range(ptr, idx, val, diag, x, b, c * n // nb_,
                                   (c + 1) * n // nb_)
    else:
        for c in range(nb_):
            _sweep_from_zero_range(ptr, idx, val, diag, x, b, c * n // nb_,
                                   (c + 1) * n // nb_)


@nb.njit(cache=True)
def _cholesky_solve(lower, b, x):
    n = b.shape[0]
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= lower[i, k] * x[k]
        x[i] = s / lower[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= lower[k, i] * x[k]
        x[i] = s / lower[i, i]


@nb.njit(cache=True)
def _diagonal(ptr, idx, val, diag):
    for i in range(ptr.shape[0] - 1):
        d = 0.0
        for m in range(ptr[i], ptr[i + 1]):
            if idx[m] == i:
                d += val[m]
        diag[i] = d


@nb.njit(cache=True, inline="always")
def _level_csr(ptr_all, idx_all, val_all, row_off, nnz_off, k):
    """Views of level k's CSR arrays inside the concatenated hierarchy arrays."""
    r0, r1 = row_off[k], row_off[k + 1]
    z0, z1 = nnz_off[k], nnz_off[k + 1]
    return ptr_all[r0:r1], idx_all[z0:z1], val_all[z0:z1]


@kernel
def _vcycle(f_ptr, f_idx, f_val, f_diag, f_scratch, f_frozen, h_int, h_val, offsets, lower,
            work, rhs, out):
    """out = M^-1 rhs: one symmetric V-cycle. The finest level smooths with the current matrix
    (f_*), the coarser levels use the stored hierarchy. With symmetric smoothing the cycle is
    SPD for any SPD coarse operators, Galerkin or not: M^-1 = S + Q Ac^-1 Q^T with
    S = S + S^T - S^T A S the symmetrised smoother (SPD for Gauss-Seidel) and Q = (I - S^T A) P.

    ``h_int``/``h_val`` hold, concatenated over the levels, the A, P and R = P^T index and value
    arrays and the coarse diagonals; ``offsets`` (9, levels + 1) says where each level's part
    starts (row 8: the rows of the levels, counted from the finest). ``work`` holds x, b, r and
    the frozen copy of the coarse levels; on the finest level x is ``out``, b is ``rhs`` (read
    only) and r is ``f_scratch``."""
    nlev = offsets.shape[1] - 1
    vec = offsets[8]
    n0 = vec[1]
    for down in range(2 * nlev - 1):
        k = down if down < nlev else 2 * nlev - 2 - down
        if k == 0:
            x, b, r, frozen = out, rhs, f_scratch, f_frozen
            ptr, idx, val, diag = f_ptr, f_idx, f_val, f_diag
        else:
            v0, v1 = vec[k] - n0, vec[k + 1] - n0
            x, b, r, frozen = work[0][v0:v1], work[1][v0:v1], work[2][v0:v1], work[3][v0:v1]
            ptr, idx, val = _level_csr(h_int[0], h_int[1], h_val[0], offsets[0], offsets[1], k)
            diag = h_val[3][v0:v1]
        if k == nlev - 1:
            _cholesky_solve(lower, b, x)
            continue
        coarse_lo, coarse_hi = vec[k + 1] - n0, vec[k + 2] - n0
        # One call of the smoother with a runtime direction (a constant would compile it
        # once per direction); loops instead of x[:] = 0 and x += r (no shape-check code).
        up = down >= nlev
        if up:  # going up: prolong the correction, then post-smooth backwards
            pp, pi, pv = _level_csr(h_int[2], h_int[3], h_val[1], offsets[2], offsets[3], k)
            _matvec(pp, pi, pv, work[0][coarse_lo:coarse_hi], r)
            for i in range(x.shape[0]):
                x[i] += r[i]
            _hybrid_gauss_seidel(ptr, idx, val, diag, x, b, frozen, up)
        else:  # going down: pre-smooth from zero, then restrict the residual
            _forward_sweep_from_zero(ptr, idx, val, diag, x, b)
            _residual(ptr, idx, val, x, b, r)
            rp, ri, rv = _level_csr(h_int[4], h_int[5], h_val[2], offsets[4], offsets[5], k)
            _matvec(rp, ri, rv, r, work[1][coarse_lo:coarse_hi])


@kernel
def _precondition(ptr, idx, low_val, low_diag, low_scratch, low_frozen, h_int, h_val, offsets,
                  lower, work, r, z, low_r, low_z):
    """z = M^-1 r (float64 vectors) by one V-cycle in the precision of the ``low_*`` arrays
    and of the hierarchy: r is rounded into low_r, the cycle writes low_z, z takes it."""
    for i in range(r.shape[0]):
        low_r[i] = r[i]
    _vcycle(ptr, idx, low_val, low_diag, low_scratch, low_frozen, h_int, h_val, offsets, lower,
            work, low_r, low_z)
    for i in range(z.shape[0]):
        z[i] = low_z[i]


@kernel
def _pcg(ptr, idx, val, b, x, rtol, max_iterations, h_int, h_val, offsets, lower, work, r, z,
         p, q, low_diag, low_frozen, low_r, low_z, low_scratch, low_val):
    """Preconditioned CG from the start vector x (overwritten). Returns the iteration count,
    or -1 when ``max_iterations`` pass without reaching ||r|| <= rtol ||b||.

    The products and vectors of CG are float64; the V-cycle smooths with ``low_val``, the
    matrix's values in the hierarchy's precision (``val`` itself in float64; see
    CYCLE_PRECISIONS), with the low_* vectors of that precision."""
    norm_b = np.sqrt(_dot(b, b))
    if norm_b == 0.0:
        for i in range(x.shape[0]):
            x[i] = 0.0
        return 0
    target = rtol * norm_b
    _residual(ptr, idx, val, x, b, r)
    if np.sqrt(_dot(r, r)) <= target:
        return 0
    _diagonal(ptr, idx, low_val, low_diag)
    for i in range(low_diag.shape[0]):
        if not low_diag[i] > 0.0:  # a row without a positive diagonal: Gauss-Seidel cannot
            return -1              # smooth it (and would divide by zero); the solve fails
    _precondition(ptr, idx, low_val, low_diag, low_scratch, low_frozen, h_int, h_val, offsets,
                  lower, work, r, z, low_r, low_z)
    for i in range(p.shape[0]):
        p[i] = z[i]
    rz = _dot(r, z)
    if not rz > 0.0:  # breakdown: the preconditioned residual vanished or is indefinite
        return -1
    for it in range(1, max_iterations + 1):
        _matvec(ptr, idx, val, p, q)
        pq = _dot(p, q)
        if not pq > 0.0:  # breakdown (matrix or preconditioner not SPD)
            return -1
        alpha = rz / pq
        for i in range(x.shape[0]):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
        if np.sqrt(_dot(r, r)) <= target:
            return it
        _precondition(ptr, idx, low_val, low_diag, low_scratch, low_frozen, h_int, h_val,
                      offsets, lower, work, r, z, low_r, low_z)
        rz_new = _dot(r, z)
        if not rz_new > 0.0:  # breakdown (r z = 0 before convergence): never divide by it
            return -1
        beta = rz_new / rz
        rz = rz_new
        for i in range(p.shape[0]):
            p[i] = z[i] + beta * p[i]
    return -1


class CSR(NamedTuple):
    """A square CSR matrix as the compiled kernels take it. Unsigned indices: Numba then skips
    the negative-index wraparound test on every x[idx[m]] access, which halves the cost of a
    sparse product."""

    indptr: np.ndarray  # uint32
    indices: np.ndarray  # uint32
    data: np.ndarray  # float64

    @property
    def size(self) -> int:
        return self.indptr.shape[0] - 1

    @classmethod
    def from_scipy(cls, m) -> "CSR":
        m = sp.csr_matrix(m)
        return cls(np.ascontiguousarray(m.indptr, dtype=np.uint32),
                   np.ascontiguousarray(m.indices, dtype=np.uint32),
                   np.ascontiguousarray(m.data, dtype=np.float64))

    def to_scipy(self) -> sp.csr_matrix:
        """A SciPy matrix sharing the arrays: below 2^31 the unsigned indices have the same bits
        as int32 ones, so a view serves (no copy of a large matrix)."""
        n = self.size
        if self.indptr[-1] >= 2 ** 31:
            raise ValueError("matrix too large for 32-bit SciPy indices")
        return sp.csr_matrix((self.data, self.indices.view(np.int32),
                              self.indptr.view(np.int32)), shape=(n, n), copy=False)


def _csr_parts(m) -> CSR:
    return m if isinstance(m, CSR) else CSR.from_scipy(m)


@kernel
def _relative_residual(ptr, idx, val, x, b, r):
    _residual(ptr, idx, val, x, b, r)
    norm_b = np.sqrt(_dot(b, b))
    norm_r = np.sqrt(_dot(r, r))
    return norm_r / norm_b if norm_b > 0.0 else norm_r


def relative_residual(a: CSR, x: np.ndarray, b: np.ndarray) -> float:
    """||b - A x|| / ||b|| (||A x|| when b = 0), in one compiled call."""
    return float(_relative_residual(a.indptr, a.indices, a.data, x, b, np.empty_like(b)))


@dataclass
class _Level:
    A: sp.csr_matrix | None
    P: sp.csr_matrix | None = None


@nb.njit(cache=True)
def _copy_values_on_pattern(a_ptr, a_idx, a_val, c_ptr, c_idx, c_val, scratch):
    """c_ij = a_ij on the pattern of c (a subset of a's), in place: what PyAMG does with
    ``C.data[:] = 1; C = C.multiply(A)``, without the temporaries of a sparse product."""
    for i in range(a_ptr.shape[0] - 1):
        for m in range(a_ptr[i], a_ptr[i + 1]):
            scratch[a_idx[m]] = a_val[m]
        for m in range(c_ptr[i], c_ptr[i + 1]):
            c_val[m] = scratch[c_idx[m]]
        for m in range(a_ptr[i], a_ptr[i + 1]):
            scratch[a_idx[m]] = 0.0


def _classical_interpolation(a: sp.csr_matrix, strength: sp.csr_matrix, splitting):
    """Modified classical (Ruge-Stuben) interpolation, as PyAMG's ``classical_interpolation``
    with its defaults (modified = True), built on PyAMG's compiled kernels but keeping a
    single copy of the strength matrix (PyAMG's version peaks at about 3.8 times the memory of
    A, which at a million particles was the largest allocation of a run)."""
    from pyamg import amg_core

    c = strength  # consumed: the caller does not use it afterwards
    amg_core.remove_strong_FF_connections(a.shape[0], c.indptr, c.indices, c.data, splitting)
    c.eliminate_zeros()
    _copy_values_on_pattern(a.indptr, a.indices, a.data, c.indptr, c.indices, c.data,
                            np.zeros(a.shape[1]))
    p_ptr = np.empty_like(a.indptr)
    amg_core.rs_classical_interpolation_pass1(a.shape[0], c.indptr, c.indices, splitting,
                                              p_ptr)
    p_idx = np.empty(p_ptr[-1], dtype=p_ptr.dtype)
    p_val = np.empty(p_ptr[-1], dtype=a.dtype)
    amg_core.rs_classical_interpolation_pass2(a.shape[0], a.indptr, a.indices, a.data,
                                              c.indptr, c.indices, c.data, splitting, p_ptr,
                                              p_idx, p_val, True)
    return sp.csr_matrix((p_val, p_idx, p_ptr), shape=(a.shape[0], int(splitting.sum())))


def ruge_stuben_levels(a: sp.csr_matrix, max_coarse: int, max_levels: int = 10) -> list:
    """Classical AMG setup with PyAMG's defaults for ``ruge_stuben_solver`` (classical
    strength, theta = 0.25; RS splitting without second pass; modified classical
    interpolation; Galerkin coarse operators P^T A P), level by level."""
    from pyamg.classical import split
    from pyamg.strength import classical_strength_of_connection

    levels = [_Level(a)]
    while len(levels) < max_levels and levels[-1].A.shape[0] > max_coarse:
        fine = levels[-1].A
        strength = classical_strength_of_connection(fine, theta=0.25)
        splitting = split.RS(strength)
        coarse_points = int(splitting.sum())
        if coarse_points in (0, len(splitting)):
            break
        p = _classical_interpolation(fine, strength, splitting)
        del strength, splitting
        levels[-1].P = p
        coarse = p.T.tocsr() @ (fine @ p)
        levels.append(_Level(sp.csr_matrix(coarse)))
    return levels


@dataclass
class Hierarchy:
    """A multigrid hierarchy in a few concatenated arrays (see :func:`_vcycle`), with its work
    vectors."""

    h_int: tuple  # A indptr, A indices, P indptr, P indices, R indptr, R indices (uint32)
    h_val: tuple  # A values, P values, R values, A diagonals (in the cycle's precision)
    offsets: np.ndarray
    lower: np.ndarray  # Cholesky factor of the coarsest matrix (float64)
    work: np.ndarray  # (4, coarse rows): x, b, r and frozen values of the coarse levels
    # CG's r, z, p, q (float64); the fine level's diagonal, frozen values, rounded r and z, and
    # scratch, in the cycle's precision
    vectors: tuple
    size: int
    levels: int
    # float32 cycle: the current matrix's values rounded (grown to the largest nnz seen)
    low_values: np.ndarray = None

    @classmethod
    def build(cls, matrix: sp.csr_matrix, max_coarse: int = 64,
              precision=np.float64) -> "Hierarchy":
        """The hierarchy of ``matrix``, its V-cycle in ``precision`` (a value of
        CYCLE_PRECISIONS)."""
        # Classical strength, RS splitting and interpolation draw no random numbers, so the
        # hierarchy depends on the matrix alone (a resumed run rebuilds the same one).
        a = matrix.to_scipy() if isinstance(matrix, CSR) else sp.csr_matrix(matrix)
        levels = ruge_stuben_levels(a, max_coarse)
        nlev = len(levels)
        n0 = a.shape[0]
        del a
        # Operators kept per level: A (not on the finest level: the cycle smooths with the
        # current matrix there, and a stored copy would be a third of the hierarchy), P, and
        # R = P^T. Sizes first, then each level is copied straight into the concatenated arrays
        # and PyAMG's copy released, so that the build never holds the hierarchy twice.
        ops = {"A": [lv.A if k > 0 else None for k, lv in enumerate(levels)],
               "P": [lv.P for lv in levels[:-1]]}
        ops["R"] = [None] * len(ops["P"])
        offsets = np.zeros((9, nlev + 1), dtype=np.int64)
        sizes = [lv.A.shape[0] for lv in levels]
        offsets[8, 1:] = np.cumsum(sizes)
        diag = np.concatenate([np.zeros(0)] + [lv.A.diagonal() for lv in levels[1:]])
        if not np.all(diag > 0.0):  # a coarse row Gauss-Seidel cannot smooth: not SPD
            raise np.linalg.LinAlgError("a coarse level has a non-positive diagonal")
        lower = np.linalg.cholesky(levels[-1].A.toarray())
        levels[0].A = None
        for k in range(len(ops["P"])):
            ops["R"][k] = ops["P"][k].T.tocsr()
        del levels  # the hierarchy now lives in ``ops`` only
        h_int, h_val = [], []
        for row, key in enumerate(("A", "P", "R")):
            mats = ops.pop(key)
            rows = [m.shape[0] + 1 if m is not None else 1 for m in mats]
            nnz = [m.nnz if m is not None else 0 for m in mats]
            offsets[2 * row, 1:len(mats) + 1] = np.cumsum(rows)
            offsets[2 * row + 1, 1:len(mats) + 1] = np.cumsum(nnz)
            ptr = np.zeros(sum(rows), np.uint32)
            idx = np.empty(sum(nnz), np.uint32)
            val = np.empty(sum(nnz), precision)
            for k in range(len(mats)):
                m = mats[k]
                if m is None:
                    continue
                r0, z0 = offsets[2 * row, k], offsets[2 * row + 1, k]
                ptr[r0:r0 + rows[k]] = m.indptr
                idx[z0:z0 + nnz[k]] = m.indices
                val[z0:z0 + nnz[k]] = m.data
                mats[k] = None
            h_int += [ptr, idx]
            h_val.append(val)
        h_val.append(diag.astype(precision))
        low = precision
        return cls(h_int=tuple(h_int), h_val=tuple(h_val), offsets=offsets, lower=lower,
                   work=np.zeros((4, offsets[8, -1] - offsets[8, 1]), low),
                   vectors=tuple(np.zeros(n0) for _ in range(4))
                   + tuple(np.zeros(n0, low) for _ in range(5)), size=n0, levels=nlev)

    def _rounded(self, val: np.ndarray) -> np.ndarray:
        """val in the cycle's precision: val itself in float64; else rounded into a buffer
        kept between solves (the matrix's entry count changes a little from step to step)."""
        if val.dtype == self.work.dtype:
            return val
        n = val.shape[0]
        if self.low_values is None or self.low_values.shape[0] < n:
            self.low_values = np.empty(n + n // 8, self.work.dtype)
        np.copyto(self.low_values[:n], val, casting="same_kind")
        return self.low_values[:n]

    def preconditioner(self, matrix: CSR | sp.csr_matrix):
        """z = M^-1 r, one V-cycle of this hierarchy smoothed on ``matrix`` at the finest level
        (same size as the hierarchy's), as a function of r: the block preconditioner of the
        distributed solve (:mod:`mpsflow.parallel.linalg`)."""
        ptr, idx, val = _csr_parts(matrix)
        diag, frozen, low_r, low_z, scratch = self.vectors[4:]
        low_val = (val if val.dtype == self.work.dtype  # fixed for the preconditioner's life
                   else val.astype(self.work.dtype))
        _diagonal(ptr, idx, low_val, diag)
        if not np.all(diag > 0.0):
            raise np.linalg.LinAlgError("a row without a positive diagonal")

        def apply(r: np.ndarray) -> np.ndarray:
            z = np.empty(r.shape[0])
            _precondition(ptr, idx, low_val, diag, scratch, frozen, self.h_int, self.h_val,
                          self.offsets, self.lower, self.work,
                          np.ascontiguousarray(r, dtype=np.float64), z, low_r, low_z)
            return z

        return apply

    def solve(self, matrix: CSR | sp.csr_matrix, b: np.ndarray, x0: np.ndarray | None,
              rtol: float, max_iterations: int) -> tuple[np.ndarray, int]:
        """PCG on ``matrix`` (same size as the hierarchy's); iterations = -1 if it failed."""
        ptr, idx, val = _csr_parts(matrix)
        x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=np.float64)
        it = _pcg(ptr, idx, val, np.ascontiguousarray(b, dtype=np.float64), x, rtol,
                  max_iterations, self.h_int, self.h_val, self.offsets, self.lower, self.work,
                  *self.vectors, self._rounded(val))
        return x, int(it)


def rebuild_budget(n: int) -> float:
    """Extra PCG iterations (summed over the solves since the last build) worth one rebuild.

    Measured here for the dam break (single thread): a build costs about 20 iterations on
    large systems (110 ms against 6 ms per iteration at 54,000 rows) and relatively more on
    small ones, where PyAMG's per-level Python work dominates (4 ms against 30 us at 300
    rows). The budget depends on the size alone, so that the schedule of rebuilds is
    deterministic (a resumed run repeats it)."""
    return 20.0 + 40_000.0 / max(n, 1)


class ReusedMultigrid:
    """Keeps one hierarchy across solves of same-sized systems and decides when to rebuild.

    The hierarchy is rebuilt when the size changes; when the solves since the last build have
    together needed :func:`rebuild_budget` more iterations than the first solve with it did
    (the matrix has drifted far enough that a build pays for itself); after ``reuse_steps``
    solves at the most; when a stale hierarchy misses the tolerance within three times the
    first solve's iterations plus ten (the solve is then repeated with a fresh one); and after
    :meth:`reset`. A checkpoint keeps what the current hierarchy was built from (the stepper
    stores the positions and surface flags of that step) and :meth:`counters`, so that a
    resumed run rebuilds the same hierarchy (:meth:`adopt`) and repeats the uninterrupted run
    bit for bit.
    """

    def __init__(self, reuse_steps: int = 100, precision=np.float64):
        self.reuse_steps = int(reuse_steps)
        self.precision = precision  # of the V-cycle (CYCLE_PRECISIONS)
        self.hierarchy: Hierarchy | None = None
        self.age = 0
        self.fresh_iterations = 0
        self.excess = 0
        self.builds = 0
        self.built = False

    def reset(self) -> None:
        self.hierarchy = None

    def counters(self) -> dict[str, int]:
        """The policy's state, for a checkpoint (see :meth:`adopt`)."""
        return {"age": self.age, "fresh_iterations": self.fresh_iterations,
                "excess": self.excess, "builds": self.builds}

    def adopt(self, matrix, counters: dict[str, int]) -> None:
        """Rebuild the hierarchy from the matrix it was built from and take the policy's
        counters: a resumed run then continues exactly as the uninterrupted one."""
        self.hierarchy = Hierarchy.build(_csr_parts(matrix), precision=self.precision)
        for key, value in counters.items():
            if key in self.counters():  # (an MPI run's checkpoint holds cg-amg's gather_rows)
                setattr(self, key, int(value))

    def solve(self, matrix, b, x0, rtol, max_iterations) -> tuple[np.ndarray, int, int]:
        """Returns (x, iterations, info); info = 0 on convergence."""
        matrix = _csr_parts(matrix)
        self.built = False  # set when this solve builds a hierarchy
        h = self.hierarchy
        if (h is None or h.size != matrix.size or self.age >= self.reuse_steps
                or self.excess >= rebuild_budget(matrix.size)):
            del h
            return self._fresh_solve(matrix, b, x0, rtol, max_iterations)
        limit = min(max_iterations, 3 * self.fresh_iterations + 10)
        x, it = h.solve(matrix, b, x0, rtol, limit)
        del h
        if it < 0:
            return self._fresh_solve(matrix, b, x0, rtol, max_iterations)
        self.age += 1
        self.excess += max(it - self.fresh_iterations, 0)
        return x, it, 0

    def _fresh_solve(self, matrix, b, x0, rtol, max_iterations):
        self.hierarchy = None  # free the old hierarchy before the new one is built
        self.hierarchy = Hierarchy.build(matrix, precision=self.precision)
        self.builds += 1
        self.built = True
        x, it = self.hierarchy.solve(matrix, b, x0, rtol, max_iterations)
        self.fresh_iterations = max(it, 1)
        self.age = 1
        self.excess = 0
        return x, max(it, 0), 0 if it >= 0 else 1
