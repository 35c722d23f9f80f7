"""Run under mpiexec by tests/test_mpi.py: one case in memory, rank 0 saves the particles, the
diagnostics rows and the instrument readings of every step.

usage: run_case.py CASE STEPS OUT.npz [PRESET] [KEY=VALUE ...]

With MPSFLOW_TEST_CALLBACK=1 a callback that reads the particles (the fluid's largest x)
runs after every step on rank 0."""

import os
import sys

import numpy as np

from mpsflow import parallel
from mpsflow.config import load_case, parse_assignment
from mpsflow.particles import FLUID
from mpsflow.simulation import Simulation

name, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
preset = sys.argv[4] if len(sys.argv) > 4 and "=" not in sys.argv[4] else None
overrides = {"output.vtu": False, "output.hdf5": False, "output.figures": False}
for item in sys.argv[4 + (preset is not None):]:
    key, value = parse_assignment(item)
    overrides[key] = value
case = load_case(name, overrides, preset=preset)
overrides["time.end_time"] = steps * case.time.dt
case = load_case(name, overrides, preset=preset)
sim = Simulation(case, output_dir=None)
seen = []
if os.environ.get("MPSFLOW_TEST_CALLBACK") == "1":
    sim.callbacks.append(lambda s, stats: seen.append(
        s.particles.position[s.particles.kind == FLUID, 0].max()))
summary = sim.run()
if parallel.rank() == 0:
    p = sim.particles
    columns = list(sim.readings[0])
    np.savez(out, position=p.position, velocity=p.velocity, pressure_raw=p.pressure_raw,
             surface=p.surface, steps=sim.step_index, ranks=summary["mpi_ranks"],
             iterations=summary["ppe_iterations_mean"], neg=summary["neg_frac_mean"],
             rows=np.array(sim.rows, dtype=float), columns=np.array(columns),
             readings=np.array([[r[c] for c in columns] for r in sim.readings], dtype=float),
             gathers=summary.get("mpi_host_gathers", -1), seen=np.array(seen),
             levels=getattr(getattr(getattr(sim.stepper, "solver", None), "hierarchy", None),
                            "depth", -1))
