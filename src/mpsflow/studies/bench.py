"""Benchmark harness: ``mpsflow bench [--sizes ...] [--threads 1,2] --out DIR``.

The paper's dam break at several particle spacings, plus a case of about a million particles
(a 2.5 m x 0.625 m column in a tank 8 m long, l0 = 1.25 mm: 10^6 fluid particles, selected by
the size name ``1m``), and the 3D dam break (``3d:L``, ``3d-1m``). Each (size, thread count)
runs in its own process, so that its peak memory is its own. A run does a few warm-up steps
(Numba compilation is cached beforehand), then times every step of a fixed number of steps.

Per row: particles, ms per step (mean over the timed steps, so that multigrid rebuilds count,
and the median), particle-steps per second, peak resident memory, bytes per particle (see
:func:`particle_bytes`), PPE iterations per step, hierarchy builds, and the share of the step
spent in neighbour search, PPE assembly, PPE solve and the rest. Results go to ``bench.json``
and ``bench.md``. Timings are measurements of this machine, never assertions of the test suite.

``run_compare`` (``mpsflow bench --compare-mpsbasic PATH``) times the same dam break in
MPS-Basic (https://github.com/MPS-Basic/MPS-Basic, C++) beside mpsflow, size by size in one run,
and adds the side-by-side table. MPS-Basic is not part of this project: it is built from a
checkout the user gives (:func:`build_mpsbasic`, ``benchmarks/mpsbasic_build.py``). Facts about
it are cited by file, read at commit ``MPSBASIC_COMMIT``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..errors import CaseError

DEFAULT_SIZES = ["0.025", "0.0125", "0.00625", "0.003125", "0.0015625", "1m"]
MILLION = {"particles.spacing": 0.00125, "geometry.bodies.tank.size": [8.0, 0.7],
           "geometry.bodies.water.upper": [2.5, 0.625]}  # 2000 x 500 fluid particles
# 3D: the case dam-break-3d (column 0.25 x 0.25 x 0.5 m in a 1.0 x 0.25 x 0.6 m tank). "3d:L"
# is that case at spacing L (3d:0.01 has 109,346 particles); "3d-1m" widens the tank and
# column across (y) to 1.0 m at l0 = 0.006: 958,002 particles, 564,898 of them fluid.
MILLION_3D = {"particles.spacing": 0.006, "geometry.bodies.tank.size": [1.0, 1.0, 0.6],
              "geometry.bodies.water.upper": [0.25, 1.0, 0.5]}


BENCH_COMPRESSIBILITY = 0.45e-9  # 1/Pa, mps.c's COMPRESSIBILITY (mps-notes section 1.6)


def paper_courant_dt(spacing: float) -> float:
    """Delta t proportional to l0, 0.001 s at 0.025 m: the Courant number of the paper's case at
    any spacing (the benchmark sizes, the fine dam break of issue 13)."""
    return 0.001 * spacing / 0.025


def case_overrides(size: str) -> tuple[str, dict]:
    """(built-in case, overrides) of a benchmark size."""
    if size == "1m":
        case, base = "dam-break", dict(MILLION)
    elif size == "3d-1m":
        case, base = "dam-break-3d", dict(MILLION_3D)
    elif size.startswith("3d:"):
        case, base = "dam-break-3d", {"particles.spacing": float(size[3:])}
    else:
        case, base = "dam-break", {"particles.spacing": float(size)}
    spacing = base["particles.spacing"]
    # Keep the Courant number of the paper's case: dt proportional to l0 (0.001 s at 0.025 m).
    # The compressibility of mps.c (and of MPS-Basic, the reference of the speed targets):
    # with kappa = 0 the wide million-particle column diverges within 30 steps (its pressure
    # oscillates from step to step from the start; measured here, with the solver before and
    # after the optimisation alike), and so does the paper's column at l0 <= 0.78 mm.
    return case, {**base, "time.dt": paper_courant_dt(spacing), "output.figures": False,
                  "scheme.compressibility": BENCH_COMPRESSIBILITY}


def mpi_benchmark_setup(args, tool: str) -> tuple[str, str, dict]:
    """(launcher, case name, overrides) of an MPI benchmark's command line (``--python``,
    ``--mpiexec``, ``--size``, ``--method``): benchmarks/mpi_scaling.py, mpi_profile.py."""
    import sys

    from ..parallel import find_launcher

    mpiexec = find_launcher(args.python, args.mpiexec)
    if mpiexec is None:
        sys.exit(f"{tool}: no mpiexec found (pip install \"mpsflow[mpi]\")")
    name, overrides = case_overrides(args.size)
    overrides["solver.mpi_method"] = args.method
    if getattr(args, "precision", None):  # solver.cycle_precision, on every rank count
        overrides["solver.cycle_precision"] = args.precision
    return mpiexec, name, overrides


def captured_ppe(size: str, steps: int = 3, with_positions: bool = False):
    """(case, PPE system, right-hand side) of benchmark ``size`` after ``steps`` steps: the
    system its last step assembles, and b = A p from the run's raw pressure, so that a solve
    from zero has a known answer; ``with_positions`` adds the positions of the rows'
    particles (to cut the rows into slabs as the ranks do). For the solver benchmarks (benchmarks/thread_ceiling.py,
    amg_strength_3d.py, amg_aggregation_3d.py); it runs on the current Numba thread count."""
    from ..config import load_case
    from ..pressure import assemble_ppe
    from ..simulation import Simulation

    name, overrides = case_overrides(size)
    case = load_case(name, {**overrides, "time.end_time": steps * overrides["time.dt"],
                            "output.hdf5": False})
    sim = Simulation(case)
    sim.run()
    st, p, d = sim.stepper, sim.particles, sim.stepper.derived
    nl = st.neighbors.update(p.position)
    system = assemble_ppe(p.position, p.kind, p.surface, nl.indptr, nl.indices,
                          d.re_laplacian, d.n0_laplacian, d.lam, case.physics.density,
                          case.scheme.compressibility, case.time.dt, st.rows,
                          laplacian=case.scheme.laplacian, spacing=d.spacing)
    b = system.csr.to_scipy() @ p.pressure_raw[system.particle]
    if with_positions:
        return case, system, b, p.position[system.particle]
    return case, system, b


class StepClock:
    """A Simulation callback for the benchmark workers: the wall time of every step after
    ``warmup`` steps, their PPE iterations, and at the warm-up's end the CPU time, the phase
    timers and the preconditioner build count (``marks``)."""

    # It reads the stepper's timers and the step's statistics, not the particles: a GPU run
    # need not copy them to the host every step for it (Simulation._run).
    reads_particles = False

    def __init__(self, warmup: int):
        self.warmup = warmup
        self.times: list[float] = []
        self.iterations: list[int] = []
        self.marks: dict = {}

    def __call__(self, sim, stats) -> None:
        now = time.perf_counter()
        if stats.step == self.warmup:
            self.marks.update(t=now, cpu=time.process_time(),
                              phases=dict(sim.stepper.timings),
                              builds=hierarchy_builds(sim))
        elif stats.step > self.warmup:
            self.times.append(now - self.marks.setdefault("last", self.marks["t"]))
            self.marks["last"] = now
            self.iterations.append(stats.ppe_iterations)


def hierarchy_builds(sim) -> int:
    """Multigrid hierarchies built so far (0 for the GPU step: its CG is Jacobi-preconditioned)."""
    multigrid = sim.stepper.pressure_solver.multigrid
    return multigrid.builds if multigrid is not None else 0


def timed_simulation(argv: list[str]):
    """A worker's run from its arguments (the case as JSON [name, overrides], warm-up and
    timed steps): (simulation, case, clock), the clock attached, the run not started."""
    from .. import Simulation, load_case

    name, overrides = json.loads(argv[1])
    warmup, steps = int(argv[2]), int(argv[3])
    case = load_case(name, {**overrides,
                            "time.end_time": (warmup + steps) * overrides["time.dt"]})
    sim = Simulation(case)
    clock = StepClock(warmup)
    sim.callbacks.append(clock)
    return sim, case, clock


_WORKER = r"""
import json, resource, sys, time
import numpy as np
from mpsflow.studies.bench import hierarchy_builds, timed_simulation
sim, case, clock = timed_simulation(sys.argv)
times, iters, marks = clock.times, clock.iterations, clock.marks
sim.run()
cpu = time.process_time() - marks["cpu"]  # all threads of the process, from step `warmup` on
total = sum(times)
phases = {k: v - marks["phases"][k] for k, v in sim.stepper.timings.items()}
peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"particles": sim.particles.n, "fluid": sim.particles.count(0),
                  "dim": case.dim,
                  "ms_per_step": 1000 * total / len(times),
                  "ms_per_step_median": 1000 * float(np.median(times)),
                  "cpu_ms_per_step": 1000 * cpu / len(times),
                  "particle_steps_per_s": sim.particles.n * len(times) / total,
                  "peak_rss_mb": peak_kb / 1024,
                  "ppe_iterations": float(np.mean(iters)), "threads": sim.threads,
                  "hierarchy_builds": hierarchy_builds(sim) - marks["builds"],
                  "steps": len(times), "device": case.device,
                  "device_bytes_per_particle": (sim.stepper.device_bytes() / sim.particles.n
                                                if case.device == "gpu" else None),
                  "share_neighbours": phases["neighbors"] / total,
                  "share_ppe_assembly": phases["ppe_assembly"] / total,
                  "share_ppe_solve": phases["ppe_solve"] / total,
                  "share_rest": 1 - (phases["neighbors"] + phases["ppe_assembly"]
                                     + phases["ppe_solve"]) / total}))
"""


def run_one(size: str, threads: int, warmup: int, steps: int, timeout: float,
            case: tuple[str, dict] | None = None, device: str = "cpu") -> dict:
    """One worker process: ``size`` names the row; ``case`` (name, overrides) defaults to the
    benchmark case of that size; ``device`` "gpu" runs its step on the GPU."""
    env = dict(os.environ, MPSFLOW_THREADS=str(threads), NUMBA_NUM_THREADS=str(max(threads, 1)))
    case = case if case is not None else case_overrides(size)
    if device == "gpu":
        case = (case[0], {**case[1], "device": "gpu"})
    proc = subprocess.run([sys.executable, "-c", _WORKER, json.dumps(case),
                           str(warmup), str(steps)], capture_output=True, text=True, env=env,
                          timeout=timeout)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"size": size, "threads": threads, "error": tail}
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row.update(size=size, threads=threads if device == "cpu" else "GPU")
    return row


# Bytes per particle. The peak RSS of a worker is mostly the interpreter and its libraries
# (about 200 MB: Python, NumPy, SciPy, Numba's loaded kernels, PyAMG), so peak / particles
# measures the interpreter at small sizes (365,140 B at 584 particles). What the particles
# cost is the increment over a baseline worker of the same kind (same dimension and thread
# count, same steps) on a case of a few hundred particles. It is reported only where that
# increment is at least BASELINE_SHARE of the baseline's peak (about 21 MB). Below that it
# is small beside what is not the particles': the baseline's own peak moved by 0.4 MB over
# four runs here, its share of allocator pages and of arrays sized by the tank rather than
# the particles is unknown, and at 584 particles the increment was within that spread.
BASELINE_SIZES = {2: "0.05", 3: "3d:0.05"}  # 258 and 4,874 particles
BASELINE_SHARE = 0.10


def size_dim(size: str) -> int:
    return 3 if size.startswith("3d") else 2


def particle_bytes(peak_mb: float, particles: int, base_peak_mb: float,
                   base_particles: int) -> float | None:
    """Bytes per particle as the increment of peak RSS over the baseline worker, or None
    where the increment is below BASELINE_SHARE of the baseline's peak (not meaningful)."""
    extra_mb = peak_mb - base_peak_mb
    if particles <= base_particles or extra_mb < BASELINE_SHARE * base_peak_mb:
        return None
    return extra_mb * 1024 * 1024 / (particles - base_particles)


def add_particle_bytes(rows: list[dict], baselines: dict[tuple[int, int], dict]) -> None:
    """Set ``bytes_per_particle`` (None: not meaningful) and the baseline of each row."""
    for r in rows:
        base = baselines.get((r.get("dim", size_dim(r["size"])), r["threads"]))
        if "error" in r or base is None or "error" in base:
            continue
        r["baseline"] = {"size": base["size"], "particles": base["particles"],
                         "peak_rss_mb": base["peak_rss_mb"]}
        r["bytes_per_particle"] = particle_bytes(r["peak_rss_mb"], r["particles"],
                                                 base["peak_rss_mb"], base["particles"])


def run_baselines(sizes: list[str], threads: list[int], warmup: int, steps: int,
                  timeout: float) -> dict[tuple[int, int], dict]:
    out = {}
    for dim in sorted({size_dim(s) for s in sizes}):
        for t in threads:
            out[(dim, t)] = run_one(BASELINE_SIZES[dim], t, warmup, steps, timeout)
    return out


def run_bench(out: Path, sizes: list[str], threads: list[int], warmup: int = 3,
              steps: int = 20, timeout: float = 3600.0, progress=None,
              device: str = "cpu") -> list[dict]:
    """Each size on each thread count; with ``device`` "gpu", each size on the GPU too, after
    its CPU rows (the same case on both paths of one machine, in one run)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    baselines = run_baselines(sizes, threads, warmup, steps, timeout)
    rows = []
    for size in sizes:
        runs = [(t, "cpu") for t in threads] + ([(1, "gpu")] if device == "gpu" else [])
        for t, where in runs:
            rows.append(run_one(size, t, warmup, steps, timeout, device=where))
            if where == "cpu":
                add_particle_bytes(rows[-1:], baselines)
            if progress:
                progress(rows[-1])
            (out / "bench.json").write_text(json.dumps(rows, indent=2) + "\n")
    write_bench_table(out, rows)
    return rows


def _bench_lines(rows: list[dict]) -> list[str]:
    header = ["size", "dim", "threads", "particles", "ms/step", "median ms/step",
              "particle-steps/s", "peak RSS [MB]", "bytes/particle over baseline",
              "PPE it/step", "AMG builds", "neighbours", "PPE assembly", "PPE solve", "rest"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['size']} | | {r['threads']} | failed: {r['error']} |")
            continue
        per_particle = r.get("bytes_per_particle")
        on_device = r.get("device_bytes_per_particle")
        lines.append("| " + " | ".join([
            r["size"], str(r.get("dim", 2)), str(r["threads"]), str(r["particles"]),
            f"{r['ms_per_step']:.2f}", f"{r.get('ms_per_step_median', r['ms_per_step']):.2f}",
            f"{r['particle_steps_per_s']:.3g}", f"{r['peak_rss_mb']:.0f}",
            (f"device: {on_device:.0f}" if on_device is not None else
             "–" if per_particle is None else f"{per_particle:.0f}"),
            f"{r['ppe_iterations']:.1f}",
            f"{r.get('hierarchy_builds', '')}/{r.get('steps', '')}",
            *[f"{100 * r[k]:.0f} %" for k in ("share_neighbours", "share_ppe_assembly",
                                              "share_ppe_solve", "share_rest")]]) + " |")
    bases = sorted({(r["baseline"]["size"], r["baseline"]["particles"],
                     round(r["baseline"]["peak_rss_mb"]), r["threads"])
                    for r in rows if "baseline" in r})
    base_text = "; ".join(f"{s} ({n} particles, {t} thread(s)): {mb} MB"
                          for s, n, mb, t in bases)
    lines += ["", "ms/step: mean over the timed steps, multigrid rebuilds included; AMG builds: "
              "hierarchies built during the timed steps / timed steps; peak RSS: the whole "
              "worker process, interpreter and libraries included; bytes/particle over "
              "baseline: (peak RSS - peak RSS of a baseline worker of the same dimension and "
              "thread count on a small case) / (particles - its particles), shown (else –) "
              f"only where that increment is at least {100 * BASELINE_SHARE:.0f} % of the "
              "baseline's peak, below which what is not the particles' (the spread of the "
              "interpreter's own peak, allocator pages, arrays sized by the tank) is a large "
              f"part of it. Baselines: {base_text or 'none'}."]
    if any(r.get("threads") == "GPU" for r in rows):
        lines[-1] += (" Threads GPU: the step on the GPU (mpsflow.gpu); its bytes/particle "
                      "are those of the arrays it holds on the device.")
    return lines


def write_bench_table(out: Path, rows: list[dict], extra: list[str] | None = None) -> Path:
    path = Path(out) / "bench.md"
    path.write_text("\n".join(_bench_lines(rows) + (extra or [])) + "\n")
    return path


# ------------------------------------------------------------------ side by side with MPS-Basic

MPSBASIC_COMMIT = "334886fc8143f9090e480370cae7bfbc2d878ff2"
# MPS-Basic's scheme values that mpsflow's benchmark case does not already share: its shipped
# dam break (input/dambreak/settings.yml) relaxes the density source with
# relaxationCoefficientForPressure: 0.2; mpsflow's benchmark has gamma = 1. Every other value
# written to MPS-Basic's settings (compressibility, surface threshold, collision, radii,
# viscosity) comes from the mpsflow case itself (mpsbasic_settings).
MPSBASIC_SCHEME = {"scheme.relaxation": 0.2}
COMPARE_RADIUS = 2.1  # l0, every radius (the condition; MPS-Basic ships 3.1/2.1/3.1)
DEFAULT_COMPARE_SIZES = ["0.025", "0.00625", "0.0015625"]
# Its sources are C++17 with these headers: Eigen (Debian libeigen3-dev), yaml-cpp
# (libyaml-cpp-dev), fast-cpp-csv-parser's csv.h (libfccp-dev puts it in /usr/include/libfccp)
# and p-ranav/argparse (header only; not packaged in Debian 12: give its include directory).
MPSBASIC_INCLUDES = ["/usr/include/eigen3", "/usr/include/libfccp"]
# -O2 and no OpenMP: one thread, as in the issue's table; NDEBUG drops Eigen's and weight()'s
# asserts, as a CMake release build would.
MPSBASIC_FLAGS = ["-std=c++17", "-O2", "-DNDEBUG", "-w"]
_MPSBASIC_STEP = re.compile(r"^\s*(\d+): t=")  # src/simulation.cpp: fprintf(stderr, "%4d: t=...")


def compare_case(size: str) -> tuple[str, dict]:
    """The mpsflow side of the comparison: the benchmark case, MPS-Basic's relaxation, every
    radius 2.1 l0."""
    name, overrides = case_overrides(size)
    radii = {f"radii.{k}": COMPARE_RADIUS for k in ("number_density", "gradient", "laplacian")}
    return name, {**overrides, **MPSBASIC_SCHEME, **radii}


def mpsbasic_settings(case, position, particles_file: str, end_time: float) -> str:
    """MPS-Basic's settings YAML (keys read by src/loader.cpp, Loader::loadSettingYaml) for the
    mpsflow ``case`` whose initial particles are at ``position``."""
    s, l0 = case.scheme, case.particles.spacing
    if s.surface_detection != "number-density":
        raise CaseError("MPS-Basic detects the surface by number density only "
                         f"(this case uses {s.surface_detection})")
    if not (s.collision and s.clamp_negative_pressure and s.gradient == "minimum-pressure"
            and s.source_term == "standard"):
        raise CaseError("MPS-Basic's scheme is the standard source, P-hat gradient, clamping "
                         "and collision; the case differs")
    g = case.physics.gravity_vector(case.dim)
    gravity = [float(g[0]), float(g[1]), float(g[2]) if case.dim == 3 else 0.0]
    lo, hi = position.min(axis=0), position.max(axis=0)
    # A particle outside the domain becomes a ghost (src/bucket.cpp, storeParticles); a margin
    # of 2 l0 round the tank and its height again above it, as its own dam break leaves
    # (domainMax y 2.0 over a 0.6 m tank), keep the timed steps clear of that.
    top = hi.copy()
    top[case.dim - 1] += hi[case.dim - 1] - lo[case.dim - 1]
    dmin = [float(v) - 2 * l0 for v in lo] + ([0.0] if case.dim == 2 else [])
    dmax = [float(v) + 2 * l0 for v in top] + ([0.0] if case.dim == 2 else [])
    r = case.radii
    values = {
        "dim": case.dim, "particleDistance": l0, "dt": case.time.dt, "endTime": end_time,
        # the first frame is written before the loop; one period longer than the run writes
        # no other (src/simulation.cpp, saveCondition)
        "outputPeriod": 10.0 * end_time, "cflCondition": case.time.courant_limit,
        "numPhysicalCores": 1, "domainMin": dmin, "domainMax": dmax,
        "defaultDensity": case.physics.density,
        "kinematicViscosity": case.physics.kinematic_viscosity,
        "xyz-input": True, "gravity": gravity,
        "surfaceDetection-numberDensity-threshold": s.surface_threshold,
        # its sub-test (|sum r_ij| per component > 1.0 l0) has no counterpart in mpsflow
        "surfaceDetection-particleDistribution": False,
        "surfaceDetection-particleDistribution-threshold": 1.0,
        "pressureCalculationMethod": "Implicit", "compressibility": s.compressibility,
        "relaxationCoefficientForPressure": s.relaxation, "soundSpeed": 17.1,
        "collisionDistanceRatio": s.collision_distance,
        "coefficientOfRestitution": s.restitution,
        "radiusRatioForNumberDensity": r.number_density, "radiusRatioForGradient": r.gradient,
        "radiusRatioForLaplacian": r.laplacian,
        "particlesPath": particles_file, "outputVtkInBinary": True,
    }

    def text(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(text(x) for x in v) + "]"
        if isinstance(v, float):
            return repr(v) if ("." in repr(v) or "e" in repr(v)) else f"{v:.1f}"
        return str(v)

    return "".join(f"{k}: {text(v)}\n" for k, v in values.items())


def mpsbasic_build_command(source: Path, dest: Path, include_dirs: list[str] | None = None,
                           compiler: str = "g++") -> list[str]:
    """The compile line of MPS-Basic's solver: every ``src/**/*.cpp`` of ``source`` (the
    sources of its CMakeLists.txt target ``mps``), g++ -O2, one thread. Include directories:
    ``include_dirs``, then $MPSBASIC_INCLUDE (separated by ``os.pathsep``), then Debian's."""
    source = Path(source)
    extra = [d for d in os.environ.get("MPSBASIC_INCLUDE", "").split(os.pathsep) if d]
    includes = [*(include_dirs or []), *extra, *MPSBASIC_INCLUDES]
    return [compiler, *MPSBASIC_FLAGS, *[f"-I{d}" for d in includes],
            *sorted(str(p) for p in (source / "src").rglob("*.cpp")), "-lyaml-cpp", "-o",
            str(dest)]


def build_mpsbasic(source: Path, dest: Path, include_dirs: list[str] | None = None,
                   compiler: str = "g++") -> Path:
    """Compile MPS-Basic's solver from the checkout ``source`` into the executable ``dest``."""
    source, dest = Path(source), Path(dest)
    if not (source / "src" / "mps.cpp").is_file():
        raise CaseError(f"{source}: not an MPS-Basic checkout (no src/mps.cpp)")
    if shutil.which(compiler) is None:
        raise CaseError(f"building MPS-Basic needs {compiler}, which is not on PATH")
    dest.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(mpsbasic_build_command(source, dest, include_dirs, compiler),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        errors = [ln for ln in proc.stderr.splitlines() if "error" in ln] or ["no output"]
        raise CaseError(f"building MPS-Basic failed ({errors[0].strip()}); it needs the "
                        "headers of Eigen, yaml-cpp, csv.h and argparse/argparse.hpp "
                        "(MPSBASIC_INCLUDE=dir)")
    return dest


def resolve_mpsbasic(path: Path, build_dir: Path) -> Path:
    """An executable as given, or the solver built from a checkout into ``build_dir``."""
    path = Path(path)
    if path.is_dir():
        return build_mpsbasic(path, Path(build_dir) / "mps")
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise CaseError(f"{path}: neither an MPS-Basic checkout nor an executable")
    return path


def _cpu_seconds(pid: int) -> float | None:
    """CPU time of a running process in seconds, to the nanosecond: the first field of
    /proc/PID/schedstat (the scheduler's run time of its main thread; the serial build has no
    other). None where the system has no such file."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            return int(f.read().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        return None


def run_mpsbasic(binary: Path, size: str, warmup: int, steps: int, timeout: float,
                 keep: Path | None = None) -> dict:
    """Time MPS-Basic on the comparison case of ``size``: the particles mpsflow builds, the
    settings from the same case. Each step prints its number on the unbuffered stderr
    (src/simulation.cpp, timeStepReport); the steps are timed by those lines as they arrive."""
    from .. import load_case
    from ..casetools import export_case

    name, overrides = compare_case(size)
    dt = overrides["time.dt"]
    case = load_case(name, {**overrides, "time.end_time": (warmup + steps) * dt})
    with tempfile.TemporaryDirectory(prefix="mpsbasic-") as tmp:
        tmp = Path(tmp)
        _, particles = export_case(case, tmp / "input.prof", "prof")
        # half a step more: its loop runs `while (time < endTime)` with time += dt
        settings = mpsbasic_settings(case, particles.position, "./input.prof",
                                     (warmup + steps + 0.5) * dt)
        (tmp / "settings.yml").write_text(settings)
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            (keep / "settings.yml").write_text(settings)
        (tmp / "result").mkdir()
        env = dict(os.environ, OMP_NUM_THREADS="1")
        stamps, cpu, tail = {}, {}, []
        proc = subprocess.Popen([str(binary), "--setting", str(tmp / "settings.yml"),
                                 "--output", str(tmp / "result")], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, env=env, cwd=tmp)
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        try:
            for line in proc.stderr:
                now = time.perf_counter()
                text = line.decode(errors="replace").strip()
                match = _MPSBASIC_STEP.match(text)
                if match:
                    stamps[int(match.group(1))] = now
                    cpu[int(match.group(1))] = _cpu_seconds(proc.pid)
                elif text:
                    tail.append(text)
            code = proc.wait()
        finally:
            timer.cancel()
    row = {"size": size, "threads": 1, "particles": particles.n, "binary": str(binary)}
    last = warmup + steps
    if code != 0 or last not in stamps or warmup not in stamps:
        why = tail[-1] if tail else f"exit status {code}"
        return {**row, "error": f"MPS-Basic stopped at step {max(stamps, default=0)}: {why}"}
    marks = [stamps[k] for k in range(warmup, last + 1)]
    median = statistics.median(b - a for a, b in zip(marks, marks[1:]))
    used = (cpu[last] - cpu[warmup]) if None not in (cpu[last], cpu[warmup]) else None
    return {**row, "steps": steps, "ms_per_step": 1000 * (marks[-1] - marks[0]) / steps,
            "ms_per_step_median": 1000 * median,
            "cpu_ms_per_step": None if used is None else 1000 * used / steps,
            "warnings": sum(1 for t in tail if t.startswith(("WARNING", "ERROR")))}


def _fastest(runs: list[dict]) -> dict:
    """The run of least wall-clock ms/step (the one the rest of the machine disturbed least),
    with every run's ms/step and CPU ms/step beside it; a failed run where all failed."""
    good = [r for r in runs if "error" not in r]
    if not good:
        return runs[-1]
    best = dict(min(good, key=lambda r: r["ms_per_step"]))
    best["runs_ms_per_step"] = [r["ms_per_step"] for r in good]
    best["runs_cpu_ms_per_step"] = [r.get("cpu_ms_per_step") for r in good]
    return best


def run_compare(out: Path, sizes: list[str], mpsbasic: Path, warmup: int = 3, steps: int = 40,
                timeout: float = 3600.0, progress=None, repeat: int = 1) -> list[dict]:
    """mpsflow and MPS-Basic, size by size in one run, 1 thread each, alternating ``repeat``
    times; each side keeps its fastest run. Rows: mpsflow's row with ``mpsbasic`` (its
    timing) and ``ratio`` (mpsflow / MPS-Basic ms per step)."""
    out = Path(out)
    binary = resolve_mpsbasic(mpsbasic, out / "mpsbasic-build")  # bad input writes nothing
    out.mkdir(parents=True, exist_ok=True)
    baselines = run_baselines(sizes, [1], warmup, steps, timeout)
    rows = []
    for size in sizes:
        ours, theirs = [], []
        for _ in range(repeat):
            # The 1-minute load average before each side: the timings are wall clock, so a
            # machine shared with other work shows here (it counts the benchmark itself).
            load = os.getloadavg()[0]
            ours.append(run_one(size, 1, warmup, steps, timeout, case=compare_case(size)))
            ours[-1]["load_before"] = load
            load = os.getloadavg()[0]
            theirs.append(run_mpsbasic(binary, size, warmup, steps, timeout,
                                       keep=out / "mpsbasic-input" / size))
            theirs[-1]["load_before"] = load
        row, other = _fastest(ours), _fastest(theirs)
        add_particle_bytes([row], baselines)
        row["mpsbasic"] = other
        if "error" not in row and "error" not in other:
            if other["particles"] != row["particles"]:
                other["error"] = (f"{other['particles']} particles, mpsflow has "
                                  f"{row['particles']}")
            else:
                row["ratio"] = row["ms_per_step"] / other["ms_per_step"]
                if other.get("cpu_ms_per_step") and row.get("cpu_ms_per_step"):
                    row["cpu_ratio"] = row["cpu_ms_per_step"] / other["cpu_ms_per_step"]
        rows.append(row)
        if progress:
            progress(row)
        (out / "bench.json").write_text(json.dumps(rows, indent=2) + "\n")
    write_bench_table(out, rows, compare_lines(rows, repeat))
    return rows


def _ms(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def compare_lines(rows: list[dict], repeat: int = 1) -> list[str]:
    lines = ["", "## Side by side with MPS-Basic", "",
             "| size | particles | mpsflow ms/step | MPS-Basic ms/step | ratio "
             "(mpsflow / MPS-Basic) | mpsflow CPU ms/step | MPS-Basic CPU ms/step | CPU ratio "
             "| load before (mpsflow, MPS-Basic) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        other = r.get("mpsbasic", {})
        if "error" in r or "error" in other:
            lines.append(f"| {r['size']} | | failed: {r.get('error') or other.get('error')} |")
            continue
        cpu_ratio = r.get("cpu_ratio")
        lines.append(f"| {r['size']} | {r['particles']:,} | {r['ms_per_step']:.2f} | "
                     f"{other['ms_per_step']:.2f} | {r['ratio']:.3f}× | "
                     f"{_ms(r.get('cpu_ms_per_step'))} | {_ms(other.get('cpu_ms_per_step'))} | "
                     f"{'–' if cpu_ratio is None else f'{cpu_ratio:.3f}×'} | "
                     f"{r['load_before']:.1f}, {other['load_before']:.1f} |")
    lines += ["", "Both: the same particles (mpsflow's dam break, written as MPS-Basic's .prof), "
              "l0, Δt, steps, every radius 2.1 l0, 1 thread, no output during the timed steps; "
              "MPS-Basic's settings.yml of each size is in mpsbasic-input/<size>/. ms/step: "
              "mean over the timed steps after the warm-up ones (wall clock)"
              + (f", the fastest of {repeat} alternating runs of each" if repeat > 1 else "")
              + "; ratio: of the means. CPU "
              "ms/step: the CPU time the process used over the same steps (mpsflow: its "
              "process time; MPS-Basic: /proc/PID/schedstat): it leaves out the time spent "
              "waiting for a core, not the slowdown of sharing caches and cores with other "
              "work. Load before: the "
              "1-minute load average as each side started (the benchmark counts 1 of it; "
              "more than the cores means the wall-clock times are inflated)."]
    return lines
