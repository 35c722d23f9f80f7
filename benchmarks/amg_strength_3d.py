"""The one-process PPE solver on a 3D system with other classical-AMG strength thresholds
(issue 17, "a multigrid setup tuned for the 3D stencil"). Runs a benchmark case for a few
steps, assembles the PPE of the last step, and for each threshold builds the hierarchy and
solves A x = b (b from the run's own pressure) from zero to rtol 1e-8: levels, setup time,
iterations, solve time.

    MPSFLOW_THREADS=1 python benchmarks/amg_strength_3d.py --size 3d-1m --theta 0.25 0.5

mpsflow uses 0.25 (PyAMG's default for ruge_stuben_solver); hypre's documentation suggests
0.5 for 3D Laplace problems.
"""

from __future__ import annotations

import argparse
import time

import pyamg.strength

from mpsflow.pressure.multigrid import Hierarchy
from mpsflow.studies.bench import captured_ppe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="3d-1m")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--theta", type=float, nargs="+", default=[0.25, 0.5])
    args = ap.parse_args()
    _, system, b = captured_ppe(args.size, args.steps)
    a = system.csr
    strength = pyamg.strength.classical_strength_of_connection
    for theta in args.theta:
        # ruge_stuben_levels imports the strength function at call time: patch it there
        pyamg.strength.classical_strength_of_connection = (
            lambda m, theta_=theta, **_: strength(m, theta=theta_))
        t0 = time.perf_counter()
        hierarchy = Hierarchy.build(a)
        t1 = time.perf_counter()
        _, iterations = hierarchy.solve(a, b, None, 1e-8, 500)
        t2 = time.perf_counter()
        print(f"theta {theta}: {hierarchy.levels} levels, setup {t1 - t0:.2f} s, "
              f"{iterations} iterations, solve {t2 - t1:.2f} s "
              f"({1000 * (t2 - t1) / max(iterations, 1):.0f} ms per iteration), "
              f"{system.particle.shape[0]:,} rows", flush=True)
    pyamg.strength.classical_strength_of_connection = strength


if __name__ == "__main__":
    main()
