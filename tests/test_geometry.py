"""Initial particle lattices of the built-in cases."""

import numpy as np
import pytest

from mpsflow.config import load_case
from mpsflow.geometry import build_particles
from mpsflow.operators import number_density
from mpsflow.neighbors import build_neighbor_list
from mpsflow.particles import DUMMY, FLUID, WALL


def test_dam_break_counts_match_the_textbook_geometry():
    # mps-notes section 1.11: 200 fluid, 192 wall and 192 dummy particles at l0 = 0.025.
    p = build_particles(load_case("dam-break"))
    assert (p.count(FLUID), p.count(WALL), p.count(DUMMY)) == (200, 192, 192)
    fluid = p.position[p.kind == FLUID]
    assert fluid[:, 0].min() == pytest.approx(0.025) and fluid[:, 0].max() == pytest.approx(0.25)
    assert fluid[:, 1].min() == pytest.approx(0.025) and fluid[:, 1].max() == pytest.approx(0.5)


def test_fluid_count_scales_with_resolution():
    p = build_particles(load_case("dam-break", {"particles.spacing": 0.0125}))
    assert p.count(FLUID) == 20 * 40


@pytest.mark.parametrize("re, layers", [(2.1, 4), (3.1, 5), (4.1, 6)])
def test_layer_count_follows_the_largest_radius(re, layers):
    case = load_case("dam-break", {"radii.number_density": re, "radii.gradient": re,
                                   "radii.laplacian": re})
    p = build_particles(case)
    assert case.derived().boundary_layers == layers
    bottom = p.position[p.kind != FLUID][:, 1]
    assert bottom.min() == pytest.approx(-(layers - 1) * 0.025)


@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_no_wall_particle_below_the_fluid_is_truncated(re):
    """With 2 + floor(re/l0) layers every PPE wall particle under the fluid has full support."""
    case = load_case("hydrostatic", {"radii.number_density": re, "radii.gradient": re,
                                     "radii.laplacian": re})
    p = build_particles(case)
    d = case.derived()
    nl = build_neighbor_list(p.position, d.largest_radius * 1.01)
    n = np.empty(p.n)
    number_density(p.position, nl.indptr, nl.indices, d.re_number_density, n)
    x, y = p.position[:, 0], p.position[:, 1]
    inner_bottom = (p.kind == WALL) & (x > 0.1) & (x < 0.4) & (y < 0.01)
    assert inner_bottom.sum() > 0
    assert np.allclose(n[inner_bottom] / d.n0_number_density, 1.0, atol=1e-12)


def test_particles_are_distinct():
    p = build_particles(load_case("dam-break"))
    keys = np.round(p.position / 0.025).astype(int)
    assert len({tuple(k) for k in keys}) == p.n
