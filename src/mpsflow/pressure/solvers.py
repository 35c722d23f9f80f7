"""Linear solvers for the symmetric positive definite PPE system.

``cg-amg`` (default): compiled conjugate gradients preconditioned with one V-cycle of classical
(Ruge-Stuben) algebraic multigrid, the hierarchy built by PyAMG and reused over several steps
(:mod:`mpsflow.pressure.multigrid`). ``cg-jacobi``: CG with the diagonal as preconditioner
(SciPy). ``direct``: sparse LU (SuperLU), for tests and small systems. Every solve reports its
iteration count and its true relative residual ||b - A x|| / ||b||; a solve that misses the
tolerance raises :class:`PressureSolveError` instead of returning a silent result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import PressureSolveError
from .multigrid import CSR, CYCLE_PRECISIONS, Hierarchy, ReusedMultigrid, relative_residual


@dataclass
class SolveResult:
    x: np.ndarray
    iterations: int
    residual: float  # true relative residual


def _relative_residual(a: sp.csr_matrix, x: np.ndarray, b: np.ndarray) -> float:
    norm_b = float(np.linalg.norm(b))
    if norm_b == 0.0:
        return float(np.linalg.norm(a @ x))
    return float(np.linalg.norm(b - a @ x)) / norm_b


def _cg(a, b, x0, rtol, max_iterations, preconditioner) -> tuple[np.ndarray, int, int]:
    count = [0]

    def tick(_xk):
        count[0] += 1

    with np.errstate(invalid="ignore", divide="ignore"):  # a breakdown is reported below
        x, info = spla.cg(a, b, x0=x0, rtol=rtol, atol=0.0, maxiter=max_iterations,
                          M=preconditioner, callback=tick)
    return x, count[0], info


def solve_cg_amg(a, b, x0, rtol, max_iterations):
    """One solve with a hierarchy built for it (the stepper reuses hierarchies instead)."""
    try:
        x, it = Hierarchy.build(a).solve(a, b, x0, rtol, max_iterations)
    except np.linalg.LinAlgError:  # the coarsest level is not positive definite
        return np.zeros_like(b), 0, 1
    return x, max(it, 0), 0 if it >= 0 else 1


def solve_cg_jacobi(a, b, x0, rtol, max_iterations):
    inv_diag = 1.0 / a.diagonal()
    m = spla.LinearOperator(a.shape, matvec=lambda v: inv_diag * v, dtype=np.float64)
    return _cg(a, b, x0, rtol, max_iterations, m)


def solve_direct(a, b, x0, rtol, max_iterations):
    x = spla.spsolve(a.tocsc(), b)
    return np.asarray(x), 1, 0


SOLVERS: dict[str, Callable] = {
    "cg-amg": solve_cg_amg,
    "cg-jacobi": solve_cg_jacobi,
    "direct": solve_direct,
}


def _checked(method, a, b, x, iterations, info, rtol, max_iterations) -> SolveResult:
    residual = (relative_residual(a, x, b) if isinstance(a, CSR)
                else _relative_residual(a, x, b))
    # Allow round-off between the recursive and the true residual, nothing more.
    if info != 0 or not np.isfinite(residual) or residual > 10.0 * rtol:
        raise PressureSolveError(
            f"PPE solve ({method}) did not converge: relative residual {residual:.3e} after "
            f"{iterations} iterations (solver.rtol = {rtol:g}, solver.max_iterations = "
            f"{max_iterations})")
    return SolveResult(np.asarray(x), iterations, residual)


def _trivial(a, b) -> SolveResult | None:
    if a.shape[0] == 0:
        return SolveResult(np.zeros(0), 0, 0.0)
    if not np.all(np.isfinite(b)):
        raise PressureSolveError("PPE right-hand side is not finite")
    if float(np.linalg.norm(b)) == 0.0:
        return SolveResult(np.zeros_like(b), 0, 0.0)
    return None


def solve(method: str, a: sp.csr_matrix, b: np.ndarray, x0: np.ndarray | None, rtol: float,
          max_iterations: int) -> SolveResult:
    """Solve A x = b with the named method; raise if it does not converge."""
    done = _trivial(a, b)
    if done is not None:
        return done
    x, iterations, info = SOLVERS[method](a, b, x0, rtol, max_iterations)
    return _checked(method, a, b, x, iterations, info, rtol, max_iterations)


class PressureSolver:
    """The solver of a run: like :func:`solve`, but ``cg-amg`` works on the assembled arrays
    directly and keeps its multigrid hierarchy from one step to the next
    (``solver.reuse_steps``)."""

    def __init__(self, method: str, rtol: float, max_iterations: int, reuse_steps: int = 100,
                 cycle_precision: str = "float64"):
        self.method = method
        self.rtol = rtol
        self.max_iterations = max_iterations
        self.multigrid = (ReusedMultigrid(reuse_steps, CYCLE_PRECISIONS[cycle_precision])
                          if method == "cg-amg" else None)

    def reset(self) -> None:
        """Forget reusable state: the next solve starts as a freshly started run would."""
        if self.multigrid is not None:
            self.multigrid.reset()

    def solve(self, a: CSR, b: np.ndarray, x0: np.ndarray | None) -> SolveResult:
        if self.multigrid is None:
            return solve(self.method, a.to_scipy(), b, x0, self.rtol, self.max_iterations)
        if a.size == 0:
            return SolveResult(np.zeros(0), 0, 0.0)
        if not _all_finite(b):
            raise PressureSolveError("PPE right-hand side is not finite")
        try:
            x, iterations, info = self.multigrid.solve(a, b, x0, self.rtol, self.max_iterations)
        except np.linalg.LinAlgError:  # the coarsest level is not positive definite
            self.multigrid.reset()
            x, iterations, info = np.zeros_like(b), 0, 1
        return _checked(self.method, a, b, x, iterations, info, self.rtol,
                        self.max_iterations)


@nb.njit(cache=True)
def _all_finite(a):
    for v in a:
        if not np.isfinite(v):
            return False
    return True
