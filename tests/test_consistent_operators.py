"""The operators of issue 13 on hand-built particle sets: the higher-order Laplacian (HL), the
CMPS readings, the corrected gradient and divergence, the walls' extrapolated pressure, the
velocity filter and particle shifting. Each test states the exact property the operator is
built to have, on a lattice, on a disordered cloud, or where the kernel is cut."""

from __future__ import annotations

import numpy as np
import pytest

from mpsflow import operators as ops
from mpsflow.lattice import higher_order_laplacian_sum, lattice_sums
from mpsflow.neighbors import build_neighbor_list
from mpsflow.particles import FLUID, WALL
from mpsflow.pressure.assembly import assemble_ppe
from mpsflow.pressure.gradients import GRADIENTS

L0 = 0.01
RE = 2.1 * L0


def _block(nx, ny, l0=L0, jitter=0.0, seed=0):
    x, y = np.meshgrid(np.arange(nx) * l0, np.arange(ny) * l0, indexing="ij")
    pos = np.c_[x.ravel(), y.ravel()]
    if jitter:
        pos = pos + jitter * l0 * np.random.default_rng(seed).uniform(-1, 1, pos.shape)
    return np.ascontiguousarray(pos)


def _cube(n, l0=L0):
    g = np.arange(n) * l0
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return np.ascontiguousarray(np.c_[x.ravel(), y.ravel(), z.ravel()])


def _nl(pos, radius=RE):
    return build_neighbor_list(pos, radius)


class _NL:  # what GRADIENTS take: an object with indptr and indices
    def __init__(self, nl):
        self.indptr, self.indices = nl.indptr, nl.indices


def _gradient(name, pos, pressure, kind, re=RE):
    n0 = lattice_sums(re / L0, pos.shape[1]).n0
    out = np.zeros_like(pos)
    GRADIENTS[name](pos, pressure, kind, _NL(_nl(pos, re)), re, n0, np.zeros(pos.shape[0]),
                    out)
    return out


# ------------------------------------------------------------------ HL
@pytest.mark.parametrize("dim", [2, 3])
def test_higher_order_laplacian_has_the_coefficient_of_khayyer_and_gotoh(dim):
    """HL's pair coefficient is (5 - d) re / (n0 r^3): 3 re/r^3 in 2D (Khayyer & Gotoh 2010),
    2 re/r^3 in 3D (2012); a fully supported row's diagonal is the sum of its off-diagonals."""
    pos = _block(9, 9) if dim == 2 else _cube(7)
    centre = int(np.argmin(np.linalg.norm(pos - pos.mean(axis=0), axis=1)))
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    # the outer layer is the Dirichlet surface (else the unconnected rows' diagonal doubles)
    span = pos.max(axis=0)
    surface = np.any((pos < 0.5 * L0) | (pos > span - 0.5 * L0), axis=1).astype(np.int8)
    nl = _nl(pos)
    s = lattice_sums(2.1, dim)
    system = assemble_ppe(pos, kind, surface, nl.indptr, nl.indices, RE, s.n0, s.lam * L0 ** 2,
                          1000.0, 0.0, 1e-3, laplacian="higher-order", spacing=L0)
    A = system.matrix
    row = A.getrow(centre).toarray().ravel()
    r = np.linalg.norm(pos - pos[centre], axis=1)
    inside = (r > 0) & (r < RE)
    expected = (5 - dim) * RE / (s.n0 * r[inside] ** 3)
    np.testing.assert_allclose(-row[inside], expected, rtol=1e-12)
    assert row[centre] == pytest.approx(expected.sum(), rel=1e-12)
    # ... which is the diagonal given to Dirichlet rows, from the lattice sum
    full = (5 - dim) / s.n0 * higher_order_laplacian_sum(2.1, dim) / L0 ** 2
    assert row[centre] == pytest.approx(full, rel=1e-12)
    assert np.count_nonzero(row) == inside.sum() + 1


def test_higher_order_laplacian_overestimates_a_quadratic_on_the_lattice():
    """HL is not calibrated by lambda: on the 2D lattice at 2.1 l0 it reads the Laplacian of
    |r|^2 (exactly 4) as 8.505 (mps-notes 3.6); the standard model reads 4 exactly."""
    s = lattice_sums(2.1, 2)
    from mpsflow.lattice import _lattice_offsets

    o = _lattice_offsets(2.1, 2)
    r = np.linalg.norm(o, axis=1)
    r = r[(r > 0) & (r < 2.1)]
    hl = 3.0 * (2.1 * r ** 2 / r ** 3).sum() / s.n0
    standard = 4.0 / (s.lam * s.n0) * (r ** 2 * (2.1 / r - 1.0)).sum()
    assert hl == pytest.approx(8.505, abs=1e-3)
    assert standard == pytest.approx(4.0, rel=1e-12)


# ------------------------------------------------------------------ gradients
def _linear_pressure(pos, g=(300.0, -9810.0), p0=5000.0):
    return p0 + pos @ np.asarray(g[: pos.shape[1]])


def _corrected(pos, re=RE):
    """Particles whose moment matrix the corrected operators invert: det above a tenth of a
    full lattice's (I/d); elsewhere they keep the standard factor d, by design."""
    d = pos.shape[1]
    n0 = lattice_sums(re / L0, d).n0
    nl = _nl(pos, re)
    keep = np.zeros(pos.shape[0], dtype=bool)
    for i in range(pos.shape[0]):
        js = nl.indices[nl.indptr[i]:nl.indptr[i + 1]]
        r = pos[js] - pos[i]
        dist = np.linalg.norm(r, axis=1)
        ok = (dist > 0) & (dist < re)
        w = re / dist[ok] - 1.0
        m = (w[:, None, None] * r[ok, :, None] * r[ok, None, :]
             / dist[ok, None, None] ** 2).sum(axis=0) / n0
        keep[i] = abs(np.linalg.det(m)) > 0.1 / d ** d
    return keep


def test_literal_cmps_gives_no_gradient_for_a_linear_pressure():
    """The defect that keeps `cmps` out of every preset: on a lattice P_i - P-hat_i is the
    same for every inner particle, so the pair sums cancel and a hydrostatic pressure holds
    no weight; the P-hat and symmetric gradients read it exactly there."""
    pos = _block(13, 13)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    p = 5000.0 + pos @ np.array([0.0, -9810.0])
    # inner: the particle and every neighbour's own neighbourhood are full lattices
    inner = np.all((pos > 4.5 * L0) & (pos < 7.5 * L0), axis=1)
    literal = _gradient("cmps", pos, p, kind)
    assert np.abs(literal[inner]).max() < 1e-6 * 9810.0
    for name in ("minimum-pressure", "symmetric", "corrected"):
        np.testing.assert_allclose(_gradient(name, pos, p, kind)[inner], [[0.0, -9810.0]] * 
                                   int(inner.sum()), rtol=0, atol=1e-8 * 9810.0)


def test_symmetric_gradient_conserves_momentum_for_any_pressure():
    """P_i + P_j: every pair term is equal and opposite, so sum_i grad P_i = 0 to round-off on
    a disordered cloud with a random pressure and no walls; the P-hat form does not."""
    pos = _block(12, 9, jitter=0.3, seed=3)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    p = np.random.default_rng(4).uniform(0.0, 1e4, pos.shape[0])
    total = _gradient("symmetric", pos, p, kind).sum(axis=0)
    scale = np.abs(_gradient("symmetric", pos, p, kind)).sum()
    assert np.abs(total).max() < 1e-13 * scale
    assert np.abs(_gradient("minimum-pressure", pos, p, kind).sum(axis=0)).max() > 1e-3 * scale


def test_corrected_difference_gradient_is_exact_for_a_linear_pressure_everywhere():
    """First-order consistency: with C_i and P_j - P_i the gradient of a linear pressure is
    exact on a disordered cloud, edges and corners included (cut kernels)."""
    pos = _block(10, 8, jitter=0.25, seed=1)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    p = _linear_pressure(pos)
    g = _gradient("corrected-difference", pos, p, kind)
    keep = _corrected(pos)
    assert keep.mean() > 0.9  # edges included; only sparse corners fall back
    np.testing.assert_allclose(g[keep], np.tile([300.0, -9810.0], (int(keep.sum()), 1)),
                               atol=1e-7)
    # the P-hat form adds (P_i - P-hat_i) C sum r w / r^2: zero on the inner lattice only
    lattice = _block(10, 8)
    gc = _gradient("corrected", lattice, _linear_pressure(lattice), kind)
    edge = lattice[:, 1] > 6.5 * L0
    assert np.median(np.abs(gc[edge, 1] + 9810.0)) > 100.0


# ------------------------------------------------------------------ divergence
@pytest.mark.parametrize("dim", [2, 3])
def test_corrected_divergence_is_exact_for_linear_velocity_fields(dim):
    """tr(B C): exact for any linear field, on a disordered cloud and where the kernel is cut;
    on the full lattice it equals the standard MPS divergence."""
    pos = _block(9, 8, jitter=0.2, seed=2) if dim == 2 else _cube(5)
    rng = np.random.default_rng(5)
    G = rng.normal(size=(dim, dim))
    vel = np.ascontiguousarray(pos @ G.T + rng.normal(size=dim))
    nl = _nl(pos)
    n0 = lattice_sums(2.1, dim).n0
    div = np.zeros(pos.shape[0])
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    ops.corrected_velocity_divergence(pos, vel, kind, nl.indptr, nl.indices, RE, n0, div)
    keep = _corrected(pos)
    assert keep.mean() > 0.85
    np.testing.assert_allclose(div[keep], np.trace(G), atol=1e-9)
    if dim == 3:
        standard = np.zeros(pos.shape[0])
        ops.velocity_divergence(pos, vel, nl.indptr, nl.indices, RE, n0, standard)
        centre = int(np.argmin(np.linalg.norm(pos - pos.mean(axis=0), axis=1)))
        assert standard[centre] == pytest.approx(div[centre], rel=1e-10)


# ------------------------------------------------------------------ walls
def test_extrapolated_wall_pressure_is_hydrostatic_and_never_negative():
    """A wall particle sees the fluid's pressure extended by rho (g - a_w).(r_w - r_f): exact
    for a hydrostatic fluid below the water line, clamped at the floor above it."""
    rho, g = 1000.0, 9.81
    pos = _block(8, 14)
    kind = np.where(pos[:, 0] < 1.5 * L0, WALL, FLUID).astype(np.int8)  # two wall columns
    water = pos[:, 1] < 9.5 * L0
    H = 9.5 * L0
    p = np.where(kind == FLUID, rho * g * (H - pos[:, 1]), 0.0)
    keep = (kind == WALL) | water
    pos, kind, p = np.ascontiguousarray(pos[keep]), kind[keep], p[keep]
    nl = _nl(pos)
    head = np.tile([0.0, -rho * g], (pos.shape[0], 1))
    out = np.zeros(pos.shape[0])
    ops.extrapolated_wall_pressure(pos, p, kind, nl.indptr, nl.indices, RE, head, 0.0, out)
    wall = kind == WALL
    below = wall & (pos[:, 1] < 8.0 * L0)
    np.testing.assert_allclose(out[below], rho * g * (H - pos[below, 1]), rtol=1e-12)
    assert (out[wall] >= 0.0).all() and (out[wall & (pos[:, 1] > H)] == 0.0).any()
    np.testing.assert_array_equal(out[~wall], p[~wall])
    # an accelerating wall: head = rho (g - a) changes the extension accordingly
    head2 = np.tile([-rho * 2.0, -rho * g], (pos.shape[0], 1))
    out2 = np.zeros(pos.shape[0])
    ops.extrapolated_wall_pressure(pos, p, kind, nl.indptr, nl.indices, RE, head2, -np.inf,
                                   out2)
    assert (out2[below] > out[below]).all()  # a wall left of the fluid pushed to +x


def _corner(rho=1000.0, g=9.81):
    """Two wall columns left of a hydrostatic fluid whose top row (y = H) is the free surface
    at P = 0; the walls rise above it. Returns pos, kind, the fluid's P, the head, the corner
    particle (first fluid column, top row)."""
    pos = _block(8, 14)
    kind = np.where(pos[:, 0] < 1.5 * L0, WALL, FLUID).astype(np.int8)
    H = 9.0 * L0
    keep = (kind == WALL) | (pos[:, 1] < H + 0.5 * L0)
    pos, kind = np.ascontiguousarray(pos[keep]), kind[keep]
    p = np.where(kind == FLUID, rho * g * (H - pos[:, 1]), 0.0)
    head = np.tile([0.0, -rho * g], (pos.shape[0], 1))
    corner = int(np.flatnonzero((kind == FLUID) & np.isclose(pos[:, 0], 2 * L0)
                                & np.isclose(pos[:, 1], H))[0])
    return pos, kind, p, head, corner


def test_wet_walls_keep_the_corner_of_wall_and_surface_hydrostatic():
    """At the corner of a wall and a hydrostatic free surface the P_j - P_i gradient with the
    corrective matrix must give grad P = (0, -rho g), the weight of the water and nothing
    sideways. With the dry wall particles (above the contact line) held at P = 0
    (`wall_pressure = "extrapolated"` under clamping) the field it sees bends there and the
    gradient pushes the corner particle off the wall; with them left out
    (`"extrapolated-wet"`) it is exact."""
    from mpsflow.pressure.gradients import dry_walls_left_out

    rho, g = 1000.0, 9.81
    pos, kind, p, head, corner = _corner(rho, g)
    nl = _nl(pos)
    n0 = lattice_sums(2.1, 2).n0
    results = {}
    for name, floor in (("extrapolated", 0.0), ("extrapolated-wet", -np.inf)):
        felt = np.zeros(pos.shape[0])
        ops.extrapolated_wall_pressure(pos, p, kind, nl.indptr, nl.indices, RE, head, floor,
                                       felt)
        seen = kind if name == "extrapolated" else dry_walls_left_out(kind, felt,
                                                                       np.empty_like(kind))
        grad = np.zeros_like(pos)
        GRADIENTS["corrected-difference"](pos, felt, seen, _NL(nl), RE, n0, None, grad)
        results[name] = grad[corner]
    dry = dry_walls_left_out(kind, felt, np.empty_like(kind)) != kind
    assert dry.any() and (pos[dry, 1] > 9.0 * L0).all()  # only walls above the surface
    np.testing.assert_allclose(results["extrapolated-wet"], [0.0, -rho * g], atol=1e-9 * rho * g)
    # held at 0, the dry walls read higher than the linear field: -grad P points off the wall
    assert -results["extrapolated"][0] > 0.05 * rho * g, results


def test_wet_walls_keep_the_water_at_a_wall_at_rest(tmp_path):
    """A 0.4 m tank at rest (l0 = 0.02 m, the consistent preset), 3 s: the gauge in the column
    next to the wall must read what the gauge mid-tank reads. With the dry walls held at 0 the
    corner particle drifts off the wall and down and the wall column reads l0/2 low by 2-3 s
    (docs/sloshing.md, "The water at the wall sinks"); with them left out it stays level."""
    from mpsflow.config import load_case
    from mpsflow.simulation import Simulation

    case_file = tmp_path / "corner.toml"
    case_file.write_text("""name = "corner"
[geometry.bodies.tank]
role = "wall"
shape = "open-tank"
size = [0.4, 0.5]
[geometry.bodies.water]
role = "fluid"
shape = "box"
lower = [0.0, 0.0]
upper = [0.4, 0.3]
[particles]
spacing = 0.02
[radii]
number_density = 2.1
gradient = 2.1
laplacian = 2.1
[time]
dt = 0.001
end_time = 3.0
[scheme]
preset = "consistent"
[output]
interval = 0.05
vtu = false
figures = false
hdf5 = false
[[instruments.height_gauges]]
name = "wall"
x = 0.02
[[instruments.height_gauges]]
name = "mid"
x = 0.2
""")
    offset = {}
    for mode in ("extrapolated", "extrapolated-wet"):
        out = tmp_path / mode
        Simulation(load_case(case_file, {"scheme.wall_pressure": mode}), output_dir=out).run()
        d = np.genfromtxt(out / "instruments.csv", delimiter=",", names=True)
        late = d["time"] >= 2.0
        offset[mode] = float(np.mean(d["wall"][late] - d["mid"][late]))
    l0 = 0.02
    assert abs(offset["extrapolated-wet"]) < 0.05 * l0, offset
    assert offset["extrapolated"] < -0.25 * l0, offset  # the defect the wet walls remove


# ------------------------------------------------------------------ filter and shifting
def _velocity_setup(jitter=0.2, seed=6):
    pos = _block(14, 10, jitter=jitter, seed=seed)
    kind = np.zeros(pos.shape[0], dtype=np.int8)
    G = np.array([[-0.4, 0.9], [0.3, 0.4]])
    vel = np.ascontiguousarray(pos @ G.T + np.array([0.5, -1.0]))
    return pos, kind, G, vel


def test_velocity_filter_leaves_linear_fields_and_momentum_alone():
    pos, kind, G, vel = _velocity_setup()
    nl = _nl(pos)
    n0 = lattice_sums(2.1, 2).n0
    grad = np.zeros((pos.shape[0], 2, 2))
    ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices, RE, False, grad)
    np.testing.assert_allclose(grad, np.broadcast_to(G, grad.shape), atol=1e-10)
    out = np.zeros_like(vel)
    ops.filtered_velocity(pos, vel, kind, grad, nl.indptr, nl.indices, RE, n0, 0.5, False, out)
    np.testing.assert_allclose(out, vel, atol=1e-12)
    noisy = vel + 1e-3 * np.random.default_rng(7).normal(size=vel.shape)
    ops.fluid_velocity_gradient(pos, noisy, kind, nl.indptr, nl.indices, RE, False, grad)
    ops.filtered_velocity(pos, noisy, kind, grad, nl.indptr, nl.indices, RE, n0, 0.5, False,
                          out)
    assert np.std(out - vel) < 0.8 * np.std(noisy - vel)  # the particle-scale part damped
    np.testing.assert_allclose(out.sum(axis=0), noisy.sum(axis=0), atol=1e-11)


def test_shifting_is_off_at_rest_and_carries_a_linear_field_exactly():
    pos, kind, G, vel = _velocity_setup()
    nl = _nl(pos)
    n0 = lattice_sums(2.1, 2).n0
    count = np.zeros(pos.shape[0], dtype=np.int32)
    dens = np.zeros(pos.shape[0])
    ops.number_density_and_count(pos, nl.indptr, nl.indices, RE, dens, count)
    grad = np.zeros((pos.shape[0], 2, 2))
    ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices, RE, False, grad)
    full = lattice_sums(2.1, 2).count
    # at rest: no shift
    p0, v0 = pos.copy(), np.zeros_like(vel)
    shift = np.zeros_like(pos)
    ops.shift_particles(p0, v0, kind, count, full, grad * 0, nl.indptr, nl.indices, RE, n0,
                        2.0, 1e-3, shift)
    assert not shift.any() and np.array_equal(p0, pos)
    # moving: the particles move, and each keeps the linear field's value at its new place
    p1, v1 = pos.copy(), vel.copy()
    ops.shift_particles(p1, v1, kind, count, full, grad, nl.indptr, nl.indices, RE, n0, 2.0,
                        1e-3, shift)
    assert np.abs(shift).max() > 1e-6 * L0
    np.testing.assert_allclose(v1, p1 @ G.T + np.array([0.5, -1.0]), atol=1e-12)
    # where the kernel is cut, only the tangential part is kept: a particle on the flat top
    # row of a lattice (its grad n is vertical) does not move vertically
    lat = _block(12, 8)
    nl2 = _nl(lat)
    ops.number_density_and_count(lat, nl2.indptr, nl2.indices, RE, dens[: lat.shape[0]],
                                 count[: lat.shape[0]])
    vel2 = np.ones_like(lat)
    shift2 = np.zeros_like(lat)
    ops.shift_particles(lat.copy(), vel2, kind[: lat.shape[0]], count[: lat.shape[0]], full,
                        np.zeros((lat.shape[0], 2, 2)), nl2.indptr, nl2.indices, RE, n0, 2.0,
                        1e-3, shift2)
    top = (lat[:, 1] > 6.5 * L0) & (lat[:, 0] > 2.5 * L0) & (lat[:, 0] < 8.5 * L0)
    assert np.abs(shift2[top, 1]).max() < 1e-15
    inner = np.all((lat > 2.5 * L0) & (lat < np.array([8.5, 4.5]) * L0), axis=1)
    assert np.abs(shift2[inner]).max() < 1e-15  # a full lattice is already uniform
