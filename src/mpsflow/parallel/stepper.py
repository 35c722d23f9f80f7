"""One MPS time step over several MPI ranks: the step of :mod:`mpsflow.step`, in the same order
and with the same kernels, on each rank's owned particles plus its ghosts.

Every kernel of the step gathers from neighbours (particle i writes only its own value), so a
rank's owned particles get exactly the sums they would get on one process as long as the
ghosts' inputs are current. The ghosts are therefore refreshed from their owners after every
stage that changes a field a later stage reads from neighbours: positions and velocities after
the explicit move, the collision model and the correction; n* and the neighbour count; the
surface flags; the pressure; the walls' extrapolated pressure; the velocity gradient of the
filter and the shifting. Two global properties are found collectively: the PPE (distributed,
:mod:`mpsflow.parallel.linalg`) and which inner particles have a path to a Dirichlet particle
(a flood fill repeated across the cuts until no rank's flags change).

The slabs are cut from the particles (equal counts) on the first step and again once a
particle has moved a quarter of the ghost margin; the particles then migrate to their new
owners, are sorted by id and receive fresh ghosts within ``largest radius + HALO_MARGIN l0``.
In between, each rank keeps its particles and only refreshes its ghosts, so the local Verlet
lists (the one-process rule) and the block preconditioners are reused across steps.

After every step the ranks reduce what a step's records need: the diagnostics (counts, front,
extreme pressures, the largest speed, the fluid outside the domain) and the instruments'
sums and maxima (:meth:`mpsflow.instruments.Instruments.partials`: probes, gauges, wall
forces, energies) over their own particles. Rank 0 holds the whole particle set, but takes
the ranks' particles only when something reads it: a checkpoint, the end, a
failed step (each rank keeps its particles from before the step), or every step where a
callback reads the particles (``host_every_step``); the frames are written by the ranks in
pieces (VTU pieces with a ``.pvtu`` index, HDF5 pieces under a virtual-dataset frame file).
The outputs, diagnostics, probes and checkpoints of :class:`~mpsflow.simulation.Simulation`
are therefore those of a one-process run up to the order of summation; a checkpoint resumes
on any rank count.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import SimpleNamespace
import time as _time
import traceback

import numpy as np

from .. import operators as ops
from ..diagnostics import fluid_summary, speed_and_outside
from ..errors import SimulationError
from ..instruments import COUNT_RADIUS, Instruments, fluid_neighbour_count
from ..neighbors import VerletNeighbors, build_neighbor_list, max_displacement
from ..particles import FIELDS as PARTICLE_ARRAYS
from ..particles import FLUID, WALL
from ..pressure import SOURCE_TERMS, SURFACE_DETECTORS, SourceContext, SurfaceContext
from ..pressure import assemble_ppe
from ..pressure.assembly import AssemblyBuffers, _connected_to_surface, solved_rows
from ..pressure.gradients import GRADIENTS, dry_walls_left_out, extrapolation_floor
from ..pressure.sources import NEEDS_START_DENSITY, NEEDS_START_RATE
from ..step import NEIGHBOUR_SKIN, StepStats, _all_finite
from . import linalg
from .halo import Halo, balanced_cuts, migrate
from .multigrid import IndexHalo

# Ghosts reach this many spacings beyond the largest radius: particles may move up to half of
# it, after the ghosts were chosen, before an owned particle could miss a neighbour (checked
# after every step). The slabs are re-cut once a particle has moved REDECOMPOSE margins.
HALO_MARGIN = 2.0
REDECOMPOSE = 0.25
# A rank's HDF5 piece of a frame maps onto the frame by runs of consecutive particle ids, one
# virtual-dataset mapping per run and field; past this many runs the frame gathers instead.
MAX_PIECE_RUNS = 4096

# The fields rank 0 gathers when it needs the whole state (the others do not change).
GATHERED = ("position", "velocity", "pressure", "pressure_raw", "number_density", "surface")


class DistributedStepper:
    """The time step over ``comm``'s ranks, with the interface of :class:`mpsflow.step.Stepper`
    that :class:`~mpsflow.simulation.Simulation` uses. Rank 0 drives: its :meth:`step` tells
    the other ranks, which wait in :meth:`serve`, to take the step with it."""

    def __init__(self, case, particles, moving, comm):
        self.case = case
        self.comm = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        self.moving = list(moving or [])
        self.gravity = np.ascontiguousarray(case.physics.gravity_vector(case.dim))
        self.derived = case.derived()
        self.particles = particles  # the whole set; current on rank 0 only
        d = self.derived
        self.halo_width = d.largest_radius + HALO_MARGIN * d.spacing
        # A one-process Verlet list over the whole set, on rank 0: the probes use it.
        self.neighbors = VerletNeighbors(cutoff=d.largest_radius,
                                         skin=NEIGHBOUR_SKIN * d.spacing)
        self.local_builds = 0  # neighbour lists built by the distributed steps
        self.surface_detector = SURFACE_DETECTORS[case.scheme.surface_detection]
        self.source_term = SOURCE_TERMS[case.scheme.source_term]
        self.gradient = GRADIENTS[case.scheme.gradient]
        self.needs_start_rate = case.scheme.source_term in NEEDS_START_RATE
        self.needs_start_density = case.scheme.source_term in NEEDS_START_DENSITY
        n = particles.n
        self._slot = np.empty(n, dtype=np.int64)  # where each id sits in the whole set
        self._slot[particles.ids] = np.arange(n)
        self.n_start = np.zeros(n if self.needs_start_density else 0)
        self.n_previous: np.ndarray | None = None
        self.solver = linalg.DistributedSolver(comm, case.solver.mpi_method, case.solver.rtol,
                                               case.solver.max_iterations,
                                               case.solver.reuse_steps,
                                               case.solver.mpi_gather_rows,
                                               case.solver.cycle_precision)
        self.pressure_solver = SimpleNamespace(multigrid=self.solver)  # (its build count)
        self.step_index = 0
        self.time = 0.0
        self.timings = {"neighbors": 0.0, "explicit": 0.0, "walls": 0.0, "ppe_assembly": 0.0,
                        "ppe_solve": 0.0, "gradient": 0.0, "halo": 0.0}
        self._local: dict | None = None  # owned + ghost particles' arrays (owned first)
        self._halo = None
        self._recut = True
        self.decompositions = 0  # times the slabs were re-cut
        # Rank 0: the decomposition and the preconditioner's source, for checkpoints; and
        # those read from a checkpoint, for the first step after a resume.
        self._owner = self._anchor_all = self._cuts = None
        self._stored_partition = None
        self._stored_preconditioner = None
        self._adopt_pending = None
        self._mg_position = self._mg_surface = None
        # Rank 0: each particle's fluid neighbours within COUNT_RADIUS l0 after the last step
        # (the instruments read them), and that step.
        self.fluid_counts = np.zeros(n, dtype=np.int32)
        self.fluid_counts_step = -1
        # Rank 0's whole set is taken from the ranks only when something reads it: every step
        # where a callback reads the particles (Simulation sets host_every_step), else on
        # sync_host. The ranks reduce the diagnostics and the instruments after every step.
        self.host_every_step = True
        self.reduces_instruments = True
        self._host_current = True  # rank 0's whole set is the current state
        self.host_gathers = 0  # times rank 0 took the ranks' particles
        self._watched = None  # (domain lower, upper, least fluid neighbours of the front)
        self._counting = COUNT_RADIUS * self.derived.spacing <= self.derived.largest_radius
        self._readings = Instruments(case, particles, None)  # each rank's partial sums
        self.statistics: tuple | None = None  # (fluid_summary, speed, outside) of the last step
        self.instrument_sums = None  # (step, sums, maxima) reduced over the ranks
        self._backup = None  # each rank's own particles before the step in progress
        # The PPE's arrays, kept from step to step (fresh ones each step cost page faults:
        # AssemblyBuffers); the assembly's and those of the owned rows' split.
        self._ppe_buffers = AssemblyBuffers()
        self._split_space = linalg.SplitSpace()
        self._backup_step = (0, 0.0)
        # Per step, for the benchmark: ghosts held and bytes sent in halo refreshes.
        self.last_ghosts = 0
        self.last_halo_bytes = 0
        self.last_exchanges = 0  # ghost exchanges in the last step (CG products included)
        self.last_messages = 0

    # ------------------------------------------------------------- the one-process interface
    def preconditioner_source(self):
        """Rank 0: (positions, surface flags, policy counters) the current preconditioner was
        built from, as for one process: a checkpoint stores them, a resume rebuilds it."""
        if self.rank != 0 or self._mg_position is None:
            return None
        return self._mg_position, self._mg_surface, self.solver.counters()

    def restore_preconditioner(self, position, surface, counters) -> None:
        self._stored_preconditioner = (np.ascontiguousarray(position),
                                       np.ascontiguousarray(surface), dict(counters))

    def step(self) -> StepStats:
        """Rank 0: take one step on every rank."""
        self.comm.bcast(("step", self.host_every_step, self._watched), root=0)
        try:
            return self._step()
        except SimulationError:
            raise  # raised on every rank alike (collective checks)
        except BaseException:
            # Anything else may have left the other ranks inside a collective: stop them all.
            traceback.print_exc()
            sys.stderr.flush()
            self.comm.Abort(1)
            raise

    def finish(self) -> None:
        """Rank 0: release the other ranks from :meth:`serve` (the run is over)."""
        if self.rank == 0:
            self.comm.bcast("stop", root=0)

    def serve(self) -> None:
        """Ranks > 0: take steps, and write their pieces of a frame, until rank 0 says stop.
        SIGINT is left to rank 0, which finishes the step, checkpoints and then says stop."""
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            while True:
                order = self.comm.bcast(None, root=0)
                if isinstance(order, tuple) and order[0] == "step":
                    self.host_every_step, self._watched = order[1], order[2]
                    try:
                        self._step()
                    except SimulationError:
                        continue  # rank 0 has raised the same; it says stop next
                    except BaseException:
                        traceback.print_exc()
                        sys.stderr.flush()
                        self.comm.Abort(1)
                elif isinstance(order, tuple) and order[0] == "frame":
                    self._write_piece(Path(order[1]))
                elif isinstance(order, tuple) and order[0] == "h5frame":
                    self._write_h5_piece(Path(order[1]), order[2])
                elif order == "sync":
                    self._gather()
                elif order == "restore":
                    self._gather(self._backup)
                else:
                    break
        finally:
            signal.signal(signal.SIGINT, previous)

    def write_pieces(self, folder: Path, step_index: int) -> list[str]:
        """Rank 0: every rank writes its owned particles of this frame into ``folder`` (one
        VTU piece each, output.write_vtu); returns the pieces' names, in rank order, once all
        are written. A rank that could not write is reported as the OSError it met (the
        frame's index is then not written). Before the first step the particles have not
        been handed out yet: rank 0 writes them all as one piece."""
        self.comm.bcast(("frame", str(folder), step_index), root=0)
        return self._write_piece(Path(folder))

    def _write_piece(self, folder: Path) -> list[str]:
        from ..output import write_vtu

        name, failure = None, None
        if self._local is not None:
            n_own = self._halo.n_own
            fields = {key: self._local[key][:n_own] for key in GATHERED + ("kind", "ids")}
        elif self.rank == 0:
            p = self.particles
            fields = {key: getattr(p, key) for key in GATHERED + ("kind", "ids")}
        else:
            fields = None
        if fields is not None and fields["ids"].size:
            order = np.argsort(fields["ids"], kind="stable")
            fields = {key: value[order] for key, value in fields.items()}
            fields["id"] = fields.pop("ids")
            name = f"rank_{self.rank:04d}.vtu"
            try:
                folder.mkdir(parents=True, exist_ok=True)
                write_vtu(folder / name, fields)
            except Exception as err:  # reported to rank 0, which raises it: none waits
                failure = (getattr(err, "errno", None),
                           getattr(err, "strerror", None) or str(err), str(folder / name))
        replies = self.comm.gather((name, failure), root=0)
        if self.rank != 0:
            return []
        for _, failed in replies:
            if failed is not None:
                raise OSError(*failed)
        return [piece for piece, _ in replies if piece is not None]

    def pieces_ready(self) -> bool:
        """Whether the ranks hold the particles (after the first step): frames can then be
        written in pieces by the ranks; before it, rank 0 holds them all."""
        return self._local is not None

    def write_h5_pieces(self, folder: Path, fields) -> list | None:
        """Rank 0: every rank writes its owned particles of this frame into ``folder`` as one
        HDF5 piece (``rank_RRRR.h5``, the ``fields`` (name, dtype) pairs in id order); returns
        (piece name, runs) per rank that holds particles, in rank order, runs being (piece
        row, first id, count) of each run of consecutive ids. None, and nothing written,
        when some piece has more than MAX_PIECE_RUNS runs (the frame then gathers)."""
        self.comm.bcast(("h5frame", str(folder), tuple(fields)), root=0)
        return self._write_h5_piece(Path(folder), fields)

    def _write_h5_piece(self, folder: Path, fields) -> list | None:
        import h5py
        from mpi4py import MPI

        from ..output import COMPRESS_DATASET_BYTES, atomic_target

        n_own = self._halo.n_own
        ids = self._local["ids"][:n_own]
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        starts = np.concatenate([[0], np.flatnonzero(np.diff(ids) != 1) + 1]) if ids.size \
            else np.zeros(0, dtype=np.int64)
        runs = np.column_stack([starts, ids[starts],
                                np.diff(np.concatenate([starts, [ids.size]]))]).astype(np.int64)
        if self.comm.allreduce(int(runs.shape[0] > MAX_PIECE_RUNS), op=MPI.MAX):
            return None
        name, failure = f"rank_{self.rank:04d}.h5", None
        if ids.size:
            try:
                folder.mkdir(parents=True, exist_ok=True)
                with atomic_target(folder / name) as tmp, h5py.File(tmp, "w") as f:
                    for field, dtype in fields:
                        data = self._local[field][:n_own][order].astype(dtype)
                        f.create_dataset(field, data=data, **(
                            {"compression": "gzip", "compression_opts": 1}
                            if data.nbytes >= COMPRESS_DATASET_BYTES else {}))
            except Exception as err:  # reported to rank 0, which raises it: none waits
                failure = (getattr(err, "errno", None),
                           getattr(err, "strerror", None) or str(err), str(folder / name))
        replies = self.comm.gather((name if ids.size else None, runs, failure), root=0)
        if self.rank != 0:
            return []
        for _, _, failed in replies:
            if failed is not None:
                raise OSError(*failed)
        return [(piece, piece_runs) for piece, piece_runs, _ in replies if piece is not None]

    # ------------------------------------------------------------- distribution
    def _scatter(self) -> dict:
        """The first step: rank 0 hands out the particle set (after any resume) in equal
        contiguous chunks, or by the checkpoint's ranks; the first cut puts them in their
        slabs. Each particle carries its Particles fields, its moving body and rest position
        (``moving``, ``reference``), n^k for the sources that read n^(k-1)
        (``n_previous``) and the instruments' fluid-neighbour count."""
        comm = self.comm
        chunks = None
        if self.rank == 0:
            p = self.particles
            n, dim = p.position.shape
            fields = {name: getattr(p, name) for name in PARTICLE_ARRAYS}
            moving = np.full(n, -1, dtype=np.int16)
            reference = np.zeros((n, dim))
            for b, body in enumerate(self.moving):
                moving[body.indices] = b
                reference[body.indices] = body.reference
            fields["moving"] = moving
            fields["reference"] = reference
            fields["fluid_count"] = np.zeros(n, dtype=np.int32)
            fields["n_previous"] = (self.n_start.copy() if self.needs_start_density
                                    else np.zeros(n))
            stored = self._stored_partition
            if stored is not None:  # resumed on the rank count that wrote the checkpoint
                owner = stored["owner"]
                chunks = [{k: np.ascontiguousarray(v[owner == r]) for k, v in fields.items()}
                          for r in range(self.size)]
                for r, chunk in enumerate(chunks):
                    chunk["anchor"] = np.ascontiguousarray(stored["anchor"][owner == r])
            else:
                bounds = np.linspace(0, n, self.size + 1).astype(np.int64)
                chunks = [{k: np.ascontiguousarray(v[bounds[r]:bounds[r + 1]])
                           for k, v in fields.items()} for r in range(self.size)]
        self._has_previous = comm.bcast(self.n_previous is not None if self.rank == 0
                                        else None, root=0)
        self.step_index, self.time = comm.bcast((self.step_index, self.time) if self.rank == 0
                                                else None, root=0)
        cuts = comm.bcast(None if self.rank != 0 or self._stored_partition is None
                          else self._stored_partition["cuts"], root=0)
        return comm.scatter(chunks, root=0), cuts

    # ------------------------------------------------------------- checkpoints
    def partition_state(self) -> dict | None:
        """Rank 0: what a checkpoint needs to resume this decomposition exactly: each
        particle's rank and its position when the ghosts were chosen, and the cuts."""
        if self.rank != 0 or self._owner is None:
            return None
        return {"ranks": np.array([self.size]), "owner": self._owner,
                "anchor": self._anchor_all, "cuts": self._cuts}

    def restore_partition(self, state: dict) -> None:
        """Rank 0, on resume: reuse the checkpoint's decomposition when the rank count is the
        same (then the run repeats the uninterrupted one bit for bit); else cut afresh."""
        if int(state["ranks"][0]) == self.size:
            self._stored_partition = state

    def _collective(self, fn):
        """Run ``fn`` here; if it raised SimulationError on any rank, raise it on all."""
        message = None
        try:
            result = fn()
        except SimulationError as err:
            message, result = str(err), None
        messages = self.comm.allgather(message)
        first = next((m for m in messages if m is not None), None)
        if first is not None:
            raise SimulationError(first)
        return result

    def _neighbours(self, pos):
        """The local Verlet list (the one-process list's skin and rebuild rule, on this
        rank's owned + ghost particles), a failure raised on every rank."""
        lists = self._lists
        before = lists.builds
        result = self._collective(lambda: lists.update(pos))
        self.local_builds += lists.builds - before
        return result

    def _check_finite(self, pos, vel, ids, n_own, where: str) -> None:
        from mpi4py import MPI

        # (one compiled pass in the common case; NumPy's isfinite().all() over the owned
        # particles cost 13 ms a check at 500,000 particles a rank)
        finite = _all_finite(pos[:n_own]) and _all_finite(vel[:n_own])
        if self.comm.allreduce(int(finite), op=MPI.MIN):
            return
        bad = ~(np.isfinite(pos[:n_own]).all(axis=1) & np.isfinite(vel[:n_own]).all(axis=1))
        found = np.sort(np.concatenate(self.comm.allgather(ids[:n_own][bad])))
        shown = ", ".join(str(i) for i in found[:10]) + (" ..." if found.size > 10 else "")
        raise SimulationError(
            f"step {self.step_index + 1} (t = {(self.step_index + 1) * self.case.time.dt:.6g} "
            f"s): non-finite position or velocity {where} for {found.size} particle(s): "
            f"{shown}")

    def _reached(self, halo, pos, kind, surface, nl, re) -> np.ndarray:
        """Particles with a path to a Dirichlet particle, the path free to cross cuts.

        Each rank floods its own and its ghost particles from the surface and from what the
        owners have reached so far. A rank's flood can only miss connections (its ghosts'
        lists are cut at the halo's edge), so the owners' flags only ever add to it; once no
        owner has reached a ghost that the rank's own flood did not, another round would
        change nothing anywhere, and the common case (one connected body of water) takes
        one flood."""
        from mpi4py import MPI

        n_own = halo.n_own
        known = np.zeros(halo.n_local, dtype=np.bool_)
        while True:
            seeds = ((surface == 1) | known).astype(np.int8)
            reached = _connected_to_surface(pos, kind, seeds, nl.indptr, nl.indices, re)
            flooded_ghosts = reached[n_own:].copy()
            known = reached.astype(np.bool_)
            halo.refresh(known)
            added = int(np.count_nonzero(known[n_own:] & ~flooded_ghosts))
            if not self.comm.allreduce(added, op=MPI.SUM):
                return known

    # ------------------------------------------------------------- the step
    def _step(self) -> StepStats:
        from mpi4py import MPI

        comm, case, d = self.comm, self.case, self.derived
        dt, rho, scheme = case.time.dt, case.physics.density, case.scheme
        clock = _time.perf_counter
        stats = StepStats(step=self.step_index + 1)
        tm = self.timings
        t0 = clock()
        self._keep_backup()
        halo, local = self._decomposition()
        refresh = halo.refresh
        n_own, n = halo.n_own, halo.n_local
        pos, vel, kind = local["position"], local["velocity"], local["kind"]
        dim = pos.shape[1]
        t1 = clock()
        tm["halo"] += t1 - t0

        # 1. explicit forces at r^k and the explicit move.
        nl = self._neighbours(pos)
        t2 = clock()
        tm["neighbors"] += t2 - t1
        n_start = np.zeros(n if self.needs_start_density else 0)
        n_previous = None
        if self.needs_start_density:
            ops.number_density(pos, nl.indptr, nl.indices, d.re_number_density, n_start)
            n_previous = local["n_previous"] if self._has_previous else n_start.copy()
        rate_start = np.zeros(n if self.needs_start_rate else 0)
        if self.needs_start_rate:
            ops.number_density_rate(pos, vel, nl.indptr, nl.indices, d.re_number_density,
                                    rate_start)
        acc = np.zeros((n, dim))
        ops.viscous_gravity_acceleration(pos, vel, kind, nl.indptr, nl.indices, d.re_laplacian,
                                         d.n0_laplacian, d.lam, case.physics.kinematic_viscosity,
                                         self.gravity, acc)
        ops.explicit_move(pos, vel, acc, kind, dt)
        refresh(pos, vel)
        self._check_finite(pos, vel, local["ids"], n_own, "after the explicit step")
        t_new = (self.step_index + 1) * dt
        tw = clock()
        bodies = []
        for b, body in enumerate(self.moving):
            index = np.flatnonzero(local["moving"] == b)
            bodies.append(index)
            if index.size:
                moved, speed = np.empty((index.size, dim)), np.empty((index.size, dim))
                body.motion.apply(local["reference"][index], t_new, moved, speed)
                pos[index], vel[index] = moved, speed
        t3 = clock()
        tm["walls"] += t3 - tw
        tm["explicit"] += tw - t2
        # 2. collision model: each particle changes only its own velocity, so the ghosts are
        # passed as walls (skipped, and not counted) and refreshed after.
        if scheme.collision:
            nl = self._neighbours(pos)
            tc = clock()
            tm["neighbors"] += tc - t3
            owned_kind = kind.copy()
            owned_kind[n_own:][owned_kind[n_own:] == FLUID] = WALL
            hits = ops.collide(pos, vel, owned_kind, nl.indptr, nl.indices,
                               scheme.collision_distance * d.spacing, scheme.restitution, dt,
                               kind, ops.WALL_SHARES[scheme.wall_collision])
            stats.collisions = comm.allreduce(int(hits), op=MPI.SUM)
            refresh(pos, vel)
            t3 = clock()
            tm["explicit"] += t3 - tc
        # 3. number density n* at r*.
        nl = self._neighbours(pos)
        t4 = clock()
        tm["neighbors"] += t4 - t3
        count = np.zeros(n, dtype=np.int32)
        ops.number_density_and_count(pos, nl.indptr, nl.indices, d.re_number_density,
                                     local["number_density"], count)
        refresh(local["number_density"], count)
        # 4. free surface.
        surface = self.surface_detector(SurfaceContext(
            number_density=local["number_density"], kind=kind, n0=d.n0_number_density,
            threshold=scheme.surface_threshold, neighbour_count=count,
            full_count=d.neighbours_number_density, flat_count=d.neighbours_flat_surface,
            neighbour_threshold=scheme.neighbour_threshold, pos=pos, indptr=nl.indptr,
            indices=nl.indices, re=d.re_number_density, spacing=d.spacing,
            centroid_threshold=scheme.centroid_threshold))
        local["surface"][:] = surface
        surface = local["surface"]
        refresh(surface)
        # 5. PPE, over all ranks.
        source = self.source_term(SourceContext(
            number_density=local["number_density"], n0=d.n0_number_density, dt=dt,
            density=rho, relaxation=scheme.relaxation, n_start=n_start, n_previous=n_previous,
            neighbour_count=count, full_count=d.neighbours_number_density,
            pos=pos, vel=vel, indptr=nl.indptr, indices=nl.indices,
            re_number_density=d.re_number_density, re_laplacian=d.re_laplacian,
            n0_laplacian=d.n0_laplacian, rate_start=rate_start, kk_alpha=scheme.kk_alpha,
            kk_beta=scheme.kk_beta, divergence=scheme.divergence, kind=kind))
        reached = self._reached(halo, pos, kind, surface, nl, d.re_laplacian)
        rows = solved_rows(kind)
        system = assemble_ppe(pos, kind, surface, nl.indptr, nl.indices, d.re_laplacian,
                              d.n0_laplacian, d.lam, rho, scheme.compressibility, dt, rows,
                              buffers=self._ppe_buffers, laplacian=scheme.laplacian,
                              spacing=d.spacing, reached=reached)
        dsys = linalg.DistributedSystem(comm, halo, system, self._split_space)
        row_particle = dsys.row_particle
        rhs = source[row_particle]
        rhs[surface[row_particle] != 0] = 0.0  # Dirichlet rows: P = 0
        t5 = clock()
        tm["ppe_assembly"] += t5 - t4
        if comm.bcast(self._adopt_pending is not None if self.rank == 0 else None, root=0):
            self._adopt(halo, local)
        x, iterations, residual = self.solver.solve(dsys, rhs,
                                                    local["pressure_raw"][row_particle])
        if self.solver.built:  # rank 0 keeps what it was built from (for checkpoints)
            self._gather_preconditioner_source(local["ids"][:n_own], pos[:n_own],
                                               surface[:n_own])
        t6 = clock()
        tm["ppe_solve"] += t6 - t5
        raw = local["pressure_raw"]
        raw[:] = 0.0
        raw[row_particle] = x
        raw[surface != 0] = 0.0
        refresh(raw)
        # 6. clamping acts on the pressure used, never on the stored raw solution.
        pressure = local["pressure"]
        if scheme.clamp_negative_pressure:
            np.maximum(raw, 0.0, out=pressure)
        else:
            pressure[:] = raw
        # 7. pressure gradient and 8. correction.
        felt = pressure
        seen = kind
        if scheme.wall_pressure in ("extrapolated", "extrapolated-wet"):
            wet_only = scheme.wall_pressure == "extrapolated-wet"
            head = np.empty((n, dim))
            head[:] = rho * self.gravity
            for body, index in zip(self.moving, bodies):
                if index.size:
                    head[index] = rho * (self.gravity - body.acceleration(
                        t_new, 0.5 * dt, local["reference"][index]))
            felt = np.zeros(n)
            ops.extrapolated_wall_pressure(pos, pressure, kind, nl.indptr, nl.indices,
                                           d.re_gradient, head, extrapolation_floor(scheme),
                                           felt)
            refresh(felt)
            if wet_only:  # from the refreshed values: ghosts are judged as their owners are
                seen = dry_walls_left_out(kind, felt, np.empty_like(kind))
        grad = acc  # free again
        self.gradient(pos, felt, seen, nl, d.re_gradient, d.n0_gradient, np.zeros(n), grad)
        ops.pressure_correction(pos, vel, grad, kind, dt, rho)
        if scheme.velocity_filter > 0.0 or scheme.shifting > 0.0:
            refresh(pos, vel)  # the correction moved them
            velocity_gradient = np.zeros((n, dim, dim))
        if scheme.velocity_filter > 0.0:
            ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices,
                                        d.re_number_density, scheme.filter_walls,
                                        velocity_gradient)
            refresh(velocity_gradient)
            filtered = acc
            ops.filtered_velocity(pos, vel, kind, velocity_gradient, nl.indptr, nl.indices,
                                  d.re_number_density, d.n0_number_density,
                                  scheme.velocity_filter, scheme.filter_walls, filtered)
            np.copyto(vel, filtered)
            if scheme.shifting > 0.0:
                refresh(vel)
        if scheme.shifting > 0.0:
            ops.fluid_velocity_gradient(pos, vel, kind, nl.indptr, nl.indices,
                                        d.re_number_density, False, velocity_gradient)
            refresh(velocity_gradient)
            ops.shift_particles(pos, vel, kind, count, d.neighbours_number_density,
                                velocity_gradient, nl.indptr, nl.indices, d.re_number_density,
                                d.n0_number_density, scheme.shifting, dt, acc)
        t7 = clock()
        tm["gradient"] += t7 - t6
        self._check_finite(pos, vel, local["ids"], n_own, "after the pressure correction")
        # The ghosts' positions and velocities for the next step, and whether the ghost layers
        # still cover every neighbour (see _decomposition).
        refresh(pos, vel)
        moved = self._moved(pos[:n_own], self._anchor)
        if moved > 0.5 * HALO_MARGIN * d.spacing:
            raise SimulationError(
                f"step {self.step_index + 1}: a particle moved {moved / d.spacing:.3g} l0 since "
                f"the ghost layers were set, more than they cover over several ranks "
                f"({0.5 * HALO_MARGIN:g} l0); reduce time.dt")
        self._recut = moved > REDECOMPOSE * HALO_MARGIN * d.spacing
        if self.needs_start_density:
            local["n_previous"][:] = n_start
        self._has_previous = True
        # The instruments' fluid-neighbour counts, here rather than on rank 0's whole set.
        if COUNT_RADIUS * d.spacing <= d.largest_radius:
            nl = self._neighbours(pos)
            fluid_neighbour_count(pos, kind, nl.indptr, nl.indices, COUNT_RADIUS * d.spacing,
                                  local["fluid_count"])
        self.last_ghosts = halo.n_ghost
        # (ghost particles' refreshes, and the rows that CG's products and cg-amg's V-cycles
        # exchange)
        self.last_halo_bytes = (halo.bytes_sent - self._bytes_at_start
                                + IndexHalo.bytes_sent - self._rows_bytes_at_start)
        self.last_exchanges = (halo.exchanges - self._exchanges_at_start
                               + IndexHalo.fetches - self._row_fetches_at_start)
        self.last_messages = int(np.count_nonzero([i.size for i in halo.send_index]))
        self.step_index += 1
        self.time = self.step_index * dt
        self._reduce_records(local, n_own)
        if self.host_every_step:
            self._gather()
        else:
            self._host_current = False
        tm["halo"] += clock() - t7
        inner = surface[row_particle] == 0
        totals = np.array([int(np.count_nonzero(inner)),
                           int(np.count_nonzero(surface[:n_own])),
                           int(np.count_nonzero(inner & ~reached[row_particle]))], dtype=np.int64)
        comm.Allreduce(MPI.IN_PLACE, totals, op=MPI.SUM)
        stats.time = self.time
        stats.ppe_iterations = iterations
        stats.ppe_residual = residual
        stats.ppe_rows, stats.n_surface, stats.unconnected = (int(v) for v in totals)
        return stats

    def _decomposition(self):
        """(halo, local arrays) for this step. The slabs are re-cut, the particles migrate and
        the ghosts are chosen anew on the first step and once a particle has moved more than
        REDECOMPOSE ghost margins since the last time; in between, the same particles stay on
        each rank and only the ghosts' values are refreshed, so the neighbour lists and the
        preconditioner can be reused. Ghosts reach ``largest radius + HALO_MARGIN l0`` beyond
        the slab: while no particle has moved half a margin, an owned particle cannot have a
        neighbour that is not here (checked after every step)."""
        d = self.derived
        if self._local is not None and not self._recut:
            halo = self._halo
        else:
            cuts = None
            if self._local is None:
                owned, cuts = self._scatter()
            else:
                n_own = self._halo.n_own
                owned = {k: np.ascontiguousarray(v[:n_own]) for k, v in self._local.items()}
            anchor = owned.pop("anchor", None)
            if cuts is not None:  # the checkpoint's decomposition, as it was chosen
                order = np.argsort(owned["ids"], kind="stable")
                owned = {k: v[order] for k, v in owned.items()}
                anchor = anchor[order]
                moved = self._moved(owned["position"], anchor)
                self._recut = moved > REDECOMPOSE * HALO_MARGIN * d.spacing
                self._adopt_pending = self._stored_preconditioner
            if cuts is None or self._recut:
                cuts = balanced_cuts(self.comm, owned["position"][:, 0], d.spacing)
                owned = migrate(self.comm, owned, cuts)
                anchor = owned["position"].copy()
                self._adopt_pending = None
                self._gather_partition(owned["ids"], anchor, cuts)
                self.decompositions += 1
            halo = Halo(self.comm, anchor, cuts, self.halo_width)
            self._local = halo.gather_ghosts(owned)
            self._halo = halo
            self._cuts = cuts
            self._anchor = anchor
            self._lists = VerletNeighbors(cutoff=d.largest_radius,
                                          skin=NEIGHBOUR_SKIN * d.spacing)
            self.solver.reset()  # new blocks
            self._recut = False
            self._stored_partition = self._stored_preconditioner = None
        self._bytes_at_start, self._exchanges_at_start = halo.bytes_sent, halo.exchanges
        self._rows_bytes_at_start = IndexHalo.bytes_sent
        self._row_fetches_at_start = IndexHalo.fetches
        return halo, self._local

    def _moved(self, position, anchor) -> float:
        """The largest distance any owned particle (of any rank) is from its anchor."""
        from mpi4py import MPI

        moved = float(max_displacement(position, anchor)) if position.shape[0] else 0.0
        return self.comm.allreduce(moved, op=MPI.MAX)

    def _gather_partition(self, ids, anchor, cuts) -> None:
        """Rank 0 records the new decomposition (for checkpoints)."""
        parts = self.comm.gather((ids, anchor), root=0)
        if self.rank != 0:
            return
        n, dim = self.particles.position.shape
        if self._owner is None:
            self._owner = np.zeros(n, dtype=np.int32)
            self._anchor_all = np.zeros((n, dim))
        for r, (part_ids, part_anchor) in enumerate(parts):
            slots = self._slot[part_ids]
            self._owner[slots] = r
            self._anchor_all[slots] = part_anchor
        self._cuts = cuts

    def _gather_preconditioner_source(self, ids, position, surface) -> None:
        parts = self.comm.gather((ids, position, surface), root=0)
        if self.rank != 0:
            return
        if self._mg_position is None:
            self._mg_position = np.zeros_like(self.particles.position)
            self._mg_surface = np.zeros_like(self.particles.surface)
        for part_ids, part_position, part_surface in parts:
            slots = self._slot[part_ids]
            self._mg_position[slots] = part_position
            self._mg_surface[slots] = part_surface

    def _adopt(self, halo, local) -> None:
        """After a resume on the same decomposition: rebuild the preconditioner the
        uninterrupted run was using, from the positions and surface flags it was built from
        (rank 0 hands each rank those of its particles), and take its policy counters."""
        d, case, scheme = self.derived, self.case, self.case.scheme
        wanted = self.comm.gather(local["ids"], root=0)
        replies = None
        if self.rank == 0:
            position, surface, counters = self._adopt_pending
            replies = [(position[self._slot[ids]], surface[self._slot[ids]], counters)
                       for ids in wanted]
        position, surface, counters = self.comm.scatter(replies, root=0)
        kind = local["kind"]
        radius = d.largest_radius + NEIGHBOUR_SKIN * d.spacing
        nl = self._collective(lambda: build_neighbor_list(position, radius))
        reached = self._reached(halo, position, kind, surface, nl, d.re_laplacian)
        system = assemble_ppe(position, kind, surface, nl.indptr, nl.indices, d.re_laplacian,
                              d.n0_laplacian, d.lam, case.physics.density,
                              scheme.compressibility, case.time.dt, solved_rows(kind),
                              laplacian=scheme.laplacian, spacing=d.spacing, reached=reached)
        self.solver.adopt(linalg.DistributedSystem(self.comm, halo, system), counters)
        if self.rank == 0:  # still the source of the preconditioner in use
            self._mg_position, self._mg_surface = self._adopt_pending[:2]
        self._adopt_pending = None

    def _gather(self, source: dict | None = None) -> None:
        """Rank 0's whole particle set (and n^k, and the fluid-neighbour counts) takes every
        rank's owned particles: ``source`` (a rank's :meth:`_keep_backup`), by default its
        current ones. A rank with nothing to give (no step taken yet) sends nothing."""
        if source is None and self._local is not None:
            n_own = self._halo.n_own
            names = GATHERED + (("n_previous",) if self.needs_start_density else ())
            names += ("fluid_count",) if self._counting else ()
            source = {name: self._local[name][:n_own] for name in names + ("ids",)}
        parts = self.comm.gather(source, root=0)
        if self.rank != 0:
            return
        p = self.particles
        for part in parts:
            if part is None:
                continue
            ids = self._slot[part["ids"]]
            for name in GATHERED:
                getattr(p, name)[ids] = part[name]
            if "n_previous" in part:
                self.n_start[ids] = part["n_previous"]
            if "fluid_count" in part:
                self.fluid_counts[ids] = part["fluid_count"]
        self.host_gathers += 1
        if any(part is not None and "fluid_count" in part for part in parts):
            self.fluid_counts_step = self.step_index
        if self.needs_start_density and any(part is not None and "n_previous" in part
                                            for part in parts):
            self.n_previous = self.n_start  # only its presence matters (see Stepper.step)
        self._host_current = True

    # ------------------------------------------------------------- records without a gather
    def watch(self, lower, upper, min_neighbours: int) -> None:
        """Rank 0, before the loop: the run's domain box (fluid outside it is counted) and
        the least fluid-neighbour count of the clean front; the ranks learn them with the
        next step's order."""
        self._watched = (np.asarray(lower, dtype=float), np.asarray(upper, dtype=float),
                         int(min_neighbours))

    def _statistics(self) -> None:
        """Rank 0, before the loop: the records of the state it holds (the start, or the
        checkpoint resumed from), from the whole set."""
        p = self.particles
        summary = fluid_summary(p.position, p.velocity, p.kind, p.pressure_raw, p.surface)
        lower, upper, _ = self._watched
        _, speed, outside = speed_and_outside(p.position, p.velocity, p.kind, lower, upper)
        self.statistics = (summary, float(speed), int(outside))
        self.instrument_sums = None  # the instruments read the whole set this once

    def fluid_summary(self) -> tuple:
        """diagnostics.fluid_summary of the state after the last step, reduced over ranks."""
        return self.statistics[0]

    def speed_and_outside(self) -> tuple[float, int]:
        """(largest fluid speed, fluid particles outside the watched box), over all ranks."""
        return self.statistics[1], self.statistics[2]

    def _reduce_records(self, local: dict, n_own: int) -> None:
        """After a step, on every rank: the diagnostics of its own particles and the
        instruments' partial sums, reduced to rank 0 (sums and maxima; a minimum as the
        maximum of its negative). Integer counts travel as doubles, exact below 2^53."""
        from mpi4py import MPI

        pos, vel = local["position"][:n_own], local["velocity"][:n_own]
        kind, raw = local["kind"][:n_own], local["pressure_raw"][:n_own]
        surface = local["surface"][:n_own]
        (count, front, pmin, pmax, neg, neg_inner, inner, umax, walls,
         neg_walls) = fluid_summary(pos, vel, kind, raw, surface)
        outside = 0
        if self._watched is not None:
            lower, upper, _ = self._watched
            _, _, outside = speed_and_outside(pos, vel, kind, lower, upper)
        sums = [np.array([count, neg, neg_inner, inner, walls, neg_walls, outside], float)]
        maxima = [np.array([front, -pmin, pmax, umax], float)]
        readings = self._readings
        instruments = self._counting  # (else rank 0 counts on its whole set, every step)
        if instruments:
            slots = self._slot[local["ids"][:n_own]]
            partial_sums, partial_maxima = readings.partials(
                pos, vel, kind, local["pressure"][:n_own], raw, local["fluid_count"][:n_own],
                self.moving, self.time, [mask[slots] for mask in readings.force_masks])
            sums.append(np.asarray(partial_sums, dtype=float))
            maxima.append(np.asarray(partial_maxima, dtype=float))
        sums, maxima = np.concatenate(sums), np.concatenate(maxima)
        total_sums = np.empty_like(sums) if self.rank == 0 else None
        total_maxima = np.empty_like(maxima) if self.rank == 0 else None
        self.comm.Reduce(sums, total_sums, op=MPI.SUM, root=0)
        self.comm.Reduce(maxima, total_maxima, op=MPI.MAX, root=0)
        if self.rank != 0:
            return
        c = total_sums[:7].astype(np.int64)
        front, pmin, pmax, umax = total_maxima[:4]
        summary = (int(c[0]), float(front), float(-pmin), float(pmax), int(c[1]), int(c[2]),
                   int(c[3]), float(umax), int(c[4]), int(c[5]))
        self.statistics = (summary, float(umax), int(c[6]))
        self.instrument_sums = ((self.step_index, total_sums[7:], total_maxima[4:])
                                if instruments else None)

    def sync_host(self) -> None:
        """Rank 0: bring its whole particle set up to date from the ranks (frames,
        checkpoints, the end of the run, an error message), unless it already is."""
        if self.rank != 0 or self._host_current:
            return
        self.comm.bcast("sync", root=0)
        self._gather()

    def _keep_backup(self) -> None:
        """At the start of a step, on every rank: a copy of its own particles as they are
        (:meth:`restore_backup` puts them back on rank 0 if the step fails). Before the
        first step rank 0 holds them all, and keeps a copy of its whole set instead."""
        if self._local is None:
            if self.rank != 0:
                self._backup = None
                return
            p = self.particles
            source = {name: getattr(p, name) for name in GATHERED}
            source["ids"] = p.ids
        else:
            n_own = self._halo.n_own
            source = {name: self._local[name][:n_own] for name in GATHERED + ("ids",)}
        backup = self._backup
        if backup is None or any(backup[k].shape != v.shape for k, v in source.items()):
            self._backup = {k: v.copy() for k, v in source.items()}
        else:
            for k, v in source.items():
                np.copyto(backup[k], v)

    def save_backup(self) -> None:
        """Rank 0, before a step (Simulation._save_backup): the ranks keep their particles
        as the step starts (:meth:`_keep_backup`); rank 0 notes the step and time."""
        self._backup_step = (self.step_index, self.time)

    def restore_backup(self) -> None:
        """Rank 0, after a failed step: its whole set takes the particles every rank kept
        before that step."""
        self.comm.bcast("restore", root=0)
        self._gather(self._backup)
        self.step_index, self.time = self._backup_step
