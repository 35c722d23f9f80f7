"""Run under mpiexec by tests/test_mpi.py: migration and ghost exchange on random particles.

Checks, on every rank: each particle is owned by exactly one rank after a migration, including
a particle that crossed two slabs in one step; the ghosts are exactly the other ranks'
particles within the halo width of this rank's slab; a refresh gives every ghost its owner's
current value. Prints "ok <rank>" when all hold (an AssertionError otherwise)."""

import sys

import numpy as np
from mpi4py import MPI

from mpsflow.parallel.halo import Halo, balanced_cuts, migrate, owner_of

comm = MPI.COMM_WORLD
rank, size = comm.Get_rank(), comm.Get_size()
spacing, width = 0.1, 0.35
rng = np.random.default_rng(12345)  # the same global set on every rank
n_total = 400
x_all = np.sort(rng.uniform(0.0, 2.0, n_total))
pos_all = np.column_stack([x_all, rng.uniform(0.0, 1.0, n_total)])
ids_all = np.arange(n_total, dtype=np.int64)

# Start from an arbitrary distribution: contiguous chunks of ids, not slabs.
chunk = np.array_split(np.arange(n_total), size)[rank]
fields = {"position": pos_all[chunk].copy(), "ids": ids_all[chunk].copy(),
          "value": 10.0 * ids_all[chunk].astype(float)}
cuts = balanced_cuts(comm, fields["position"][:, 0], spacing)
assert np.all(np.diff(cuts) >= 0)
owned = migrate(comm, fields, cuts)
counts = comm.allgather(owned["ids"].size)
assert sum(counts) == n_total, counts
assert max(counts) - min(counts) <= 0.1 * n_total / size + 8, counts  # balanced
every = np.concatenate(comm.allgather(owned["ids"]))
assert np.array_equal(np.sort(every), ids_all)  # each particle owned once
assert np.all(owner_of(cuts, owned["position"][:, 0]) == rank)
assert np.all(np.diff(owned["ids"]) > 0)  # sorted by id

# One particle jumps from the first slab to the last (over every slab between).
jumper = int(comm.bcast(owned["ids"][0] if rank == 0 else None, root=0))
if rank == 0:
    owned["position"][0, 0] = cuts[size - 1] + 0.5 * (2.0 - cuts[size - 1])
owned = migrate(comm, owned, cuts)
holder = comm.allgather(bool(np.any(owned["ids"] == jumper)))
assert holder == [r == size - 1 for r in range(size)], holder
assert sum(comm.allgather(owned["ids"].size)) == n_total

# Ghosts: exactly the others' particles within `width` of this slab.
halo = Halo(comm, owned["position"], cuts, width)
local = halo.gather_ghosts(owned)
everything = {k: np.concatenate(comm.allgather(v)) for k, v in owned.items()}
x = everything["position"][:, 0]
lo, hi = cuts[rank], cuts[rank + 1]
near = (x >= lo - width) & (x < hi + width) & (owner_of(cuts, x) != rank)
expected = np.sort(everything["ids"][near])
got = np.sort(local["ids"][halo.n_own:])
assert np.array_equal(got, expected), (rank, got.size, expected.size)
assert np.array_equal(local["ids"][:halo.n_own], owned["ids"])

# A refresh brings each ghost its owner's new value.
owned_value = local["value"]
owned_value[:halo.n_own] = -owned["ids"] * 3.0
owned_value[halo.n_own:] = np.nan
halo.refresh(owned_value)
assert np.array_equal(owned_value[halo.n_own:], -local["ids"][halo.n_own:] * 3.0)
print(f"ok {rank}")
sys.stdout.flush()
