"""Case builder: bodies on the lattice, the built-in cases as data, particle files, bad geometry."""

import math
import subprocess
import sys

import numpy as np
import pytest

from legacy_lattices import marin_box_indices, tank_with_fluid, tank_with_fluid_3d
from mpsflow.config import builtin_cases, load_case, validate_case
from mpsflow.errors import CaseError
from mpsflow.geometry import ParticleArrays, build_geometry, build_particles
from mpsflow.meshes import box_triangles, write_stl
from mpsflow.neighbors import build_neighbor_list
from mpsflow.operators import number_density
from mpsflow.particle_io import write_particle_file
from mpsflow.particles import DUMMY, FLUID, WALL


def _same(a, b):
    return (a.n == b.n and np.array_equal(a.position, b.position)
            and np.array_equal(a.kind, b.kind))


def _case(bodies, dim=2, l0=0.025, **sections):
    return validate_case({"dim": dim, "geometry": {"bodies": bodies},
                          "particles": {"spacing": l0}, **sections})


TANK = {"role": "wall", "shape": "open-tank", "size": [1.0, 0.6]}


# ------------------------------------------------------------------ the built-in cases
def test_dam_break_counts_match_the_textbook_geometry():
    # mps-notes section 1.11: 200 fluid, 192 wall and 192 dummy particles at l0 = 0.025.
    p = build_particles(load_case("dam-break"))
    assert (p.count(FLUID), p.count(WALL), p.count(DUMMY)) == (200, 192, 192)
    fluid = p.position[p.kind == FLUID]
    assert fluid[:, 0].min() == pytest.approx(0.025) and fluid[:, 0].max() == pytest.approx(0.25)
    assert fluid[:, 1].min() == pytest.approx(0.025) and fluid[:, 1].max() == pytest.approx(0.5)


LEGACY_2D = {"dam-break": (1.0, 0.6, 0.25, 0.5), "koshizuka-oka": (0.584, 0.4, 0.146, 0.292),
             "marin": (3.22, 1.8, 1.2, 0.6), "hydrostatic": (0.5, 0.6, 0.5, 0.5)}


@pytest.mark.parametrize("name", sorted(LEGACY_2D))
def test_2d_built_in_cases_give_the_former_particles_bit_for_bit(name):
    case = load_case(name)
    tank = case.geometry.bodies["tank"].size
    water = case.geometry.bodies["water"].upper
    assert (tank[0], water[0], water[1]) == (LEGACY_2D[name][0], *LEGACY_2D[name][2:])
    ref = tank_with_fluid(case.particles.spacing, tank[0], tank[1], water[0], water[1],
                          case.derived().boundary_layers)
    assert _same(build_particles(case), ref)


@pytest.mark.parametrize("l0", [0.025, 0.0125, 0.01, 0.0073])
@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_bodies_reproduce_the_former_2d_tank_at_any_spacing_and_radius(l0, re):
    case = load_case("dam-break", {"particles.spacing": l0, "radii.number_density": re,
                                   "radii.gradient": re, "radii.laplacian": re})
    ref = tank_with_fluid(l0, 1.0, 0.6, 0.25, 0.5, case.derived().boundary_layers)
    assert _same(build_particles(case), ref)


@pytest.mark.parametrize("name, l0", [("dam-break-3d", 0.025), ("dam-break-3d", 0.02),
                                      ("hydrostatic-3d", 0.025)])
def test_3d_tanks_give_the_former_particles_bit_for_bit(name, l0):
    case = load_case(name, {"particles.spacing": l0})
    t, w = case.geometry.bodies["tank"].size, case.geometry.bodies["water"].upper
    ref = tank_with_fluid_3d(l0, t[0], t[1], t[2], w[0], w[1], w[2],
                             case.derived().boundary_layers)
    assert _same(build_particles(case), ref)


def test_marin_3d_and_its_stl_twin_give_the_former_particles_bit_for_bit():
    case = load_case("marin-3d")
    l0, layers = case.particles.spacing, case.derived().boundary_layers
    box = marin_box_indices(3.22, 1.0, 0.161, 0.403, 0.161, 0.6635, l0)
    # The column's far faces lie l0/2 beyond the published 1.228 x 1.0 x 0.55 m (docs/3d.md).
    ref = tank_with_fluid_3d(l0, 3.22, 1.0, 1.0, 1.228 + l0 / 2, 1.0 + l0 / 2, 0.55 + l0 / 2,
                             layers, box=box)
    p = build_particles(case)
    assert _same(p, ref)
    assert _same(build_particles(load_case("marin-3d-stl")), p)


@pytest.mark.parametrize("l0", [0.04, 0.02])
def test_the_0_1_marin_format_keeps_the_former_box_at_any_spacing(l0):
    case = validate_case({"dim": 3, "geometry": {"kind": "marin-3d"},
                          "particles": {"spacing": l0}})
    box = marin_box_indices(3.22, 1.0, 0.161, 0.403, 0.161, 0.6635, l0)
    ref = tank_with_fluid_3d(l0, 3.22, 1.0, 1.0, 1.228, 1.0, 0.55,
                             case.derived().boundary_layers, box=box)
    assert _same(build_particles(case), ref)


@pytest.mark.parametrize("name", builtin_cases())
def test_every_built_in_case_is_bodies_and_builds(name):
    case = load_case(name)
    assert case.geometry.bodies
    p = build_particles(case)
    assert p.count(FLUID) > 0 and np.all(np.diff(p.kind) >= 0)  # fluid, walls, dummies
    keys = np.round(p.position / case.particles.spacing).astype(np.int64)
    assert np.unique(keys, axis=0).shape[0] == p.n  # no site twice


@pytest.mark.parametrize("re, layers", [(2.1, 4), (3.1, 5), (4.1, 6)])
def test_layer_count_follows_the_largest_radius(re, layers):
    case = load_case("dam-break", {"radii.number_density": re, "radii.gradient": re,
                                   "radii.laplacian": re})
    p = build_particles(case)
    assert case.derived().boundary_layers == layers
    bottom = p.position[p.kind != FLUID][:, 1]
    assert bottom.min() == pytest.approx(-(layers - 1) * 0.025)


def _densities(p, case):
    d = case.derived()
    nl = build_neighbor_list(p.position, d.largest_radius * 1.01)
    n = np.empty(p.n)
    number_density(p.position, nl.indptr, nl.indices, d.re_number_density, n)
    return n / d.n0_number_density


@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_no_wall_particle_below_the_fluid_is_truncated(re):
    """With 2 + floor(re/l0) layers every PPE wall particle under the fluid has full support."""
    case = load_case("hydrostatic", {"radii.number_density": re, "radii.gradient": re,
                                     "radii.laplacian": re})
    p = build_particles(case)
    x, y = p.position[:, 0], p.position[:, 1]
    inner_bottom = (p.kind == WALL) & (x > 0.1) & (x < 0.4) & (y < 0.01)
    assert inner_bottom.sum() > 0
    np.testing.assert_allclose(_densities(p, case)[inner_bottom], 1.0, atol=1e-12)


# ------------------------------------------------------------------ shapes
def _obstacle_case(shape, dim=2, re=2.1):
    bodies = {"tank": {**TANK, "size": [2.0, 1.0]} if dim == 2 else
              {"role": "wall", "shape": "open-tank", "size": [1.0, 1.0, 1.0]},
              "water": {"role": "fluid", "shape": "box", "lower": [0.0] * dim,
                        "upper": [2.0, 0.8] if dim == 2 else [1.0, 1.0, 0.8]},
              "obstacle": {"role": "wall", **shape}}
    return _case(bodies, dim=dim, l0=0.02 if dim == 2 else 0.04,
                 radii={"number_density": re, "gradient": re, "laplacian": re})


def _layer_of(points, inside_fn, l0, depth):
    """Chessboard depth of lattice points inside a shape: the largest k with the whole
    (2k-1)^d cube of sites around the point inside (reference, by brute force)."""
    dim = points.shape[1]
    out = np.zeros(points.shape[0], dtype=int)
    for k in range(1, depth + 2):
        offsets = np.stack(np.meshgrid(*[np.arange(-(k - 1), k)] * dim, indexing="ij"),
                           axis=-1).reshape(-1, dim) * l0
        ok = np.ones(points.shape[0], dtype=bool)
        for off in offsets:
            ok &= inside_fn(points + off)
        out[ok] = k
    return out


def test_circle_obstacle_is_the_lattice_disc_with_chessboard_layers():
    centre, r, l0 = np.array([1.0, 0.4]), 0.2, 0.02
    case = _obstacle_case({"shape": "circle", "centre": centre.tolist(), "radius": r})
    built = build_geometry(case)
    p = built.particles
    mine = built.body_index("obstacle")
    inside = lambda q: np.sum((q - centre) ** 2, axis=1) <= (r + 1e-6 * l0) ** 2  # noqa: E731
    # Every site of the disc is either an obstacle particle or left out (deeper than the layers).
    ix = np.arange(-20, 21)
    sites = np.stack(np.meshgrid(ix, ix, indexing="ij"), -1).reshape(-1, 2) * l0 + centre
    sites = sites[inside(sites)]
    layer = _layer_of(sites, inside, l0, 4)
    layers = case.derived().boundary_layers
    kept = sites[layer <= layers]
    assert mine.size == kept.shape[0]
    key = lambda q: set(map(tuple, np.round(q / l0).astype(int)))  # noqa: E731
    assert key(p.position[mine]) == key(kept)
    wall = sites[layer <= 2]
    assert key(p.position[mine][p.kind[mine] == WALL]) == key(wall)
    # Fluid surrounds it and none is inside it.
    fluid = p.position[p.kind == FLUID]
    assert not np.any(inside(fluid))
    assert abs(sites.shape[0] - math.pi * r * r / l0 ** 2) < 2 * math.pi * r / l0


def test_polygon_obstacle_and_its_polyline_file_are_the_same_body(tmp_path):
    vertices = [[0.8, 0.0], [1.3, 0.0], [1.05, 0.35]]  # a triangle on the floor
    inline = build_particles(_obstacle_case({"shape": "polygon", "vertices": vertices}))
    path = tmp_path / "ramp.csv"
    path.write_text("x,z\n" + "\n".join(f"{x},{z}" for x, z in vertices) + "\n")
    from_file = build_particles(_obstacle_case({"shape": "polyline", "file": str(path)}))
    assert _same(inline, from_file)
    fluid = inline.position[inline.kind == FLUID]
    x, y = fluid[:, 0], fluid[:, 1]
    # No fluid inside the triangle (its sites belong to the obstacle).
    below = (y < 0.35 * (1 - np.abs(x - 1.05) / 0.25) - 1e-9) & (np.abs(x - 1.05) < 0.25)
    assert not np.any(below)


def test_a_box_standing_on_the_floor_gets_no_layers_on_its_bottom_face():
    """The layer count of an obstacle comes from the nearest site in no wall: its bottom
    sites, next to the floor, are as deep as the faces the fluid reaches make them."""
    l0 = 0.02
    case = _obstacle_case({"shape": "box", "lower": [0.81, 0.01], "upper": [1.19, 0.39]})
    built = build_geometry(case)
    p = built.particles
    mine = built.body_index("obstacle")
    ij = np.round(p.position[mine] / l0).astype(int)
    kinds = p.kind[mine]
    # Sites x = 41..59, y = 1..19; depth below the top and the sides only.
    depth = np.minimum.reduce([ij[:, 0] - 41, 59 - ij[:, 0], 19 - ij[:, 1]])
    layers = case.derived().boundary_layers
    assert np.all(depth < layers)
    assert np.array_equal(kinds == WALL, depth < 2)
    expected = sum(1 for i in range(41, 60) for j in range(1, 20)
                   if min(i - 41, 59 - i, 19 - j) < layers)
    assert mine.size == expected


def test_container_polygon_holds_the_fluid_with_full_support_under_it():
    """A V-shaped tank given as a polygon with side = outside: wall layers outside the shape,
    and the wall particles under the flat part of the bottom have n = n0."""
    l0 = 0.025
    bodies = {"tank": {"role": "wall", "shape": "polygon", "side": "outside",
                       "vertices": [[0.0, 0.2], [0.3, 0.0], [0.7, 0.0], [1.0, 0.2],
                                    [1.0, 0.8], [0.0, 0.8]]},
              "water": {"role": "fluid", "shape": "box", "lower": [0.0, 0.0],
                        "upper": [1.0, 0.5]}}
    case = _case(bodies, l0=l0)
    p = build_particles(case)
    n = _densities(p, case)
    x, y = p.position[:, 0], p.position[:, 1]
    under = (p.kind == WALL) & (x > 0.38) & (x < 0.62) & (y < -0.5 * l0) & (y > -1.5 * l0)
    assert under.sum() > 5
    np.testing.assert_allclose(n[under], 1.0, atol=1e-12)
    fluid = p.position[p.kind == FLUID]
    # Sites on the outline belong to the inside: the fluid's lowest row is the bottom line,
    # the first wall layer one spacing below it.
    assert fluid[:, 1].min() == 0.0 and fluid[:, 1].max() <= 0.5 + 1e-9
    assert p.position[p.kind == WALL][:, 1].max() == pytest.approx(0.85)  # closed: a lid
    # The side walls follow the slope: no fluid below the line y = 0.2 - 0.2 x / 0.3.
    assert np.all(fluid[:, 1] >= 0.2 * (1 - fluid[:, 0] / 0.3) - 1e-9)


def test_sphere_and_cylinder_obstacles_in_3d_match_their_volume():
    l0 = 0.04
    sphere = build_geometry(_obstacle_case({"shape": "sphere", "centre": [0.5, 0.5, 0.4],
                                            "radius": 0.2}, dim=3, re=6.1))
    cyl = build_geometry(_obstacle_case({"shape": "cylinder", "start": [0.5, 0.2, 0.3],
                                         "end": [0.5, 0.8, 0.3], "radius": 0.12}, dim=3,
                                        re=6.1))
    # With 8 layers (re = 6.1) nothing inside is left out: the counts are the lattice volumes.
    for built, volume, area in ((sphere, 4 / 3 * math.pi * 0.2 ** 3, 4 * math.pi * 0.2 ** 2),
                                (cyl, math.pi * 0.12 ** 2 * 0.6,
                                 2 * math.pi * 0.12 * 0.6 + 2 * math.pi * 0.12 ** 2)):
        count = built.body_index("obstacle").size
        assert abs(count - volume / l0 ** 3) < area / l0 ** 2  # one lattice shell


def test_stl_sphere_obstacle_equals_the_analytic_sphere():
    trimesh = pytest.importorskip("trimesh")
    import tempfile
    from pathlib import Path

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.2)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ball.stl"
        write_stl(path, np.asarray(mesh.triangles) + [0.5, 0.5, 0.4])
        stl = build_geometry(_obstacle_case({"shape": "stl", "file": str(path)}, dim=3))
    ball = build_geometry(_obstacle_case({"shape": "sphere", "centre": [0.5, 0.5, 0.4],
                                          "radius": 0.2}, dim=3))
    a, b = (set(map(tuple, np.round(g.particles.position[g.body_index("obstacle")] / 0.04)
                    .astype(int))) for g in (stl, ball))
    # The facets lie inside the sphere by at most r (1 - cos(edge/r)); a few sites differ.
    assert len(a ^ b) <= 0.05 * len(b)


# ------------------------------------------------------------------ files and arrays
def test_a_particle_file_as_the_whole_geometry_gives_the_same_particles(tmp_path):
    ref = build_particles(load_case("dam-break"))
    for suffix in ("csv", "prof", "vtu"):
        path = tmp_path / f"dam.{suffix}"
        write_particle_file(path, ref.position, ref.velocity, ref.kind)
        case = _case({"all": {"shape": "particles", "file": str(path)}})
        p = build_particles(case)
        assert _same(p, ref), suffix


def test_relative_particle_file_paths_resolve_against_the_case_file(tmp_path, monkeypatch):
    ref = build_particles(load_case("dam-break"))
    write_particle_file(tmp_path / "dam.csv", ref.position, ref.velocity, ref.kind)
    (tmp_path / "case.toml").write_text('[geometry.bodies.all]\nshape = "particles"\n'
                                        'file = "dam.csv"\n')
    monkeypatch.chdir("/")
    case = load_case(tmp_path / "case.toml")
    assert case.geometry.bodies["all"].file == str(tmp_path / "dam.csv")
    assert _same(build_particles(case), ref)
    # The resolved case (written into run directories) keeps the absolute path.
    assert str(tmp_path / "dam.csv") in case.to_toml()


def test_array_bodies_from_python_join_the_lattice_bodies():
    case = load_case("dam-break")
    plain = build_particles(case)
    drop = np.array([[0.6, 0.3], [0.625, 0.3]])
    built = build_geometry(case, {"drop": ParticleArrays(drop, role="fluid",
                                                         velocity=[[0.0, -1.0]] * 2)})
    p = built.particles
    assert p.n == plain.n + 2 and p.count(FLUID) == plain.count(FLUID) + 2
    mine = built.body_index("drop")
    np.testing.assert_array_equal(p.position[mine], drop)
    np.testing.assert_array_equal(p.velocity[mine], [[0.0, -1.0]] * 2)


# ------------------------------------------------------------------ initial state
def test_initial_velocity_gravity_vector_and_hydrostatic_pressure():
    case = load_case("hydrostatic", {"geometry.bodies.water.velocity": [0.5, 0.0],
                                     "physics.gravity": [0.0, -9.81],
                                     "physics.initial_pressure": "hydrostatic"})
    p = build_particles(case)
    fluid = p.kind == FLUID
    np.testing.assert_array_equal(p.velocity[fluid], np.broadcast_to([0.5, 0.0], (fluid.sum(), 2)))
    assert np.all(p.velocity[~fluid] == 0.0)
    top = p.position[fluid][:, 1].max()
    expected = 1000.0 * 9.81 * (top - p.position[fluid][:, 1])
    np.testing.assert_allclose(p.pressure[fluid], expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(p.pressure_raw, p.pressure)
    assert np.all(p.pressure[p.kind == DUMMY] == 0.0)
    np.testing.assert_array_equal(case.physics.gravity_vector(2), [0.0, -9.81])
    assert load_case("hydrostatic").physics.gravity_vector(2).tolist() == [0.0, -9.8]


# ------------------------------------------------------------------ bad geometry
BAD = [
    ({"water": {"role": "fluid", "shape": "box", "lower": [0.0, 0.0], "upper": [2.0, 0.5]}},
     "geometry.bodies.water: overlaps the wall body 'tank'"),
    ({"water": {"role": "fluid", "shape": "box", "lower": [1.5, 0.0], "upper": [1.8, 0.5]}},
     "geometry.bodies.water: fluid outside every wall"),
    ({"water": {"role": "fluid", "shape": "box", "lower": [0.101, 0.101], "upper": [0.11, 0.11]}},
     "geometry.bodies.water: no particle at l0 = 0.025"),
    ({"pebble": {"role": "wall", "shape": "circle", "centre": [0.51, 0.31], "radius": 0.001}},
     "geometry.bodies.pebble: no particle at l0 = 0.025"),
]


@pytest.mark.parametrize("change, message", BAD)
def test_bad_geometry_is_one_line_naming_the_body(change, message):
    bodies = {"tank": TANK, "water": {"role": "fluid", "shape": "box", "lower": [0.0, 0.0],
                                      "upper": [0.25, 0.5]}, **change}
    with pytest.raises(CaseError) as info:
        build_particles(_case(bodies))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_file_fluid_on_top_of_a_wall_is_an_error(tmp_path):
    ref = build_particles(load_case("dam-break"))
    path = tmp_path / "extra.csv"
    write_particle_file(path, np.array([[0.0, 0.3]]), None, np.array([FLUID]))
    bodies = {"tank": TANK, "extra": {"shape": "particles", "file": str(path)},
              "water": {"role": "fluid", "shape": "box", "lower": [0.0, 0.0],
                        "upper": [0.25, 0.5]}}
    with pytest.raises(CaseError, match="geometry.bodies.extra: overlapping fluid"):
        build_particles(_case(bodies))
    assert ref.n == 584


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mpsflow.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("body, fragment", [
    ('shape = "stl"\nrole = "wall"\nfile = "open.stl"', "open STL surface"),
    ('shape = "particles"\nfile = "bad.csv"', "unknown"),
    ('shape = "particles"\nfile = "missing.csv"', "missing.csv"),
])
def test_cli_rejects_bad_geometry_files_in_one_line_and_writes_nothing(tmp_path, body,
                                                                      fragment):
    write_stl(tmp_path / "open.stl", box_triangles([0.3, 0.3, 0.0], [0.5, 0.5, 0.2])[:-1])
    (tmp_path / "bad.csv").write_text("x,y,z,type\n0.1,0.1,0.1,lava\n")
    (tmp_path / "case.toml").write_text(
        'dim = 3\n[geometry.bodies.tank]\nshape = "open-tank"\nsize = [1.0, 1.0, 1.0]\n'
        '[geometry.bodies.water]\nrole = "fluid"\nshape = "box"\nlower = [0.0, 0.0, 0.0]\n'
        'upper = [0.2, 0.2, 0.2]\n[geometry.bodies.thing]\n' + body + '\n'
        '[particles]\nspacing = 0.05\n')
    result = _cli("run", tmp_path / "case.toml", "--out", tmp_path / "never")
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and fragment in result.stderr
    assert "geometry.bodies.thing" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


def test_a_frame_of_an_earlier_run_restarts_as_a_new_case(tmp_path):
    """frames.h5 + step (and the VTU frame) of a finished run give its particles at that
    step, velocities included."""
    from mpsflow.simulation import Simulation

    sim = Simulation(load_case("dam-break", {"time.end_time": 0.02, "output.interval": 0.01,
                                             "output.figures": False}),
                     output_dir=tmp_path / "run")
    sim.run()
    order = np.argsort(sim.particles.ids)
    for body in ({"shape": "particles", "file": str(tmp_path / "run" / "frames.h5"),
                  "step": 20},
                 {"shape": "particles",
                  "file": str(tmp_path / "run" / "frames" / "frame_0000020.vtu")}):
        p = build_particles(_case({"all": body}))
        np.testing.assert_array_equal(np.sort(p.kind), np.sort(sim.particles.kind))
        fluid = p.kind == FLUID
        ref = sim.particles.position[order][sim.particles.kind[order] == FLUID]
        np.testing.assert_array_equal(p.position[fluid], ref)
        ref_v = sim.particles.velocity[order][sim.particles.kind[order] == FLUID]
        np.testing.assert_array_equal(p.velocity[fluid], ref_v)
