"""The time loop: steps, output writers, per-step diagnostics, callbacks and the run summary.

    sim = Simulation(load_case("dam-break"), output_dir="runs/dam-break")
    sim.callbacks.append(lambda sim, stats: ...)  # called after every step
    summary = sim.run()
"""

from __future__ import annotations

import contextlib
import math
import os
import time as _time
from pathlib import Path
from typing import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from .config import CaseConfig
from .diagnostics import diagnostics_row
from .errors import CaseError, MPSFlowError
from .geometry import build_particles
from .instruments import Instruments
from .output import DiagnosticsWriter, HDF5Writer, VTUWriter, write_json
from .particles import DUMMY, FLUID, WALL, Particles
from .step import Stepper, StepStats

Callback = Callable[["Simulation", StepStats], None]


def prepare_output_dir(path: Path, force: bool) -> Path:
    """Check that ``path`` can receive a run before anything is written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CaseError(f"{path}: output path exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise CaseError(f"{path}: output directory is not empty (use --force to overwrite)")
    parent = path if path.exists() else next((p for p in path.parents if p.exists()), Path("."))
    if not os.access(parent, os.W_OK):
        raise CaseError(f"{path}: output directory is not writable")
    return path


# Below this many particles the compiled kernels run on one thread: thread start-up costs more
# than it saves, and on a small shared machine a spinning OpenMP team slows everything down.
PARALLEL_MIN_PARTICLES = 20_000


def choose_threads(n_particles: int) -> int:
    """Numba threads for a run: MPSFLOW_THREADS if set, else 1 for small runs, else all."""
    import numba

    env = os.environ.get("MPSFLOW_THREADS")
    if env:
        try:
            wanted = int(env)
        except ValueError:
            raise CaseError(f"MPSFLOW_THREADS={env!r}: expected a positive integer") from None
        if wanted < 1:
            raise CaseError(f"MPSFLOW_THREADS={env!r}: expected a positive integer")
        return min(wanted, numba.config.NUMBA_NUM_THREADS)
    if n_particles < PARALLEL_MIN_PARTICLES:
        return 1
    return numba.config.NUMBA_NUM_THREADS


class Simulation:
    """Runs one case; ``output_dir=None`` runs in memory without writing anything."""

    def __init__(self, case: CaseConfig, output_dir: str | Path | None = None,
                 progress: bool = False, force: bool = False):
        self.case = case
        self.particles: Particles = build_particles(case)
        self.stepper = Stepper(case, self.particles)
        self.threads = choose_threads(self.particles.n)
        self.output_dir = None if output_dir is None else prepare_output_dir(Path(output_dir),
                                                                              force)
        self.progress = progress
        self.callbacks: list[Callback] = []
        self.rows: list[tuple] = []
        self.summary: dict = {}
        dt = case.time.dt
        every = max(1, int(round(case.output.interval / dt)))
        n_steps = case.n_steps
        frames = set(range(0, n_steps + 1, every))
        frames |= {int(round(t / dt)) for t in case.output.figure_times if t <= case.time.end_time}
        frames.add(n_steps)
        self.frame_steps = frames
        self.writers = []
        if self.output_dir is not None:
            if case.output.vtu:
                self.writers.append(VTUWriter(self.output_dir))
            if case.output.hdf5:
                self.writers.append(HDF5Writer(self.output_dir))
            self.diagnostics = DiagnosticsWriter(self.output_dir)
        else:
            self.diagnostics = None
        self.instruments = Instruments(case, self.particles, self.output_dir)
        self.readings: list[dict] = []

    @property
    def time(self) -> float:
        return self.stepper.time

    @property
    def step_index(self) -> int:
        return self.stepper.step_index

    def _write_frame(self) -> None:
        for w in self.writers:
            w.frame(self)

    def run(self) -> dict:
        case = self.case
        out = self.output_dir
        n_steps = case.n_steps
        # One BLAS thread: on a small shared machine threaded BLAS makes the solver's many
        # small vector operations far slower (see DEVELOPERS.md).
        import numba

        numba.set_num_threads(self.threads)
        with threadpool_limits(limits=1, user_api="blas"), contextlib.ExitStack() as stack:
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                (out / "case.toml").write_text(case.to_toml())
                for w in [*self.writers, self.diagnostics, self.instruments]:
                    w.open(self)
                    stack.callback(w.close, self)
                self._write_frame()
            initial = StepStats(step=0, time=0.0)
            self._record(initial)
            bar = stack.enter_context(_progress(n_steps, case.time.dt, self.progress))
            start = _time.perf_counter()
            for _ in range(n_steps):
                stats = self.stepper.step()
                self._record(stats)
                if self.step_index in self.frame_steps and out is not None:
                    self._write_frame()
                for cb in self.callbacks:
                    cb(self, stats)
                bar(self.step_index, self.time)
            wall = _time.perf_counter() - start
        self.summary = self._summary(wall)
        if out is not None:
            write_json(out / "summary.json", self.summary)
            if case.output.figures and case.output.hdf5:
                from .plotting import plot_run
                plot_run(out)
        return self.summary

    def _record(self, stats: StepStats) -> None:
        row = diagnostics_row(self.particles, stats, self.case.time.dt, self.case.particles.spacing)
        self.rows.append(row)
        if self.diagnostics is not None:
            self.diagnostics.row(row)
        self.readings.append(self.instruments.record(self))

    def _summary(self, wall: float) -> dict:
        p, d = self.particles, self.stepper.derived
        steps = self.step_index
        neg = np.array([r[6] for r in self.rows[1:]]) if len(self.rows) > 1 else np.zeros(1)
        iters = np.array([r[7] for r in self.rows[1:]]) if len(self.rows) > 1 else np.zeros(1)
        return {
            "case": self.case.name,
            "n_fluid": p.count(FLUID),
            "n_wall": p.count(WALL),
            "n_dummy": p.count(DUMMY),
            "steps": steps,
            "end_time": self.time,
            "wall_time_s": wall,
            "seconds_per_step": wall / steps if steps else 0.0,
            "particle_steps_per_s": p.n * steps / wall if wall > 0 else 0.0,
            "ppe_iterations_mean": float(iters.mean()),
            "neg_frac_mean": float(neg.mean()),
            "neg_frac_final": float(neg[-1]),
            "n0_number_density": d.n0_number_density,
            "n0_gradient": d.n0_gradient,
            "n0_laplacian": d.n0_laplacian,
            "lambda": d.lam,
            "boundary_layers": d.boundary_layers,
            "courant_estimate": d.courant_estimate,
            "neighbour_builds": self.stepper.neighbors.builds,
            "threads": self.threads,
            "timings_s": {k: round(v, 4) for k, v in self.stepper.timings.items()},
        }


@contextlib.contextmanager
def _progress(n_steps: int, dt: float, enabled: bool):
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
    task = progress.add_task("run", total=n_steps, t=0.0, rate=0.0)
    start = _time.perf_counter()
    last = [0.0]
    with progress:
        def update(step: int, t: float) -> None:
            now = _time.perf_counter()
            if now - last[0] < 0.1 and step < n_steps:
                return
            last[0] = now
            rate = (now - start) / step if step else 0.0
            progress.update(task, completed=step, t=t, rate=rate)

        yield update


def run_case(case: CaseConfig, output_dir: str | Path | None = None, progress: bool = False,
             force: bool = False) -> dict:
    """Run a case and return its summary (the Python counterpart of ``mpsflow run``)."""
    return Simulation(case, output_dir=output_dir, progress=progress, force=force).run()
