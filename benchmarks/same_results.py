"""Do two source trees give the same run? Positions and raw PPE pressures of the dam break at
0.3 s and of marin-3d at 0.05 s, saved for comparison.

    git worktree add /tmp/old f7aa8c4          # the tree before the body-based geometry
    python benchmarks/same_results.py /tmp/old/src old.npz
    python benchmarks/same_results.py src new.npz
    python benchmarks/same_results.py --compare old.npz new.npz

Used for the geometry rewrite: both runs were identical (maximum difference 0.0).

    python benchmarks/same_results.py SRC out.npz --schemes

adds every preset on the dam break (0.06 s), `consistent` in 3D (hydrostatic-3d 0.02 s,
dam-break-3d at l0 = 0.025 m for 0.01 s) and the gradient and surface options no preset uses
(cmps, symmetric, corrected with the filter on the walls, centroid surface), velocities
included. Used for the fixed-cost work of 2026-12-24: identical to d2abc66 on 1 and 2
threads.

    python benchmarks/same_results.py SRC out.npz --instruments

adds the diagnostics rows and instrument readings of 30 steps of marin (a probe), sloshing
(a gauge on the moving tank), dam-break-gate (four sensors) and a dam break under tilted
gravity with a point probe, a sensor face, a gauge and a wall force. Used for the records
reduced over MPI ranks (2026-12-24): identical to a695732.
"""

import sys

import numpy as np


INSTRUMENTED = [
    ("marin", {}), ("sloshing", {}), ("dam-break-gate", {}),
    ("dam-break", {"physics.gravity": [1.0, -9.7],
                   "instruments.pressure_probes": [
                       {"name": "P", "position": [0.0, 0.02], "face": 0.01,
                        "normal": [1.0, 0.0]}],
                   "instruments.height_gauges": [{"name": "H", "x": 0.1}],
                   "instruments.wall_forces": [{"name": "F", "lower": [-0.1, -0.1],
                                                "upper": [0.01, 0.3]}]})]


def run(source: str, out: str, schemes: bool = False, instruments: bool = False) -> None:
    sys.path.insert(0, source)
    from mpsflow.config import PRESETS, load_case
    from mpsflow.simulation import Simulation

    runs = [("dam-break", {"time.end_time": 0.3}, None, "dam-break"),
            ("marin-3d", {"time.end_time": 0.05}, None, "marin-3d")]
    if schemes:
        runs += [("dam-break", {"time.end_time": 0.06}, p, f"dam-break-{p}") for p in PRESETS]
        runs += [("hydrostatic-3d", {"time.end_time": 0.02}, "consistent", "hydrostatic-3d"),
                 ("dam-break-3d", {"time.end_time": 0.01, "particles.spacing": 0.025},
                  "consistent", "dam-break-3d")]
        options = [{"scheme.gradient": "cmps"}, {"scheme.gradient": "symmetric"},
                   {"scheme.gradient": "corrected", "scheme.velocity_filter": 0.1,
                    "scheme.filter_walls": True},
                   {"scheme.surface_detection": "centroid"}]
        runs += [("dam-break", {**o, "time.end_time": 0.06}, None, f"option-{k}")
                 for k, o in enumerate(options)]
    arrays = {}
    for name, overrides, preset, label in runs:
        sim = Simulation(load_case(name, {**overrides, "output.figures": False}, preset=preset))
        sim.run()
        order = np.argsort(sim.particles.ids)
        arrays[f"{label}_position"] = sim.particles.position[order]
        arrays[f"{label}_pressure_raw"] = sim.particles.pressure_raw[order]
        if schemes:
            arrays[f"{label}_velocity"] = sim.particles.velocity[order]
    for name, overrides in INSTRUMENTED if instruments else []:
        base = {"output.vtu": False, "output.hdf5": False, "output.figures": False,
                **overrides}
        case = load_case(name, base)
        sim = Simulation(load_case(name, {**base, "time.end_time": 30 * case.time.dt}))
        sim.run()
        columns = list(sim.readings[0])
        label = f"instruments-{name}" + ("-tilted" if overrides else "")
        arrays[f"{label}_readings"] = np.array([[r[c] for c in columns]
                                                for r in sim.readings], dtype=float)
        arrays[f"{label}_diagnostics"] = np.array(sim.rows, dtype=float)
    np.savez(out, **arrays)


def compare(a: str, b: str) -> None:
    old, new = np.load(a), np.load(b)
    for key in old.files:
        diff = float(np.nanmax(np.abs(old[key] - new[key]), initial=0.0))
        same = np.array_equal(old[key], new[key], equal_nan=True)
        print(f"{key}: identical = {same}, max difference {diff}")


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        run(sys.argv[1], sys.argv[2], "--schemes" in sys.argv[3:],
            "--instruments" in sys.argv[3:])
