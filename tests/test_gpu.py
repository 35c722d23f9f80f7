"""The GPU backend (mpsflow.gpu): refusals without a GPU, the strategies it lacks, and the GPU
step against the CPU step under numba's CUDA simulator.

The simulator runs every CUDA kernel in Python on the CPU, slowly (about a second a step for
the 258-particle dam break, five for the 1,236-particle 3D one), so the comparisons run in one
subprocess (tests/gpu/gpu_checks.py) on small cases: the first 100 steps in 2D, and 3 steps in
3D (100 with MPSFLOW_FULL=1, about ten minutes).

Tolerances: CG stops at ||r|| <= rtol ||b|| (rtol = 1e-8) on both paths, and the error of the
solution is at most cond(A) rtol relative; cond(A) of these PPE systems is O(10^2) (Jacobi CG
needs about 26 iterations), so the raw pressures must agree to 1e-5 of their largest
magnitude, and the positions, moved by dt^2/rho grad P, to 1e-6 l0. The neighbour sums are
added in another order on the two paths, so bitwise equality is not expected, but every
discrete decision (surface flags, collisions, unconnected rows) must be the same.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpsflow.config import load_case
from mpsflow.gpu import unsupported

FULL = os.environ.get("MPSFLOW_FULL") == "1"
STEPS_2D, STEPS_3D = (100, 100) if FULL else (100, 3)
ROOT = Path(__file__).resolve().parent.parent


# The refusal tests need a machine without a GPU (on one with a GPU the runs would start).
HAS_GPU = Path("/dev/nvidia0").exists() or Path("/dev/nvidiactl").exists()
no_gpu_here = pytest.mark.skipif(HAS_GPU, reason="this machine has an NVIDIA GPU")


def _env(simulator: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    env["NUMBA_NUM_THREADS"] = "1"
    if simulator:
        env["NUMBA_ENABLE_CUDASIM"] = "1"
    return env


@pytest.fixture(scope="module")
def checks(tmp_path_factory):
    pytest.importorskip("numba.cuda")
    out = tmp_path_factory.mktemp("gpu") / "checks.json"
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "gpu" / "gpu_checks.py"),
                           str(out), str(STEPS_2D), str(STEPS_3D)], env=_env(True),
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


def _agrees(result: dict, steps: int) -> None:
    rows = result["steps"]
    assert len(rows) == steps
    for k, row in enumerate(rows, start=1):
        assert row["surface_equal"], f"step {k}: surface flags differ"
        assert row["collisions"][0] == row["collisions"][1], f"step {k}"
        assert row["unconnected"][0] == row["unconnected"][1], f"step {k}"
        assert row["rows"][0] == row["rows"][1], f"step {k}"
        assert row["gpu_residual"] <= 1e-8 * 10, f"step {k}"
        assert row["pressure"] <= 1e-5, f"step {k}: raw pressure differs by {row['pressure']:.2e}"
        assert row["position"] <= 1e-6, f"step {k}: positions differ by {row['position']:.2e} l0"


def test_dam_break_2d_matches_the_cpu_step(checks):
    _agrees(checks["dam_break"], STEPS_2D)
    # the flow has started: the comparison is not of particles at rest
    assert checks["dam_break"]["steps"][-1]["gpu_iterations"] > 0


def test_dam_break_3d_matches_the_cpu_step(checks):
    _agrees(checks["dam_break_3d"], STEPS_3D)


def test_textbook_and_tanaka_masunaga_strategies_match(checks):
    _agrees(checks["textbook"], 3)
    _agrees(checks["tanaka_masunaga"], 3)


def test_collision_impulses_match(checks):
    _agrees(checks["collisions"], 2)
    assert all(row["collisions"][0] > 0 for row in checks["collisions"]["steps"])


def test_corrected_gradients_match(checks):
    _agrees(checks["corrected_difference"], 3)


def test_every_gradient_kernel_matches_in_3d(checks):
    # The same pressures on both paths (to the solver's tolerance): the gradients agree to
    # round-off times that.
    for name, result in checks["gradients_3d"].items():
        assert result["largest"] > 0.0, name
        assert result["difference"] <= 1e-5, f"{name}: {result['difference']:.2e}"


def test_moving_wall_matches_the_cpu_step(checks):
    _agrees(checks["sloshing"], 5)
    moved = checks["sloshing"]["steps"][-1]["velocity"]
    assert moved < 1e-6  # m/s: the tank's and the fluid's velocities agree


def test_device_neighbour_lists_equal_the_cpu_lists(checks):
    for name, result in checks["neighbours"].items():
        assert result["pairs"] > result["particles"], name
        assert result["outside_grid"] >= 10, name  # the clamped edge cells were exercised
        assert result["mismatched_particles"] == 0, name


def test_gpu_resume_is_bit_identical(checks):
    # with the multigrid hierarchy built before the stop and rebuilt from its stored matrix
    assert checks["resume"]["identical"]
    assert checks["resume"]["hierarchy_builds"] == [1, 1]


def test_outputs_of_a_gpu_run_match_the_cpu_run(checks):
    """diagnostics.csv and instruments.csv from the device-side statistics (the host arrays
    refreshed at frames only) against a CPU run, and unchanged when a callback makes the run
    refresh them every step."""
    result = checks["outputs"]
    assert result["gpu_host_every_step"] is False
    assert result["gpu_callback_host_every_step"] is True
    for kind in ("diagnostics", "instruments"):
        table = result[kind]
        assert table["rows"][0] == table["rows"][1] == 11, kind
        assert table["nan_equal"], kind
        assert table["largest_difference"] <= 1e-5, (kind, table["largest_difference"])
        assert table["callback_identical"], kind
    assert result["final_position"] <= 1e-6


def test_multigrid_needs_fewer_iterations_than_jacobi(checks):
    _agrees(checks["jacobi"], 3)
    amg = [row["gpu_iterations"] for row in checks["dam_break"]["steps"][:3]]
    jacobi = [row["gpu_iterations"] for row in checks["jacobi"]["steps"]]
    assert max(amg) < min(jacobi)


@no_gpu_here
def test_run_without_a_gpu_is_one_line_exit_2(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--device",
                           "gpu", "-o", str(out), "-q"], env=_env(False), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "gpu" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()  # nothing written


def test_unknown_device_is_refused(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--device",
                           "tpu", "-o", str(tmp_path / "r"), "-q"], env=_env(False),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "unknown device" in proc.stderr


@pytest.mark.parametrize("key, value, named", [
    ("scheme.source_term", "khayyer-gotoh", "scheme.source_term"),
    ("scheme.surface_detection", "centroid", "scheme.surface_detection"),
    ("scheme.gradient", "cmps", "scheme.gradient"),
    ("scheme.laplacian", "higher-order", "scheme.laplacian"),
    ("scheme.wall_pressure", "extrapolated", "scheme.wall_pressure"),
    ("scheme.velocity_filter", 0.2, "scheme.velocity_filter"),
    ("scheme.shifting", 2.0, "scheme.shifting"),
])
def test_cpu_only_strategies_are_named(key, value, named):
    case = load_case("dam-break", {key: value})
    reason = unsupported(case)
    assert reason is not None and reason.startswith(named) and "CPU-only" in reason


def test_gpu_strategies_are_accepted():
    for preset in ("standard", "textbook"):
        assert unsupported(load_case("dam-break", {"scheme.preset": preset})) is None
    assert unsupported(load_case("dam-break")) is None
    assert unsupported(load_case("dam-break-3d")) is None


def test_bench_gpu_rows_under_the_simulator(tmp_path, monkeypatch):
    """The benchmark's GPU rows (what `mpsflow bench --device gpu` writes on a GPU machine)
    come out of the worker, beside the CPU row of the same size, here under the simulator
    (whose times mean nothing; the CLI refuses to time it)."""
    pytest.importorskip("numba.cuda")
    from mpsflow.studies.bench import run_bench

    monkeypatch.setenv("NUMBA_ENABLE_CUDASIM", "1")
    rows = run_bench(tmp_path, ["0.05"], [1], warmup=1, steps=2, device="gpu")
    assert [r["threads"] for r in rows] == [1, "GPU"]
    assert all("error" not in r for r in rows), rows
    gpu = rows[1]
    assert gpu["device"] == "gpu" and gpu["particles"] == rows[0]["particles"]
    assert 50 < gpu["device_bytes_per_particle"] < 2000
    assert gpu["hierarchy_builds"] == 0 and gpu["ppe_iterations"] > 0
    table = (tmp_path / "bench.md").read_text()
    assert "| GPU |" in table and "device:" in table


@no_gpu_here
def test_bench_refuses_the_simulator_and_a_missing_gpu(tmp_path):
    for simulator, words in ((True, "simulator"), (False, "no CUDA GPU")):
        proc = subprocess.run([sys.executable, "-m", "mpsflow.cli", "bench", "--device", "gpu",
                               "--sizes", "0.05", "-o", str(tmp_path / "b")],
                              env=_env(simulator), capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_every_kernel_launch_compiles_for_a_gpu(checks, tmp_path):
    """Each kernel, with the argument types of every launch of the simulator runs above,
    compiled to PTX for compute capability 8.0 (type inference and lowering for the real CUDA
    target, which the simulator never does). Needs NVVM (numba-cuda[cu12], in the test
    extras)."""
    launches = tmp_path / "launches.json"
    launches.write_text(json.dumps(checks["launches"]))
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "gpu" / "ptx_check.py"),
                           str(launches)], env=_env(False), capture_output=True, text=True,
                          timeout=900)
    if proc.returncode == 3:
        pytest.skip(json.loads(proc.stdout)["error"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["failures"] == []
    assert result["compiled"] == len(checks["launches"]) >= 40
