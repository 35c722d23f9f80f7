"""Slab decomposition, particle migration and ghost (halo) exchange over MPI.

The domain is cut into one slab per rank along x (axis 0), each holding about the same number
of particles; the cuts follow the flow because they are recomputed from the particles at every
step (:func:`balanced_cuts`). A rank owns the particles inside its slab and holds, behind them,
copies ("ghosts") of every particle of the other ranks within ``halo`` of its slab, so that each
operator gives its owned particles the same sums as on one process. Exchanges go to any rank
whose (extended) slab holds a particle, not only to the next one: a slab thinner than the halo
and a particle crossing two slabs in one step are handled alike.
"""

from __future__ import annotations

import numpy as np

# Histogram bins per spacing when placing cuts: the cuts are then good to a quarter spacing.
_BINS_PER_SPACING = 4
_MAX_BINS = 1 << 22


def balanced_cuts(comm, x: np.ndarray, spacing: float) -> np.ndarray:
    """Slab boundaries (size + 1 values, -inf and +inf at the ends) that give every rank the
    same share of the particles, from a global histogram of x (a function of the particles
    only, not of which rank holds them: every rank gets the same cuts)."""
    from mpi4py import MPI

    size = comm.Get_size()
    lo = comm.allreduce(float(x.min()) if x.size else np.inf, op=MPI.MIN)
    hi = comm.allreduce(float(x.max()) if x.size else -np.inf, op=MPI.MAX)
    cuts = np.full(size + 1, np.inf)
    cuts[0] = -np.inf
    if not np.isfinite(lo) or hi <= lo:
        return cuts
    width = spacing / _BINS_PER_SPACING
    nbins = int(min(_MAX_BINS, max(1, np.ceil((hi - lo) / width))))
    width = (hi - lo) / nbins
    local = np.bincount(np.clip(((x - lo) / width).astype(np.int64), 0, nbins - 1),
                        minlength=nbins).astype(np.int64)
    total = np.empty_like(local)
    comm.Allreduce(local, total, op=MPI.SUM)
    cumulative = np.cumsum(total)
    n = cumulative[-1]
    for k in range(1, size):
        b = int(np.searchsorted(cumulative, k * n / size))
        cuts[k] = lo + (b + 1) * width
    cuts[size] = np.inf
    return cuts


def owner_of(cuts: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The rank whose slab [cuts[r], cuts[r+1]) holds each x."""
    return np.searchsorted(cuts[1:-1], x, side="right").astype(np.int64)


def _take(fields: dict, index: np.ndarray) -> dict:
    return {name: value[index] for name, value in fields.items()}


def _concatenate(parts: list[dict], like: dict) -> dict:
    return {name: np.concatenate([p[name] for p in parts]) if parts else like[name][:0]
            for name in like}


def migrate(comm, fields: dict, cuts: np.ndarray) -> dict:
    """Send every owned particle to the rank whose slab holds it; return the particles this
    rank owns now, sorted by their ids (so the local order is a function of the particles
    alone, which keeps a run bit-reproducible on resume)."""
    size, me = comm.Get_size(), comm.Get_rank()
    owner = owner_of(cuts, fields["position"][:, 0])
    outgoing = [None if r == me else _take(fields, np.flatnonzero(owner == r))
                for r in range(size)]
    incoming = comm.alltoall(outgoing)
    incoming[me] = _take(fields, np.flatnonzero(owner == me))
    mine = _concatenate(incoming, fields)
    return _take(mine, np.argsort(mine["ids"], kind="stable"))


class Halo:
    """Which owned particles each other rank needs as ghosts, and the exchange that refreshes
    the ghosts' copy of any per-particle array.

    The local arrays hold the ``n_own`` owned particles first, then the ghosts grouped by the
    rank they came from, in rank order and, within a rank, in its owned order."""

    def __init__(self, comm, position: np.ndarray, cuts: np.ndarray, width: float):
        size, me = comm.Get_size(), comm.Get_rank()
        self.comm = comm
        self.n_own = position.shape[0]
        x = position[:, 0]
        self.send_index = []
        for r in range(size):
            if r == me:
                self.send_index.append(np.zeros(0, np.int64))
            else:
                near = (x >= cuts[r] - width) & (x < cuts[r + 1] + width)
                self.send_index.append(np.flatnonzero(near))
        counts = comm.alltoall([idx.size for idx in self.send_index])
        self.recv_counts = np.asarray(counts, dtype=np.int64)
        self.n_ghost = int(self.recv_counts.sum())
        self.sent = int(sum(idx.size for idx in self.send_index))
        # Traffic of this halo so far (for the scaling benchmark): bytes sent, exchanges.
        self.bytes_sent = 0
        self.exchanges = 0

    @property
    def n_local(self) -> int:
        return self.n_own + self.n_ghost

    def gather_ghosts(self, fields: dict) -> dict:
        """Owned fields followed by the ghosts' fields (a new dict of new arrays)."""
        outgoing = [_take(fields, idx) for idx in self.send_index]
        self.bytes_sent += sum(a.nbytes for part in outgoing for a in part.values())
        self.exchanges += 1
        incoming = self.comm.alltoall(outgoing)
        parts = [fields] + [incoming[r] for r in range(len(incoming))
                            if r != self.comm.Get_rank()]
        return _concatenate(parts, fields)

    def refresh(self, *arrays: np.ndarray) -> None:
        """Overwrite the ghost rows of each local array (length n_local) with the owners'
        current values, in place."""
        if not arrays:
            return
        me = self.comm.Get_rank()
        outgoing = [tuple(a[idx] for a in arrays) for idx in self.send_index]
        self.bytes_sent += sum(a.nbytes for part in outgoing for a in part)
        self.exchanges += 1
        incoming = self.comm.alltoall(outgoing)
        for k, a in enumerate(arrays):
            parts = [incoming[r][k] for r in range(len(incoming)) if r != me]
            if parts:
                a[self.n_own:] = np.concatenate(parts)
