"""The pressure of a water column at the instant of release against the potential-flow series
(mpsflow.studies.released_column): the series itself, and the consistent preset converging to it
with l0 within the first steps."""

from __future__ import annotations

import numpy as np

from mpsflow.studies.released_column import HEIGHT, WIDTH, analytic_pressure, compare

RHO_G = 1000.0 * 9.8


def test_the_series_solves_laplace_with_the_release_boundary_conditions():
    """p = 0 on the free top and the free right face, dp/dx = 0 on the wall, dp/dy = -rho g on
    the floor (up to 0.6 a), and a vanishing Laplacian inside (second differences on a 1 mm
    grid)."""
    x = np.linspace(0.0, WIDTH, 251)
    y = np.linspace(0.0, HEIGHT, 501)
    xx, yy = np.meshgrid(x, y)
    p = analytic_pressure(xx, yy)
    h = x[1] - x[0]
    assert np.abs(p[-1]).max() < 1e-9 * RHO_G  # top
    assert np.abs(p[:, -1]).max() < 1e-9 * RHO_G  # free face
    wall_slope = (p[100:400, 1] - p[100:400, 0]) / h
    assert np.abs(wall_slope).max() < 0.01 * RHO_G
    # second-order one-sided slope, away from the corner with the free face (x = a), where
    # the gradient is singular and the series converges slowly
    floor_slope = (-3 * p[0, 25:150] + 4 * p[1, 25:150] - p[2, 25:150]) / (2 * h)
    np.testing.assert_allclose(floor_slope, -RHO_G, rtol=0.01)
    lap = ((p[1:-1, 2:] - 2 * p[1:-1, 1:-1] + p[1:-1, :-2])
           + (p[2:, 1:-1] - 2 * p[1:-1, 1:-1] + p[:-2, 1:-1])) / h ** 2
    assert np.sqrt(np.mean(lap[25:-25, 25:-25] ** 2)) < 1e-3 * p.max() / WIDTH ** 2
    # the relief of the free face: far below hydrostatic everywhere
    assert p.max() < 0.4 * RHO_G * HEIGHT and 0.0 <= p.min()


def test_consistent_gives_the_release_pressure_and_converges_with_l0():
    """Ten steps after the release (the column has not moved yet) the raw PPE pressure of the
    consistent preset matches the series: within 10 % (relative L2 over the fluid) at
    l0 = H/40, and the error falls by more than a third when l0 is halved (a first-order
    method halves it; measured here 0.052 and 0.025), the mean within 5 % at H/80."""
    coarse = compare("consistent", 0.0125, 10)[-1]
    fine = compare("consistent", 0.00625, 10)[-1]
    assert coarse["error"] < 0.10
    assert fine["error"] < 0.65 * coarse["error"]
    assert abs(fine["mean"] - fine["exact_mean"]) < 0.05 * fine["exact_mean"]
