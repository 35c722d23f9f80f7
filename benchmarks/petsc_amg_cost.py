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


def worker(path: str, method: str) -> None:
    """Under mpiexec: this rank's rows of the saved matrix, solved with PETSc."""
    import petsc4py

    petsc4py.init()
    from mpi4py import MPI
    from petsc4py import PETSc

    comm = MPI.COMM_WORLD
    saved = np.load(path)
    n = int(saved["n"])
    lo, hi = comm.rank * n // comm.size, (comm.rank + 1) * n // comm.size
    indptr = saved["indptr"]
    first, last = indptr[lo], indptr[hi]
    index = PETSc.IntType
    a = PETSc.Mat().createAIJ(size=((hi - lo, n), (hi - lo, n)), comm=PETSc.COMM_WORLD,
                              csr=((indptr[lo:hi + 1] - first).astype(index),
                                   saved["indices"][first:last].astype(index),
                                   saved["data"][first:last]))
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
    b.setArray(saved["b"][lo:hi])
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
    _, system, b = captured_ppe(args.size)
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
    rows.append({"solver": "mpsflow `cg-amg`", "ranks": 1, "setup_s": setup,
                 "solve_s": min(solves), "iterations": iterations, "converged": True})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ppe.npz"
        np.savez(path, indptr=a.indptr, indices=a.indices, data=a.data, b=b, n=a.shape[0])
        env = dict(os.environ, MPSFLOW_THREADS="1", OMP_NUM_THREADS="1")
        for method in ("petsc-hypre", "petsc-gamg"):
            for ranks in [int(r) for r in args.ranks.split(",")]:
                done = subprocess.run([args.mpiexec, *launcher_options(args.mpiexec), "-n",
                                       str(ranks), sys.executable, __file__, "--worker",
                                       str(path), method],
                                      capture_output=True, text=True, env=env)
                if done.returncode != 0:
                    sys.exit(f"petsc_amg_cost: {method} on {ranks} ranks failed: "
                             f"{done.stderr.strip()[-1500:]}")
                row = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append({"solver": f"`{method}`", "ranks": ranks, **row})
    print(f"Size `{args.size}`: {a.shape[0]:,} rows, {a.nnz:,} entries; CG from zero to "
          f"rtol 1e-8, one thread per process.\n")
    print("| solver | ranks | set-up [s] | solve [s] | iterations | ms per iteration |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        flag = "" if r["converged"] else " (not converged)"
        print(f"| {r['solver']} | {r['ranks']} | {r['setup_s']:.2f} | {r['solve_s']:.3f} | "
              f"{r['iterations']}{flag} | {1000 * r['solve_s'] / max(r['iterations'], 1):.1f} |")


if __name__ == "__main__":
    main()
