"""Physics of whole runs: the paper's dam break against Martin & Moyce (1952), a tank at rest
against rho g (H - y), the negative-pressure mechanism of the paper, particle conservation."""

import numpy as np
import pytest

from conftest import run_with_time_mean_pressure
from mpsflow import Simulation, load_case
from mpsflow.experiments import FRONT_TIMES, FRONT_TOLERANCE, martin_moyce_series
from mpsflow.particles import FLUID, WALL

RHO, G = 1000.0, 9.8


@pytest.fixture(scope="module")
def dam_break_run():
    """The built-in dam break (the paper's Table 1) over its full 1.0 s, in memory."""
    sim = Simulation(load_case("dam-break"))
    sim.run()
    return sim


def _front(sim):
    """The one front every study scores: front_x_clean (experiments.FRONT_TIMES)."""
    a = sim.case.column_width
    t = np.array([r["time"] for r in sim.readings])
    x = np.array([r["front_x_clean"] for r in sim.readings])
    return t * np.sqrt(2.0 * G / a), x / a


@pytest.mark.parametrize("T_check", FRONT_TIMES)
def test_front_within_tolerance_of_every_martin_moyce_set(dam_break_run, T_check):
    T, Z = _front(dam_break_run)
    assert T[0] == 0.0 and Z[0] == pytest.approx(1.0)
    z_sim = float(np.interp(T_check, T, Z))
    for series in martin_moyce_series():
        assert abs(z_sim - float(series.at(T_check))) <= FRONT_TOLERANCE, (
            series.key, T_check, z_sim)


def test_front_reaches_the_far_wall_and_stays_in_the_tank(dam_break_run):
    T, Z = _front(dam_break_run)
    # The tank's first right-wall layer sits at x = 1.025 m, i.e. Z = 4.1.
    assert Z.max() > 3.9
    p = dam_break_run.particles
    fluid = p.position[p.kind == FLUID]
    below_rim = fluid[:, 1] < 0.6 - 0.025
    assert np.all(fluid[below_rim, 0] > 0.0) and np.all(fluid[below_rim, 0] < 1.025)
    assert np.all(fluid[:, 1] > 0.0)


def test_no_fluid_particle_lost_or_duplicated(dam_break_run):
    p = dam_break_run.particles
    assert p.count(FLUID) == 200
    assert sorted(p.ids.tolist()) == list(range(p.n))
    assert np.all(np.isfinite(p.position)) and np.all(np.isfinite(p.velocity))
    fluid = p.position[p.kind == FLUID]
    gaps = np.linalg.norm(fluid[:, None, :] - fluid[None, :, :], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() > 0.1 * 0.025  # the collision model keeps particles apart
    # Walls never move.
    walls = load_case("dam-break")
    from mpsflow.geometry import build_particles
    start = build_particles(walls)
    assert np.array_equal(start.position[start.kind != FLUID], p.position[p.kind != FLUID])


def test_negative_raw_pressure_at_0_02_s(dam_break_run):
    rows = dam_break_run.rows
    t, neg = np.array([r[0] for r in rows]), np.array([r[6] for r in rows])
    assert neg[np.argmin(np.abs(t - 0.02))] > 0.0
    ppe_residual = np.array([r[8] for r in rows[1:]])
    assert ppe_residual.max() <= 10 * dam_break_run.case.solver.rtol


def test_hydrostatic_pressure_matches_rho_g_depth():
    """Textbook scheme, tank at rest: the time-averaged pressure over 0.1-0.3 s, after the
    start-up transient, against rho g (H_eff - y) with H_eff the top row (mps-notes 2.4)."""
    case = load_case("hydrostatic", {"time.end_time": 0.3})
    sim = Simulation(case)
    p = sim.particles
    fluid = p.kind == FLUID
    h_eff = p.position[fluid, 1].max()
    y0 = p.position[fluid, 1].copy()
    mean_p, _ = run_with_time_mean_pressure(sim, 0.1, fluid)
    exact = RHO * G * (h_eff - y0)
    l2 = np.sqrt(np.sum((mean_p - exact) ** 2) / np.sum(exact ** 2))
    assert l2 < 0.05
    bottom = y0 < y0.min() + 1e-9
    assert mean_p[bottom].mean() == pytest.approx(RHO * G * (h_eff - y0.min()), rel=0.05)
    # The tank stays at rest: no particle has moved by more than a fifth of l0.
    assert np.abs(p.position[fluid, 1] - y0).max() < 0.2 * case.particles.spacing


def test_paper_mechanism_row_below_surface_gets_tension():
    """The paper's section 4: one step of the standard scheme on a tank at rest gives P < 0 in
    the first inner row (n* < n0, a negative source), P > 0 at the bottom."""
    case = load_case("hydrostatic", {"scheme.preset": "standard", "scheme.gradient": "standard",
                                     "scheme.clamp_negative_pressure": False,
                                     "scheme.collision": False, "scheme.relaxation": 1.0,
                                     "scheme.compressibility": 0.0, "radii.laplacian": 2.1,
                                     "time.end_time": 0.001})
    sim = Simulation(case)
    sim.run()
    p = sim.particles
    fluid = p.kind == FLUID
    y = p.position[fluid, 1]
    rows = np.round(y / 0.025).astype(int)
    top = rows.max()
    n_ratio = p.number_density[fluid] / case.derived().n0_number_density
    first_inner = rows == top - 1
    assert np.all(p.surface[fluid][rows == top] == 1)
    assert np.all(p.surface[fluid][first_inner] == 0)
    centre = first_inner & (np.abs(p.position[fluid, 0] - 0.25) < 0.15)
    assert np.all(n_ratio[centre] < 1.0)
    assert np.all(p.pressure_raw[fluid][centre] < 0.0)
    assert np.all(p.pressure_raw[fluid][rows == rows.min()] > 0.0)


def test_clamping_acts_on_used_pressure_only():
    case = load_case("dam-break", {"time.end_time": 0.02})
    sim = Simulation(case)
    sim.run()
    p = sim.particles
    assert case.scheme.clamp_negative_pressure
    assert p.pressure.min() >= 0.0
    neg = p.pressure_raw < 0.0
    assert neg.any()
    assert np.all(p.pressure[neg] == 0.0)
    assert np.array_equal(p.pressure[~neg], p.pressure_raw[~neg])


def test_wall_particles_take_part_in_the_ppe(dam_break_run):
    p = dam_break_run.particles
    bottom_under_fluid = (p.kind == WALL) & (p.position[:, 1] == 0.0)
    assert np.any(p.pressure_raw[bottom_under_fluid] != 0.0)
