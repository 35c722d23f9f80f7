"""Memory over a long run: resident set size every 10,000 steps of a 100,000-step run.

    python benchmarks/memory_soak.py [--steps 100000] [--out runs/soak]

A small dam break (l0 = 0.05 m, 50 fluid particles, dt = 0.001 s) with every output on
(frames every 1 s, diagnostics and instruments every step, checkpoints every 10,000 steps).
Prints a Markdown table; docs/robustness.md quotes it.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from mpsflow import Simulation, load_case


def rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        pages = int(handle.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=Path("runs/soak"))
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    dt = 0.001
    case = load_case("dam-break", {"particles.spacing": 0.05, "time.dt": dt,
                                   "time.end_time": args.steps * dt, "time.courant_limit": 1.0,
                                   "output.interval": 1.0, "output.figures": False,
                                   "output.checkpoint_every": 10_000})
    sim = Simulation(case, output_dir=args.out)
    samples = []
    start = time.perf_counter()

    def sample(s, stats):
        if stats.step % 10_000 == 0:
            samples.append((stats.step, rss_mb(), time.perf_counter() - start))

    sim.callbacks.append(sample)
    samples.append((0, rss_mb(), 0.0))
    sim.run()
    print("| step | RSS [MB] | wall [s] |")
    print("|---|---|---|")
    for step, rss, wall in samples:
        print(f"| {step} | {rss:.1f} | {wall:.0f} |")
    growth = samples[-1][1] - samples[1][1]
    print(f"\nRSS growth from step {samples[1][0]} to {samples[-1][0]}: {growth:+.1f} MB")


if __name__ == "__main__":
    main()
