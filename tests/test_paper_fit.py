"""The fit of the paper's unstated settings (issue 14): how shares are read from a run, how a
full setting is scored, the cache, and the layer settings it varies.

What must hold: a count setting reads exactly the share it names from the per-step counts
(checked on synthetic series with known answers); the score's rms and trends follow their
definitions; a run that stopped early scores no share after its stop; the evaluation cache
resumes (a cached run setting is not run again); the wall-layer settings build the walls they
name.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpsflow.studies import paper_fit as pf


def synthetic_cell(neg_fluid, neg_wall=None, surface=None, n_fluid=100, n_wall=50, dt=0.0005):
    neg_wall = [0] * len(neg_fluid) if neg_wall is None else neg_wall
    surface = [0] * len(neg_fluid) if surface is None else surface
    return {"dt": dt, "n_fluid": n_fluid, "n_wall": n_wall, "neg_fluid": list(neg_fluid),
            "neg_wall": list(neg_wall), "surface_fluid": list(surface), "depths": {},
            "status": "done", "message": ""}


def test_count_settings_read_the_share_they_name():
    # 20 steps to 0.01 s at dt = 0.0005: a step-parity oscillation 60 / 0 of 100 particles.
    series = [60, 0] * 10
    cell = synthetic_cell(series, neg_wall=[10] * 20, surface=[20] * 20)
    base = {"population": "fluid", "statistic": "at-end"}
    assert pf.share(cell, base, 0.01) == pytest.approx(0.0)  # step 20 is an even step
    assert pf.share(cell, base, 0.0095) == pytest.approx(60.0)  # step 19
    assert pf.share(cell, {**base, "statistic": "time-mean"}, 0.01) == pytest.approx(30.0)
    # second half: steps 11..20, again half of them at 60
    assert pf.share(cell, {**base, "statistic": "second-half-mean"}, 0.01) == pytest.approx(30.0)
    walls = {**base, "population": "fluid+wall"}
    assert pf.share(cell, walls, 0.01) == pytest.approx(100 * 10 / 150)
    inner = {**base, "population": "inner", "statistic": "time-mean"}  # 60 of 80 inner, or 0
    assert pf.share(cell, inner, 0.01) == pytest.approx(100 * 30 / 80)
    non_positive = {**base, "population": "non-positive"}  # the 20 surface particles at P = 0
    assert pf.share(cell, non_positive, 0.0095) == pytest.approx(80.0)
    # a run that stopped after 20 steps has no share at 0.02 s
    assert math.isnan(pf.share(cell, base, 0.02))


def _evaluation(table_share, figure5_share):
    """An evaluation whose cells hold constant shares: table_share(dl, re), figure5_share(dt)."""
    cells = {}
    for dl in pf.SPACINGS:
        for re in pf.RADII:
            k = int(round(table_share(dl, re)))
            cells[f"t3-{dl}-{re}"] = synthetic_cell([k] * 400)
    for dt in pf.DT_VALUES:
        if dt != pf.TABLE3_DT:
            steps = int(round(pf.FIGURE5_END / dt))
            cells[f"f5-{dt}"] = synthetic_cell([int(round(figure5_share(dt)))] * steps, dt=dt)
    # the Figure-5 run at 0.0005 s is the (0.008, 2.1) Table-3 cell
    return {"run": dict(pf.AS_WRITTEN_RUN), "key": "x", "cells": cells}


def test_score_is_the_rms_to_the_paper_and_checks_both_trends():
    count = dict(pf.AS_WRITTEN_COUNT)
    exact = _evaluation(lambda dl, re: pf.PAPER_TABLE3[(dl, re)],
                        lambda dt: {0.01: 1, 0.005: 2, 0.001: 5}[dt])
    s = pf.score(exact, count)
    # shares are whole particles of 100: the rms is that of the rounding
    expected = math.sqrt(np.mean([(round(v) - v) ** 2 for v in pf.PAPER_TABLE3.values()]))
    assert s["rms"] == pytest.approx(expected)
    assert s["re_trend"] and s["dt_trend"] and s["objective"] == pytest.approx(s["rms"])
    # shifted by 10 points everywhere: rms 10 (up to rounding), trends unchanged
    shifted = pf.score(_evaluation(lambda dl, re: round(pf.PAPER_TABLE3[(dl, re)]) + 10,
                                   lambda dt: 1), count)
    rounded = math.sqrt(np.mean([(round(v) + 10 - v) ** 2 for v in pf.PAPER_TABLE3.values()]))
    assert shifted["rms"] == pytest.approx(rounded)
    # re trend broken at one dL: re = 4.1 below 2.1 at dL = 0.010
    broken = pf.score(_evaluation(lambda dl, re: 5 if (dl, re) == (0.010, 4.1) else 20,
                                  lambda dt: 1), count)
    assert not broken["re_trend"]
    assert broken["objective"] == pytest.approx(broken["rms"] + pf.TREND_PENALTY)
    # dt trend broken: the share at 0.001 s above the one at 0.0005 s (20 %)
    dt_broken = pf.score(_evaluation(lambda dl, re: 20 + re, lambda dt: 30 if dt == 0.001 else 1),
                         count)
    assert dt_broken["re_trend"] and not dt_broken["dt_trend"]


def test_flatness_and_next_best_count_distinct_settings():
    def entry(rms, relaxation, statistic, initial="zero"):
        return {"run": {**pf.AS_WRITTEN_RUN, "relaxation": relaxation,
                        "initial_pressure": initial},
                "count": {**pf.AS_WRITTEN_COUNT, "statistic": statistic}, "rms": rms,
                "score": {"table": {(0.01, 2.1): rms}}}

    ranked = [entry(10.0, 1.0, "at-end"), entry(11.0, 1.0, "time-mean"),
              entry(11.5, 0.5, "at-end"),
              entry(11.5, 0.5, "at-end", "hydrostatic"),  # the same shares: not distinct
              entry(13.0, 0.2, "at-end")]
    flat = pf.flatness(ranked)
    assert flat["count"] == 4 and flat["best"] == 10.0
    assert flat["values"]["relaxation"] == [0.5, 1.0]
    assert flat["values"]["statistic"] == ["at-end", "time-mean"]
    assert flat["values"]["gradient"] == ["standard"]
    distinct = pf.distinct_next_best(ranked, 5)
    assert [d["run"]["relaxation"] for d in distinct] == [1.0, 0.5, 0.2]


def test_one_at_a_time_changes_exactly_one_setting():
    plan = pf.one_at_a_time(pf.AS_WRITTEN_RUN)
    assert plan[0][2] == pf.AS_WRITTEN_RUN
    assert len(plan) == 1 + sum(len(v) - 1 for v in pf.RUN_SPACE.values())
    for name, value, run in plan[1:]:
        changed = [k for k in run if run[k] != pf.AS_WRITTEN_RUN[k]]
        assert changed == [name] and run[name] == value


def test_the_cache_resumes_without_running_again(tmp_path, monkeypatch):
    calls = []

    def fake_evaluate(run, longest_end=None):
        calls.append(pf.run_key(run))
        return {"run": run, "key": pf.run_key(run), "cells": {}, "seconds": 0.0}

    monkeypatch.setattr(pf, "evaluate", fake_evaluate)
    runs = [dict(pf.AS_WRITTEN_RUN), {**pf.AS_WRITTEN_RUN, "clamp": True}]
    with pf.Evaluator(tmp_path, workers=1) as evaluate_many:
        first = evaluate_many(runs + runs[:1])  # a duplicate in one batch runs once
    assert len(calls) == 2 and [e["key"] for e in first] == [pf.run_key(r) for r in runs + runs[:1]]
    with pf.Evaluator(tmp_path, workers=1) as evaluate_many:
        again = evaluate_many(runs)
    assert len(calls) == 2 and [e["run"] for e in again] == runs


def test_case_overrides_follow_the_radius_mode_and_layers():
    from mpsflow.config import load_case

    run = {**pf.AS_WRITTEN_RUN, "radii": "ppe", "layers": "2+4"}
    case = load_case("dam-break", pf.case_overrides(run, 0.01, 4.1, 0.0005, 0.01))
    assert (case.radii.number_density, case.radii.gradient, case.radii.laplacian) == (2.1, 2.1, 4.1)
    d = case.derived()
    assert (d.wall_layers, d.boundary_layers) == (2, 4)
    run = {**pf.AS_WRITTEN_RUN, "radii": "ppe+gradient", "layers": "3+auto"}
    case = load_case("dam-break", pf.case_overrides(run, 0.01, 3.1, 0.0005, 0.01))
    assert (case.radii.number_density, case.radii.gradient) == (2.1, 3.1)
    assert case.derived().wall_layers == 3


def test_wall_layer_settings_build_the_walls_they_name():
    from mpsflow.config import load_case
    from mpsflow.errors import CaseError
    from mpsflow.geometry import build_geometry
    from mpsflow.particles import DUMMY, FLUID, WALL

    counts = {}
    for layers in [(2, None), (1, None), (3, None), (2, 4)]:
        o = {"particles.spacing": 0.02, "particles.wall_layers": layers[0], "re": 4.1}
        if layers[1] is not None:
            o["particles.boundary_layers"] = layers[1]
        kind = build_geometry(load_case("dam-break", o)).particles.kind
        counts[layers] = {k: int(np.sum(kind == k)) for k in (FLUID, WALL, DUMMY)}
    # the fluid is the same; WALL grows with the wall layers at a fixed total
    assert len({c[FLUID] for c in counts.values()}) == 1
    assert counts[(1, None)][WALL] < counts[(2, None)][WALL] < counts[(3, None)][WALL]
    assert (counts[(1, None)][WALL] + counts[(1, None)][DUMMY]
            == counts[(2, None)][WALL] + counts[(2, None)][DUMMY])
    # four layers in all at re = 4.1 (mps.c's layering kept) against the default six: fewer
    # dummies, and the WALL particles differ only by the top rows of the two missing layers
    # (mps.c makes every layer's top row WALL): 2 walls x 2 layers x 2 rows
    assert counts[(2, 4)][DUMMY] < counts[(2, None)][DUMMY]
    assert counts[(2, None)][WALL] - counts[(2, 4)][WALL] == 8
    with pytest.raises(CaseError, match="boundary_layers = 1 is below"):
        load_case("dam-break", {"particles.wall_layers": 2, "particles.boundary_layers": 1})


def test_optuna_search_asks_the_trials_and_replays_them_identically():
    """A seeded TPE given the same history asks the same trials: that is what makes a rerun of
    `mpsflow fit` resume from its cache. Synthetic evaluations: the shares follow gamma only."""
    pytest.importorskip("optuna")

    def fake(runs):
        out = []
        for run in runs:
            g = float(run["relaxation"])
            ev = _evaluation(lambda dl, re: pf.PAPER_TABLE3[(dl, re)] + 40 * g,
                             lambda dt: {0.01: 1, 0.005: 2, 0.001: 3}[dt])
            ev["run"], ev["key"] = run, pf.run_key(run)
            out.append(ev)
        return out

    seeds = fake([dict(pf.AS_WRITTEN_RUN)])
    first = pf.optuna_search(fake, 12, 3, seed=5, seeds=seeds)
    again = pf.optuna_search(fake, 12, 3, seed=5, seeds=seeds)
    assert len(first) == 12 and first == again


@pytest.mark.parametrize("args, message", [
    (["study", "negative-pressure", "--preset", "papr"], "did you mean 'paper'"),
    (["fit", "--trials", "-1"], "--trials -1"),
    (["fit", "--top", "12"], "--top 12"),
])
def test_bad_fit_and_study_options_are_one_line_errors(tmp_path, args, message):
    import subprocess
    import sys

    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mpsflow.cli", *args, "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()  # nothing written


def test_perturbation_moves_the_fluid_only_by_the_seeded_amount():
    """Ensemble members: every fluid particle moves by at most perturbation * l0 per
    coordinate, the walls not at all; the same seed gives the same particles, another seed
    others; perturbation 0 is the exact lattice."""
    from mpsflow.config import load_case
    from mpsflow.geometry import build_geometry
    from mpsflow.particles import FLUID

    base = {"particles.spacing": 0.02}
    exact = build_geometry(load_case("dam-break", base)).particles
    member = {**base, "particles.perturbation": 1e-6, "particles.seed": 3}
    one = build_geometry(load_case("dam-break", member)).particles
    same = build_geometry(load_case("dam-break", member)).particles
    other = build_geometry(load_case("dam-break", {**member, "particles.seed": 4})).particles
    fluid = exact.kind == FLUID
    moved = np.abs(one.position - exact.position)
    assert np.all(moved[~fluid] == 0.0)
    assert moved[fluid].max() <= 1e-6 * 0.02 and moved[fluid].max() > 0.5e-6 * 0.02
    assert np.array_equal(one.position, same.position)
    assert not np.array_equal(one.position, other.position)
    run = {**pf.AS_WRITTEN_RUN, "seed": 2}
    assert pf.run_key(run) != pf.run_key(pf.AS_WRITTEN_RUN)
    o = pf.case_overrides(run, 0.01, 2.1, 0.0005, 0.01)
    assert o["particles.perturbation"] == pf.PERTURBATION and o["particles.seed"] == 2
    assert "particles.seed" not in pf.case_overrides(pf.AS_WRITTEN_RUN, 0.01, 2.1, 0.0005, 0.01)
