"""Run under mpiexec by tests/test_mpi.py: the distributed classical AMG (cg-amg) on a 2D
Poisson matrix cut into one row block per rank (slabs of the grid).

Checks on every rank: each level is the Galerkin operator P^T A P of the whole matrix, P the
ranks' interpolations side by side (assembled from every rank's own block and couplings); the
V-cycle is symmetric (to float64 round-off; in float32 to float32 round-off, with CG's
iterations unchanged); CG with it converges in at most one iteration more than with the
one-process hierarchy (two with the coarsest level solved by a V-cycle), and more without
keeping the rows at the cuts coarse. Prints "ok <rank> <iterations> <one-process iterations>
<levels> <iterations with a coarsest V-cycle> <iterations without the rule>"."""

import sys

import numpy as np
import scipy.sparse as sp
from mpi4py import MPI

from mpsflow.parallel import multigrid
from mpsflow.parallel.multigrid import DistributedHierarchy, _Coupling
from mpsflow.pressure.multigrid import CSR, Hierarchy

comm = MPI.COMM_WORLD
rank, size = comm.Get_rank(), comm.Get_size()
m = 120
second = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
a = sp.csr_matrix(sp.kron(sp.eye(m), second) + sp.kron(second, sp.eye(m))
                  + 1e-3 * sp.eye(m * m))
n = a.shape[0]
offsets = np.array([r * n // size for r in range(size + 1)], dtype=np.int64)
lo, hi = offsets[rank], offsets[rank + 1]
rows = a[lo:hi].tocoo()
inside = (rows.col >= lo) & (rows.col < hi)
block = sp.csr_matrix((rows.data[inside], (rows.row[inside], rows.col[inside] - lo)),
                      shape=(hi - lo, hi - lo))
off = sp.csr_matrix((rows.data[~inside], (rows.row[~inside], rows.col[~inside])),
                    shape=(hi - lo, n))
# Checks 1-4 look at a deep hierarchy: the early gather of a small level where the cuts are
# a large share (GATHER_ROWS, CUT_SHARE) is off for them, and check 5 turns it on.
default_gather = multigrid.GATHER_ROWS
multigrid.GATHER_ROWS = 0
h = DistributedHierarchy(comm, block, off)
# solver.cycle_precision = "float32": the same levels, stored in float32
h32 = DistributedHierarchy(comm, block, off, precision=np.float32)
assert h.depth > 2 and h.sizes == h32.sizes, (h.sizes, h32.sizes)
assert h.blocks[1].data.dtype == np.float64 and h32.blocks[1].data.dtype == np.float32


def scipy_of(c: CSR, shape):
    return sp.csr_matrix((c.data, c.indices.astype(np.int64), c.indptr.astype(np.int64)),
                         shape=shape)


# 1. every level below the finest is P^T A P of the whole matrix
level = a
for k in range(h.depth - 2):
    p = sp.block_diag(comm.allgather(scipy_of(h.P[k], (h.sizes[k], h.sizes[k + 1]))),
                      format="csr")
    level = sp.csr_matrix(p.T @ level @ p)
    starts = np.concatenate([[0], np.cumsum(comm.allgather(h.sizes[k + 1]))])
    mine = np.zeros((h.sizes[k + 1], starts[-1]))
    mine[:, starts[rank]:starts[rank + 1]] = scipy_of(
        h.blocks[k + 1], (h.sizes[k + 1], h.sizes[k + 1])).toarray()
    coupling = h.couplings[k + 1]
    mine[np.ix_(coupling.rows, coupling.columns)] += coupling.block.toarray()
    whole = np.vstack(comm.allgather(mine))
    scale = np.abs(level).max()
    assert np.abs(whole - level.toarray()).max() <= 1e-12 * scale, k

coupling = _Coupling.from_global(comm, offsets, off)


def product(x):
    y = block @ x
    ghosts = coupling.halo.fetch(x)
    if coupling.rows.shape[0]:
        y[coupling.rows] += coupling.block @ ghosts
    return y


def cg_iterations(apply) -> int:
    b = np.sin(np.arange(n) * 0.37)[lo:hi].copy()
    x = np.zeros_like(b)
    r = b.copy()
    z = apply(r).copy()
    p = z.copy()
    rz = comm.allreduce(float(r @ z))
    norm_b = np.sqrt(comm.allreduce(float(b @ b)))
    iterations = 0
    while np.sqrt(comm.allreduce(float(r @ r))) > 1e-8 * norm_b and iterations < 100:
        q = product(p)
        alpha = rz / comm.allreduce(float(p @ q))
        x += alpha * p
        r -= alpha * q
        z = apply(r).copy()
        rz_new = comm.allreduce(float(r @ z))
        p = z + rz_new / rz * p
        rz = rz_new
        iterations += 1
    return iterations


def symmetric(apply, bound=1e-12) -> bool:
    rng = np.random.default_rng(7)
    u, v = rng.normal(size=n), rng.normal(size=n)
    mu = apply(u[lo:hi].copy()).copy()
    mv = apply(v[lo:hi].copy()).copy()
    umv = comm.allreduce(float(u[lo:hi] @ mv))
    vmu = comm.allreduce(float(v[lo:hi] @ mu))
    return abs(umv - vmu) <= bound * abs(umv)


# 2. the V-cycle is symmetric (u . M v = v . M u), and 3. CG to 1e-8 with it needs at most one
# iteration more than with the one-process hierarchy on the whole matrix; also with the
# coarsest level solved by a V-cycle instead of its factors (as above COARSE_DIRECT_ROWS), at
# most two more.
apply = h.preconditioner(CSR.from_scipy(block), coupling)
assert symmetric(apply)
iterations = cg_iterations(apply)
_, serial = Hierarchy.build(a).solve(a, np.sin(np.arange(n) * 0.37), None, 1e-8, 100)
assert 0 < iterations <= serial + 1, (iterations, serial)
# the float32 cycle: symmetric to float32 round-off (not to float64's), and CG with it needs
# the float64 cycle's iterations
apply32 = h32.preconditioner(CSR.from_scipy(block), coupling)
assert symmetric(apply32, 1e-5) and not symmetric(apply32)
assert cg_iterations(apply32) == iterations, (cg_iterations(apply32), iterations)
multigrid.COARSE_DIRECT_ROWS = 0
inexact = DistributedHierarchy(comm, block, off).preconditioner(CSR.from_scipy(block),
                                                                coupling)
assert symmetric(inexact)
with_cycle = cg_iterations(inexact)
assert 0 < with_cycle <= serial + 2, (with_cycle, serial)
multigrid.COARSE_DIRECT_ROWS = 50_000
# 4. without keeping the rows at the cuts coarse, the iterations grow (the rule matters)
multigrid.KEEP_CUT_ROWS_COARSE = False
without_rule = cg_iterations(DistributedHierarchy(comm, block, off).preconditioner(
    CSR.from_scipy(block), coupling))
multigrid.KEEP_CUT_ROWS_COARSE = True
# 5. with the early gather and no limit on its factors, the levels stop where the cut rows
# pass CUT_SHARE of a rank's rows, the gathered level is larger, and CG needs no more
# iterations; with the default limit (GATHER_FILL) this small 5-point matrix's gathered level
# has factors larger than a rank's matrix, so it coarsens on, to the deep hierarchy.
multigrid.GATHER_ROWS = default_gather
default_fill = multigrid.GATHER_FILL
multigrid.GATHER_FILL = 1e9
early = DistributedHierarchy(comm, block, off)
multigrid.GATHER_FILL = default_fill
assert early.depth < h.depth and early.coarse_offsets[-1] > h.coarse_offsets[-1]
assert not early.gather_refused
early_iterations = cg_iterations(early.preconditioner(CSR.from_scipy(block), coupling))
assert 0 < early_iterations <= iterations, (early_iterations, iterations)
refused = DistributedHierarchy(comm, block, off)
assert refused.gather_refused and refused.sizes == h.sizes
print(f"ok {rank} {iterations} {serial} {h.depth} {with_cycle} {without_rule} "
      f"{early_iterations} {early.depth}")
sys.stdout.flush()
