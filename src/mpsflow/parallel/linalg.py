"""The pressure Poisson equation over several ranks.

Each rank assembles the PPE rows of its owned particles (the assembly of
:mod:`mpsflow.pressure.assembly`, run on owned + ghost particles, whose owned rows are exact)
and the ranks solve the global system together:

``cg-block-amg`` (built in, needs only mpi4py): conjugate gradients over the global vector,
preconditioned by block Jacobi, each rank's block (its owned rows and columns) approximated by
one V-cycle of classical algebraic multigrid (PyAMG's Ruge-Stuben, the family of the one-process
solver). A symmetric V-cycle on each block keeps the preconditioner symmetric positive
definite, so CG applies. The preconditioner weakens as ranks are added (the blocks ignore the
couplings across cuts): the iteration count grows with the number of slabs.

``petsc-gamg`` / ``petsc-hypre``: the same rows handed to PETSc (petsc4py) as a distributed AIJ
matrix, solved by PETSc's CG with its smoothed-aggregation multigrid (GAMG) or hypre's
BoomerAMG. PETSc is not on PyPI as a wheel; it comes from the system (see the README).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import CaseError, PressureSolveError

MPI_SOLVERS = ("cg-block-amg", "petsc-gamg", "petsc-hypre")


class DistributedSystem:
    """The owned rows of a locally assembled PPE, with the global numbering of its unknowns.

    ``system`` is the :class:`~mpsflow.pressure.assembly.PPESystem` of the local particles
    (owned first, then ghosts); its rows are in particle order, so the owned rows come first.
    """

    def __init__(self, comm, halo, system):
        from mpi4py import MPI

        self.comm, self.halo = comm, halo
        particle = system.particle.astype(np.int64)
        n_local = halo.n_local
        self.n_rows = int(np.searchsorted(particle, halo.n_own))  # owned rows: a prefix
        self.offset = comm.exscan(self.n_rows, op=MPI.SUM) or 0
        self.n_global = comm.allreduce(self.n_rows, op=MPI.SUM)
        self.row_particle = particle[:self.n_rows]
        self.local_row_particle = particle  # every local row (owned, then ghosts)
        # The global row of every local particle (-1: no row), the ghosts' from their owners.
        global_row = np.full(n_local, -1, dtype=np.int64)
        global_row[self.row_particle] = self.offset + np.arange(self.n_rows)
        halo.refresh(global_row)
        self.global_row = global_row
        csr = system.csr.to_scipy()
        owned = csr[:self.n_rows]  # columns: local rows
        self.owned = sp.csr_matrix(owned)
        self.owned.sort_indices()
        is_owned_column = particle < halo.n_own
        self.block = sp.csr_matrix(self.owned[:, np.flatnonzero(is_owned_column)])
        self.work = np.zeros(n_local)

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """A x for the owned rows, x the owned part of the global vector."""
        work = self.work
        work[self.row_particle] = x
        self.halo.refresh(work)
        return self.owned @ work[self.local_row_particle]

    def global_columns(self) -> sp.csr_matrix:
        """The owned rows with their columns in the global numbering (for PETSc)."""
        cols = self.global_row[self.local_row_particle[self.owned.indices]]
        # (copies: sorting in place would reorder the owned matrix's values under it)
        m = sp.csr_matrix((self.owned.data.copy(), cols, self.owned.indptr.copy()),
                          shape=(self.n_rows, self.n_global))
        m.sort_indices()
        return m


def _block_preconditioner(block: sp.csr_matrix):
    """One V-cycle of classical AMG on this rank's block, as a function r -> z."""
    n = block.shape[0]
    if n == 0:
        return lambda r: r.copy()
    if n < 64:
        dense = np.linalg.inv(block.toarray())
        return lambda r: dense @ r
    import pyamg

    levels = pyamg.ruge_stuben_solver(block, max_coarse=64, keep=False)
    return levels.aspreconditioner(cycle="V")


def solve_builtin(dsys: DistributedSystem, b: np.ndarray, x0: np.ndarray, rtol: float,
                  max_iterations: int) -> tuple[np.ndarray, int, float]:
    """Preconditioned CG on the global system: (x, iterations, true relative residual)."""
    from mpi4py import MPI

    comm = dsys.comm
    precondition = _block_preconditioner(dsys.block)

    def dots(*pairs):
        local = np.array([float(np.dot(a, c)) for a, c in pairs])
        total = np.empty_like(local)
        comm.Allreduce(local, total, op=MPI.SUM)
        return total

    (bb,) = dots((b, b))
    norm_b = np.sqrt(bb)
    if norm_b == 0.0:
        return np.zeros_like(b), 0, 0.0
    x = np.array(x0, dtype=float, copy=True)
    r = b - dsys.matvec(x)
    z = precondition(r)
    p = z.copy()
    rz, rr = dots((r, z), (r, r))
    iterations = 0
    while np.sqrt(rr) > rtol * norm_b and iterations < max_iterations:
        ap = dsys.matvec(p)
        (pap,) = dots((p, ap))
        if not pap > 0.0:
            break  # breakdown: reported by the residual check
        alpha = rz / pap
        x += alpha * p
        r -= alpha * ap
        iterations += 1
        z = precondition(r)
        rz_new, rr = dots((r, z), (r, r))
        p *= rz_new / rz
        p += z
        rz = rz_new
    true = b - dsys.matvec(x)
    (tt,) = dots((true, true))
    return x, iterations, float(np.sqrt(tt) / norm_b)


def petsc_available() -> bool:
    try:
        import petsc4py  # noqa: F401
    except ImportError:
        return False
    return True


def solve_petsc(dsys: DistributedSystem, b: np.ndarray, x0: np.ndarray, rtol: float,
                max_iterations: int, preconditioner: str) -> tuple[np.ndarray, int, float]:
    """PETSc CG with GAMG or BoomerAMG on the distributed AIJ matrix."""
    try:
        import petsc4py

        petsc4py.init()
        from petsc4py import PETSc
    except ImportError:
        raise CaseError("solver.mpi_method = petsc-*: petsc4py is not installed (see the "
                        "README, 'Running on a cluster')") from None
    from mpi4py import MPI

    comm = PETSc.Comm(dsys.comm)
    m = dsys.global_columns()
    n, big = dsys.n_rows, dsys.n_global
    a = PETSc.Mat().createAIJ(size=((n, big), (n, big)),
                              csr=(m.indptr.astype(PETSc.IntType),
                                   m.indices.astype(PETSc.IntType), m.data), comm=comm)
    a.assemble()
    vb = PETSc.Vec().createWithArray(np.ascontiguousarray(b), size=(n, big), comm=comm)
    vx = PETSc.Vec().createWithArray(np.array(x0, dtype=float, copy=True), size=(n, big),
                                     comm=comm)
    ksp = PETSc.KSP().create(comm=comm)
    ksp.setOperators(a)
    ksp.setType("cg")
    pc = ksp.getPC()
    if preconditioner == "hypre":
        pc.setType("hypre")
        pc.setHYPREType("boomeramg")
    else:
        pc.setType("gamg")
    ksp.setTolerances(rtol=rtol, atol=0.0, max_it=max_iterations)
    ksp.setInitialGuessNonzero(True)
    ksp.solve(vb, vx)
    x = vx.getArray().copy()
    iterations = ksp.getIterationNumber()
    for obj in (ksp, a, vb, vx):
        obj.destroy()
    true = b - dsys.matvec(x)
    tt = dsys.comm.allreduce(float(true @ true), op=MPI.SUM)
    bb = dsys.comm.allreduce(float(b @ b), op=MPI.SUM)
    return x, int(iterations), float(np.sqrt(tt / bb)) if bb > 0 else float(np.sqrt(tt))


def solve(dsys: DistributedSystem, b, x0, method: str, rtol: float, max_iterations: int):
    """Solve with the named MPI method; raise PressureSolveError (on every rank alike) when the
    true relative residual misses the tolerance."""
    if method == "cg-block-amg":
        x, iterations, residual = solve_builtin(dsys, b, x0, rtol, max_iterations)
    else:
        x, iterations, residual = solve_petsc(dsys, b, x0, rtol, max_iterations,
                                              method.removeprefix("petsc-"))
    # As on one process: round-off between the recursive and the true residual, nothing more
    # (PETSc's CG tests the preconditioned residual, which the same decade covers).
    if not np.isfinite(residual) or residual > 10.0 * rtol:
        raise PressureSolveError(
            f"PPE solve ({method}, {dsys.comm.Get_size()} ranks) did not converge: relative "
            f"residual {residual:.3e} after {iterations} iterations (solver.rtol = {rtol:g}, "
            f"solver.max_iterations = {max_iterations})")
    return x, iterations, residual
