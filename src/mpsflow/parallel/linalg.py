"""The pressure Poisson equation over several ranks.

Each rank assembles the PPE rows of its owned particles (the assembly of
:mod:`mpsflow.pressure.assembly`, run on owned + ghost particles, whose owned rows are exact)
and the ranks solve the global system together:

``cg-amg`` (built in, needs only mpi4py): conjugate gradients over the global vector,
preconditioned by the one-process solver's classical AMG distributed by rows
(:mod:`mpsflow.parallel.multigrid`): each rank coarsens its own block, the couplings across
the cuts enter every level's Galerkin operator, Gauss-Seidel is hybrid across the ranks, and
the coarsest level is shared.

``cg-block-amg`` (built in): conjugate gradients over the global vector,
preconditioned by block Jacobi, each rank's block (its owned rows and columns) approximated by
one V-cycle of the one-process solver's classical-AMG hierarchy
(:class:`~mpsflow.pressure.multigrid.Hierarchy`: Ruge-Stuben levels from PyAMG, compiled
cycle). A symmetric V-cycle on each block keeps the preconditioner symmetric positive
definite, so CG applies. The preconditioner weakens as ranks are added (the blocks ignore the
couplings across cuts): the iteration count grows with the number of slabs.

``petsc-gamg`` / ``petsc-hypre``: the same rows handed to PETSc (petsc4py) as a distributed AIJ
matrix, solved by PETSc's CG with its smoothed-aggregation multigrid (GAMG) or hypre's
BoomerAMG. PETSc is not on PyPI as a wheel; it comes from the system (see the README).
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp

from ..errors import CaseError, PressureSolveError

MPI_SOLVERS = ("cg-amg", "cg-block-amg", "petsc-gamg", "petsc-hypre")


@nb.njit(cache=True)
def _split_owned_rows(indptr, indices, data, n_rows, global_column, o_idx, o_val, d_ptr,
                      d_idx, d_val, g_ptr, g_idx, g_val):
    """The owned rows (the first ``n_rows``) of a local PPE, each sorted by its local column,
    into the arrays given: all of them (local columns; their row pointers are ``indptr``'s),
    their diagonal block (the owned columns, which are the local rows below ``n_rows``) and
    their off-diagonal part (the ghosts' columns, numbered globally by ``global_column`` and
    sorted by it). One pass with an insertion sort per row (about 13 entries in 2D); returns
    the entries of the two parts."""
    nd = 0
    ng = 0
    d_ptr[0] = 0
    g_ptr[0] = 0
    for i in range(n_rows):
        a, b = np.int64(indptr[i]), np.int64(indptr[i + 1])  # (signed: Numba's unsigned
        for m in range(a, b):  # arithmetic turns mixed expressions into floats)
            c, v = np.int64(indices[m]), data[m]
            k = m
            while k > a and o_idx[k - 1] > c:
                o_idx[k] = o_idx[k - 1]
                o_val[k] = o_val[k - 1]
                k -= 1
            o_idx[k] = c
            o_val[k] = v
        start = ng
        for m in range(a, b):
            c = np.int64(o_idx[m])
            if c < n_rows:
                d_idx[nd] = c
                d_val[nd] = o_val[m]
                nd += 1
            else:  # by global column (the local order of ghosts need not follow it)
                g = global_column[c]
                k = ng
                while k > start and g_idx[k - 1] > g:
                    g_idx[k] = g_idx[k - 1]
                    g_val[k] = g_val[k - 1]
                    k -= 1
                g_idx[k] = g
                g_val[k] = o_val[m]
                ng += 1
        d_ptr[i + 1] = nd
        g_ptr[i + 1] = ng
    return nd, ng


class SplitSpace:
    """The arrays of :func:`_split_owned_rows`, kept from one step to the next and grown by a
    quarter when a step needs more (as :class:`~mpsflow.pressure.assembly.AssemblyBuffers`:
    arrays allocated afresh every step cost page faults). A system split into them is valid
    until the next split."""

    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def take(self, name: str, size: int, dtype) -> np.ndarray:
        array = self.arrays.get(name)
        if array is None or array.shape[0] < size or array.dtype != np.dtype(dtype):
            array = np.empty(max(size, int(1.25 * size)), dtype=dtype)
            self.arrays[name] = array
        return array[:size]


class DistributedSystem:
    """The owned rows of a locally assembled PPE, with the global numbering of its unknowns.

    ``system`` is the :class:`~mpsflow.pressure.assembly.PPESystem` of the local particles
    (owned first, then ghosts); its rows are in particle order, so the owned rows come first,
    and an owned particle's row is also its column in the owned block.
    """

    def __init__(self, comm, halo, system, space: SplitSpace | None = None):
        from mpi4py import MPI

        self.comm = comm
        space = space or SplitSpace()
        particle = system.particle
        n_local = halo.n_local
        self.n_rows = int(np.searchsorted(particle, halo.n_own))  # owned rows: a prefix
        self.offset = comm.exscan(self.n_rows, op=MPI.SUM) or 0
        self.n_global = comm.allreduce(self.n_rows, op=MPI.SUM)
        self.row_particle = particle[:self.n_rows]
        # The global row of every local particle (-1: no row), the ghosts' from their owners;
        # and of every local row (its particle's). In arrays kept from step to step, as the
        # split's (fresh arrays of half a million entries cost page faults every step).
        global_row = space.take("global_row", n_local, np.int64)
        global_row.fill(-1)
        global_row[self.row_particle] = self.offset + np.arange(self.n_rows)
        halo.refresh(global_row)
        column_row = space.take("column_row", particle.shape[0], np.int64)
        np.take(global_row, particle, out=column_row)
        csr = system.csr
        n = self.n_rows
        nnz = int(csr.indptr[n])
        # (o_*: each row sorted by local column, the scratch the two parts are cut from)
        o_idx, o_val = space.take("o_idx", nnz, np.int32), space.take("o_val", nnz, float)
        d_ptr = space.take("d_ptr", n + 1, np.int32)
        d_idx, d_val = space.take("d_idx", nnz, np.int32), space.take("d_val", nnz, float)
        g_ptr = space.take("g_ptr", n + 1, np.int64)
        g_idx, g_val = space.take("g_idx", nnz, np.int64), space.take("g_val", nnz, float)
        nd, ng = _split_owned_rows(csr.indptr, csr.indices, csr.data, n, column_row,
                                   o_idx, o_val, d_ptr, d_idx, d_val, g_ptr, g_idx, g_val)
        d_idx, d_val, g_idx, g_val = d_idx[:nd], d_val[:nd], g_idx[:ng], g_val[:ng]
        # The block of the owned rows and columns, and the ghosts' columns by global number
        # (the two parts of PETSc's MPIAIJ).
        self.block = sp.csr_matrix((d_val, d_idx, d_ptr), shape=(n, n), copy=False)
        self.off_block = (g_ptr, g_idx, g_val)
        from ..pressure.multigrid import CSR

        self.block_csr = CSR(d_ptr.view(np.uint32), d_idx.view(np.uint32), d_val)
        self._row_offsets = None
        self._coupling = None

    @property
    def row_offsets(self) -> np.ndarray:
        """Every rank's first global row, and the total (size + 1 values; collective the
        first time)."""
        if self._row_offsets is None:
            from .multigrid import _offsets

            self._row_offsets = _offsets(self.comm, self.n_rows)
        return self._row_offsets

    def off_matrix(self) -> sp.csr_matrix:
        """The owned rows' couplings to other ranks' rows, by global column."""
        g_ptr, g_idx, g_val = self.off_block
        return sp.csr_matrix((g_val, g_idx, g_ptr), shape=(self.n_rows, self.n_global))

    @property
    def coupling(self):
        """The owned rows' couplings to other ranks' rows, with the halo that brings those
        rows' values (:class:`~mpsflow.parallel.multigrid.IndexHalo`; collective the first
        time)."""
        if self._coupling is None:
            from .multigrid import _Coupling

            self._coupling = _Coupling.from_global(self.comm, self.row_offsets,
                                                   self.off_matrix())
        return self._coupling

    def matvec(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """A x for the owned rows, x the owned part of the global vector: the compiled
        product with the owned block, plus the couplings to the other ranks' rows; into
        ``out`` where given (a fresh vector of a million doubles costs page faults)."""
        from ..pressure.multigrid import _matvec

        block = self.block_csr
        y = np.empty(self.n_rows) if out is None else out
        _matvec(block.indptr, block.indices, block.data, np.ascontiguousarray(x, float), y)
        coupling = self.coupling
        ghosts = coupling.halo.fetch(x)
        if coupling.rows.shape[0]:
            y[coupling.rows] += coupling.block @ ghosts
        return y


@nb.njit(cache=True)
def _cg_update(x, r, p, q, alpha):
    """x += alpha p, r -= alpha q in place; returns r.r (this rank's part)."""
    rr = 0.0
    for i in range(x.shape[0]):
        x[i] += alpha * p[i]
        r[i] -= alpha * q[i]
        rr += r[i] * r[i]
    return rr


@nb.njit(cache=True)
def _new_direction(p, z, beta):
    for i in range(p.shape[0]):
        p[i] = z[i] + beta * p[i]


def _pcg(dsys: DistributedSystem, b: np.ndarray, x0: np.ndarray, rtol: float,
         max_iterations: int, precondition) -> tuple[np.ndarray, int, float]:
    """Preconditioned CG on the global system: (x, iterations or -1, true relative residual).
    Every rank takes the same decisions: they follow global dot products only. The vector
    updates are compiled and in place (temporaries of a million doubles cost page faults)."""
    from mpi4py import MPI

    comm = dsys.comm

    def total(*values):
        local = np.array(values, dtype=float)
        out = np.empty_like(local)
        comm.Allreduce(local, out, op=MPI.SUM)
        return out

    (bb,) = total(float(np.dot(b, b)))
    norm_b = np.sqrt(bb)
    if norm_b == 0.0:
        return np.zeros_like(b), 0, 0.0
    x = np.array(x0, dtype=float, copy=True)
    ap = np.empty_like(x)  # the products' vector, reused
    r = b - dsys.matvec(x, ap)
    (rr,) = total(float(np.dot(r, r)))
    if np.sqrt(rr) <= rtol * norm_b:
        return x, 0, float(np.sqrt(rr) / norm_b)
    z = precondition(r)
    p = z.copy()
    (rz,) = total(float(np.dot(r, z)))
    iterations = 0
    while True:
        if iterations >= max_iterations:
            iterations = -1
            break
        dsys.matvec(p, ap)
        (pap,) = total(float(np.dot(p, ap)))
        if not pap > 0.0:
            iterations = -1  # breakdown: reported by the residual check
            break
        local_rr = _cg_update(x, r, p, ap, rz / pap)
        iterations += 1
        # The residual is tested before the V-cycle (as on one process): the last iteration's
        # preconditioned residual would be thrown away. One more reduction per iteration
        # costs far less than that V-cycle.
        (rr,) = total(local_rr)
        if np.sqrt(rr) <= rtol * norm_b:
            break
        z = precondition(r)
        (rz_new,) = total(float(np.dot(r, z)))
        _new_direction(p, z, rz_new / rz)
        rz = rz_new
    true = b - dsys.matvec(x, ap)
    (tt,) = total(float(np.dot(true, true)))
    return x, iterations, float(np.sqrt(tt) / norm_b)


def _petsc():
    """petsc4py's PETSc module, initialised, or a one-line error."""
    try:
        import petsc4py

        petsc4py.init()
        from petsc4py import PETSc
    except ImportError:
        raise CaseError("solver.mpi_method = petsc-*: petsc4py is not installed (see the "
                        "README, 'Running on a cluster')") from None
    return PETSc


class DistributedSolver:
    """The PPE solve over the ranks, with its preconditioner kept across steps.

    The preconditioner (each rank's block hierarchy, or PETSc's PC) is rebuilt when the
    decomposition changes (:meth:`reset`), after ``reuse_steps`` solves, or once the solves
    since the last build have needed :func:`~mpsflow.pressure.multigrid.rebuild_budget` more
    iterations than the first one (the policy of the one-process solver, on global counts, so
    that every rank decides alike); a stale one that misses the tolerance within three times
    the fresh iteration count plus ten is rebuilt and the solve repeated."""

    def __init__(self, comm, method: str, rtol: float, max_iterations: int,
                 reuse_steps: int = 100, gather_rows: int | None = None,
                 cycle_precision: str = "float64"):
        if method not in MPI_SOLVERS:
            raise CaseError(f"solver.mpi_method = {method!r}: expected one of "
                            f"{', '.join(MPI_SOLVERS)}")
        self.comm, self.method = comm, method
        self.rtol, self.max_iterations, self.reuse_steps = rtol, max_iterations, reuse_steps
        self.gather_rows = gather_rows  # cg-amg: see mpsflow.parallel.multigrid
        from ..pressure.multigrid import CYCLE_PRECISIONS

        self.precision = CYCLE_PRECISIONS[cycle_precision]  # of the built-in V-cycles
        self.hierarchy = None  # built in: this rank's block hierarchy
        self._ksp = None  # PETSc
        self.fresh = True
        self.age = 0
        self.fresh_iterations = 0
        self.excess = 0
        self.builds = 0
        self.built = False  # the last solve built a preconditioner

    def reset(self) -> None:
        self.fresh = True

    def counters(self) -> dict[str, int]:
        """The reuse policy's state, for a checkpoint (see :meth:`adopt`); with cg-amg also
        the early gather's row limit, which drops to 0 once a build found a gathered level's
        factors too big (every later build would factor and refuse a similar level)."""
        counters = {"age": self.age, "fresh_iterations": self.fresh_iterations,
                    "excess": self.excess, "builds": self.builds}
        if self.method == "cg-amg" and self.gather_rows is not None:
            counters["gather_rows"] = self.gather_rows
        return counters

    def adopt(self, dsys: "DistributedSystem", counters: dict[str, int]) -> None:
        """Build the preconditioner from ``dsys`` (the system it was built from before a
        checkpoint) and take the policy's counters: a resumed run then continues as the
        uninterrupted one did."""
        if self.method == "cg-amg":
            if "gather_rows" in counters:
                self.gather_rows = int(counters["gather_rows"])
            self.hierarchy = _distributed_hierarchy(self.comm, dsys, self.gather_rows,
                                                    self.precision)
        elif self.method == "cg-block-amg":
            self.hierarchy = _block_hierarchy(self.comm, dsys.block, self.precision)
        else:
            a = self._petsc_matrix(dsys)
            self._ksp = self._new_ksp(a)
            self._ksp.setUp()
            a.destroy()
        for key, value in counters.items():
            setattr(self, key, int(value))
        self.fresh = False

    def _stale(self, n_global: int) -> bool:
        from ..pressure.multigrid import rebuild_budget

        return (self.fresh or self.age >= self.reuse_steps
                or self.excess >= rebuild_budget(n_global))

    def solve(self, dsys: DistributedSystem, b: np.ndarray, x0: np.ndarray):
        """(x, iterations, true relative residual); raises PressureSolveError on every rank
        alike when the tolerance is missed."""
        rebuild = self._stale(dsys.n_global)
        x, iterations, residual = self._attempt(dsys, b, x0, rebuild)
        if not rebuild and (iterations < 0 or residual > 10.0 * self.rtol):
            rebuild = True  # a stale preconditioner: build a fresh one and solve again
            x, iterations, residual = self._attempt(dsys, b, x0, True)
        self.built = rebuild
        if rebuild:
            self.builds += 1
            self.fresh = False
            self.fresh_iterations = max(iterations, 1)
            self.age = 1
            self.excess = 0
        else:
            self.age += 1
            self.excess += max(iterations - self.fresh_iterations, 0)
        # As on one process: round-off between the recursive and the true residual, nothing
        # more (PETSc's CG tests the preconditioned residual, which the same decade covers).
        if iterations < 0 or not np.isfinite(residual) or residual > 10.0 * self.rtol:
            raise PressureSolveError(
                f"PPE solve ({self.method}, {self.comm.Get_size()} ranks) did not converge: "
                f"relative residual {residual:.3e} after {max(iterations, 0)} iterations "
                f"(solver.rtol = {self.rtol:g}, solver.max_iterations = "
                f"{self.max_iterations})")
        return x, iterations, residual

    def _attempt(self, dsys, b, x0, rebuild: bool):
        if self.method == "cg-amg":
            limit = (self.max_iterations if rebuild else
                     min(self.max_iterations, 3 * self.fresh_iterations + 10))
            if rebuild or self.hierarchy is None:
                self.hierarchy = _distributed_hierarchy(self.comm, dsys, self.gather_rows,
                                                        self.precision)
                if self.hierarchy.gather_refused:
                    self.gather_rows = 0
            try:
                precondition = self.hierarchy.preconditioner(dsys.block_csr, dsys.coupling)
            except np.linalg.LinAlgError:  # (raised on every rank alike)
                raise PressureSolveError("PPE solve (cg-amg over ranks): a row without a "
                                         "positive diagonal") from None
            return _pcg(dsys, b, x0, self.rtol, limit, precondition)
        if self.method == "cg-block-amg":
            limit = (self.max_iterations if rebuild else
                     min(self.max_iterations, 3 * self.fresh_iterations + 10))
            if rebuild or self.hierarchy is None:
                self.hierarchy = _block_hierarchy(self.comm, dsys.block, self.precision)
            precondition = (self.hierarchy.preconditioner(dsys.block_csr)
                            if self.hierarchy is not None else (lambda r: r.copy()))
            return _pcg(dsys, b, x0, self.rtol, limit, precondition)
        return self._petsc(dsys, b, x0, rebuild)

    def _petsc_matrix(self, dsys):
        """The owned rows as PETSc's MPIAIJ, built on the diagonal block and the ghosts'
        columns as they are (MatCreateMPIAIJWithSplitArrays: no copy and no search of each
        entry's place, which building from one global CSR took: 0.14 s of a 1.2 s step at a
        million particles on 2 ranks). PETSc keeps the arrays, and renumbers the ghosts'
        columns in place, so they are this matrix's own copies."""
        PETSc = _petsc()
        n, big = dsys.n_rows, dsys.n_global
        block = dsys.block
        g_ptr, g_idx, g_val = dsys.off_block
        index = PETSc.IntType
        arrays = ((block.indptr.astype(index), block.indices.astype(index), block.data.copy()),
                  (g_ptr.astype(index), g_idx.astype(index), g_val.copy()))
        a = PETSc.Mat().createAIJWithArrays(((n, big), (n, big)), arrays,
                                            comm=PETSc.Comm(dsys.comm))
        a.assemble()
        self._petsc_arrays = arrays  # alive as long as the matrix
        return a

    def _new_ksp(self, a):
        PETSc = _petsc()
        if self._ksp is not None:
            self._ksp.destroy()
        ksp = PETSc.KSP().create(comm=a.getComm())
        ksp.setType("cg")
        pc = ksp.getPC()
        if self.method == "petsc-hypre":
            pc.setType("hypre")
            pc.setHYPREType("boomeramg")
        else:
            pc.setType("gamg")
        ksp.setInitialGuessNonzero(True)
        if PETSc.Options().getAll():  # PETSC_OPTIONS (e.g. -pc_gamg_threshold 0.05) tune it
            ksp.setFromOptions()  # (only then: it also changes GAMG's defaults, 8.4 -> 13
            # iterations per step at a million, measured)
        ksp.setOperators(a)
        _reuse(ksp, False)
        return ksp

    def _petsc(self, dsys, b, x0, rebuild: bool):
        PETSc = _petsc()
        from mpi4py import MPI

        comm = PETSc.Comm(dsys.comm)
        n, big = dsys.n_rows, dsys.n_global
        a = self._petsc_matrix(dsys)
        if rebuild or self._ksp is None:
            ksp = self._ksp = self._new_ksp(a)
        else:
            ksp = self._ksp
            ksp.setOperators(a)
            _reuse(ksp, True)  # the PC of the last build, on today's matrix
        limit = (self.max_iterations if rebuild else
                 min(self.max_iterations, 3 * self.fresh_iterations + 10))
        ksp.setTolerances(rtol=self.rtol, atol=0.0, max_it=limit)
        vb = PETSc.Vec().createWithArray(np.ascontiguousarray(b, dtype=float), size=(n, big),
                                         comm=comm)
        vx = PETSc.Vec().createWithArray(np.array(x0, dtype=float, copy=True), size=(n, big),
                                         comm=comm)
        ksp.solve(vb, vx)
        x = vx.getArray().copy()
        iterations = ksp.getIterationNumber() if ksp.getConvergedReason() > 0 else -1
        for obj in (a, vb, vx):
            obj.destroy()
        true = b - dsys.matvec(x)
        tt = dsys.comm.allreduce(float(true @ true), op=MPI.SUM)
        bb = dsys.comm.allreduce(float(b @ b), op=MPI.SUM)
        return x, int(iterations), float(np.sqrt(tt / bb)) if bb > 0 else float(np.sqrt(tt))


def _reuse(ksp, flag: bool) -> None:
    """Keep (or not) the KSP's preconditioner when its operator changes (KSP's method in
    newer petsc4py, PC's in older ones)."""
    target = ksp if hasattr(ksp, "setReusePreconditioner") else ksp.getPC()
    target.setReusePreconditioner(flag)


def _block_hierarchy(comm, block: sp.csr_matrix, precision=np.float64):
    """This rank's block hierarchy (classical AMG, :class:`~mpsflow.pressure.multigrid.
    Hierarchy`), or None for an empty block. A failed build fails on every rank."""
    from ..pressure.multigrid import Hierarchy

    failed = False
    hierarchy = None
    if block.shape[0]:
        try:
            hierarchy = Hierarchy.build(block, precision=precision)
        except np.linalg.LinAlgError:
            failed = True
    if any(comm.allgather(failed)):
        raise PressureSolveError("PPE block preconditioner: a coarse level is not positive "
                                 "definite on some rank")
    return hierarchy


def _distributed_hierarchy(comm, dsys: DistributedSystem, gather_rows: int | None = None,
                           precision=np.float64):
    """The distributed classical-AMG hierarchy of ``dsys``
    (:class:`~mpsflow.parallel.multigrid.DistributedHierarchy`); a failed build fails on every
    rank alike."""
    from .multigrid import DistributedHierarchy

    try:
        return DistributedHierarchy(comm, dsys.block, dsys.off_matrix(), gather_rows,
                                    precision)
    except np.linalg.LinAlgError as err:
        raise PressureSolveError(f"PPE preconditioner over ranks (cg-amg): {err}") from None
