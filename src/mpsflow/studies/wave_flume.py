"""Piston wave maker against linear wave-maker theory (built-in cases ``wave-flume``, T = 1.0 s,
and ``wave-flume-long``, T = 1.3 s; docs/wave-flume.md).

Theory. The still-water depth h and the period T fix the wavenumber k through the linear
dispersion relation of small-amplitude waves (e.g. Dean & Dalrymple 1991)::

    omega^2 = g k tanh(k h),        omega = 2 pi / T,

solved here with :func:`scipy.optimize.brentq`. A piston paddle of stroke S (twice the amplitude
of its displacement) makes progressive waves of height (Biesel & Suquet 1951; Dean & Dalrymple
1991, ch. 6, wavemaker theory; far from the paddle, where the evanescent modes have died out)::

    H / S = 2 (cosh 2kh - 1) / (sinh 2kh + 2kh),

which tends to kh for kh -> 0 (shallow water) and to 2 for kh -> infinity. Energy, and so the
front of the wave train and of any reflection, travels at the group velocity
cg = (omega / k) (1 + 2kh / sinh 2kh) / 2 (Dean & Dalrymple 1991).

References: F. Biesel, F. Suquet (1951), Les appareils generateurs de houle en laboratoire,
La Houille Blanche 6 (2), 147-165; R.G. Dean, R.A. Dalrymple (1991), Water Wave Mechanics for
Engineers and Scientists, World Scientific.

Measurement. The gauges (``instruments.height_gauges``) read the top of the highest fluid
particle within l0/2 of x: the reading is quantised to about one l0 and jitters with the surface
particles. Each gauge's record is low-passed (zero-phase 4th-order Butterworth at 2/T: gain
0.998 at the wave frequency) and cut to its window: from the arrival of the first full-amplitude
wave, t_A = ramp_time + (x - x_paddle) / cg, to the earliest time a reflection from the beach
toe can be back, t_R = ((x_toe - x_paddle) + (x_toe - x)) / cg (or the end of the run). In the
window, zero up-crossings of the signal minus its window mean give the periods, and each wave
between two up-crossings gives one crest-to-trough height. H and T are the means over every
wave of every gauge; the scatter over the waves is reported as a standard error.

Tolerances (the issue's, fixed before any run): H within 10 % of the theory, T within 2 % of
the paddle's period.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import CaseConfig, load_case
from .checks import ValidationCheck
from .tables import read_instruments

HEIGHT_TOLERANCE = 0.10   # relative error of H against H/S of linear theory (the issue)
PERIOD_TOLERANCE = 0.02   # relative error of the measured period against the paddle's
# Coarse level (factor 1): l0 and dt of the case files; the validation levels divide both.
COARSE_SPACING = 0.015
COARSE_DT = 0.003
# Low-pass cut-off of the gauge records, in units of the wave frequency 1/T.
CUTOFF = 2.0
# Body names the analysis reads from the case.
PADDLE, BEACH, WATER = "paddle", "beach", "water"


# ---------------------------------------------------------------------- linear theory


def wavenumber(period: float, depth: float, gravity: float = 9.8) -> float:
    """k [1/m] of the dispersion relation omega^2 = g k tanh(kh), by brentq.

    Bracket: f(k) = g k tanh(kh) - omega^2 is increasing, f(0) < 0, and since tanh is concave
    tanh(x) >= tanh(1) min(x, 1), so f >= 0 at k = max(omega^2 / (g tanh 1),
    omega / sqrt(g h tanh 1))."""
    from scipy.optimize import brentq

    if not (period > 0.0 and depth > 0.0 and gravity > 0.0):
        raise ValueError("period, depth and gravity must be positive")
    omega = 2.0 * math.pi / period
    t1 = math.tanh(1.0)
    upper = max(omega ** 2 / (gravity * t1), omega / math.sqrt(gravity * depth * t1))
    return brentq(lambda k: gravity * k * math.tanh(k * depth) - omega ** 2, 0.0, upper,
                  xtol=1e-14, rtol=1e-13, maxiter=200)


def piston_height_ratio(kh: float) -> float:
    """H/S of a piston wave maker, 2 (cosh 2kh - 1) / (sinh 2kh + 2kh) (Biesel & Suquet 1951;
    Dean & Dalrymple 1991, ch. 6). Written with sech = 1/cosh(2kh) so that it holds for any kh:
    2 (1 - sech) / (tanh + 2kh sech)."""
    if not kh > 0.0:
        raise ValueError("kh must be positive")
    x = 2.0 * kh
    e = math.exp(-x)
    sech = 2.0 * e / (1.0 + e * e)
    return 2.0 * (1.0 - sech) / (math.tanh(x) + x * sech)


def group_velocity(period: float, depth: float, gravity: float = 9.8) -> float:
    """cg = c (1 + 2kh / sinh 2kh) / 2 [m/s], c = omega / k (linear theory)."""
    k = wavenumber(period, depth, gravity)
    kh = k * depth
    c = 2.0 * math.pi / (period * k)
    return 0.5 * c * (1.0 + (2.0 * kh / math.sinh(2.0 * kh) if kh < 350.0 else 0.0))


@dataclass(frozen=True)
class Flume:
    """What the analysis needs of a wave-flume case, with the theory for it."""

    period: float        # T of the paddle [s]
    stroke: float        # S = 2 x amplitude [m]
    ramp_time: float     # [s]
    depth: float         # h on the lattice: rows x l0 (floor face to surface) [m]
    spacing: float       # l0 [m]
    gravity: float       # [m/s^2]
    paddle_face: float   # x of the paddle's wet face at rest [m]
    toe: float           # x of the beach toe [m]
    slope: float         # run / rise of the beach (4 for 1:4)
    gauges: tuple[tuple[str, float], ...]
    end_time: float      # [s]
    k: float             # [1/m]
    kh: float
    wavelength: float    # [m]
    group_velocity: float  # [m/s]
    height_ratio: float  # H/S
    height: float        # H of linear theory [m]

    @property
    def steepness(self) -> float:
        return self.height / self.wavelength

    def window(self, x: float) -> tuple[float, float]:
        """(t_A, t_R) at a gauge at x: first full-amplitude wave (end of the ramp plus the
        group-velocity travel time), earliest reflection from the beach toe, or the end of
        the run."""
        cg = self.group_velocity
        start = self.ramp_time + (x - self.paddle_face) / cg
        back = ((self.toe - self.paddle_face) + (self.toe - x)) / cg
        return start, min(back, self.end_time)


def flume(case: CaseConfig) -> Flume:
    """The flume of a case: paddle ``paddle`` (sinusoid translation), beach ``beach`` (a
    polygon with its toe on the floor), water ``water`` (a box)."""
    bodies = case.geometry.bodies
    try:
        paddle, beach, water = bodies[PADDLE], bodies[BEACH], bodies[WATER]
    except KeyError as err:
        raise ValueError(f"a wave-flume case needs the bodies {PADDLE}, {BEACH}, {WATER} "
                         f"(missing {err})") from None
    law = paddle.motion.translation if paddle.motion is not None else None
    if law is None or getattr(law, "law", None) != "sinusoid":
        raise ValueError(f"{PADDLE}: needs a sinusoid translation")
    l0, g = case.particles.spacing, case.physics.gravity_magnitude
    rows = math.floor(water.upper[-1] / l0 + 1e-6)  # fluid sites at y = l0 .. rows l0
    depth = rows * l0  # floor face (l0/2) to the top row's face (rows l0 + l0/2)
    vertices = np.asarray(beach.vertices, dtype=float)
    on_floor = vertices[np.abs(vertices[:, 1]) < 1e-9]
    toe = float(on_floor[:, 0].min())
    top = vertices[np.argmax(vertices[:, 1])]
    slope = float((top[0] - toe) / top[1])
    k = wavenumber(law.period, depth, g)
    ratio = piston_height_ratio(k * depth)
    stroke = 2.0 * abs(law.amplitude[0])
    gauges = tuple((gauge.name, float(gauge.x)) for gauge in case.instruments.height_gauges)
    return Flume(period=law.period, stroke=stroke, ramp_time=law.ramp_time, depth=depth,
                 spacing=l0, gravity=g, paddle_face=float(paddle.upper[0]), toe=toe,
                 slope=slope, gauges=gauges, end_time=case.time.end_time, k=k, kh=k * depth,
                 wavelength=2.0 * math.pi / k,
                 group_velocity=group_velocity(law.period, depth, g),
                 height_ratio=ratio, height=ratio * stroke)


# ---------------------------------------------------------------------- measurement


def lowpass(t: np.ndarray, y: np.ndarray, cutoff: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass at ``cutoff`` [Hz] of a uniformly sampled
    record (filtfilt: gain 1 / (1 + (f / cutoff)^8) over both passes, no phase shift)."""
    from scipy.signal import butter, filtfilt

    dt = float(np.median(np.diff(t)))
    b, a = butter(4, cutoff * 2.0 * dt)
    return filtfilt(b, a, y)


def up_crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where y goes from < 0 to >= 0, interpolated linearly between samples."""
    i = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def gauge_waves(t: np.ndarray, y: np.ndarray, window: tuple[float, float],
                values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(heights, periods) of the whole waves, up-crossing to up-crossing, inside ``window``
    of a (low-passed) record y: the up-crossings are those of y minus its mean over the
    window, each height is max - min of ``values`` (default y) between two successive ones."""
    inside = (t >= window[0]) & (t <= window[1])
    if np.count_nonzero(inside) < 3:
        return np.zeros(0), np.zeros(0)
    tw, yw = t[inside], y[inside] - y[inside].mean()
    vw = yw if values is None else values[inside]
    ups = up_crossings(tw, yw)
    heights = []
    for a, b in zip(ups[:-1], ups[1:]):
        seg = vw[(tw >= a) & (tw <= b)]
        if seg.size:
            heights.append(float(seg.max() - seg.min()))
    return np.asarray(heights), np.diff(ups)


@dataclass
class Measurement:
    height: float          # mean crest-to-trough height, low-passed records [m]
    height_sem: float      # standard error of that mean over the waves [m]
    height_raw: float      # max - min of the raw records between the same up-crossings [m]
    period: float          # mean zero up-crossing period [s]
    period_sem: float
    waves: int             # waves averaged (all gauges)
    gauges: dict[str, dict[str, Any]]


def measure(directory: Path, fl: Flume) -> Measurement:
    inst = read_instruments(directory)
    t = inst["time"]
    fl = replace(fl, end_time=min(fl.end_time, float(t[-1])))  # a run that stopped early
    heights, raw_heights, periods, per_gauge = [], [], [], {}
    for name, x in fl.gauges:
        y = inst[name]
        window = fl.window(x)
        smooth = lowpass(t, y, CUTOFF / fl.period)
        h, p = gauge_waves(t, smooth, window)
        hr, _ = gauge_waves(t, smooth, window, values=y)
        heights += h.tolist()
        raw_heights += hr.tolist()
        periods += p.tolist()
        per_gauge[name] = {"x": x, "window": [round(window[0], 3), round(window[1], 3)],
                           "waves": int(h.size),
                           "height": float(h.mean()) if h.size else math.nan,
                           "period": float(p.mean()) if p.size else math.nan}
    H, P = np.asarray(heights), np.asarray(periods)

    def sem(a):
        return float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan

    return Measurement(height=float(H.mean()) if H.size else math.nan, height_sem=sem(H),
                       height_raw=float(np.mean(raw_heights)) if raw_heights else math.nan,
                       period=float(P.mean()) if P.size else math.nan, period_sem=sem(P),
                       waves=int(H.size), gauges=per_gauge)


# ---------------------------------------------------------------------- validation check


def score(directory: Path, case: CaseConfig) -> tuple[list[dict], dict[str, float]]:
    fl = flume(case)
    m = measure(directory, fl)
    h_err = abs(m.height - fl.height) / fl.height if m.waves else math.inf
    t_err = abs(m.period - fl.period) / fl.period if m.waves else math.inf
    resolved = fl.height / fl.spacing
    note_h = (f"H = {m.height:.4f} +- {m.height_sem:.4f} m over {m.waves} waves at "
              f"{len(fl.gauges)} gauges (raw max - min {m.height_raw:.4f} m); theory "
              f"{fl.height:.4f} m (kh = {fl.kh:.3f}, H/S = {fl.height_ratio:.3f}); "
              f"H = {resolved:.1f} l0" + (" (under-resolved: fewer than 4 l0)"
                                          if resolved < 4.0 else ""))
    note_t = f"T = {m.period:.4f} +- {m.period_sem:.4f} s, paddle {fl.period:g} s"
    rows = [
        {"quantity": "wave height |H - H_lin| / H_lin", "value": h_err,
         "tolerance": HEIGHT_TOLERANCE, "passed": bool(h_err <= HEIGHT_TOLERANCE),
         "note": note_h},
        {"quantity": "wave period |T - T_paddle| / T_paddle", "value": t_err,
         "tolerance": PERIOD_TOLERANCE, "passed": bool(t_err <= PERIOD_TOLERANCE),
         "note": note_t},
    ]
    metrics = {"H [m]": m.height, "H error": h_err, "T [s]": m.period, "T error": t_err,
               "H / l0": resolved}
    return rows, metrics


def overrides(factor: int) -> dict[str, Any]:
    """A validation level: l0 and dt divided by ``factor``; everything else from the case."""
    return {"particles.spacing": COARSE_SPACING / factor, "time.dt": COARSE_DT / factor,
            "output.interval": 0.25}


def plot(runs: list[tuple[str, CaseConfig, Path]], figures_dir: Path) -> list[Path]:
    """Gauge records (first, middle, last gauge) of every level, with the theory's band
    mean +- H/2 (and +-10 % around it) and each gauge's measuring window; eta is the reading
    minus the still level read over t <= 0.2 s."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    fl0 = flume(runs[0][1])
    picks = sorted({0, len(fl0.gauges) // 2, len(fl0.gauges) - 1})
    fig, axes = plt.subplots(len(picks), 1, figsize=(8, 2.4 * len(picks)), dpi=110,
                             sharex=True, squeeze=False)
    for ax, gi in zip(axes[:, 0], picks):
        name, x = fl0.gauges[gi]
        start, end = fl0.window(x)
        ax.axvspan(start, end, color="0.9", label="window")
        centre = 0.0
        for level, case, directory in runs:
            fl = flume(case)
            inst = read_instruments(directory)
            t, y = inst["time"], inst[name]
            eta = y - y[t <= 0.2].mean()  # about the still level read at the start
            smooth = lowpass(t, eta, CUTOFF / fl.period)
            line, = ax.plot(t, eta, lw=0.4, alpha=0.4)
            ax.plot(t, smooth, lw=1.4, color=line.get_color(),
                    label=f"{level} (l0 = {fl.spacing:g} m), low-passed")
            inside = (t >= start) & (t <= end)
            centre = float(smooth[inside].mean()) if inside.any() else 0.0
        # The band sits on the window mean of the last (finest) level.
        half = 0.5 * fl0.height
        for s in (1.0, 0.9, 1.1):
            for sign in (1.0, -1.0):
                ax.axhline(centre + sign * half * s, color="k", lw=1.0 if s == 1.0 else 0.5,
                           ls="-" if s == 1.0 else ":")
        ax.set_ylabel(f"{name}: eta [m]\nx = {x:g} m")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{runs[0][1].name}: T = {fl0.period:g} s, kh = {fl0.kh:.3f}; "
                         f"linear theory: window mean +-H/2 = +-{0.5 * fl0.height:.4f} m "
                         "(dotted: +-10 %)", fontsize=9)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    axes[-1, 0].set_xlabel("t [s]")
    path = figures_dir / f"{runs[0][1].name}_gauges.png"
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return [path]


CHECK = ValidationCheck(name="wave-flume", overrides=overrides, score=score, plot=plot)
CHECK2 = ValidationCheck(name="wave-flume-long", overrides=overrides, score=score, plot=plot)
# Both wave periods, registered in mpsflow validate (studies/checks.py reads CHECKS).
CHECKS = [CHECK, CHECK2]


def height_profile(directory: Path, fl: Flume, step: float = 0.1, start: float = 0.3,
                   min_waves: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(x, H) along the flume from the frames (``frames.h5``), a diagnostic beside the gauges:
    at each x the surface is the top of the highest fluid particle within 2 l0 of x, and H is
    twice the amplitude of its least-squares fit a cos(omega t) + b sin(omega t) + c over the
    frames in the window of x (as for a gauge). Stations whose window holds fewer than
    ``min_waves`` periods are left out. The frame interval must be below T/2."""
    import h5py

    with h5py.File(Path(directory) / "frames.h5", "r") as f:
        kind = f["kind"][:]
        times = f["time"][:]
        xs = np.arange(start, fl.toe, step)
        windows = [fl.window(x) for x in xs]
        keep = [i for i, (a, b) in enumerate(windows) if b - a >= min_waves * fl.period]
        xs = xs[keep]
        windows = [windows[i] for i in keep]
        lo = min((w[0] for w in windows), default=np.inf)
        hi = max((w[1] for w in windows), default=-np.inf)
        frames = np.flatnonzero((times >= lo) & (times <= hi))
        top = np.full((frames.size, xs.size), np.nan)
        for j, i in enumerate(frames):
            pos = f["position"][i][kind == 0]
            for m, x in enumerate(xs):
                near = np.abs(pos[:, 0] - x) < 2.0 * fl.spacing
                if near.any():
                    top[j, m] = pos[near, 1].max() + 0.5 * fl.spacing
    omega = 2.0 * math.pi / fl.period
    t = times[frames]
    heights = np.full(xs.size, np.nan)
    for m, (a, b) in enumerate(windows):
        use = (t >= a) & (t <= b) & np.isfinite(top[:, m])
        if np.count_nonzero(use) < 4:
            continue
        basis = np.column_stack([np.cos(omega * t[use]), np.sin(omega * t[use]),
                                 np.ones(np.count_nonzero(use))])
        coef, *_ = np.linalg.lstsq(basis, top[use, m], rcond=None)
        heights[m] = 2.0 * math.hypot(coef[0], coef[1])
    return xs, heights


PROFILE_BANDS = ((0.0, 0.5), (0.5, 1.0), (1.0, 1.5))  # distance from the paddle face, in L


def profile_bands(xs: np.ndarray, hs: np.ndarray, fl: Flume) -> list[tuple[float, int]]:
    """Mean H / H_lin of :func:`height_profile` over each band of :data:`PROFILE_BANDS`
    (nan where a band has no station), and its station count."""
    rel = (xs - fl.paddle_face) / fl.wavelength
    out = []
    for a, b in PROFILE_BANDS:
        band = hs[(rel >= a) & (rel <= b) & np.isfinite(hs)]
        out.append((float(band.mean() / fl.height) if band.size else math.nan, int(band.size)))
    return out


def leaked(directory: Path, case: CaseConfig) -> tuple[float, int]:
    """(time, count) of the fluid particles behind the paddle (left of its back face) in the
    last frame: water that has passed beneath it, through the one-l0 gap between its lowest
    row and the floor's first wall layer."""
    import h5py

    from ..geometry import build_geometry

    built = build_geometry(case)
    paddle = built.moving[PADDLE]
    with h5py.File(Path(directory) / "frames.h5", "r") as f:
        last = f["time"].shape[0] - 1
        pos = f["position"][last]
        kind = f["kind"][:]
        time = float(f["time"][last])
    back = pos[paddle, 0].min() - 0.5 * case.particles.spacing
    return time, int(np.count_nonzero((kind == 0) & (pos[:, 0] < back)))


# ---------------------------------------------------------------------- command line


def describe(fl: Flume) -> dict[str, Any]:
    """The theory and the layout of a flume, for printing."""
    windows = {name: [round(v, 3) for v in fl.window(x)] for name, x in fl.gauges}
    return {"T": fl.period, "S": fl.stroke, "h": fl.depth, "l0": fl.spacing, "k": fl.k,
            "kh": fl.kh, "L": fl.wavelength, "cg": fl.group_velocity, "H/S": fl.height_ratio,
            "H": fl.height, "H/L": fl.steepness, "H/l0": fl.height / fl.spacing,
            "gauges at (x - paddle)/L": [round((x - fl.paddle_face) / fl.wavelength, 3)
                                         for _, x in fl.gauges],
            "windows [s]": windows,
            "shortest window / T": min((b - a) / fl.period for a, b in windows.values()),
            "surface orbital velocity H/2 omega / tanh(kh) [m/s]": orbital_velocity(fl)}


def orbital_velocity(fl: Flume) -> float:
    """Amplitude of the horizontal orbital velocity at the still surface [m/s], (H/2) omega
    cosh(kh) / sinh(kh) (linear theory at z = 0)."""
    return 0.5 * fl.height * (2.0 * math.pi / fl.period) / math.tanh(fl.kh)


def rest_noise(directory: Path, case: CaseConfig, start: float = 1.0) -> dict[str, float]:
    """Spurious motion of a run with the paddle at rest: standard deviation of the gauge
    readings about their own means [in l0] and the rms fluid speed sqrt(2 KE / (rho N l0^2))
    [m/s], both over t >= ``start``."""
    inst = read_instruments(directory)
    keep = inst["time"] >= start
    l0, rho = case.particles.spacing, case.physics.density
    dev = np.concatenate([inst[g.name][keep] - inst[g.name][keep].mean()
                          for g in case.instruments.height_gauges])
    ke = inst["kinetic_energy"][keep]
    mass = rho * l0 ** case.dim * inst["n_fluid"][keep]
    return {"run ends at t [s]": float(inst["time"][-1]),
            "gauge std / l0": float(dev.std() / l0),
            "rms speed [m/s]": float(np.sqrt(np.mean(2.0 * ke / mass))),
            "kinetic energy [J/m]": float(ke.mean())}



# The runs of docs/wave-flume.md (python -m mpsflow.studies.docs --only wave-flume): both
# cases at the validation's coarse and medium levels, frames every 0.1 s for the height
# profile (the validation keeps 0.25 s; the gauges record every step either way), and the
# coarse flume with the paddle at rest for 3 s with the case's scheme (None) and other presets.
DOC_LEVELS = {"coarse": 1, "medium": 2}
DOC_FRAME_INTERVAL = 0.1
REST_PRESETS = (None, "khayyer-gotoh", "textbook", "truncation-aware", "tanaka-masunaga")
REST_END_TIME = 3.0


def doc_runs(out: Path) -> list:
    """The planned runs of docs/wave-flume.md: ``out/<case>/<level>`` and
    ``out/rest/<preset or case-scheme>``."""
    from .sweep import SweepCase

    base = {"output.vtu": False, "output.figures": False}
    runs = []
    for check in CHECKS:
        for level, factor in DOC_LEVELS.items():
            case = load_case(check.name, {**base, **overrides(factor),
                                          "output.interval": DOC_FRAME_INTERVAL})
            runs.append(SweepCase(name=f"{check.name}/{level}",
                                  point={"case": check.name, "level": level}, case=case,
                                  directory=Path(out) / check.name / level))
    for preset in REST_PRESETS:
        case = load_case("wave-flume", {
            **base, **overrides(1), "time.end_time": REST_END_TIME,
            "geometry.bodies.paddle.motion.translation.amplitude": [0.0, 0.0]}, preset=preset)
        name = preset or "case-scheme"
        runs.append(SweepCase(name=f"rest/{name}", point={"case": "rest", "level": name},
                              case=case, directory=Path(out) / "rest" / name))
    return runs


def theory_table() -> str:
    """docs/wave-flume.md's table of linear theory and the measuring windows of both cases
    (what ``python -m mpsflow.studies.wave_flume theory CASE`` prints)."""
    from .tables import md_table

    columns = []
    for check in CHECKS:
        fl = flume(load_case(check.name))
        windows = [fl.window(x) for _, x in fl.gauges]
        medium = fl.height / (COARSE_SPACING / 2)
        columns.append([
            f"{fl.k:.3f} 1/m", f"{fl.kh:.3f}", f"{fl.wavelength:.3f} m",
            f"{fl.group_velocity:.3f} m/s", f"{fl.height_ratio:.3f}", f"{fl.height:.4f} m",
            f"{fl.steepness:.3f}", f"{fl.height / fl.spacing:.1f}, {medium:.1f}",
            f"{windows[0][0]:.2f}-{windows[0][1]:.2f} s, "
            f"{windows[-1][0]:.2f}-{windows[-1][1]:.2f} s",
            f"{orbital_velocity(fl):.3f} m/s"])
    names = ["k", "kh", "L", "cg", "H/S", "H", "H/L", "H / l0 coarse, medium",
             "window, first and last gauge", "surface orbital velocity (H/2) omega / tanh kh"]
    rows = [[name, *[c[i] for c in columns]] for i, name in enumerate(names)]
    return md_table(["", *[f"`{c.name}`" for c in CHECKS]], rows).strip("\n")


def doc_tables(out: Path, planned: list | None = None) -> dict[str, str]:
    """docs/wave-flume.md's measured tables from the finished runs of :func:`doc_runs`:
    heights and periods (``wave-flume-results``), the height along the flume and the leak
    beneath the paddle (``wave-flume-profile``), and the lattice at rest per scheme
    (``wave-flume-rest``)."""
    from .tables import md_table, read_summary

    results, profile, rest = [], [], []
    for run in planned or doc_runs(out):
        case, directory = run.case, run.directory
        if run.point["case"] == "rest":
            label = (f"`{run.point['level']}`" if run.point["level"] != "case-scheme"
                     else f"the case's (`{case.scheme.preset}`)")
            end = float(read_instruments(directory)["time"][-1])
            if end < REST_END_TIME - 0.5 * case.time.dt:
                failure = directory / "failure.txt"
                # "step N (t = X s): Courant number C above ... (particle i, ...); reduce ..."
                message = failure.read_text().strip() if failure.is_file() else ""
                reason = message.split(": ", 1)[-1].split(" (particle")[0].split(";")[0]
                rest.append([label, f"stopped at t = {end:.2f} s" + (f" ({reason})"
                                                                      if reason else ""),
                             "", ""])
            else:
                values = rest_noise(directory, case)
                rest.append([label, f"{values['gauge std / l0']:.2f}",
                             f"{values['rms speed [m/s]']:.3f} m/s",
                             f"{values['kinetic energy [J/m]']:.2g} J/m"])
            continue
        summary = read_summary(directory)
        fl = flume(case)
        m = measure(directory, fl)
        h_err = (m.height - fl.height) / fl.height  # signed here; the check scores |.|
        t_err = (m.period - fl.period) / fl.period
        passed = {r["quantity"]: r["passed"] for r in score(directory, case)[0]}

        def verdict(quantity):
            return "pass" if passed[quantity] else "**FAIL**"

        results.append([
            f"`{run.point['case']}`", run.point["level"], f"{fl.height / fl.spacing:.1f}",
            f"{m.height:.4f} ± {m.height_sem:.4f} ({m.waves} waves)",
            f"{100 * h_err:+.1f} % " + verdict("wave height |H - H_lin| / H_lin"),
            f"{m.height_raw:.4f}",
            f"{m.period:.4f} ± {m.period_sem:.4f}",
            f"{100 * t_err:+.2f} % " + verdict("wave period |T - T_paddle| / T_paddle"),
            f"{summary.get('wall_time_s', math.nan):.0f}"])
        bands = [f"{mean:.3f}" if count else "–"
                 for mean, count in profile_bands(*height_profile(directory, fl), fl)]
        t_last, behind = leaked(directory, case)
        profile.append([f"`{run.point['case']}`", run.point["level"], *bands,
                        f"{behind} ({behind * fl.spacing ** 2:.1e} m², t = {t_last:.2f} s)"])
    return {
        "wave-flume-results": md_table(
            ["case", "level", "H / l0", "H measured [m]", "H error", "raw max - min [m]",
             "T measured [s]", "T error", "wall time [s]"], results).strip("\n"),
        "wave-flume-profile": md_table(
            ["case", "level", "0-0.5 L", "0.5-1 L", "1-1.5 L (the gauges)",
             "fluid particles behind the paddle at the end"], profile).strip("\n"),
        "wave-flume-rest": md_table(
            ["scheme", "gauge std / l0", "rms fluid speed", "kinetic energy"],
            rest).strip("\n")}


def main(argv: list[str] | None = None) -> None:
    """``python -m mpsflow.studies.wave_flume theory CASE``, ``... score RUN_DIR ...``,
    ``... rest RUN_DIR ...`` or ``... profile RUN_DIR ...``."""
    parser = argparse.ArgumentParser(prog="python -m mpsflow.studies.wave_flume")
    sub = parser.add_subparsers(dest="command", required=True)
    th = sub.add_parser("theory", help="linear theory and windows of a case")
    th.add_argument("case")
    sc = sub.add_parser("score", help="measured H and T of finished runs")
    sc.add_argument("runs", nargs="+", type=Path)
    rs = sub.add_parser("rest", help="spurious motion of runs with the paddle at rest")
    rs.add_argument("runs", nargs="+", type=Path)
    pr = sub.add_parser("profile", help="H along the flume from a run's frames")
    pr.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args(argv)
    if args.command == "profile":
        for run in args.runs:
            case = load_case(run / "case.toml")
            fl = flume(case)
            xs, hs = height_profile(run, fl)
            t_last, behind = leaked(run, case)
            print(f"{run}: l0 = {fl.spacing:g} m; H(x) / H_lin (H_lin = {fl.height:.4f} m), "
                  "x - paddle face in L:")
            rel = (xs - fl.paddle_face) / fl.wavelength
            print("  " + "  ".join(f"{r:.2f}: {h / fl.height:.3f}" for r, h in zip(rel, hs)))
            for (a, b), (mean, count) in zip(PROFILE_BANDS, profile_bands(xs, hs, fl)):
                if count:
                    print(f"  mean over {a:g}-{b:g} L: {mean:.3f} ({count} stations)")
            print(f"  fluid particles behind the paddle at t = {t_last:g} s: {behind} "
                  f"({behind * fl.spacing ** 2:.2e} m^2; the stroke sweeps S h = "
                  f"{fl.stroke * fl.depth:.2e} m^2)")
        return
    if args.command == "theory":
        print(json.dumps(describe(flume(load_case(args.case))), indent=2))
        return
    if args.command == "rest":
        for run in args.runs:
            case = load_case(run / "case.toml")
            values = rest_noise(run, case)
            print(f"{run}: preset {case.scheme.preset}, l0 = {case.particles.spacing:g} m, "
                  f"dt = {case.time.dt:g} s, t >= 1 s: "
                  + ", ".join(f"{k} = {v:.4f}" for k, v in values.items()))
        return
    for run in args.runs:
        case = load_case(run / "case.toml")
        fl = flume(case)
        m = measure(run, fl)
        rows, _ = score(run, case)
        print(f"{run}: l0 = {fl.spacing:g} m, dt = {case.time.dt:g} s")
        for name, g in m.gauges.items():
            print(f"  {name} x = {g['x']:.3f} m window {g['window']} s: {g['waves']} waves, "
                  f"H = {g['height']:.4f} m, T = {g['period']:.4f} s")
        for row in rows:
            print(f"  {row['quantity']}: {row['value']:.4f} (tolerance {row['tolerance']}, "
                  f"{'pass' if row['passed'] else 'FAIL'}) {row['note']}")


if __name__ == "__main__":
    main()
