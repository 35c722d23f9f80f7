"""Neighbour search: cell-linked lists giving a Verlet neighbour list in CSR form.

Particles are binned into cells of side ``search_radius`` (counting sort, O(N)); each particle
then scans the 3^d surrounding cells. The list keeps every pair closer than
``search_radius = largest radius + skin``, each particle's neighbours in ascending order;
operators recompute distances from the current positions and apply their own radius, so the
list stays exact while no particle has moved more than skin/2 since it was built (Verlet 1967).
Nothing here is all-pairs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numba as nb
import numpy as np

from .errors import SimulationError
from . import operators as _ops
from .operators import kernel

# Neighbour indices are unsigned 32-bit: half the memory of int64, and Numba skips the
# negative-index wraparound test on every pos[j] access (a sparse gather runs about twice as
# fast). Positions of up to 2^32 particles.
INDEX = np.uint32

# Cap on the number of cells relative to the particle count: a particle flung far away must
# not make the grid allocate gigabytes.
_MAX_CELLS_PER_PARTICLE = 256

PARALLEL = False  # each variant of a kernel sees its own value (see operators.Kernel)


_OFFSETS: dict[int, np.ndarray] = {}


def _cell_offsets(dim: int) -> np.ndarray:
    got = _OFFSETS.get(dim)  # built once per dimension: a small run rebuilds its list often
    if got is None:
        got = _OFFSETS[dim] = np.array(list(itertools.product((-1, 0, 1), repeat=dim)),
                                       dtype=np.int64)
    return got


@nb.njit(cache=True)
def _bin_particles(pos, origin, inv_h, dims):
    n, d = pos.shape
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for k in range(d):
            ck = int((pos[i, k] - origin[k]) * inv_h)
            if ck >= dims[k]:
                ck = dims[k] - 1
            c = c * dims[k] + ck
        cell[i] = c
    ncell = 1
    for k in range(d):
        ncell *= dims[k]
    start = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    return cell, start, order


@nb.njit(cache=True, inline="always")
def _offset_cell(ci, offsets, o, dims):
    """Flat index of the cell at offset row ``o`` from cell ``ci``, or -1 off the grid."""
    c = 0
    for k in range(ci.shape[0]):
        ck = ci[k] + offsets[o, k]
        if ck < 0 or ck >= dims[k]:
            return -1
        c = c * dims[k] + ck
    return c


@nb.njit(cache=True, inline="always")
def _pairs_in_cell(pos, i, c, start, order, r2, out, m, write):
    """Append to ``out`` from ``m`` (when ``write``) the particles of cell ``c`` closer than
    sqrt(r2) to particle i; returns how many there were."""
    d = pos.shape[1]
    found = 0
    for s in range(start[c], start[c + 1]):
        j = order[s]
        if j == i:
            continue
        dist2 = 0.0
        for k in range(d):
            diff = pos[j, k] - pos[i, k]
            dist2 += diff * diff
        if dist2 < r2:
            if write:
                out[m + found] = j
            found += 1
    return found


@nb.njit(cache=True, inline="always")
def _sort_run(values, lo, hi):
    """Insertion sort of values[lo:hi]. The run is 3^d ascending pieces (each cell's particles
    are in index order) of a few tens of entries; Numba's quicksort would add a second to the
    first run's compile time."""
    for a in range(lo + 1, hi):
        v = values[a]
        b = a - 1
        while b >= lo and values[b] > v:
            values[b + 1] = values[b]
            b -= 1
        values[b + 1] = v


@kernel
def _scan_pairs(pos, origin, inv_h, dims, start, order, offsets, r2, fill, indptr, indices):
    """Scan the 3^d cells around each particle. With ``fill`` False, return the number of
    neighbours per particle; with ``fill`` True, write them into ``indices`` at ``indptr``."""
    n, d = pos.shape
    counts = np.zeros(n, dtype=np.int64)
    for i in nb.prange(n):
        ci = np.empty(d, dtype=np.int64)
        for k in range(d):
            ck = int((pos[i, k] - origin[k]) * inv_h)
            ci[k] = min(ck, dims[k] - 1)
        m = indptr[i] if fill else 0
        found = 0
        for o in range(offsets.shape[0]):
            c = _offset_cell(ci, offsets, o, dims)
            if c >= 0:
                found += _pairs_in_cell(pos, i, c, start, order, r2, indices, m + found, fill)
        counts[i] = found
        if fill:
            # Ascending neighbour indices: the PPE rows come out in canonical CSR order and
            # every sum over neighbours has an order independent of the cell layout.
            _sort_run(indices, indptr[i], indptr[i] + found)
    return counts


@nb.njit(cache=True)
def _scan_pairs_once(pos, origin, inv_h, dims, start, order, offsets, r2):
    """The one-thread form of the two passes of :func:`_scan_pairs`: one pass writing the
    neighbours into an array sized by a bound (the particles of the 3^d cells of each cell,
    summed), then trimmed. The distances are computed once instead of twice; the list is the
    same, element for element."""
    n, d = pos.shape
    ncell = start.shape[0] - 1
    ci = np.empty(d, dtype=np.int64)
    bound = 0
    for c in range(ncell):  # candidates of every particle of cell c
        occupied = start[c + 1] - start[c]
        if occupied == 0:
            continue
        rest = c
        for k in range(d - 1, -1, -1):
            ci[k] = rest % dims[k]
            rest //= dims[k]
        around = 0
        for o in range(offsets.shape[0]):
            cc = _offset_cell(ci, offsets, o, dims)
            if cc >= 0:
                around += start[cc + 1] - start[cc]
        bound += occupied * around
    indptr = np.zeros(n + 1, dtype=np.int64)
    work = np.empty(bound, dtype=np.uint32)
    m = 0
    for i in range(n):
        for k in range(d):
            ck = int((pos[i, k] - origin[k]) * inv_h)
            ci[k] = min(ck, dims[k] - 1)
        first = m
        for o in range(offsets.shape[0]):
            c = _offset_cell(ci, offsets, o, dims)
            if c < 0:
                continue
            # Branch-free append: write every candidate, keep it by advancing m only when it
            # is a neighbour. In a run, whether a candidate is within the radius follows no
            # learnt pattern, so a branch on it is often mispredicted: with the branch a
            # rebuild took 186 against 129 us at 584 particles and 1.60 against 1.10 ms at
            # 4,640 (benchmarks/pair_loop_forms.py, timed inside runs).
            for s in range(start[c], start[c + 1]):
                j = order[s]
                dist2 = 0.0
                for k in range(d):
                    diff = pos[j, k] - pos[i, k]
                    dist2 += diff * diff
                work[m] = j
                m += (dist2 < r2) & (j != i)
        _sort_run(work, first, m)  # ascending, as _scan_pairs
        indptr[i + 1] = m
    indices = np.empty(m, dtype=np.uint32)
    for a in range(m):
        indices[a] = work[a]
    return indptr, indices


@kernel
def max_displacement(pos, ref):
    """Largest distance any particle has moved from ``ref``."""
    n, d = pos.shape
    best = 0.0
    if PARALLEL:
        worst = np.empty(n)
        for i in nb.prange(n):
            s = 0.0
            for k in range(d):
                diff = pos[i, k] - ref[i, k]
                s += diff * diff
            worst[i] = s
        for i in range(n):  # a loop, not worst.max(): less code to compile
            best = max(best, worst[i])
    else:  # one pass, no temporary
        for i in range(n):
            s = 0.0
            for k in range(d):
                diff = pos[i, k] - ref[i, k]
                s += diff * diff
            best = max(best, s)
    return np.sqrt(best)


@dataclass
class NeighborList:
    """CSR neighbour list: the neighbours of i are ``indices[indptr[i]:indptr[i+1]]``."""

    indptr: np.ndarray
    indices: np.ndarray
    search_radius: float

    @property
    def n_pairs(self) -> int:
        return int(self.indices.shape[0])


@nb.njit(cache=True)
def _bounds(pos):
    """(lowest, highest coordinate per axis, all finite) in one pass: pos.min(axis=0) and
    pos.max(axis=0) reduce a (N, d) array slowly (190 against 10 us at 4,640 particles,
    benchmarks/pair_loop_forms.py)."""
    n, d = pos.shape
    lo = np.full(d, np.inf)
    hi = np.full(d, -np.inf)
    finite = True
    for i in range(n):
        for k in range(d):
            v = pos[i, k]
            if not np.isfinite(v):
                finite = False
            if v < lo[k]:
                lo[k] = v
            if v > hi[k]:
                hi[k] = v
    return lo, hi, finite


def build_neighbor_list(pos: np.ndarray, search_radius: float) -> NeighborList:
    """All pairs closer than ``search_radius``, found with a cell-linked list."""
    n, dim = pos.shape
    if n == 0:
        return NeighborList(np.zeros(1, np.int64), np.zeros(0, INDEX), search_radius)
    lo, hi, finite = _bounds(pos)
    if not finite:
        raise SimulationError("non-finite particle position in the neighbour search")
    h = float(search_radius)
    dims = np.maximum(1, np.floor((hi - lo) / h).astype(np.int64) + 1)
    ncell = int(np.prod(dims.astype(np.float64)))
    if ncell > _MAX_CELLS_PER_PARTICLE * n + 1_000_000:
        raise SimulationError(
            f"particles spread over {ncell:.3g} search cells (box {lo} to {hi}); "
            "some particle has left the domain")
    offsets = _cell_offsets(dim)
    inv_h = 1.0 / h
    _, start, order = _bin_particles(pos, lo, inv_h, dims)
    if _ops._thread_count() == 1:
        indptr, indices = _scan_pairs_once(pos, lo, inv_h, dims, start, order, offsets, h * h)
        return NeighborList(indptr, indices, search_radius)
    indptr = np.zeros(n + 1, dtype=np.int64)
    indices = np.empty(0, dtype=INDEX)
    counts = _scan_pairs(pos, lo, inv_h, dims, start, order, offsets, h * h, False, indptr,
                         indices)
    np.cumsum(counts, out=indptr[1:])
    indices = np.empty(indptr[-1], dtype=INDEX)
    _scan_pairs(pos, lo, inv_h, dims, start, order, offsets, h * h, True, indptr, indices)
    return NeighborList(indptr, indices, search_radius)


class VerletNeighbors:
    """Neighbour list that is rebuilt only when a particle has moved more than skin/2."""

    def __init__(self, cutoff: float, skin: float):
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.list: NeighborList | None = None
        self._reference: np.ndarray | None = None
        self.builds = 0

    def update(self, pos: np.ndarray) -> NeighborList:
        if (self.list is None or self._reference is None
                or self._reference.shape != pos.shape
                or max_displacement(pos, self._reference) > 0.5 * self.skin):
            self.list = build_neighbor_list(pos, self.cutoff + self.skin)
            self._reference = pos.copy()
            self.builds += 1
        return self.list
