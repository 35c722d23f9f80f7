"""Sweeps (grid expansion, resumption, failure handling) and the negative-pressure study."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mpsflow.diagnostics import fluid_summary
from mpsflow.errors import CaseError
from mpsflow.studies.negative_pressure import run_study
from mpsflow.studies.sweep import (RADIUS_KEYS, expand_grid, overrides_of, parse_grid,
                                   plan_sweep, run_sweep)

TINY = {"time.end_time": 0.004, "output.interval": 0.002, "output.figures": False,
        "output.vtu": False}


def test_metric_on_a_hand_built_particle_set():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [9.0, 0.0]])
    vel = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 0.0], [0.0, 0.0], [100.0, 0.0]])
    kind = np.array([0, 0, 0, 0, 1], dtype=np.int8)  # the last one is a wall: not counted
    p_raw = np.array([-1.0, 0.0, 2.0, -3.0, -50.0])
    surface = np.array([0, 1, 0, 1, 0], dtype=np.int8)
    count, front, pmin, pmax, neg, neg_inner, inner, umax, walls, neg_walls = fluid_summary(
        pos, vel, kind, p_raw, surface)
    assert (count, neg, inner, neg_inner) == (4, 2, 2, 1)
    assert neg / count == 0.5 and neg_inner / inner == 0.5
    assert (front, pmin, pmax, umax) == (3.0, -3.0, 2.0, 5.0)
    # the wall particle is negative: counted in the with-walls share only (3 of 5)
    assert (walls, neg_walls) == (1, 1) and (neg + neg_walls) / (count + walls) == 0.6


def test_grid_expansion_and_linked_keys():
    grid = parse_grid(["time.dt=0.001,0.0005", "re=2.1,3.1", "radii.gradient+radii.laplacian=4.1"])
    points = expand_grid(grid)
    assert len(points) == 4
    assert points[0] == {"time.dt": 0.001, "re": 2.1, "radii.gradient+radii.laplacian": 4.1}
    assert [p["re"] for p in points] == [2.1, 3.1, 2.1, 3.1]
    ov = overrides_of(points[1])
    assert all(ov[k] == 4.1 for k in ("radii.gradient", "radii.laplacian"))
    assert overrides_of({"re": 3.1}) == {k: 3.1 for k in RADIUS_KEYS}
    with pytest.raises(CaseError):
        parse_grid(["time.dt"])
    with pytest.raises(CaseError):
        parse_grid(["time.dt=0.1", "time.dt=0.2"])


def test_bad_grid_value_is_rejected_before_anything_runs(tmp_path):
    with pytest.raises(CaseError, match="time.dt"):
        plan_sweep("dam-break", {"time.dt": [0.001, -1.0]}, tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_sweep_resumes_and_isolates_failures(tmp_path):
    base = {**TINY, "solver.method": "cg-jacobi", "solver.rtol": 1e-10}
    cases = plan_sweep("dam-break", {"solver.max_iterations": [2000, 1]}, tmp_path, base)
    results = run_sweep(cases, tmp_path, workers=1)
    assert [r.status for r in results] == ["done", "failed"]
    assert "did not converge" in results[1].message
    table = (tmp_path / "sweep.csv").read_text().splitlines()
    assert len(table) == 3 and ",failed," in table[2] and ",done," in table[1]
    summary = cases[0].directory / "summary.json"
    stamp = summary.stat().st_mtime_ns
    again = run_sweep(cases, tmp_path, workers=1)
    assert [r.status for r in again] == ["cached", "failed"]
    assert summary.stat().st_mtime_ns == stamp
    assert again[0].summary == json.loads(summary.read_text())


def test_sweep_cli_on_a_local_dask_cluster(tmp_path):
    out = tmp_path / "sweep"
    sets = [a for k, v in TINY.items() for a in ("--set", f"{k}={str(v).lower()}")]
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "sweep", "dam-break",
                             "--grid", "time.dt=0.002,0.001", *sets, "--out", str(out),
                             "--workers", "2", "--quiet"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    rows = (out / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",done," in r for r in rows[1:])
    assert (out / "dt=0.002" / "diagnostics.csv").is_file()


def test_sweep_cli_bad_grid_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "mpsflow.cli", "sweep", "dam-break",
                             "--grid", "time.nope=1,2", "--out", str(tmp_path / "s")],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "time.nope" in result.stderr
    assert not (tmp_path / "s").exists()


def test_negative_pressure_study_shows_the_papers_trends(tmp_path):
    """The whole study with the paper preset (36 cases, most 0.01 s) on two local workers.

    As written, the paper's trends: more negative-pressure particles at dt = 0.0005 s than at
    0.01 s, and at re = 4.1 dL than at 2.1 dL for every dL. If a trend fails, that is a
    finding to report, not to tune. Under the paper preset (the setting `mpsflow fit` found):
    both trends, and the nine Table-3 cells within the issue's 10 points rms of the paper."""
    result = run_study(tmp_path, workers=2, preset="paper")
    assert "failed" not in result
    assert result["trends"]["dt_smallest_exceeds_largest"]
    assert result["trends"]["re_largest_exceeds_smallest_at_every_dL"]
    for name in ("dt_sweep.csv", "table3_re-all.csv", "table3_re-all.md", "table3_re-ppe.csv",
                 "diagnosis.csv", "report.md", "figures/pressure_vs_number_density.png"):
        assert (tmp_path / name).is_file(), name
    report = (tmp_path / "report.md").read_text()
    assert "57.4" in report  # the paper's values stand beside ours
    # docs/negative-pressure.md is this report from an actual run: its tables must be what the
    # study computes now.
    from pathlib import Path
    docs = (Path(__file__).resolve().parents[1] / "docs" / "negative-pressure.md").read_text()
    for table in ("dt_sweep.md", "diagnosis.md"):
        assert (tmp_path / table).read_text().strip() in docs, table
    start = report.index("## re x dL grid")
    end = report.index("## Diagnosis per particle")
    assert report[start:end] in docs
    # the paper preset: its table is in the docs too, and it meets the targets
    preset = result["preset"]
    assert (tmp_path / "table3_paper.md").read_text().strip() in docs
    assert preset["rms"] <= 10.0, preset["rms"]
    assert preset["trends"]["re_largest_exceeds_smallest_at_every_dL"]
    assert preset["trends"]["dt_smallest_is_largest"]
    # the start-up oscillation of the as-written scheme: most of the column negative at
    # step 1, almost none at step 2 (docs/negative-pressure.md, "Why the negatives sit deep")
    series = result["start_up_series"]
    assert series[0] > 0.5 and series[1] < 0.05


def test_paper_preset_is_the_fits_chosen_setting():
    """The shipped preset is what `mpsflow fit` found (docs/paper-fit.json), not typed apart."""
    import json
    from pathlib import Path

    from mpsflow.config import PRESETS
    from mpsflow.studies.paper_fit import case_overrides
    from mpsflow.studies.negative_pressure import preset_count

    fit = json.loads((Path(__file__).resolve().parents[1] / "docs" / "paper-fit.json").read_text())
    best = fit["paper_preset"]
    assert best["rms"] <= 10.0 and best["figure3_reached_s"] >= 0.8
    # judged on its ensemble (fluid moved by up to 1e-6 l0), not on one run: every member
    # within the 10 points and keeping both trends
    ensemble = fit["ensemble"]
    assert ensemble["members"] >= 4 and ensemble["rms_max"] <= 10.0
    assert ensemble["re_trend"] == ensemble["dt_trend"] == ensemble["members"]
    wanted = case_overrides(best["run"], 0.01, 2.1, 0.0005, 0.01)
    from mpsflow.config import load_case

    fitted = load_case("dam-break", wanted)
    shipped = load_case("dam-break", {"particles.spacing": 0.01, "time.dt": 0.0005, "re": 2.1},
                        preset="paper")
    assert fitted.scheme.model_dump(exclude={"preset"}) == shipped.scheme.model_dump(
        exclude={"preset"})
    assert fitted.particles == shipped.particles
    assert fitted.physics.initial_pressure == shipped.physics.initial_pressure
    count = preset_count("paper")
    assert {k: count[k] for k in best["count"]} == best["count"]
    assert count["radii"] == best["run"]["radii"]
    assert PRESETS["paper"]["radii"] == {}


def test_sweep_submits_to_an_existing_scheduler(tmp_path):
    from mpsflow.studies.sweep import local_cluster

    cases = plan_sweep("dam-break", {"time.dt": [0.002]}, tmp_path, TINY)
    with local_cluster(1) as cluster:  # stands for a scheduler started elsewhere
        results = run_sweep(cases, tmp_path, scheduler=cluster.scheduler_address)
    assert [r.status for r in results] == ["done"]
    assert results[0].summary["steps"] == 2
