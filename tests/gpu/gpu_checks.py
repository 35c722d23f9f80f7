"""The GPU step against the CPU step, run under numba's CUDA simulator (tests/test_gpu.py).

Run as ``NUMBA_ENABLE_CUDASIM=1 python tests/gpu/gpu_checks.py OUT.json STEPS_2D STEPS_3D``:
it writes one JSON object with, per comparison, the largest difference per step between the
two paths (positions in l0, raw pressure relative to its largest magnitude), whether the
discrete decisions agreed (surface flags, collision counts, unconnected rows), plus the
neighbour-list and resume checks. All in one process: the simulator's set-up is paid once.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpsflow.config import load_case
from mpsflow.studies.sloshing import SCHEME_CHOICES

_preset, _keys = SCHEME_CHOICES["dam-break-gc"]
# "scheme.preset" as a key keeps the case file's other scheme keys: the sloshing case's wet
# walls (CPU-only) are set back to the preset's solved wall pressure.
_GC_DAM_BREAK_SCHEME = {"scheme.preset": _preset, **_keys, "scheme.wall_pressure": "solved"}

# Small cases the simulator runs in about a second (2D) or five (3D) a step: the paper's dam
# break at l0 = 5 cm (258 particles) and its 3D form in a smaller tank (1,236 particles).
DAM_BREAK = ("dam-break", {"particles.spacing": 0.05})
DAM_BREAK_3D = ("dam-break-3d", {"particles.spacing": 0.05,
                                 "geometry.bodies.tank.size": [0.25, 0.15, 0.25],
                                 "geometry.bodies.water.upper": [0.1, 0.15, 0.2]})
# Several threads in several blocks, for the grid-stride loops and the two-stage reductions
# (by default the simulator runs one thread).
MANY_THREADS = (4, 3, 2)


def compare(name: str, overrides: dict, steps: int, launch=None, keep=None) -> dict:
    """The two steppers of two in-memory runs of the case (moving walls set up by the run);
    ``keep``, a list, receives them."""
    from mpsflow.gpu.stepper import GpuStepper
    from mpsflow.simulation import Simulation

    case = load_case(name, overrides)
    cpu = Simulation(case).stepper
    gpu_run = Simulation(load_case(name, {**overrides, "device": "gpu"}))
    gpu = gpu_run.stepper
    if launch is not None:  # the same run's stepper, launched with another shape
        gpu = GpuStepper(gpu_run.case, gpu_run.particles, gpu.moving, launch=launch)
    particles = cpu.particles
    l0 = case.particles.spacing
    rows = []
    for _ in range(steps):
        a, b = cpu.step(), gpu.step()
        p, q = cpu.particles, gpu.particles
        scale = max(float(np.abs(p.pressure_raw).max()), 1e-30)
        rows.append({
            "position": float(np.abs(p.position - q.position).max() / l0),
            "velocity": float(np.abs(p.velocity - q.velocity).max()),
            "pressure": float(np.abs(p.pressure_raw - q.pressure_raw).max() / scale),
            "surface_equal": bool(np.array_equal(p.surface, q.surface)),
            "collisions": [a.collisions, b.collisions],
            "unconnected": [a.unconnected, b.unconnected],
            "rows": [a.ppe_rows, b.ppe_rows],
            "gpu_iterations": b.ppe_iterations,
            "gpu_residual": b.ppe_residual,
        })
    result = {"case": name, "particles": particles.n, "steps": rows,
              "bytes_per_particle": gpu.device_bytes() / particles.n}
    if keep is not None:
        keep.extend([cpu, gpu])
    return result


def neighbour_lists() -> dict:
    """The device Verlet list against the CPU's, as sets of pairs, for random clouds in 2D and
    3D, rebuilt after some particles moved far outside the cell grid (fixed at the start: they
    are counted in its edge cells)."""
    from mpsflow.gpu.stepper import GpuStepper
    from mpsflow.neighbors import build_neighbor_list
    from mpsflow.particles import Particles

    out = {}
    rng = np.random.default_rng(7)
    # 2D with several threads and blocks, 3D with the simulator's default single thread.
    for (name, overrides), launch in ((DAM_BREAK, MANY_THREADS), (DAM_BREAK_3D, None)):
        case = load_case(name, overrides)
        dim, l0 = case.dim, case.particles.spacing
        n, side = 200, (24 if dim == 2 else 8) * l0
        cloud = rng.uniform(0.0, side, (n, dim))
        stepper = GpuStepper(case, Particles(cloud, np.zeros((n, dim)), np.zeros(n)),
                             launch=launch)
        moved = cloud + rng.normal(0.0, 0.5 * l0, (n, dim))
        moved[:5, -1] += 3.0  # splash far above the grid
        moved[5:10, 0] -= 2.0  # and far to the side of it
        moved[10:12] = moved[12:14] + 0.3 * l0  # pairs of particles outside it, together
        moved[10:14, 0] += 5.0
        stepper.pos.copy_to_device(np.ascontiguousarray(moved))
        stepper._build_neighbours()
        ptr = stepper.nbr_ptr.copy_to_host()
        nbr = stepper.nbr.copy_to_host()
        ref = build_neighbor_list(moved, stepper.cell_size)
        mismatched = 0
        for i in range(n):
            mine = set(nbr[ptr[i]:ptr[i + 1]].tolist())
            theirs = set(ref.indices[ref.indptr[i]:ref.indptr[i + 1]].tolist())
            mismatched += mine != theirs
        outside = int(np.count_nonzero(np.any((moved < stepper.grid_lower.copy_to_host()[:dim])
                                              | (moved > side + 3 * stepper.cell_size),
                                              axis=1)))
        out[name] = {"particles": n, "pairs": int(ptr[-1]), "outside_grid": outside,
                     "mismatched_particles": mismatched}
    return out


def gradients_3d(result_of_compare) -> dict:
    """Every gradient kernel of the GPU step in 3D against the CPU's, on the state the 3D
    comparison ended with, applied to the raw pressure (the one used is clamped, and zero
    everywhere in the first steps; the GC kernel has its own compiled form per dimension)."""
    from mpsflow.pressure.gradients import GRADIENTS

    cpu, gpu = result_of_compare
    d = cpu.derived
    nl = cpu.neighbors.update(cpu.particles.position)
    out = {}
    for name in ("standard", "minimum-pressure", "symmetric", "corrected",
                 "corrected-difference"):
        expected = np.zeros_like(cpu.particles.position)
        GRADIENTS[name](cpu.particles.position, cpu.particles.pressure_raw, cpu.particles.kind, nl,
                        d.re_gradient, d.n0_gradient, np.zeros(cpu.particles.n), expected)
        K = gpu.K
        if name.startswith("corrected"):
            gpu._launch(K.corrected_gradient_3d, gpu.n, gpu.pos, gpu.pressure_raw, gpu.kind,
                        gpu.nbr_ptr, gpu.nbr, d.re_gradient, d.n0_gradient,
                        name == "corrected", gpu.acc)
        else:
            reference = gpu.cuda.to_device(np.zeros(gpu.n)) if name == "symmetric" \
                else gpu.pressure_raw
            gpu._launch(K.pair_pressure_gradient, gpu.n, gpu.pos, gpu.pressure_raw, reference,
                        gpu.kind, gpu.nbr_ptr, gpu.nbr, d.re_gradient, d.n0_gradient,
                        name == "minimum-pressure", name == "symmetric", gpu.acc)
        got = gpu.acc.copy_to_host()
        scale = max(float(np.abs(expected).max()), 1e-30)
        out[name] = {"difference": float(np.abs(got - expected).max() / scale),
                     "largest": scale}
    return out


def resume(steps: int) -> dict:
    """A GPU run stopped after half its steps and resumed against one run straight through:
    the final state must be equal bit for bit."""
    from mpsflow.simulation import Simulation

    name, overrides = DAM_BREAK
    dt = load_case(name, overrides).time.dt
    base = {**overrides, "device": "gpu", "output.figures": False, "output.vtu": False,
            "output.checkpoint_every": 0}
    straight = Simulation(load_case(name, {**base, "time.end_time": steps * dt}))
    straight.run()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        first = load_case(name, {**base, "time.end_time": (steps // 2) * dt})
        Simulation(first, output_dir=run_dir).run()
        rest = load_case(run_dir / "case.toml", {"time.end_time": steps * dt})
        resumed = Simulation(rest, output_dir=run_dir, resume=True)
        resumed.run()
    a, b = straight.particles, resumed.particles
    return {"steps": steps, "resumed_at": steps // 2,
            "identical": bool(all(np.array_equal(getattr(a, f), getattr(b, f))
                                  for f in ("position", "velocity", "pressure_raw"))),
            "hierarchy_builds": [straight.summary["ppe_hierarchy_builds"],
                                 resumed.summary["ppe_hierarchy_builds"]]}


def outputs(steps: int) -> dict:
    """diagnostics.csv and instruments.csv of a GPU run (statistics reduced on the device, host
    arrays refreshed at frames only) against a CPU run's; and the same GPU run with a callback
    (host arrays refreshed every step), which must not change its results."""
    import csv

    from mpsflow.simulation import Simulation

    name, overrides = DAM_BREAK
    dt = load_case(name, overrides).time.dt
    base = {**overrides, "output.figures": False, "output.vtu": False,
            "time.end_time": steps * dt, "output.interval": 5 * dt}

    def table(path):
        with open(path) as handle:
            rows = list(csv.reader(handle))
        return rows[0], np.array([[float(v) for v in row] for row in rows[1:]])

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        class Timer:  # a callback that says it reads no particles
            reads_particles = False

            def __call__(self, sim, stats):
                pass

        for label, device, callback in (("cpu", "cpu", None), ("gpu", "gpu", Timer()),
                                        ("gpu_callback", "gpu", lambda s, stats: None)):
            sim = Simulation(load_case(name, {**base, "device": device}),
                             output_dir=Path(tmp) / label)
            if callback is not None:
                sim.callbacks.append(callback)
            sim.run()
            runs[label] = sim
            if device == "gpu":
                out[f"{label}_host_every_step"] = bool(sim.stepper.host_every_step)
        for kind in ("diagnostics", "instruments"):
            header, cpu = table(Path(tmp) / "cpu" / f"{kind}.csv")
            _, gpu = table(Path(tmp) / "gpu" / f"{kind}.csv")
            _, again = table(Path(tmp) / "gpu_callback" / f"{kind}.csv")
            scale = np.maximum(np.nanmax(np.abs(cpu), axis=0), 1e-30)
            diff = np.nanmax(np.abs(cpu - gpu), axis=0) / scale
            skip = {"ppe_iterations", "ppe_residual"}  # solver-specific
            out[kind] = {"columns": header, "rows": [int(cpu.shape[0]), int(gpu.shape[0])],
                         "largest_difference": max(float(d) for h, d in zip(header, diff)
                                                   if h not in skip),
                         "nan_equal": bool(np.array_equal(np.isnan(cpu), np.isnan(gpu))),
                         "callback_identical": bool(np.array_equal(gpu, again,
                                                                   equal_nan=True))}
        a, b = runs["cpu"].particles, runs["gpu"].particles
        out["final_position"] = float(np.abs(a.position - b.position).max()
                                      / load_case(name, overrides).particles.spacing)
    return out


def main() -> None:
    from mpsflow.gpu import stepper as gpu_stepper

    gpu_stepper.LAUNCHED = set()  # every kernel and argument types launched, for ptx_check.py
    out, steps_2d, steps_3d = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    steppers_3d: list = []
    checks = {
        "dam_break": lambda: compare(*DAM_BREAK, steps_2d),
        "dam_break_3d": lambda: compare(*DAM_BREAK_3D, steps_3d, keep=steppers_3d),
        "gradients_3d": lambda: gradients_3d(steppers_3d),
        # The other strategies of the GPU step: the textbook preset (standard gradient,
        # kappa > 0) with the Jacobi-preconditioned CG, and Tanaka-Masunaga (divergence
        # source, neighbour-count surface).
        "textbook": lambda: compare("dam-break", {**DAM_BREAK[1], "scheme.preset": "textbook",
                                                  "scheme.gradient": "standard",
                                                  "solver.gpu_method": "cg-jacobi"}, 3,
                                    MANY_THREADS),
        # The dam break with the Jacobi-preconditioned CG, for the multigrid's iteration counts.
        "jacobi": lambda: compare(DAM_BREAK[0], {**DAM_BREAK[1],
                                                 "solver.gpu_method": "cg-jacobi"}, 3),
        "tanaka_masunaga": lambda: compare("dam-break", {
            **DAM_BREAK[1], "scheme.source_term": "tanaka-masunaga", "scheme.relaxation": 0.01,
            "scheme.compressibility": 0.45e-9, "scheme.surface_detection": "neighbour-count",
            "scheme.gradient": "symmetric"}, 3),
        # A moving wall: the sloshing tank, under the dam-break scheme with the corrected
        # (GC) gradient (its case's scheme until 2026-12-24; the case's `consistent` preset
        # with wet walls is CPU-only).
        "sloshing": lambda: compare("sloshing", {"particles.spacing": 0.05,
                                                 **_GC_DAM_BREAK_SCHEME}, 5),
        # GC with P_i as reference (the 3D forms: gradients_3d).
        "corrected_difference": lambda: compare("dam-break", {
            **DAM_BREAK[1], "scheme.gradient": "corrected-difference"}, 3),
        # The collision model with impulses (none happen in the first 100 steps above):
        # collision_distance 0.999 l0 on a lattice perturbed by 0.01 l0. That puts pairs at
        # the threshold: from the third step one pair's decision flips between the two paths
        # (47 against 48 impulses, measured), so this compares two steps.
        "collisions": lambda: compare("dam-break", {**DAM_BREAK[1],
                                                    "particles.perturbation": 0.01,
                                                    "scheme.collision_distance": 0.999}, 2),
        "neighbours": neighbour_lists,
        "resume": lambda: resume(4),
        "outputs": lambda: outputs(10),
    }
    result, seconds = {}, {}
    for name, check in checks.items():
        start = time.perf_counter()
        result[name] = check()
        seconds[name] = round(time.perf_counter() - start, 1)
    result["seconds"] = seconds
    result["launches"] = sorted(gpu_stepper.LAUNCHED)
    Path(out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
