"""The pressure in a water column at the instant its dam is removed, against the analytic
potential-flow field.

At t = 0+ the fluid is at rest and incompressible, so the pressure solves Laplace's equation in
the column (width a against the left wall, height h on the floor) with p = 0 on the free top
and free right face, dp/dx = 0 on the wall (no flow through it) and dp/dy = -rho g on the floor
(the floor holds the weight). Separating variables with cosines that vanish at x = a:

    p(x, y) = rho g sum_n b_n / k_n cos(k_n x) sinh(k_n (h - y)) / cosh(k_n h),
    k_n = (2n + 1) pi / (2a),  b_n = (2/a) (-1)^n / k_n,

(b_n: the cosine series of 1 on 0 < x < a). For the paper's column (a = 0.25 m, h = 0.5 m) its
mean over the column is 374 Pa and its largest value, at the wall corner, 1,812 Pa: far below
the hydrostatic rho g h = 4,900 Pa, since the free face relieves the pressure at once.

A semi-implicit MPS step that enforces incompressibility must give this field within a few
steps of the release, before the column has moved. The comparison takes each fluid particle's
raw PPE pressure against the series at its position, with the column's faces half a spacing
from the first wall layer and from the outer fluid particles (the lattice's effective
boundary), and reports the relative L2 error over the fluid.

    python -m mpsflow.studies.released_column [--preset NAME ...] [--spacings L ...]
        [--steps N]
"""

from __future__ import annotations

import argparse

import numpy as np

WIDTH, HEIGHT = 0.25, 0.5  # the built-in dam break's column [m]


def analytic_pressure(x: np.ndarray, y: np.ndarray, width: float = WIDTH,
                      height: float = HEIGHT, density: float = 1000.0, gravity: float = 9.8,
                      terms: int = 4000) -> np.ndarray:
    """The series above at (x, y), x from the wall face, y from the floor face [Pa]. The ratio
    sinh(k(h - y)) / cosh(k h) is written with decaying exponentials (no overflow)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    p = np.zeros(np.broadcast(x, y).shape)
    for n in range(terms):
        k = (2 * n + 1) * np.pi / (2 * width)
        b = (2.0 / width) * (-1) ** n / k
        ratio = (np.exp(-k * y) - np.exp(-k * (2 * height - y))) / (1 + np.exp(-2 * k * height))
        p += density * gravity * b / k * np.cos(k * x) * ratio
    return p


def release_error(position: np.ndarray, pressure: np.ndarray, spacing: float,
                  density: float = 1000.0, gravity: float = 9.8) -> tuple[float, float, float]:
    """(relative L2 error, mean, analytic mean) of the fluid pressures at the fluid positions
    of the built-in dam break, the column's faces half a spacing from the particles."""
    x = position[:, 0] - 0.5 * spacing
    y = position[:, 1] - 0.5 * spacing
    exact = analytic_pressure(x, y, density=density, gravity=gravity)
    error = float(np.linalg.norm(pressure - exact) / np.linalg.norm(exact))
    return error, float(pressure.mean()), float(exact.mean())


def compare(preset: str | None, spacing: float, steps: int) -> list[dict]:
    """Run the built-in dam break at ``spacing`` (dt scaled with l0 as in `mpsflow bench`)
    with ``preset`` (None: the case's scheme) for ``steps`` steps; per step the relative L2
    error of the fluid's raw pressure against :func:`analytic_pressure`, and both means."""
    from ..config import load_case
    from ..simulation import Simulation
    from .bench import paper_courant_dt

    dt = paper_courant_dt(spacing)
    case = load_case("dam-break", {"particles.spacing": spacing, "time.dt": dt,
                                   "time.end_time": steps * dt, "output.figures": False,
                                   "output.vtu": False, "output.hdf5": False}, preset=preset)
    sim = Simulation(case)
    rho, g = case.physics.density, case.physics.gravity_magnitude
    rows = []

    def record(s, stats):
        p = s.particles
        fluid = p.kind == 0
        error, mean, exact_mean = release_error(p.position[fluid], p.pressure_raw[fluid],
                                                spacing, rho, g)
        rows.append({"step": stats.step, "error": error, "mean": mean,
                     "exact_mean": exact_mean})

    sim.callbacks.append(record)
    sim.run()
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="*", default=["consistent", "textbook"])
    ap.add_argument("--spacings", type=float, nargs="*",
                    default=[0.025, 0.0125, 0.00625, 0.003125])
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args(argv)
    print(f"| preset | l0 [m] | relative L2 error, step 1 | step 3 | step {args.steps} | "
          f"mean pressure at step {args.steps} [Pa] (analytic) |")
    print("|---|---|---|---|---|---|")
    for preset in args.preset:
        for spacing in args.spacings:
            rows = compare(None if preset == "case" else preset, spacing, args.steps)
            last = rows[-1]
            print(f"| {preset} | {spacing:g} | {rows[0]['error']:.3f} | "
                  f"{rows[min(2, len(rows) - 1)]['error']:.3f} | {last['error']:.3f} | "
                  f"{last['mean']:.0f} ({last['exact_mean']:.0f}) |", flush=True)


if __name__ == "__main__":
    main()
