"""What one PPE solve costs in PETSc's preconditioners against mpsflow's own: the same captured
matrix, CG from zero to rtol 1e-8, solved by mpsflow's compiled classical AMG on one process
and by PETSc's CG with hypre's BoomerAMG and with GAMG (their defaults) on 1 and N ranks.

    PETSC_DIR=/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real VENV/bin/python \
        benchmarks/petsc_amg_cost.py --size 1m --ranks 1,2 --mpiexec /usr/bin/mpirun

Run it with an interpreter that has petsc4py (README, "Several processes (MPI)"). The matrix
is the last step's PPE of ``mpsflow bench``'s size after 3 steps
(:func:`mpsflow.studies.bench.captured_ppe`), cut into contiguous row blocks for the ranks.
Per solver: set-up and solve seconds (the faster of two solves), iterations and milliseconds
per iteration. One thread per process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _rank_rows(saved, comm):
    """(indptr, indices, data, b, lo, hi, n): the saved system with its rows renumbered so that
    each rank's rows are contiguous, and this rank's range. ``slabs`` (saved["split"]) cuts the
    rows into slabs along x with equal counts, as the distributed step does (each slab keeps
    its particle order); ``rows`` takes contiguous blocks of the particle order."""
    import scipy.sparse as sp

    n = int(saved["n"])
    indptr, indices, data, b = saved["indptr"], saved["indices"], saved["data"], saved["b"]
    if str(saved["split"]) == "slabs" and comm.size > 1:
        x = saved["x"]
        cuts = np.quantile(x, np.arange(1, comm.size) / comm.size)
        slab = np.searchsorted(cuts, x, side="right")
        order = np.argsort(slab, kind="stable")
        a = sp.csr_matrix((data, indices, indptr), shape=(n, n))[order][:, order].tocsr()
        a.sort_indices()
        indptr, indices, data, b = a.indptr, a.indices, a.data, b[order]
        bounds = np.concatenate([[0], np.cumsum(np.bincount(slab, minlength=comm.size))])
        lo, hi = int(bounds[comm.rank]), int(bounds[comm.rank + 1])
    else:
        lo, hi = comm.rank * n // comm.size, (comm.rank + 1) * n // comm.size
    return indptr, indices, data, b, lo, hi, n


class _RowBlock:
    """This rank's rows of a global matrix as the distributed CG sees them (the owned block and
    the couplings to other ranks' rows), for mpsflow's ``cg-amg`` on the saved matrix."""

    def __init__(self, comm, indptr, indices, data, lo, hi, n):
        import scipy.sparse as sp

        from mpsflow.parallel.multigrid import _Coupling, _offsets
        from mpsflow.pressure.multigrid import CSR

        self.comm, self.n_rows, self.n_global = comm, hi - lo, n
        rows = sp.csr_matrix((data[indptr[lo]:indptr[hi]], indices[indptr[lo]:indptr[hi]],
                              indptr[lo:hi + 1] - indptr[lo]), shape=(hi - lo, n)).tocoo()
        inside = (rows.col >= lo) & (rows.col < hi)
        self.block = sp.csr_matrix((rows.data[inside], (rows.row[inside],
                                                        rows.col[inside] - lo)),
                                   shape=(hi - lo, hi - lo))
        self.off = sp.csr_matrix((rows.data[~inside], (rows.row[~inside], rows.col[~inside])),
                                 shape=(hi - lo, n))
        self.block_csr = CSR.from_scipy(self.block)
        self.coupling = _Coupling.from_global(comm, _offsets(comm, hi - lo), self.off)
        self.products = 0.0

    def off_matrix(self):
        return self.off

    def matvec(self, x, out=None):
        from mpsflow.parallel.linalg import DistributedSystem

        start = time.perf_counter()
        try:
            return DistributedSystem.matvec(self, x, out)
        finally:
            self.products += time.perf_counter() - start


def cg_amg_worker(path: str) -> None:
    """Under mpiexec: this rank's rows of the saved matrix, solved with mpsflow's ``cg-amg``
    (the distributed classical AMG, :mod:`mpsflow.parallel.multigrid`)."""
    from mpi4py import MPI

    from mpsflow.parallel.linalg import _distributed_hierarchy, _pcg

    comm = MPI.COMM_WORLD
    indptr, indices, data, b, lo, hi, n = _rank_rows(np.load(path), comm)
    system = _RowBlock(comm, indptr, indices, data, lo, hi, n)
    comm.Barrier()
    start = time.perf_counter()
    hierarchy = _distributed_hierarchy(comm, system)
    comm.Barrier()
    setup = time.perf_counter() - start
    cycles = [0.0, 0]
    apply = hierarchy.preconditioner(system.block_csr, system.coupling)

    def timed(r):
        begin = time.perf_counter()
        try:
            return apply(r)
        finally:
            cycles[0] += time.perf_counter() - begin
            cycles[1] += 1

    b = np.ascontiguousarray(b[lo:hi])
    solves = []
    for _ in range(2):
        cycles[:] = [0.0, 0]
        system.products = 0.0
        comm.Barrier()
        start = time.perf_counter()
        x, iterations, residual = _pcg(system, b, np.zeros_like(b), 1e-8, 1000, timed)
        comm.Barrier()
        solves.append(time.perf_counter() - start)
    probe = np.random.default_rng(0).random(int(hierarchy.coarse_offsets[-1]))
    hierarchy.coarse_solve(probe)
    start = time.perf_counter()
    for _ in range(20):
        hierarchy.coarse_solve(probe)
    coarse_ms = 1000 * (time.perf_counter() - start) / 20
    if comm.rank == 0:
        print(json.dumps({"setup_s": setup, "solve_s": min(solves), "iterations": iterations,
                          "coarse_solve_ms": coarse_ms,
                          "converged": iterations >= 0 and residual <= 1e-7,
                          "vcycle_ms": 1000 * cycles[0] / cycles[1],
                          "vcycles": cycles[1], "levels": [int(v) for v in hierarchy.sizes],
                          "coarsest": int(hierarchy.coarse_offsets[-1]),
                          "products_ms": 1000 * system.products}))


def worker(path: str, method: str) -> None:
    """Under mpiexec: this rank's rows of the saved matrix, solved with PETSc (or mpsflow's
    ``cg-amg``)."""
    if method == "cg-amg":
        cg_amg_worker(path)
        return
    import petsc4py

    petsc4py.init()
    from mpi4py import MPI
    from petsc4py import PETSc

    comm = MPI.COMM_WORLD
    indptr, indices, data, rhs, lo, hi, n = _rank_rows(np.load(path), comm)
    first, last = indptr[lo], indptr[hi]
    index = PETSc.IntType
    a = PETSc.Mat().createAIJ(size=((hi - lo, n), (hi - lo, n)), comm=PETSc.COMM_WORLD,
                              csr=((indptr[lo:hi + 1] - first).astype(index),
                                   indices[first:last].astype(index),
                                   data[first:last]))
    a.assemble()
    ksp = PETSc.KSP().create(comm=PETSc.COMM_WORLD)
    ksp.setType("cg")
    pc = ksp.getPC()
    if method == "petsc-hypre":
        pc.setType("hypre")
        pc.setHYPREType("boomeramg")
    else:
        pc.setType("gamg")
    ksp.setOperators(a)
    ksp.setTolerances(rtol=1e-8, atol=0.0, max_it=1000)
    b = a.createVecLeft()
    b.setArray(rhs[lo:hi])
    x = a.createVecRight()
    comm.Barrier()
    start = time.perf_counter()
    ksp.setUp()
    comm.Barrier()
    setup = time.perf_counter() - start
    solves = []
    for _ in range(2):
        x.set(0.0)
        comm.Barrier()
        start = time.perf_counter()
        ksp.solve(b, x)
        comm.Barrier()
        solves.append(time.perf_counter() - start)
    if comm.rank == 0:
        print(json.dumps({"setup_s": setup, "solve_s": min(solves),
                          "iterations": ksp.getIterationNumber(),
                          "converged": ksp.getConvergedReason() > 0}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1m")
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--mpiexec", default="mpiexec")
    ap.add_argument("--methods", default="cg-amg,petsc-hypre,petsc-gamg",
                    help="solvers over the ranks (cg-amg needs mpi4py only; the PETSc ones "
                         "petsc4py)")
    ap.add_argument("--split", choices=("slabs", "rows"), default="slabs",
                    help="the ranks' rows: slabs along x with equal counts, as the distributed "
                         "step cuts them, or contiguous blocks of the particle order")
    ap.add_argument("--worker", nargs=2, metavar=("NPZ", "METHOD"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        return
    os.environ["MPSFLOW_THREADS"] = "1"
    from mpsflow.parallel import launcher_options
    from mpsflow.pressure.multigrid import CSR, Hierarchy
    from mpsflow.studies.bench import captured_ppe

    import numba

    numba.set_num_threads(1)
    _, system, b, positions = captured_ppe(args.size, with_positions=True)
    a = system.csr.to_scipy()
    rows = []
    start = time.perf_counter()
    hierarchy = Hierarchy.build(a)
    setup = time.perf_counter() - start
    matrix = CSR.from_scipy(a)
    solves = []
    for _ in range(2):
        start = time.perf_counter()
        x, iterations = hierarchy.solve(matrix, b, np.zeros_like(b), 1e-8, 1000)
        solves.append(time.perf_counter() - start)
    apply = hierarchy.preconditioner(matrix)
    apply(b)
    start = time.perf_counter()
    for _ in range(5):
        apply(b)
    rows.append({"solver": "one process (mpsflow's PCG)", "ranks": 1, "setup_s": setup,
                 "solve_s": min(solves), "iterations": iterations, "converged": True,
                 "vcycle_ms": 1000 * (time.perf_counter() - start) / 5})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ppe.npz"
        np.savez(path, indptr=a.indptr, indices=a.indices, data=a.data, b=b, n=a.shape[0],
                 x=positions[:, 0], split=args.split)
        env = dict(os.environ, MPSFLOW_THREADS="1", NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
        for method in args.methods.split(","):
            for ranks in [int(r) for r in args.ranks.split(",")]:
                if method == "cg-amg" and ranks == 1:
                    continue  # (the one-process row)
                done = subprocess.run([args.mpiexec, *launcher_options(args.mpiexec), "-n",
                                       str(ranks), sys.executable, __file__, "--worker",
                                       str(path), method],
                                      capture_output=True, text=True, env=env)
                if done.returncode != 0:
                    sys.exit(f"petsc_amg_cost: {method} on {ranks} ranks failed: "
                             f"{done.stderr.strip()[-1500:]}")
                row = json.loads(done.stdout.strip().splitlines()[-1])
                if "levels" in row:
                    print(f"{method} on {ranks} ranks: rows per level on rank 0 "
                          f"{row.pop('levels')}, gathered coarsest level {row.pop('coarsest')}"
                          f" rows (its solve {row.pop('coarse_solve_ms'):.2f} ms), products "
                          f"{row.pop('products_ms'):.1f} ms in the solve", file=sys.stderr)
                label = "mpsflow `cg-amg`" if method == "cg-amg" else f"`{method}`"
                rows.append({"solver": label, "ranks": ranks, **row})
    print(f"Size `{args.size}`: {a.shape[0]:,} rows, {a.nnz:,} entries; CG from zero to "
          f"rtol 1e-8, one thread per process; ranks' rows: {args.split}.\n")
    print("| solver | ranks | set-up [s] | solve [s] | iterations | ms per iteration | "
          "ms per V-cycle |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        flag = "" if r["converged"] else " (not converged)"
        print(f"| {r['solver']} | {r['ranks']} | {r['setup_s']:.2f} | {r['solve_s']:.3f} | "
              f"{r['iterations']}{flag} | {1000 * r['solve_s'] / max(r['iterations'], 1):.1f} | "
              + (f"{r['vcycle_ms']:.1f} |" if "vcycle_ms" in r else "– |"))


if __name__ == "__main__":
    main()
