"""Where the time of a whole run goes: a built-in case run twice in this process (the second
timed, its kernels loaded), with the stepper's phase timers per step, the neighbour-list and
multigrid builds and the mean PPE iterations.

    MPSFLOW_THREADS=1 python benchmarks/run_phases.py [--case dam-break] [--spacing L]
        [--steps N] [--skin S ...]

``--spacing`` sets l0 with Δt scaled as in `mpsflow bench`; ``--skin`` (in l0, several allowed)
reruns with another Verlet skin (step.NEIGHBOUR_SKIN; the results do not depend on it, only
the speed). Outputs are off. Measurements only, never test assertions.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mpsflow.step as step_module
from mpsflow import Simulation, load_case
from mpsflow.studies.bench import paper_courant_dt


def timed_run(case_name: str, overrides: dict) -> tuple[float, Simulation]:
    Simulation(load_case(case_name, overrides)).run()  # load (or compile) the kernels
    sim = Simulation(load_case(case_name, overrides))
    start = time.perf_counter()
    sim.run()
    return time.perf_counter() - start, sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="dam-break")
    ap.add_argument("--spacing", type=float, default=None, help="l0 [m] (default: the case's)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--skin", type=float, nargs="*", default=[step_module.NEIGHBOUR_SKIN])
    args = ap.parse_args()
    overrides = {"output.figures": False, "output.vtu": False, "output.hdf5": False}
    if args.spacing is not None:
        overrides.update({"particles.spacing": args.spacing,
                          "time.dt": paper_courant_dt(args.spacing)})
    dt = overrides.get("time.dt") or load_case(args.case).time.dt
    overrides["time.end_time"] = args.steps * dt
    for skin in args.skin:
        step_module.NEIGHBOUR_SKIN = skin
        wall, sim = timed_run(args.case, overrides)
        st = sim.stepper
        phases = {k: round(1e6 * v / args.steps) for k, v in st.timings.items()}
        outside = 1e6 * (wall - sum(st.timings.values())) / args.steps
        mg = st.pressure_solver.multigrid
        iterations = float(np.mean([row[7] for row in sim.rows[1:]])) if sim.rows else 0.0
        print(f"{args.case}, {sim.particles.n} particles, {args.steps} steps, skin {skin} l0: "
              f"{1e6 * wall / args.steps:.0f} us a step; per step (us): {phases}, outside "
              f"the stepper {outside:.0f}; {st.neighbors.builds} list builds, "
              f"{mg.builds if mg is not None else 0} hierarchy builds, {iterations:.1f} PPE "
              "iterations on average")


if __name__ == "__main__":
    main()
