"""How the form of a compiled pair loop sets its speed: today's kernels against the forms they
replaced on 2026-12-24, on one captured state of the MPS-Basic comparison's dam break (all
radii 2.1 l0, one thread). Every pair gives the same bits in both forms; the script checks it.

    MPSFLOW_THREADS=1 python benchmarks/pair_loop_forms.py [--size 0.025|0.00625|...]
        [--preset consistent] [--repeat 2000]

What it times (microseconds per call, the least of two rounds of ``--repeat`` calls):

* the P-hat pressure gradient: the pair sum as a plain compiled function returning its sums
  (today) against a Numba-inlined helper (``inline="always"``) adding into out[i, k];
* the PPE rows: today's one-pass fill and the counting pass + fill, against one row helper
  shared by both through ``inline="always"``, and the counting pass against the same count
  through the inlined ``row_entries_at`` (the GPU step's helper);
* the velocity gradient of the velocity filter (``--preset consistent`` state): scalar sums
  and scratch per block of particles against np.zeros per particle and an inlined helper
  adding into the matrices;
* the neighbour scan, timed in two runs of the dam break (one per form, the same particles at
  the end): branch-free append against a branch on the distance;
* the pre-smoothing Gauss-Seidel sweep of the V-cycle on the PPE matrix, from zero: without the
  products with the zeros against zeroing and a full sweep;
* the bounding box of the positions: the compiled pass against pos.min(axis=0),
  pos.max(axis=0);
* the instruments' fluid-neighbour count: stopping at min_neighbours against the full count.

Measurements only, never test assertions; run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import math
import time

import numba as nb
import numpy as np

from mpsflow import Simulation, load_case
from mpsflow import neighbors as N
from mpsflow import operators as O
from mpsflow.instruments import COUNT_RADIUS, fluid_neighbour_count
from mpsflow.operators import DUMMY, FLUID, WALL, squared_distance, weight
from mpsflow.pressure import assembly as A
from mpsflow.studies.bench import compare_case, paper_courant_dt


# ---------------------------------------------------------------- the forms replaced

@nb.njit(inline="always")
def _old_add_pair_gradient_at(pos, pressure, ref_i, kind, indptr, indices, re, coef, out, i):
    d = pos.shape[1]
    for m in range(indptr[i], indptr[i + 1]):
        j = indices[m]
        w, r2 = O.non_dummy_weight(pos, kind, re, i, j)
        if w == 0.0:
            continue
        f = coef * (pressure[j] - ref_i) * w / r2
        for k in range(d):
            out[i, k] += f * (pos[j, k] - pos[i, k])


@nb.njit
def old_minimum_pressure_gradient(pos, pressure, kind, indptr, indices, re, n0, out):
    n, d = pos.shape
    coef = d / n0
    for i in range(n):
        for k in range(d):
            out[i, k] = 0.0
        if kind[i] != FLUID:
            continue
        ref_i = O.minimum_pressure_at(pos, pressure, kind, indptr, indices, re * re, i)
        _old_add_pair_gradient_at(pos, pressure, ref_i, kind, indptr, indices, re, coef, out, i)


@nb.njit(inline="always")
def _old_fill_row(pos, kind, surface, row_of, indptr, indices, re, re2, coef, diag_extra,
                  dirichlet_diag, reached, r, i, start, a_col, a_val):
    if surface[i] != 0:
        a_col[start] = r
        a_val[start] = dirichlet_diag
        return start + 1
    m_out = start
    diag_at = -1
    diag = 0.0
    for m in range(indptr[i], indptr[i + 1]):
        j = indices[m]
        if kind[j] == DUMMY:
            continue
        r2 = squared_distance(pos, i, j)
        if not (r2 > 0.0 and r2 < re2):
            continue
        w = max(re / np.sqrt(r2) - 1.0, 0.0)
        diag += coef * w
        if surface[j] == 0:
            if diag_at < 0 and j > i:
                diag_at = m_out
                m_out += 1
            a_col[m_out] = row_of[j]
            a_val[m_out] = -coef * w
            m_out += 1
    if diag_at < 0:
        diag_at = m_out
        m_out += 1
    diag += diag_extra
    if not reached[i]:
        diag *= 2.0
    a_col[diag_at] = r
    a_val[diag_at] = diag
    return m_out


@nb.njit
def old_fill_rows(pos, kind, surface, row_of, particle, indptr, indices, re, coef, diag_extra,
                  dirichlet_diag, reached, a_ptr, a_col, a_val):
    for r in range(particle.shape[0]):
        _old_fill_row(pos, kind, surface, row_of, indptr, indices, re, re * re, coef,
                      diag_extra, dirichlet_diag, reached, r, particle[r], a_ptr[r], a_col,
                      a_val)


@nb.njit
def old_row_counts(pos, surface, row_of, particle, indptr, indices, re):
    counts = np.zeros(particle.shape[0], dtype=np.int32)
    for r in range(particle.shape[0]):
        counts[r] = A.row_entries_at(pos, surface, row_of, indptr, indices, re * re,
                                     particle[r])
    return counts


@nb.njit(inline="always")
def _old_velocity_moments(pos, vel, kind, i, indptr, indices, re, walls, moment, grad):
    d = pos.shape[1]
    count = 0
    for m in range(indptr[i], indptr[i + 1]):
        j = indices[m]
        if kind[j] == DUMMY or (kind[j] == WALL and not walls):
            continue
        r2 = squared_distance(pos, i, j)
        w = weight(np.sqrt(r2), re)
        if w == 0.0:
            continue
        count += 1
        for a in range(d):
            ra = pos[j, a] - pos[i, a]
            for b in range(d):
                rb = pos[j, b] - pos[i, b]
                moment[a, b] += w * ra * rb / r2
                grad[a, b] += (vel[j, a] - vel[i, a]) * rb * w / r2
    return count


@nb.njit
def old_fluid_velocity_gradient(pos, vel, kind, indptr, indices, re, walls, out):
    n, d = pos.shape
    for i in range(n):
        for a in range(d):
            for b in range(d):
                out[i, a, b] = 0.0
        if kind[i] != FLUID:
            continue
        moment = np.zeros((d, d))
        grad = np.zeros((d, d))
        count = _old_velocity_moments(pos, vel, kind, i, indptr, indices, re, walls, moment,
                                      grad)
        if count <= d:
            continue
        tr = 0.0
        for a in range(d):
            tr += moment[a, a]
        corr = np.empty((d, d))
        if abs(O.small_inverse(moment, corr)) <= 1e-3 * (tr / d) ** d:
            continue
        for a in range(d):
            for b in range(d):
                s = 0.0
                for c in range(d):
                    s += grad[a, c] * corr[c, b]
                out[i, a, b] = s


@nb.njit
def old_scan(pos, origin, inv_h, dims, start, order, offsets, r2):
    """N._scan_pairs_once as it was: a branch on the distance (N._pairs_in_cell's form)."""
    n, d = pos.shape
    ncell = start.shape[0] - 1
    ci = np.empty(d, dtype=np.int64)
    bound = 0
    for c in range(ncell):
        occupied = start[c + 1] - start[c]
        if occupied == 0:
            continue
        rest = c
        for k in range(d - 1, -1, -1):
            ci[k] = rest % dims[k]
            rest //= dims[k]
        around = 0
        for o in range(offsets.shape[0]):
            cc = N._offset_cell(ci, offsets, o, dims)
            if cc >= 0:
                around += start[cc + 1] - start[cc]
        bound += occupied * around
    indptr = np.zeros(n + 1, dtype=np.int64)
    work = np.empty(bound, dtype=np.uint32)
    m = 0
    for i in range(n):
        for k in range(d):
            ci[k] = min(int((pos[i, k] - origin[k]) * inv_h), dims[k] - 1)
        first = m
        for o in range(offsets.shape[0]):
            c = N._offset_cell(ci, offsets, o, dims)
            if c >= 0:
                m += N._pairs_in_cell(pos, i, c, start, order, r2, work, m, True)
        N._sort_run(work, first, m)
        indptr[i + 1] = m
    indices = np.empty(m, dtype=np.uint32)
    for a in range(m):
        indices[a] = work[a]
    return indptr, indices


# ---------------------------------------------------------------- timing

def best_of(f, repeat):
    f()
    best = math.inf
    for _ in range(2):
        total = 0.0
        for _ in range(repeat):
            t = time.perf_counter()
            f()
            total += time.perf_counter() - t
        best = min(best, total / repeat)
    return 1e6 * best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="0.00625", help="spacing of the dam break [m]")
    ap.add_argument("--preset", default="consistent",
                    help="scheme of the state the velocity gradient is timed on")
    ap.add_argument("--repeat", type=int, default=500)
    ap.add_argument("--run-steps", type=int, default=1000,
                    help="steps of each of the two runs the neighbour scan is timed in")
    args = ap.parse_args()
    nb.set_num_threads(1)

    name, overrides = compare_case(args.size)
    sim = Simulation(load_case(name, {**overrides, "time.end_time": 60 * overrides["time.dt"]}))
    st = sim.stepper
    captured = {}
    fill_once = A._fill_rows_once

    def capture(*a):
        captured["fill"] = a
        return fill_once(*a)

    A._fill_rows_once = capture
    for _ in range(20):
        st.step()
    A._fill_rows_once = fill_once
    p, nl, d = sim.particles, st.neighbors.list, st.derived
    pos, kind = p.position, p.kind
    print(f"dam break at l0 = {args.size} m: {p.n} particles, "
          f"{nl.indices.shape[0] / p.n:.1f} list entries per particle, one thread")
    rows = []

    # P-hat gradient
    new, old = np.zeros_like(pos), np.zeros_like(pos)
    gargs = (pos, p.pressure, kind, nl.indptr, nl.indices, d.re_gradient, d.n0_gradient)
    rows.append(("P-hat gradient", best_of(lambda: O.minimum_pressure_gradient(*gargs, new),
                                           args.repeat),
                 best_of(lambda: old_minimum_pressure_gradient(*gargs, old), args.repeat),
                 np.array_equal(new, old)))

    # PPE rows
    a = captured["fill"]
    (fpos, fkind, fsurf, row_of, particle, indptr, indices, re, coef, extra, ddiag, reached,
     higher, a_ptr, a_col, a_val) = a
    col2, val2 = np.empty_like(a_col), np.empty_like(a_val)
    ptr2 = a_ptr.copy()
    nnz = fill_once(*a)

    def count_and_fill():
        counts = A._row_counts(fpos, fsurf, row_of, particle, indptr, indices, re)
        ptr2[0] = 0
        np.cumsum(counts, out=ptr2[1:])
        A._fill_rows(fpos, fkind, fsurf, row_of, particle, indptr, indices, re, coef, extra,
                     ddiag, reached, higher, ptr2, col2, val2)

    t_once = best_of(lambda: fill_once(*a), args.repeat)
    t_two = best_of(count_and_fill, args.repeat)
    col3, val3 = np.empty_like(a_col), np.empty_like(a_val)
    t_old = best_of(lambda: old_fill_rows(fpos, fkind, fsurf, row_of, particle, indptr,
                                          indices, re, coef, extra, ddiag, reached, ptr2,
                                          col3, val3), args.repeat)
    same = (np.array_equal(a_col[:nnz], col2[:nnz]) and np.array_equal(a_val[:nnz], val2[:nnz])
            and np.array_equal(a_col[:nnz], col3[:nnz])
            and np.array_equal(a_val[:nnz], val3[:nnz]))
    rows.append(("PPE rows: one pass (vs shared inlined row helper)", t_once, t_old, same))
    rows.append(("PPE rows: counting pass + fill (vs shared inlined row helper)", t_two, t_old,
                 same))
    cargs_rows = (fpos, fsurf, row_of, particle, indptr, indices, re)
    rows.append(("PPE row counts (vs the inlined row_entries_at)",
                 best_of(lambda: A._row_counts(*cargs_rows), args.repeat),
                 best_of(lambda: old_row_counts(*cargs_rows), args.repeat),
                 np.array_equal(A._row_counts(*cargs_rows), old_row_counts(*cargs_rows))))

    # the V-cycle's pre-smoothing sweep on the finest level, from x = 0
    from mpsflow.pressure import multigrid as MG
    ptr_a, col_a, val_a = a_ptr, a_col[:nnz], a_val[:nnz]
    diag = np.empty(ptr_a.shape[0] - 1)
    MG._diagonal(ptr_a, col_a, val_a, diag)
    rhs = np.random.default_rng(1).standard_normal(diag.shape[0])
    x_new, x_old, frozen = np.empty_like(rhs), np.empty_like(rhs), np.empty_like(rhs)

    def sweep_before():
        x_old[:] = 0.0
        MG._hybrid_gauss_seidel(ptr_a, col_a, val_a, diag, x_old, rhs, frozen, False)

    rows.append(("pre-smoothing sweep from zero, finest level",
                 best_of(lambda: MG._forward_sweep_from_zero(ptr_a, col_a, val_a, diag, x_new,
                                                             rhs), args.repeat),
                 best_of(sweep_before, args.repeat), np.array_equal(x_new, x_old)))

    # neighbour scan, timed inside runs: scanned again and again on one state (or on states a
    # few steps apart) the branchy form is the faster, as its branches are learnt; in a run,
    # where the list is rebuilt on new positions, it is the slower.
    scan_today = N._scan_pairs_once
    per_form = {}
    lists = {}
    for label, form in (("today", scan_today), ("before", old_scan)):
        times = []

        def timed(*x, form=form, times=times):
            t = time.perf_counter()
            out = form(*x)
            times.append(time.perf_counter() - t)
            return out

        N._scan_pairs_once = timed
        try:
            run = Simulation(load_case(name, {**overrides, "time.end_time":
                                              args.run_steps * overrides["time.dt"]}))
            run.run()
        finally:
            N._scan_pairs_once = scan_today
        per_form[label] = 1e6 * float(np.median(times[1:]))
        lists[label] = (run.particles.position.copy(), len(times))
    rows.append((f"neighbour scan in a run of {args.run_steps} steps "
                 f"({lists['today'][1]} scans, median)",
                 per_form["today"], per_form["before"],
                 np.array_equal(lists["today"][0], lists["before"][0])))

    # bounding box
    rows.append(("bounding box", best_of(lambda: N._bounds(pos), args.repeat),
                 best_of(lambda: (pos.min(axis=0), pos.max(axis=0)), args.repeat),
                 np.array_equal(N._bounds(pos)[0], pos.min(axis=0))
                 and np.array_equal(N._bounds(pos)[1], pos.max(axis=0))))

    # instruments' count
    enough = sim.instruments.cfg.min_neighbours
    full, capped = np.zeros(p.n, np.int32), np.zeros(p.n, np.int32)
    radius = COUNT_RADIUS * sim.case.particles.spacing
    cargs = (pos, kind, nl.indptr, nl.indices, radius)
    rows.append((f"fluid-neighbour count (to {enough} vs all)",
                 best_of(lambda: fluid_neighbour_count(*cargs, capped, enough), args.repeat),
                 best_of(lambda: fluid_neighbour_count(*cargs, full), args.repeat),
                 np.array_equal(capped >= enough, full >= enough)))

    # velocity gradient on a state of the preset
    l0 = float(args.size)
    dt = paper_courant_dt(l0)
    sim2 = Simulation(load_case("dam-break", {"particles.spacing": l0, "time.dt": dt,
                                              "time.end_time": 60 * dt,
                                              "output.figures": False}, preset=args.preset))
    for _ in range(20):
        sim2.stepper.step()
    q, nl2 = sim2.particles, sim2.stepper.neighbors.list
    vargs = (q.position, q.velocity, q.kind, nl2.indptr, nl2.indices,
             sim2.stepper.derived.re_number_density, False)
    g_new = np.zeros((q.n, q.position.shape[1], q.position.shape[1]))
    g_old = np.zeros_like(g_new)
    rows.append((f"velocity gradient ({args.preset} state)",
                 best_of(lambda: O.fluid_velocity_gradient(*vargs, g_new), args.repeat // 5),
                 best_of(lambda: old_fluid_velocity_gradient(*vargs, g_old), args.repeat // 5),
                 np.array_equal(g_new, g_old)))

    print(f"{'kernel':64s} {'today [us]':>11s} {'before [us]':>12s}  same bits")
    for label, t_new, t_old, same in rows:
        print(f"{label:64s} {t_new:11.1f} {t_old:12.1f}  {same}")


if __name__ == "__main__":
    main()
