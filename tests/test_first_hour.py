"""A newcomer's rough edges (issue 16): stopping a sweep, resuming a finished run, the speed of
a resumed run, presets on the command line, messages, hints, help and thread choice."""

import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from mpsflow import Simulation, load_case
from mpsflow.cli import app
from mpsflow.config import PRESETS
from mpsflow.errors import CaseError
from mpsflow.output import atomic_target

TINY = {"time.end_time": 0.03, "output.interval": 0.01, "output.figures": False,
        "output.vtu": False}


def cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "mpsflow.cli", *map(str, args)],
                          capture_output=True, text=True, **kwargs)


def set_args(overrides):
    out = []
    for key, value in overrides.items():
        out += ["--set", f"{key}={json.dumps(value) if isinstance(value, bool) else value}"]
    return out


# ------------------------------------------------------------------ resume of a finished run

def test_resume_of_a_finished_run_changes_nothing_and_says_so(tmp_path):
    out = tmp_path / "run"
    assert cli("run", "dam-break", *set_args(TINY), "--out", out, "-q").returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    result = cli("run", "--resume", out)
    assert result.returncode == 0, result.stderr
    assert "finished" in result.stdout and "nothing to do" in result.stdout
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before  # summary.json, diagnostics, checkpoint: byte for byte


def test_resumed_speed_counts_the_whole_run(tmp_path):
    """Wall time and step count of the summary cover the same steps: both segments."""
    out = tmp_path / "run"
    first = Simulation(load_case("dam-break", TINY), output_dir=out).run()
    case = load_case(out / "case.toml", {"time.end_time": 0.06})
    second = Simulation(case, output_dir=out, resume=True).run()
    assert second["steps"] == 60 and second["resumed_from_step"] == 30
    # The total includes the first segment's time, read back from the checkpoint ...
    assert second["wall_time_s"] > first["wall_time_s"]
    # ... and the speed is the whole run's steps over that total.
    n = second["n_fluid"] + second["n_wall"] + second["n_dummy"]
    assert second["particle_steps_per_s"] == pytest.approx(n * 60 / second["wall_time_s"])
    assert second["seconds_per_step"] == pytest.approx(second["wall_time_s"] / 60)


# ------------------------------------------------------------------ stopping a sweep

def _wait_for(predicate, proc, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc.poll() is not None:
            raise AssertionError(proc.communicate()[1])
        time.sleep(0.2)
    raise AssertionError("timed out")


def _steps_done(directory):
    path = directory / "diagnostics.csv"
    return len(path.read_text().splitlines()) - 1 if path.is_file() else 0


@pytest.mark.parametrize("workers", [1, 2])
def test_sigint_stops_the_whole_sweep_and_a_rerun_resumes_it(tmp_path, workers):
    out = tmp_path / "sweep"
    # Four cases of 2,000 steps: long enough that the signal lands in the first ones.
    args = ["sweep", "dam-break", "--grid", "time.dt=0.001,0.00099,0.00098,0.00097",
            "--set", "time.end_time=2.0", "--set", "output.figures=false",
            "--set", "output.vtu=false", "--out", out, "--workers", workers, "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "mpsflow.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    first = out / "dt=0.001"
    _wait_for(lambda: _steps_done(first) > 100, proc)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT" in err and "Traceback" not in err and "error" not in err
    rows = (out / "sweep.csv").read_text().splitlines()[1:]
    statuses = [row.split(",")[2] for row in rows]
    assert statuses.count("interrupted") >= 2  # no case started after the signal
    stopped = [row.split(",")[0] for row in rows if ",interrupted," in row
               and "not started" not in row]
    assert stopped  # a running case checkpointed part-way
    again = cli(*args, timeout=600)
    assert again.returncode == 0, again.stderr
    for name in stopped:  # ... and continued from its checkpoint, with every step once
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["resumed_from_step"] > 0
        steps = [int(line.split(",")[1])
                 for line in (out / name / "diagnostics.csv").read_text().splitlines()[1:]]
        assert steps == list(range(summary["steps"] + 1))


def test_local_cluster_does_not_claim_the_dashboard_port():
    import socket

    from mpsflow.studies.sweep import local_cluster

    blocker = socket.socket()
    try:
        blocker.bind(("127.0.0.1", 8787))
    except OSError:
        pass  # taken already: the cluster must not warn either way
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cluster = local_cluster(1)
            cluster.close()
        assert not [w for w in caught if "8787" in str(w.message)]
    finally:
        blocker.close()


# ------------------------------------------------------------------ presets on the command line

def test_preset_option_takes_the_preset_whole():
    case = load_case("dam-break", preset="textbook")
    scheme = case.scheme.model_dump()
    for key, value in PRESETS["textbook"]["scheme"].items():
        assert scheme[key] == value, key
    assert case.radii.laplacian == 3.1  # the radius mps.c uses, named by the preset
    # The same case as a case file whose scheme table holds only the preset:
    data = case.model_dump()
    assert data["scheme"]["relaxation"] == 0.2 and data["scheme"]["compressibility"] == 0.45e-9
    # --set applies after --preset
    tuned = load_case("dam-break", {"scheme.relaxation": 0.5}, preset="textbook")
    assert tuned.scheme.relaxation == 0.5 and tuned.scheme.compressibility == 0.45e-9


def test_set_preset_warns_about_the_case_keys_that_shadow_it(tmp_path):
    notes = []
    case = load_case("dam-break", {"scheme.preset": "textbook"}, notes=notes)
    assert case.scheme.relaxation == 1.0  # the case file's value wins, as a TOML key does
    assert len(notes) == 1
    for key in ("scheme.relaxation", "scheme.compressibility", "radii.laplacian"):
        assert key in notes[0]
    assert "--preset textbook" in notes[0]
    result = cli("show", "dam-break", "--set", "scheme.preset=textbook")
    assert result.returncode == 0 and "warning" in result.stderr
    assert cli("show", "dam-break", "--preset", "textbook").stderr == ""


def test_unknown_preset_is_one_line_with_a_hint(tmp_path):
    result = cli("run", "dam-break", "--preset", "textbok", "--out", tmp_path / "r")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "did you mean 'textbook'" in result.stderr
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------ keys, sections and hints

def test_re_sets_all_three_radii_in_set_as_in_grid():
    case = load_case("dam-break", {"re": 3.1})
    assert (case.radii.number_density, case.radii.gradient, case.radii.laplacian) == (3.1,) * 3


@pytest.mark.parametrize("where", ["file", "set"])
def test_a_misspelt_section_reads_the_same_in_a_file_and_in_set(tmp_path, where):
    if where == "file":
        path = tmp_path / "case.toml"
        path.write_text('name = "x"\n[tme]\ndt = 0.001\n')
        with pytest.raises(CaseError) as err:
            load_case(path)
    else:
        with pytest.raises(CaseError) as err:
            load_case("dam-break", {"tme.dt": 0.001})
    assert "unknown section 'tme' (did you mean 'time'?)" in str(err.value)


@pytest.mark.parametrize("key, hint", [
    ("time.dtt", "'dt'"), ("scheme.relaxtion", "'relaxation'"),
    ("geometry.bodies.tank.sizee", "'size'"), ("output.hdf", "'hdf5'"), ("nmae", "'name'")])
def test_unknown_keys_get_a_did_you_mean_hint(key, hint):
    with pytest.raises(CaseError, match=f"did you mean {hint}"):
        load_case("dam-break", {key: 1})


def test_figures_without_frames_is_refused():
    with pytest.raises(CaseError, match="figures = true needs frames"):
        load_case("dam-break", {"output.hdf5": False, "output.vtu": False})
    load_case("dam-break", {"output.hdf5": False})  # the VTU frames suffice


# ------------------------------------------------------------------ messages

def test_api_error_names_the_python_argument(tmp_path):
    out = tmp_path / "run"
    Simulation(load_case("dam-break", TINY), output_dir=out).run()
    with pytest.raises(CaseError, match="force=True in Python"):
        Simulation(load_case("dam-break", TINY), output_dir=out)
    Simulation(load_case("dam-break", TINY), output_dir=out, force=True).run()


def test_courant_message_shows_the_value_above_the_limit(tmp_path):
    # A limit just below what the first fast steps reach: the two numbers must differ in print.
    result = cli("run", "dam-break", "--set", "time.courant_limit=0.1001",
                 "--set", "output.figures=false", "--out", tmp_path / "r", "-q")
    assert result.returncode == 3
    found = re.search(r"Courant number ([0-9.e+-]+) above time.courant_limit = ([0-9.e+-]+)",
                      result.stderr)
    assert found, result.stderr
    assert float(found.group(1)) > float(found.group(2)) == 0.1001


def test_atomic_target_leaves_nothing_when_the_write_fails(tmp_path):
    target = tmp_path / "frames.h5"
    with pytest.raises(OSError):
        with atomic_target(target) as tmp:
            tmp.write_bytes(b"")
            raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_disk_full_message_and_no_temporary_files(tmp_path, monkeypatch):
    import errno

    import h5py

    calls = {"n": 0}
    original = h5py.VirtualLayout

    def layout(*args, **kwargs):  # frames.h5's index, written after its .tmp is opened
        calls["n"] += 1
        if calls["n"] > 12:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(*args, **kwargs)

    monkeypatch.setattr(h5py, "VirtualLayout", layout)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["run", "dam-break", "--set", "time.end_time=0.1",
                                      "--set", "output.figures=false", "--out", str(out),
                                      "--quiet"])
    assert result.exit_code == 3
    assert "disk full" in result.output and "None" not in result.output
    assert "--resume" in result.output
    assert not [p for p in out.rglob("*.tmp*")]


# ------------------------------------------------------------------ help and version

def _commands():
    return typer.main.get_command(app).commands


@pytest.mark.parametrize("name", sorted(["run", "sweep", "study", "compare", "validate",
                                         "bench", "plot", "cases", "show", "new", "export",
                                         "import", "docs"]))
def test_help_has_no_type_labels_and_every_option_is_explained(name):
    result = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for label in ("<bool>", "<str>", "<int", "<path>", "<float>", "[x>=", "{"):
        assert label not in result.output, (name, label)
    for param in _commands()[name].params:
        if param.name != "help" and not getattr(param, "hidden", False):
            assert param.help, (name, param.name)
            # rich reads [..] as markup and drops it: no help text may use square brackets
            assert "[" not in param.help, (name, param.name, param.help)


def test_version():
    from mpsflow import __version__

    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"mpsflow {__version__}"


# ------------------------------------------------------------------ threads

def test_threads_follow_the_free_cores(monkeypatch):
    import numba

    from mpsflow import simulation

    monkeypatch.delenv("MPSFLOW_THREADS", raising=False)
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 4)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(simulation, "busy_cores", lambda: 2.9)
    threads, reason = simulation.choose_threads(10**6)
    assert threads == 1 and "3 of 4 cores busy" in reason
    monkeypatch.setattr(simulation, "busy_cores", lambda: 0.1)
    assert simulation.choose_threads(10**6) == (4, "4 free cores")
    assert simulation.choose_threads(500)[0] == 1  # small runs: one thread regardless
    monkeypatch.setenv("MPSFLOW_THREADS", "2")
    assert simulation.choose_threads(10**6) == (2, "MPSFLOW_THREADS")


def test_busy_cores_reads_a_share_of_this_machine():
    from mpsflow.simulation import busy_cores

    busy = busy_cores(0.05)
    if busy is None:
        pytest.skip("no /proc/stat here")
    assert 0.0 <= busy <= (os.cpu_count() or 1) + 1e-9


def test_summary_says_how_many_threads_and_why():
    summary = Simulation(load_case("dam-break", {"time.end_time": 0.002})).run()
    assert summary["threads"] >= 1 and summary["threads_reason"]
    assert np.isfinite(summary["particle_steps_per_s"])


def test_readme_api_snippet_runs_twice(tmp_path, monkeypatch):
    """The README's first Python snippet, run twice in a row as a newcomer would (shortened)."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    snippet = readme.split("```python\n", 1)[1].split("```", 1)[0]
    assert '"time.end_time": 0.3' in snippet
    snippet = snippet.replace('"time.end_time": 0.3', '"time.end_time": 0.01')
    snippet = snippet.replace("print(stats.step, stats.ppe_iterations)", "None")
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        exec(compile(snippet, "README.md", "exec"), {})
    assert (tmp_path / "runs" / "db" / "summary.json").is_file()
