"""The PPE solve with the V-cycle in float64 and in float32 (solver.cycle_precision), CG in
float64 both ways, on the system a benchmark size assembles after 3 steps.

    MPSFLOW_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/mixed_precision_vcycle.py
        [--sizes 0.0015625,1m,3d:0.01,3d-1m] [--repeat 5]

Both runs call the shipped compiled PCG (``multigrid._pcg``); the precision of the cycle is the
dtype of the hierarchy values, work vectors and rounded matrix values handed to it. The
hierarchy is built once; each solve starts from zero with rtol = 1e-8 and includes the
rounding of the matrix values. Prints iterations, the float64 relative residual, the largest
difference to the float64-cycle solution (relative to its largest value) and the best and
median times, alternating the two precisions. The float32 cycle takes the float64 hierarchy's
values rounded, as Hierarchy.build(precision=np.float32) stores them. Measurements only, never
test assertions.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpsflow.pressure import multigrid as mg
from mpsflow.studies.bench import captured_ppe


def solver(a, h, dtype):
    """solve(b) -> (x, iterations) with the cycle in ``dtype``."""
    h_val = tuple(v.astype(dtype) for v in h.h_val)
    work = h.work.astype(dtype)
    n = a.size
    cg = tuple(np.zeros(n) for _ in range(4))
    low = tuple(np.zeros(n, dtype) for _ in range(5))
    buffer = np.empty(a.data.size, dtype)

    def solve(b):
        x = np.zeros_like(b)
        # the matrix's values in the cycle's precision, as Hierarchy.solve hands them over
        # (a.data itself in float64, rounded in each solve in float32)
        low_val = a.data
        if dtype != np.float64:
            np.copyto(buffer, a.data, casting="same_kind")
            low_val = buffer
        it = mg._pcg(a.indptr, a.indices, a.data, b, x, 1e-8, 500, h.h_int, h_val, h.offsets,
                     h.lower, work, *cg, *low, low_val)
        return x, int(it)

    return solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="0.0015625,1m,3d:0.01,3d-1m")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print("| size | rows | entries | cycle | iterations | relative residual | "
          "max diff / max x | best [ms] | median [ms] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for size in args.sizes.split(","):
        _, system, b = captured_ppe(size)
        a = system.csr
        h = mg.Hierarchy.build(a)
        solvers = {"float64": solver(a, h, np.float64), "float32": solver(a, h, np.float32)}
        x_ref, _ = solvers["float64"](b)  # also compiles both
        solvers["float32"](b)
        times = {k: [] for k in solvers}
        result = {}
        for _ in range(args.repeat):
            for key, solve in solvers.items():
                start = time.perf_counter()
                result[key] = solve(b)
                times[key].append(time.perf_counter() - start)
        bs = a.to_scipy()
        for key, (x, it) in result.items():
            res = np.linalg.norm(b - bs @ x) / np.linalg.norm(b)
            diff = np.abs(x - x_ref).max() / np.abs(x_ref).max()
            print(f"| {size} | {a.size:,} | {a.data.size:,} | {key} | {it} | {res:.2e} | "
                  f"{diff:.1e} | {1e3 * min(times[key]):.1f} | "
                  f"{1e3 * np.median(times[key]):.1f} |", flush=True)


if __name__ == "__main__":
    main()
