"""Analytic verification cases measured for every scheme preset (issue 13): the built-in cases
``elliptical-drop`` and ``standing-wave``.

**Elliptical drop** (J.J. Monaghan 1994, Simulating free surface flows with SPH, J. Comput.
Phys. 110, 399-406; scaling and end time of PySPH's example pypr/pysph
pysph/examples/elliptical_drop.py: R = 1 m, A0 = 100 1/s, t = 0.0076 s). No gravity, no walls.
With u = -A x, v = A y about the centre, try p = P(t) (1 - x^2/a^2 - y^2/b^2), zero on the
ellipse of semi-axes a (along x) and b. The velocity field moves that ellipse into an ellipse
with a' = -A a, b' = A b (so a b = R^2: the area is kept). Euler's equation
Du/Dt = -grad p / rho gives, along x and y,

    (A^2 - A') x = 2 P x / (rho a^2),   (A^2 + A') y = 2 P y / (rho b^2),

so P = rho a^2 (A^2 - A') / 2 = rho b^2 (A^2 + A') / 2 and eliminating P,

    A' = A^2 (a^2 - b^2) / (a^2 + b^2).

The kinetic energy rho/2 int A^2 (x^2 + y^2) dA = rho pi a b A^2 (a^2 + b^2) / 8 is then
constant (the pressure is zero on the free surface and the flow is divergence-free): a check of
the integration (tests/test_analytic.py).

Measures of a run (all on the fluid particles, every step):

* semi-axes: a = R sqrt(<x'^2>(t) / <x'^2>(0)), b likewise with y', x' = x - centroid. The
  second moments of a uniform ellipse are a^2/4 and b^2/4, and an affine motion (the exact
  flow) maps the moments of ANY initial particle set exactly, so the ratio to t = 0 removes the
  lattice's sampling of the circle (a lattice disc has 4 <x^2> != R^2 by the cell size). The
  extreme extents (max |x'|) are reported beside them: they follow one particle each and carry
  an l0/2 offset, so they are not the score;
* area: sqrt(det C(t) / det C(0)) - 1 with C the covariance of the positions (= a b / R^2 - 1
  for an affine motion). The particle count times l0^2 is constant by construction in MPS, so
  it says nothing; the MPS incompressibility condition is n = n0, and the mean number density
  of the inner (non-surface) particles against n0 is reported as the scheme's own volume
  measure (at the end positions of every step);
* momentum: max over t of |sum m u (t) - sum m u (0)| / (M A0 R), m = rho l0^2, M = N m. The
  drop is centred off the lattice's symmetry points (see the case file), so that symmetry
  alone cannot keep it at zero.

**Standing wave** (Lamb 1932, Hydrodynamics, art. 257): eta = A cos(k x) at rest in a tank of
length L and depth h, k = pi / L: omega^2 = g k tanh(k h). Measures: the height gauge at the
first fluid column (x = l0, the antinode at the left wall), smoothed over 0.05 s as in
:mod:`mpsflow.studies.sloshing`: its period from the crossings through the mean with a
hysteresis of a quarter of the half-range (:func:`crossing_period`; the score) and from a damped-sinusoid fit c + exp(-gamma t) (a cos w t + b sin w t); the amplitude
decay as the logarithmic decrement per period delta = gamma T from that fit; and the same fit
on the x of the fluid's centre of mass (the first mode moves it, X - L/2 = -2 L A(t) / (pi^2 h)
to first order, with none of the gauge's jumps of l0).

Targets (issue 13): semi-axes within 1 %, area within 1 %, period within 2 %. Nothing is tuned
to pass; a preset that fails is recorded with its message.

``python -m mpsflow.studies.analytic [--presets ...] [--level coarse [fine]] --out DIR
[--doc docs/analytic.md]`` (``--no-gradients`` skips the drop runs per gradient model).
"""

from __future__ import annotations

import json
import math
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import DIAGNOSTIC_PRESETS, PRESETS, CaseConfig, load_case, parse_assignment
from ..errors import CaseError, SimulationError
from .sloshing import free_surface_polygon, measure_period, natural_period, smooth

# ---------------------------------------------------------------------- cases and levels
DROP_CASE = "elliptical-drop"
WAVE_CASE = "standing-wave"
LEVELS = {"coarse": 1, "fine": 2}  # factor dividing l0 and dt
DROP_L0, DROP_DT = 0.05, 5.0e-5
WAVE_L0, WAVE_DT = 0.025, 1.0e-3
WAVE_LENGTH, WAVE_DEPTH, WAVE_AMPLITUDE, WAVE_SEGMENTS = 1.0, 0.5, 0.05, 40
RECOMMENDED_PRESET = "consistent"
TANK_CASE = "hydrostatic"
TANK_L0, TANK_DT = 0.025, 1.0e-3

# Targets of issue 13 (relative).
AXIS_TARGET = 0.01
TANK_SPEED_TARGET = 0.005  # mean fluid speed at 1 s [m/s], and from then on
TANK_SPEED_TIME = 1.0  # [s]
TANK_SNAPSHOT_TARGET = 0.02  # hydrostatic L2 error of the snapshots
TANK_MEAN_TARGET = 0.01  # ... of the time-mean pressure
AREA_TARGET = 0.01
PERIOD_TARGET = 0.02


# ---------------------------------------------------------------------- theory
def drop_rhs(t: float, y) -> list[float]:
    """d/dt (A, a, b) of Monaghan's elliptical drop (u = -A x, v = A y)."""
    A, a, b = y
    return [A * A * (a * a - b * b) / (a * a + b * b), -A * a, A * b]


def solve_drop(times, A0: float = 100.0, R: float = 1.0) -> dict[str, np.ndarray]:
    """(A, a, b) at ``times`` [s] from A(0) = A0, a(0) = b(0) = R (scipy solve_ivp, DOP853)."""
    from scipy.integrate import solve_ivp

    times = np.atleast_1d(np.asarray(times, dtype=float))
    end = float(times.max()) if times.size else 0.0
    if end <= 0.0:
        n = times.shape
        return {"A": np.full(n, A0), "a": np.full(n, R), "b": np.full(n, R)}
    sol = solve_ivp(drop_rhs, (0.0, end), [A0, R, R], method="DOP853", rtol=1e-11,
                    atol=1e-12 * R, dense_output=True)
    if not sol.success:
        raise RuntimeError(f"drop ODE: {sol.message}")
    A, a, b = sol.sol(times)
    return {"A": A, "a": a, "b": b}


def drop_centre_pressure(A: float, a: float, b: float, rho: float) -> float:
    """P(t), the pressure at the drop's centre: rho a^2 (A^2 - A') / 2."""
    dA = drop_rhs(0.0, (A, a, b))[0]
    return 0.5 * rho * a * a * (A * A - dA)


def drop_kinetic_energy(A, a, b, rho: float = 1.0):
    """Kinetic energy per unit depth of the analytic flow: rho pi a b A^2 (a^2 + b^2) / 8."""
    A, a, b = (np.asarray(v, dtype=float) for v in (A, a, b))
    return rho * math.pi * a * b * A * A * (a * a + b * b) / 8.0


# ---------------------------------------------------------------------- measures
def second_moments(points: np.ndarray) -> np.ndarray:
    """Covariance (d, d) of the points about their centroid."""
    x = np.asarray(points, dtype=float)
    x = x - x.mean(axis=0)
    return x.T @ x / x.shape[0]


def ellipse_axes(points: np.ndarray, reference: np.ndarray | None = None,
                 radius: float = 1.0) -> tuple[float, float]:
    """Semi-axes (along x, along y) of a particle set. Without ``reference``: 2 sqrt(<x'^2>),
    exact for a uniform ellipse (continuous). With ``reference`` (the covariance at t = 0 of a
    circle of ``radius``): radius sqrt(C_xx / C0_xx), exact for any set moved affinely."""
    C = second_moments(points)
    if reference is None:
        return 2.0 * math.sqrt(C[0, 0]), 2.0 * math.sqrt(C[1, 1])
    return (radius * math.sqrt(C[0, 0] / reference[0, 0]),
            radius * math.sqrt(C[1, 1] / reference[1, 1]))


def area_ratio(points: np.ndarray, reference: np.ndarray) -> float:
    """sqrt(det C / det C0): the area relative to t = 0 for an affinely moved set."""
    return math.sqrt(np.linalg.det(second_moments(points)) / np.linalg.det(reference))


def extents(points: np.ndarray) -> tuple[float, float]:
    """Largest |x'| and |y'| about the centroid."""
    x = np.asarray(points, dtype=float)
    x = x - x.mean(axis=0)
    return float(np.abs(x[:, 0]).max()), float(np.abs(x[:, 1]).max())


def crossing_period(t: np.ndarray, y: np.ndarray, band: float = 0.25) -> float:
    """Period from the crossings of y through its mean, with hysteresis: a crossing counts only
    once y has been beyond +-band x (half its range) on the other side since the last one, so
    that surface jitter at the gauge (particles entering and leaving its column: jumps of l0)
    cannot add crossings. Twice the mean spacing between the first and last crossing (linear
    interpolation); nan with fewer than 3."""
    t, z = np.asarray(t, float), np.asarray(y, float) - np.mean(y)
    h = band * 0.5 * (z.max() - z.min())
    crossings, state = [], 0  # state: +1 / -1 once beyond +h / -h
    for k in range(z.size):
        side = 1 if z[k] > h else (-1 if z[k] < -h else 0)
        if side == 0:
            continue
        if state != 0 and side != state:
            # the last sign change of z between the previous excursion and this one
            j = k
            while j > 0 and np.sign(z[j - 1]) == side:
                j -= 1
            if j > 0:
                crossings.append(t[j - 1] - z[j - 1] * (t[j] - t[j - 1]) / (z[j] - z[j - 1]))
        state = side
    if len(crossings) < 3:
        return float("nan")
    return float(2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1))


def log_decrement(decay_rate: float, period: float) -> float:
    """delta = ln(amplitude ratio of successive periods) = gamma T."""
    return float(decay_rate * period)


# ---------------------------------------------------------------------- case set-up
def drop_case(preset: str, level: str = "coarse", gradient: str | None = None) -> CaseConfig:
    """The drop at a level for a preset (``gradient``: that scheme.gradient instead)."""
    f = LEVELS[level]
    over = {"particles.spacing": DROP_L0 / f, "time.dt": DROP_DT / f, "output.vtu": False,
            "output.hdf5": False, "output.figures": False}
    if gradient is not None:
        over["scheme.gradient"] = gradient
    return load_case(DROP_CASE, over, preset=preset)


def wave_case(preset: str, level: str = "coarse", end_time: float | None = None) -> CaseConfig:
    f = LEVELS[level]
    l0 = WAVE_L0 / f
    over = {"particles.spacing": l0, "time.dt": WAVE_DT / f,
            "geometry.bodies.water.vertices": free_surface_polygon(
                l0, amplitude=WAVE_AMPLITUDE, length=WAVE_LENGTH, depth=WAVE_DEPTH,
                segments=WAVE_SEGMENTS),
            "instruments.height_gauges": [{"name": "eta", "x": l0}],
            "output.vtu": False, "output.hdf5": False, "output.figures": False}
    if end_time is not None:
        over["time.end_time"] = end_time
    return load_case(WAVE_CASE, over, preset=preset)


# ---------------------------------------------------------------------- runs
@dataclass
class Record:
    """Per-step series a callback collects from a run."""

    time: list = field(default_factory=list)
    values: dict = field(default_factory=dict)

    def add(self, t: float, **values) -> None:
        self.time.append(t)
        for k, v in values.items():
            self.values.setdefault(k, []).append(v)

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.values[key], dtype=float)


def _run(sim, record: Record, sample) -> str | None:
    """Run with ``sample(sim)`` recorded at t = 0 (before the first step, after the run has
    recorded its instruments) and after every step; the failure message or None."""
    def first(s):
        if s.step_index == 0 and not record.time:
            record.add(0.0, **sample(s))

    sim.pre_step.append(first)
    sim.callbacks.append(lambda s, stats: record.add(s.time, **sample(s)))
    try:
        sim.run()
    except (SimulationError, CaseError, FloatingPointError, ValueError, RuntimeError) as err:
        return f"{type(err).__name__}: {err}"
    return None


def _inner_number_density(sim, fluid: np.ndarray) -> float:
    """Mean n_i / n0 of the fluid particles the last step did not flag as surface (the
    preset's own detector), at the current positions; nan before the first step."""
    from .. import operators as ops

    p, d = sim.particles, sim.stepper.derived
    if sim.step_index == 0:
        return float("nan")
    nl = sim.stepper.neighbors.update(p.position)
    n = np.empty(p.n)
    ops.number_density(p.position, nl.indptr, nl.indices, d.re_number_density, n)
    inner = fluid & (p.surface == 0)
    if not inner.any():
        return float("nan")
    return float(n[inner].mean() / d.n0_number_density)


def _perturb(sim, fluid: np.ndarray, seed: int) -> None:
    """Move every fluid particle by up to PERTURBATION l0 (seeded): an ensemble member."""
    if seed:
        rng = np.random.default_rng(seed)
        sim.particles.position[fluid] += PERTURBATION * sim.case.particles.spacing * \
            rng.uniform(-1.0, 1.0, sim.particles.position[fluid].shape)


def run_drop(preset: str, level: str = "coarse", case: CaseConfig | None = None,
             seed: int = 0) -> dict:
    """Run the elliptical drop for a preset; the measures against the ODE. ``seed`` > 0: an
    ensemble member (see :func:`_perturb`)."""
    from ..simulation import Simulation

    case = case or drop_case(preset, level)
    body = case.geometry.bodies["drop"]
    R = float(body.radius)
    G = np.asarray(body.velocity_gradient, float)
    A0 = float(G[1, 1])
    rho, l0 = case.physics.density, case.particles.spacing
    start = _time.perf_counter()
    sim = Simulation(case)
    fluid = sim.particles.kind == 0
    _perturb(sim, fluid, seed)
    C0 = second_moments(sim.particles.position[fluid])
    mass = rho * l0 ** case.dim
    record = Record()

    def sample(s):
        x = s.particles.position[fluid]
        a, b = ellipse_axes(x, C0, R)
        ea, eb = extents(x)
        mom = mass * s.particles.velocity[fluid].sum(axis=0)
        return {"a": a, "b": b, "ext_a": ea, "ext_b": eb, "area": area_ratio(x, C0),
                "n_inner": _inner_number_density(s, fluid), "px": mom[0], "py": mom[1]}

    failure = _run(sim, record, sample)
    t = np.asarray(record.time)
    exact = solve_drop(t, A0, R)
    a, b = record.array("a"), record.array("b")
    M = mass * int(fluid.sum())
    mom = np.hypot(record.array("px") - record.array("px")[0],
                   record.array("py") - record.array("py")[0])
    err_a, err_b = a / exact["a"] - 1.0, b / exact["b"] - 1.0
    n_dev = record.array("n_inner") - 1.0
    out = {
        "case": DROP_CASE, "preset": preset, "level": level, "l0": l0, "dt": case.time.dt,
        "gradient": case.scheme.gradient, "n_fluid": int(fluid.sum()),
        "status": "ok" if failure is None else "failed", "message": failure,
        "t_end": float(t[-1]), "wall_s": _time.perf_counter() - start,
        "a": float(a[-1]), "b": float(b[-1]), "a_exact": float(exact["a"][-1]),
        "b_exact": float(exact["b"][-1]),
        "axis_error_end": float(max(abs(err_a[-1]), abs(err_b[-1]))),
        "axis_error_max": float(np.max(np.maximum(np.abs(err_a), np.abs(err_b)))),
        "a_error_end": float(err_a[-1]), "b_error_end": float(err_b[-1]),
        "extent_a": float(record.array("ext_a")[-1]), "extent_b": float(record.array("ext_b")[-1]),
        "area_error_end": float(record.array("area")[-1] - 1.0),
        "area_error_max": float(np.max(np.abs(record.array("area") - 1.0))),
        "number_density_error_end": float(n_dev[-1]),
        "number_density_error_max": float(np.nanmax(np.abs(n_dev))),
        "momentum_initial": float(math.hypot(record.array("px")[0], record.array("py")[0])
                                  / (M * A0 * R)),
        "momentum_drift_max": float(mom.max() / (M * A0 * R)), "seed": seed,
    }
    return out


# Ensemble members move the fluid lattice by up to this many l0 (seeded): the free surface
# amplifies round-off, so one run's zero crossings are not the scheme's period.
PERTURBATION = 1e-6


def run_wave(preset: str, level: str = "coarse", case: CaseConfig | None = None,
             seed: int = 0) -> dict:
    """Run the standing wave for a preset; period and decay against linear theory. ``seed`` >
    0 moves every fluid particle by up to PERTURBATION l0 first (an ensemble member)."""
    from ..simulation import Simulation

    case = case or wave_case(preset, level)
    l0, g = case.particles.spacing, case.physics.gravity_magnitude
    theory = natural_period(WAVE_LENGTH, WAVE_DEPTH, g)
    start = _time.perf_counter()
    sim = Simulation(case)
    fluid = sim.particles.kind == 0
    _perturb(sim, fluid, seed)
    record = Record()

    def sample(s):
        return {"eta": s.instruments.last.get("eta", float("nan")),
                "X": float(s.particles.position[fluid, 0].mean())}

    failure = _run(sim, record, sample)
    t = np.asarray(record.time)
    out = {"case": WAVE_CASE, "preset": preset, "level": level, "l0": l0, "dt": case.time.dt,
           "gradient": case.scheme.gradient, "n_fluid": int(fluid.sum()),
           "status": "ok" if failure is None else "failed", "message": failure,
           "t_end": float(t[-1]), "wall_s": _time.perf_counter() - start,
           "theory_period": theory, "seed": seed}
    out.update(wave_metrics(t, record.array("eta"), record.array("X"), theory))
    return out


def tank_case(preset: str, factor: float = 1.0, end_time: float = 1.0,
              dim: int = 2) -> CaseConfig:
    """The built-in tank at rest (``hydrostatic``, or ``hydrostatic-3d`` for dim = 3) with l0
    and dt divided by ``factor``."""
    return load_case(TANK_CASE if dim == 2 else TANK_CASE + "-3d",
                     {"particles.spacing": TANK_L0 / factor,
                                 "time.dt": TANK_DT / factor, "time.end_time": end_time,
                                 "output.vtu": False, "output.hdf5": False,
                                 "output.figures": False}, preset=preset)


def _peak_after(t: np.ndarray, values: np.ndarray, start: float) -> dict:
    """The largest value sampled at t >= ``start`` (all samples if the run is shorter) and
    its time."""
    keep = t >= start - 1e-9
    if not keep.any():
        keep = np.ones_like(t, dtype=bool)
    k = int(np.argmax(np.where(keep, values, -np.inf)))
    return {"mean_speed_peak": float(values[k]), "mean_speed_peak_time": float(t[k])}


def run_tank(preset: str, factor: float = 1.0, end_time: float = 1.0, seed: int = 0,
             case: CaseConfig | None = None, every: float = 0.01) -> dict:
    """A tank at rest must stay at rest: the mean and largest fluid speed every ``every`` s,
    and the L2 error of the pressure against rho g (H - y), H the initial top row (mps-notes
    2.4), of each snapshot and of the time-mean pressure, over the second half of the run. The
    vertical is the last axis (y in 2D, z in 3D)."""
    from ..simulation import Simulation

    case = case or tank_case(preset, factor, end_time)
    rho, g = case.physics.density, case.physics.gravity_magnitude
    start = _time.perf_counter()
    sim = Simulation(case)
    fluid = sim.particles.kind == 0
    _perturb(sim, fluid, seed)
    height = float(sim.particles.position[fluid, -1].max())
    stride = max(1, int(round(every / case.time.dt)))
    record, snapshots, pressures, exacts = Record(), [], [], []

    def sample(s):
        v = np.linalg.norm(s.particles.velocity[fluid], axis=1)
        if s.step_index % stride == 0 and s.time >= 0.5 * case.time.end_time - 1e-9:
            exact = rho * g * (height - s.particles.position[fluid, -1])
            p = s.particles.pressure_raw[fluid]
            snapshots.append(float(np.sqrt(((p - exact) ** 2).sum() / (exact ** 2).sum())))
            pressures.append(p.copy())
            exacts.append(exact)
        return {"mean": float(v.mean()), "max": float(v.max())}

    failure = _run(sim, record, sample)
    t = np.asarray(record.time)
    mean_speed = record.array("mean")
    out = {"case": case.name, "dim": case.dim, "preset": preset, "l0": case.particles.spacing,
           "dt": case.time.dt, "end_time": case.time.end_time, "n_fluid": int(fluid.sum()),
           "status": "ok" if failure is None else "failed", "message": failure,
           "t_end": float(t[-1]), "wall_s": _time.perf_counter() - start, "seed": seed,
           "speed_end": float(mean_speed[-1]), "speed_max_end": float(record.array("max")[-1]),
           # the largest mean speed sampled from 1 s on (before it, the start from the
           # lattice): a tank at rest must not drift into motion
           **_peak_after(t, mean_speed, TANK_SPEED_TIME)}
    for mark in (1.0, 2.0, 5.0, 10.0):  # the mean speed at these times, where reached
        k = np.searchsorted(t, mark - 1e-9)
        if mark <= case.time.end_time and k < t.size:
            out[f"speed_at_{mark:g}s"] = float(mean_speed[k])
    if snapshots:
        P, E = np.mean(pressures, axis=0), np.mean(exacts, axis=0)
        out["l2_snapshots"] = float(np.mean(snapshots))
        out["l2_time_mean"] = float(np.sqrt(((P - E) ** 2).sum() / (E ** 2).sum()))
    return out


def wave_metrics(t: np.ndarray, eta: np.ndarray, X: np.ndarray, theory: float) -> dict:
    """Period (zero crossings and fit) and decrement of the gauge and centre-of-mass records;
    nan where the record is too short (under 1.5 periods) or the fit fails."""
    nan = float("nan")
    out = {"period_zero_crossing": nan, "period_fit": nan, "period_error": nan,
           "period_fit_error": nan, "log_decrement": nan, "amplitude_fit": nan,
           "centroid_period": nan, "centroid_period_error": nan, "centroid_log_decrement": nan}
    if t.size < 3 or t[-1] < 1.5 * theory or not np.all(np.isfinite(eta)):
        return out
    es = smooth(t, eta)
    out["period_zero_crossing"] = crossing_period(t, es)
    out["period_error"] = out["period_zero_crossing"] / theory - 1.0
    for key, y, prefix in (("gauge", es, ""), ("centroid", X - X.mean(), "centroid_")):
        try:
            fit = measure_period(t, y, shortest=0.4 * theory, longest=2.5 * theory)
        except RuntimeError:  # curve_fit did not converge
            continue
        if key == "gauge":
            out["period_fit"] = fit["period"]
            out["period_fit_error"] = fit["period"] / theory - 1.0
            out["amplitude_fit"] = fit["amplitude"]
            out["log_decrement"] = log_decrement(fit["decay_rate"], fit["period"])
        else:
            out["centroid_period"] = fit["period"]
            out["centroid_period_error"] = fit["period"] / theory - 1.0
            out["centroid_log_decrement"] = log_decrement(fit["decay_rate"], fit["period"])
    return out


# The base of the gradient comparison: the preset "standard" (no collision model, no clamping)
# blows up on the drop with every gradient; khayyer-gotoh runs with all four.
GRADIENT_BASE_PRESET = "khayyer-gotoh"


def run_gradients(level: str = "coarse", base: str = GRADIENT_BASE_PRESET, log=print
                  ) -> list[dict]:
    """The drop with every gradient model on one base preset: momentum per gradient."""
    from typing import get_args

    from ..config import GradientModel

    rows = []
    for gradient in get_args(GradientModel):
        row = run_drop(base, level, drop_case(base, level, gradient))
        row["preset"] = f"{base} + gradient = {gradient}"
        rows.append(row)
        if log is not None:
            log(f"drop {row['preset']}: {row['status']} ({row['wall_s']:.1f} s)")
    return rows


def run_presets(presets=None, level: str = "coarse", log=print) -> list[dict]:
    """Both cases for every preset (default: the remedies of config.PRESETS, without the
    presets that only reproduce a paper's numbers)."""
    rows = []
    for preset in presets or [p for p in PRESETS if p not in DIAGNOSTIC_PRESETS]:
        for runner in (run_drop, run_wave):
            row = runner(preset, level)
            rows.append(row)
            if log is not None:
                log(f"{row['case']} {preset} {level}: {row['status']} "
                    f"({row['wall_s']:.1f} s){' ' + row['message'] if row['message'] else ''}")
    return rows


# Resolutions of the tank's convergence check (l0 and dt divided by these), the long run, and
# the 3D tank's duration (8,000 fluid particles: about 3.5 min per second of it here).
TANK_FACTORS = (1, 2, 4)
TANK_LONG = 10.0
TANK_LONG_ENSEMBLE = 3  # the lattice and two members moved by up to 1e-6 l0 (seeds 1-2)
# The long run, with the recommended preset and with its form before the tank at rest was
# found to drift (the P-hat corrected gradient and the neighbour-count surface; config.py).
TANK_LONG_SCHEMES = {RECOMMENDED_PRESET: {},
                     f"{RECOMMENDED_PRESET} with P-hat and the neighbour-count surface":
                         {"gradient": "corrected", "surface_detection": "neighbour-count"}}
TANK_3D_END = 0.5
TANK_3D_PRESETS = ("textbook", RECOMMENDED_PRESET)


# The paper's dam break at a fine spacing for a whole second (issue 13, "stability at every
# resolution"), Delta t scaled with l0 as in `mpsflow bench` (bench.paper_courant_dt).
SPLASH_SPACING = 0.003125  # m: 15,648 particles, 8,000 steps (docs/analytic.md)
SPLASH_END = 1.0  # s


def dam_break_case(preset: str | None, spacing: float = SPLASH_SPACING,
                   end_time: float = SPLASH_END, changes: dict | None = None) -> CaseConfig:
    """The built-in dam break at ``spacing`` with Delta t scaled with l0, no outputs; ``preset``
    None keeps the case's own scheme; ``changes`` are scheme options set on top."""
    from .bench import paper_courant_dt

    case = load_case("dam-break", {"particles.spacing": spacing,
                                   "time.dt": paper_courant_dt(spacing),
                                   "time.end_time": end_time, "output.vtu": False,
                                   "output.hdf5": False, "output.figures": False},
                     preset=preset)
    return with_scheme(case, changes or {})


def run_dam_break(case: CaseConfig, seed: int = 0, report=None) -> dict:
    """Run a :func:`dam_break_case` (``seed`` > 0: the fluid moved by up to PERTURBATION l0
    first); ``report(sim, stats)`` is called after every step. Status, the time reached, the
    largest fluid speed and pressure seen, and the failure message."""
    from ..simulation import Simulation

    sim = Simulation(case)
    fluid = sim.particles.kind == 0
    _perturb(sim, fluid, seed)
    if report is not None:
        sim.callbacks.append(report)
    record = Record()
    start = _time.perf_counter()
    failure = _run(sim, record, lambda s: {
        "speed": float(np.linalg.norm(s.particles.velocity[fluid], axis=1).max()),
        "pressure": float(s.particles.pressure_raw[fluid].max())})
    return {"status": "ok" if failure is None else "failed", "message": failure,
            "t_end": float(sim.time), "seed": seed, "particles": sim.particles.n,
            "max_speed": float(record.array("speed").max()),
            "max_pressure": float(record.array("pressure").max()),
            "wall_s": _time.perf_counter() - start}


def scheme_changes(assignments: list[str]) -> dict:
    """``scheme.KEY=VALUE`` assignments (values read as ``--set`` reads them) as a dict of
    scheme options for :func:`with_scheme`; CaseError for any other key."""
    changes = {}
    for text in assignments:
        key, value = parse_assignment(text)
        if not key.startswith("scheme."):
            raise CaseError(f"--set {text}: only scheme keys are varied here")
        changes[key.split(".", 1)[1]] = value
    return changes


def with_scheme(case: CaseConfig, changes: dict) -> CaseConfig:
    """A copy of ``case`` with the scheme options in ``changes`` set (one option varied on top
    of a preset: the studies, the benchmarks' ``--set`` and the tests)."""
    return case.model_copy(update={"scheme": case.scheme.model_copy(update=changes)})


def _long_tank(label: str, changes: dict, seed: int) -> dict:
    """The tank at rest for TANK_LONG s with the recommended preset, ``changes`` applied to its
    scheme; one ensemble member (``seed``)."""
    case = with_scheme(tank_case(RECOMMENDED_PRESET, end_time=TANK_LONG), changes)
    return {**run_tank(RECOMMENDED_PRESET, end_time=TANK_LONG, seed=seed, case=case,
                       every=0.1), "label": label}


def run_tank_study(presets, recommended: str = RECOMMENDED_PRESET, log=print) -> dict:
    """The tank at rest for 1 s with every preset at l0 = 0.025 m; for the recommended preset
    also 10 s (an ensemble, beside the preset's earlier form) and the three resolutions of
    TANK_FACTORS."""
    out = {"presets": [], "long": [], "levels": [], "3d": []}
    for preset in presets:
        out["presets"].append(run_tank(preset))
        if log is not None:
            r = out["presets"][-1]
            log(f"tank {preset}: {r['status']} ({r['wall_s']:.1f} s)")
    for label, changes in TANK_LONG_SCHEMES.items():
        for seed in range(TANK_LONG_ENSEMBLE):
            out["long"].append(_long_tank(label, changes, seed))
            if log is not None:
                log(f"tank {label} {TANK_LONG:g} s, member {seed}: "
                    f"{out['long'][-1]['wall_s']:.1f} s")
    for factor in TANK_FACTORS:
        out["levels"].append(run_tank(recommended, factor=factor))
        if log is not None:
            log(f"tank {recommended} l0/{factor}: {out['levels'][-1]['wall_s']:.1f} s")
    for preset in TANK_3D_PRESETS:
        out["3d"].append(run_tank(preset, case=tank_case(preset, end_time=TANK_3D_END, dim=3)))
        if log is not None:
            log(f"tank 3D {preset}: {out['3d'][-1]['wall_s']:.1f} s")
    return out


def _tank_section(tank: dict) -> list[str]:
    def speed(r, key="speed_at_1s"):
        return "failed" if r["status"] != "ok" else f"{1000 * r[key]:.1f}"

    def l2(r, key):
        return "–" if key not in r else f"{100 * r[key]:.2f}"

    lines = ["## The tank at rest", "",
             f"The built-in `{TANK_CASE}` case (0.5 m of water in a 0.5 m wide tank, l0 = "
             f"{TANK_L0:g} m, dt = {TANK_DT:g} s, 1 s): the mean and largest fluid speed at 1 s "
             "(against sqrt(g H) = 2.2 m/s), and the L2 error of the raw pressure against "
             "rho g (H - y), H the initial top row, for the snapshots every 0.01 s of the "
             "second half and for their time mean. Targets: mean speed <= 5 mm/s, snapshot L2 "
             "<= 2 %, time-mean L2 <= 1 %.", "",
             "| preset | mean speed at 1 s [mm/s] | largest speed [mm/s] | snapshot L2 [%] | "
             "time-mean L2 [%] | wall time [s] |", "|---|---|---|---|---|---|"]
    for r in tank["presets"]:
        lines.append(f"| {r['preset']} | {speed(r)}{_mark(r.get('speed_at_1s', 1), TANK_SPEED_TARGET)} | "
                     f"{speed(r, 'speed_max_end')} | "
                     f"{l2(r, 'l2_snapshots')}{_mark(r.get('l2_snapshots', 1), TANK_SNAPSHOT_TARGET)} | "
                     f"{l2(r, 'l2_time_mean')}{_mark(r.get('l2_time_mean', 1), TANK_MEAN_TARGET)} | "
                     f"{r['wall_s']:.0f} |")
    if tank["long"]:
        lines += ["", f"For {TANK_LONG:g} s (mean speed every 0.1 s; its peak from "
                  f"{TANK_SPEED_TIME:g} s on must stay below the target too), members moved by "
                  "up to 1e-6 l0 (seed 0: the lattice):", "",
                  "| scheme | seed | mean speed at 1 / 2 / 5 / 10 s [mm/s] | peak mean speed "
                  f"from {TANK_SPEED_TIME:g} s [mm/s] (at t [s]) | snapshot L2, second half [%] | time-mean L2 [%] | "
                  "wall time [s] |", "|---|---|---|---|---|---|---|"]
        for r in tank["long"]:
            at = " / ".join(f"{1000 * r[k]:.2f}" if k in r else "–" for k in
                            ("speed_at_1s", "speed_at_2s", "speed_at_5s", "speed_at_10s"))
            peak = ("failed" if r["status"] != "ok" else
                    f"{1000 * r['mean_speed_peak']:.2f}"
                    f"{_mark(r['mean_speed_peak'], TANK_SPEED_TARGET)} "
                    f"({r['mean_speed_peak_time']:.1f})")
            lines.append(f"| {r['label']} | {r['seed']} | {at} | {peak} | "
                         f"{l2(r, 'l2_snapshots')} | {l2(r, 'l2_time_mean')} | "
                         f"{r['wall_s']:.0f} |")
    if tank["levels"]:
        lines += ["", f"`{tank['levels'][0]['preset']}` at three resolutions (1 s):", "",
                  "| l0 [m] | dt [s] | fluid particles | mean speed at 1 s [mm/s] | snapshot L2 "
                  "[%] | time-mean L2 [%] | wall time [s] |", "|---|---|---|---|---|---|---|"]
        for r in tank["levels"]:
            lines.append(f"| {r['l0']:g} | {r['dt']:g} | {r['n_fluid']} | {speed(r)} | "
                         f"{l2(r, 'l2_snapshots')} | {l2(r, 'l2_time_mean')} | "
                         f"{r['wall_s']:.0f} |")
    if tank.get("3d"):
        lines += ["", f"The 3D tank (`{TANK_CASE}-3d`: 0.5 m of water in a 0.5 m x 0.5 m tank, "
                  f"l0 = {TANK_L0:g} m, 8,000 fluid particles) for {TANK_3D_END:g} s; the "
                  "speed and the snapshots (over its second half) at its end:", "",
                  "| preset | mean speed [mm/s] | largest speed [mm/s] | snapshot L2 [%] | "
                  "time-mean L2 [%] | wall time [s] |", "|---|---|---|---|---|---|"]
        for r in tank["3d"]:
            lines.append(f"| {r['preset']} | {speed(r, 'speed_end')} | "
                         f"{speed(r, 'speed_max_end')} | {l2(r, 'l2_snapshots')} | "
                         f"{l2(r, 'l2_time_mean')} | {r['wall_s']:.0f} |")
    return lines + [""]


# ---------------------------------------------------------------------- report
FINDINGS_MARK = "<!-- findings: kept when the table is regenerated -->"


def _pct(v, digits=1):
    return "n/a" if v is None or not np.isfinite(v) else f"{100.0 * v:+.{digits}f}"


def _mark(value, target):
    if value is None or not np.isfinite(value):
        return ""
    return " ✓" if abs(value) <= target else " ✗"


def markdown(sections, command: str, tank: dict | None = None) -> str:
    """The report: one header, then per level (level, preset rows, gradient rows) the tables,
    then the tank at rest."""
    lines = [
        "# Analytic verification: elliptical drop, standing wave, tank at rest (issue 13)", "",
        f"Made by `MPSFLOW_THREADS=1 {command}`.", "",
        "Cases: `elliptical-drop` (Monaghan 1994, J. Comput. Phys. 110, 399-406; R = 1 m, "
        "A0 = 100 1/s, to t = 0.0076 s as in PySPH's `pysph/examples/elliptical_drop.py`; no "
        "gravity, no walls) and `standing-wave` (Lamb 1932 art. 257: L = 1 m, h = 0.5 m, "
        "A = 0.05 m, first mode, omega^2 = g k tanh(k h), T = "
        f"{natural_period(WAVE_LENGTH, WAVE_DEPTH, 9.81):.4f} s; three periods). The measures "
        "are defined in `src/mpsflow/studies/analytic.py`. Targets: semi-axes and area within "
        "1 %, period within 2 % (✓ / ✗). Errors are signed, at the drop's end time.", ""]
    for level, rows, gradient_rows in sections:
        lines += _level_section(level, rows, gradient_rows)
    if tank is not None:
        lines += _tank_section(tank)
    return "\n".join(lines) + "\n"


def _level_section(level: str, rows: list[dict], gradient_rows: list[dict] | None) -> list[str]:
    by = {(r["case"], r["preset"]): r for r in rows}
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    f = LEVELS[level]
    lines = [
        f"## Level {level}: drop l0 = R/{round(1.0 / (DROP_L0 / f))}, dt = {DROP_DT / f:g} s; "
        f"wave l0 = {WAVE_L0 / f:g} m, dt = {WAVE_DT / f:g} s", "",
        "| preset | gradient | drop semi-axis error a / b [%] | drop area error [%] | "
        "inner n/n0 - 1 [%] | max \\|Σ m u - Σ m u(0)\\| / (M A0 R) | wave period error "
        "(zero crossings) [%] | wave period error (fit; centre of mass) [%] | log decrement "
        "per period (gauge; centre of mass) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for preset in presets:
        d, w = by.get((DROP_CASE, preset)), by.get((WAVE_CASE, preset))
        cells = [preset, (d or w or {}).get("gradient", "")]
        if d is None:
            cells += ["not run"] * 4
        else:
            fail = "" if d["status"] == "ok" else f" (failed at t = {d['t_end']:.4g} s)"
            worst = d["axis_error_end"]
            cells += [f"{_pct(d['a_error_end'])} / {_pct(d['b_error_end'])}"
                      f"{_mark(worst, AXIS_TARGET)}{fail}",
                      f"{_pct(d['area_error_end'])}{_mark(d['area_error_end'], AREA_TARGET)}",
                      f"{_pct(d['number_density_error_end'])} (max "
                      f"{100 * d['number_density_error_max']:.1f})",
                      f"{d['momentum_drift_max']:.1e}"]
        if w is None:
            cells += ["not run"] * 3
        else:
            fail = "" if w["status"] == "ok" else f" (failed at t = {w['t_end']:.3g} s)"
            cells += [f"{_pct(w['period_error'])}{_mark(w['period_error'], PERIOD_TARGET)}{fail}",
                      f"{_pct(w['period_fit_error'])}; {_pct(w['centroid_period_error'])}",
                      f"{w['log_decrement']:.3f}; {w['centroid_log_decrement']:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    if gradient_rows:
        lines += ["", "Momentum by gradient model (the drop with the preset's scheme but "
                  "`scheme.gradient` set; `cmps` and `symmetric` have antisymmetric pair "
                  "terms):", "",
                  "| scheme | max \\|Σ m u - Σ m u(0)\\| / (M A0 R) | semi-axis error a / b [%] "
                  "| area error [%] | status |", "|---|---|---|---|---|"]
        for r in gradient_rows:
            lines.append(f"| {r['preset']} | {r['momentum_drift_max']:.1e} | "
                         f"{_pct(r['a_error_end'])} / {_pct(r['b_error_end'])} | "
                         f"{_pct(r['area_error_end'])} | {r['status']}"
                         f"{' at t = %.4g s' % r['t_end'] if r['status'] != 'ok' else ''} |")
    lines += ["", "Failures:", ""]
    failed = [r for r in rows + list(gradient_rows or []) if r["status"] != "ok"]
    lines += [f"* {r['case']} / {r['preset']}: {r['message']}" for r in failed] or ["* none"]
    lines += ["", "Details (end of the drop: a, b measured / exact [m]; extreme extents; wall "
              "time):", ""]
    for r in rows:
        if r["case"] == DROP_CASE:
            lines.append(f"* drop / {r['preset']}: a = {r['a']:.4f} / {r['a_exact']:.4f}, "
                         f"b = {r['b']:.4f} / {r['b_exact']:.4f}; extents {r['extent_a']:.4f}, "
                         f"{r['extent_b']:.4f}; max axis error over the run "
                         f"{100 * r['axis_error_max']:.1f} %; |Σ m u(0)| / (M A0 R) = "
                         f"{r['momentum_initial']:.1e}; N = {r['n_fluid']}, l0 = {r['l0']:g} m, "
                         f"dt = {r['dt']:g} s; {r['wall_s']:.0f} s")
        else:
            lines.append(f"* wave / {r['preset']}: T zero crossings "
                         f"{r['period_zero_crossing']:.4f} s, fit {r['period_fit']:.4f} s, "
                         f"centre of mass {r['centroid_period']:.4f} s, theory "
                         f"{r['theory_period']:.4f} s; N = {r['n_fluid']}, l0 = {r['l0']:g} m, "
                         f"dt = {r['dt']:g} s; {r['wall_s']:.0f} s")
    return lines + [""]


def write_doc(path: Path, text: str) -> None:
    """Write the generated part; keep what follows FINDINGS_MARK in an existing file."""
    path = Path(path)
    tail = ""
    if path.is_file():
        old = path.read_text(encoding="utf-8")
        if FINDINGS_MARK in old:
            tail = old[old.index(FINDINGS_MARK):]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + ("\n" + tail if tail else ""), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m mpsflow.studies.analytic")
    parser.add_argument("--presets", nargs="+", choices=list(PRESETS),
                        default=[p for p in PRESETS if p not in DIAGNOSTIC_PRESETS])
    parser.add_argument("--level", nargs="+", choices=list(LEVELS), default=["coarse"])
    parser.add_argument("--out", type=Path, required=True, help="folder for results.json and "
                        "analytic.md")
    parser.add_argument("--doc", type=Path, default=None, help="also write the table here "
                        "(e.g. docs/analytic.md)")
    parser.add_argument("--no-gradients", action="store_true", help="skip the drop runs "
                        "with each gradient model")
    parser.add_argument("--no-tank", action="store_true", help="skip the tank at rest")
    args = parser.parse_args(argv)
    args.presets = [p for p in args.presets if p not in DIAGNOSTIC_PRESETS]
    sections = []
    for level in args.level:
        rows = run_presets(args.presets, level)
        gradient_rows = [] if args.no_gradients else run_gradients(level)
        sections.append((level, rows, gradient_rows))
    tank = None if args.no_tank else run_tank_study(args.presets)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {level: {"presets": rows, "gradients": g} for level, rows, g in sections}
    results["tank"] = tank
    (args.out / "results.json").write_text(json.dumps(results, indent=1), encoding="utf-8")
    default = [p for p in PRESETS if p not in DIAGNOSTIC_PRESETS]
    shown = ["python -m mpsflow.studies.analytic"] + (
        ["--presets", *args.presets] if args.presets != default else []) + (
        ["--no-gradients"] if args.no_gradients else []) + (
        ["--no-tank"] if args.no_tank else []) + [
        "--level", *args.level, "--out", "OUT"] + (
        ["--doc", "docs/analytic.md" if args.doc.name == "analytic.md" else str(args.doc)]
        if args.doc else [])
    text = markdown(sections, " ".join(shown), tank)
    write_doc(args.out / "analytic.md", text)
    if args.doc is not None:
        write_doc(args.doc, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
