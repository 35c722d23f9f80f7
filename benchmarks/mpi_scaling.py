"""Strong scaling over MPI ranks: the benchmark dam break (``mpsflow bench``'s sizes) on 1 and
on N ranks, one Numba thread per rank, timed step by step after a warm-up.

    python benchmarks/mpi_scaling.py --size 1m --ranks 1,2 --warmup 3 --steps 10 \
        --out docs/bench/mpi

Per rank count: ms per step (mean of the timed steps), the speed-up over 1 rank, the parallel
efficiency, PPE iterations, the ghosts per rank, the halo traffic per step (bytes sent in ghost
refreshes, summed over ranks, and the messages), and where rank 0's step went (halo: the
decomposition, the last refreshes and the reductions of the records; neighbours, assembly,
solve, the rest). 1 rank is the one-process solver
(``cg-amg``); N ranks use ``solver.mpi_method`` (default the built-in distributed
``cg-amg``; ``--method cg-block-amg`` for block Jacobi; ``--method petsc-gamg`` where
petsc4py is installed, with ``--mpiexec`` naming the launcher of
the MPI it was built against). ``--precision float32`` runs every rank count with
``solver.cycle_precision = "float32"``. Writes mpi.json and mpi.md to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from mpsflow.parallel import launcher_options
from mpsflow.studies.bench import mpi_benchmark_setup

WORKER = r"""
import json, sys
import numpy as np
from mpi4py import MPI
from mpsflow.studies.bench import timed_simulation
sim, case, clock = timed_simulation(sys.argv)
times, iters, marks = clock.times, clock.iterations, clock.marks
summary = sim.run()
comm = MPI.COMM_WORLD
if comm.Get_size() > 1:
    # ghosts and traffic of every rank, from the last step (rank 0 reports)
    st = sim.stepper
    per_rank = comm.gather((st.last_halo_bytes, st.last_ghosts, st.last_messages,
                            st.last_exchanges), root=0)
else:
    per_rank = [(0, 0, 0, 0)]
if comm.Get_rank() == 0:
    total = sum(times)
    phases = {k: v - marks["phases"].get(k, 0.0) for k, v in sim.stepper.timings.items()}
    print(json.dumps({
        "particles": sim.particles.n, "dim": case.dim, "ranks": comm.Get_size(),
        "threads": sim.threads, "ms_per_step": 1000 * total / len(times),
        "ms_per_step_median": 1000 * float(np.median(times)),
        "ppe_iterations": float(np.mean(iters)), "steps": len(times),
        "preconditioner_builds": sim.stepper.pressure_solver.multigrid.builds - marks["builds"],
        "halo_bytes_per_step": int(sum(r[0] for r in per_rank)),
        "ghosts_per_rank": [int(r[1]) for r in per_rank],
        "messages_per_exchange": int(sum(r[2] for r in per_rank)),
        "exchanges_per_step": int(per_rank[0][3]),
        "shares": {k: v / total for k, v in phases.items()}}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1m", help="a size of `mpsflow bench` (1m, 0.003125, 3d:0.01 ...)")
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--method", default="cg-amg", help="solver.mpi_method on N > 1 ranks")
    ap.add_argument("--precision", choices=("float64", "float32"), default=None,
                    help="solver.cycle_precision on every rank count (default: the case's)")
    ap.add_argument("--mpiexec", default=None, help="launcher (default: the one beside python)")
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    mpiexec, name, overrides = mpi_benchmark_setup(args, "mpi_scaling")
    env = dict(os.environ, MPSFLOW_THREADS="1", NUMBA_NUM_THREADS="1")
    rows = []
    for ranks in [int(r) for r in args.ranks.split(",")]:
        extra = launcher_options(mpiexec)
        proc = subprocess.run([mpiexec, *extra, "-n", str(ranks), args.python, "-c", WORKER,
                               json.dumps([name, overrides]), str(args.warmup),
                               str(args.steps)], capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            sys.exit(f"mpi_scaling: {ranks} ranks failed: {proc.stderr.strip()[-2000:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(json.dumps(row), flush=True)
    base = rows[0]["ms_per_step"]
    lines = [f"Size `{args.size}` ({rows[0]['particles']:,} particles, {rows[0]['dim']}D), "
             f"{args.warmup} warm-up + {args.steps} timed steps, 1 Numba thread per rank; "
             f"N > 1 ranks solve with `{args.method}`.", "",
             "| ranks | ms/step | speed-up | efficiency | PPE iterations | preconditioner builds | "
             "ghosts per rank | "
             "halo MB/step | exchanges/step | messages/exchange | rank 0: halo | neighbours | assembly | "
             "solve | rest |", "|" + "---|" * 15]
    for r in rows:
        s = r["shares"]
        halo = s.get("halo", 0.0)
        rest = 1.0 - halo - s["neighbors"] - s["ppe_assembly"] - s["ppe_solve"]
        lines.append(
            f"| {r['ranks']} | {r['ms_per_step']:.1f} | {base / r['ms_per_step']:.2f}× | "
            f"{100 * base / r['ms_per_step'] / r['ranks']:.0f} % | {r['ppe_iterations']:.1f} | "
            f"{r['preconditioner_builds']} | "
            f"{', '.join(f'{g:,}' for g in r['ghosts_per_rank']) if r['ranks'] > 1 else '-'} | "
            f"{r['halo_bytes_per_step'] / 1e6:.2f} | {r['exchanges_per_step']} | "
            f"{r['messages_per_exchange']} | "
            f"{100 * halo:.0f} % | {100 * s['neighbors']:.0f} % | "
            f"{100 * s['ppe_assembly']:.0f} % | {100 * s['ppe_solve']:.0f} % | "
            f"{100 * rest:.0f} % |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "mpi.json").write_text(json.dumps(rows, indent=1) + "\n")
        (args.out / "mpi.md").write_text(text)


if __name__ == "__main__":
    main()
