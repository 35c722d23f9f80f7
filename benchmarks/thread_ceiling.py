"""What two threads can gain on this machine, for the kinds of loop an MPS step is made of: the
ceiling against which issue 17's "2 threads >= 1.7x" in 3D is judged.

    python benchmarks/thread_ceiling.py [--particles 109346] [--repeat 20]

Four compiled (Numba, ``prange``) loops, each timed on 1 and on 2 threads (the least of
``--repeat`` calls after a warm-up), printed as ms per call and the speed-up:

* **compute**: 400 dependent multiply-adds per element on 1M elements held in registers: no
  memory traffic, the cores' arithmetic alone;
* **triad** (McCalpin's STREAM triad, a = b + s c) over three arrays of ``--particles`` x 27
  doubles (about 70 MB at the default): the memory bandwidth the cores share;
* **pair gather**: what a 3D pair kernel does, sum over the Verlet list of w(r_ij) (x_j - x_i)
  for ``--particles`` lattice sites in x, y, z order (neighbour indices near i, as the
  geometry builds them), the list holding every site within 2.5 spacings (the 2.1 l0 radius
  plus the Verlet skin of 0.4 l0): streaming the list and gathering the positions;
* **CSR matvec** of the 2.1-spacing pairs as a sparse matrix (the PPE solve's inner loop).

With ``--captured SIZE`` (a benchmark size such as ``3d:0.01``) it also runs that case for three
steps, assembles its PPE and times mpsflow's own solver pieces on it, on 1 and on 2 threads: the
fine-level product (``multigrid._matvec``, unsigned indices), one Gauss-Seidel sweep, one
V-cycle and the whole PCG solve to rtol 1e-8, and prints the matrix bytes each product streams
against its time (the bandwidth it draws).

Measurements only, never test assertions; run it on an otherwise idle machine (the load
average is printed first).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=False)
def compute(x, rounds):
    out = np.empty_like(x)
    for i in nb.prange(x.shape[0]):
        a = x[i]
        b = 1.0 - 1e-9 * a
        for _ in range(rounds):
            a = a * b + 1e-7
        out[i] = a
    return out


@nb.njit(parallel=True, cache=False)
def triad(a, b, c, s):
    for i in nb.prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


@nb.njit(parallel=True, cache=False)
def pair_gather(pos, start, nbr, re, out):
    for i in nb.prange(pos.shape[0]):
        sx = sy = sz = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dz = pos[j, 2] - pos[i, 2]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            w = re / r - 1.0
            sx += w * dx
            sy += w * dy
            sz += w * dz
        out[i, 0] = sx
        out[i, 1] = sy
        out[i, 2] = sz


@nb.njit(parallel=True, cache=False)
def csr_matvec(start, col, val, x, y):
    for i in nb.prange(start.shape[0] - 1):
        acc = 0.0
        for k in range(start[i], start[i + 1]):
            acc += val[k] * x[col[k]]
        y[i] = acc


def lattice_pairs(n_target: int, radius: float = 2.1):
    """A cubic lattice of about ``n_target`` sites in x, y, z order and, for each site, its
    neighbours within ``radius`` spacings (the 3D MPS stencil), as CSR."""
    side = round(n_target ** (1 / 3))
    grid = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), -1).reshape(-1, 3)
    reach = int(math.floor(radius))
    offsets = np.array([(a, b, c) for a in range(-reach, reach + 1)
                        for b in range(-reach, reach + 1) for c in range(-reach, reach + 1)
                        if 0 < a * a + b * b + c * c <= radius * radius])
    index = (grid[:, 0] * side + grid[:, 1]) * side + grid[:, 2]
    rows, cols = [], []
    for off in offsets:
        other = grid + off
        inside = np.all((other >= 0) & (other < side), axis=1)
        rows.append(index[inside])
        cols.append(((other[inside, 0] * side + other[inside, 1]) * side + other[inside, 2]))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    start = np.zeros(len(grid) + 1, dtype=np.int64)
    np.add.at(start, rows + 1, 1)
    return grid.astype(float), np.cumsum(start), cols.astype(np.int32), len(offsets)


def best(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=109346)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--captured", default=None, help="also time the solver on this benchmark "
                    "size's PPE (e.g. 3d:0.01)")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}; Numba threads available: "
          f"{nb.config.NUMBA_NUM_THREADS}")
    pos, start, nbr, stencil = lattice_pairs(args.particles, 2.5)
    _, a_start, a_col, a_stencil = lattice_pairs(args.particles, 2.1)
    n = len(pos)
    print(f"lattice: {n} sites; {stencil} neighbours per interior site within 2.5 spacings "
          f"({len(nbr)} pairs), {a_stencil} within 2.1 ({len(a_col)} matrix entries)")
    x = np.random.default_rng(1).random(1_000_000)
    m = n * 27
    a, b, c = np.zeros(m), np.ones(m), np.full(m, 2.0)
    out = np.zeros((n, 3))
    val = np.random.default_rng(2).random(len(a_col))
    vec, y = np.random.default_rng(3).random(n), np.zeros(n)
    loops = {
        "compute (400 multiply-adds per element, 1M elements)": lambda: compute(x, 400),
        f"triad over 3 x {m * 8 / 1e6:.0f} MB": lambda: triad(a, b, c, 3.0),
        f"pair gather ({len(nbr) / n:.0f} pairs per particle)":
            lambda: pair_gather(pos, start, nbr, 2.1, out),
        f"CSR matvec ({len(a_col) / n:.0f} entries per row)":
            lambda: csr_matvec(a_start, a_col, val, vec, y),
    }
    print("| loop | 1 thread [ms] | 2 threads [ms] | speed-up |")
    print("|---|---|---|---|")
    for name, fn in loops.items():
        timing = {}
        for threads in (1, 2):
            nb.set_num_threads(threads)
            timing[threads] = best(fn, args.repeat)
        print(f"| {name} | {timing[1]:.2f} | {timing[2]:.2f} | {timing[1] / timing[2]:.2f}x |")
    if args.captured:
        captured(args.captured, args.repeat)


def captured(size: str, repeat: int) -> None:
    """Time mpsflow's PPE solver pieces on the system of one step of benchmark ``size``."""
    from mpsflow.pressure import multigrid as M
    from mpsflow.studies.bench import captured_ppe

    nb.set_num_threads(1)
    _, system, b = captured_ppe(size)
    a = system.csr
    h = M.Hierarchy.build(a)
    n, nnz = a.size, a.data.shape[0]
    matrix_mb = (nnz * 12 + (n + 1) * 4) / 1e6  # float64 values, uint32 indices and pointers
    print(f"\ncaptured PPE of {size}: {n} rows, {nnz} entries ({nnz / n:.1f} per row, "
          f"{matrix_mb:.1f} MB), {h.levels} levels, rows per level "
          f"{np.diff(h.offsets[8]).tolist()}")
    blocks = min(M._MAX_BLOCKS, max(1, n // M._BLOCK_ROWS))
    ptr = a.indptr.astype(np.int64)
    first_half = ptr[(blocks // 2) * n // blocks] / ptr[n]
    print(f"entries in the first half of its {blocks} row blocks: {100 * first_half:.0f} % "
          "(a thread taking a contiguous half of the blocks gets that share of the work)")
    x = np.random.default_rng(0).random(n)
    y, z, xx = np.zeros(n), np.zeros(n), np.zeros(n)
    diag, scratch, frozen = np.zeros(n), np.zeros(n), np.zeros(n)
    M._diagonal(a.indptr, a.indices, a.data, diag)
    # The V-cycle runs in the hierarchy's precision (solver.cycle_precision; float64 here).
    low = h.work.dtype
    low_val, low_diag, low_x = a.data.astype(low), diag.astype(low), x.astype(low)
    low_scratch, low_frozen, low_z = (np.zeros(n, low) for _ in range(3))
    print("| solver piece | 1 thread [ms] | 2 threads [ms] | speed-up | matrix stream, 1 thread |")
    print("|---|---|---|---|---|")
    pieces = {
        "fine-level product": (lambda par: lambda: M._matvec.variant(par)(
            a.indptr, a.indices, a.data, x, y), True),
        "Gauss-Seidel sweep": (lambda par: lambda: M._hybrid_gauss_seidel.variant(par)(
            a.indptr, a.indices, a.data, diag, xx, x, frozen, False), True),
        "V-cycle": (lambda par: lambda: M._vcycle.variant(par)(
            a.indptr, a.indices, low_val, low_diag, low_scratch, low_frozen, h.h_int, h.h_val,
            h.offsets, h.lower, h.work, low_x, low_z), False),
        "PCG solve to 1e-8": (lambda par: lambda: h.solve(a, b, None, 1e-8, 500), False),
    }
    for label, (make, streams) in pieces.items():
        timing = {}
        for threads in (1, 2):
            nb.set_num_threads(threads)
            timing[threads] = best(make(threads > 1), repeat)
        rate = f"{matrix_mb / timing[1]:.1f} GB/s" if streams else ""
        print(f"| {label} | {timing[1]:.3f} | {timing[2]:.3f} | "
              f"{timing[1] / timing[2]:.2f}x | {rate} |")


if __name__ == "__main__":
    main()
