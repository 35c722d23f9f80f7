"""One semi-implicit MPS time step, in the target paper's order (its Fig. 1; mps-notes 1.4).

1. gravity + viscosity, explicitly           -> u*, r*; moving walls go to t^(k+1)
2. optional collision model (Koshizuka)
3. number density n* at r*                   (eq. 5)
4. free-surface flags                        (eq. 10, or another detector)
5. PPE source and matrix on inner particles  (eq. 9), solve
6. optional clamping of negative pressure (the raw solution is kept)
7. pressure gradient                         (eq. 6, or the P-hat form; walls at the solved
                                                or the fluid's extrapolated pressure)
8. u = u* - dt/rho grad P,  r = r* - dt^2/rho grad P
9. optional velocity filter and particle shifting (scheme.velocity_filter, scheme.shifting)
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from . import operators as ops
from .config import CaseConfig, DerivedConstants
from .errors import SimulationError
from .neighbors import VerletNeighbors
from .particles import Particles
from .pressure import SOURCE_TERMS, SURFACE_DETECTORS, SourceContext, SurfaceContext
from .pressure import assemble_ppe
from .pressure.assembly import AssemblyBuffers, solved_rows
from .pressure.solvers import PressureSolver
from .pressure.gradients import GRADIENTS, dry_walls_left_out, extrapolation_floor
from .pressure.sources import NEEDS_START_DENSITY, NEEDS_START_RATE

# Skin of the Verlet neighbour list, in units of l0: the list is rebuilt when a particle has
# moved more than half of it.
NEIGHBOUR_SKIN = 0.4


@dataclass
class StepStats:
    step: int = 0
    time: float = 0.0
    ppe_iterations: int = 0
    ppe_residual: float = 0.0
    ppe_rows: int = 0
    n_surface: int = 0
    unconnected: int = 0
    collisions: int = 0
    outside: int = 0  # fluid particles outside the domain box
    timings: dict = field(default_factory=dict)


@nb.njit(cache=True)
def _all_finite(a):
    """Whether every entry of the 2D array ``a`` is finite. Two plain loops: iterating
    ``a.ravel()`` compiled 0.4 s longer (benchmarks/startup_compile_times.py)."""
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            if not np.isfinite(a[i, k]):
                return False
    return True


@nb.njit(cache=True)
def _gather_rhs(source, row_particle, surface, rhs):
    """rhs[r] = source of row r's particle, 0 on Dirichlet rows (P = 0); returns the number of
    surface particles. One pass in place of three NumPy calls and a count."""
    for r in range(row_particle.shape[0]):
        i = row_particle[r]
        rhs[r] = 0.0 if surface[i] != 0 else source[i]
    n_surface = 0
    for i in range(surface.shape[0]):
        if surface[i] != 0:
            n_surface += 1
    return n_surface


@nb.njit(cache=True)
def _scatter_pressure(x, row_particle, surface, clamp, raw, used):
    """raw = the solution on the solved rows, 0 on dummies and exactly 0 on surface particles
    (whatever the solver's round-off); used = max(raw, 0) with clamping (NumPy's maximum: NaN
    kept, -0.0 kept), else raw."""
    for i in range(raw.shape[0]):
        raw[i] = 0.0
    for r in range(row_particle.shape[0]):
        i = row_particle[r]
        raw[i] = 0.0 if surface[i] != 0 else x[r]
    for i in range(raw.shape[0]):
        v = raw[i]
        used[i] = 0.0 if clamp and v < 0.0 else v


def non_finite_error(p, step: int, dt: float, where: str) -> SimulationError:
    """The error of a step that left a position or velocity non-finite, naming (up to ten of)
    the particles by id. Shared with the GPU step."""
    bad = ~(np.isfinite(p.position).all(axis=1) & np.isfinite(p.velocity).all(axis=1))
    ids = p.ids[bad]
    shown = ", ".join(str(i) for i in ids[:10]) + (" ..." if ids.size > 10 else "")
    return SimulationError(f"step {step} (t = {step * dt:.6g} s): non-finite position or "
                           f"velocity {where} for {ids.size} particle(s): {shown}")


def add_stage_times(timings: dict, marks, collision_search: float, walls_time: float) -> None:
    """Add one step's phase times to ``timings`` from the clock marks t0..t7 of Stepper.step
    (start, after the first list update, after the explicit move and the walls, after the
    collision, after the n* list update, after the assembly, after the solve, at the end)."""
    t0, t1, t2, t3, t4, t5, t6, t7 = marks
    timings["neighbors"] += (t1 - t0) + collision_search + (t4 - t3)
    timings["explicit"] += (t2 - t1) + (t3 - t2) - collision_search - walls_time
    timings["walls"] += walls_time
    timings["ppe_assembly"] += t5 - t4
    timings["ppe_solve"] += t6 - t5
    timings["gradient"] += t7 - t6


class MovingBody:
    """The particles of one moving wall body, their positions at t = 0 and their motion."""

    def __init__(self, name: str, indices: np.ndarray, reference: np.ndarray, motion):
        self.name = name
        self.indices = indices
        self.reference = np.ascontiguousarray(reference)
        self.motion = motion
        self._pos = np.empty_like(self.reference)
        self._vel = np.empty_like(self.reference)

    def acceleration(self, t: float, h: float, reference: np.ndarray | None = None) -> np.ndarray:
        """The body's particles' acceleration at t, by the central difference of the
        motion's velocity over t -+ h (the laws give velocities, not accelerations); of the
        particles at rest at ``reference`` if given (a subset of the body, over MPI)."""
        reference = self.reference if reference is None else reference
        scratch = self._pos if reference is self.reference else np.empty_like(reference)
        ahead, behind = np.empty_like(reference), np.empty_like(reference)
        self.motion.apply(reference, t + h, scratch, ahead)
        self.motion.apply(reference, max(t - h, 0.0), scratch, behind)
        return (ahead - behind) / (t + h - max(t - h, 0.0))

    def move(self, pos: np.ndarray, vel: np.ndarray, t: float) -> None:
        """Put the body where its motion has it at time t, with its rigid-body velocity."""
        self.motion.apply(self.reference, t, self._pos, self._vel)
        pos[self.indices] = self._pos
        vel[self.indices] = self._vel


class Stepper:
    """Advances a particle set by one time step; holds the work arrays between steps."""

    def __init__(self, case: CaseConfig, particles: Particles,
                 moving: list[MovingBody] | None = None):
        self.case = case
        self.moving: list[MovingBody] = list(moving or [])
        self.gravity = np.ascontiguousarray(case.physics.gravity_vector(case.dim))
        self.derived: DerivedConstants = case.derived()
        self.particles = particles
        d = self.derived
        self.neighbors = VerletNeighbors(cutoff=d.largest_radius,
                                         skin=NEIGHBOUR_SKIN * d.spacing)
        n, dim = particles.position.shape
        # The explicit acceleration and the pressure gradient are never needed at once: one
        # array serves both (memory at a million particles).
        self._acc = np.zeros((n, dim))
        self._grad = self._acc
        self._reference = np.zeros(n)
        self.surface_detector = SURFACE_DETECTORS[case.scheme.surface_detection]
        self.source_term = SOURCE_TERMS[case.scheme.source_term]
        self.gradient = GRADIENTS[case.scheme.gradient]
        self.needs_start_rate = case.scheme.source_term in NEEDS_START_RATE
        self.needs_start_density = case.scheme.source_term in NEEDS_START_DENSITY
        # n^k and (Dn/Dt)^k are kept only for the sources that read them.
        self.n_start = np.zeros(n if self.needs_start_density else 0)  # n^k
        self.n_previous: np.ndarray | None = None  # n^(k-1)
        self.neighbour_count = np.zeros(n, dtype=np.int32)
        self.rate_start = np.zeros(n if self.needs_start_rate else 0)
        # Wall particles in the gradient: their solved pressure, or the fluid's extrapolated.
        # (rho (g - a_w) per particle, a_w the wall's acceleration, for the extrapolation)
        self._wall_head = None
        if case.scheme.wall_pressure in ("extrapolated", "extrapolated-wet"):
            self._wall_head = np.empty((n, dim))
            self._wall_head[:] = case.physics.density * self.gravity
        self._wet_walls_only = case.scheme.wall_pressure == "extrapolated-wet"
        self._gradient_kind = np.empty_like(particles.kind) if self._wet_walls_only else None
        self._velocity_gradient: np.ndarray | None = None
        self._felt_pressure = np.zeros(n if self._wall_head is not None else 0)
        self.rows = solved_rows(particles.kind)  # PPE row of each particle (kinds are fixed)
        self._ppe_buffers = AssemblyBuffers()
        self.pressure_solver = PressureSolver(case.solver.method, case.solver.rtol,
                                              case.solver.max_iterations,
                                              case.solver.reuse_steps,
                                              case.solver.cycle_precision)
        self._rhs = np.zeros(self.rows[1].shape[0])
        self._multigrid_position: np.ndarray | None = None
        self._multigrid_surface: np.ndarray | None = None
        self.step_index = 0
        self.time = 0.0
        self.timings = {"neighbors": 0.0, "explicit": 0.0, "walls": 0.0, "ppe_assembly": 0.0,
                        "ppe_solve": 0.0, "gradient": 0.0}

    def preconditioner_source(self):
        """(positions, surface flags, policy counters) the current multigrid hierarchy was
        built from, or None: what a checkpoint needs to rebuild it."""
        mg = self.pressure_solver.multigrid
        if mg is None or mg.hierarchy is None or self._multigrid_position is None:
            return None
        return self._multigrid_position, self._multigrid_surface, mg.counters()

    def restore_preconditioner(self, position, surface, counters) -> None:
        """Rebuild the hierarchy of :meth:`preconditioner_source` (on resume)."""
        from .neighbors import build_neighbor_list

        mg = self.pressure_solver.multigrid
        if mg is None:
            return
        d, case = self.derived, self.case
        position = np.ascontiguousarray(position)
        surface = np.ascontiguousarray(surface)
        nl = build_neighbor_list(position, d.largest_radius)
        system = assemble_ppe(position, self.particles.kind, surface, nl.indptr, nl.indices,
                              d.re_laplacian, d.n0_laplacian, d.lam, case.physics.density,
                              case.scheme.compressibility, case.time.dt, self.rows,
                              laplacian=case.scheme.laplacian, spacing=d.spacing)
        mg.adopt(system.csr, counters)
        self._multigrid_position = position.copy()
        self._multigrid_surface = surface.copy()

    def _check_finite(self, where: str) -> None:
        p = self.particles
        if _all_finite(p.position) and _all_finite(p.velocity):
            return
        raise non_finite_error(p, self.step_index + 1, self.case.time.dt, where)

    def step(self) -> StepStats:
        case, d, p = self.case, self.derived, self.particles
        dt, rho = case.time.dt, case.physics.density
        scheme = case.scheme
        pos, vel, kind = p.position, p.velocity, p.kind
        clock = _time.perf_counter
        stats = StepStats(step=self.step_index + 1)

        # 1. explicit forces at r^k and the explicit move.
        t0 = clock()
        nl = self.neighbors.update(pos)
        t1 = clock()
        # n^k (and its rate) at the start of the step, for the sources that use them.
        if not self.needs_start_density:
            pass
        elif self.n_previous is None:
            ops.number_density(pos, nl.indptr, nl.indices, d.re_number_density, self.n_start)
            self.n_previous = self.n_start.copy()
        else:
            self.n_previous, self.n_start = self.n_start, self.n_previous
            ops.number_density(pos, nl.indptr, nl.indices, d.re_number_density, self.n_start)
        if self.needs_start_rate:
            ops.number_density_rate(pos, vel, nl.indptr, nl.indices, d.re_number_density,
                                    self.rate_start)
        ops.viscous_gravity_acceleration(pos, vel, kind, nl.indptr, nl.indices, d.re_laplacian,
                                         d.n0_laplacian, d.lam, case.physics.kinematic_viscosity,
                                         self.gravity, self._acc)
        ops.explicit_move(pos, vel, self._acc, kind, dt)
        self._check_finite("after the explicit step")
        # Moving walls: positions and velocities at t^(k+1), so that the collision model,
        # n*, the surface test and the PPE see them where they are at the new time.
        tw = clock()
        for body in self.moving:
            body.move(pos, vel, (self.step_index + 1) * dt)
        walls_time = clock() - tw
        t2 = clock()
        # 2. collision model, on the moved positions (its list update counts as neighbours).
        collision_search = 0.0
        if scheme.collision:
            nl = self.neighbors.update(pos)
            collision_search = clock() - t2
            stats.collisions = ops.collide(pos, vel, kind, nl.indptr, nl.indices,
                                           scheme.collision_distance * d.spacing,
                                           scheme.restitution, dt, kind,
                                           ops.WALL_SHARES[scheme.wall_collision])
        t3 = clock()
        # 3. number density n* at r*.
        nl = self.neighbors.update(pos)
        t4 = clock()
        ops.number_density_and_count(pos, nl.indptr, nl.indices, d.re_number_density,
                                     p.number_density, self.neighbour_count)
        # 4. free surface.
        surface = self.surface_detector(SurfaceContext(
            number_density=p.number_density, kind=kind, n0=d.n0_number_density,
            threshold=scheme.surface_threshold, neighbour_count=self.neighbour_count,
            full_count=d.neighbours_number_density, flat_count=d.neighbours_flat_surface,
            neighbour_threshold=scheme.neighbour_threshold, pos=pos, indptr=nl.indptr,
            indices=nl.indices, re=d.re_number_density, spacing=d.spacing,
            centroid_threshold=scheme.centroid_threshold))
        p.surface[:] = surface
        # 5. PPE.
        source = self.source_term(SourceContext(
            number_density=p.number_density, n0=d.n0_number_density, dt=dt, density=rho,
            relaxation=scheme.relaxation, n_start=self.n_start, n_previous=self.n_previous,
            neighbour_count=self.neighbour_count, full_count=d.neighbours_number_density,
            pos=pos, vel=vel, indptr=nl.indptr, indices=nl.indices,
            re_number_density=d.re_number_density, re_laplacian=d.re_laplacian,
            n0_laplacian=d.n0_laplacian, rate_start=self.rate_start, kk_alpha=scheme.kk_alpha,
            kk_beta=scheme.kk_beta, divergence=scheme.divergence, kind=kind))
        system = assemble_ppe(pos, kind, surface, nl.indptr, nl.indices, d.re_laplacian,
                              d.n0_laplacian, d.lam, rho, scheme.compressibility, dt, self.rows,
                              self._ppe_buffers, laplacian=scheme.laplacian, spacing=d.spacing)
        row_particle = system.particle
        rhs = self._rhs
        n_surface = _gather_rhs(source, row_particle, surface, rhs)  # Dirichlet rows: P = 0
        t5 = clock()
        result = self.pressure_solver.solve(system.csr, rhs, p.pressure_raw[row_particle])
        mg = self.pressure_solver.multigrid
        if mg is not None and mg.built:  # remember what this hierarchy was built from
            if self._multigrid_position is None:
                self._multigrid_position = np.empty_like(pos)
                self._multigrid_surface = np.empty_like(surface)
            np.copyto(self._multigrid_position, pos)
            np.copyto(self._multigrid_surface, surface)
        t6 = clock()
        # 6. clamping acts on the pressure used, never on the stored raw solution.
        _scatter_pressure(result.x, row_particle, surface, scheme.clamp_negative_pressure,
                          p.pressure_raw, p.pressure)
        # 7. pressure gradient and 8. correction.
        felt = p.pressure
        if self._wall_head is not None:
            for body in self.moving:  # moving walls: rho (g - a_w) at t^(k+1)
                self._wall_head[body.indices] = rho * (
                    self.gravity - body.acceleration((self.step_index + 1) * dt, 0.5 * dt))
            felt = self._felt_pressure
            ops.extrapolated_wall_pressure(pos, p.pressure, kind, nl.indptr, nl.indices,
                                           d.re_gradient, self._wall_head,
                                           extrapolation_floor(scheme), felt)
        seen = (kind if self._gradient_kind is None
                else dry_walls_left_out(kind, felt, self._gradient_kind))
        self.gradient(pos, felt, seen, nl, d.re_gradient, d.n0_gradient, self._reference,
                      self._grad)
        ops.pressure_correction(pos, vel, self._grad, kind, dt, rho)
        if scheme.velocity_filter > 0.0:
            if self._velocity_gradient is None:
                self._velocity_gradient = np.zeros((p.n, pos.shape[1], pos.shape[1]))
            ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices,
                                        d.re_number_density, scheme.filter_walls,
                                        self._velocity_gradient)
            filtered = self._acc  # free again: the gradient has been applied
            ops.filtered_velocity(pos, vel, kind, self._velocity_gradient, nl.indptr,
                                  nl.indices, d.re_number_density, d.n0_number_density,
                                  scheme.velocity_filter, scheme.filter_walls, filtered)
            np.copyto(vel, filtered)
        if scheme.shifting > 0.0:
            if self._velocity_gradient is None:
                self._velocity_gradient = np.zeros((p.n, pos.shape[1], pos.shape[1]))
            ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices,
                                        d.re_number_density, False, self._velocity_gradient)
            ops.shift_particles(pos, vel, kind, self.neighbour_count,
                                d.neighbours_number_density, self._velocity_gradient,
                                nl.indptr, nl.indices, d.re_number_density,
                                d.n0_number_density, scheme.shifting, dt, self._acc)
        t7 = clock()

        self._check_finite("after the pressure correction")
        self.step_index += 1
        self.time = self.step_index * dt
        add_stage_times(self.timings, (t0, t1, t2, t3, t4, t5, t6, t7), collision_search,
                        walls_time)
        stats.time = self.time
        stats.ppe_iterations = result.iterations
        stats.ppe_residual = result.residual
        stats.ppe_rows = int(system.inner_rows.shape[0])
        stats.n_surface = n_surface
        stats.unconnected = system.unconnected
        return stats
