"""Does a scheme hold the paper's dam break at a fine spacing? Prints p_max and max |u| of the
fluid every 10 steps (--every).

    MPSFLOW_THREADS=1 python benchmarks/fine_stability.py --spacing 0.00078125 --steps 60 --preset consistent
    MPSFLOW_THREADS=1 python benchmarks/fine_stability.py --spacing 0.003125 --steps 8000 \
        --every 1000 --preset consistent --seed 1 [--set scheme.surface_detection=number-density]

Δt = 0.001 s × l0 / 0.025 m (the Courant number of the paper's case, as `mpsflow bench`);
without --preset the case's own scheme (the built-in dam break: the paper's PPE with mps.c's
stabilisers, κ = 0), which diverges here (docs/speed.md, "Stability at fine resolution")."""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpsflow.errors import CaseError
from mpsflow.studies.analytic import dam_break_case, run_dam_break, scheme_changes
from mpsflow.studies.bench import paper_courant_dt


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.00078125)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--preset", default=None)
    parser.add_argument("--every", type=int, default=10, help="report every N steps")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scheme option changed after the preset (a bare word is a string)")
    parser.add_argument("--seed", type=int, default=0, help="> 0: an ensemble member, the "
                        "fluid moved by up to 1e-6 l0 first")
    args = parser.parse_args()
    dt = paper_courant_dt(args.spacing)
    try:
        case = dam_break_case(args.preset, args.spacing, args.steps * dt,
                              scheme_changes(args.set))
    except CaseError as err:
        raise SystemExit(f"error: {err}")
    start = time.perf_counter()
    fluid = None

    def report(s, stats):
        nonlocal fluid
        if fluid is None:
            fluid = s.particles.kind == 0
            print(f"{args.preset or 'case scheme'}: {s.particles.n:,} particles, dt = {dt:g} s",
                  flush=True)
        if s.step_index % args.every == 0:
            speed = np.linalg.norm(s.particles.velocity[fluid], axis=1).max()
            print(f"step {s.step_index}: p_max = {s.particles.pressure_raw[fluid].max():.0f} "
                  f"Pa, max |u| = {speed:.3f} m/s, PPE iterations {stats.ppe_iterations}, "
                  f"{time.perf_counter() - start:.0f} s", flush=True)

    result = run_dam_break(case, seed=args.seed, report=report)
    if result["status"] != "ok":
        print(f"stopped: {result['message']}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
