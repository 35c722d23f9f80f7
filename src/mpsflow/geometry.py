"""Case builder: the initial particles of any case, from its bodies (see :mod:`mpsflow.shapes`).

All lattice bodies share one lattice, sites at integer multiples of l0 (as in the textbook
code mps.c). The classifier works on a dense grid of the sites the bodies can reach:

* **Fluid** fills the sites inside the fluid shapes, minus every wall site and every site inside
  a solid obstacle (obstacles are subtracted).
* **Walls** get ``boundary_layers`` layers (from the largest radius; mps-notes 1.8) on the side
  the body names, counted by the chessboard (Chebyshev) distance on the lattice:
  - a solid obstacle (``side = "inside"``): a site's layer is its distance to the nearest site
    that is in no static wall (so a box standing on the floor gets no layers on its bottom face);
  - a container (``side = "outside"``): the distance to the shape's inside;
  - the open mps.c tank: the distance to its interior, with its top ``wall_layers`` rows WALL.
  Layers 1 .. ``wall_layers`` are WALL (solved in the PPE), the rest up to ``boundary_layers``
  DUMMY (number density only); deeper sites are left out (out of every fluid kernel).
  A moving wall is classified on its own: its layers do not depend on the walls it passes.
* **Particle files** and arrays from Python are taken as they are.

Particles are ordered fluid, walls, dummies, each by lattice index (x, then y, then z), then the
particles of files and arrays. Positions are ``index * l0`` exactly, so a case built here gives
bit for bit the particles of the former hand-written tank builders (tested); an ensemble member
(``particles.perturbation`` > 0) then moves every fluid particle by a seeded uniform amount.

Bad geometry is a :class:`CaseError` naming the body: no particle at this l0, fluid overlapping
a wall's inner layers, fluid with no wall beneath it (when there is gravity), overlapping file
particles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import CaseConfig
from .errors import CaseError
from .particles import DUMMY, FLUID, WALL, Particles
from .shapes import OpenTank, ParticleFile, body_lattice_range

EMPTY = -1
# Lattice tolerance: a site within 1e-6 l0 of a shape's surface is on it (0.25/0.025 etc.).
LATTICE_TOL = 1e-6
# Points per chunk when a shape is asked about the sites of its box (memory stays flat).
_CHUNK = 1 << 21


@dataclass
class ParticleArrays:
    """A body given from Python as arrays: positions (N, d), and either one ``role`` for all
    particles (fluid or wall) or a ``kind`` array (0 fluid, 1 wall, 2 dummy); optional
    velocities (N, d)."""

    position: np.ndarray
    role: str | None = None
    kind: np.ndarray | None = None
    velocity: np.ndarray | None = None


@dataclass
class BuiltGeometry:
    """The particles of a case, which body each came from, and the moving bodies."""

    particles: Particles
    body_names: list[str]
    moving: dict[str, np.ndarray] = field(default_factory=dict)  # name -> particle indices

    def body_index(self, name: str) -> np.ndarray:
        if name not in self.body_names:
            raise CaseError(f"no body named {name!r} (bodies: {', '.join(self.body_names)})")
        return np.flatnonzero(self.particles.body == self.body_names.index(name))


class _Grid:
    """Dense lattice grid over the index box lo .. hi (inclusive)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, l0: float):
        self.lo, self.hi, self.l0 = lo, hi, l0
        self.shape = tuple(int(s) for s in hi - lo + 1)
        cells = float(np.prod(np.asarray(self.shape, dtype=float)))
        if cells > 4.0e8:
            raise CaseError(f"particles.spacing = {l0}: the bodies span {cells:.2e} lattice "
                            "sites; above the supported 4e8")

    def slices(self, lo: np.ndarray, hi: np.ndarray) -> tuple[slice, ...]:
        a, b = lo - self.lo, hi - self.lo + 1
        return tuple(slice(int(x), int(y)) for x, y in zip(a, b))

    def clip(self, lo, hi):
        return np.maximum(lo, self.lo), np.minimum(hi, self.hi)


def _mask(body, lo: np.ndarray, hi: np.ndarray, l0: float) -> np.ndarray:
    """Sites of the index box lo..hi inside ``body`` (chunks along the first axis, whole
    columns along the last axis in each chunk)."""
    shape = tuple(int(s) for s in hi - lo + 1)
    out = np.zeros(shape, dtype=bool)
    if min(shape) <= 0:
        return out
    plane = int(np.prod(shape[1:]))
    step = max(1, _CHUNK // max(plane, 1))
    axes = [np.arange(lo[k], hi[k] + 1, dtype=np.float64) * l0 for k in range(len(shape))]
    tol = LATTICE_TOL * l0
    for start in range(0, shape[0], step):
        part = [axes[0][start:start + step]] + axes[1:]
        grids = np.meshgrid(*part, indexing="ij")
        points = np.stack([g.ravel() for g in grids], axis=1)
        out[start:start + step] = body.contains(points, tol).reshape(grids[0].shape)
    return out


def _open_tank_layer(body: OpenTank, l0: float, lo, hi):
    """(layer, height index) of the sites lo..hi: the chessboard distance outside the open
    tank's interior (1..n horizontally, >= 1 vertically; 0 inside) and the site's row
    relative to the tank."""
    n = body.cells(l0)
    o = body.origin_index(l0)
    d = len(n)
    rel = [np.arange(lo[k], hi[k] + 1, dtype=np.int64) - o[k] for k in range(d)]
    ring = np.zeros(tuple(len(r) for r in rel[:-1]), dtype=np.int64)
    for k in range(d - 1):
        r = rel[k]
        dist = np.maximum(np.maximum(1 - r, r - n[k]), 0)
        ring = np.maximum(ring, dist.reshape([-1 if j == k else 1 for j in range(d - 1)]))
    z = rel[-1]
    layer = np.maximum(ring[..., None], np.maximum(1 - z, 0)[(None,) * (d - 1)])
    return layer, z[(None,) * (d - 1)]


def _open_tank_layers(body: OpenTank, grid: _Grid, lo, hi, layers: int, wall_layers: int):
    """(kept, wall) masks and the layer numbers of an open mps.c tank over lo..hi."""
    layer, z = _open_tank_layer(body, grid.l0, lo, hi)
    n = body.cells(grid.l0)
    kept = (layer >= 1) & (layer <= layers) & (z <= n[-1])
    wall = kept & ((layer <= wall_layers) | (z > n[-1] - wall_layers))
    return kept, wall, layer


def _container_layers(body, grid: _Grid, lo, hi, layers: int, wall_layers: int):
    """(kept, wall, solid) masks of a container (layers outside the shape) over lo..hi;
    ``solid`` is every site outside the shape within the shape's own box: fluid there is
    outside the container (below a sloping bottom, say) and is taken out."""
    inside = _mask(body, lo, hi, grid.l0)
    if not inside.any():
        return inside, inside, inside
    from scipy import ndimage  # here: its import is 0.3 s of a short run's start-up

    dist = ndimage.distance_transform_cdt(~inside, metric="chessboard")
    kept = (dist >= 1) & (dist <= layers)
    solid = ~inside
    margin = layers + 1  # body_lattice_range widened the shape's box by this much
    frame = np.zeros_like(solid)
    frame[tuple(slice(margin, n - margin) for n in solid.shape)] = True
    return kept, kept & (dist <= wall_layers), solid & (frame | kept)


def _describe(name: str) -> str:
    return f"geometry.bodies.{name}"


class _LatticeClassifier:
    """Fluid, WALL and DUMMY sites of the lattice bodies, on one dense grid (module docstring).

    The steps, in order: :meth:`add_fluid` for every fluid body, :meth:`add_container` for
    every open tank and container, :meth:`add_obstacles` for the solid obstacles (their layers
    need every fixed wall placed first), then :meth:`particles`.
    """

    def __init__(self, case: CaseConfig, lattice: dict, names: list[str]):
        derived = case.derived()
        self.case, self.lattice, self.names = case, lattice, names
        self.dim, self.l0 = case.dim, case.particles.spacing
        self.layers, self.wall_layers = derived.boundary_layers, derived.wall_layers
        tol = LATTICE_TOL * self.l0
        self.ranges = {}
        for name, body in lattice.items():
            try:  # reads the body's file, if it has one
                self.ranges[name] = body_lattice_range(body, self.dim, self.l0, self.layers, tol)
            except CaseError as err:
                raise CaseError(f"{_describe(name)}: {err}") from None
        pad = self.layers + 1
        lo = np.min([r[0] for r in self.ranges.values()], axis=0) - pad
        hi = np.max([r[1] for r in self.ranges.values()], axis=0) + pad
        self.grid = grid = _Grid(lo, hi, self.l0)
        self.kind = np.full(grid.shape, EMPTY, dtype=np.int8)
        self.owner = np.full(grid.shape, -1, dtype=np.int16)  # body of each site
        self.fluid = np.full(grid.shape, -1, dtype=np.int16)  # fluid body of each site
        self.solid = np.zeros(grid.shape, dtype=bool)  # fixed walls and obstacle interiors
        self.blocked = np.zeros(grid.shape, dtype=bool)  # no fluid here
        self.moving = np.zeros(len(names) + 1, dtype=bool)  # by body index (-1: none)
        for name, body in lattice.items():
            self.moving[names.index(name)] = body.motion is not None

    def _box(self, name):
        a, b = self.grid.clip(*self.ranges[name])
        return a, b, self.grid.slices(a, b)

    def add_fluid(self, name: str, body) -> None:
        a, b, sl = self._box(name)
        if np.any(a > b):
            raise CaseError(f"{_describe(name)}: no particle at l0 = {self.l0}")
        view = self.fluid[sl]
        view[_mask(body, a, b, self.l0) & (view < 0)] = self.names.index(name)

    def _place(self, name: str, sl, kept: np.ndarray, wall: np.ndarray) -> None:
        """Give the sites ``kept`` to the body (WALL where ``wall``, else DUMMY). A fixed wall
        takes empty sites and turns another fixed wall's DUMMY into WALL; a moving wall owns
        its sites."""
        index = self.names.index(name)
        k = np.where(wall, WALL, DUMMY).astype(np.int8)
        view_kind, view_owner = self.kind[sl], self.owner[sl]
        if self.moving[index]:
            take = kept
        else:
            take = kept & ((view_kind == EMPTY)
                           | ((k < view_kind) & ~self.moving[view_owner]))
            self.solid[sl] |= kept
        view_kind[take] = k[take]
        view_owner[take] = index
        self.blocked[sl] |= kept

    def add_container(self, name: str, body) -> None:
        """An open tank, or a shape with ``side = "outside"``: layers outside its inside."""
        a, b, sl = self._box(name)
        if isinstance(body, OpenTank):
            try:
                kept, wall, layer = _open_tank_layers(body, self.grid, a, b, self.layers,
                                                      self.wall_layers)
            except ValueError as err:
                raise CaseError(f"{_describe(name)}.{err}") from None
            # Fluid reaching past an open tank's first layer is a size mistake (a column
            # wider or deeper than the tank), not a subtraction; other walls are subtracted.
            bad = kept & (layer > 1) & (self.fluid[sl] >= 0)
            if bad.any():
                other = self.names[int(self.fluid[sl][bad][0])]
                raise CaseError(f"{_describe(other)}: overlaps the wall body {name!r} "
                                f"({int(bad.sum())} fluid sites inside its wall layers)")
        else:
            kept, wall, outside = _container_layers(body, self.grid, a, b, self.layers,
                                                    self.wall_layers)
            self.blocked[sl] |= outside
        if not kept.any():
            raise CaseError(f"{_describe(name)}: no particle at l0 = {self.l0}")
        self._place(name, sl, kept, wall)

    def add_obstacles(self, obstacles: dict) -> None:
        """Solid obstacles (``side = "inside"``): layers inside, counted from the nearest site
        in no fixed wall (a moving obstacle: from its own outside)."""
        insides = {}
        for name, body in obstacles.items():
            a, b, sl = self._box(name)
            inside = _mask(body, a, b, self.l0)
            if not inside.any():
                raise CaseError(f"{_describe(name)}: no particle at l0 = {self.l0}")
            if body.motion is None:
                self.solid[sl] |= inside
            self.blocked[sl] |= inside
            insides[name] = inside
        pad = self.layers + 1
        for name, body in obstacles.items():
            a, b, sl = self._box(name)
            inside = insides[name]
            if body.motion is not None:
                region, offset = inside, np.zeros(self.dim, dtype=np.int64)
            else:
                # The fixed walls over the obstacle's box widened by the layer count: farther
                # sites cannot change a kept layer.
                wa, wb = self.grid.clip(a - pad, b + pad)
                region, offset = self.solid[self.grid.slices(wa, wb)], a - wa
            from scipy import ndimage

            dist = ndimage.distance_transform_cdt(np.pad(region, 1), metric="chessboard")
            dist = dist[tuple(slice(int(o) + 1, int(o) + 1 + n)
                              for o, n in zip(offset, inside.shape))]
            kept = inside & (dist >= 1) & (dist <= self.layers)
            self._place(name, sl, kept, kept & (dist <= self.wall_layers))

    def particles(self):
        """(positions, kinds, body indices): fluid, then walls, then dummies, each in grid
        (x, y, z) order."""
        kind, fluid, grid = self.kind, self.fluid, self.grid
        fluid[self.blocked] = -1
        wet = (fluid >= 0) & (kind == EMPTY)
        kind[wet] = FLUID
        self.owner[wet] = fluid[wet]
        _check_fluid(self.case, grid, self.lattice, fluid, kind, self.names, self.l0)
        parts = []
        for k in (FLUID, WALL, DUMMY):
            idx = np.nonzero(kind == k)
            pos = np.empty((idx[0].shape[0], self.dim), dtype=np.float64)
            for axis in range(self.dim):
                pos[:, axis] = (idx[axis] + grid.lo[axis]) * self.l0
            parts.append((pos, np.full(pos.shape[0], k, dtype=np.int8), self.owner[idx]))
        body = np.concatenate([p[2] for p in parts]).astype(np.int16)
        for name in self.lattice:
            if not np.any(body == self.names.index(name)):
                raise CaseError(f"{_describe(name)}: no particle at l0 = {self.l0} (all of "
                                "it lies inside other bodies)")
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                body)


def build_geometry(case: CaseConfig, arrays: dict[str, ParticleArrays] | None = None
                   ) -> BuiltGeometry:
    """Initial particles of a case (and of bodies given as arrays from Python)."""
    dim, l0 = case.dim, case.particles.spacing
    bodies = dict(case.geometry.bodies)
    names = list(bodies) + [n for n in (arrays or {}) if n not in bodies]
    if arrays:
        clash = sorted(set(arrays) & set(bodies))
        if clash:
            raise CaseError(f"{_describe(clash[0])}: a body of the case and an array body "
                            "share this name")
    lattice = {n: b for n, b in bodies.items() if b.lattice}
    pieces = []  # (position, velocity, kind, body) of each group of particles
    if lattice:
        classifier = _LatticeClassifier(case, lattice, names)
        for name, body in lattice.items():
            if body.role == "fluid":
                classifier.add_fluid(name, body)
        for name, body in lattice.items():
            if body.role == "wall" and (isinstance(body, OpenTank) or body.side == "outside"):
                classifier.add_container(name, body)
        classifier.add_obstacles({n: b for n, b in lattice.items() if b.role == "wall"
                                  and not isinstance(b, OpenTank) and b.side == "inside"})
        pos, kinds, body_of = classifier.particles()
        del classifier
        pieces.append((pos, np.zeros_like(pos), kinds, body_of))

    explicit = _explicit_bodies(case, bodies, arrays or {}, names)
    if explicit:
        pieces = _merge_explicit(pieces, explicit, l0, names)
    if not pieces:
        raise CaseError("geometry.bodies: the case has no body")
    pos = np.concatenate([p[0] for p in pieces])
    vel = np.concatenate([p[1] for p in pieces])
    kinds = np.concatenate([p[2] for p in pieces])
    body_of = np.concatenate([p[3] for p in pieces]).astype(np.int16)
    if len(pieces) > 1:
        order = np.argsort(kinds, kind="stable")
        pos, vel, kinds, body_of = pos[order], vel[order], kinds[order], body_of[order]
    if not np.any(kinds == FLUID):
        raise CaseError("geometry.bodies: the case has no fluid particle")
    for name, body in bodies.items():
        if body.lattice:
            mine = body_of == names.index(name)
            given = body.initial_velocity(pos[mine])
            if given is not None:
                vel[mine] = given
    if case.particles.perturbation > 0.0:  # an ensemble member (particles.seed)
        fluid = kinds == FLUID
        rng = np.random.default_rng(case.particles.seed)
        pos[fluid] += case.particles.perturbation * l0 * rng.uniform(-1.0, 1.0,
                                                                      pos[fluid].shape)
    particles = Particles(position=pos, velocity=vel, kind=kinds, body=body_of)
    moving = {n: np.flatnonzero(body_of == names.index(n))
              for n, b in bodies.items() if b.motion is not None}
    if case.physics.initial_pressure == "hydrostatic":
        set_hydrostatic_pressure(particles, case.physics.gravity_vector(dim),
                                 case.physics.density, l0)
    return BuiltGeometry(particles=particles, body_names=names, moving=moving)


def _check_fluid(case, grid, lattice, fluid, kind, names, l0):
    """Every fluid body keeps particles, and each has a wall beneath it (along gravity; with
    zero gravity no wall is needed)."""
    g = case.physics.gravity_vector(case.dim)
    axis = int(np.argmax(np.abs(g))) if np.any(g != 0.0) else case.dim - 1
    downward = g[axis] <= 0.0  # gravity towards decreasing index along ``axis``
    wall = (kind == WALL) | (kind == DUMMY)
    if not downward:
        wall = np.flip(wall, axis=axis)
    below = np.logical_or.accumulate(wall, axis=axis)
    if not downward:
        below = np.flip(below, axis=axis)
    for name, body in lattice.items():
        if body.role != "fluid":
            continue
        mine = fluid == names.index(name)
        count = int(np.count_nonzero(mine))
        if count == 0:
            raise CaseError(f"{_describe(name)}: no particle at l0 = {l0}")
        # Without gravity nothing falls: a free drop needs no wall beneath it.
        loose = int(np.count_nonzero(mine & ~below)) if np.any(g != 0.0) else 0
        if loose:
            raise CaseError(f"{_describe(name)}: fluid outside every wall ({loose} of its "
                            f"{count} particles have no wall beneath them)")


def _explicit_bodies(case, bodies, arrays, names):
    """(name, position, velocity, kind) of particle-file and array bodies."""
    from .particle_io import read_particle_file

    out = []
    for name, body in bodies.items():
        if not isinstance(body, ParticleFile):
            continue
        try:
            data = read_particle_file(body.file, step=body.step, dim=case.dim)
        except CaseError as err:
            raise CaseError(f"{_describe(name)}: {err}") from None
        kinds = np.asarray(data.kind, dtype=np.int8).copy()
        if body.role == "fluid":
            kinds[:] = FLUID
        elif body.role == "wall":
            kinds[kinds == FLUID] = WALL
        out.append((name, np.asarray(data.position, float), np.asarray(data.velocity, float),
                    kinds))
    for name, arr in arrays.items():
        pos = np.asarray(arr.position, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != case.dim:
            raise CaseError(f"{_describe(name)}: positions must be an (N, {case.dim}) array")
        if not np.all(np.isfinite(pos)):
            raise CaseError(f"{_describe(name)}: non-finite positions")
        if arr.kind is not None:
            kinds = np.asarray(arr.kind).astype(np.int8)
            bad = set(np.unique(kinds).tolist()) - {FLUID, WALL, DUMMY}
            if kinds.shape != (pos.shape[0],) or bad:
                raise CaseError(f"{_describe(name)}: kind must be N values of 0, 1 or 2")
        elif arr.role in ("fluid", "wall"):
            kinds = np.full(pos.shape[0], FLUID if arr.role == "fluid" else WALL, np.int8)
        else:
            raise CaseError(f"{_describe(name)}: give role='fluid' or 'wall', or kind")
        vel = (np.zeros_like(pos) if arr.velocity is None
               else np.asarray(arr.velocity, dtype=np.float64).reshape(pos.shape))
        out.append((name, pos, vel, kinds))
    for name, pos, _, _ in out:
        if pos.shape[0] == 0:
            raise CaseError(f"{_describe(name)}: no particle")
        if pos.shape[1] != case.dim:
            raise CaseError(f"{_describe(name)}: {pos.shape[1]}D particles in a case with "
                            f"dim = {case.dim}")
    return out


def _merge_explicit(pieces, explicit, l0, names):
    """Add file/array particles: lattice fluid on top of their walls is subtracted; their
    fluid on top of any wall, or on other fluid, is an error (closer than l0/2)."""
    from scipy.spatial import cKDTree

    near = 0.5 * l0
    if pieces:
        pos, vel, kind, body = pieces[0]
        walls = np.concatenate([e[1][e[3] != FLUID] for e in explicit])
        if walls.shape[0] and np.any(kind == FLUID):
            tree = cKDTree(walls)
            fluid_idx = np.flatnonzero(kind == FLUID)
            hit = tree.query(pos[fluid_idx], k=1, distance_upper_bound=near)[0] < near
            keep = np.ones(kind.shape[0], dtype=bool)
            keep[fluid_idx[hit]] = False
            pieces = [(pos[keep], vel[keep], kind[keep], body[keep])]
    for e, (name, pos, vel, kind) in enumerate(explicit):
        fluid = pos[kind == FLUID]
        if fluid.shape[0]:
            others = [(p[0], p[2], None) for p in pieces] + [
                (o[1], o[3], o[0]) for o in explicit[e + 1:]]
            own_walls = pos[kind != FLUID]
            for opos, okind, oname in others + [(own_walls, np.full(len(own_walls), WALL), name)]:
                if opos.shape[0] == 0:
                    continue
                dist = cKDTree(opos).query(fluid, k=1, distance_upper_bound=near)[0]
                if np.any(dist < near):
                    j = np.flatnonzero(dist < near)[0]
                    target = oname or "the lattice bodies"
                    raise CaseError(f"{_describe(name)}: overlapping fluid and another particle "
                                    f"of {target!r} (closer than l0/2 at {fluid[j].tolist()})")
        pieces.append((pos, vel, kind, np.full(pos.shape[0], names.index(name), np.int16)))
    return pieces


def set_hydrostatic_pressure(p: Particles, gravity: np.ndarray, density: float, l0: float):
    """P = rho |g| (top of the fluid in the particle's vertical column - its height), for the
    fluid and the wall particles under it: the hydrostatic state the PPE should keep."""
    gmag = float(np.linalg.norm(gravity))
    if gmag == 0.0:
        return
    up = -gravity / gmag
    height = p.position @ up
    # Columns: the lattice cells of the position projected on the plane normal to gravity.
    axes = [k for k in range(p.dim) if k != int(np.argmax(np.abs(up)))]
    cols = np.rint(p.position[:, axes] / l0).astype(np.int64)
    keys, inverse = np.unique(cols, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    top = np.full(keys.shape[0], -np.inf)
    fluid = p.kind == FLUID
    np.maximum.at(top, inverse[fluid], height[fluid])
    col_top = top[inverse]
    has = np.isfinite(col_top) & (p.kind != DUMMY)
    pressure = np.zeros(p.n)
    pressure[has] = density * gmag * np.maximum(col_top[has] - height[has], 0.0)
    p.pressure[:] = pressure
    p.pressure_raw[:] = pressure


def build_particles(case: CaseConfig, arrays: dict[str, ParticleArrays] | None = None
                    ) -> Particles:
    """Initial particles of a case."""
    return build_geometry(case, arrays).particles
