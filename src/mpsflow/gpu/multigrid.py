"""An algebraic-multigrid preconditioner for the GPU step's CG: the hierarchy is built on the
host by the CPU path's classical (Ruge-Stuben) setup with PyAMG
(:func:`mpsflow.pressure.multigrid.ruge_stuben_levels`), copied to the device, and applied
there as one symmetric V-cycle per CG iteration.

Smoothing is damped Jacobi (omega = 2/3, one sweep before and one after the coarse correction):
Gauss-Seidel, the CPU path's smoother, is sequential. The V(1,1) cycle with the same sweep on
both sides is symmetric and positive definite for these PPE matrices (their D^-1 A has its
eigenvalues in (0, 2), so omega = 2/3 < 2/lambda_max), as CG needs. The coarsest level (at most
``max_coarse`` rows) is solved with its explicit inverse. The finest level uses the current
step's matrix, the coarse levels those of the matrix the hierarchy was built from: as on the
CPU, one hierarchy serves many steps (:class:`ReusePolicy`, the CPU's rules).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..pressure.multigrid import rebuild_budget, ruge_stuben_levels

OMEGA = 2.0 / 3.0
MAX_COARSE = 64


class DeviceHierarchy:
    """The levels of one hierarchy on the device: per level below the finest, its matrix,
    inverse diagonal and vectors; per transfer, P and R = P^T in CSR."""

    def __init__(self, stepper, matrix: sp.csr_matrix):
        cuda = stepper.cuda
        self.stepper = stepper
        levels = ruge_stuben_levels(matrix, MAX_COARSE)
        self.size = matrix.shape[0]

        def csr(m):
            m = sp.csr_matrix(m)
            return (cuda.to_device(m.indptr.astype(np.int64)),
                    cuda.to_device(m.indices.astype(np.int32)),
                    cuda.to_device(m.data.astype(np.float64)))

        self.P = [csr(lv.P) for lv in levels[:-1]]
        self.R = [csr(lv.P.T.tocsr()) for lv in levels[:-1]]
        self.A = [None] + [csr(lv.A) for lv in levels[1:-1]]
        self.inv_diag = [None] + [cuda.to_device(1.0 / lv.A.diagonal()) for lv in levels[1:]]
        coarse = levels[-1].A.toarray()
        if not np.all(np.diag(coarse) > 0.0):
            raise np.linalg.LinAlgError("a coarse level has a non-positive diagonal")
        self.coarse_inverse = cuda.to_device(np.linalg.inv(coarse))
        sizes = [lv.A.shape[0] for lv in levels]
        self.sizes = sizes
        self.b = [None] + [cuda.device_array(s) for s in sizes[1:]]
        self.x = [None] + [cuda.device_array(s) for s in sizes[1:]]
        self.tmp = [cuda.device_array(s) for s in sizes]
        self.r = [cuda.device_array(s) for s in sizes]

    def arrays(self):
        for group in (self.P, self.R, self.A[1:]):
            for triple in group:
                yield from triple
        yield from self.inv_diag[1:]
        yield self.coarse_inverse
        yield from self.b[1:]
        yield from self.x[1:]
        yield from self.tmp
        yield from self.r

    def apply(self, fine, b, x) -> None:
        """x = M b, one V-cycle; ``fine`` = (a_ptr, a_col, a_val, inv_diag) of this step."""
        self._cycle(0, fine, b, x)

    def _cycle(self, k, fine, b, x) -> None:
        st, K = self.stepper, self.stepper.K
        n = self.sizes[k]
        last = len(self.sizes) - 1
        if k == last:
            st._launch(K.dense_matvec, n, self.coarse_inverse, b, x)
            return
        ptr, col, val, inv_diag = fine if k == 0 else (*self.A[k], self.inv_diag[k])
        st._launch(K.jacobi_start, n, b, inv_diag, OMEGA, x)  # pre-smoothing from 0
        st._launch(K.residual, n, ptr, col, val, b, x, self.r[k])
        st._launch(K.spmv, self.sizes[k + 1], *self.R[k], self.r[k], self.b[k + 1])
        self._cycle(k + 1, fine, self.b[k + 1], self.x[k + 1])
        st._launch(K.spmv_add, n, *self.P[k], self.x[k + 1], x)
        st._launch(K.jacobi_sweep, n, ptr, col, val, b, x, inv_diag, OMEGA, self.tmp[k])
        st._launch(K.copy_values, n, self.tmp[k], x)  # post-smoothing


class ReusePolicy:
    """When to rebuild the hierarchy: the rules of the CPU path's ReusedMultigrid (after
    ``reuse_steps`` solves, once the solves since the build have needed rebuild_budget(n) more
    iterations than the first did, or when a stale hierarchy misses the tolerance within three
    times the first solve's iterations plus ten)."""

    def __init__(self, reuse_steps: int):
        self.reuse_steps = int(reuse_steps)
        self.age = 0
        self.fresh_iterations = 0
        self.excess = 0
        self.builds = 0

    def counters(self) -> dict[str, int]:
        return {"age": self.age, "fresh_iterations": self.fresh_iterations,
                "excess": self.excess, "builds": self.builds}

    def adopt(self, counters: dict[str, int]) -> None:
        for key, value in counters.items():
            setattr(self, key, int(value))

    def due(self, hierarchy, size: int) -> bool:
        return (hierarchy is None or hierarchy.size != size or self.age >= self.reuse_steps
                or self.excess >= rebuild_budget(size))

    def limit(self, max_iterations: int) -> int:
        return min(max_iterations, 3 * self.fresh_iterations + 10)

    def built(self, iterations: int) -> None:
        self.builds += 1
        self.fresh_iterations = max(iterations, 1)
        self.age = 1
        self.excess = 0

    def reused(self, iterations: int) -> None:
        self.age += 1
        self.excess += max(iterations - self.fresh_iterations, 0)
