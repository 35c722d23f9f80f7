"""The time loop: steps, output writers, per-step diagnostics, callbacks and the run summary.

    sim = Simulation(load_case("dam-break"), output_dir="runs/dam-break")
    sim.callbacks.append(lambda sim, stats: ...)  # called after every step
    summary = sim.run()
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import time as _time
from pathlib import Path
from typing import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from .config import CaseConfig
from .diagnostics import diagnostics_row, speed_and_outside
from .errors import CaseError, RunInterrupted, SimulationError
from .geometry import ParticleArrays, build_geometry
from .instruments import Instruments
from .machine import usable_cores
from .output import (DiagnosticsWriter, HDF5Writer, PVTUWriter, VTUWriter, atomic_target,
                     write_json)
from .particles import DUMMY, FLUID, WALL, Particles
from .step import MovingBody, Stepper, StepStats

Callback = Callable[["Simulation", StepStats], None]


def prepare_output_dir(path: Path, force: bool) -> Path:
    """Check that ``path`` can receive a run before anything is written."""
    import tempfile

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CaseError(f"{path}: output path exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise CaseError(f"{path}: output directory is not empty (overwrite it with --force "
                        "on the command line, force=True in Python)")
    parent = path if path.exists() else next((p for p in path.parents if p.exists()), Path("."))
    if not parent.is_dir():
        raise CaseError(f"{path}: {parent} is not a directory")
    try:  # a real write test: permission bits do not stop root, a read-only disk does
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise CaseError(f"{path}: output directory is not writable ({err.strerror})") from None
    return path


# Below this many particles the compiled kernels run on one thread: thread start-up costs more
# than it saves, and on a small shared machine a spinning OpenMP team slows everything down.
PARALLEL_MIN_PARTICLES = 20_000


@functools.lru_cache(maxsize=None)
def release_freed_memory_promptly() -> None:
    """Ask glibc to serve every allocation above 1 MiB from its own mapping, returned to the
    system when freed. By default the threshold grows with the largest block freed so far,
    and the large temporaries of a multigrid setup then stay in the process heap: at a million
    particles that kept about 400 MB more resident after each rebuild. No effect elsewhere.
    Once per process: finding libc took 1-1.5 ms of every run, which each small case of a sweep
    paid."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    m_mmap_threshold, m_trim_threshold = -3, -1  # from <malloc.h>
    mallopt(m_mmap_threshold, 1 << 20)
    mallopt(m_trim_threshold, 1 << 20)


def busy_cores(interval: float = 0.15) -> float | None:
    """How many cores other processes keep busy now: the non-idle share of /proc/stat over
    ``interval`` seconds times the core count (this process idles meanwhile). None where
    /proc/stat cannot be read (not Linux)."""
    def sample():
        with open("/proc/stat") as handle:
            fields = [int(v) for v in handle.readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields[:8]), idle

    try:
        total0, idle0 = sample()
        _time.sleep(interval)
        total1, idle1 = sample()
    except (OSError, ValueError, IndexError):
        return None
    if total1 <= total0:
        return None
    return (1.0 - (idle1 - idle0) / (total1 - total0)) * (os.cpu_count() or 1)


def choose_threads(n_particles: int) -> tuple[int, str]:
    """Numba threads for a run and why: MPSFLOW_THREADS if set; 1 below
    PARALLEL_MIN_PARTICLES; else the cores other processes leave free, at least 1.

    Why the free cores: Numba's threads wait for each other at every parallel loop, so one
    thread on a core another process keeps busy stalls them all; measured on this 2-core
    machine with a second run busy, a 4,640-particle step took 246.9 ms on 2 threads against
    7.4 ms on 1 (issue 16)."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    env = os.environ.get("MPSFLOW_THREADS")
    if env:
        try:
            wanted = int(env)
        except ValueError:
            raise CaseError(f"MPSFLOW_THREADS={env!r}: expected a positive integer") from None
        if wanted < 1:
            raise CaseError(f"MPSFLOW_THREADS={env!r}: expected a positive integer")
        return min(wanted, most), "MPSFLOW_THREADS"
    if n_particles < PARALLEL_MIN_PARTICLES:
        return 1, f"fewer than {PARALLEL_MIN_PARTICLES} particles"
    cores = usable_cores()
    most = min(most, cores)
    busy = busy_cores() if most > 1 else None
    if busy is None:
        return most, f"{most} cores"
    free = max(1, min(most, int(round(cores - busy))))
    if free < most:
        return free, f"{cores - free} of {cores} cores busy with other processes"
    return most, f"{most} free cores"


def choose_rank_threads(n_particles: int) -> tuple[int, str]:
    """Numba threads for one of several MPI ranks: MPSFLOW_THREADS if set, else the cores
    shared out between the ranks on this node (the launcher's local rank count), at least
    1; 1 below PARALLEL_MIN_PARTICLES particles per rank."""
    import numba

    if os.environ.get("MPSFLOW_THREADS"):
        return choose_threads(n_particles)
    if n_particles < PARALLEL_MIN_PARTICLES:
        return 1, f"fewer than {PARALLEL_MIN_PARTICLES} particles per MPI rank"
    local = 1
    for name in ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS", "SLURM_NTASKS_PER_NODE"):
        value = os.environ.get(name, "")
        if value.isdigit():
            local = int(value)
            break
    cores = usable_cores()
    threads = max(1, min(numba.config.NUMBA_NUM_THREADS, cores // max(local, 1)))
    return threads, f"{cores} cores shared by {local} MPI ranks on this node"


class Simulation:
    """Runs one case; ``output_dir=None`` runs in memory without writing anything.

    ``keep_history`` keeps every diagnostics row and instrument reading in memory (``rows``,
    ``readings``); by default only for in-memory runs, so that a long run with outputs keeps a
    flat memory footprint (its history is on disk). ``resume=True`` continues the run stored in
    ``output_dir`` from its checkpoint.
    """

    def __init__(self, case: CaseConfig, output_dir: str | Path | None = None,
                 progress: bool = False, force: bool = False, keep_history: bool | None = None,
                 resume: bool = False, bodies: dict[str, ParticleArrays] | None = None,
                 motions: dict[str, object] | None = None, figure_process: bool = False):
        from .parallel import world

        # True: the figures are drawn by a second process while the run steps
        # (mpsflow.figure_worker), as `mpsflow run` asks. The default draws them in this
        # process after the run: a Python session or a sweep worker imports matplotlib once
        # for all its runs, where a figure process would import it again for each run.
        self.figure_process = figure_process

        self.comm = world()
        if self.comm is None:
            self._setup(case, output_dir, progress, force, keep_history, resume, bodies,
                        motions)
            return
        # Over MPI every rank builds the case; rank 0 alone writes, reads checkpoints and
        # shows progress. A set-up error on any rank stops every rank (none is left waiting).
        if self.comm.Get_rank() != 0:
            output_dir, resume, progress, keep_history = None, False, False, False
        error = None
        try:
            self._setup(case, output_dir, progress, force, keep_history, resume, bodies,
                        motions)
        except Exception as err:  # re-raised below, on this rank, once all ranks know
            error = err
        messages = self.comm.allgather(None if error is None else str(error))
        if error is not None:
            raise error
        failed = next(((r, m) for r, m in enumerate(messages) if m is not None), None)
        if failed is not None:
            raise CaseError(f"MPI rank {failed[0]}: {failed[1]}")

    def _setup(self, case, output_dir, progress, force, keep_history, resume, bodies,
               motions) -> None:
        self.case = case
        self.geometry = build_geometry(case, bodies)
        self.particles: Particles = self.geometry.particles
        moving = self._moving_bodies(motions or {})
        if case.device == "gpu":
            if self.comm is not None:
                raise CaseError("device = 'gpu' runs in one process: a GPU run over MPI "
                                "ranks is not built; run it without the MPI launcher")
            from .gpu.stepper import GpuStepper

            self.stepper = GpuStepper(case, self.particles, moving)
            self.threads, self.threads_reason = 1, "the step runs on the GPU"
        elif self.comm is None:
            self.stepper = Stepper(case, self.particles, moving)
            self.threads, self.threads_reason = choose_threads(self.particles.n)
        else:
            from .parallel.stepper import DistributedStepper

            self.stepper = DistributedStepper(case, self.particles, moving, self.comm)
            self.threads, self.threads_reason = choose_rank_threads(
                self.particles.n // self.comm.Get_size())
        self.resume_data = None
        if resume:
            if output_dir is None:
                raise CaseError("resume needs the run directory")
            from .checkpoint import CHECKPOINT, read_checkpoint, restore

            self.output_dir = Path(output_dir)
            self.resume_data = read_checkpoint(self.output_dir / CHECKPOINT)
        else:
            self.output_dir = (None if output_dir is None
                               else prepare_output_dir(Path(output_dir), force))
        self.progress = progress
        self.keep_history = (output_dir is None) if keep_history is None else keep_history
        self.callbacks: list[Callback] = []
        # Called with the simulation before every step: a Python user may move walls here.
        self.pre_step: list[Callable[["Simulation"], None]] = []
        self.rows: list[tuple] = []
        self.readings: list[dict] = []
        self.summary: dict = {}
        self._neg_sum = 0.0
        self._iter_sum = 0.0
        self._outside_max = 0
        self._stop_reason: str | None = None
        self._figures = None  # the figure process of this run (see _start_figures)
        # Wall time of the earlier segments of a resumed run, and when this segment's loop
        # started: the summary's speed is the whole run's steps over the whole run's time.
        self._wall_before = 0.0
        self._segment_start: float | None = None
        dt = case.time.dt
        every = max(1, int(round(case.output.interval / dt)))
        n_steps = case.n_steps
        frames = set(range(0, n_steps + 1, every))
        frames |= {int(round(t / dt)) for t in case.output.figure_times if t <= case.time.end_time}
        frames.add(n_steps)
        self.frame_steps = frames
        self.writers = []
        self.diagnostics = None
        if self.output_dir is not None:
            if case.output.vtu:  # over MPI ranks, one piece per rank and a .pvtu index
                self.writers.append(VTUWriter(self.output_dir) if self.comm is None
                                    else PVTUWriter(self.output_dir, self.stepper))
            if case.output.hdf5:  # over MPI ranks, a virtual dataset over the ranks' pieces
                self.writers.append(HDF5Writer(self.output_dir,
                                               None if self.comm is None else self.stepper))
            self.diagnostics = DiagnosticsWriter(self.output_dir)
            if not resume:
                check_disk_space(self.output_dir, self.particles.n, len(frames), case)
        self.instruments = Instruments(case, self.particles, self.output_dir)
        # The domain: the box of all particles, over the paths of the moving walls, open
        # upwards by its own height.
        lo = self.particles.position.min(axis=0)
        hi = self.particles.position.max(axis=0).copy()
        for body in self.stepper.moving:
            a, b = body.motion.envelope(body.reference, case.time.end_time)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        hi[-1] += hi[-1] - lo[-1]
        self.domain = (lo - case.particles.spacing, hi + case.particles.spacing)
        self._backup = None
        if self.resume_data is not None:
            restore(self, self.resume_data)

    def _moving_bodies(self, motions: dict[str, object]) -> list[MovingBody]:
        """The moving walls: motions of the case file, and motions given from Python
        (a :class:`~mpsflow.motion.RigidMotion`, e.g. from callables) for any wall body."""
        from .motion import RigidMotion

        case, built, out = self.case, self.geometry, []
        unknown = sorted(set(motions) - set(built.body_names))
        if unknown:
            raise CaseError(f"motions: no body named {unknown[0]!r} (bodies: "
                            f"{', '.join(built.body_names)})")
        for name in built.body_names:
            body = case.geometry.bodies.get(name)
            motion = motions.get(name)
            if motion is None and body is not None and body.motion is not None:
                motion = RigidMotion(body.motion, case.dim)
            if motion is None:
                continue
            if not isinstance(motion, RigidMotion):
                raise CaseError(f"motions.{name}: expected a mpsflow.motion.RigidMotion")
            motion.check_covers(case.time.end_time, f"geometry.bodies.{name}.motion")
            index = built.body_index(name)
            if np.any(self.particles.kind[index] == FLUID):
                raise CaseError(f"geometry.bodies.{name}: only wall bodies can move")
            moving = MovingBody(name, index, self.particles.position[index].copy(), motion)
            moving.move(self.particles.position, self.particles.velocity, 0.0)
            out.append(moving)
        return out

    def body(self, name: str) -> np.ndarray:
        """Indices of the particles of body ``name`` (for pre_step hooks and analysis)."""
        return self.geometry.body_index(name)

    @property
    def time(self) -> float:
        return self.stepper.time

    @property
    def step_index(self) -> int:
        return self.stepper.step_index

    # -------------------------------------------------------------- summary aggregates
    def aggregates_vector(self) -> list[float]:
        return [self._neg_sum, self._iter_sum, float(self._outside_max), self.wall_time()]

    def set_aggregates(self, values) -> None:
        values = [float(v) for v in values]
        self._neg_sum, self._iter_sum, outside = values[:3]
        self._outside_max = int(outside)
        # Checkpoints written before 0.3 hold no wall time: the resumed speed then covers only
        # the resumed steps (see _summary).
        self._wall_before = values[3] if len(values) > 3 else float("nan")

    def wall_time(self) -> float:
        """Wall-clock seconds of the time loop so far, over every segment of a resumed run."""
        running = (_time.perf_counter() - self._segment_start
                   if self._segment_start is not None else 0.0)
        return self._wall_before + running

    @property
    def finished(self) -> bool:
        """True when a resumed run's checkpoint is already at the case's end."""
        return (self.resume_data is not None and self.resume_data["step"] >= self.case.n_steps
                and self.output_dir is not None and (self.output_dir / "summary.json").is_file())

    def request_stop(self, reason: str) -> None:
        """Stop cleanly after the step in progress: checkpoint, then raise RunInterrupted (what
        SIGINT and SIGTERM do; a callback may call it too)."""
        self._stop_reason = reason

    def _sync_host(self) -> None:
        """Bring the host particle arrays up to date (a GPU step keeps its state on the
        device between the steps that need them on the host)."""
        if hasattr(self.stepper, "sync_host") and not self.stepper.host_every_step:
            self.stepper.sync_host()

    def _write_frame(self) -> None:
        # (the VTU pieces of MPI ranks are written by the ranks from their own particles)
        if self._figures is not None or any(getattr(w, "reads_host", True)
                                            for w in self.writers):
            self._sync_host()
        for w in self.writers:
            w.frame(self)
        figures = self._figures
        if figures is not None and figures.wants(self.step_index):
            from .output import frame_fields

            figures.frame(self.step_index, self.time, frame_fields(self.particles))

    def _start_figures(self, resume_step: int | None):
        """The figure process of a fresh single-process run with figures, where
        ``figure_process`` asks for it (:mod:`mpsflow.figure_worker`); None where the figures
        are drawn at the end instead: a resumed run (its first frames are on disk only), MPI,
        or MPSFLOW_FIGURE_PROCESS=0."""
        case = self.case
        if (self.output_dir is None or not case.output.figures or resume_step is not None
                or self.comm is not None or not self.figure_process):
            return None
        from .figure_worker import FigureProcess, enabled

        if not enabled():
            return None

        try:
            return FigureProcess(self.output_dir, case.particles.spacing, self.frame_steps,
                                 case.time.dt, case.output.figure_times)
        except OSError:  # no process could start: draw at the end
            return None

    def checkpoint(self) -> Path | None:
        if self.output_dir is None:
            return None
        from .checkpoint import write_checkpoint

        self._sync_host()
        for w in (self.diagnostics, self.instruments):
            if w is not None:
                w.flush()
        for w in self.writers:
            if hasattr(w, "sync"):
                w.sync(self)
        return write_checkpoint(self)

    # -------------------------------------------------------------- the loop
    def run(self) -> dict:
        """Run to the case's end time and return the summary. A resumed run that is already
        finished changes nothing and returns the summary it wrote (see :attr:`finished`).
        Over MPI, rank 0 runs the loop and returns the summary; the other ranks take the
        steps it asks for and return an empty dict."""
        if self.pre_step and self.case.device == "gpu":
            raise CaseError("pre_step hooks change the host copy of the particles only: they "
                            "do not run with device = 'gpu' (callbacks do, after each step)")
        if self.comm is None:
            return self._run()
        if self.pre_step:  # every rank runs the same script: every rank refuses alike
            raise CaseError("pre_step hooks change rank 0's copy of the particles only: they "
                            "do not run over MPI ranks (callbacks do, on rank 0)")
        if self.comm.Get_rank() != 0:
            import numba

            numba.set_num_threads(self.threads)
            with threadpool_limits(limits=1, user_api="blas"):
                self.stepper.serve()
            return {}
        try:
            return self._run()
        finally:
            self.stepper.finish()

    def _run(self) -> dict:
        try:
            return self._run_steps()
        finally:
            if self._figures is not None:  # stopped or failed: no more figures
                self._figures.abandon()
                self._figures = None

    def _run_steps(self) -> dict:
        import json

        case = self.case
        out = self.output_dir
        n_steps = case.n_steps
        resume_step = self.resume_data["step"] if self.resume_data is not None else None
        if resume_step is not None and resume_step > n_steps:
            raise CaseError(f"{out}: the checkpoint (step {resume_step}) is past the end "
                            f"(step {n_steps}); raise time.end_time to continue")
        if self.finished:
            self.summary = json.loads((out / "summary.json").read_text())
            return self.summary
        import numba

        numba.set_num_threads(self.threads)
        release_freed_memory_promptly()
        # One BLAS thread: on a small shared machine threaded BLAS makes the solver's many
        # small vector operations far slower (see DEVELOPERS.md).
        with threadpool_limits(limits=1, user_api="blas"), contextlib.ExitStack() as stack, \
                _stop_signals(self):
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                atomic_write_text(out / "case.toml", case.to_toml())
                for w in [*self.writers, self.diagnostics, self.instruments]:
                    w.open(self, resume_step) if resume_step is not None else w.open(self)
                    stack.callback(w.close, self)
                self._figures = self._start_figures(resume_step)
            if hasattr(self.stepper, "watch"):  # the GPU step's device-side statistics
                lo, hi = self.domain
                self.stepper.watch(lo, hi, case.instruments.min_neighbours)
                # a callback reads the particles unless it says it does not
                callbacks_read = any(getattr(cb, "reads_particles", True)
                                     for cb in self.callbacks)
                # (over MPI ranks the stepper reduces the instruments' sums itself)
                instruments_read = (self.instruments.reads_particles
                                    and not getattr(self.stepper, "reduces_instruments", False))
                self.stepper.host_every_step = bool(
                    callbacks_read or instruments_read or not self.stepper._counting)
                self.stepper._statistics()
            if resume_step is None:
                if out is not None:
                    self._write_frame()
                self._record(StepStats(step=0, time=0.0))
            bar = stack.enter_context(_progress(n_steps, case.time.dt, self.progress,
                                                start=self.step_index))
            self._segment_start = _time.perf_counter()
            last_checkpoint = _time.perf_counter()
            every = case.output.checkpoint_every
            minutes = case.output.checkpoint_minutes
            while self.step_index < n_steps:
                self._save_backup()
                for hook in self.pre_step:
                    hook(self)
                try:
                    stats = self.stepper.step()
                    self._check_step(stats)
                except SimulationError:
                    self._restore_backup()
                    self.checkpoint()
                    raise
                self._record(stats)
                if out is not None and self.step_index in self.frame_steps:
                    self._write_frame()
                for cb in self.callbacks:
                    cb(self, stats)
                bar(self.step_index, self.time)
                now = _time.perf_counter()
                if out is not None and ((every and self.step_index % every == 0)
                                        or (minutes and now - last_checkpoint > 60 * minutes)):
                    self.checkpoint()
                    last_checkpoint = now
                if self._stop_reason is not None:
                    self.checkpoint()
                    raise RunInterrupted(
                        f"stopped by {self._stop_reason} after step {self.step_index} "
                        f"(t = {self.time:.6g} s); resume with: mpsflow run --resume {out}"
                        if out is not None else
                        f"stopped by {self._stop_reason} after step {self.step_index}")
            segment = _time.perf_counter() - self._segment_start
            self._sync_host()
            if out is not None:
                self.checkpoint()
        self.summary = self._summary(segment)
        if out is not None:
            write_json(out / "summary.json", self.summary)
            figures, self._figures = self._figures, None
            drawn = figures is not None and figures.finish()
            if case.output.figures and not drawn:
                from .plotting import plot_run
                plot_run(out)
        return self.summary

    def _save_backup(self) -> None:
        """Copy the mutable state into preallocated buffers (the last good state)."""
        p, st = self.particles, self.stepper
        if hasattr(st, "save_backup"):  # kept on the device
            st.save_backup()
            return
        if self._backup is None:
            self._backup = {"position": p.position.copy(), "velocity": p.velocity.copy(),
                            "pressure": p.pressure.copy(), "pressure_raw": p.pressure_raw.copy(),
                            "number_density": p.number_density.copy(),
                            "surface": p.surface.copy()}
        for name, buf in self._backup.items():
            np.copyto(buf, getattr(p, name))
        self._backup_step = (st.step_index, st.time)

    def _restore_backup(self) -> None:
        p, st = self.particles, self.stepper
        if hasattr(st, "restore_backup"):
            st.restore_backup()
            return
        for name, buf in self._backup.items():
            np.copyto(getattr(p, name), buf)
        st.step_index, st.time = self._backup_step

    def _check_step(self, stats: StepStats) -> None:
        """Stop on a Courant number above the case's limit; count particles out of the domain."""
        p, case = self.particles, self.case
        lo, hi = self.domain
        device = hasattr(self.stepper, "speed_and_outside")
        if device:  # the GPU step's statistics; the host copy only for the message
            speed, outside = self.stepper.speed_and_outside()
            fastest = 0 if p.count(FLUID) else -1
            if speed * case.time.dt / case.particles.spacing > case.time.courant_limit:
                self._sync_host()
                fastest, speed, outside = speed_and_outside(
                    p.position, p.velocity, p.kind, np.asarray(lo, float),
                    np.asarray(hi, float))
        else:
            fastest, speed, outside = speed_and_outside(
                p.position, p.velocity, p.kind, np.asarray(lo, float), np.asarray(hi, float))
        if fastest >= 0:
            courant = speed * case.time.dt / case.particles.spacing
            if courant > case.time.courant_limit:
                raise SimulationError(
                    f"step {stats.step} (t = {stats.time:.6g} s): Courant number {courant:.6g} "
                    f"above time.courant_limit = {case.time.courant_limit:.6g} (particle "
                    f"{int(p.ids[fastest])}, |u| = {speed:.3g} m/s); reduce time.dt")
        stats.outside = int(outside)
        self._outside_max = max(self._outside_max, stats.outside)

    def _record(self, stats: StepStats) -> None:
        summary = (self.stepper.fluid_summary() if hasattr(self.stepper, "fluid_summary")
                   else None)
        row = diagnostics_row(self.particles, stats, self.case.time.dt,
                              self.case.particles.spacing, summary)
        if stats.step > 0:
            self._neg_sum += row[6]
            self._iter_sum += row[7]
        reading = self.instruments.record(self)
        if self.keep_history:
            self.rows.append(row)
            self.readings.append(reading)
        else:
            self.rows[:] = [row]
            self.readings[:] = [reading]
        if self.diagnostics is not None:
            self.diagnostics.row(row)

    def _summary(self, segment: float) -> dict:
        p, d = self.particles, self.stepper.derived
        steps = self.step_index
        segment_steps = steps - (self.resume_data["step"] if self.resume_data else 0)
        wall = self._wall_before + segment
        if not math.isfinite(wall):  # resumed from a checkpoint without the earlier time
            wall, steps_timed = segment, segment_steps
        else:
            steps_timed = steps
        last = self.rows[-1] if self.rows else None
        return {
            "case": self.case.name,
            "n_fluid": p.count(FLUID),
            "n_wall": p.count(WALL),
            "n_dummy": p.count(DUMMY),
            "steps": steps,
            "end_time": self.time,
            "wall_time_s": wall,
            "resumed_from_step": self.resume_data["step"] if self.resume_data else None,
            "seconds_per_step": wall / steps_timed if steps_timed else 0.0,
            "particle_steps_per_s": p.n * steps_timed / wall if wall > 0 else 0.0,
            "ppe_iterations_mean": self._iter_sum / steps if steps else 0.0,
            "neg_frac_mean": self._neg_sum / steps if steps else 0.0,
            "neg_frac_final": float(last[6]) if last is not None else 0.0,
            "fluid_outside_domain_max": self._outside_max,
            "n0_number_density": d.n0_number_density,
            "n0_gradient": d.n0_gradient,
            "n0_laplacian": d.n0_laplacian,
            "lambda": d.lam,
            "boundary_layers": d.boundary_layers,
            "courant_estimate": d.courant_estimate,
            "neighbour_builds": self.stepper.neighbors.builds,
            "ppe_hierarchy_builds": (self.stepper.pressure_solver.multigrid.builds
                                     if self.stepper.pressure_solver.multigrid else 0),
            "threads": self.threads,
            "threads_reason": self.threads_reason,
            "mpi_ranks": 1 if self.comm is None else self.comm.Get_size(),
            "device": self.case.device,
            **({} if self.case.device != "gpu" else {
                "gpu_simulated": self.stepper.simulated,
                "gpu_bytes_per_particle": self.stepper.device_bytes() / max(p.n, 1)}),
            **({} if self.comm is None else {
                "mpi_decompositions": self.stepper.decompositions,
                "mpi_neighbour_builds_rank0": self.stepper.local_builds,
                "mpi_ghosts_rank0": self.stepper.last_ghosts,
                "mpi_host_gathers": self.stepper.host_gathers}),
            "timings_s": {k: round(v, 4) for k, v in self.stepper.timings.items()},
        }


def atomic_write_text(path: Path, text: str) -> None:
    with atomic_target(Path(path)) as tmp:
        tmp.write_text(text)


def check_disk_space(directory: Path, n_particles: int, n_frames: int, case: CaseConfig) -> None:
    """Refuse to start a run whose frames would not fit on the disk."""
    import shutil

    per_frame = n_particles * (8 * 2 * case.dim + 8 * 3 + 2)
    estimate = n_frames * per_frame * ((1 if case.output.hdf5 else 0)
                                       + (1.3 if case.output.vtu else 0)) + 2 * per_frame
    parent = next((p for p in [directory, *directory.parents] if p.exists()), Path("."))
    free = shutil.disk_usage(parent).free
    if estimate > 0.9 * free:
        raise CaseError(f"{directory}: not enough free disk space for the run's outputs "
                        f"(about {estimate / 1e6:.0f} MB needed, {free / 1e6:.0f} MB free)")


@contextlib.contextmanager
def _stop_signals(sim: "Simulation"):
    """SIGINT/SIGTERM set a flag: the step in progress finishes, then the run stops cleanly."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        sim.request_stop(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _progress(n_steps: int, dt: float, enabled: bool, start: int = 0):
    """A rich progress bar showing step, simulated time, s/step and ETA; no-op when disabled."""
    if not enabled:
        yield lambda step, t: None
        return
    from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    columns = (TextColumn("[bold]step {task.completed:>7.0f}/{task.total:.0f}"), BarColumn(),
               TextColumn("t = {task.fields[t]:.4f} s"),
               TextColumn("{task.fields[rate]:.2e} s/step"), TextColumn("ETA"),
               TimeRemainingColumn(), TimeElapsedColumn())
    progress = Progress(*columns, transient=False)
    task = progress.add_task("run", total=n_steps, t=start * dt, rate=0.0, completed=start)
    first = start
    start = _time.perf_counter()
    last = [0.0]
    with progress:
        def update(step: int, t: float) -> None:
            now = _time.perf_counter()
            if now - last[0] < 0.1 and step < n_steps:
                return
            last[0] = now
            rate = (now - start) / (step - first) if step > first else 0.0
            progress.update(task, completed=step, t=t, rate=rate)

        yield update


def run_case(case: CaseConfig, output_dir: str | Path | None = None, progress: bool = False,
             force: bool = False, resume: bool = False,
             bodies: dict[str, ParticleArrays] | None = None,
             motions: dict[str, object] | None = None) -> dict:
    """Run a case and return its summary (the Python counterpart of ``mpsflow run``)."""
    return Simulation(case, output_dir=output_dir, progress=progress, force=force,
                      resume=resume, bodies=bodies, motions=motions).run()
