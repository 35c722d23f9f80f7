"""Check that `mpsflow bench --compare-mpsbasic` times the same flow in both codes.

    python benchmarks/mpsbasic_same_flow.py MPS_BASIC_BINARY [--size 0.025] [--steps 200]

Runs the comparison case of one size (mpsflow's dam break with MPS-Basic's relaxation, every
radius 2.1 l0, the settings `mpsflow bench` writes for MPS-Basic) for the given number of steps
in both codes, then compares the fluid particles at the end. MPS-Basic writes its particles
in the order of its input file (src/particles_exporter.cpp, toProf), the order mpsflow keeps,
so the particles are compared one by one. Prints the largest position difference in l0, the
front (largest fluid x) and the mean speed of each code.
"""

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mpsflow import Simulation, load_case
from mpsflow.casetools import export_case
from mpsflow.particle_io import read_particle_file
from mpsflow.studies.bench import compare_case, mpsbasic_settings

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("binary", type=Path, help="MPS-Basic executable")
    parser.add_argument("--size", default="0.025", help="particle spacing [m]")
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    name, overrides = compare_case(args.size)
    dt = overrides["time.dt"]
    case = load_case(name, {**overrides, "time.end_time": args.steps * dt})
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _, particles = export_case(case, tmp / "input.prof", "prof")
        settings = mpsbasic_settings(case, particles.position, "./input.prof",
                                     (args.steps + 0.5) * dt)
        # one frame more than the bench writes: the last step (src/simulation.cpp saves when
        # time - startTime >= outputPeriod * fileNumber)
        settings = "".join(f"outputPeriod: {args.steps * dt * (1 - 1e-6)!r}\n"
                           if line.startswith("outputPeriod:") else line + "\n"
                           for line in settings.splitlines())
        (tmp / "settings.yml").write_text(settings)
        (tmp / "result").mkdir()
        subprocess.run([str(args.binary), "--setting", str(tmp / "settings.yml"), "--output",
                        str(tmp / "result")], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=True,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
        last = sorted((tmp / "result" / "prof").glob("output_*.prof"))[-1]
        theirs = read_particle_file(last, dim=case.dim)
    sim = Simulation(case)
    sim.run()
    fluid = sim.particles.kind == 0
    ours_pos, ours_vel = sim.particles.position[fluid], sim.particles.velocity[fluid]
    their_fluid = theirs.kind == 0
    if their_fluid.sum() != fluid.sum():
        sys.exit(f"MPS-Basic has {their_fluid.sum()} fluid particles, mpsflow {fluid.sum()}")
    their_pos, their_vel = theirs.position[their_fluid], theirs.velocity[their_fluid]
    l0 = case.particles.spacing
    print(f"size {args.size}, {particles.n} particles, {args.steps} steps (t = {theirs.time})")
    print(f"max |position difference|: {np.abs(ours_pos - their_pos).max() / l0:.2e} l0")
    print(f"front x [m]: mpsflow {ours_pos[:, 0].max():.6f}, MPS-Basic "
          f"{their_pos[:, 0].max():.6f}")
    print(f"mean |u| [m/s]: mpsflow {np.linalg.norm(ours_vel, axis=1).mean():.6f}, MPS-Basic "
          f"{np.linalg.norm(their_vel, axis=1).mean():.6f}")
