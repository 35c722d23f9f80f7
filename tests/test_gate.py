"""Dam break released by a lifted gate (mpsflow.studies.gate; docs/gate.md).

* the gate moves rigidly as prescribed, holds the column until it is lifted and lets fluid
  pass only under its bottom;
* the case's geometry: the gate stands on the floor without taking floor sites, the probes sit
  on the downstream wall's face, the shipped data read back as their sources give them;
* a coarse run against Lobovsky et al.'s (2014) wave-tip data (CI, < 60 s);
* the full comparison (front and the four wall sensors) with the check's fixed tolerances,
  marked slow: coarse in CI, medium with MPSFLOW_FULL=1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpsflow.config import load_case
from mpsflow.geometry import build_geometry
from mpsflow.motion import RigidMotion
from mpsflow.particles import FLUID, WALL
from mpsflow.simulation import Simulation
from mpsflow.studies import gate

L0 = 0.01


def small_gate_case(speed: float, end: float):
    """A 0.1 m x 0.2 m column (10 x 20 sites) behind a gate two sites thick at x = 0.11, 0.12,
    lifted at ``speed``, in a 0.4 m tank; no probes."""
    return load_case("dam-break-gate", {
        "geometry.bodies.tank.size": [0.4, 0.3],
        "geometry.bodies.water.upper": [0.1, 0.2],
        "geometry.bodies.gate.lower": [0.11, L0], "geometry.bodies.gate.upper": [0.12, 0.3],
        "geometry.bodies.gate.motion.translation.velocity": [0.0, speed],
        "particles.spacing": L0, "time.dt": 0.0005, "time.end_time": end,
        "instruments.pressure_probes": [], "output.vtu": False, "output.figures": False})


def _watch_gate(sim, lift_of):
    """Per step: check the gate's particles against ``lift_of(t)`` = (lift, lift rate) and log
    (lift, furthest fluid x, fluid particles inside the gate's body, fluid count)."""
    idx = sim.body("gate")
    ref = sim.particles.position[idx].copy()
    upstream, downstream = 0.1 + 0.5 * L0, 0.12 + 0.5 * L0  # the gate's faces
    log = []

    def record(s, stats):
        lift, rate = lift_of(stats.time)
        pos = s.particles.position
        np.testing.assert_allclose(pos[idx], ref + np.array([0.0, lift]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.particles.velocity[idx], [[0.0, rate]] * len(idx),
                                   rtol=0, atol=1e-9)
        fluid = pos[s.particles.kind == FLUID]
        # Inside the gate: more than l0/4 past its faces and above the opening under it (the
        # gap between the floor's face at l0/2 and the gate's bottom face at l0/2 + lift): a
        # particle there overlaps the gate's particles by more than a quarter spacing.
        margin = 0.25 * L0
        inside = ((fluid[:, 0] > upstream + margin) & (fluid[:, 0] < downstream - margin)
                  & (fluid[:, 1] > 0.5 * L0 + lift + margin))
        log.append((stats.time, lift, float(fluid[:, 0].max()), int(inside.sum()),
                    fluid.shape[0]))

    sim.callbacks.append(record)
    return log, upstream, downstream


def test_gate_holds_the_column_until_lifted_then_releases_it():
    # The gate is lifted from t0 = 0.03 s (a Python motion), slowly: 0.1 l0 per step.
    speed, t0 = 0.2, 0.03
    motion = RigidMotion(None, 2, translation=lambda t: [0.0, speed * max(t - t0, 0.0)],
                         translation_velocity=lambda t: [0.0, speed if t > t0 else 0.0])
    case = small_gate_case(speed, 0.18)
    sim = Simulation(case, motions={"gate": motion})
    n_fluid = int(np.count_nonzero(sim.particles.kind == FLUID))
    log, upstream, downstream = _watch_gate(
        sim, lambda t: (speed * max(t - t0, 0.0), speed if t > t0 else 0.0))
    sim.run()
    t, lift, front, inside, count = (np.array(c) for c in zip(*log))
    assert np.all(count == n_fluid)
    assert inside.max() == 0  # no fluid particle ever inside the gate's body
    # Held: before the lift the front stays at the column's front (x = 0.1) to within a tenth
    # of a spacing (the fluid settles against the gate), well short of the gate's face.
    held = t <= t0
    assert held.sum() == 60
    assert front[held].max() <= 0.1 + 0.1 * L0
    # Released: fluid gets past the gate's downstream face only once the opening is at least
    # half a particle, and is well downstream at the end.
    passed = np.flatnonzero(front > downstream)
    assert passed.size > 0, "no fluid got past the gate"
    assert t[passed[0]] > t0 and lift[passed[0]] >= 0.5 * L0
    assert front[-1] > downstream + 2 * L0


def test_gate_of_the_case_file_moves_as_prescribed():
    # The case's own law (constant speed from t = 0), here at 0.2 m/s in the small tank.
    speed = 0.2
    sim = Simulation(small_gate_case(speed, 0.1))
    log, _, downstream = _watch_gate(sim, lambda t: (speed * t, speed))
    sim.run()
    t, lift, front, inside, _ = (np.array(c) for c in zip(*log))
    assert inside.max() == 0
    passed = np.flatnonzero(front > downstream)
    assert passed.size > 0 and lift[passed[0]] >= 0.5 * L0
    case = load_case("dam-break-gate")
    law = case.geometry.bodies["gate"].motion.translation
    assert law.law == "constant" and law.velocity == [0.0, gate.GATE_SPEED]
    assert gate.GATE_SPEED == pytest.approx(gate.H / gate.GATE_REMOVAL_TIME, abs=0.005)


def test_case_geometry_gate_on_the_floor_and_probes_on_the_wall_face():
    for factor in (1, 2):
        l0 = gate.COARSE_SPACING / factor
        case = load_case("dam-break-gate", gate.level_overrides(factor))
        built = build_geometry(case)
        p = built.particles
        g = built.body_index("gate")
        xs, ys = np.unique(np.round(p.position[g, 0] / l0)), p.position[g, 1]
        # Two sites thick, just in front of the column, its bottom row on the first fluid row.
        np.testing.assert_allclose(xs * l0, [0.6 + l0, 0.6 + 2 * l0], atol=1e-9)
        assert ys.min() == pytest.approx(l0)
        assert np.all(p.kind[g] == WALL)
        # The floor keeps its row under the gate (the moving wall took no tank site).
        tank = built.body_index("tank")
        under = tank[(np.abs(p.position[tank, 0] - (0.6 + l0)) < 1e-9)
                     & (np.abs(p.position[tank, 1]) < 1e-9)]
        assert under.size == 1
        fluid = p.position[p.kind == FLUID]
        assert fluid.shape[0] == round(0.6 / l0) * round(0.3 / l0)
        assert fluid[:, 0].max() == pytest.approx(0.6)
        # Probes on the face of the downstream wall's first layer, z + l0/2 above y = 0.
        wall = p.position[tank]
        right = wall[(wall[:, 0] > 1.0) & (wall[:, 1] > 0.05), 0].min()
        for probe in case.instruments.pressure_probes:
            assert probe.position[0] == pytest.approx(right - 0.5 * l0)
            z = gate.SENSOR_HEIGHTS[probe.name]
            assert probe.position[1] == pytest.approx(z + 0.5 * l0)
        assert right - 0.5 * l0 - 0.5 * l0 == pytest.approx(gate.TANK_LENGTH)


def test_paper_gate_case_is_dam_break_plus_a_gate():
    plain, gated = load_case("dam-break"), load_case("dam-break-paper-gate")
    a = build_geometry(plain).particles
    b = build_geometry(gated).particles
    # The same fluid, the same tank; the gate is extra.
    np.testing.assert_array_equal(a.position[a.kind == FLUID], b.position[b.kind == FLUID])
    assert gated.column_width == plain.column_width == pytest.approx(0.25)
    v = gated.geometry.bodies["gate"].motion.translation.velocity[1]
    # Froude-scaled Lobovsky lift: the same lift time in units of sqrt(H/g).
    lift_time = gate.H / gate.GATE_SPEED * math.sqrt(9.81 / gate.H)
    assert 0.5 / v * math.sqrt(9.8 / 0.5) == pytest.approx(lift_time, rel=0.01)


def test_shipped_lobovsky_data():
    t, X = gate.front_data()
    assert t.size == 117 and np.all(np.diff(t) > 0)
    assert X[-1] < (gate.TANK_LENGTH - gate.COLUMN_WIDTH) / gate.H  # before the wall impact
    T, lo, med, hi = gate.sensor2_band()
    assert T.size == 2501 and np.all(np.diff(T) > 0)
    assert np.all(lo <= med) and np.all(med <= hi)
    assert 1.8 < med.max() < 1.9 and 2.55 < T[np.argmax(med)] < 2.65
    for name, rows in (("S1", 61), ("S3", 119), ("S4", 58)):
        Ts, p = gate.sensor_data(name)
        assert Ts.size == rows and np.all(np.diff(Ts) >= 0)
        assert np.all(p[Ts < 2.3] < 0.05)  # dry before the surge


def test_running_mean_and_impact_detection():
    T = np.arange(0.0, 4.0, 0.001)
    p = np.where(T >= 2.0, 1.0, 0.0)
    m = gate.running_mean(T, p)
    t0, peak, _ = gate.impact(T, m)
    # A step to 1 at T = 2 reaches 0.3 when 0.3 of the 0.1-wide window has passed it.
    assert t0 == pytest.approx(2.0 - 0.05 + 0.03, abs=0.002)
    assert peak == pytest.approx(1.0)
    assert math.isnan(gate.impact(T, 0.0 * m)[0])


def _run_level(directory, factor: int, end: float = gate.END_TIME):
    case = load_case("dam-break-gate", {"output.vtu": False, "output.figures": False,
                                        **gate.level_overrides(factor, end)})
    Simulation(case, output_dir=directory).run()
    return case, directory


@pytest.fixture(scope="module")
def coarse_run(tmp_path_factory):
    """The check's coarse level to its end (0.9 s, t* = 5.15): about 35 s here."""
    return _run_level(tmp_path_factory.mktemp("gate") / "coarse", 1)


def test_coarse_front_against_lobovsky(coarse_run):
    case, directory = coarse_run
    worst, rms = gate.front_scores(directory, case)
    assert worst <= gate.FRONT_MAX_TOLERANCE
    assert rms <= gate.FRONT_RMS_TOLERANCE
    # All 117 digitised points (to t* = 2.42) lie within the run.
    t, _ = gate.front_history(directory, case)
    assert t[-1] > gate.front_data()[0][-1]


# Quantities the check scores that the scheme does not match at these levels (docs/gate.md,
# "What is not matched"); reported as expected failures, each still scored against its
# tolerance.
KNOWN_MISSES = {
    "S1 (z = 3 mm) running-mean RMS vs record",
    "S2 (z = 15 mm) running-mean RMS vs median",
    "S3 (z = 30 mm) running-mean RMS vs record",
    "S4 (z = 80 mm) impact time abs(dT)",
}


@pytest.fixture(scope="module")
def full_run(request, tmp_path_factory, full_resolution):
    """Coarse in CI (the run above); medium with MPSFLOW_FULL=1 (4-7 min here)."""
    if full_resolution:
        case, directory = _run_level(tmp_path_factory.mktemp("gate") / "medium", 2)
    else:
        case, directory = request.getfixturevalue("coarse_run")
    rows, metrics = gate.score(directory, case)
    return {r["quantity"]: r for r in rows}, metrics, case, directory


QUANTITIES = [f"front {m} abs(dX) vs Lobovsky Fig. 12" for m in ("max", "RMS")] + [
    f"{n} (z = {z * 1000:g} mm) {q}" for n, z in gate.SENSOR_HEIGHTS.items()
    for q in ("impact time abs(dT)", f"first peak MPS/exp ({gate.RUNNING_MEAN:g} mean)",
              "running-mean RMS vs " + ("median" if n == "S2" else "record"))]


@pytest.mark.slow
@pytest.mark.parametrize("quantity", QUANTITIES)
def test_full_comparison_with_lobovsky(full_run, quantity):
    rows, _, _, _ = full_run
    assert set(rows) == set(QUANTITIES)
    row = rows[quantity]
    assert np.isfinite(row["value"])
    if not row["passed"] and quantity in KNOWN_MISSES:
        pytest.xfail(f"{quantity} = {row['value']:.3f} (tolerance {row['tolerance']}): "
                     "not matched, docs/gate.md")
    assert row["passed"], row


@pytest.mark.slow
def test_full_comparison_figures(full_run, tmp_path):
    _, metrics, case, directory = full_run
    files = gate.plot([("run", case, directory)], tmp_path)
    assert [f.name for f in files] == ["gate_front.png", "gate_pressure.png"]
    assert all(f.stat().st_size > 10_000 for f in files)
    assert 0.0 <= metrics["S2 share of time in the 2.5-97.5 % band"] <= 1.0


def test_a_run_that_records_the_measured_median_meets_issue_15s_targets(tmp_path):
    """Scoring closes on itself: a probe record equal to sensor 2's measured median, written
    every 0.4 ms as the coarse run writes it, goes through the sampler at the record's 2 kHz
    and the running mean, and comes out with the experiment's impact time, first peak and
    plateau (the TARGET_* ratios of docs/gate.md) to within the resampling's error."""
    from mpsflow.config import load_case

    case = load_case("dam-break-gate")
    T_exp, _, median, _ = gate.sensor2_band()
    scale = np.sqrt(case.physics.gravity_magnitude / case.column_height)
    t = np.arange(0.0, T_exp[-1] / scale, 4e-4)
    p = np.interp(t * scale, T_exp, median) * (case.physics.density
                                                * case.physics.gravity_magnitude
                                                * case.column_height)
    np.savetxt(tmp_path / "instruments.csv", np.column_stack([t, p]), delimiter=",",
               header="time,S2_fluid", comments="")
    s = gate.sensor_scores(tmp_path, case, "S2")
    # The measured series is resampled every RESAMPLE_STEP in T: the crossing is known to that.
    assert abs(s["impact_time"] - s["impact_time_exp"]) < gate.RESAMPLE_STEP
    assert s["peak"] / s["peak_exp"] == pytest.approx(1.0, abs=0.01)
    assert s["plateau"] / s["plateau_exp"] == pytest.approx(1.0, abs=0.005)
    assert s["rms"] < 0.01


def test_the_bore_state_is_the_layer_under_the_spray_and_its_bernoulli_head(tmp_path):
    """bore_state reads the fluid column at BORE_X: a layer of depth d (its top particle's
    upper face above the floor's face) moving at u, with a droplet 5 l0 above it that is left
    out, gives depth d / H, speed u and head (d + u^2 / 2g) / H."""
    import h5py

    l0, u, rows = 0.005, 1.8, 12
    case = load_case("dam-break-gate", gate.level_overrides(2))
    g = case.physics.gravity_magnitude
    y = (np.arange(rows) + 1) * l0  # lattice rows: the floor's face at l0/2
    layer = np.column_stack([np.full(rows, gate.BORE_X), y])
    droplet = np.array([[gate.BORE_X, y[-1] + 5 * l0]])
    aside = np.array([[gate.BORE_X + 2 * l0, 0.2]])  # another column: not counted
    pos = np.vstack([layer, droplet, aside])
    vel = np.zeros_like(pos)
    vel[:rows, 0] = u
    vel[rows:, 0] = 9.0
    T = 4.0
    with h5py.File(tmp_path / "frames.h5", "w") as f:
        f["time"] = np.array([0.0, T / math.sqrt(g / gate.H)])
        f["kind"] = np.full(len(pos), FLUID, dtype=np.int8)
        f["position"] = np.stack([pos, pos])
        f["velocity"] = np.stack([vel * 0, vel])
    depth, speed, head = gate.bore_state(tmp_path, case, T)
    d = rows * l0
    assert depth == pytest.approx(d / gate.H, rel=1e-12)
    assert speed == pytest.approx(u, rel=1e-12)
    assert head == pytest.approx((d + u * u / (2 * g)) / gate.H, rel=1e-12)


def test_raw_twins_read_the_ppe_solution_beside_each_sensor():
    case = load_case("dam-break-gate", gate.level_overrides(1, raw_probes=True))
    probes = {p.name: p for p in case.instruments.pressure_probes}
    for name in gate.SENSOR_HEIGHTS:
        twin = probes[name + gate.RAW_SUFFIX]
        assert twin.field == "raw" and probes[name].field == "used"
        assert twin.position == probes[name].position
