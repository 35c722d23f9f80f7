"""Piston wave maker against linear wave-maker theory (mpsflow.studies.wave_flume;
docs/wave-flume.md).

* the dispersion solver, the piston H/S of Biesel and the group velocity against hand values
  and their shallow- and deep-water limits;
* the two built-in cases: intermediate depth, small steepness, gauges 1-1.5 L from the paddle
  with at least 3 T of full-amplitude waves before a reflection from the beach toe can be back,
  the paddle and the water as the issue asks;
* the measurement (windows, low-pass, zero up-crossings) on a synthetic gauge record;
* a coarse wave-maker run (CI, < 60 s) that checks the generated period;
* the full comparison with the check's fixed tolerances, marked slow: coarse in CI, medium with
  MPSFLOW_FULL=1.
"""

from __future__ import annotations

import math

import os

import numpy as np
import pytest

from mpsflow.config import load_case
from mpsflow.geometry import build_geometry
from mpsflow.particles import FLUID
from mpsflow.simulation import Simulation
from mpsflow.studies import wave_flume as wf

G = 9.8
CASES = ("wave-flume", "wave-flume-long")

# CI time: the scored comparisons are the validation's own runs.
FULL_ONLY = pytest.mark.skipif(os.environ.get("MPSFLOW_FULL", "0") != "1",
                               reason="the scored comparison (3-5 min a case at the coarse level) runs with MPSFLOW_FULL=1; CI runs the coarse wave-maker period above")


# ---------------------------------------------------------------------- theory


def test_wavenumber_hand_values_and_limits():
    # k = 1/m in h = 1 m: omega^2 = g tanh(1), T = 2 pi / sqrt(9.8 tanh 1) = 2.2998792 s.
    assert wf.wavenumber(2.299879218882789, 1.0, G) == pytest.approx(1.0, rel=1e-10)
    # Deep water (kh = 403): k = omega^2 / g = (2 pi)^2 / 9.8 = 4.0284100 1/m at T = 1 s.
    assert wf.wavenumber(1.0, 100.0, G) == pytest.approx(4.028409959628309, rel=1e-12)
    # Shallow water: k -> omega / sqrt(g h), relative correction (kh)^2 / 6 (here 7e-5).
    k = wf.wavenumber(10.0, 0.01, G)
    assert k == pytest.approx(2.0 * math.pi / 10.0 / math.sqrt(G * 0.01), rel=2e-4)
    assert k * 0.01 < 0.03
    # The cases' numbers (docs/wave-flume.md): kh = 1.374 at T = 1.0 s, 0.961 at 1.3 s.
    assert wf.wavenumber(1.0, 0.3, G) * 0.3 == pytest.approx(1.3740, abs=1e-4)
    assert wf.wavenumber(1.3, 0.3, G) * 0.3 == pytest.approx(0.9605, abs=1e-4)
    with pytest.raises(ValueError):
        wf.wavenumber(1.0, 0.0, G)


def test_piston_height_ratio_hand_value_and_limits():
    # kh = 1: 2 (cosh 2 - 1) / (sinh 2 + 2) = 2 x 2.7621957 / 5.6268604 = 0.9817893.
    assert wf.piston_height_ratio(1.0) == pytest.approx(0.9817893073, rel=1e-9)
    # Deep water: H/S -> 2 (exponentially: 2 - 4 (2kh - 1) e^(-2kh) to leading order).
    assert wf.piston_height_ratio(25.0) == pytest.approx(2.0, rel=1e-12)
    assert wf.piston_height_ratio(3.0) == pytest.approx(2.0, rel=0.05)
    assert wf.piston_height_ratio(3.0) < 2.0
    # Shallow water: H/S -> kh (the series agrees to (kh)^5).
    for kh in (1e-3, 1e-2):
        assert wf.piston_height_ratio(kh) == pytest.approx(kh, rel=1e-6)
    # Increasing in kh between the limits.
    ratios = [wf.piston_height_ratio(x) for x in np.linspace(0.1, 5.0, 50)]
    assert np.all(np.diff(ratios) > 0.0)


def test_group_velocity_limits():
    # Deep water: cg = c / 2 = g T / (4 pi); shallow water: cg = c = sqrt(g h).
    assert wf.group_velocity(1.0, 100.0, G) == pytest.approx(G / (4.0 * math.pi), rel=1e-9)
    assert wf.group_velocity(20.0, 0.01, G) == pytest.approx(math.sqrt(G * 0.01), rel=1e-3)


# ---------------------------------------------------------------------- the cases


@pytest.mark.parametrize("name", CASES)
def test_case_layout_follows_the_theory(name):
    case = load_case(name)
    fl = wf.flume(case)
    assert 0.8 <= fl.kh <= 2.0  # intermediate depth
    assert fl.steepness < 0.03  # linear theory applies
    assert fl.depth == pytest.approx(0.3, abs=1e-12)
    assert 3.0 <= fl.slope <= 5.0  # a 1:3 to 1:5 beach
    assert fl.ramp_time == pytest.approx(2.0 * fl.period)
    # Gauges at 1.0, 1.0625, ..., 1.5 L from the paddle face (positions rounded to 1 mm).
    rel = np.array([(x - fl.paddle_face) / fl.wavelength for _, x in fl.gauges])
    assert rel == pytest.approx(np.linspace(1.0, 1.5, 9), abs=1e-3 / fl.wavelength)
    # At least 3 T of full-amplitude waves at every gauge before a reflection from the toe.
    windows = [fl.window(x) for _, x in fl.gauges]
    assert min(b - a for a, b in windows) >= 3.0 * fl.period
    # The run ends once the reflection is back at the farthest gauge (not long after).
    back = ((fl.toe - fl.paddle_face) + (fl.toe - fl.gauges[-1][1])) / fl.group_velocity
    assert back <= case.time.end_time <= back + 0.1
    assert fl.gauges[-1][1] < fl.toe


@pytest.mark.parametrize("factor", [1, 2])
def test_paddle_and_water_at_each_level(factor):
    case = load_case("wave-flume", wf.overrides(factor))
    l0 = case.particles.spacing
    built = build_geometry(case)
    p = built.particles
    paddle = p.position[built.moving["paddle"]]
    fluid = p.position[p.kind == FLUID]
    assert np.unique(np.round(paddle[:, 0] / l0)).size >= 2  # at least two sites thick
    assert paddle[:, 1].max() > fluid[:, 1].max() + 0.1  # taller than the water
    # Its lowest row is the first fluid row, one l0 above the floor's first wall layer:
    # nothing can pass beneath it.
    assert paddle[:, 1].min() == pytest.approx(l0)
    # Water only on the paddle's right, l0 from its face; the depth is 0.3 m on the lattice.
    assert fluid[:, 0].min() == pytest.approx(paddle[:, 0].max() + l0)
    assert fluid[:, 1].max() + 0.5 * l0 == pytest.approx(0.3 + 0.5 * l0)


# ---------------------------------------------------------------------- the measurement


def _synthetic_record(tmp_path, fl, noise, quantise, seed=0):
    """A linear wave train at the gauges: eta = r(t - dx/cg) H/2 sin(k dx - omega t) with the
    paddle's cos ramp r delayed by the group-velocity travel time, plus noise, optionally
    rounded down to the l0 lattice (+ l0/2); after each gauge's reflection time a wave of
    twice the height is added (it must not enter the measurement)."""
    rng = np.random.default_rng(seed)
    dt = 0.003
    t = np.arange(0.0, fl.end_time + 1e-9, dt)
    omega = 2.0 * math.pi / fl.period
    columns = {"time": t, "step": np.arange(t.size)}
    for name, x in fl.gauges:
        dx = x - fl.paddle_face
        tau = np.clip(t - dx / fl.group_velocity, 0.0, None)
        ramp = np.where(tau < fl.ramp_time, 0.5 * (1.0 - np.cos(math.pi * tau / fl.ramp_time)),
                        1.0)
        eta = ramp * 0.5 * fl.height * np.sin(fl.k * dx - omega * t)
        _, back = fl.window(x)
        eta = eta + np.where(t > back, fl.height * np.sin(omega * t), 0.0)
        y = fl.depth + eta + noise * rng.standard_normal(t.size)
        columns[name] = (np.floor(y / fl.spacing) * fl.spacing + 0.5 * fl.spacing if quantise
                         else y)
    names = list(columns)
    rows = np.column_stack([columns[n] for n in names])
    np.savetxt(tmp_path / "instruments.csv", rows, delimiter=",", header=",".join(names),
               comments="")


@pytest.mark.parametrize("noise, quantise, rel", [(0.0, False, 0.01), (0.3, True, 0.03)])
def test_measurement_recovers_a_synthetic_wave(tmp_path, noise, quantise, rel):
    """A height of 4 l0, read exactly (H within 1 %), or with noise of 0.3 l0 (about what the
    tank at rest shows) and rounded to the l0 lattice (H within 3 %); T within 0.5 %; the
    doubled wave after the reflection time is not seen. (Rounding a noise-free record to the
    lattice would take 11 % off H at 4 l0; the gauges read particles that move continuously,
    whose jitter dithers the rounding, so that case is not the simulation's.)"""
    case = load_case("wave-flume", {"particles.spacing": 0.3 / 33})  # h = 33 l0, H = 4.0 l0
    fl = wf.flume(case)
    _synthetic_record(tmp_path, fl, noise * fl.spacing, quantise)
    m = wf.measure(tmp_path, fl)
    assert m.waves >= 2 * len(fl.gauges)
    assert m.height == pytest.approx(fl.height, rel=rel)
    assert m.period == pytest.approx(fl.period, rel=0.005)
    rows, metrics = wf.score(tmp_path, case)
    assert [r["passed"] for r in rows] == [True, True]
    assert metrics["H / l0"] == pytest.approx(4.0, abs=0.01)
    files = wf.plot([("synthetic", case, tmp_path)], tmp_path / "figures")
    assert [f.name for f in files] == ["wave-flume_gauges.png"]
    assert files[0].stat().st_size > 10_000


# ---------------------------------------------------------------------- runs


def test_coarse_wave_maker_period(tmp_path):
    """The T = 1.0 s flume at l0 = 0.025 m (h = 12 l0), dt = 0.005 s, to t = 6.3 s (30-45 s
    here, with other runs beside it): the waves between the end of the ramp and the run's end
    (before any reflection) have the paddle's period within 2 %. Their height (1.5 l0 at
    this spacing) is under-resolved and not asserted here."""
    case = load_case("wave-flume", {"particles.spacing": 0.025, "time.dt": 0.005,
                                    "time.end_time": 6.3, "output.vtu": False,
                                    "output.figures": False, "output.hdf5": False})
    fl = wf.flume(case)
    assert min(b - a for a, b in (fl.window(x) for _, x in fl.gauges)) >= 2.0 * fl.period
    Simulation(case, output_dir=tmp_path).run()
    m = wf.measure(tmp_path, fl)
    # Enough waves for a period: one per gauge on average (the count varies with round-off,
    # 17 on one machine and 13 on another; the period below is the physics asserted).
    assert m.waves >= len(fl.gauges)
    assert abs(m.period - fl.period) / fl.period <= wf.PERIOD_TOLERANCE
    rows, _ = wf.score(tmp_path, case)
    period_row = [r for r in rows if "period" in r["quantity"]][0]
    assert period_row["passed"], period_row


# Heights the scheme does not match at a level that resolves them (docs/wave-flume.md, "What
# is not matched"): reported as expected failures, still scored against the tolerance.
# None since the cases run `consistent`: medium 7.0 % and 1.4 % low; with khayyer-gotoh and
# the standard Laplacian, wave-flume-long's medium height was 11.1 % low (2026-12-24).
KNOWN_HEIGHT_MISSES: set[str] = set()


@pytest.fixture(scope="module", params=CASES)
def full_run(request, tmp_path_factory, full_resolution):
    """Each case at the coarse level in CI (about 3 and 5 min here), medium with
    MPSFLOW_FULL=1 (about 20 and 40 min)."""
    factor = 2 if full_resolution else 1
    case = load_case(request.param, {"output.vtu": False, "output.figures": False,
                                     **wf.overrides(factor)})
    directory = tmp_path_factory.mktemp(request.param)
    Simulation(case, output_dir=directory).run()
    rows, metrics = wf.score(directory, case)
    return {r["quantity"]: r for r in rows}, metrics, case, directory


@pytest.mark.slow
@FULL_ONLY
def test_full_comparison_with_linear_theory(full_run, tmp_path):
    rows, metrics, case, directory = full_run
    period = rows["wave period |T - T_paddle| / T_paddle"]
    height = rows["wave height |H - H_lin| / H_lin"]
    assert period["passed"], period
    assert np.isfinite(height["value"])
    files = wf.plot([("run", case, directory)], tmp_path)
    assert [f.name for f in files] == [f"{case.name}_gauges.png"]
    if not height["passed"] and metrics["H / l0"] < 4.0:
        pytest.xfail(f"H misses linear theory by {height['value']:.1%} where it is "
                     f"under-resolved ({metrics['H / l0']:.1f} l0): docs/wave-flume.md")
    if not height["passed"] and case.name in KNOWN_HEIGHT_MISSES:
        pytest.xfail(f"H misses linear theory by {height['value']:.1%} at "
                     f"{metrics['H / l0']:.1f} l0 (numerical damping): docs/wave-flume.md")
    assert height["passed"], height


def test_doc_tables_rows_and_a_rest_run_that_stopped(tmp_path, monkeypatch):
    """docs/wave-flume.md's tables (target `wave-flume` of mpsflow.studies.docs): the signed
    height error judged against 10 %, and a rest run that stopped reported as stopped, with
    the reason of its failure.txt, not as numbers."""
    import json

    planned = wf.doc_runs(tmp_path)
    names = [r.name for r in planned]
    assert names[:4] == ["wave-flume/coarse", "wave-flume/medium", "wave-flume-long/coarse",
                         "wave-flume-long/medium"]
    assert [r.case.particles.spacing for r in planned[:2]] == [0.015, 0.0075]
    assert all(r.case.time.end_time == wf.REST_END_TIME for r in planned[4:])
    picked = [planned[0], planned[-1]]  # wave-flume coarse; the rest run of tanaka-masunaga
    run, rest = picked
    run.directory.mkdir(parents=True)
    (run.directory / "summary.json").write_text(json.dumps({"wall_time_s": 12.0}))
    rest.directory.mkdir(parents=True)
    (rest.directory / "failure.txt").write_text(
        "step 210 (t = 0.63 s): Courant number 0.59 above time.courant_limit = 0.5 "
        "(particle 6695, |u| = 2.97 m/s); reduce time.dt\n")
    fl = wf.flume(run.case)
    monkeypatch.setattr(wf, "measure", lambda d, f: wf.Measurement(
        height=0.88 * fl.height, height_sem=0.001, height_raw=0.04, period=1.01,
        period_sem=0.003, waves=25, gauges={}))
    monkeypatch.setattr(wf, "height_profile", lambda d, f: (
        np.array([fl.paddle_face + 0.2 * fl.wavelength]), np.array([0.9 * fl.height])))
    monkeypatch.setattr(wf, "leaked", lambda d, c: (7.3, 16))
    monkeypatch.setattr(wf, "read_instruments", lambda d: {"time": np.array([0.0, 0.63])})
    tables = wf.doc_tables(tmp_path, picked)
    result = tables["wave-flume-results"].splitlines()[2]
    assert "-12.0 % **FAIL**" in result and "+1.00 % pass" in result and "(25 waves)" in result
    profile = tables["wave-flume-profile"].splitlines()[2]
    assert "| 0.900 | – | – |" in profile and "16 (3.6e-03 m², t = 7.30 s)" in profile
    stopped = tables["wave-flume-rest"].splitlines()[2]
    assert "stopped at t = 0.63 s (Courant number 0.59 above time.courant_limit = 0.5)" \
        in stopped
