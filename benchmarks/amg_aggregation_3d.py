"""The one-process PPE solve on a 3D system with aggregation-based multigrid instead of
mpsflow's classical (Ruge-Stuben) hierarchy: issue 17's "a multigrid setup tuned for the 3D
stencil (smoothed aggregation or stronger coarsening, measured)". benchmarks/amg_strength_3d.py
measures the stronger coarsening.

    MPSFLOW_THREADS=1 python benchmarks/amg_aggregation_3d.py --size 3d:0.01
    MPSFLOW_THREADS=1 python benchmarks/amg_aggregation_3d.py --size 3d-1m

Runs the benchmark case for 3 steps on one thread, assembles the PPE of the last step, and
builds three hierarchies for it: the classical one mpsflow uses, PyAMG's smoothed aggregation
(``smoothed_aggregation_solver`` with its defaults for a symmetric matrix) and plain
aggregation (the same without smoothing the prolongator). Each runs in mpsflow's own PCG
(``multigrid.Hierarchy``, the same V-cycle and Gauss-Seidel smoothing) from zero to rtol 1e-8,
b from the run's pressure. Prints levels, operator complexity (entries of all levels over the
fine matrix's), setup time, iterations and solve time (the second of two solves).
Measurements only, never test assertions.
"""

from __future__ import annotations

import argparse
import time

import numba as nb
import numpy as np
import scipy.sparse as sp

from mpsflow.pressure import multigrid as M
from mpsflow.studies.bench import captured_ppe


def aggregation_levels(smooth: bool):
    """A level builder with ruge_stuben_levels' signature, from PyAMG's aggregation setup."""
    import pyamg

    def build(matrix, max_coarse, max_levels=10):
        options = {} if smooth else {"smooth": None}
        ml = pyamg.smoothed_aggregation_solver(matrix, symmetry="symmetric",
                                               max_coarse=max_coarse, max_levels=max_levels,
                                               keep=False, **options)
        levels = []
        for k, level in enumerate(ml.levels):
            entry = M._Level(sp.csr_matrix(level.A))
            if k < len(ml.levels) - 1:
                entry.P = sp.csr_matrix(level.P)
            levels.append(entry)
        return levels
    return build


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="3d:0.01")
    args = ap.parse_args()
    nb.set_num_threads(1)
    _, system, b = captured_ppe(args.size)
    a = system.csr
    classical = M.ruge_stuben_levels
    builders = {"classical (mpsflow)": classical,
                "smoothed aggregation": aggregation_levels(True),
                "plain aggregation": aggregation_levels(False)}
    try:
        for label, builder in builders.items():
            M.ruge_stuben_levels = builder  # Hierarchy.build looks it up at call time
            t0 = time.perf_counter()
            hierarchy = M.Hierarchy.build(a)
            t1 = time.perf_counter()
            hierarchy.solve(a, b, None, 1e-8, 500)
            t2 = time.perf_counter()
            _, iterations = hierarchy.solve(a, b, None, 1e-8, 500)
            t3 = time.perf_counter()
            coarse = int(np.diff(hierarchy.offsets[1]).sum())
            complexity = (a.data.shape[0] + coarse) / a.data.shape[0]
            print(f"{args.size} {label}: {hierarchy.levels} levels, operator complexity "
                  f"{complexity:.2f}, setup {t1 - t0:.2f} s, {iterations} iterations, solve "
                  f"{1000 * (t3 - t2):.1f} ms ({1000 * (t3 - t2) / max(iterations, 1):.2f} "
                  f"ms per iteration), {a.size:,} rows", flush=True)
    finally:
        M.ruge_stuben_levels = classical


if __name__ == "__main__":
    main()
