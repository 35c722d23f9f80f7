"""Run under mpiexec by tests/test_mpi.py: which particles have a path to the free surface
when the path crosses the cuts between slabs again and again.

A chain of fluid particles winds through the tank in rows that run the whole width (a
serpentine: each row joins the next at alternating ends), so every slab boundary cuts every
row; one particle at the chain's far end is on the surface. A separate block has no surface
particle. Every rank floods with DistributedStepper._reached and compares the flags of its
own particles with the one-process flood fill of the whole set. Prints "ok <rank> <rounds>"."""

import sys
from types import SimpleNamespace

import numpy as np
from mpi4py import MPI

from mpsflow.neighbors import build_neighbor_list
from mpsflow.parallel.halo import Halo, balanced_cuts, migrate
from mpsflow.parallel.stepper import DistributedStepper
from mpsflow.pressure.assembly import _connected_to_surface

comm = MPI.COMM_WORLD
rank, size = comm.Get_rank(), comm.Get_size()
l0, re = 1.0, 2.1
points = []
rows, length = 6, 60
for r in range(rows):  # rows 3 l0 apart: farther than re, joined only at their ends
    xs = np.arange(length) if r % 2 == 0 else np.arange(length)[::-1]
    points += [(x, 3.0 * r) for x in xs]
    if r < rows - 1:  # the joint up to the next row, at this row's end
        end = xs[-1]
        points += [(end, 3.0 * r + 1.0), (end, 3.0 * r + 2.0)]
chain = len(points)
points += [(x, 30.0 + y) for x in range(20, 30) for y in range(3)]  # a block with no surface
pos_all = np.array(points, dtype=float)
n_total = pos_all.shape[0]
kind_all = np.zeros(n_total, dtype=np.int8)
surface_all = np.zeros(n_total, dtype=np.int8)
surface_all[chain - 1] = 1  # the chain's far end
nl = build_neighbor_list(pos_all, re)
expected = _connected_to_surface(pos_all, kind_all, surface_all, nl.indptr, nl.indices, re)
assert expected[:chain].all() and not expected[chain:].any()

mine = np.array_split(np.arange(n_total), size)[rank]
fields = {"position": pos_all[mine].copy(), "ids": np.arange(n_total)[mine],
          "kind": kind_all[mine].copy(), "surface": surface_all[mine].copy()}
cuts = balanced_cuts(comm, fields["position"][:, 0], l0)
owned = migrate(comm, fields, cuts)
halo = Halo(comm, owned["position"], cuts, re + 2.0 * l0)
local = halo.gather_ghosts(owned)
local_nl = build_neighbor_list(local["position"], re)
rounds = []
real_refresh = halo.refresh
halo.refresh = lambda *arrays: (rounds.append(1), real_refresh(*arrays))[1]
stepper = SimpleNamespace(comm=comm)
reached = DistributedStepper._reached(stepper, halo, local["position"], local["kind"],
                                      local["surface"], local_nl, re)
n_own = halo.n_own
assert np.array_equal(reached[:n_own], expected[local["ids"][:n_own]]), rank
assert np.array_equal(reached[n_own:], expected[local["ids"][n_own:]]), rank
print(f"ok {rank} {len(rounds)}")
sys.stdout.flush()
