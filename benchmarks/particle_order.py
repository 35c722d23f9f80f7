"""Does ordering the particles in memory by cell speed the step up? (issue 17, "3D on one
node"). Builds a benchmark case (``mpsflow bench``'s sizes), permutes its particles into the
chosen order before the run (``ids`` keep the original order, so the outputs do not change)
and times the steps after a warm-up.

    MPSFLOW_THREADS=1 python benchmarks/particle_order.py --size 3d-1m --order none --steps 5
    MPSFLOW_THREADS=1 python benchmarks/particle_order.py --size 3d-1m --order morton --steps 5

Orders: ``none`` (the lattice order the geometry builds: x-major, then y, then z),
``morton`` (Z-order of the cells of the largest radius), ``cells`` (cell-lexicographic).
Prints one JSON line: seconds and microseconds per particle-step and the phases per step.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import mpsflow.simulation as simulation
from mpsflow import load_case
from mpsflow.particles import FIELDS
from mpsflow.studies.bench import case_overrides


def _spread(v: np.ndarray, dim: int) -> np.ndarray:
    """The bits of v spaced ``dim`` apart (Morton interleaving), for v < 2^21."""
    v = v.astype(np.uint64)
    out = np.zeros_like(v)
    for bit in range(21):
        out |= ((v >> np.uint64(bit)) & np.uint64(1)) << np.uint64(dim * bit)
    return out


def order_of(position: np.ndarray, cell: float, order: str) -> np.ndarray:
    c = np.floor((position - position.min(axis=0)) / cell).astype(np.int64)
    if order == "morton":
        key = np.zeros(c.shape[0], dtype=np.uint64)
        for k in range(c.shape[1]):
            key |= _spread(c[:, k], c.shape[1]) << np.uint64(k)
    else:
        key = np.ravel_multi_index(tuple(c.T), tuple(c.max(axis=0) + 1))
    return np.argsort(key, kind="stable")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="3d-1m")
    ap.add_argument("--order", choices=("none", "morton", "cells"), default="none")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    args = ap.parse_args()
    built = simulation.build_geometry

    def reordered(case, bodies=None):
        geometry = built(case, bodies)
        if args.order != "none":
            p = geometry.particles
            perm = order_of(p.position, case.derived().largest_radius, args.order)
            for name in FIELDS:
                setattr(p, name, np.ascontiguousarray(getattr(p, name)[perm]))
        return geometry

    simulation.build_geometry = reordered
    name, overrides = case_overrides(args.size)
    case = load_case(name, {**overrides, "time.end_time":
                            (args.warmup + args.steps) * overrides["time.dt"]})
    sim = simulation.Simulation(case)
    marks = {}

    def clock(s, stats):
        if stats.step == args.warmup:
            marks["t"], marks["phases"] = time.perf_counter(), dict(s.stepper.timings)

    sim.callbacks.append(clock)
    sim.run()
    per_step = (time.perf_counter() - marks["t"]) / args.steps
    phases = {k: round((v - marks["phases"][k]) / args.steps, 3)
              for k, v in sim.stepper.timings.items()}
    print(json.dumps({"size": args.size, "order": args.order, "particles": sim.particles.n,
                      "threads": sim.threads, "s_per_step": round(per_step, 3),
                      "us_per_particle_step": round(1e6 * per_step / sim.particles.n, 3),
                      "phases_s": phases}))


if __name__ == "__main__":
    main()
