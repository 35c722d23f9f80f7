"""Time per step of scheme presets on the paper's dam break, phase by phase.

    MPSFLOW_THREADS=1 python benchmarks/preset_cost.py --spacing 0.003125 --presets textbook,consistent

Each preset runs in this process one after the other: 3 untimed steps, then ``--steps`` timed
steps from the start of the collapse (Δt = 0.001 s × l0 / 0.025 m, as `mpsflow bench`). The
phases are the stepper's own timers (neighbours, explicit step, PPE assembly, PPE solve, and
"gradient", which holds the pressure gradient, the correction and, where the preset has them,
the velocity filter and the particle shifting)."""

from __future__ import annotations

import argparse
import time

from mpsflow.studies.analytic import dam_break_case
from mpsflow.simulation import Simulation


def time_preset(preset: str, spacing: float, steps: int, warmup: int = 3) -> dict:
    import numba

    case = dam_break_case(preset, spacing, end_time=10.0)
    sim = Simulation(case)
    # Simulation.run sets Numba's thread count; stepping directly must too, or the kernels run
    # on every core whatever MPSFLOW_THREADS says (this script did before 2026-12-24).
    numba.set_num_threads(sim.threads)
    stepper = sim.stepper
    for _ in range(warmup):
        stepper.step()
    for key in stepper.timings:
        stepper.timings[key] = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        stepper.step()
    total = time.perf_counter() - start
    return {"preset": preset, "particles": stepper.particles.n, "ms_per_step": 1e3 * total / steps,
            **{k: 1e3 * v / steps for k, v in stepper.timings.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.003125)
    parser.add_argument("--presets", default="textbook,consistent")
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    rows = [time_preset(p, args.spacing, args.steps) for p in args.presets.split(",")]
    keys = ["ms_per_step", "neighbors", "explicit", "ppe_assembly", "ppe_solve", "gradient"]
    print("| preset | particles | " + " | ".join(f"{k} [ms]" for k in keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for r in rows:
        print(f"| {r['preset']} | {r['particles']:,} | "
              + " | ".join(f"{r[k]:.1f}" for k in keys) + " |")


if __name__ == "__main__":
    main()
