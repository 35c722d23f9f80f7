"""Linear solvers for the symmetric positive definite PPE system.

``cg-amg`` (default): conjugate gradients preconditioned with one V-cycle of smoothed-aggregation
algebraic multigrid (PyAMG). ``cg-jacobi``: CG with the diagonal as preconditioner. ``direct``:
sparse LU (SuperLU), for tests and small systems. Every solve reports its iteration count and
its true relative residual ||b - A x|| / ||b||; a solve that misses the tolerance raises
:class:`PressureSolveError` instead of returning a silent result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import PressureSolveError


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
    # A sparse-LU coarse solve: the default dense pseudo-inverse costs O(n^3) on a large coarse
    # level (30 ms at 300 rows).
    # PyAMG estimates spectral radii from a random start vector (numpy's global generator):
    # seed it for the setup, and put the caller's state back, so that a solve depends on the
    # matrix alone and a resumed run repeats an uninterrupted one bit for bit.
    state = np.random.get_state()
    np.random.seed(20_140_101)
    try:
        hierarchy = pyamg.smoothed_aggregation_solver(a, symmetry="symmetric", max_coarse=300,
                                                      coarse_solver="splu")
    finally:
        np.random.set_state(state)
    return _cg(a, b, x0, rtol, max_iterations, hierarchy.aspreconditioner(cycle="V"))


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


def solve(method: str, a: sp.csr_matrix, b: np.ndarray, x0: np.ndarray | None, rtol: float,
          max_iterations: int) -> SolveResult:
    """Solve A x = b with the named method; raise if it does not converge."""
    if a.shape[0] == 0:
        return SolveResult(np.zeros(0), 0, 0.0)
    if not np.all(np.isfinite(b)):
        raise PressureSolveError("PPE right-hand side is not finite")
    if float(np.linalg.norm(b)) == 0.0:
        return SolveResult(np.zeros_like(b), 0, 0.0)
    x, iterations, info = SOLVERS[method](a, b, x0, rtol, max_iterations)
    residual = _relative_residual(a, x, b)
    # Allow round-off between the recursive and the true residual, nothing more.
    if info != 0 or not np.isfinite(residual) or residual > 10.0 * rtol:
        raise PressureSolveError(
            f"PPE solve ({method}) did not converge: relative residual {residual:.3e} after "
            f"{iterations} iterations (solver.rtol = {rtol:g}, solver.max_iterations = "
            f"{max_iterations})")
    return SolveResult(np.asarray(x), iterations, residual)
