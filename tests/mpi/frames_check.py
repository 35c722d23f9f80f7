"""Run under mpiexec by tests/test_mpi.py: HDF5 frames written in the ranks' pieces, against
the same run whose frames gather onto rank 0 instead (the fallback when a piece has too many
runs of consecutive ids, forced here by allowing none).

usage: frames_check.py DIR. Rank 0 prints "ok <gathers with pieces> <gathers without>"."""

import json
import sys
from pathlib import Path

import h5py
import numpy as np

from mpsflow import parallel
from mpsflow.config import load_case
from mpsflow.parallel import stepper
from mpsflow.simulation import Simulation

root = Path(sys.argv[1])
case = load_case("dam-break", {"time.end_time": 0.03, "output.interval": 0.01,
                               "output.figures": False, "output.vtu": False})
gathers = {}
for label, limit in (("pieces", stepper.MAX_PIECE_RUNS), ("gathered", -1)):
    stepper.MAX_PIECE_RUNS = limit
    Simulation(case, output_dir=root / label).run()
    if parallel.rank() == 0:
        gathers[label] = json.loads((root / label / "summary.json").read_text())[
            "mpi_host_gathers"]
if parallel.rank() == 0:
    with h5py.File(root / "pieces" / "frames.h5") as a, \
            h5py.File(root / "gathered" / "frames.h5") as b:
        for field in ("position", "velocity", "pressure_raw", "pressure", "number_density",
                      "surface"):
            assert np.array_equal(a[field][()], b[field][()]), field
    for step in (10, 20, 30):
        with h5py.File(root / "pieces" / "frames" / f"frame_{step:07d}.h5") as f:
            assert f["position"].is_virtual
        with h5py.File(root / "gathered" / "frames" / f"frame_{step:07d}.h5") as f:
            assert not f["position"].is_virtual
    print(f"ok {gathers['pieces']} {gathers['gathered']}")
