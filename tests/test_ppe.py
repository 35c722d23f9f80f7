"""Unit tests for the pressure Poisson equation: assembly, solvers, surface detection.

Reference numbers are copied from mps-notes.md (computed lattice sums); the file in
/work/shared is not read at test time.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse as sp

from mpsflow import operators as ops
from mpsflow.errors import PressureSolveError
from mpsflow.lattice import lattice_sums
from mpsflow.neighbors import build_neighbor_list
from mpsflow.pressure import PPESystem, SolveResult, assemble_ppe, solve
from mpsflow.pressure.surface import SurfaceContext, number_density_surface

FLUID, WALL, DUMMY = 0, 1, 2
L0 = 0.01
RHO = 1000.0
KAPPA = 0.45e-9  # mps-notes.md section 1.6, COMPRESSIBILITY
DT = 1e-3
BETA = 0.97  # mps-notes.md section 1.6, THRESHOLD_RATIO_OF_NUMBER_DENSITY

# mps-notes.md section 4.2 (computed lattice sums): n/n0 of row k below a flat free surface
# (2D), k = 0..3
LAYER_RATIO_2D = {
    2.1: (0.6758, 0.9924, 1.0000, 1.0000),
    3.1: (0.6414, 0.9184, 0.9982, 1.0000),
    4.1: (0.6205, 0.8634, 0.9666, 0.9993),
}
# mps-notes.md section 4.2: surface rows with beta = 0.97 are k = 0 (2.1), 0-1 (3.1), 0-2 (4.1)
SURFACE_ROWS_2D = {2.1: 1, 3.1: 2, 4.1: 3}


# ----------------------------------------------------------------------------- helpers


def block(nx, ny, l0=L0, origin=(0.0, 0.0)):
    idx = np.array(list(itertools.product(range(nx), range(ny))), dtype=np.int64)
    pos = idx.astype(float) * l0 + np.asarray(origin, dtype=float)
    return np.ascontiguousarray(pos), idx


def neighbours(pos, radius):
    nl = build_neighbor_list(pos, radius * 1.05)
    return nl.indptr, nl.indices


def kernel_matrix(pos, re):
    r = np.linalg.norm(pos[None, :, :] - pos[:, None, :], axis=-1)
    inside = (r > 0) & (r < re)
    return np.where(inside, re / np.where(r > 0, r, 1.0) - 1.0, 0.0)


def lap_constants(re_l0, dim=2):
    s = lattice_sums(re_l0, dim)
    return re_l0 * L0, s.n0, s.lam * L0 ** 2


def tank_case():
    """12 x 10 fluid block on 2 wall + 2 dummy rows, top fluid row flagged as surface."""
    nx, ny = 12, 14
    pos, idx = block(nx, ny)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    kind[idx[:, 1] <= 3] = WALL
    kind[idx[:, 1] <= 1] = DUMMY
    surface = np.zeros(pos.shape[0], dtype=np.int8)
    surface[idx[:, 1] == ny - 1] = 1
    return pos, idx, kind, surface


# ----------------------------------------------------------------------------- assembly


@pytest.mark.parametrize("re_l0", [2.1, 3.1])
def test_matrix_entries_symmetry_and_row_sums(re_l0):
    pos, idx, kind, surface = tank_case()
    re, n0, lam = lap_constants(re_l0)
    indptr, indices = neighbours(pos, re)
    system = assemble_ppe(pos, kind, surface, indptr, indices, re, n0, lam, RHO, KAPPA, DT)
    assert isinstance(system, PPESystem)
    A = system.inner_matrix
    assert sp.issparse(A) and A.format == "csr"

    inner_expected = np.flatnonzero((kind != DUMMY) & (surface == 0))
    np.testing.assert_array_equal(system.inner, inner_expected)
    assert A.shape == (inner_expected.size, inner_expected.size)
    assert system.unconnected == 0

    dense = A.toarray()
    assert np.all(np.isfinite(dense))
    # symmetric
    np.testing.assert_allclose(dense, dense.T, rtol=0, atol=1e-12 * np.abs(dense).max())
    # positive diagonal
    assert np.all(np.diag(dense) > 0.0)

    # entries against a brute-force build of mps-notes.md section 1.6 (scaled by rho)
    a = 2.0 * 2 / (lam * n0)
    w = kernel_matrix(pos, re)
    w_inner = w[np.ix_(system.inner, system.inner)]
    off = dense - np.diag(np.diag(dense))
    np.testing.assert_allclose(off, -a * (w_inner - np.diag(np.diag(w_inner))),
                               rtol=1e-12, atol=1e-12 * a)
    extra = RHO * KAPPA / DT ** 2
    non_dummy = kind != DUMMY
    diag_expected = a * (w[system.inner][:, non_dummy]).sum(axis=1) + extra
    np.testing.assert_allclose(np.diag(dense), diag_expected, rtol=1e-12)

    # row sum = coupling to surface / non-inner (non-dummy) neighbours + rho kappa / dt^2
    outside = non_dummy & (surface == 1)
    coupling = a * (w[system.inner][:, outside]).sum(axis=1)
    np.testing.assert_allclose(dense.sum(axis=1), coupling + extra,
                               rtol=1e-9, atol=1e-9 * a)
    # rows of the bulk (far from the surface) sum to exactly the compressibility term
    bulk_rows = coupling == 0.0
    assert bulk_rows.sum() > 10
    np.testing.assert_allclose(dense.sum(axis=1)[bulk_rows], extra, rtol=1e-6)
    # rows next to the surface have a larger sum (Dirichlet coupling)
    assert np.all(dense.sum(axis=1)[~bulk_rows] > extra)


def test_matrix_is_positive_definite_and_dummy_free():
    pos, idx, kind, surface = tank_case()
    re, n0, lam = lap_constants(3.1)
    indptr, indices = neighbours(pos, re)
    system = assemble_ppe(pos, kind, surface, indptr, indices, re, n0, lam, RHO, KAPPA, DT)
    assert not np.any(kind[system.inner] == DUMMY)
    assert not np.any(surface[system.inner] == 1)
    # wall particles are part of the PPE (mps-notes section 1.8)
    assert np.count_nonzero(kind[system.inner] == WALL) == np.count_nonzero(kind == WALL)
    eig = np.linalg.eigvalsh(system.inner_matrix.toarray())
    assert eig.min() > 0.0


def test_unconnected_cluster_is_counted_and_solvable():
    # main block with a surface top row, and a 3 x 3 cluster far away with no surface flag
    main_pos, main_idx = block(10, 8)
    cluster_pos, _ = block(3, 3, origin=(0.5, 0.5))
    pos = np.ascontiguousarray(np.vstack([main_pos, cluster_pos]))
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    surface = np.zeros(pos.shape[0], dtype=np.int8)
    surface[:main_pos.shape[0]][main_idx[:, 1] == 7] = 1
    re, n0, lam = lap_constants(2.1)
    indptr, indices = neighbours(pos, re)
    # kappa = 0: without the connectivity fix the cluster block would be exactly singular
    # (its rows sum to zero), mps-notes.md section 1.6
    system = assemble_ppe(pos, kind, surface, indptr, indices, re, n0, lam, RHO, 0.0, DT)
    assert system.unconnected == 9
    dense = system.inner_matrix.toarray()
    cluster_rows = np.flatnonzero(system.inner >= main_pos.shape[0])
    assert cluster_rows.size == 9
    sub = dense[np.ix_(cluster_rows, cluster_rows)]
    # the diagonal is doubled: the row sum equals the (positive) undoubled diagonal
    np.testing.assert_allclose(sub.sum(axis=1), 0.5 * np.diag(sub), rtol=1e-12)
    assert np.linalg.eigvalsh(sub).min() > 1e-6 * np.abs(np.diag(sub)).max()
    # connected rows are not doubled: with kappa = 0 they sum to their surface coupling
    a = 2.0 * 2 / (lam * n0)
    w = kernel_matrix(pos, re)
    main_rows = np.flatnonzero(system.inner < main_pos.shape[0])
    coupling = a * w[system.inner[main_rows]][:, surface == 1].sum(axis=1)
    np.testing.assert_allclose(dense.sum(axis=1)[main_rows], coupling, rtol=1e-9,
                               atol=1e-9 * a)
    assert np.count_nonzero(coupling) > 0

    b = np.random.default_rng(0).standard_normal(dense.shape[0])
    for method in ("direct", "cg-jacobi", "cg-amg"):
        res = solve(method, system.inner_matrix, b, None, 1e-10, 1000)
        assert np.all(np.isfinite(res.x))
        assert np.linalg.norm(system.inner_matrix @ res.x - b) <= 1e-9 * np.linalg.norm(b)


def test_all_inner_without_surface_counts_everything_unconnected():
    pos, _ = block(6, 6)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    surface = np.zeros(pos.shape[0], dtype=np.int8)
    re, n0, lam = lap_constants(2.1)
    indptr, indices = neighbours(pos, re)
    system = assemble_ppe(pos, kind, surface, indptr, indices, re, n0, lam, RHO, 0.0, DT)
    assert system.unconnected == 36
    res = solve("direct", system.inner_matrix, np.ones(36), None, 1e-10, 100)
    np.testing.assert_allclose(system.inner_matrix @ res.x, np.ones(36), rtol=1e-9)


@pytest.mark.parametrize("laplacian", ["standard", "higher-order"])
def test_one_pass_assembly_matches_the_counting_pass(laplacian):
    """With one thread the matrix is written in one pass into the last step's arrays; it must
    be the counting pass's matrix entry for entry, also when the arrays are too short (the
    step then counts first) and when the next system is smaller."""
    import numba
    from mpsflow.pressure.assembly import AssemblyBuffers

    pos, idx, kind, surface = tank_case()
    rng = np.random.default_rng(5)
    re, n0, lam = lap_constants(3.1)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        buffers = AssemblyBuffers()
        for trial in range(4):
            moved = pos + 0.2 * L0 * rng.standard_normal(pos.shape)
            flags = surface.copy()
            flags[rng.random(pos.shape[0]) < (0.05, 0.4, 0.0, 0.2)[trial]] = 1
            indptr, indices = neighbours(moved, 3.1 * L0)
            args = (moved, kind, flags, indptr, indices, re, n0, lam, RHO, KAPPA, DT)
            kw = dict(laplacian=laplacian, spacing=L0)
            if trial == 2:  # too short for this system: the counting pass must take over
                buffers.columns, buffers.values = buffers.columns[:10], buffers.values[:10]
            reused = assemble_ppe(*args, buffers=buffers, **kw)
            fresh = assemble_ppe(*args, **kw)  # fresh buffers: always the counting pass
            np.testing.assert_array_equal(reused.indptr, fresh.indptr)
            np.testing.assert_array_equal(reused.columns, fresh.columns)
            np.testing.assert_array_equal(reused.values, fresh.values)
            assert reused.unconnected == fresh.unconnected
            assert reused.columns.shape[0] == reused.indptr[-1]
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_assembly_in_parts_is_the_counted_matrix_entry_for_entry(threads):
    """On several threads the one-pass assembly fills parts of the rows at once, each into its
    own region of the arrays, then moves the parts together. Cut into 1 to 4 parts (one of
    them empty), with regions of the last system's shares, the result is the counting pass's
    matrix; a region too small for its rows returns -1 (the step then counts first)."""
    import numba
    from mpsflow.pressure import assembly as A

    pos, idx, kind, surface = tank_case()
    re, n0, lam = lap_constants(3.1)
    rng = np.random.default_rng(11)
    moved = pos + 0.2 * L0 * rng.standard_normal(pos.shape)
    flags = surface.copy()
    flags[rng.random(pos.shape[0]) < 0.1] = 1
    indptr, indices = neighbours(moved, 3.1 * L0)
    fresh = assemble_ppe(moved, kind, flags, indptr, indices, re, n0, lam, RHO, KAPPA, DT)
    row_of, particle = A.solved_rows(kind)
    nrow, nnz = particle.shape[0], int(fresh.indptr[-1])
    reached = A._connected_to_surface(moved, kind, flags, indptr, indices, re)
    coef = 2.0 * moved.shape[1] / (lam * n0)
    extra = RHO * KAPPA / DT ** 2
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        for parts in (1, 2, 3, 4):
            capacity = int(1.25 * nnz) + 16 + int(np.max(np.diff(indptr))) + 1
            a_ptr = fresh.indptr.copy()  # the "last step's" pointers the cuts come from
            split, region = A._parts_of(a_ptr, nrow, capacity, min(parts, 3))
            if parts == 4:  # the three parts with an empty one (no rows, no room) inserted
                split, region = np.insert(split, 1, split[1]), np.insert(region, 1, region[1])
            a_col, a_val = np.empty(capacity, np.uint32), np.empty(capacity)
            count = A._fill_rows_in_parts(moved, kind, flags, row_of, particle, indptr,
                                          indices, re, coef, extra, coef * n0 + extra,
                                          reached, False, a_ptr, a_col, a_val, split, region)
            assert count == nnz
            np.testing.assert_array_equal(a_ptr, fresh.indptr)
            np.testing.assert_array_equal(a_col[:nnz], fresh.columns)
            np.testing.assert_array_equal(a_val[:nnz], fresh.values)
        # A region that cannot hold its part's rows: -1.
        region = np.array([0, 10, capacity], dtype=np.int64)
        split = np.array([0, nrow // 2, nrow], dtype=np.int64)
        assert A._fill_rows_in_parts(moved, kind, flags, row_of, particle, indptr, indices,
                                     re, coef, extra, coef * n0 + extra, reached, False,
                                     np.zeros(nrow + 1, np.uint32), a_col, a_val, split,
                                     region) == -1
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_flood_fill_in_several_queues_reaches_what_one_queue_reaches(threads):
    """The path-to-a-Dirichlet-particle flood (mps.c's rule for the diagonal) on several
    threads, each from its own run of the surface particles: on blocks of fluid with gaps
    between them, some with surface particles and some without, it marks exactly the
    particles that the one-queue fill marks, for 1 to 4 queues."""
    import numba
    from mpsflow.pressure import assembly as A

    re, n0, lam = lap_constants(2.1)
    blocks = [block(5, 5)[0] + np.array([dx, 0.0]) for dx in (0.0, 0.1, 0.2, 0.3)]
    pos = np.vstack(blocks)  # four 5 x 5 blocks, 0.05 m apart: four clusters
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    rng = np.random.default_rng(3)
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        for trial in range(6):
            surface = np.zeros(pos.shape[0], dtype=np.int8)
            for cluster in rng.choice(4, size=1 + trial % 3, replace=False):  # 1 to 3 seeded
                surface[25 * cluster + rng.choice(25, size=1 + trial % 2, replace=False)] = 1
            indptr, indices = neighbours(pos, re)
            one = A._connected_to_surface(pos, kind, surface, indptr, indices, re)
            assert 0 < one.sum() < pos.shape[0]
            for queues in (1, 2, 3, 4):
                queue = np.empty((queues, pos.shape[0]), dtype=np.int32)
                several = A._connected_in_queues(pos, kind, surface, indptr, indices, re,
                                                 queue)
                np.testing.assert_array_equal(several, one)
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("order", ["lattice", "reversed", "shuffled", "serpentine"])
def test_the_flood_fill_marks_the_components_that_hold_a_surface_particle(order):
    """The pass in index order with its queue for the particles reached after their turn
    gives the flood's closure whatever the particle order: exactly the connected components
    (pairs within re, dummies cut out) that hold a non-dummy surface particle, found here
    independently by scipy.sparse.csgraph. The orders include a reversed and a shuffled one,
    where most particles are reached after their turn, and a serpentine channel whose one
    path winds back and forth across the index order; and the threads' form, contiguous
    parts with a pass and a flood each, with the parts run in any order."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from mpsflow.pressure import assembly as A

    re = 2.1 * L0
    if order == "serpentine":  # a 1-particle-wide channel that doubles back 6 times
        points = [(x, 8 * row) if row % 2 == 0 else (19 - x, 8 * row)
                  for row in range(7) for x in range(20)]
        points += [(19 if row % 2 == 0 else 0, 8 * row + k) for row in range(6)
                   for k in range(1, 8)]
        pos = L0 * np.array(points, dtype=float)
        pos = pos[np.argsort(pos[:, 0] + 1e-3 * pos[:, 1], kind="stable")]  # x-major order
    else:
        blocks = [block(8, 8)[0] + np.array([dx, 0.0]) for dx in (0.0, 0.2, 0.4)]
        pos = np.vstack(blocks)  # three 8 x 8 blocks, apart: three clusters
        if order == "reversed":
            pos = pos[::-1].copy()
        elif order == "shuffled":
            pos = pos[np.random.default_rng(5).permutation(pos.shape[0])].copy()
    n = pos.shape[0]
    rng = np.random.default_rng(9)
    kind = np.zeros(n, dtype=np.int8)
    kind[rng.random(n) < 0.05] = A.DUMMY  # dummies neither spread nor are reached
    indptr, indices = neighbours(pos, re)
    rows = np.repeat(np.arange(n), np.diff(indptr))
    close = (((pos[rows] - pos[indices]) ** 2).sum(axis=1) < re * re) \
        & (kind[rows] != A.DUMMY) & (kind[indices] != A.DUMMY)
    graph = sp.csr_matrix((np.ones(int(close.sum())), (rows[close], indices[close])),
                          shape=(n, n))
    _, label = connected_components(graph, directed=False)
    for trial in range(5):
        surface = np.zeros(n, dtype=np.int8)
        surface[rng.choice(n, size=1 + trial, replace=False)] = 1
        seeded = np.unique(label[(surface == 1) & (kind != A.DUMMY)])
        expected = np.isin(label, seeded) & (kind != A.DUMMY)
        reached = A._connected_to_surface(pos, kind, surface, indptr, indices, re)
        np.testing.assert_array_equal(reached, expected)
        if order != "serpentine":
            assert 0 < reached.sum() < n
        # The threads' form: contiguous parts, each a pass and a flood, run at the same time.
        # Any order of the parts (here one after another, last part first or mixed) must give
        # the closure, since a part's pass may be past a particle that another part marks.
        for parts in (2, 3, 4):
            for sequence in (range(parts), range(parts - 1, -1, -1),
                             rng.permutation(parts)):
                marked = A._seeds(kind, surface)
                queue = np.empty(n, dtype=np.int32)
                for q in sequence:
                    A._pass_and_flood(pos, kind, marked, indptr, indices, re * re,
                                      q * n // parts, (q + 1) * n // parts, queue)
                np.testing.assert_array_equal(marked, expected)


_COINCIDENT_SCRIPT = textwrap.dedent("""
    import itertools
    import numpy as np
    from mpsflow.lattice import lattice_sums
    from mpsflow.neighbors import build_neighbor_list
    from mpsflow.pressure import assemble_ppe
    l0 = 0.01
    idx = np.array(list(itertools.product(range(6), range(6))))
    pos = np.vstack([idx * l0, [[0.02, 0.02]]])  # particle 36 sits on particle 14
    kind = np.zeros(len(pos), np.int8)
    surface = np.zeros(len(pos), np.int8)
    surface[:36][idx[:, 1] == 5] = 1
    s = lattice_sums(3.1, 2)
    nl = build_neighbor_list(pos, 3.1 * l0 * 1.05)
    system = assemble_ppe(pos, kind, surface, nl.indptr, nl.indices, 3.1 * l0, s.n0,
                          s.lam * l0 ** 2, 1000.0, 0.45e-9, 1e-3)
    a = system.inner_matrix
    n = a.shape[0]
    assert a.indices.min() >= 0 and a.indices.max() < n
    d = a.toarray()
    assert np.all(np.isfinite(d)) and np.allclose(d, d.T)
    print("OK")
""")


def test_coincident_particles_do_not_corrupt_matrix():
    """Coincident particles (w = 0) get no matrix slot; before the fix the reserved slot held
    uninitialised memory. Runs in a subprocess because that bug could crash the interpreter."""
    proc = subprocess.run([sys.executable, "-c", _COINCIDENT_SCRIPT], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-500:])
    assert proc.stdout.strip().endswith("OK")


# ----------------------------------------------------------------------------- solvers


@pytest.fixture(scope="module")
def ppe_system():
    """A few hundred rows: 24 x 16 fluid block over walls, a perturbed source term."""
    nx, ny = 24, 20
    pos, idx = block(nx, ny)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    kind[idx[:, 1] <= 3] = WALL
    kind[idx[:, 1] <= 1] = DUMMY
    re_n = 2.1 * L0
    n0_n = lattice_sums(2.1, 2).n0
    indptr, indices = neighbours(pos, 3.1 * L0)
    n = np.empty(pos.shape[0])
    ops.number_density(pos, indptr, indices, re_n, n)
    surface = number_density_surface(SurfaceContext(number_density=n, kind=kind, n0=n0_n,
                                                    threshold=BETA))
    re, n0, lam = lap_constants(3.1)
    system = assemble_ppe(pos, kind, surface, indptr, indices, re, n0, lam, RHO, KAPPA, DT)
    gamma = 0.2
    rng = np.random.default_rng(11)
    n_star = n[system.inner] * (1.0 + 1e-3 * rng.standard_normal(system.inner.size))
    b = gamma * (n_star - n0_n) / (DT ** 2 * n0_n)
    return system, b


def test_solver_methods_agree(ppe_system):
    system, b = ppe_system
    A = system.inner_matrix
    assert 200 <= A.shape[0] <= 1000
    rtol = 1e-10
    results = {m: solve(m, A, b, None, rtol, 5000) for m in ("direct", "cg-jacobi", "cg-amg")}
    ref = results["direct"].x
    assert np.linalg.norm(ref) > 0
    for method, res in results.items():
        assert isinstance(res, SolveResult)
        assert res.x.shape == b.shape
        assert res.residual <= 10 * rtol, method
        true_res = np.linalg.norm(b - A @ res.x) / np.linalg.norm(b)
        assert res.residual == pytest.approx(true_res, rel=1e-6, abs=1e-15)
        assert np.linalg.norm(res.x - ref) <= 1e-6 * np.linalg.norm(ref), method
    assert results["cg-jacobi"].iterations > 1
    # AMG preconditioning needs fewer iterations than Jacobi
    assert results["cg-amg"].iterations < results["cg-jacobi"].iterations


def test_solver_raises_when_not_converged(ppe_system):
    system, b = ppe_system
    with pytest.raises(PressureSolveError):
        solve("cg-jacobi", system.inner_matrix, b, None, 1e-12, 1)


def test_solver_zero_rhs_gives_zero(ppe_system):
    system, b = ppe_system
    res = solve("cg-jacobi", system.inner_matrix, np.zeros_like(b), None, 1e-8, 10)
    np.testing.assert_array_equal(res.x, 0.0)


def test_solver_rejects_non_finite_rhs(ppe_system):
    system, b = ppe_system
    bad = b.copy()
    bad[3] = np.nan
    with pytest.raises(PressureSolveError):
        solve("direct", system.inner_matrix, bad, None, 1e-8, 10)


# ----------------------------------------------------------------------- surface detection


def test_number_density_surface_threshold_and_dummy():
    rng = np.random.default_rng(5)
    n0 = 6.539697  # mps-notes.md section 1.2 (computed lattice sums), 2D, 2.1 l0
    n = rng.uniform(0.5, 1.05, 400) * n0
    n[:3] = [BETA * n0, BETA * n0 * (1 - 1e-9), BETA * n0 * (1 + 1e-9)]
    kind = rng.integers(0, 3, 400).astype(np.int8)
    kind[:3] = FLUID
    flags = number_density_surface(SurfaceContext(number_density=n, kind=kind, n0=n0,
                                                  threshold=BETA))
    assert flags.shape == (400,)
    expected = ((n < BETA * n0) & (kind != DUMMY)).astype(np.int8)
    np.testing.assert_array_equal(flags, expected)
    assert flags[0] == 0 and flags[1] == 1 and flags[2] == 0
    assert not np.any(flags[kind == DUMMY])
    # wall particles are tested like fluid (mps-notes section 1.6)
    assert np.any(flags[kind == WALL] == 1)
    assert np.any(flags[kind == FLUID] == 1)


@pytest.mark.parametrize("re_l0", [2.1, 3.1, 4.1])
def test_flat_surface_flags_and_layer_ratios(re_l0):
    nx, ny = 30, 20
    pos, idx = block(nx, ny)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    re = re_l0 * L0
    indptr, indices = neighbours(pos, re)
    n = np.empty(pos.shape[0])
    ops.number_density(pos, indptr, indices, re, n)
    n0 = lattice_sums(re_l0, 2).n0
    flags = number_density_surface(SurfaceContext(number_density=n, kind=kind, n0=n0,
                                                  threshold=BETA))
    margin = int(math.floor(re_l0)) + 1
    central = (idx[:, 0] >= margin) & (idx[:, 0] <= nx - 1 - margin)
    k = ny - 1 - idx[:, 1]  # rows below the top row
    rows = SURFACE_ROWS_2D[re_l0]
    # away from the side edges: rows k < rows flagged, the next rows (down to the bulk,
    # clear of the bottom edge) not flagged
    top = central & (k < rows)
    below = central & (k >= rows) & (k <= ny - 1 - margin)
    assert np.all(flags[top] == 1)
    assert np.all(flags[below] == 0)
    assert below.sum() >= nx - 2 * margin
    # n/n0 of rows k = 0..3 matches the mps-notes.md section 4.2 table
    for kk, expected in enumerate(LAYER_RATIO_2D[re_l0]):
        ratio = n[central & (k == kk)] / n0
        np.testing.assert_allclose(ratio, expected, atol=5e-5)
