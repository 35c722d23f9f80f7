"""Sloshing in a swaying rectangular tank: the built-in cases ``sloshing`` and ``sloshing-free``.

Forced sloshing (case ``sloshing``): the experiment of O.M. Faltinsen, O.F. Rognebakke,
I.A. Lukovsky & A.N. Timokha (2000), Multidimensional modal analysis of nonlinear sloshing in
a rectangular tank with finite water depth, J. Fluid Mech. 407, 201-234,
doi:10.1017/S0022112099007569, Fig. 7: L = 1.73 m, h = 0.6 m, sway x(t) = A [cos(sigma t) - 1]
with A = 0.032 m, sigma = 2 pi / 1.3 s (conventions from PySPH's example, see the case file).
The elevation eta 0.05 m from the left wall is compared with the measured record
``mpsflow/data/faltinsen2000_sloshing_eta.csv`` (0.1 .. 9.9 s).

Free oscillation (case ``sloshing-free``): the same tank at rest with the initial surface
eta = a cos(pi x / L); the wall elevation oscillates with the linear natural period of the
first mode (Lamb 1932, art. 257; Faltinsen & Timokha 2009, Sloshing, eq. 4.10)::

    omega_n^2 = g k_n tanh(k_n h),   k_n = n pi / L.

For the validation (``mpsflow validate``) both run in ONE simulation: the check adds the
resting tank of ``sloshing-free`` with its first wall layer at x = 2 m (``FREE_ORIGIN_X``),
right of the moving one, so that one run per level gives both records. The two tanks' outer
wall layers stay 0.1 m apart (the moving tank only goes left), more than twice the largest
interaction radius (2.1 l0 = 0.042 m at the coarse level), so they do not interact.

Scores (tolerances fixed before the runs; docs/sloshing.md gives the reasoning):

* ``eta RMS error``: RMS over the measured times of eta_MPS - eta_exp [m];
* the forced (sigma) component of eta: amplitude and phase from a least-squares fit of
  c + sum over omega in (sigma, omega_1) of [a cos(omega t) + b sin(omega t)] to each record on
  the measured times (omega_1 of the actual interior length). Linear theory says the response
  is exactly these two harmonics (forced + free); in 10 s the record is a beat, never steady,
  and the forced component is its steady part;
* the free-oscillation period of the wall gauge against 2 pi / omega_1 (tolerance 3 %); the
  period of the fluid's centre of mass (from frames.h5) is reported beside it.

The MPS gauge signal is smoothed by a centred running mean over ``SMOOTHING_WINDOW`` (0.05 s)
before scoring: it removes the step-to-step jumps of the highest-particle reading (a particle
more or less in the gauge column: jumps of l0) and multiplies a harmonic of period 1.3 s by
sinc(omega w / 2) = 0.998.
"""

from __future__ import annotations

import csv
import io
import math
from importlib import resources
from pathlib import Path

import numpy as np

from ..config import CaseConfig
from .checks import ValidationCheck
from .tables import read_instruments

# ---------------------------------------------------------------------- the experiment
LENGTH = 1.73           # tank length L [m]
DEPTH = 0.6             # water depth h [m]
TANK_HEIGHT = 1.15      # tank height [m] (PySPH's h_tank)
SWAY_AMPLITUDE = 0.032  # A [m]
SWAY_PERIOD = 1.3       # T [s]
GAUGE_OFFSET = 0.05     # gauge distance from the left wall [m]
DATA_FILE = "faltinsen2000_sloshing_eta.csv"

# ---------------------------------------------------------------------- levels
COARSE_SPACING = 0.02   # l0 at the coarse level (medium, fine: / 2, / 4)
COARSE_DT = 0.001       # dt at the coarse level
END_TIME = 10.0         # covers the measured record (to 9.892 s)
FREE_AMPLITUDE = 0.03   # a of the initial surface a cos(pi x / L) [m]
FREE_VERTICES = 44      # segments of the polygon's free surface
FREE_ORIGIN_X = 2.0     # validation: the resting tank's first wall layer [m]
SMOOTHING_WINDOW = 0.05  # running mean of the MPS gauges before scoring [s]

# ---------------------------------------------------------------------- tolerances
# Fixed before the runs (docs/sloshing.md): linear potential theory, which has neither
# damping nor nonlinearity, is 0.024 m RMS off this record and 7 % off its forced amplitude.
ETA_RMS_TOLERANCE = 0.025          # m
FORCED_AMPLITUDE_TOLERANCE = 0.15  # relative
FORCED_PHASE_TOLERANCE = 0.2       # rad (0.041 s at T = 1.3 s)
PERIOD_TOLERANCE = 0.03            # relative (the 3 %)


# ---------------------------------------------------------------------- theory
def natural_frequency(length: float, depth: float, g: float, mode: int = 1) -> float:
    """omega_n [rad/s] of the n-th sloshing mode of a rectangular tank, linear theory:
    omega_n^2 = g k_n tanh(k_n h), k_n = n pi / L (Faltinsen & Timokha 2009, eq. 4.10)."""
    k = mode * math.pi / length
    return math.sqrt(g * k * math.tanh(k * depth))


def natural_period(length: float, depth: float, g: float, mode: int = 1) -> float:
    """2 pi / omega_n [s]."""
    return 2.0 * math.pi / natural_frequency(length, depth, g, mode)


def linear_elevation(t, x: float, length: float, depth: float, g: float,
                     amplitude: float = SWAY_AMPLITUDE, period: float = SWAY_PERIOD,
                     modes: int = 99) -> np.ndarray:
    """Linear potential-flow elevation at distance ``x`` from the left wall for the sway
    x_T(t) = A [cos(sigma t) - 1] from rest (a reference curve, not a score).

    In the tank frame the linearised surface condition is phi_t + g eta + a_T(t) (x - L/2) = 0
    with the tank acceleration a_T = -A sigma^2 cos(sigma t). With
    x - L/2 = -sum over odd n of 4 L / (n pi)^2 cos(k_n x), each odd mode obeys
    beta_n'' + omega_n^2 beta_n = (omega_n^2 / g) 4 L / (n pi)^2 a_T(t), so that from rest
    beta_n = K_n [cos(sigma t) - cos(omega_n t)] / (omega_n^2 - sigma^2) with
    K_n = -(omega_n^2 / g) 4 L / (n pi)^2 A sigma^2 (Faltinsen & Timokha 2009, ch. 5).
    """
    t = np.asarray(t, dtype=float)
    sigma = 2.0 * math.pi / period
    eta = np.zeros_like(t)
    for n in range(1, modes + 1, 2):
        k = n * math.pi / length
        w = natural_frequency(length, depth, g, n)
        K = -(w * w / g) * 4.0 * length / (n * math.pi) ** 2 * amplitude * sigma ** 2
        eta += K * (np.cos(sigma * t) - np.cos(w * t)) / (w * w - sigma * sigma) * math.cos(k * x)
    return eta


# ---------------------------------------------------------------------- lattice
def interior_length(size: float, l0: float) -> float:
    """Interior width of an open tank of nominal ``size`` on the l0 lattice: floor(size/l0) l0
    (the rule of shapes.OpenTank.cells)."""
    return math.floor(size / l0 + 1e-6) * l0


def lattice_depth(depth: float, l0: float) -> float:
    """Water depth above the floor face (l0/2) when the sites z = l0 .. depth are filled."""
    return math.floor(depth / l0 + 1e-6) * l0


def gauge_x(l0: float, offset: float = GAUGE_OFFSET, origin: float = 0.0) -> float:
    """The lattice column nearest to ``offset`` from the left inner face (origin + l0/2); a
    tie (offset / l0 an integer) goes to the column further in. At l0 = 0.02 this is exactly
    0.05 m from the face (x = 0.06 m); at 0.01 and 0.005 m it is l0/2 further."""
    column = math.floor((0.5 * l0 + offset) / l0 + 0.5 + 1e-6)  # round half up
    return origin + column * l0


def free_surface_polygon(l0: float, amplitude: float = FREE_AMPLITUDE, origin: float = 0.0,
                         length: float = LENGTH, depth: float = DEPTH,
                         segments: int = FREE_VERTICES) -> list[list[float]]:
    """Vertices of the water of the free-oscillation case: the tank's interior sites below
    z = depth + a cos(pi (x - x_face) / L_int), x_face = origin + l0/2 the left inner face and
    L_int the interior length. That line bounds the particle centres; the column tops lie
    l0/2 higher, on average on depth + l0/2 + a cos(...). The polygon spans the interior
    columns x = origin .. origin + L_int; the wall sites it covers are taken out."""
    L = interior_length(length, l0)
    face = origin + 0.5 * l0
    xs = np.linspace(origin, origin + L, segments + 1)
    top = depth + amplitude * np.cos(math.pi * (xs - face) / L)
    vertices = [[origin, 0.0], [origin + L, 0.0]]
    vertices += [[round(float(x), 6), round(float(z), 6)] for x, z in zip(xs[::-1], top[::-1])]
    return vertices


# ---------------------------------------------------------------------- data
def faltinsen_record() -> tuple[np.ndarray, np.ndarray, str]:
    """(t [s], eta [m], provenance) of the measured record (Faltinsen et al. 2000, Fig. 7)."""
    text = (resources.files("mpsflow") / "data" / DATA_FILE).read_text(encoding="utf-8")
    comments = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].startswith("#")]
    data = np.array([[float(a), float(b)] for a, b in rows])
    return data[:, 0], data[:, 1], " ".join(comments)


# ---------------------------------------------------------------------- signal processing
def smooth(t: np.ndarray, y: np.ndarray, window: float = SMOOTHING_WINDOW) -> np.ndarray:
    """Centred running mean over ``window`` seconds (uniform steps; the edges average what
    exists)."""
    if t.size < 2 or window <= 0.0:
        return np.array(y, dtype=float)
    n = max(1, int(round(window / float(np.median(np.diff(t))))))
    if n % 2 == 0:
        n += 1
    kernel = np.ones(n)
    return (np.convolve(y, kernel, mode="same")
            / np.convolve(np.ones_like(y, dtype=float), kernel, mode="same"))


def two_harmonic_fit(t: np.ndarray, y: np.ndarray, sigma: float, omega: float) -> dict:
    """Least-squares y ~ c + sum_w [a_w cos(w t) + b_w sin(w t)] for w = sigma, omega; each
    harmonic as amplitude R and phase p of R cos(w t - p)."""
    M = np.column_stack([np.ones_like(t), np.cos(sigma * t), np.sin(sigma * t),
                         np.cos(omega * t), np.sin(omega * t)])
    c, *_ = np.linalg.lstsq(M, y, rcond=None)
    return {"mean": float(c[0]),
            "forced_amplitude": float(math.hypot(c[1], c[2])),
            "forced_phase": float(math.atan2(c[2], c[1])),
            "free_amplitude": float(math.hypot(c[3], c[4])),
            "free_phase": float(math.atan2(c[4], c[3])),
            "residual_rms": float(np.sqrt(np.mean((M @ c - y) ** 2)))}


def wrap(angle: float) -> float:
    """The angle in [-pi, pi)."""
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def zero_crossing_period(t: np.ndarray, y: np.ndarray) -> float:
    """Period from the crossings of y through its mean: twice the mean spacing between the
    first and the last crossing (linear interpolation between samples); nan if < 3."""
    z = y - np.mean(y)
    idx = np.nonzero(np.signbit(z[:-1]) != np.signbit(z[1:]))[0]
    if idx.size < 3:
        return float("nan")
    tc = t[idx] - z[idx] * (t[idx + 1] - t[idx]) / (z[idx + 1] - z[idx])
    return float(2.0 * (tc[-1] - tc[0]) / (tc.size - 1))


def measure_period(t: np.ndarray, y: np.ndarray, shortest: float = 0.5,
                   longest: float = 5.0) -> dict:
    """Period of an oscillation record: a damped sinusoid c + exp(-gamma t) [a cos(omega t) +
    b sin(omega t)] fitted by least squares. The start is the best of a grid of periods
    (``shortest`` .. ``longest``) and decay rates, each with c, a, b solved linearly, so that
    noise cannot send the fit to a spurious period; scipy's curve_fit then refines all five."""
    from scipy.optimize import curve_fit

    def model(tt, c, a, b, w, gamma):
        e = np.exp(-gamma * tt)
        return c + e * (a * np.cos(w * tt) + b * np.sin(w * tt))

    best = None
    for w in 2.0 * math.pi / np.geomspace(shortest, longest, 600):
        for gamma in (0.0, 0.05, 0.1, 0.2, 0.4, 0.8):
            e = np.exp(-gamma * t)
            M = np.column_stack([np.ones_like(t), e * np.cos(w * t), e * np.sin(w * t)])
            c, *_ = np.linalg.lstsq(M, y, rcond=None)
            r = float(np.sum((M @ c - y) ** 2))
            if best is None or r < best[0]:
                best = (r, [c[0], c[1], c[2], w, gamma])
    params, _ = curve_fit(model, t, y, p0=best[1], maxfev=20000)
    c, a, b, w, gamma = params
    return {"period": float(2.0 * math.pi / abs(w)),
            "zero_crossing_period": zero_crossing_period(t, y),
            "amplitude": float(math.hypot(a, b)), "decay_rate": float(gamma),
            "residual_rms": float(np.sqrt(np.mean((model(t, *params) - y) ** 2)))}


# ---------------------------------------------------------------------- records of a run
def forced_elevation(directory: Path, case: CaseConfig) -> tuple[np.ndarray, np.ndarray]:
    """(t, eta) of the forced tank: the smoothed gauge ``eta`` minus the still-water reading
    h + l0/2 (h the lattice depth of the body ``water``)."""
    inst = read_instruments(directory)
    l0 = case.particles.spacing
    still = lattice_depth(case.geometry.bodies["water"].upper[-1], l0) + 0.5 * l0
    return inst["time"], smooth(inst["time"], inst["eta"]) - still


def free_elevation(directory: Path, case: CaseConfig,
                   column: str = "free_eta") -> tuple[np.ndarray, np.ndarray]:
    """(t, eta) of a resting tank's wall gauge, smoothed, minus h + l0/2."""
    inst = read_instruments(directory)
    l0 = case.particles.spacing
    still = lattice_depth(DEPTH, l0) + 0.5 * l0
    return inst["time"], smooth(inst["time"], inst[column]) - still


def centroid_record(directory: Path, x_min: float = -np.inf,
                    x_max: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(t, X - mean X) with X the mean x of the fluid particles with x_min <= x < x_max in each
    frame of frames.h5: the antisymmetric modes (the first above all) move it."""
    import h5py

    with h5py.File(Path(directory) / "frames.h5", "r") as f:
        fluid = f["kind"][:] == 0
        t = f["time"][:]
        x = f["position"][:, fluid, 0]
    inside = (x >= x_min) & (x < x_max)
    X = np.where(inside, x, 0.0).sum(axis=1) / np.maximum(inside.sum(axis=1), 1)
    return t, X - X.mean()


# ---------------------------------------------------------------------- the validation run
def free_overrides(l0: float, origin: float = 0.0) -> dict:
    """Case keys of the resting tank with the cosine surface, first wall layer at ``origin``,
    on the l0 lattice: the bodies ``free_tank`` and ``free_water``."""
    return {
        "geometry.bodies.free_tank": {"role": "wall", "shape": "open-tank",
                                      "size": [LENGTH, TANK_HEIGHT], "origin": [origin, 0.0]},
        "geometry.bodies.free_water": {"role": "fluid", "shape": "polygon",
                                       "vertices": free_surface_polygon(l0, origin=origin)},
    }


def check_overrides(factor: int) -> dict:
    """The validation run at level ``factor``: the forced tank of ``sloshing`` over 10 s at
    l0 = 0.02 / factor, dt = 0.001 / factor, plus the resting tank of ``sloshing-free``."""
    l0 = COARSE_SPACING / factor
    overrides = {"particles.spacing": l0, "time.dt": COARSE_DT / factor,
                 "time.end_time": END_TIME, "output.interval": 0.02,
                 "instruments.height_gauges": [
                     {"name": "eta", "x": gauge_x(l0), "body": "tank"},
                     {"name": "free_eta", "x": FREE_ORIGIN_X + l0}]}
    overrides.update(free_overrides(l0, FREE_ORIGIN_X))
    return overrides


def forced_metrics(directory: Path, case: CaseConfig) -> dict[str, float]:
    """Errors of the forced record against the experiment, and the fitted harmonics."""
    l0, g = case.particles.spacing, case.physics.gravity_magnitude
    L = interior_length(case.geometry.bodies["tank"].size[0], l0)
    h = lattice_depth(case.geometry.bodies["water"].upper[-1], l0)
    t, eta = forced_elevation(directory, case)
    te, ye, _ = faltinsen_record()
    inside = te <= t[-1] + 1e-9
    te, ye = te[inside], ye[inside]
    ym = np.interp(te, t, eta)
    sigma = 2.0 * math.pi / SWAY_PERIOD
    omega = natural_frequency(L, h, g)
    fe, fm = two_harmonic_fit(te, ye, sigma, omega), two_harmonic_fit(te, ym, sigma, omega)
    return {"interior_length": L, "depth": h, "record_end": float(te[-1]),
            "rms_error": float(np.sqrt(np.mean((ym - ye) ** 2))),
            "rms_exp": float(np.sqrt(np.mean(ye ** 2))),
            "amp_exp": fe["forced_amplitude"], "amp_mps": fm["forced_amplitude"],
            "amp_error": fm["forced_amplitude"] / fe["forced_amplitude"] - 1.0,
            "phase_exp": fe["forced_phase"], "phase_mps": fm["forced_phase"],
            "phase_error": wrap(fm["forced_phase"] - fe["forced_phase"]),
            "free_amp_exp": fe["free_amplitude"], "free_amp_mps": fm["free_amplitude"],
            "max_exp": float(ye.max()), "max_mps": float(ym.max()),
            "min_exp": float(ye.min()), "min_mps": float(ym.min())}


def free_metrics(directory: Path, case: CaseConfig, column: str = "free_eta",
                 tank: str = "free_tank") -> dict[str, float]:
    """Period of the wall gauge ``column`` of the resting tank ``tank`` against linear theory;
    with frames.h5, also that of the fluid's centre of mass in that tank."""
    l0, g = case.particles.spacing, case.physics.gravity_magnitude
    body = case.geometry.bodies[tank]
    L = interior_length(body.size[0], l0)
    h = lattice_depth(DEPTH, l0)
    t, eta = free_elevation(directory, case, column)
    out = {"interior_length": L, "depth": h, "theory_period": natural_period(L, h, g),
           **measure_period(t, eta)}
    out["period_error"] = out["period"] / out["theory_period"] - 1.0
    if (Path(directory) / "frames.h5").is_file():
        x0 = body.origin_array(2)[0] if body.origin is not None else 0.0
        tc, X = centroid_record(directory, x0, x0 + L + l0)
        cm = measure_period(tc, X)
        out["centroid_period"] = cm["period"]
        out["centroid_period_error"] = cm["period"] / out["theory_period"] - 1.0
        out["centroid_decay_rate"] = cm["decay_rate"]
    return out


def score(directory: Path, case: CaseConfig) -> tuple[list[dict], dict[str, float]]:
    m = forced_metrics(directory, case)
    where = f"L = {m['interior_length']:.3f} m, l0 = {case.particles.spacing:g} m"
    rows = [
        {"quantity": "eta RMS error vs Faltinsen 2000 [m]", "value": m["rms_error"],
         "tolerance": ETA_RMS_TOLERANCE, "passed": m["rms_error"] <= ETA_RMS_TOLERANCE,
         "note": f"0.1..{m['record_end']:.2f} s; measured RMS {m['rms_exp']:.4f} m; {where}"},
        {"quantity": "forced-harmonic amplitude rel. error", "value": m["amp_error"],
         "tolerance": FORCED_AMPLITUDE_TOLERANCE,
         "passed": abs(m["amp_error"]) <= FORCED_AMPLITUDE_TOLERANCE,
         "note": f"MPS {m['amp_mps']:.4f} m, experiment {m['amp_exp']:.4f} m"},
        {"quantity": "forced-harmonic phase error [rad]", "value": m["phase_error"],
         "tolerance": FORCED_PHASE_TOLERANCE,
         "passed": abs(m["phase_error"]) <= FORCED_PHASE_TOLERANCE,
         "note": f"MPS {m['phase_mps']:.3f}, experiment {m['phase_exp']:.3f} rad"},
    ]
    values = {"eta RMS error [m]": m["rms_error"],
              "forced amplitude abs error": abs(m["amp_error"]),
              "forced phase abs error [rad]": abs(m["phase_error"])}
    if "free_eta" in read_instruments(directory) and "free_tank" in case.geometry.bodies:
        f = free_metrics(directory, case)
        note = (f"gauge fit {f['period']:.4f} s, theory {f['theory_period']:.4f} s "
                f"(L = {f['interior_length']:.3f} m)")
        if "centroid_period" in f:
            note += f"; centre of mass {f['centroid_period']:.4f} s"
        rows.append({"quantity": "free-oscillation period rel. error",
                     "value": f["period_error"], "tolerance": PERIOD_TOLERANCE,
                     "passed": abs(f["period_error"]) <= PERIOD_TOLERANCE, "note": note})
        values["free period abs error"] = abs(f["period_error"])
    return rows, values


def plot(runs: list[tuple[str, CaseConfig, Path]], figures_dir: Path) -> list[Path]:
    """eta(t) of every level against the experiment (and linear theory); the free-oscillation
    wall records with the multiples of the linear period marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures_dir = Path(figures_dir)
    figures_dir.mkdir(parents=True, exist_ok=True)
    written = []
    te, ye, _ = faltinsen_record()
    fig, ax = plt.subplots(figsize=(9, 3.8), dpi=110)
    ax.plot(te, ye, "ko", ms=3, mfc="none", label="experiment (Faltinsen et al. 2000, Fig. 7)")
    g = runs[0][1].physics.gravity_magnitude
    tl = np.linspace(0.0, END_TIME, 2001)
    ax.plot(tl, linear_elevation(tl, GAUGE_OFFSET, LENGTH, DEPTH, g), color="0.6", ls="--",
            lw=0.9, label="linear potential theory (L = 1.73 m)")
    for level, case, directory in runs:
        t, eta = forced_elevation(directory, case)
        ax.plot(t, eta, lw=1.1, label=f"mpsflow {level} (l0 = {case.particles.spacing:g} m)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\eta$ 0.05 m from the left wall [m]")
    ax.set_title("Sway sloshing, h = 0.6 m, A = 0.032 m, T = 1.3 s")
    ax.set_xlim(0.0, END_TIME)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    path = figures_dir / "sloshing_eta.png"
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    free = [(lv, c, d) for lv, c, d in runs if "free_eta" in read_instruments(d)]
    if free:
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6), dpi=110, sharex=True)
        for level, case, directory in free:
            t, eta = free_elevation(directory, case)
            l0 = case.particles.spacing
            L = interior_length(LENGTH, l0)
            line, = ax.plot(t, eta, lw=1.1, label=f"mpsflow {level} (l0 = {l0:g} m)")
            if (Path(directory) / "frames.h5").is_file():
                x0 = case.geometry.bodies["free_tank"].origin_array(2)[0]
                tc, X = centroid_record(directory, x0, x0 + L + l0)
                bx.plot(tc, 1e3 * X, lw=1.1, color=line.get_color(), label=f"mpsflow {level}")
            T1 = natural_period(L, lattice_depth(DEPTH, l0), case.physics.gravity_magnitude)
            for k in range(1, int(t[-1] / T1) + 1):
                for axis in (ax, bx):
                    axis.axvline(k * T1, color=line.get_color(), ls=":", lw=0.8)
        ax.plot([], [], "k:", lw=0.8, label=r"$k\,T_1$, linear theory")
        ax.set_ylabel(r"$\eta$ at the left wall [m]")
        ax.set_title(r"Free oscillation from $\eta = a\cos(\pi x/L)$, a = 0.03 m, h = 0.6 m")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        bx.set_xlabel("t [s]")
        bx.set_ylabel("centre of mass x - mean [mm]")
        bx.grid(alpha=0.3)
        bx.legend(fontsize=7)
        path = figures_dir / "sloshing_free.png"
        fig.savefig(path, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    return written


CHECK = ValidationCheck(name="sloshing", overrides=check_overrides, score=score, plot=plot)



# The runs of docs/sloshing.md (python -m mpsflow.studies.docs --only sloshing): the
# validation's runs at these levels, exactly as `mpsflow validate` makes them.
DOC_LEVELS = {"coarse": 1, "medium": 2}


# The free oscillation that chose the cases' scheme (docs/sloshing.md, "Why the consistent
# preset"): sloshing-free at the coarse level for 1.8 s under each of these schemes, each a
# preset (which replaces the case's scheme table, as --preset does) and the keys set on it.
_DAM_BREAK_SCHEME = {"scheme.relaxation": 1.0, "scheme.compressibility": 0.0,
                     "scheme.clamp_negative_pressure": True, "scheme.collision": True}
SCHEME_CHOICES = {
    "dam-break": ("standard", {**_DAM_BREAK_SCHEME, "scheme.gradient": "minimum-pressure"}),
    "dam-break-gc": ("standard", {**_DAM_BREAK_SCHEME, "scheme.gradient": "corrected"}),
    "consistent": ("consistent", {}),
    "consistent-wet": ("consistent", {"scheme.wall_pressure": "extrapolated-wet"}),
}
SCHEME_LABELS = {
    "dam-break": "dam-break scheme (`minimum-pressure` gradient)",
    "dam-break-gc": "dam-break scheme with the `corrected` (GC) gradient (until 2026-12-24)",
    "consistent": "`consistent` preset (the cases' scheme on 2026-12-24)",
    "consistent-wet": "`consistent` preset with `wall_pressure = \"extrapolated-wet\"` (chosen)",
}
CHOICE_RUN_TIME = 1.8


def doc_runs(out: Path) -> list:
    """The planned runs of docs/sloshing.md: one per level under ``out/<level>``, and the free
    oscillation per scheme choice under ``out/scheme-<name>``."""
    from ..config import load_case
    from .sweep import SweepCase

    runs = [SweepCase(name=level, point={"level": level},
                      case=load_case("sloshing", {"output.vtu": False, "output.figures": False,
                                                  **check_overrides(factor)}),
                      directory=Path(out) / level)
            for level, factor in DOC_LEVELS.items()]
    for name, (preset, keys) in SCHEME_CHOICES.items():
        case = load_case("sloshing-free", {"output.vtu": False, "output.figures": False,
                                           "time.end_time": CHOICE_RUN_TIME,
                                           "output.interval": 0.01, **keys}, preset=preset)
        runs.append(SweepCase(name=f"scheme-{name}", point={"scheme": name},
                              case=case, directory=Path(out) / f"scheme-{name}"))
    return runs


def scheme_choice_row(directory: Path) -> dict[str, float]:
    """X(0), the first maximum of the centre of mass (t < 1.2 s) and the next minimum
    (t > 1.2 s) of a free-oscillation run, and the share of |X(0)| that minimum keeps."""
    t, X = centroid_record(directory)
    early, late = t < 1.2, t > 1.2
    i = int(np.argmax(np.where(early, X, -np.inf)))
    j = int(np.argmin(np.where(late, X, np.inf)))
    return {"X0": float(X[0]), "max": float(X[i]), "t_max": float(t[i]), "min": float(X[j]),
            "t_min": float(t[j]), "kept": float(abs(X[j]) / abs(X[0]))}


def doc_tables(out: Path, planned: list | None = None) -> dict[str, str]:
    """docs/sloshing.md's measured tables from the finished runs of :func:`doc_runs`: the runs
    (``sloshing-runs``) and the scores per level (``sloshing-scores``); ``planned``: other
    runs than :func:`doc_runs`' (tests)."""
    from .tables import md_table, read_summary

    planned = planned or doc_runs(out)
    runs = [(r.name, r.case, r.directory) for r in planned if "level" in r.point]
    levels = [name for name, _, _ in runs]
    forced = {name: forced_metrics(d, c) for name, c, d in runs}
    free = {name: free_metrics(d, c) for name, c, d in runs}
    run_rows = []
    for name, case, directory in runs:
        summary = read_summary(directory)
        run_rows.append([name, f"{case.particles.spacing:g}",
                         f"{forced[name]['interior_length']:.2f}", f"{case.time.dt:g}",
                         f"{summary.get('n_fluid', 0):,}", f"{summary.get('steps', 0):,}",
                         f"{summary.get('wall_time_s', float('nan')):.0f}"])
    runs_table = md_table(["level", "l0 [m]", "interior length L [m]", "dt [s]",
                           "fluid particles (both tanks)", "steps", "wall time [s]"], run_rows)

    # the verdicts are the check's own (score), so the page judges as `validate` does
    passed = {name: {r["quantity"]: r["passed"] for r in score(d, c)[0]} for name, c, d in runs}

    def verdict(quantity):
        return ", ".join("pass" if passed[k][quantity] else "**FAIL**" for k in levels)

    f, g = forced, free
    rows = [
        ["eta RMS error [m]", *[f"{f[k]['rms_error']:.4f}" for k in levels],
         f"{ETA_RMS_TOLERANCE:g}", verdict("eta RMS error vs Faltinsen 2000 [m]")],
        ["forced-harmonic amplitude rel. error",
         *[f"{f[k]['amp_error']:+.3f} ({f[k]['amp_mps']:.4f} vs {f[k]['amp_exp']:.4f} m)"
           for k in levels], f"{FORCED_AMPLITUDE_TOLERANCE:g}",
         verdict("forced-harmonic amplitude rel. error")],
        ["forced-harmonic phase error [rad]",
         *[f"{f[k]['phase_error']:+.3f} ({f[k]['phase_mps']:.3f} vs {f[k]['phase_exp']:.3f})"
           for k in levels], f"{FORCED_PHASE_TOLERANCE:g}",
         verdict("forced-harmonic phase error [rad]")],
        ["free-oscillation period rel. error (gauge fit, 10 s)",
         *[f"{g[k]['period_error']:+.4f} ({g[k]['period']:.4f} vs {g[k]['theory_period']:.4f} s)"
           for k in levels], f"{PERIOD_TOLERANCE:g}",
         verdict("free-oscillation period rel. error")],
        ["free period, centre of mass (reported)",
         *[f"{g[k]['centroid_period_error']:+.4f} ({g[k]['centroid_period']:.4f} s)"
           for k in levels], "–", "–"],
        ["free-mode decay rate of the centre of mass [1/s] (reported)",
         *[f"{g[k]['centroid_decay_rate']:.3f}" for k in levels], "–", "–"],
        ["free (ω₁) harmonic of the forced record (reported)",
         *[f"{f[k]['free_amp_mps']:.4f} vs {f[k]['free_amp_exp']:.4f} m" for k in levels],
         "–", "–"],
        ["largest crest / deepest trough (reported)",
         *[f"{f[k]['max_mps']:.3f} / {f[k]['min_mps']:.3f} m" for k in levels], "–",
         f"measured {f[levels[0]]['max_exp']:.3f} / {f[levels[0]]['min_exp']:.3f} m"],
    ]
    scores = md_table(["quantity", *levels, "tolerance", f"result ({', '.join(levels)})"],
                      rows)
    choice_rows = []
    for r in planned:
        if "scheme" not in r.point:
            continue
        c = scheme_choice_row(r.directory)
        choice_rows.append([SCHEME_LABELS.get(r.point["scheme"], f"`{r.point['scheme']}`"),
                            f"{1e3 * c['X0']:+.2f} mm",
                            f"{1e3 * c['max']:+.2f} mm at {c['t_max']:.2f} s",
                            f"{1e3 * c['min']:+.2f} mm at {c['t_min']:.2f} s",
                            f"{100 * c['kept']:.0f} %"])
    choice = md_table(["scheme", "X(0)", "first maximum", "next minimum",
                       "amplitude kept after one period"], choice_rows)
    return {"sloshing-runs": runs_table.strip("\n"), "sloshing-scores": scores.strip("\n"),
            "sloshing-scheme-choice": choice.strip("\n")}


def main(argv: list[str] | None = None) -> int:
    """``python -m mpsflow.studies.sloshing --resolution coarse --out DIR``: the validation run
    of this check alone at the levels up to ``--resolution`` (``--score-only``: score and plot
    runs already in DIR/<level>), printing the rows and the fitted quantities."""
    import argparse
    import json

    from ..config import load_case
    from ..simulation import Simulation

    levels = {"coarse": 1, "medium": 2, "fine": 4}
    parser = argparse.ArgumentParser(prog="python -m mpsflow.studies.sloshing")
    parser.add_argument("--resolution", choices=list(levels), default="coarse")
    parser.add_argument("--only", action="store_true", help="run that level alone")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--score-only", action="store_true")
    args = parser.parse_args(argv)
    names = list(levels)[: list(levels).index(args.resolution) + 1]
    if args.only:
        names = [args.resolution]
    runs = []
    for level in names:
        case = load_case("sloshing", {"output.vtu": False, "output.figures": False,
                                      **check_overrides(levels[level])})
        directory = args.out / level
        if not args.score_only:
            Simulation(case, output_dir=directory, force=True).run()
        rows, _ = score(directory, case)
        for row in rows:
            print(f"{level}: {row['quantity']} = {row['value']:.4f} (tolerance "
                  f"{row['tolerance']}) {'pass' if row['passed'] else 'FAIL'}; {row['note']}")
        detail = {"forced": forced_metrics(directory, case), "free": free_metrics(directory, case)}
        print(json.dumps(detail, indent=1))
        runs.append((level, case, directory))
    for path in plot(runs, args.out / "figures"):
        print("wrote", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
