"""What the PPE's flood fill costs (mps.c's rule: which inner particles have a path to a
Dirichlet particle), in its forms, on the state of a benchmark size after 3 steps:

* ``pass + queue``: ``assembly._connected_to_surface``, one pass in index order, then a
  breadth-first flood from the particles reached after their turn (one thread);
* ``parts``: ``assembly._connected_in_queues``, the same on contiguous parts of the
  particles, one part per thread at the same time (the form of several threads);
* ``breadth-first``: the form before the pass, written out below: one flood of every particle
  from the surface (on several threads it was one such flood per thread, each from its run
  of the surface particles).

    MPSFLOW_THREADS=2 python benchmarks/flood_fill.py --size 1m

Prints milliseconds per call (the mean of 5 after one warm-up call) and checks that every form
marks the same particles. ``parts`` runs on the Numba thread count (MPSFLOW_THREADS).
"""

from __future__ import annotations

import argparse
import time

import numba as nb
import numpy as np

from mpsflow.operators import DUMMY, squared_distance


@nb.njit(cache=True)
def breadth_first(pos, kind, surface, indptr, indices, re):
    """The flood fill before the pass in index order (kept to time against)."""
    n = pos.shape[0]
    reached = np.zeros(n, dtype=np.bool_)
    queue = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for i in range(n):
        if kind[i] != DUMMY and surface[i] == 1:
            reached[i] = True
            queue[tail] = i
            tail += 1
    while head < tail:
        i = queue[head]
        head += 1
        for m in range(indptr[i], indptr[i + 1]):
            j = indices[m]
            if reached[j] or kind[j] == DUMMY:
                continue
            if squared_distance(pos, i, j) < re * re:
                reached[j] = True
                queue[tail] = j
                tail += 1
    return reached


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1m", help="a benchmark size (mpsflow bench --sizes)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from mpsflow import Simulation, load_case
    from mpsflow.operators import _thread_count
    from mpsflow.pressure.assembly import (AssemblyBuffers, _connected_in_queues,
                                           _connected_to_surface)
    from mpsflow.studies.bench import case_overrides

    name, overrides = case_overrides(args.size)
    case = load_case(name, {**overrides, "time.end_time": 3 * overrides["time.dt"],
                            "output.hdf5": False})
    sim = Simulation(case)
    sim.run()
    st, p, d = sim.stepper, sim.particles, sim.stepper.derived
    nl = st.neighbors.update(p.position)
    state = (p.position, p.kind, p.surface, nl.indptr, nl.indices, d.re_laplacian)
    threads = _thread_count()
    queue = AssemblyBuffers().queue(threads, p.n)
    forms = {"pass + queue": lambda: _connected_to_surface(*state),
             f"parts ({threads} thread(s))": lambda: _connected_in_queues(*state, queue),
             "breadth-first": lambda: breadth_first(*state)}
    reference = _connected_to_surface(*state)
    print(f"Size `{args.size}`: {p.n:,} particles, {int(reference.sum()):,} reached.\n")
    print("| form | ms per call | same particles |")
    print("|---|---|---|")
    for label, form in forms.items():
        same = bool(np.array_equal(form(), reference))
        start = time.perf_counter()
        for _ in range(args.repeat):
            form()
        ms = 1000 * (time.perf_counter() - start) / args.repeat
        print(f"| {label} | {ms:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
