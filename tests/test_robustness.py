"""Robustness: mangled input, blow-ups, checkpoints and restart, signals, kills, full disks."""

import errno
import os
import signal
import subprocess
import sys
import time

import h5py
import meshio
import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mpsflow import Simulation, load_case
from mpsflow.cli import app
from mpsflow.config import load_case_data
from mpsflow.diagnostics import COLUMNS
from mpsflow.errors import CaseError, SimulationError
from mpsflow.particles import FLUID

QUICK = {"output.vtu": False, "output.figures": False}


def cli(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "mpsflow.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


# ----------------------------------------------------------------------------- bad input

_values = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                    st.lists(st.floats(-10, 10), max_size=4),
                    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2))


def _paths(data, prefix=()):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))
        yield (*prefix, key)


_BASE, _ = load_case_data("dam-break")
_KEYS = sorted(_paths(_BASE))


def _mangle(data, path, value):
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {}) if isinstance(node, dict) else {}
    if isinstance(node, dict):
        node[path[-1]] = value


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                    HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.sampled_from(_KEYS), _values), min_size=1, max_size=4),
       extra=st.booleans())
def test_mangled_case_files_never_give_a_traceback(tmp_path, changes, extra):
    import copy

    data = copy.deepcopy(_BASE)
    for path, value in changes:
        _mangle(data, path, value)
    if extra:
        data["unexpected_key"] = 1
    try:
        text = tomli_w.dumps({k: v for k, v in data.items()})
    except (TypeError, ValueError):
        text = "name = [broken"
    path = tmp_path / "case.toml"
    path.write_text(text)
    result = CliRunner().invoke(app, ["show", str(path)])
    assert result.exit_code in (0, 2), result.output
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        assert "error:" in result.output


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blob=st.binary(max_size=200))
def test_random_bytes_as_case_file(tmp_path, blob):
    path = tmp_path / "case.toml"
    path.write_bytes(blob)
    result = CliRunner().invoke(app, ["show", str(path)])
    assert result.exit_code in (0, 2)
    assert "Traceback" not in result.output


def test_output_path_under_a_file_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--out",
                             str(blocker / "run")], capture_output=True, text=True)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert blocker.read_text() == "x"


def test_not_enough_disk_space_is_refused_before_writing(tmp_path, monkeypatch):
    import shutil

    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**6, 10**6 - 1000, 1000))
    with pytest.raises(CaseError, match="not enough free disk space"):
        Simulation(load_case("dam-break"), output_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_disk_full_during_the_run_exits_3_and_keeps_files_readable(tmp_path, monkeypatch):
    from mpsflow import output

    calls = {"n": 0}
    original = output.HDF5Writer.frame

    def failing(self, sim):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        original(self, sim)

    monkeypatch.setattr(output.HDF5Writer, "frame", failing)
    result = CliRunner().invoke(app, ["run", "dam-break", "--set", "time.end_time=0.1",
                                      "--set", "output.figures=false", "--out",
                                      str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 3
    assert "disk full" in result.output
    with h5py.File(tmp_path / "run" / "frames.h5", "r") as f:
        assert f["time"].shape[0] == 2


# ----------------------------------------------------------------------------- blow-ups

def test_courant_limit_stops_the_run_and_keeps_the_last_good_state(tmp_path):
    case = load_case("dam-break", {**QUICK, "time.end_time": 0.2, "time.courant_limit": 0.05})
    sim = Simulation(case, output_dir=tmp_path / "run")
    with pytest.raises(SimulationError, match="Courant number .*particle"):
        sim.run()
    failed_at = sim.step_index
    with h5py.File(tmp_path / "run" / "checkpoint.h5", "r") as f:
        assert int(f.attrs["step"]) == failed_at
        speed = np.linalg.norm(f["particles/velocity"][()], axis=1).max()
    assert speed * case.time.dt / case.particles.spacing <= 0.05


def test_non_finite_values_are_detected():
    sim = Simulation(load_case("dam-break", {"time.end_time": 0.01}))
    sim.particles.velocity[0] = np.nan
    with pytest.raises(SimulationError, match="non-finite"):
        sim.run()


def test_particles_leaving_the_domain_are_counted_not_deleted():
    sim = Simulation(load_case("dam-break", {"time.end_time": 0.01}))
    p = sim.particles
    k = int(np.flatnonzero(p.kind == FLUID)[-1])
    p.position[k] = [5.0, 0.3]
    sim.run()
    outside = COLUMNS.index("n_outside")
    assert all(r[outside] == 1 for r in sim.rows[1:])  # every step
    assert p.count(FLUID) == 200
    assert sim.summary["fluid_outside_domain_max"] == 1


# ----------------------------------------------------------------------------- restart

def _state(run_dir):
    with h5py.File(run_dir / "frames.h5", "r") as f:
        return {n: f[n][-1] for n in ("position", "velocity", "pressure_raw", "pressure",
                                      "number_density", "surface")}, f["step"][:]


@pytest.mark.parametrize("preset", ["standard", "tanaka-masunaga"])
def test_resumed_run_is_bit_identical(tmp_path, preset):
    base = {**QUICK, "output.interval": 0.01}
    scheme = {} if preset == "standard" else {"scheme.preset": preset}

    def case(end):
        data, _ = load_case_data("dam-break")
        if scheme:
            data["scheme"] = {"preset": preset}
        from mpsflow.config import apply_overrides, validate_case
        apply_overrides(data, {**base, "time.end_time": end})
        return validate_case(data)

    Simulation(case(0.12), output_dir=tmp_path / "full").run()
    Simulation(case(0.06), output_dir=tmp_path / "half").run()
    Simulation(case(0.12), output_dir=tmp_path / "half", resume=True).run()
    full, steps_full = _state(tmp_path / "full")
    half, steps_half = _state(tmp_path / "half")
    assert list(steps_full) == list(steps_half)
    for name in full:
        assert np.array_equal(full[name], half[name]), name
    a = (tmp_path / "full" / "diagnostics.csv").read_text()
    b = (tmp_path / "half" / "diagnostics.csv").read_text()
    assert a == b


def test_resume_rejects_other_changes(tmp_path):
    Simulation(load_case("dam-break", {**QUICK, "time.end_time": 0.01}),
               output_dir=tmp_path / "r").run()
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "--resume",
                             str(tmp_path / "r"), "--set", "time.dt=0.0005"],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "only time.end_time" in result.stderr


# ----------------------------------------------------------------------------- signals, kills

def _wait_for_steps(path, steps, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.is_file() and len(path.read_text().splitlines()) > steps:
            return
        if proc.poll() is not None:
            raise AssertionError(proc.stderr.read())
        time.sleep(0.2)
    raise AssertionError("run did not start")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_the_step_checkpoints_and_exits_130(tmp_path, signum):
    out = tmp_path / "run"
    proc = cli("run", "dam-break", "--set", "time.end_time=5.0", "--set",
               "output.figures=false", "--out", out, "--quiet")
    _wait_for_steps(out / "diagnostics.csv", 60, proc)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "resume with: mpsflow run --resume" in err
    with h5py.File(out / "checkpoint.h5", "r") as f:
        stopped = int(f.attrs["step"])
    lines = (out / "diagnostics.csv").read_text().splitlines()
    assert int(lines[-1].split(",")[1]) == stopped  # flushed up to the checkpoint
    with h5py.File(out / "frames.h5", "r") as f:
        assert f["time"].shape[0] >= 1
    resumed = subprocess.run([sys.executable, "-m", "mpsflow.cli", "run", "--resume", str(out),
                              "--set", f"time.end_time={(stopped + 20) * 0.001:.3f}",
                              "--quiet"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    lines = (out / "diagnostics.csv").read_text().splitlines()
    assert int(lines[-1].split(",")[1]) == stopped + 20
    steps = [int(line.split(",")[1]) for line in lines[1:]]
    assert steps == list(range(stopped + 21))


@pytest.mark.parametrize("delay", [0.3, 1.1, 2.3])
def test_sigkill_leaves_every_finished_frame_readable(tmp_path, delay):
    out = tmp_path / "run"
    proc = cli("run", "dam-break", "--set", "time.end_time=5.0", "--set", "output.interval=0.002",
               "--set", "output.figures=false", "--out", out, "--quiet")
    _wait_for_steps(out / "diagnostics.csv", 10, proc)
    time.sleep(delay)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    with h5py.File(out / "frames.h5", "r") as f:  # openable as it was left
        assert f["time"].shape[0] >= 1
    from mpsflow.output import rebuild_frames_index

    assert rebuild_frames_index(out)
    files = [p for p in (out / "frames").glob("frame_*.h5") if not p.name.endswith(".tmp")]
    with h5py.File(out / "frames.h5", "r") as f:
        n = f["time"].shape[0]
        assert n == len(files)  # every finished frame file is indexed
        assert np.all(np.isfinite(f["position"][n - 1]))
    # Finished frames were renamed into place whole; a torn one can only be a *.tmp.vtu.
    pvd = (out / "frames.pvd").read_text()
    finished = sorted(v for v in (out / "frames").glob("frame_*.vtu")
                      if not v.name.endswith(".tmp.vtu"))
    assert finished
    for vtu in finished:
        assert vtu.name in pvd or vtu == finished[-1]  # the pvd is rewritten right after
        assert meshio.read(vtu).points.shape[0] == 584
