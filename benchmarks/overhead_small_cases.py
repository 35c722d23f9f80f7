"""Per-step cost of the dam break at the sizes of the MPS-Basic comparison (all radii 2.1 l0,
kappa = 0.45e-9 as mps.c, outputs off, one thread), for one or more source trees.

    python benchmarks/overhead_small_cases.py [SRC ...] [--sizes 0.025,0.00625,0.0015625]

Each (tree, size) runs in its own process with PYTHONPATH=SRC (the Numba cache of each tree
is warmed by a first short run). Reported per size: ms/step as the median and the mean of the
CPU time of each step (process time: on a shared machine the wall time also counts the other
processes; a one-thread run uses one core) and the mean wall time, PPE iterations, neighbour
rebuilds, and the share of each phase of Stepper.timings. Run under
`flock /tmp/mpsflow-timing.lock`. Measurements only, never test assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

STEPS = {"0.025": 500, "0.0125": 300, "0.00625": 200, "0.003125": 100, "0.0015625": 60}

_WORKER = r"""
import json, sys, time
import numpy as np
from mpsflow import Simulation, load_case
from mpsflow.studies.bench import paper_courant_dt
spacing, steps = float(sys.argv[1]), int(sys.argv[2])
dt = paper_courant_dt(spacing)
warm = 5
case = load_case("dam-break", {"particles.spacing": spacing, "time.dt": dt,
                               "time.end_time": (warm + steps) * dt, "output.figures": False,
                               "scheme.compressibility": 0.45e-9, "radii.number_density": 2.1,
                               "radii.gradient": 2.1, "radii.laplacian": 2.1})
sim = Simulation(case)
cpu, wall, iters, mark = [], [], [], {}
def clock(s, stats):
    c, w = time.process_time(), time.perf_counter()
    if stats.step == warm:
        mark.update(phases=dict(s.stepper.timings), builds=s.stepper.neighbors.builds)
    elif stats.step > warm:
        cpu.append(c - mark["c"]); wall.append(w - mark["w"]); iters.append(stats.ppe_iterations)
    mark["c"], mark["w"] = c, w
sim.callbacks.append(clock)
sim.run()
phases = {k: v - mark["phases"][k] for k, v in sim.stepper.timings.items()}
total = sum(phases.values())
print(json.dumps({"particles": sim.particles.n, "threads": sim.threads,
                  "cpu_ms_median": 1e3 * float(np.median(cpu)),
                  "cpu_ms_mean": 1e3 * float(np.mean(cpu)),
                  "wall_ms_mean": 1e3 * float(np.mean(wall)),
                  "ppe_iterations": float(np.mean(iters)),
                  "neighbour_builds": sim.stepper.neighbors.builds - mark["builds"],
                  "steps": len(cpu),
                  "outside_step_ms": 1e3 * (sum(wall) - total) / len(wall),
                  "shares": {k: v / sum(wall) for k, v in phases.items()}}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("src", nargs="*", default=[str(Path(__file__).resolve().parents[1] / "src")])
    ap.add_argument("--sizes", default="0.025,0.00625,0.0015625")
    args = ap.parse_args()
    for src in args.src:
        env = dict(os.environ, PYTHONPATH=src, MPSFLOW_THREADS="1", NUMBA_NUM_THREADS="1",
                   OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        print(f"== {src}")
        for size in args.sizes.split(","):
            subprocess.run([sys.executable, "-c", _WORKER, size, "3"], env=env, check=True,
                           capture_output=True)  # warm the cache
            out = subprocess.run([sys.executable, "-c", _WORKER, size, str(STEPS.get(size, 100))],
                                 env=env, check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            shares = " ".join(f"{k} {100 * v:.0f}%" for k, v in r["shares"].items())
            print(f"{size:>10} {r['particles']:>7} particles: CPU {r['cpu_ms_median']:.3f} ms/step "
                  f"median, {r['cpu_ms_mean']:.3f} mean; wall {r['wall_ms_mean']:.3f} mean; "
                  f"{r['ppe_iterations']:.1f} PPE it, {r['neighbour_builds']} list builds in "
                  f"{r['steps']} steps; outside Stepper.step {r['outside_step_ms']:.3f} ms; "
                  f"{shares}", flush=True)


if __name__ == "__main__":
    main()
