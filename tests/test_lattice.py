"""Unit tests for mpsflow.lattice: n0, lambda, N0 and flat-surface layer ratios.

All reference numbers are copied from mps-notes.md (computed lattice sums); the file in
/work/shared is not read at test time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpsflow.lattice import (
    LatticeSums,
    lattice_sums,
    required_boundary_layers,
    surface_layer_ratio,
    weight,
)

# mps-notes.md section 1.2 (computed lattice sums): (dim, re/l0) -> (n0, lambda/l0^2, N0)
BULK_TABLE = {
    (2, 2.1): (6.539697, 1.388351, 12),
    (2, 3.1): (18.976417, 2.448472, 28),
    (2, 4.1): (37.699453, 3.843746, 48),
    (3, 2.1): (14.418575, 1.701738, 32),
    (3, 3.1): (54.321209, 3.243422, 122),
    (3, 4.1): (133.491354, 5.409332, 256),
}

# mps-notes.md section 4.2 (computed lattice sums): n/n0 of the row k below a flat free
# surface (k = 0 top row), 4 decimals.
DENSITY_RATIO = {
    (2, 2.1): (0.6758, 0.9924, 1.0000, 1.0000),
    (2, 3.1): (0.6414, 0.9184, 0.9982, 1.0000),
    (2, 4.1): (0.6205, 0.8634, 0.9666, 0.9993),
    (3, 2.1): (0.7268, 0.9965, 1.0000, 1.0000),
    (3, 3.1): (0.6747, 0.9293, 0.9994, 1.0000),
    (3, 4.1): (0.6412, 0.8674, 0.9713, 0.9998),
}

# mps-notes.md section 4.2 (computed lattice sums): neighbour-count ratios N/N0, 3 decimals,
# for the entries the table gives (the 2.1 l0 rows list none at k = 3).
COUNT_RATIO = {
    (2, 2.1): (0.667, 0.917, 1.000),
    (2, 3.1): (0.607, 0.786, 0.964, 1.000),
    (2, 4.1): (0.583, 0.729, 0.875, 0.979),
    (3, 2.1): (0.688, 0.969, 1.000),
    (3, 3.1): (0.615, 0.820, 0.992, 1.000),
    (3, 4.1): (0.594, 0.770, 0.914, 0.996),
}

DENSITY_CASES = [(dim, re, k, v) for (dim, re), row in DENSITY_RATIO.items()
                 for k, v in enumerate(row)]
COUNT_CASES = [(dim, re, k, v) for (dim, re), row in COUNT_RATIO.items()
               for k, v in enumerate(row)]


@pytest.mark.parametrize("dim,re", sorted(BULK_TABLE))
def test_lattice_sums_match_reference_table(dim, re):
    n0, lam, count = BULK_TABLE[(dim, re)]
    sums = lattice_sums(re, dim)
    assert isinstance(sums, LatticeSums)
    assert sums.n0 == pytest.approx(n0, rel=1e-6)
    assert sums.lam == pytest.approx(lam, rel=1e-6)
    assert sums.count == count


@pytest.mark.parametrize("dim,re", sorted(BULK_TABLE))
def test_lattice_sums_agree_with_brute_force(dim, re):
    """Independent sum over a wide lattice (reach 6 > re), centre excluded."""
    axis = np.arange(-6, 7)
    offsets = np.stack(np.meshgrid(*[axis] * dim, indexing="ij"), axis=-1).reshape(-1, dim)
    dist = np.linalg.norm(offsets, axis=1)
    inside = (dist > 0) & (dist < re)
    w = re / dist[inside] - 1.0
    sums = lattice_sums(re, dim)
    assert sums.n0 == pytest.approx(w.sum(), rel=1e-12)
    assert sums.lam == pytest.approx((dist[inside] ** 2 * w).sum() / w.sum(), rel=1e-12)
    assert sums.count == int(inside.sum())


def test_discrete_lambda_differs_from_continuous():
    # mps-notes.md section 1.2: the continuous value re^2/6 = 0.735 l0^2 at 2.1 l0 in 2D is far
    # from the lattice value 1.388 l0^2; the routine must return the lattice one.
    lam = lattice_sums(2.1, 2).lam
    assert lam == pytest.approx(1.388351, rel=1e-6)
    assert abs(lam - 2.1 ** 2 / 6.0) > 0.5


def test_lattice_sums_rejects_bad_dimension():
    with pytest.raises(ValueError):
        lattice_sums(2.1, 1)
    with pytest.raises(ValueError):
        lattice_sums(2.1, 4)


@pytest.mark.parametrize("dim,re,k,expected", DENSITY_CASES)
def test_surface_layer_density_ratio(dim, re, k, expected):
    ratio_n, _ = surface_layer_ratio(re, dim, k)
    assert ratio_n == pytest.approx(expected, abs=5e-5)


@pytest.mark.parametrize("dim,re,k,expected", COUNT_CASES)
def test_surface_layer_count_ratio(dim, re, k, expected):
    _, ratio_count = surface_layer_ratio(re, dim, k)
    assert ratio_count == pytest.approx(expected, abs=5e-4)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_surface_layer_ratio_is_one_at_depth(dim, re):
    # mps-notes.md section 4.2: k >= 4 has full support for every re < 5 l0 in the table;
    # more generally any k > re is full.
    for k in (4, 5, 8):
        ratio_n, ratio_count = surface_layer_ratio(re, dim, k)
        assert ratio_n == pytest.approx(1.0, abs=1e-12)
        assert ratio_count == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_surface_layer_ratio_increases_with_depth(dim, re):
    # removing the free surface further away only adds neighbours: strictly increasing
    # until full support is reached, then exactly 1
    ratios = [surface_layer_ratio(re, dim, k)[0] for k in range(6)]
    for a, b in zip(ratios[:-1], ratios[1:]):
        assert b > a or a == pytest.approx(1.0, abs=1e-12), ratios
    assert ratios[0] < 0.8
    assert max(ratios) == pytest.approx(1.0, abs=1e-12)


def test_surface_flag_rows_from_layer_ratio():
    # mps-notes.md section 4.2: with beta = 0.97 (2D) the surface rows are k = 0 at 2.1 l0,
    # k = 0..1 at 3.1 l0 and k = 0..2 at 4.1 l0.
    beta = 0.97
    for re, surface_rows in ((2.1, 1), (3.1, 2), (4.1, 3)):
        flagged = [surface_layer_ratio(re, 2, k)[0] < beta for k in range(6)]
        assert flagged == [True] * surface_rows + [False] * (6 - surface_rows), re


@pytest.mark.parametrize("r,layers", [(2.1, 4), (3.1, 5), (4.1, 6)])
def test_required_boundary_layers(r, layers):
    # mps-notes.md section 1.8: total wall + dummy layers >= 2 + floor(re/l0).
    assert required_boundary_layers(r) == layers
    assert required_boundary_layers(r) == 2 + math.floor(r)


@pytest.mark.parametrize("re", [2.1, 3.1, 4.1])
def test_required_layers_give_full_support_to_outer_wall_layer(re):
    # mps-notes.md section 1.8: the outer PPE wall layer has m = layers - 2 layers behind it;
    # its n/n0 is the k = m entry of the flat-surface table and must be 1.
    m = required_boundary_layers(re) - 2
    assert surface_layer_ratio(re, 2, m)[0] == pytest.approx(1.0, abs=1e-12)
    assert surface_layer_ratio(re, 3, m)[0] == pytest.approx(1.0, abs=1e-12)
    # and one layer fewer is not enough
    assert surface_layer_ratio(re, 2, m - 1)[0] < 1.0 - 1e-4


def test_weight_function_values():
    re = 2.1
    r = np.array([0.3, 1.0, 1.5, 2.0, 2.0999, 2.1, 2.5, 10.0])
    expected = np.where(r < re, re / r - 1.0, 0.0)
    w = weight(r, re)
    np.testing.assert_allclose(w, expected, rtol=1e-14, atol=0.0)
    assert w[r >= re].tolist() == [0.0, 0.0, 0.0]
    assert np.all(w[r < re] > 0.0)
    assert weight(1.0, 3.1) == pytest.approx(2.1, rel=1e-14)
    # at r = re exactly the weight is zero, not negative
    assert float(weight(3.1, 3.1)) == 0.0
    assert float(weight(5.0, 3.1)) == 0.0
