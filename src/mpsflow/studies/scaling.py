"""Tables of docs/scaling.md and the README's MPI table: the measured strong scaling
(``benchmarks/mpi_scaling.py`` writes ``docs/bench/mpi-*/mpi.json``) and a model of larger runs
built from those measurements.

The model is arithmetic on stated assumptions, not a measurement. Per step and rank, with P
ranks of n = N/P particles each, one core per rank:

* compute: c (n + g), c the one-process cost per particle-step measured here at one thread
  (``docs/bench/bench-3d.json`` for 3D) and g the ghosts, on which the kernels also run;
* ghosts: a cube of side s = n^(1/3) spacings per rank (recursive bisection; today's slabs
  cannot cut 10^8 particles into thousands of ranks, a slab must be wider than its ghost
  layer), the layer h = largest radius + 2 spacings thick: g = (s + 2h)^3 - s^3;
* halo traffic: g times the bytes per ghost per step measured here (all refreshes of a step,
  the rows the default solver ``cg-amg`` exchanges included), over the node's link shared by
  its ranks;
* latency: the exchanges of a step measured here, each to the 26 neighbours of a cube, plus
  per CG iteration (the iterations measured here, assumed not to grow with P) 3 reductions of
  log2(P) latencies and one exchange;
* rank 0's gather of the whole set over one link, which a run takes for each checkpoint (the
  diagnostics and instruments are reduced across the ranks every step, and the frames are
  written in per-rank pieces), and
  the memory of the whole set, which rank 0 holds (every rank builds the whole case at set-up
  today).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .tables import md_table

# Assumptions of the model (a cluster this project has not measured): an InfiniBand HDR
# class network (200 Gb/s = 25 GB/s per node; 10 GB/s taken, a shared-link margin), 2 us per
# message, 32 cores per node.
LINK_BYTES_PER_S = 10e9
LATENCY_S = 2e-6
CORES_PER_NODE = 32
GATHER_BYTES_PER_PARTICLE = 8 * (2 * 3 + 3) + 1 + 8  # position, velocity, 3 scalars, flag, id
RANK0_BYTES_PER_PARTICLE = 800  # the one-process footprint measured at a million (README)

# docs/bench/mpi-<key>/mpi.json; "builtin" holds the block-Jacobi runs (the first built-in
# solver, the default before cg-amg).
MEASURED_LABELS = {"cg-amg": "`cg-amg` (built in, default)",
                   "builtin": "`cg-block-amg` (built in)", "petsc-hypre": "`petsc-hypre`",
                   "petsc-gamg": "`petsc-gamg`"}


def load_measured(root: Path) -> dict[str, list[dict]]:
    """The rows of each ``docs/bench/mpi-<solver>/mpi.json`` present."""
    out = {}
    for key in MEASURED_LABELS:
        path = root / "docs" / "bench" / f"mpi-{key}" / "mpi.json"
        if path.is_file():
            out[key] = json.loads(path.read_text())
    return out


def measured_table(measured: dict[str, list[dict]]) -> str:
    """One row per (solver, rank count); speed-ups over the one-process row of the same run
    (the same interpreter: the PETSc runs use Debian's Python 3.11.2, the built-in runs the
    venv's 3.11.7)."""
    body = []
    for key, rows in measured.items():
        base = next((r for r in rows if r["ranks"] == 1), None)
        for r in rows:
            s = r["shares"]
            halo = s.get("halo", 0.0)
            speed = (f"{base['ms_per_step'] / r['ms_per_step']:.2f}×" if base is not None
                     else "–")
            ghosts = r["ghosts_per_rank"]
            body.append([
                MEASURED_LABELS[key] if r["ranks"] > 1 else "one process (`cg-amg`)",
                str(r["ranks"]), f"{r['particles']:,}", f"{r['ms_per_step']:.0f}", speed,
                f"{r['ppe_iterations']:.1f}",
                f"{max(ghosts):,}" if r["ranks"] > 1 else "–",
                f"{r['halo_bytes_per_step'] / 1e6:.2f}" if r["ranks"] > 1 else "–",
                str(r["exchanges_per_step"]) if r["ranks"] > 1 else "–",
                f"{100 * s['ppe_solve']:.0f} %", f"{100 * halo:.0f} %"])
    return md_table(["PPE solver", "ranks", "particles", "ms/step", "speed-up",
                     "PPE it/step", "ghosts per rank", "halo MB/step", "exchanges/step",
                     "solve share", "halo share"], body).strip("\n")


def model_rows(measured: dict[str, list[dict]], c_3d: float, particles: float = 1e8,
               nodes=(1, 10, 100), largest_radius: float = 2.1) -> list[dict]:
    """The model's per-step times for ``particles`` 3D particles on each node count."""
    solver = (measured.get("cg-amg") or measured.get("petsc-hypre")
              or measured.get("petsc-gamg"))
    two = next(r for r in solver if r["ranks"] == 2)
    ghosts_measured = sum(two["ghosts_per_rank"])
    bytes_per_ghost = two["halo_bytes_per_step"] / max(ghosts_measured, 1)
    exchanges = two["exchanges_per_step"]
    iterations = two["ppe_iterations"]
    h = largest_radius + 2.0
    rows = []
    for count in nodes:
        ranks = count * CORES_PER_NODE
        n = particles / ranks
        s = n ** (1.0 / 3.0)
        g = (s + 2 * h) ** 3 - s ** 3
        compute = c_3d * (n + g)
        halo = g * bytes_per_ghost * CORES_PER_NODE / LINK_BYTES_PER_S
        latency = (exchanges * 26 + iterations * (26 + 3 * math.log2(max(ranks, 2)))) \
            * LATENCY_S
        gather = particles * GATHER_BYTES_PER_PARTICLE / LINK_BYTES_PER_S
        rows.append({"nodes": count, "ranks": ranks, "per_rank": n, "ghosts": g,
                     "compute": compute, "halo": halo, "latency": latency, "gather": gather,
                     "rank0_gb": particles * RANK0_BYTES_PER_PARTICLE / 1e9,
                     "bytes_per_ghost": bytes_per_ghost})
    return rows


def model_table(rows: list[dict]) -> str:
    body = []
    for r in rows:
        step = r["compute"] + r["halo"] + r["latency"]
        body.append([str(r["nodes"]), f"{r['ranks']:,}", f"{r['per_rank']:,.0f}",
                     f"{r['ghosts']:,.0f}", f"{r['compute']:.3f}", f"{r['halo']:.4f}",
                     f"{r['latency']:.4f}", f"{step:.3f}", f"{r['gather']:.2f}",
                     f"{r['rank0_gb']:.0f}"])
    return md_table(["nodes", "ranks", "particles per rank", "ghosts per rank",
                     "compute [s]", "halo [s]", "latency [s]", "step [s]",
                     "rank-0 gather per checkpoint [s]", "rank-0 memory [GB]"], body).strip("\n")


def one_thread_3d_cost(root: Path) -> float:
    """Seconds per particle-step of the one-process 3D million, one thread (bench-3d.json)."""
    rows = json.loads((root / "docs" / "bench" / "bench-3d.json").read_text())
    row = next(r for r in rows if r["size"] == "3d-1m" and r["threads"] == 1)
    return row["ms_per_step"] / 1000.0 / row["particles"]
