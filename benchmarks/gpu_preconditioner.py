"""CG iterations of the GPU step's PPE solve, multigrid against Jacobi, at several sizes.

Iteration counts do not depend on the hardware, so numba's CUDA simulator measures them where
there is no GPU (slowly: minutes a size at a few thousand particles):

    NUMBA_ENABLE_CUDASIM=1 python benchmarks/gpu_preconditioner.py --sizes 0.05,0.025,0.0125 --steps 3

For each size of the paper's dam break (l0 in m, the benchmark's dt and kappa, see
mpsflow.studies.bench.case_overrides) it runs the GPU step for ``--steps`` steps with
solver.gpu_method = cg-amg and with cg-jacobi, and prints the mean iterations per step and
the bytes per particle of the arrays the step holds on the device (the multigrid hierarchy
included; counted from the arrays, so the simulator gives what a GPU would hold).
"""

from __future__ import annotations

import argparse
import json
import time

from mpsflow.config import load_case
from mpsflow.simulation import Simulation
from mpsflow.studies.bench import case_overrides


def iterations(size: str, method: str, steps: int) -> dict:
    name, overrides = case_overrides(size)
    case = load_case(name, {**overrides, "device": "gpu", "solver.gpu_method": method})
    sim = Simulation(case)
    counts = []
    start = time.perf_counter()
    for _ in range(steps):
        counts.append(sim.stepper.step().ppe_iterations)
    return {"size": size, "method": method, "particles": sim.particles.n,
            "rows": sim.stepper.nrow, "iterations": counts,
            "mean": sum(counts) / len(counts), "seconds": time.perf_counter() - start,
            "device_bytes_per_particle": sim.stepper.device_bytes() / sim.particles.n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="0.05,0.025,0.0125")
    parser.add_argument("--steps", type=int, default=3)
    args = parser.parse_args()
    rows = []
    for size in args.sizes.split(","):
        for method in ("cg-amg", "cg-jacobi"):
            rows.append(iterations(size.strip(), method, args.steps))
            print(json.dumps(rows[-1]), flush=True)
    print("| l0 [m] | particles | PPE rows | CG iterations per step: multigrid | Jacobi | "
          "device bytes/particle: multigrid | Jacobi |")
    print("|---|---|---|---|---|---|---|")
    for amg, jac in zip(rows[::2], rows[1::2]):
        print(f"| {amg['size']} | {amg['particles']} | {amg['rows']} | {amg['mean']:.1f} | "
              f"{jac['mean']:.1f} | {amg['device_bytes_per_particle']:.0f} | "
              f"{jac['device_bytes_per_particle']:.0f} |")


if __name__ == "__main__":
    main()
