"""Where a step over MPI ranks goes, piece by piece: the benchmark dam break (``mpsflow
bench``'s sizes) on N ranks, one Numba thread per rank, with timers around the distributed
step's parts, reported per timed step for every rank.

    python benchmarks/mpi_profile.py --size 1m --ranks 2 --method petsc-hypre \
        --mpiexec /usr/bin/mpirun

(with an interpreter that has petsc4py for the PETSc methods, README "Several processes").
The timers wrap: the decomposition (re-cuts, migration, ghosts), every ghost refresh, the
connectivity flood fill, the local PPE assembly, the split of the owned rows
(``DistributedSystem``), the PETSc matrix, the whole PPE solve, its products with the matrix
and (``cg-amg``) its V-cycles, their exchanges of ghost rows and the hierarchy's set-up, the records' reductions and rank 0's
gathers. Pieces nest (the refreshes are inside the others), so they do not add up to
the step. With ``cg-amg`` it also prints the hierarchy's rows per rank and level and the
size of the gathered coarsest level.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from mpsflow.parallel import launcher_options
from mpsflow.studies.bench import mpi_benchmark_setup

WORKER = r"""
import collections, json, sys, time
from mpi4py import MPI
from mpsflow.parallel import halo as halo_module, linalg, stepper
from mpsflow.studies.bench import timed_simulation

warmup = int(sys.argv[2])
spent = collections.defaultdict(float)


def timed(owner, name, label):
    original = getattr(owner, name, None)
    if original is None:
        return

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent[label] += time.perf_counter() - start

    setattr(owner, name, wrapper)


from mpsflow.parallel import multigrid as distributed_amg
S, L = stepper.DistributedStepper, linalg
for owner, name, label in [
        (S, "_decomposition", "decomposition"), (halo_module.Halo, "refresh", "ghost refreshes"),
        (S, "_reached", "flood fill"), (stepper, "assemble_ppe", "local PPE assembly"),
        (L.DistributedSystem, "__init__", "owned rows split"),
        (L.DistributedSolver, "_petsc_matrix", "PETSc matrix"),
        (L.DistributedSolver, "solve", "PPE solve"), (S, "_reduce_records", "records"),
        (S, "_gather", "rank-0 gathers"), (L.DistributedSystem, "matvec", "PPE products"),
        (L, "_distributed_hierarchy", "cg-amg set-up"),
        (distributed_amg.IndexHalo, "fetch", "cg-amg row exchanges")]:
    timed(owner, name, label)
make_preconditioner = distributed_amg.DistributedHierarchy.preconditioner


def timed_preconditioner(self, *args):
    apply = make_preconditioner(self, *args)

    def timed_apply(r):
        start = time.perf_counter()
        try:
            return apply(r)
        finally:
            spent["cg-amg V-cycles"] += time.perf_counter() - start

    return timed_apply


distributed_amg.DistributedHierarchy.preconditioner = timed_preconditioner
step = S._step


def counted_step(self):
    if self.step_index == warmup:  # the timed steps start: on every rank alike
        spent.clear()
        spent["_start"] = time.perf_counter()
    return step(self)


S._step = counted_step
sim, case, clock = timed_simulation(sys.argv)
sim.run()
steps = int(sys.argv[3])
wall = time.perf_counter() - spent.pop("_start")
report = {k: 1000 * v / steps for k, v in spent.items()}
report["step"] = 1000 * wall / steps
hierarchy = getattr(sim.stepper.solver, "hierarchy", None)
if hasattr(hierarchy, "coarse_offsets"):  # cg-amg: this rank's rows per level, and the
    report["_levels"] = [int(v) for v in hierarchy.sizes]  # gathered coarsest level's
    report["_coarsest"] = int(hierarchy.coarse_offsets[-1])
rows = MPI.COMM_WORLD.gather(report, root=0)
if MPI.COMM_WORLD.Get_rank() == 0:
    print(json.dumps(rows))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1m")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--method", default="cg-amg")
    ap.add_argument("--mpiexec", default=None)
    ap.add_argument("--python", default=sys.executable)
    args = ap.parse_args()
    mpiexec, name, overrides = mpi_benchmark_setup(args, "mpi_profile")
    env = dict(os.environ, MPSFLOW_THREADS="1", NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    done = subprocess.run([mpiexec, *launcher_options(mpiexec), "-n", str(args.ranks),
                           args.python, "-c", WORKER, json.dumps([name, overrides]),
                           str(args.warmup), str(args.steps)],
                          capture_output=True, text=True, env=env)
    if done.returncode != 0:
        sys.exit(f"mpi_profile: the run failed: {done.stderr.strip()[-2000:]}")
    rows = json.loads(done.stdout.strip().splitlines()[-1])
    levels = [r.pop("_levels", None) for r in rows]
    coarsest = rows[0].pop("_coarsest", None)
    for r in rows[1:]:
        r.pop("_coarsest", None)
    pieces = ["step"] + sorted({k for r in rows for k in r} - {"step"})
    print(f"Size `{args.size}` on {args.ranks} ranks, `{args.method}`: ms per timed step "
          f"({args.steps} after {args.warmup} warm-up steps).\n")
    print("| piece | " + " | ".join(f"rank {r}" for r in range(len(rows))) + " |")
    print("|---|" + "---|" * len(rows))
    for piece in pieces:
        print(f"| {piece} | " + " | ".join(f"{r.get(piece, 0.0):.1f}" for r in rows) + " |")
    if coarsest is not None:
        print("\ncg-amg's levels, rows per rank: "
              + "; ".join(f"rank {k}: {', '.join(f'{v:,}' for v in lv)}"
                          for k, lv in enumerate(levels))
              + f"; the gathered coarsest level: {coarsest:,} rows")


if __name__ == "__main__":
    main()
