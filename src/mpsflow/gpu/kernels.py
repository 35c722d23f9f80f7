"""CUDA kernels of the GPU step (numba-cuda).

Each kernel is the device twin of a CPU kernel of :mod:`mpsflow.operators` or
:mod:`mpsflow.pressure` (named in its docstring) and applies the same formula in the same
order of operations, so the two paths agree to round-off. The formulas they share are not
written twice (:func:`device_twin`): the weight function (the paper's eq. 4), the squared
distance, the 2x2/3x3 inverse, n* with the neighbour count, the viscous sum, the collision
impulses, the velocity divergence, P-hat, the pair sum of the pressure gradients and the size of a PPE row are compiled
for the device from the very Python functions that the CPU kernels are compiled from. What
differs is the order of the neighbour sums (cell order here, index order on the CPU).

Every kernel is a grid-stride loop (``for i in range(cuda.grid(1), n, cuda.gridsize(1))``),
so that any launch size covers all particles: the stepper launches a full grid on a GPU and a
single thread in numba's CUDA simulator, whose cost is per thread. Reductions are in two
stages: each thread of a kernel sums its own elements in a fixed order into ``partials[slot,
thread]``, then one block folds them to one sum per thread (:func:`fold_partials`) and one
thread adds those (:func:`sum_folded`); no stage needs block synchronisation. With the particles
sorted by index inside each cell, every sum has one order: a run on one GPU, with one launch
size, is reproducible bit for bit.

Neighbours come from a cell-linked list (cell size = the list's cutoff) turned into a CSR
Verlet list with a skin, as on the CPU.
"""

from __future__ import annotations

import math
import types

from numba import cuda, float64

from .. import operators as ops
from ..pressure import assembly

FLUID, WALL, DUMMY = ops.FLUID, ops.WALL, ops.DUMMY
MAX_THREADS = 128  # threads per block on a GPU
SCAN_CHUNK = 512  # entries one thread scans serially in the prefix sums



def device_twin(cpu_function, **twins):
    """A device function compiled from the Python source of a compiled CPU helper of
    mpsflow.operators, its calls to other shared helpers bound to their device twins: one
    definition of each formula for both paths."""
    f = cpu_function.py_func
    scope = dict(f.__globals__)
    scope.update(twins)
    fn = types.FunctionType(f.__code__, scope, f.__name__, f.__defaults__, f.__closure__)
    return cuda.jit(device=True)(fn)


# The shared formulas: the CPU's own Python functions, compiled for the device.
squared_distance = device_twin(ops.squared_distance)
weight = device_twin(ops.weight)
small_inverse = device_twin(ops.small_inverse)
non_dummy_weight = device_twin(ops.non_dummy_weight, squared_distance=squared_distance,
                               weight=weight)
minimum_pressure_at = device_twin(ops.minimum_pressure_at, squared_distance=squared_distance)
pair_gradient_sum_at = device_twin(ops.pair_gradient_sum_at,
                                   non_dummy_weight=non_dummy_weight)
corrected_gradient_sums = device_twin(ops.corrected_gradient_sums,
                                      non_dummy_weight=non_dummy_weight)
corrected_gradient_at = device_twin(ops.corrected_gradient_at,
                                    corrected_gradient_sums=corrected_gradient_sums,
                                    small_inverse=small_inverse)
row_entries_at = device_twin(assembly.row_entries_at, squared_distance=squared_distance)
density_and_count_at = device_twin(ops.density_and_count_at,
                                   squared_distance=squared_distance, weight=weight)
viscous_sum_at = device_twin(ops.viscous_sum_at, squared_distance=squared_distance,
                             weight=weight)
store_sums = device_twin(ops.store_sums)
collide_at = device_twin(ops.collide_at, squared_distance=squared_distance)
divergence_sum_at = device_twin(ops.divergence_sum_at, squared_distance=squared_distance,
                                weight=weight)


@cuda.jit(device=True)
def row_times(a_ptr, a_col, a_val, x, r):
    """(A x)_r of a CSR matrix."""
    s = 0.0
    for m in range(a_ptr[r], a_ptr[r + 1]):
        s += a_val[m] * x[a_col[m]]
    return s


# ---------------------------------------------------------------------------------------------
# Cell-linked list and the Verlet list
# ---------------------------------------------------------------------------------------------

@cuda.jit(device=True)
def _axis_cell(x, lower, inv_h, n):
    """Cell coordinate along one axis, clamped to the grid: clamping is monotone and keeps two
    coordinates one cell apart at most one cell apart, so particles outside the grid (splash)
    still find every neighbour, in the edge cells."""
    if not (x == x):  # NaN: the finiteness check stops the run; never index with it
        return 0
    c = int(math.floor((x - lower) * inv_h))
    if c < 0:
        return 0
    if c > n - 1:
        return n - 1
    return c


@cuda.jit
def cell_index(pos, lower, inv_h, dims, cell):
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        flat = 0
        stride = 1
        for k in range(pos.shape[1]):
            flat += _axis_cell(pos[i, k], lower[k], inv_h, dims[k]) * stride
            stride *= dims[k]
        cell[i] = flat


@cuda.jit
def count_in_cells(cell, counts):
    for i in range(cuda.grid(1), cell.shape[0], cuda.gridsize(1)):
        cuda.atomic.add(counts, cell[i], 1)


@cuda.jit
def place_in_cells(cell, cursor, order):
    for i in range(cuda.grid(1), cell.shape[0], cuda.gridsize(1)):
        slot = cuda.atomic.add(cursor, cell[i], 1)
        order[slot] = i


@cuda.jit
def sort_cells(start, order):
    """Each cell's particles by index (insertion sort, cells hold a few dozen): the atomics
    place them in arrival order, which changes from run to run on a GPU."""
    for c in range(cuda.grid(1), start.shape[0] - 1, cuda.gridsize(1)):
        lo = start[c]
        for a in range(lo + 1, start[c + 1]):
            v = order[a]
            b = a - 1
            while b >= lo and order[b] > v:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = v


@cuda.jit
def neighbour_pass(pos, start, order, lower, inv_h, dims, cut2, ptr, out, write):
    """Pairs i != j closer than the cutoff, from the 3^d cells around i's (CPU:
    neighbors.build_neighbor_list). ``write`` False counts them into out[i]; True writes
    the neighbours of i into out[ptr[i]:ptr[i+1]] (``ptr`` the scan of the counts)."""
    n, d = pos.shape
    for i in range(cuda.grid(1), n, cuda.gridsize(1)):
        c0 = _axis_cell(pos[i, 0], lower[0], inv_h, dims[0])
        c1 = _axis_cell(pos[i, 1], lower[1], inv_h, dims[1])
        c2 = 0
        if d == 3:
            c2 = _axis_cell(pos[i, 2], lower[2], inv_h, dims[2])
        count = 0
        at = 0
        if write:
            at = ptr[i]
        for e in range(max(c2 - 1, 0), min(c2 + 2, dims[2])):
            for b in range(max(c1 - 1, 0), min(c1 + 2, dims[1])):
                for a in range(max(c0 - 1, 0), min(c0 + 2, dims[0])):
                    flat = a + dims[0] * (b + dims[1] * e)
                    for m in range(start[flat], start[flat + 1]):
                        j = order[m]
                        if j != i and squared_distance(pos, i, j) < cut2:
                            if write:
                                out[at + count] = j
                            count += 1
        if not write:
            out[i] = count


# ---------------------------------------------------------------------------------------------
# Prefix sums (CSR offsets) and reductions
# ---------------------------------------------------------------------------------------------

@cuda.jit
def chunk_sums(values, sums):
    n = values.shape[0]
    for t in range(cuda.grid(1), (n + SCAN_CHUNK - 1) // SCAN_CHUNK, cuda.gridsize(1)):
        lo = t * SCAN_CHUNK
        s = 0
        for k in range(lo, min(lo + SCAN_CHUNK, n)):
            s += values[k]
        sums[t] = s


@cuda.jit
def scan_chunk_sums(sums):
    """Exclusive scan of the chunk totals in place, the grand total in the last entry (one
    thread: there are n / SCAN_CHUNK of them)."""
    if cuda.grid(1) == 0:
        run = 0
        for t in range(sums.shape[0] - 1):
            v = sums[t]
            sums[t] = run
            run += v
        sums[sums.shape[0] - 1] = run


@cuda.jit
def write_offsets(values, sums, out):
    """out[k] = sum of values[:k] for k <= n (out has n + 1 entries)."""
    n = values.shape[0]
    for t in range(cuda.grid(1), (n + SCAN_CHUNK - 1) // SCAN_CHUNK, cuda.gridsize(1)):
        lo = t * SCAN_CHUNK
        run = sums[t]
        for k in range(lo, min(lo + SCAN_CHUNK, n)):
            out[k] = run
            run += values[k]
    if cuda.grid(1) == 0:
        out[n] = sums[sums.shape[0] - 1]


@cuda.jit
def fold_partials(partials, count, folded):
    """folded[k, t] = sum of partials[k, t::width] (one block per row k, width its threads):
    the first half of finish_sums, in a fixed order and without block synchronisation."""
    k = cuda.blockIdx.x
    t = cuda.threadIdx.x
    width = cuda.blockDim.x
    s = 0.0
    for m in range(t, count, width):
        s += partials[k, m]
    folded[k, t] = s


@cuda.jit
def sum_folded(folded, width, out):
    """out[k] = sum of folded[k, :width], serially (one thread per row)."""
    k = cuda.grid(1)
    if k < folded.shape[0]:
        s = 0.0
        for t in range(width):
            s += folded[k, t]
        out[k] = s


@cuda.jit
def fold_max(partials, count, folded):
    """folded[0, t] = max of partials[0, t::width] (non-negative entries)."""
    t = cuda.threadIdx.x
    width = cuda.blockDim.x
    s = 0.0
    for m in range(t, count, width):
        if partials[0, m] > s:
            s = partials[0, m]
    folded[0, t] = s


@cuda.jit
def max_folded(folded, width, out):
    if cuda.grid(1) == 0:
        s = 0.0
        for t in range(width):
            if folded[0, t] > s:
                s = folded[0, t]
        out[0] = s


@cuda.jit
def displacement_partials(pos, reference, partials):
    """Per-thread maxima of |r_i - r_ref,i|^2 (a non-finite position counts as infinite)."""
    top = 0.0
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        v = 0.0
        for k in range(pos.shape[1]):
            diff = pos[i, k] - reference[i, k]
            v += diff * diff
        if not (v <= math.inf):
            v = math.inf
        if v > top:
            top = v
    partials[0, cuda.grid(1)] = top


@cuda.jit
def count_nonfinite(pos, vel, counter):
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        bad = False
        for k in range(pos.shape[1]):
            if not (abs(pos[i, k]) < math.inf and abs(vel[i, k]) < math.inf):
                bad = True
        if bad:
            cuda.atomic.add(counter, 0, 1)


@cuda.jit
def fill(values, value):
    for k in range(cuda.grid(1), values.shape[0], cuda.gridsize(1)):
        values[k] = value


@cuda.jit
def copy_values(source, target):
    for k in range(cuda.grid(1), source.shape[0], cuda.gridsize(1)):
        target[k] = source[k]


@cuda.jit
def copy_rows(source, target):
    for i in range(cuda.grid(1), source.shape[0], cuda.gridsize(1)):
        for k in range(source.shape[1]):
            target[i, k] = source[i, k]


@cuda.jit
def scatter_rows(index, values, target):
    """target[index[m]] = values[m]: a moving wall's positions or velocities."""
    for m in range(cuda.grid(1), index.shape[0], cuda.gridsize(1)):
        for k in range(values.shape[1]):
            target[index[m], k] = values[m, k]


# ---------------------------------------------------------------------------------------------
# The explicit step
# ---------------------------------------------------------------------------------------------

@cuda.jit
def viscous_gravity_acceleration(pos, vel, kind, ptr, nbr, re, coef, gravity, out):
    """operators.viscous_gravity_acceleration: g + nu Lap(u) (eq. 7), coef = nu 2d/(n0 lam)."""
    n, d = pos.shape
    for i in range(cuda.grid(1), n, cuda.gridsize(1)):
        for k in range(d):
            out[i, k] = 0.0
        if kind[i] != FLUID:
            continue
        store_sums(out, i, viscous_sum_at(pos, vel, ptr, nbr, re, coef, i))
        for k in range(d):
            out[i, k] += gravity[k]


@cuda.jit
def explicit_move(pos, vel, acc, kind, dt):
    """operators.explicit_move: u* = u + dt a, r* = r + dt u* (fluid)."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        if kind[i] != FLUID:
            continue
        for k in range(pos.shape[1]):
            vel[i, k] += dt * acc[i, k]
            pos[i, k] += dt * vel[i, k]


@cuda.jit
def collide_velocities(pos, vel, old, kind, ptr, nbr, distance, restitution, wall_share,
                       hits):
    """operators.collide, first loop: Koshizuka's collision model (mps-notes 1.5) on the
    velocities, partners at their velocities ``old`` from before the collision step, a wall
    partner giving ``wall_share`` of the impulse (operators.WALL_SHARES)."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        if kind[i] != FLUID:
            continue
        count = collide_at(pos, vel, old, kind, ptr, nbr, distance, restitution, wall_share, i)
        if count:
            cuda.atomic.add(hits, 0, count)


@cuda.jit
def collide_positions(pos, vel, old, kind, dt):
    """operators.collide, second loop: each fluid particle moves by its velocity change dt."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        if kind[i] != FLUID:
            continue
        for k in range(pos.shape[1]):
            pos[i, k] += (vel[i, k] - old[i, k]) * dt


# ---------------------------------------------------------------------------------------------
# Number density, surface, sources
# ---------------------------------------------------------------------------------------------

@cuda.jit
def number_density_and_count(pos, ptr, nbr, re, density, count):
    """operators.number_density_and_count: eq. (5) and the neighbours closer than re."""
    re2 = re * re
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        density[i], count[i] = density_and_count_at(pos, ptr, nbr, re, re2, i)


@cuda.jit
def number_density(pos, ptr, nbr, re, out):
    """operators.number_density: eq. (5) over all neighbours."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        s = 0.0
        for m in range(ptr[i], ptr[i + 1]):
            s += weight(math.sqrt(squared_distance(pos, i, nbr[m])), re)
        out[i] = s


# Surface tests (pressure/surface.py): n* < beta n0, N < beta_N N0, or both.
SURFACE_NUMBER_DENSITY, SURFACE_NEIGHBOUR_COUNT, SURFACE_COMBINED = 0, 1, 2


@cuda.jit
def surface_flags(density, count, kind, mode, density_limit, count_limit, surface):
    for i in range(cuda.grid(1), kind.shape[0], cuda.gridsize(1)):
        by_density = density[i] < density_limit
        by_count = count[i] < count_limit
        if mode == SURFACE_NUMBER_DENSITY:
            flag = by_density
        elif mode == SURFACE_NEIGHBOUR_COUNT:
            flag = by_count
        else:
            flag = by_density and by_count
        surface[i] = 1 if (kind[i] != DUMMY and flag) else 0


@cuda.jit
def velocity_divergence(pos, vel, ptr, nbr, re, n0, out):
    """operators.velocity_divergence: d/n0 sum_j (u_j - u_i).r_ij w_ij / r_ij^2."""
    coef = pos.shape[1] / n0
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        out[i] = coef * divergence_sum_at(pos, vel, ptr, nbr, re, i)


# Sources (pressure/sources.py): the paper's eq. (9), and Tanaka & Masunaga (2010).
SOURCE_STANDARD, SOURCE_TANAKA_MASUNAGA = 0, 1


@cuda.jit(device=True)
def _source(mode, density, n_start, divergence, i, n0, dt, rho, gamma):
    """sources.standard_source: rho gamma (n*_i - n0)/(dt^2 n0); sources.tanaka_masunaga_source:
    -rho <div u*>_i / dt + gamma rho (n^k_i - n0)/(n0 dt^2)."""
    if mode == SOURCE_STANDARD:
        return (rho * gamma / (dt * dt * n0)) * (density[i] - n0)
    return (-rho / dt) * divergence[i] + (rho * gamma / (n0 * dt * dt)) * (n_start[i] - n0)


# ---------------------------------------------------------------------------------------------
# The PPE: connectivity, assembly in CSR, solution
# ---------------------------------------------------------------------------------------------

@cuda.jit
def reach_start(kind, surface, reached):
    for i in range(cuda.grid(1), kind.shape[0], cuda.gridsize(1)):
        reached[i] = 1 if (kind[i] != DUMMY and surface[i] == 1) else 0


@cuda.jit
def reach_spread(pos, kind, ptr, nbr, re2, reached, changed):
    """One sweep of the flood fill of assembly._connected_to_surface: a non-dummy particle is
    reached when a reached non-dummy neighbour lies within re. Sweeps repeat until none
    changes (a reached flag only ever turns on, so the races between threads are benign)."""
    for i in range(cuda.grid(1), kind.shape[0], cuda.gridsize(1)):
        if reached[i] or kind[i] == DUMMY:
            continue
        for m in range(ptr[i], ptr[i + 1]):
            j = nbr[m]
            if reached[j] and kind[j] != DUMMY and squared_distance(pos, i, j) < re2:
                reached[i] = 1
                changed[0] = 1
                break


@cuda.jit
def ppe_row_counts(pos, surface, row_of, particle, ptr, nbr, re2, reached, counts,
                   unconnected):
    """assembly._row_counts (the same per-particle function): the entries of each row;
    counts the inner rows without a path to a Dirichlet particle."""
    for r in range(cuda.grid(1), particle.shape[0], cuda.gridsize(1)):
        i = particle[r]
        if surface[i] == 0 and not reached[i]:
            cuda.atomic.add(unconnected, 0, 1)
        counts[r] = row_entries_at(pos, surface, row_of, ptr, nbr, re2, i)


@cuda.jit
def ppe_fill(pos, kind, surface, row_of, particle, ptr, nbr, re, coef, diag_extra,
             dirichlet_diag, reached, source_mode, density, n_start, divergence, n0, dt, rho,
             gamma, pressure_raw, a_ptr, a_col, a_val, inv_diag, rhs, x0):
    """assembly._fill_rows with the diagonal first in each row, the row's right-hand side
    (the source, 0 on Dirichlet rows), its Jacobi inverse and the previous pressure as the
    start of CG. Matrix of mps-notes 1.6 scaled by rho: A_ij = -a w_ij, A_ii = a sum w_ij +
    rho kappa/dt^2, doubled where the particle has no path to a Dirichlet particle."""
    re2 = re * re
    for r in range(cuda.grid(1), particle.shape[0], cuda.gridsize(1)):
        i = particle[r]
        start = a_ptr[r]
        x0[r] = pressure_raw[i]
        a_col[start] = r
        if surface[i] != 0:  # Dirichlet row: P_i = 0
            a_val[start] = dirichlet_diag
            inv_diag[r] = 1.0 / dirichlet_diag
            rhs[r] = 0.0
            continue
        at = start + 1
        diag = 0.0
        for m in range(ptr[i], ptr[i + 1]):
            j = nbr[m]
            if kind[j] == DUMMY:
                continue
            r2 = squared_distance(pos, i, j)
            if not (r2 > 0.0 and r2 < re2):
                continue
            w = weight(math.sqrt(r2), re)
            diag += coef * w
            if surface[j] == 0:
                a_col[at] = row_of[j]
                a_val[at] = -coef * w
                at += 1
        diag += diag_extra
        if not reached[i]:
            diag *= 2.0
        a_val[start] = diag
        inv_diag[r] = 1.0 / diag
        rhs[r] = _source(source_mode, density, n_start, divergence, i, n0, dt, rho, gamma)


@cuda.jit
def spmv_dot(a_ptr, a_col, a_val, x, y, partials):
    """y = A x, and per-thread sums of x.y into partials[0]."""
    s_xy = 0.0
    for r in range(cuda.grid(1), x.shape[0], cuda.gridsize(1)):
        s = row_times(a_ptr, a_col, a_val, x, r)
        y[r] = s
        s_xy += x[r] * s
    partials[0, cuda.grid(1)] = s_xy


@cuda.jit
def cg_start(b, ax, inv_diag, r, z, p, partials):
    """r = b - A x0, z = D^-1 r, p = z; per-thread sums of r.z, r.r and b.b (rows 0, 1, 2)."""
    rz = 0.0
    rr = 0.0
    bb = 0.0
    for k in range(cuda.grid(1), b.shape[0], cuda.gridsize(1)):
        res = b[k] - ax[k]
        r[k] = res
        zk = inv_diag[k] * res
        z[k] = zk
        p[k] = zk
        rz += res * zk
        rr += res * res
        bb += b[k] * b[k]
    t = cuda.grid(1)
    partials[0, t] = rz
    partials[1, t] = rr
    partials[2, t] = bb


@cuda.jit
def cg_update(alpha, x, r, p, q, inv_diag, z, partials):
    """x += alpha p, r -= alpha q, z = D^-1 r; per-thread sums of r.z and r.r (rows 0, 1)."""
    rz = 0.0
    rr = 0.0
    for k in range(cuda.grid(1), x.shape[0], cuda.gridsize(1)):
        x[k] += alpha * p[k]
        res = r[k] - alpha * q[k]
        r[k] = res
        zk = inv_diag[k] * res
        z[k] = zk
        rz += res * zk
        rr += res * res
    t = cuda.grid(1)
    partials[0, t] = rz
    partials[1, t] = rr


@cuda.jit
def cg_direction(beta, z, p):
    for k in range(cuda.grid(1), p.shape[0], cuda.gridsize(1)):
        p[k] = z[k] + beta * p[k]


@cuda.jit
def residual_partials(b, ax, partials):
    """Per-thread sums of |b - A x|^2 (row 0) and |b|^2 (row 1): the true residual."""
    rr = 0.0
    bb = 0.0
    for k in range(cuda.grid(1), b.shape[0], cuda.gridsize(1)):
        res = b[k] - ax[k]
        rr += res * res
        bb += b[k] * b[k]
    t = cuda.grid(1)
    partials[0, t] = rr
    partials[1, t] = bb


@cuda.jit
def pressure_from_solution(x, row_of, surface, clamp, pressure_raw, pressure):
    """The raw pressure (0 on dummies and, exactly, on Dirichlet particles) and the pressure
    used by the gradient (the raw one, or clamped at 0; step.py items 5-6)."""
    for i in range(cuda.grid(1), row_of.shape[0], cuda.gridsize(1)):
        r = row_of[i]
        v = 0.0
        if r >= 0 and surface[i] == 0:
            v = x[r]
        pressure_raw[i] = v
        pressure[i] = max(v, 0.0) if clamp else v


# ---------------------------------------------------------------------------------------------
# Pressure gradient and correction
# ---------------------------------------------------------------------------------------------

@cuda.jit
def pair_pressure_gradient(pos, pressure, reference, kind, ptr, nbr, re, n0, own_minimum,
                           symmetric, out):
    """operators._pair_pressure_gradient, from the same per-particle functions: d/n0 sum_j
    c_ij r_ij w_ij / r_ij^2 over non-dummy neighbours of fluid particles, c_ij = P_j - P_ref,i
    (+ P_i - reference_j with ``symmetric``); P_ref,i = reference_i, or P-hat_i with
    ``own_minimum`` (Koshizuka et al. 1998)."""
    n, d = pos.shape
    coef = d / n0
    re2 = re * re
    for i in range(cuda.grid(1), n, cuda.gridsize(1)):
        for k in range(d):
            out[i, k] = 0.0
        if kind[i] != FLUID:
            continue
        ref_i = reference[i]
        if own_minimum:
            ref_i = minimum_pressure_at(pos, pressure, kind, ptr, nbr, re2, i)
        store_sums(out, i, pair_gradient_sum_at(pos, pressure, ref_i, reference, kind, ptr,
                                                nbr, re, coef, symmetric, i))


def _corrected_gradient_kernel(dim: int):
    """operators.corrected_pressure_gradient for one dimension (the corrective matrix is a
    local array, whose shape must be a constant): the gradient with the corrective matrix (GC;
    Khayyer & Gotoh 2011), reference P-hat_i (``own_minimum``) or P_i, and the standard
    factor d where the moment matrix is near singular (det <= 0.1/d^d), as on the CPU."""

    @cuda.jit
    def corrected_gradient(pos, pressure, kind, ptr, nbr, re, n0, own_minimum, out):
        n = pos.shape[0]
        re2 = re * re
        moment = cuda.local.array((dim, dim), float64)
        corr = cuda.local.array((dim, dim), float64)
        raw = cuda.local.array(dim, float64)
        for i in range(cuda.grid(1), n, cuda.gridsize(1)):
            for k in range(dim):
                out[i, k] = 0.0
            if kind[i] != FLUID:
                continue
            ref_i = pressure[i]
            if own_minimum:
                ref_i = minimum_pressure_at(pos, pressure, kind, ptr, nbr, re2, i)
            corrected_gradient_at(pos, pressure, ref_i, kind, ptr, nbr, re, n0, moment, corr,
                                  raw, out, i)

    return corrected_gradient


corrected_gradient_2d = _corrected_gradient_kernel(2)
corrected_gradient_3d = _corrected_gradient_kernel(3)


@cuda.jit
def pressure_correction(pos, vel, grad, kind, dt, rho):
    """operators.pressure_correction: u -= dt/rho grad P, r -= dt^2/rho grad P (fluid)."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        if kind[i] != FLUID:
            continue
        for k in range(pos.shape[1]):
            a = -grad[i, k] / rho
            vel[i, k] += dt * a
            pos[i, k] += dt * dt * a


@cuda.jit
def fluid_neighbour_count(pos, kind, ptr, nbr, re2, out):
    """instruments.fluid_neighbour_count: fluid neighbours within re of fluid particles."""
    for i in range(cuda.grid(1), pos.shape[0], cuda.gridsize(1)):
        c = 0
        if kind[i] == FLUID:
            for m in range(ptr[i], ptr[i + 1]):
                j = nbr[m]
                if kind[j] == FLUID and squared_distance(pos, i, j) < re2:
                    c += 1
        out[i] = c


# ---------------------------------------------------------------------------------------------
# The multigrid preconditioner's cycle (gpu/multigrid.py): damped Jacobi, transfers, coarse
# ---------------------------------------------------------------------------------------------

@cuda.jit
def jacobi_start(b, inv_diag, omega, x):
    """x = omega D^-1 b: one damped-Jacobi sweep from x = 0."""
    for k in range(cuda.grid(1), b.shape[0], cuda.gridsize(1)):
        x[k] = omega * inv_diag[k] * b[k]


@cuda.jit
def jacobi_sweep(a_ptr, a_col, a_val, b, x, inv_diag, omega, out):
    """out = x + omega D^-1 (b - A x) (out is not x: every row reads the old x)."""
    for r in range(cuda.grid(1), b.shape[0], cuda.gridsize(1)):
        out[r] = x[r] + omega * inv_diag[r] * (b[r] - row_times(a_ptr, a_col, a_val, x, r))


@cuda.jit
def residual(a_ptr, a_col, a_val, b, x, out):
    """out = b - A x."""
    for r in range(cuda.grid(1), b.shape[0], cuda.gridsize(1)):
        out[r] = b[r] - row_times(a_ptr, a_col, a_val, x, r)


@cuda.jit
def spmv(a_ptr, a_col, a_val, x, y):
    """y = A x (restriction by R = P^T)."""
    for r in range(cuda.grid(1), y.shape[0], cuda.gridsize(1)):
        y[r] = row_times(a_ptr, a_col, a_val, x, r)


@cuda.jit
def spmv_add(a_ptr, a_col, a_val, x, y):
    """y += A x (prolongation of the coarse correction by P)."""
    for r in range(cuda.grid(1), y.shape[0], cuda.gridsize(1)):
        y[r] += row_times(a_ptr, a_col, a_val, x, r)


@cuda.jit
def dense_matvec(matrix, b, x):
    """x = M b: the coarsest level's solve with its explicit inverse (a few dozen rows)."""
    for r in range(cuda.grid(1), x.shape[0], cuda.gridsize(1)):
        s = 0.0
        for c in range(b.shape[0]):
            s += matrix[r, c] * b[c]
        x[r] = s


@cuda.jit
def dot_partials(u, v, partials):
    """Per-thread sums of u.v into partials[0]."""
    s = 0.0
    for k in range(cuda.grid(1), u.shape[0], cuda.gridsize(1)):
        s += u[k] * v[k]
    partials[0, cuda.grid(1)] = s


# ---------------------------------------------------------------------------------------------
# Per-step statistics on the device (diagnostics.fluid_summary, the Courant check, the
# always-recorded instruments): the host arrays need not be refreshed every step
# ---------------------------------------------------------------------------------------------

SUM, MAX, MIN = 0, 1, 2
# Rows of the statistics, and how each is reduced.
(STAT_FLUID, STAT_FRONT, STAT_PMIN, STAT_PMAX, STAT_NEG, STAT_NEG_INNER, STAT_INNER,
 STAT_UMAX2, STAT_WALLS, STAT_NEG_WALLS, STAT_OUTSIDE, STAT_CLEAN_FRONT, STAT_U2, STAT_HEIGHT,
 STAT_G_DOT_R, STAT_SURFACE, STAT_SOLVED_INNER) = range(17)
STAT_OPS = (SUM, MAX, MIN, MAX, SUM, SUM, SUM, MAX, SUM, SUM, SUM, MAX, SUM, SUM, SUM, SUM, SUM)


@cuda.jit
def statistics_partials(pos, vel, kind, pressure_raw, surface, counts, min_neighbours, lower,
                        upper, gravity, partials):
    """Per-thread statistics of the state after a step, one row each (STAT_*): those of
    diagnostics.fluid_summary, the fluid outside the domain box [lower, upper]
    (diagnostics.speed_and_outside), and those of instruments.fluid_totals (clean front, sum of
    |u|^2, of heights, of g.r), the surface flags and the inner PPE rows."""
    n, d = pos.shape
    t = cuda.grid(1)
    acc = cuda.local.array(17, float64)
    for k in range(17):
        acc[k] = 0.0
    acc[STAT_FRONT] = -math.inf
    acc[STAT_PMIN] = math.inf
    acc[STAT_PMAX] = -math.inf
    acc[STAT_CLEAN_FRONT] = -math.inf
    for i in range(t, n, cuda.gridsize(1)):
        if kind[i] != DUMMY:
            if surface[i] != 0:
                acc[STAT_SURFACE] += 1.0
            else:
                acc[STAT_SOLVED_INNER] += 1.0
        if kind[i] == WALL:
            acc[STAT_WALLS] += 1.0
            if pressure_raw[i] < 0.0:
                acc[STAT_NEG_WALLS] += 1.0
        if kind[i] != FLUID:
            continue
        acc[STAT_FLUID] += 1.0
        x = pos[i, 0]
        if x > acc[STAT_FRONT]:
            acc[STAT_FRONT] = x
        if counts[i] >= min_neighbours and x > acc[STAT_CLEAN_FRONT]:
            acc[STAT_CLEAN_FRONT] = x
        p = pressure_raw[i]
        acc[STAT_PMIN] = min(acc[STAT_PMIN], p)
        acc[STAT_PMAX] = max(acc[STAT_PMAX], p)
        if surface[i] == 0:
            acc[STAT_INNER] += 1.0
            if p < 0.0:
                acc[STAT_NEG_INNER] += 1.0
        if p < 0.0:
            acc[STAT_NEG] += 1.0
        u2 = 0.0
        out = False
        g_dot_r = 0.0
        for k in range(d):
            u2 += vel[i, k] * vel[i, k]
            if pos[i, k] < lower[k] or pos[i, k] > upper[k]:
                out = True
            g_dot_r += gravity[k] * pos[i, k]
        if u2 > acc[STAT_UMAX2]:
            acc[STAT_UMAX2] = u2
        if out:
            acc[STAT_OUTSIDE] += 1.0
        acc[STAT_U2] += u2
        acc[STAT_HEIGHT] += pos[i, d - 1]
        acc[STAT_G_DOT_R] += g_dot_r
    for k in range(17):
        partials[k, t] = acc[k]


@cuda.jit
def fold_rows(partials, count, ops, folded):
    """folded[k, t] = the reduction ops[k] (SUM, MAX, MIN) of partials[k, t::width]; one block
    per row, width its threads (a fixed order)."""
    k = cuda.blockIdx.x
    t = cuda.threadIdx.x
    width = cuda.blockDim.x
    op = ops[k]
    s = partials[k, t] if t < count else (0.0 if op == SUM else (-math.inf if op == MAX
                                                                 else math.inf))
    for m in range(t + width, count, width):
        v = partials[k, m]
        if op == SUM:
            s += v
        elif op == MAX:
            s = max(s, v)
        else:
            s = min(s, v)
    folded[k, t] = s


@cuda.jit
def finish_rows(folded, width, ops, out):
    k = cuda.grid(1)
    if k < folded.shape[0]:
        op = ops[k]
        s = folded[k, 0]
        for t in range(1, width):
            v = folded[k, t]
            if op == SUM:
                s += v
            elif op == MAX:
                s = max(s, v)
            else:
                s = min(s, v)
        out[k] = s
