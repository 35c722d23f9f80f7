"""Three dimensions: derived constants, operators, the 3D tank and MARIN builders, the 3D cases,
a tank at rest, a short dam break and its outputs.

Lattice reference values are copied from mps-notes.md (section 1.2, computed lattice sums); the
file in /work/shared is not read at test time. The 3D lattice sums themselves (n0, lambda, N0
from ``lattice_sums``) are pinned in test_lattice.py and the 3D operators at re = 2.1 l0 in
test_operators.py; this file adds the case-level constants, the larger radii and the rest.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import h5py
import meshio
import numpy as np
import pytest

from conftest import run_with_time_mean_pressure
from mpsflow import Simulation, load_case
from mpsflow import operators as ops
from mpsflow.config import builtin_cases, validate_case
from mpsflow.errors import CaseError
from mpsflow.geometry import build_particles
from mpsflow.neighbors import build_neighbor_list
from mpsflow.particles import DUMMY, FLUID, WALL

RHO, G = 1000.0, 9.8


def _tank_case(l0, size, fluid_upper, layers, box=None):
    """A case of an open tank and a fluid box from the origin, built from bodies, whose
    largest radius gives ``layers`` wall + dummy layers (2 + floor(re/l0))."""
    re = layers - 2 + 0.1
    bodies = {"tank": {"role": "wall", "shape": "open-tank", "size": list(size)},
              "water": {"role": "fluid", "shape": "box", "lower": [0.0] * len(size),
                        "upper": list(fluid_upper)}}
    if box is not None:  # lattice sites x0..x1, y0..y1, 1..z1 as a box half a spacing wider
        x0, x1, y0, y1, z1 = box
        bodies["box"] = {"role": "wall", "shape": "box",
                         "lower": [(x0 - 0.5) * l0, (y0 - 0.5) * l0, 0.5 * l0],
                         "upper": [(x1 + 0.5) * l0, (y1 + 0.5) * l0, (z1 + 0.5) * l0]}
    case = validate_case({"dim": len(size), "geometry": {"bodies": bodies},
                          "particles": {"spacing": l0},
                          "radii": {"number_density": re, "gradient": re, "laplacian": re}})
    assert case.derived().boundary_layers == layers
    return build_particles(case)


def tank_with_fluid_3d(l0, width, depth, height, fluid_width, fluid_depth, fluid_height,
                       layers, box=None):
    return _tank_case(l0, (width, depth, height), (fluid_width, fluid_depth, fluid_height),
                      layers, box)


def tank_with_fluid(l0, width, height, fluid_width, fluid_height, layers):
    return _tank_case(l0, (width, height), (fluid_width, fluid_height), layers)

# mps-notes.md section 1.2 (computed lattice sums), dim = 3: re/l0 -> (n0, lambda/l0^2, N0)
REFERENCE_3D = {
    2.1: (14.418575, 1.701738, 32),
    3.1: (54.321209, 3.243422, 122),
    4.1: (133.491354, 5.409332, 256),
}


# ------------------------------------------------------------------ derived constants


@pytest.mark.parametrize("re", sorted(REFERENCE_3D))
def test_case_constants_in_3d_are_the_cubic_lattice_values(re):
    case = validate_case({"dim": 3, "particles": {"spacing": 0.01},
                          "radii": {"number_density": re, "gradient": re, "laplacian": re}})
    d = case.derived()
    n0, lam, count = REFERENCE_3D[re]
    assert d.dim == 3
    assert d.n0_number_density == pytest.approx(n0, rel=1e-6)
    assert d.n0_gradient == pytest.approx(n0, rel=1e-6)
    assert d.n0_laplacian == pytest.approx(n0, rel=1e-6)
    assert d.lam == pytest.approx(lam * 0.01 ** 2, rel=1e-6)
    assert d.neighbours_number_density == count
    # mps-notes section 1.8: 2 + floor(re/l0) wall + dummy layers, at least 4.
    assert d.boundary_layers == max(4, 2 + math.floor(re))


def test_surface_threshold_is_settable_for_3d():
    case = load_case("dam-break-3d", {"scheme.surface_threshold": 0.98})
    assert case.scheme.surface_threshold == 0.98
    assert load_case("dam-break-3d").scheme.surface_threshold == 0.97


# ------------------------------------------------------------------ operators on a cubic lattice

L0 = 0.01
SHAPE = (15, 15, 15)


def _cubic_lattice():
    idx = np.array(list(itertools.product(*[range(s) for s in SHAPE])), dtype=np.int64)
    pos = np.ascontiguousarray(idx * L0 + np.array([0.013, -0.02, 0.031]))
    return pos, idx


def _interior(idx, re_l0):
    margin = int(math.floor(re_l0)) + 1
    return np.all((idx >= margin) & (idx <= np.array(SHAPE) - 1 - margin), axis=1)


@pytest.fixture(scope="module")
def cubic():
    return _cubic_lattice()


@pytest.mark.parametrize("re_l0", [3.1, 4.1])  # 2.1 l0 is in test_operators.py
def test_operators_are_exact_on_the_cubic_lattice(cubic, re_l0):
    pos, idx = cubic
    re = re_l0 * L0
    nl = build_neighbor_list(pos, re * 1.05)
    n0, lam_l0, _ = REFERENCE_3D[re_l0]
    lam = lam_l0 * L0 ** 2
    inner = _interior(idx, re_l0)
    assert inner.sum() >= 125
    n = np.empty(pos.shape[0])
    ops.number_density(pos, nl.indptr, nl.indices, re, n)
    np.testing.assert_allclose(n[inner], n0, rtol=1e-6)
    assert n[0] < 0.5 * n0  # a corner has a truncated kernel
    # Laplacian of |r|^2 is 2 d = 6; of a constant, 0 everywhere.
    lap = np.empty(pos.shape[0])
    ops.laplacian_scalar(pos, (pos ** 2).sum(axis=1), nl.indptr, nl.indices, re, n0, lam, lap)
    np.testing.assert_allclose(lap[inner], 6.0, rtol=1e-6)
    ops.laplacian_scalar(pos, np.full(pos.shape[0], 2.5), nl.indptr, nl.indices, re, n0, lam,
                         lap)
    np.testing.assert_allclose(lap, 0.0, atol=1e-12)
    # Gradient of a linear field.
    a = np.array([0.5, 2.0, -3.0])
    grad = np.empty_like(pos)
    ops.gradient_scalar(pos, pos @ a + 1.0, nl.indptr, nl.indices, re, n0, grad)
    np.testing.assert_allclose(grad[inner], np.broadcast_to(a, grad[inner].shape), rtol=1e-6)


def test_gravity_acts_on_z_and_viscosity_is_exact_for_a_quadratic_profile(cubic):
    pos, idx = cubic
    re_l0 = 2.1
    re = re_l0 * L0
    n0, lam_l0, _ = REFERENCE_3D[re_l0]
    nl = build_neighbor_list(pos, re * 1.05)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    vel = np.zeros_like(pos)
    vel[:, 0] = pos[:, 1] ** 2  # Laplacian of u_x = 2 (along y)
    nu = 1e-2
    out = np.empty_like(pos)
    ops.viscous_gravity_acceleration(pos, vel, kind, nl.indptr, nl.indices, re, n0,
                                     lam_l0 * L0 ** 2, nu, np.array([0.0, 0.0, -G]), out)
    inner = _interior(idx, re_l0)
    np.testing.assert_allclose(out[inner, 0], 2.0 * nu, rtol=1e-6)
    np.testing.assert_allclose(out[inner, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(out[inner, 2], -G, rtol=1e-12)


# ------------------------------------------------------------------ the 3D tank builder


def _expected_counts(nx, ny, nz, fx, fy, fz, layers, wall_layers):
    """Counts of the mps.c layout extruded along y: the solid shell is the box of
    (nx + 2L)(ny + 2L)(nz + L) sites less the interior nx ny nz; WALL is the same shell with
    L = wall_layers plus the top wall_layers rows of the outer (dummy) layers."""
    total = (nx + 2 * layers) * (ny + 2 * layers) * (nz + layers) - nx * ny * nz
    wall = ((nx + 2 * wall_layers) * (ny + 2 * wall_layers) * (nz + wall_layers) - nx * ny * nz
            + wall_layers * ((nx + 2 * layers) * (ny + 2 * layers)
                             - (nx + 2 * wall_layers) * (ny + 2 * wall_layers)))
    return fx * fy * fz, wall, total - wall


@pytest.mark.parametrize("layers", [4, 5, 6])
def test_tank_counts_layers_and_fluid_block(layers):
    l0 = 0.05
    p = tank_with_fluid_3d(l0, 1.0, 0.4, 0.6, 0.25, 0.3, 0.5, layers)
    counts = (p.count(FLUID), p.count(WALL), p.count(DUMMY))
    assert counts == _expected_counts(20, 8, 12, 5, 6, 10, layers, 2)
    # Fluid first, then walls, then dummies.
    assert np.all(np.diff(p.kind) >= 0)
    fluid = p.position[p.kind == FLUID]
    np.testing.assert_allclose(fluid.min(axis=0), [l0, l0, l0])
    np.testing.assert_allclose(fluid.max(axis=0), [0.25, 0.3, 0.5])
    solid = p.position[p.kind != FLUID]
    # `layers` layers below the bottom (z = 0 is the first) and beyond each side wall.
    np.testing.assert_allclose(solid.min(axis=0), [-(layers - 1) * l0] * 3)
    np.testing.assert_allclose(solid.max(axis=0),
                               [(20 + layers) * l0, (8 + layers) * l0, 12 * l0])
    keys = np.round(p.position / l0).astype(np.int64)
    assert np.unique(keys, axis=0).shape[0] == p.n  # no site twice
    assert p.dim == 3 and p.velocity.shape == (p.n, 3)


def test_every_span_plane_of_the_tank_is_the_2d_tank():
    """Away from the side walls each y-plane of the 3D tank has the kinds of the 2D tank."""
    l0, layers = 0.05, 4
    p3 = tank_with_fluid_3d(l0, 1.0, 0.4, 0.6, 0.25, 0.4, 0.5, layers)
    p2 = tank_with_fluid(l0, 1.0, 0.6, 0.25, 0.5, layers)
    ref = {tuple(k): kind for k, kind in zip(np.round(p2.position / l0).astype(int), p2.kind)}
    for iy in (1, 4, 8):
        plane = np.abs(p3.position[:, 1] - iy * l0) < 1e-9
        keys = np.round(p3.position[plane][:, [0, 2]] / l0).astype(int)
        got = {tuple(k): kind for k, kind in zip(keys, p3.kind[plane])}
        assert got == ref, iy


@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_no_wall_particle_under_the_fluid_is_truncated_in_3d(re):
    """With 2 + floor(re/l0) layers every PPE wall particle under the fluid, away from the side
    walls, has full kernel support (n = n0), as in 2D (mps-notes section 1.8)."""
    case = validate_case({"dim": 3, "name": "tank",
                          "geometry": {"kind": "hydrostatic", "tank_width": 0.5,
                                       "tank_depth": 0.5, "tank_height": 0.3,
                                       "water_depth": 0.25},
                          "particles": {"spacing": 0.05},
                          "radii": {"number_density": re, "gradient": re, "laplacian": re}})
    p = build_particles(case)
    d = case.derived()
    nl = build_neighbor_list(p.position, d.largest_radius * 1.01)
    n = np.empty(p.n)
    ops.number_density(p.position, nl.indptr, nl.indices, d.re_number_density, n)
    x, y, z = p.position.T
    centre = (x > 0.2) & (x < 0.35) & (y > 0.2) & (y < 0.35)
    inner_bottom = (p.kind == WALL) & centre & (z < 0.01)
    assert inner_bottom.sum() >= 4
    np.testing.assert_allclose(n[inner_bottom] / d.n0_number_density, 1.0, atol=1e-12)


def test_box_obstacle_is_wall_over_dummy_and_hollow_beyond_the_kernel():
    l0, layers = 1.0, 5
    box = (11, 22, 3, 14, 11)  # 12 x 12 x 11 sites standing on the floor
    args = (l0, 30.0, 16.0, 12.0, 12.0, 16.0, 6.0)
    p = tank_with_fluid_3d(*args, layers, box=box)
    plain = tank_with_fluid_3d(*args, layers)
    ix, iy, iz = np.meshgrid(np.arange(11, 23), np.arange(3, 15), np.arange(1, 12),
                             indexing="ij")
    # Depth below the five faces the fluid can reach (the floor is not one of them).
    depth = np.minimum.reduce([ix - 11, 22 - ix, iy - 3, 14 - iy, 11 - iz])
    assert (depth >= layers).sum() == 2 * 2 * 6  # the core left out
    # The fluid block (x <= 12, full span, z <= 6) overlaps the box at x = 11, 12.
    assert p.count(FLUID) == plain.count(FLUID) - 2 * 12 * 6
    assert p.count(WALL) == plain.count(WALL) + int((depth < 2).sum())
    assert p.count(DUMMY) == plain.count(DUMMY) + int(((depth >= 2) & (depth < layers)).sum())
    keys = np.round(p.position).astype(np.int64)
    assert np.unique(keys, axis=0).shape[0] == p.n
    # The hollow core is out of reach: with re = 3.1 l0 (the largest radius 5 layers serve)
    # every box WALL particle has the number density of a fully solid box (layers = 8 keeps
    # the whole box; the tank walls within reach are the same).
    solid = tank_with_fluid_3d(*args, 8, box=box)
    re = 3.1

    def box_wall_density(q):
        nl = build_neighbor_list(q.position, re * 1.01)
        n = np.empty(q.n)
        ops.number_density(q.position, nl.indptr, nl.indices, re, n)
        sel = (q.kind == WALL) & np.all((q.position >= [11, 3, 1]) & (q.position <= [22, 14, 11]),
                                        axis=1)
        order = np.lexsort(q.position[sel].T[::-1])
        return q.position[sel][order], n[sel][order]

    pos_a, n_a = box_wall_density(p)
    pos_b, n_b = box_wall_density(solid)
    np.testing.assert_array_equal(pos_a, pos_b)
    np.testing.assert_allclose(n_a, n_b, rtol=1e-12)


# ------------------------------------------------------------------ the built-in 3D cases


def test_new_cases_are_listed_and_load():
    assert {"dam-break-3d", "hydrostatic-3d", "marin-3d"} <= set(builtin_cases())
    for name in ("dam-break-3d", "hydrostatic-3d", "marin-3d"):
        case = load_case(name)
        assert case.dim == 3 and case.name == name


def test_dam_break_3d_is_the_2d_case_extruded():
    case, flat = load_case("dam-break-3d"), load_case("dam-break")
    g, g2 = case.geometry.bodies, flat.geometry.bodies
    assert g["tank"].size == [g2["tank"].size[0], 0.25, g2["tank"].size[1]]
    assert g["water"].upper == [g2["water"].upper[0], 0.25, g2["water"].upper[1]]
    assert case.scheme == flat.scheme and case.radii == flat.radii and case.time == flat.time
    p = build_particles(case)
    # l0 = 0.025: interior 40 x 10 x 24 sites, 4 layers, fluid 10 x 10 x 20.
    assert (p.count(FLUID), p.count(WALL), p.count(DUMMY)) == _expected_counts(
        40, 10, 24, 10, 10, 20, 4, 2) == (2000, 6912, 7680)


def test_hydrostatic_3d_has_the_scheme_of_hydrostatic():
    case, flat = load_case("hydrostatic-3d"), load_case("hydrostatic")
    assert case.scheme == flat.scheme and case.radii == flat.radii
    p = build_particles(case)
    assert p.count(FLUID) == 20 * 20 * 20


def test_marin_3d_geometry_and_instruments_match_kleefsman():
    """The case file's probe and gauge positions are Kleefsman's, mirrored (x = 3.22 - x_K) and
    shifted by l0/2 onto the lattice's wall faces (docs/3d.md)."""
    case = load_case("marin-3d")
    g, l0 = case.geometry.bodies, case.particles.spacing
    assert g["tank"].size == [3.22, 1.0, 1.0]
    # The published column (1.228 x 1.0 x 0.55 m) with its far faces moved by l0/2, as the box's.
    assert g["water"].upper == pytest.approx([1.228 + l0 / 2, 1.0 + l0 / 2, 0.55 + l0 / 2])
    # The published box (0.161 x 0.403 x 0.161 m, centred, its far face 0.6635 m from the end
    # wall) moved by this file's l0/2 onto the lattice frame.
    np.testing.assert_allclose(g["obstacle"].lower, [3.22 - 0.8245 + l0 / 2,
                                                     0.5 - 0.2015 + l0 / 2, l0 / 2])
    np.testing.assert_allclose(np.subtract(g["obstacle"].upper, g["obstacle"].lower),
                               [0.161, 0.403, 0.161])
    p = build_particles(case)
    solid = p.position[p.kind != FLUID]
    box = solid[(solid[:, 0] > 1.3) & (solid[:, 0] < 3.2) & (solid[:, 2] > 0.5 * l0)
                & (solid[:, 1] > 0.5 * l0) & (solid[:, 1] < 1.0 + 0.5 * l0)]
    # Box faces half a spacing outside its outer sites.
    front, back = box[:, 0].min() - l0 / 2, box[:, 0].max() + l0 / 2
    assert front == pytest.approx(3.22 - 0.8245 + l0 / 2, abs=l0 / 2)
    assert back - front == pytest.approx(0.161, abs=l0 / 2)
    assert box[:, 2].max() + l0 / 2 == pytest.approx(0.161 + l0 / 2, abs=l0 / 2)
    assert box[:, 1].min() + box[:, 1].max() == pytest.approx(1.0 + l0, abs=1e-9)  # centred
    # Water where a cell's centre (the site less l0/2) lies in the published column: the
    # column keeps round(length / l0) sites, 31 x 25 x 14 at l0 = 0.04 m.
    fluid = p.position[p.kind == FLUID] - l0 / 2
    assert np.all(fluid[:, 0] <= 1.228) and np.all(fluid[:, 2] <= 0.55)
    assert fluid[:, 0].max() + l0 / 2 == pytest.approx(1.228, abs=l0 / 2)
    assert fluid[:, 2].max() + l0 / 2 == pytest.approx(0.55, abs=l0 / 2)
    assert int(np.sum(p.kind == FLUID)) == round(1.228 / l0) * round(1.0 / l0) * round(0.55 / l0)
    probes = {pr.name: np.array(pr.position) for pr in case.instruments.pressure_probes}
    assert sorted(probes) == [f"P{k}" for k in range(1, 9)]
    for k, z in zip(range(1, 5), (0.021, 0.061, 0.101, 0.141)):  # front face
        np.testing.assert_allclose(probes[f"P{k}"], [3.22 - 0.8245 + l0 / 2, 0.5 + l0 / 2,
                                                     z + l0 / 2], atol=1e-9)
    for k, x in zip(range(5, 9), (0.8035, 0.7635, 0.7235, 0.6835)):  # top
        np.testing.assert_allclose(probes[f"P{k}"], [3.22 - x + l0 / 2, 0.5 + l0 / 2,
                                                     0.161 + l0 / 2], atol=1e-9)
    gauges = {h.name: (h.x, h.y) for h in case.instruments.height_gauges}
    for name, x in (("H1", 0.496), ("H2", 0.992), ("H3", 1.488), ("H4", 2.638)):
        assert gauges[name] == pytest.approx((3.22 - x + l0 / 2, 0.5 + l0 / 2), abs=1e-9)


def test_marin_3d_instruments_read_the_initial_state():
    case = load_case("marin-3d", {"time.end_time": 0.001})
    sim = Simulation(case)
    row = sim.instruments.record(sim)
    l0 = case.particles.spacing
    top = round(0.55 / l0) * l0 + l0 / 2  # the column's 14 layers of 0.04 m, lattice frame
    assert row["H4"] == pytest.approx(top)  # in the reservoir
    for name in ("H1", "H2", "H3"):
        assert row[name] == 0.0  # dry
    # Every probe sits on a box face: wall particles within one l0 (pressure 0 at rest), no
    # fluid around yet.
    for k in range(1, 9):
        assert row[f"P{k}_wall"] == 0.0 and np.isnan(row[f"P{k}_fluid"])


def test_3d_geometry_with_dim_2_is_one_line_error(tmp_path):
    with pytest.raises(CaseError) as info:
        load_case("marin-3d", {"dim": 2})
    message = str(info.value)
    assert "marin-3d: geometry.bodies.tank.size: needs 2 coordinates when dim = 2" == message
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "marin-3d", "--set",
                             "dim=2", "--out", tmp_path / "never"], capture_output=True, text=True)
    assert result.returncode == 2 and not (tmp_path / "never").exists()
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert "needs 2 coordinates" in result.stderr
    # A 0.1 case file naming the 3D-only MARIN geometry in 2D.
    with pytest.raises(CaseError, match="set dim = 3"):
        validate_case({"geometry": {"kind": "marin-3d"}})


@pytest.mark.parametrize("data, fragment", [
    ({"geometry": {"kind": "dam-break", "tank_depth": 0.3}}, "only when dim = 3"),
    ({"instruments": {"height_gauges": [{"name": "H", "x": 0.1, "y": 0.1}]}},
     "only when dim = 3"),
])
def test_depths_and_gauge_y_are_rejected_in_2d(data, fragment):
    with pytest.raises(CaseError, match=fragment):
        validate_case(data)


@pytest.mark.parametrize("overrides, fragment", [
    ({"geometry.bodies.water.upper": [0.25, 0.5]}, "geometry.bodies.water.upper: needs 3"),
    ({"instruments.pressure_probes": [{"name": "P", "position": [0.1, 0.2]}]},
     "needs 3 coordinates"),
    ({"dim": 4}, "dim"),
])
def test_bad_3d_values_name_the_key(overrides, fragment):
    with pytest.raises(CaseError) as info:
        load_case("dam-break-3d", overrides)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_legacy_2d_dam_break_with_dim_3_gets_the_documented_depths():
    """A 0.1 case file (geometry.kind) in 3D: the tank and the column are 0.25 m deep."""
    case = validate_case({"dim": 3, "geometry": {"kind": "dam-break"}})
    bodies = case.geometry.bodies
    assert bodies["tank"].size == [1.0, 0.25, 0.6]
    assert bodies["water"].upper == [0.25, 0.25, 0.5]
    # The resolved file spells the bodies out and reproduces the case.
    again = validate_case(__import__("tomllib").loads(case.to_toml()))
    assert again == case
    assert build_particles(again).count(FLUID) == 10 * 10 * 20


# ------------------------------------------------------------------ whole runs


def test_tank_at_rest_in_3d_is_hydrostatic():
    """Textbook scheme (case hydrostatic-3d), a coarse 0.3 m cube of water (10 rows at
    l0 = 0.03 m), 60 steps of 2 ms, pressure averaged over 0.04-0.12 s after the start-up
    transient.

    Checks and tolerances, as in the 2D test (test_physics.py: 5 % on the bottom pressure, the
    tank stays at rest to 0.2 l0): the bottom-row mean within 5 % of rho g (H - z_bottom) and the
    slope of the row-mean profile within 5 % of rho g. H is the top of the top row's cells,
    z_top + l0/2 (the water's volume N l0^3 fills the cells up to there; the height gauges use the
    same rule): with only 10 rows the 2D test's H = z_top would itself shift the bottom value by
    l0/2 / (9 l0) = 5.6 %. The surface row (P = 0 by the Dirichlet condition) is left out of
    the slope fit.
    """
    l0 = 0.03
    case = load_case("hydrostatic-3d", {
        "time.end_time": 0.12, "time.dt": 0.002, "particles.spacing": l0,
        "geometry.bodies.tank.size": [0.3, 0.3, 0.4],
        "geometry.bodies.water.upper": [0.3, 0.3, 0.3]})
    sim = Simulation(case)
    p = sim.particles
    fluid = p.kind == FLUID
    assert fluid.sum() == 1000
    z0 = p.position[fluid, 2].copy()
    xy0 = p.position[fluid, :2].copy()
    height = z0.max() + 0.5 * l0
    mean_p, samples = run_with_time_mean_pressure(sim, 0.04, fluid)
    assert samples == 41
    rows = np.round(z0 / l0).astype(int)
    levels = np.unique(rows)
    profile = np.array([mean_p[rows == r].mean() for r in levels])
    bottom = levels.min() * l0
    assert profile[0] == pytest.approx(RHO * G * (height - bottom), rel=0.05)
    below_surface = levels < levels.max()
    slope = np.polyfit(levels[below_surface] * l0, profile[below_surface], 1)[0]
    assert -slope == pytest.approx(RHO * G, rel=0.05)
    assert np.abs(p.position[fluid, 2] - z0).max() < 0.2 * l0
    assert np.abs(p.position[fluid, :2] - xy0).max() < 0.2 * l0


@pytest.fixture(scope="module")
def dam_break_3d_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("db3d") / "run"
    case = load_case("dam-break-3d", {"time.end_time": 0.1, "output.interval": 0.05,
                                      "output.figure_times": [0.05]})
    sim = Simulation(case, output_dir=out, keep_history=True)
    start = build_particles(case)
    sim.run()
    return sim, out, start


def test_dam_break_3d_runs_and_conserves_the_fluid(dam_break_3d_run):
    sim, _, start = dam_break_3d_run
    p = sim.particles
    n_fluid = np.array([row[2] for row in sim.rows])
    assert np.all(n_fluid == 2000) and len(sim.rows) == 101
    assert sorted(p.ids.tolist()) == list(range(p.n))
    assert np.all(np.isfinite(p.position)) and np.all(np.isfinite(p.velocity))
    assert np.array_equal(p.position[p.kind != FLUID], start.position[start.kind != FLUID])
    fluid = p.position[p.kind == FLUID]
    # The column collapses along +x and falls along -z; the side walls (first layers at y = 0
    # and y = 11 l0) hold it across the span.
    front = np.array([row[3] for row in sim.rows])
    assert front[-1] > front[0] + 3 * 0.025
    assert np.all((fluid[:, 1] > 0.0) & (fluid[:, 1] < 11 * 0.025))
    assert fluid[:, 2].max() < 0.5
    # The flow is mirror-symmetric about the mid-span plane y = 5.5 l0: every mirrored fluid
    # particle has a particle within 1e-3 l0 of it.
    from scipy.spatial import cKDTree

    mirrored = fluid.copy()
    mirrored[:, 1] = 11 * 0.025 - mirrored[:, 1]
    gap, _ = cKDTree(fluid).query(mirrored)
    assert gap.max() < 1e-3 * 0.025


def test_dam_break_3d_front_follows_the_2d_front_early_on(dam_break_3d_run):
    """The column fills the span and the side walls only bound it, so the 3D front follows the
    2D one (the built-in dam-break case, same l0, dt and scheme). Over the first 0.1 s, while
    the front advances by more than 3 l0, the two stay within l0/2: what is left is the
    difference of the 2D and 3D discretisations (other n0, lambda and neighbours), O(l0)."""
    sim, _, _ = dam_break_3d_run
    flat = Simulation(load_case("dam-break", {"time.end_time": 0.1}))
    flat.run()
    front_3d = np.array([row[3] for row in sim.rows])
    front_2d = np.array([row[3] for row in flat.rows])
    assert front_2d[-1] - front_2d[0] > 3 * 0.025
    np.testing.assert_allclose(front_3d, front_2d, atol=0.5 * 0.025)


def test_dam_break_3d_outputs_hold_3d_points(dam_break_3d_run):
    sim, out, _ = dam_break_3d_run
    n = sim.particles.n
    vtus = sorted((out / "frames").glob("*.vtu"))
    assert len(vtus) == 3  # t = 0, 0.05, 0.1
    mesh = meshio.read(vtus[-1])
    assert mesh.points.shape == (n, 3)
    assert np.ptp(mesh.points[:, 1]) > 0.25 and np.ptp(mesh.points[:, 2]) > 0.6
    assert mesh.point_data["velocity"].shape == (n, 3)
    kind = mesh.point_data["kind"]
    np.testing.assert_allclose(mesh.points[kind == FLUID][:, 2].min(), 0.025, atol=0.0125)
    with h5py.File(out / "frames.h5", "r") as f:
        assert f.attrs["dim"] == 3
        assert f["position"].shape == (3, n, 3) and f["velocity"].shape == (3, n, 3)
        np.testing.assert_allclose(f["position"][-1], mesh.points)
    for name in ("pressure_t0.050.png", "pressure_maps.png", "front.png", "diagnostics.png",
                 "instruments.csv", "summary.json"):
        assert (out / name).is_file(), name


def test_cli_lists_and_shows_the_3d_cases():
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "cases"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    for name in ("dam-break-3d", "hydrostatic-3d", "marin-3d"):
        assert name in result.stdout
    shown = subprocess.run([sys.executable, "-m", "mpsflow.cli", "show", "dam-break-3d"],
                           capture_output=True, text=True)
    assert shown.returncode == 0, shown.stderr
    assert "dim = 3" in shown.stdout and "shape = \"open-tank\"" in shown.stdout
    assert "# n0_number_density = 14.4185" in shown.stdout  # mps-notes 1.2, 3D, re = 2.1 l0


SCHEME_OPTIONS_3D = (
    [{"scheme.preset": p} for p in ("standard", "textbook", "tanaka-masunaga", "khayyer-gotoh",
                                    "truncation-aware", "consistent")]
    + [{"scheme.preset": "textbook", "scheme.surface_detection": s}
       for s in ("neighbour-count", "combined", "centroid")]
    + [{"scheme.preset": "textbook", "scheme.gradient": g}
       for g in ("standard", "symmetric", "corrected")]
    + [{"scheme.preset": "textbook", "scheme.laplacian": "higher-order"},
       {"scheme.preset": "tanaka-masunaga", "scheme.divergence": "corrected"},
       {"scheme.preset": "textbook", "scheme.wall_pressure": "extrapolated"}]
    + [{"scheme.preset": "textbook", "solver.method": m} for m in ("cg-jacobi", "direct")])


@pytest.mark.parametrize("options", SCHEME_OPTIONS_3D, ids=lambda o: "-".join(map(str, o.values())))
def test_every_scheme_option_runs_in_3d_and_holds_the_hydrostatic_bottom_pressure(options):
    """Each preset, surface detector, gradient model and solver in a 3D tank at rest (10 x 10
    x 10 fluid sites, 50 steps): fields stay finite, no particle is lost, and the raw pressure
    of the bottom layer after the 50th step is rho g (H - z_b) within 15 % (one snapshot of the
    standard MPS pressure, whose step-to-step noise is about 10 % at this depth in 2D; the
    time-averaged 3D test above holds 5 %). The printed CMPS gradient (`cmps`) is left out: it
    gives no gradient for a linear pressure (tests/test_consistent_operators.py), so no tank
    holds at rest with it, in 2D or 3D; the corrected-difference gradient is left out as it has
    no P-hat repulsion and is unstable in a tank at rest in 2D already (issue 13 notes)."""
    l0 = 0.05
    case = load_case("hydrostatic-3d", {"particles.spacing": l0, "time.end_time": 0.05,
                                        "output.figures": False, **options})
    sim = Simulation(case)
    p = sim.particles
    fluid = p.kind == FLUID
    z0 = p.position[fluid, 2].copy()
    height = z0.max() + 0.5 * l0
    sim.run()
    assert p.position.shape[1] == 3 and sim.step_index == 50
    assert np.isfinite(p.position).all() and np.isfinite(p.pressure_raw).all()
    assert np.count_nonzero(p.kind == FLUID) == 1000
    bottom = z0 < z0.min() + 1e-9
    expected = RHO * G * (height - z0.min())
    assert p.pressure_raw[fluid][bottom].mean() == pytest.approx(expected, rel=0.15)


def test_consistent_3d_steps_are_bit_identical_on_one_and_two_threads(monkeypatch):
    """The fluid-only kernels deal their particles to teams (operators.TEAMS) on several
    threads and take them in order on one; the 3D dam break lists its fluid first, in the
    first third of the particles. Every particle is computed the same way either way, so
    positions, velocities and raw pressures after a few steps of the consistent preset (the
    corrected operators, the filter and the shifting) must agree to the bit."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core: no second thread to compare with")
    results = []
    for threads in (1, 2):
        monkeypatch.setenv("MPSFLOW_THREADS", str(threads))
        case = load_case("dam-break-3d", {"particles.spacing": 0.025, "time.end_time": 0.006,
                                          "output.figures": False}, preset="consistent")
        sim = Simulation(case)
        assert sim.threads == threads
        fluid = sim.particles.kind == FLUID
        assert np.flatnonzero(fluid).max() < 0.5 * sim.particles.n  # the fluid comes first
        sim.run()
        order = np.argsort(sim.particles.ids)
        results.append([getattr(sim.particles, name)[order].copy()
                        for name in ("position", "velocity", "pressure_raw")])
    for one, two in zip(*results):
        np.testing.assert_array_equal(one, two)
