"""Why the built-in dam-break scheme (the paper's PPE: gamma = 1, kappa = 0) diverges at fine
spacing and in wide columns (issue 13): the growth of the step-to-step pressure oscillation,
per scheme variant, and the PPE's spectrum that sets it.

    MPSFLOW_THREADS=1 python benchmarks/kappa_divergence.py --column wide --spacing 0.003125 \
        --steps 40 [--preset NAME] [--set scheme.compressibility=0.45e-9] [--dt-factor 0.5] \
        [--spectrum]

``--column paper`` is the built-in dam break (its column, 0.25 m x 0.5 m); ``wide`` the
benchmark's million-particle column (2.5 m x 0.625 m in an 8 m tank, as `mpsflow bench`
size 1m) at the spacing given. Delta t = 0.001 s x l0 / 0.025 m x ``--dt-factor``.
``--seed K`` makes an ensemble member: the fluid moved by up to 1e-6 l0 (seed K).

Printed every ``--every`` steps: p_max and the mean pressure of the fluid, max |u|, and the
step-to-step oscillation of the pressure, the rms over the fluid of
P^k - (P^(k-1) + P^(k+1)) / 2, in units of rho g H (a smooth history gives about 0; a period-2
oscillation its amplitude). Then the growth factor per step of that oscillation (a log-linear
fit over the steps where it is above 1e-3 rho g H, up to the first step above 1 rho g H or the
end). ``--spectrum`` also prints, for the PPE matrix of the first step, the smallest eigenvalue
of its inner rows over their mean diagonal, against the compressibility's share of the
diagonal, rho kappa / dt^2 over the same mean diagonal.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpsflow.config import load_case
from mpsflow.errors import CaseError, MPSFlowError
from mpsflow.studies.analytic import scheme_changes, with_scheme
from mpsflow.studies.bench import MILLION, paper_courant_dt
from mpsflow.studies.validation import ENSEMBLE_PERTURBATION

COLUMNS = {"paper": {}, "wide": {k: v for k, v in MILLION.items()
                                  if k != "particles.spacing"}}


def column_case(column: str, spacing: float, steps: int, dt_factor: float, changes: dict,
                seed: int = 0, preset: str | None = None):
    dt = paper_courant_dt(spacing) * dt_factor
    member = {"particles.perturbation": ENSEMBLE_PERTURBATION, "particles.seed": seed} \
        if seed else {}
    case = load_case("dam-break", {**COLUMNS[column], **member, "particles.spacing": spacing,
                                   "time.dt": dt, "time.end_time": steps * dt,
                                   "output.vtu": False, "output.hdf5": False,
                                   "output.figures": False}, preset=preset)
    return with_scheme(case, changes)


def ppe_spectrum(sim) -> dict[str, float]:
    """Smallest eigenvalue of the inner rows of the PPE matrix at the current positions and
    surface flags over their mean diagonal, and rho kappa / dt^2 over the same mean diagonal,
    and the count of inner particles without a path to a surface particle."""
    import scipy.sparse.linalg as spla

    from mpsflow.neighbors import build_neighbor_list
    from mpsflow.pressure import assemble_ppe

    case, p = sim.case, sim.particles
    d = case.derived()
    nl = build_neighbor_list(p.position, d.largest_radius)
    system = assemble_ppe(p.position, p.kind, p.surface, nl.indptr, nl.indices,
                          d.re_laplacian, d.n0_laplacian, d.lam, case.physics.density,
                          case.scheme.compressibility, case.time.dt,
                          laplacian=case.scheme.laplacian, spacing=d.spacing)
    a = system.inner_matrix.tocsc()
    diag = float(a.diagonal().mean())
    smallest = float(spla.eigsh(a, k=1, sigma=0.0, which="LM",
                                return_eigenvectors=False)[0])
    kappa_term = case.physics.density * case.scheme.compressibility / case.time.dt ** 2
    return {"rows": a.shape[0], "unconnected": system.unconnected,
            "smallest / diagonal": smallest / diag,
            "rho kappa / dt^2 / diagonal": kappa_term / diag}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--column", choices=list(COLUMNS), default="wide")
    parser.add_argument("--spacing", type=float, default=0.003125)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--dt-factor", type=float, default=1.0)
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--set", action="append", default=[], metavar="scheme.KEY=VALUE")
    parser.add_argument("--spectrum", action="store_true")
    parser.add_argument("--preset", default=None, help="a scheme preset in place of the "
                        "case's scheme (as mpsflow run --preset); --set applies on top")
    parser.add_argument("--seed", type=int, default=0, help="> 0: an ensemble member, the "
                        "fluid moved by up to 1e-6 l0 first (particles.perturbation)")
    args = parser.parse_args()
    try:
        case = column_case(args.column, args.spacing, args.steps, args.dt_factor,
                           scheme_changes(args.set), args.seed, args.preset)
    except CaseError as err:
        raise SystemExit(f"error: {err}")
    from mpsflow.simulation import Simulation

    sim = Simulation(case)
    p = sim.particles
    fluid_ids = np.sort(p.ids[p.kind == 0])
    H = case.column_height
    scale = case.physics.density * case.physics.gravity_magnitude * H
    print(f"{args.column} column, l0 = {args.spacing:g} m, dt = {case.time.dt:g} s, "
          f"{p.n:,} particles ({fluid_ids.size:,} fluid), width/l0 = "
          f"{case.geometry.bodies['water'].upper[0] / args.spacing:.0f}, height/l0 = "
          f"{H / args.spacing:.0f}; scheme: gamma = {case.scheme.relaxation:g}, "
          f"kappa = {case.scheme.compressibility:g} 1/Pa; rho g H = {scale:.0f} Pa", flush=True)
    history: list[np.ndarray] = []
    wobble: list[float] = []
    start = time.perf_counter()

    def record(s, stats):
        if args.spectrum and s.step_index == 1:  # the surface flags are set from step 1 on
            print("spectrum of the PPE after step 1:", ppe_spectrum(s), flush=True)
        by_id = np.empty(s.particles.ids.max() + 1)
        by_id[s.particles.ids] = s.particles.pressure_raw
        history.append(by_id[fluid_ids])
        if len(history) >= 3:
            a, b, c = history[-3:]
            wobble.append(float(np.sqrt(np.mean((b - 0.5 * (a + c)) ** 2))) / scale)
            del history[0]
        if s.step_index % args.every == 0:
            u = np.linalg.norm(s.particles.velocity[s.particles.kind == 0], axis=1).max()
            w = f"{wobble[-1]:.2e}" if wobble else "–"
            print(f"step {s.step_index}: p_max = {history[-1].max():.0f} Pa, mean "
                  f"{history[-1].mean():.0f} Pa, max |u| = {u:.3f} m/s, oscillation "
                  f"{w} rho g H, {time.perf_counter() - start:.0f} s", flush=True)

    sim.callbacks.append(record)
    status = "ran all steps"
    try:
        sim.run()
    except MPSFlowError as err:
        status = f"stopped: {err}"
    print(status)
    w = np.asarray(wobble)
    steps = np.arange(2, 2 + w.size)  # wobble[k] belongs to step k + 2 (steps from 1)
    above = np.flatnonzero(w > 1.0)
    print("first step with an oscillation above rho g H: "
          + (str(steps[above[0]]) if above.size else "none"))
    # growth per step over each window of `every` steps: the geometric mean of the ratios
    edges = list(range(0, w.size, args.every)) + [w.size - 1]
    factors = [f"{steps[a]}-{steps[b]}: x{(w[b] / w[a]) ** (1.0 / (b - a)):.3f}"
               for a, b in zip(edges[:-1], edges[1:]) if b > a and w[a] > 0]
    print("oscillation growth per step, by window: " + ", ".join(factors))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
