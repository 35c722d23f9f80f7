"""The constant-size PPE system and the compiled, reusable multigrid-preconditioned CG.

What must hold: the full system is the inner system of mps-notes 1.6 plus decoupled Dirichlet
rows; PCG with a fresh or a stale hierarchy reaches the tolerance and agrees with a direct
solve; the answer does not depend on the thread count; the reuse policy rebuilds when it says.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from mpsflow.lattice import lattice_sums
from mpsflow.neighbors import build_neighbor_list
from mpsflow.pressure import assemble_ppe
from mpsflow.pressure.multigrid import CSR, Hierarchy, ReusedMultigrid, relative_residual
from mpsflow.pressure.solvers import PressureSolver

L0 = 0.01
RE = 2.1 * L0
S = lattice_sums(2.1, 2)
LAM = S.lam * L0 ** 2


def tank(nx, ny, jitter, seed):
    """A block of fluid with a free top row, the block's other particles randomly displaced."""
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    pos = ij * L0 + jitter * L0 * rng.standard_normal(ij.shape)
    kind = np.zeros(len(pos), np.int8)
    surface = (ij[:, 1] >= ny - 1).astype(np.int8)
    return np.ascontiguousarray(pos), kind, surface


def system_for(pos, kind, surface):
    nl = build_neighbor_list(pos, 1.2 * RE)
    return assemble_ppe(pos, kind, surface, nl.indptr, nl.indices, RE, S.n0, LAM, 1000.0, 0.0,
                        1e-3)


def test_full_system_is_inner_system_plus_decoupled_dirichlet_rows():
    pos, kind, surface = tank(12, 10, 0.05, 1)
    system = system_for(pos, kind, surface)
    a = system.matrix.toarray()
    assert a.shape[0] == len(pos)  # every non-dummy particle has a row
    dirichlet = np.flatnonzero(surface[system.particle] == 1)
    inner = system.inner_rows
    # Dirichlet rows and columns: diagonal only, with the full-support diagonal 2d/lambda.
    off = a[dirichlet].copy()
    off[np.arange(len(dirichlet)), dirichlet] = 0.0
    assert not off.any() and not a[np.ix_(inner, dirichlet)].any()
    np.testing.assert_allclose(np.diag(a)[dirichlet], 4.0 / LAM, rtol=1e-12)
    np.testing.assert_array_equal(a[np.ix_(inner, inner)], system.inner_matrix.toarray())
    # canonical CSR: columns ascending in every row
    ptr, col = system.indptr.astype(int), system.columns.astype(int)
    assert all(np.all(np.diff(col[ptr[r]:ptr[r + 1]]) > 0) for r in range(len(ptr) - 1))


@pytest.mark.parametrize("shape", [(8, 6), (40, 30), (90, 60)])
def test_fresh_hierarchy_matches_direct_solve(shape):
    pos, kind, surface = tank(*shape, 0.05, 2)
    system = system_for(pos, kind, surface)
    rng = np.random.default_rng(3)
    b = rng.standard_normal(len(pos))
    b[surface[system.particle] == 1] = 0.0
    h = Hierarchy.build(system.csr)
    x, it = h.solve(system.csr, b, None, 1e-10, 500)
    assert it > 0
    assert relative_residual(system.csr, x, b) <= 1e-9
    exact = spla.spsolve(system.matrix.tocsc(), b)
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-8 * np.abs(exact).max())
    if shape[0] * shape[1] > 1000:  # a real hierarchy: multigrid beats the diagonal
        assert h.levels >= 2 and it < 30


def test_single_precision_cycle_keeps_the_double_precision_solve():
    """The V-cycle in float32 (solver.cycle_precision = "float32") and in float64 (the
    default) on the same jittered tank: the stored hierarchy is float32, CG still meets a
    tolerance far below float32's resolution (1e-12 on the float64 residual), in at most one iteration more,
    to the same solution; the float32 cycle is symmetric to float32 round-off, the float64 one
    to float64 round-off."""
    pos, kind, surface = tank(90, 60, 0.05, 11)
    system = system_for(pos, kind, surface)
    rng = np.random.default_rng(12)
    b = rng.standard_normal(len(pos))
    b[surface[system.particle] == 1] = 0.0
    single = Hierarchy.build(system.csr, precision=np.float32)
    double = Hierarchy.build(system.csr)
    assert single.levels >= 3 and single.levels == double.levels
    assert all(v.dtype == np.float32 for v in single.h_val) and single.work.dtype == np.float32
    assert all(v.dtype == np.float64 for v in double.h_val)
    x32, it32 = single.solve(system.csr, b, None, 1e-12, 500)
    x64, it64 = double.solve(system.csr, b, None, 1e-12, 500)
    assert it32 > 0 and it64 > 0 and abs(it32 - it64) <= 1
    assert relative_residual(system.csr, x32, b) <= 1e-12
    exact = spla.spsolve(system.matrix.tocsc(), b)
    np.testing.assert_allclose(x32, exact, rtol=0, atol=1e-10 * np.abs(exact).max())
    u, v = rng.standard_normal((2, len(pos)))
    for h, bound in ((single, 1e-5), (double, 1e-12)):
        apply = h.preconditioner(system.csr)
        umv, vmu = u @ apply(v), v @ apply(u)
        assert abs(umv - vmu) <= bound * abs(umv)
    umv, vmu = u @ single.preconditioner(system.csr)(v), v @ single.preconditioner(system.csr)(u)
    assert abs(umv - vmu) > 1e-14 * abs(umv)  # (it is float32: not symmetric to float64)


def test_stale_hierarchy_still_converges_to_the_new_systems_solution():
    """Built on one configuration, used for another: a fixed SPD preconditioner, so CG still
    converges (more slowly at most), even where particles changed between surface and inner."""
    pos, kind, surface = tank(60, 40, 0.05, 4)
    old = system_for(pos, kind, surface)
    rng = np.random.default_rng(5)
    moved = pos + 0.15 * L0 * rng.standard_normal(pos.shape)
    flipped = surface.copy()
    flipped[rng.choice(len(pos), 40, replace=False)] ^= 1
    new = system_for(np.ascontiguousarray(moved), kind, flipped)
    b = rng.standard_normal(len(pos))
    b[flipped[new.particle] == 1] = 0.0
    fresh_x, fresh_it = Hierarchy.build(new.csr).solve(new.csr, b, None, 1e-10, 500)
    stale_x, stale_it = Hierarchy.build(old.csr).solve(new.csr, b, None, 1e-10, 500)
    assert stale_it > 0 and relative_residual(new.csr, stale_x, b) <= 1e-9
    np.testing.assert_allclose(stale_x, fresh_x, atol=1e-8 * np.abs(fresh_x).max())
    assert stale_it >= fresh_it


def test_reuse_policy_rebuilds_after_reuse_steps_on_resize_and_on_reset():
    pos, kind, surface = tank(30, 20, 0.05, 6)
    a = system_for(pos, kind, surface).csr
    b = np.ones(a.size)
    b[surface == 1] = 0.0
    mg = ReusedMultigrid(reuse_steps=3)
    for _ in range(7):
        mg.solve(a, b, None, 1e-8, 200)
    assert mg.builds == 3  # solves 1, 4 and 7
    mg.reset()
    mg.solve(a, b, None, 1e-8, 200)
    assert mg.builds == 4
    small = system_for(*tank(10, 8, 0.05, 7)).csr
    mg.solve(small, np.ones(small.size), None, 1e-8, 200)
    assert mg.builds == 5 and mg.hierarchy.size == small.size


def test_pressure_solver_reports_a_missed_tolerance():
    from mpsflow.errors import PressureSolveError

    pos, kind, surface = tank(40, 30, 0.05, 8)
    a = system_for(pos, kind, surface).csr
    b = np.random.default_rng(9).standard_normal(a.size)
    with pytest.raises(PressureSolveError, match="did not converge"):
        PressureSolver("cg-amg", 1e-14, 1).solve(a, b, None)
    with pytest.raises(PressureSolveError, match="not finite"):
        PressureSolver("cg-amg", 1e-8, 100).solve(a, np.full(a.size, np.nan), None)


def test_a_row_without_diagonal_fails_the_solve_cleanly():
    """A PPE row whose diagonal vanished (no coupling left) cannot be smoothed: the solve must
    end in a PressureSolveError that names it, never a ZeroDivisionError from the kernels."""
    import scipy.sparse as sp

    from mpsflow.errors import PressureSolveError

    pos, kind, surface = tank(20, 15, 0.05, 11)
    a = system_for(pos, kind, surface).csr.to_scipy().tolil()
    a[5, :] = 0.0
    a[:, 5] = 0.0
    broken = CSR.from_scipy(sp.csr_matrix(a))
    b = np.ones(broken.size)
    with pytest.raises(PressureSolveError):
        PressureSolver("cg-amg", 1e-8, 200).solve(broken, b, None)


_THREADS_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, numba
    numba.set_num_threads(int(sys.argv[1]))
    sys.path.insert(0, sys.argv[2])
    from test_multigrid import tank, system_for
    from mpsflow.pressure.multigrid import Hierarchy
    pos, kind, surface = tank(150, 100, 0.05, 10)  # 15000 rows: many blocks per level
    system = system_for(pos, kind, surface)
    b = np.sin(np.arange(len(pos)) * 0.37)
    b[surface == 1] = 0.0
    x, it = Hierarchy.build(system.csr).solve(system.csr, b, None, 1e-10, 500)
    sys.stdout.write(x.tobytes().hex()[:20000] + " " + str(it))
""")


def test_solution_is_bit_identical_for_one_and_two_threads(tmp_path):
    here = str(__import__("pathlib").Path(__file__).parent)
    outputs = [subprocess.run([sys.executable, "-c", _THREADS_SCRIPT, str(t), here],
                              capture_output=True, text=True, timeout=300) for t in (1, 2)]
    for proc in outputs:
        assert proc.returncode == 0, proc.stderr[-800:]
    assert outputs[0].stdout == outputs[1].stdout


def test_lean_setup_gives_pyamgs_ruge_stuben_hierarchy():
    """ruge_stuben_levels repeats PyAMG's ruge_stuben_solver with less memory: same level
    sizes, prolongators and Galerkin operators (to round-off of the product order)."""
    import pyamg

    from mpsflow.pressure.multigrid import ruge_stuben_levels

    pos, kind, surface = tank(60, 40, 0.05, 11)
    a = system_for(pos, kind, surface).matrix
    ours = ruge_stuben_levels(a.copy(), max_coarse=64)
    theirs = pyamg.ruge_stuben_solver(a.copy(), max_coarse=64, keep=False).levels
    assert len(ours) == len(theirs) >= 3
    for mine, ref in zip(ours, theirs):
        assert mine.A.shape == ref.A.shape
        scale = abs(ref.A).max()
        assert abs(mine.A - ref.A).max() <= 1e-12 * scale
    for mine, ref in zip(ours[:-1], theirs[:-1]):
        assert abs(mine.P - ref.P).max() <= 1e-12


def test_case_setting_runs_the_dam_break_with_a_single_precision_cycle():
    """``solver.cycle_precision = "float32"`` on the built-in dam break, 40 steps (0.04 s),
    against the default float64 cycle: every step's PPE takes the same iterations within one,
    and the raw pressures agree within the solver's tolerance (1e-8) of the largest (measured
    5e-13: before the flow has had time to amplify round-off into another splash)."""
    from mpsflow import Simulation, load_case

    runs = {}
    for precision in ("float64", "float32"):
        iterations = []
        sim = Simulation(load_case("dam-break", {"time.end_time": 0.04,
                                                 "solver.cycle_precision": precision}))
        sim.callbacks.append(lambda s, stats: iterations.append(stats.ppe_iterations))
        sim.run()
        assert sim.stepper.pressure_solver.multigrid.precision == np.dtype(precision)
        runs[precision] = sim.particles.pressure_raw.copy(), np.array(iterations)
    (p64, it64), (p32, it32) = runs["float64"], runs["float32"]
    assert len(it64) == len(it32) == 40 and np.all(np.abs(it64 - it32) <= 1)
    assert np.abs(p32 - p64).max() <= 1e-8 * np.abs(p64).max()
