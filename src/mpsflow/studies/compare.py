"""Remedies for near-surface negative pressure, compared on the same cases.

    mpsflow compare --presets standard,textbook,tanaka-masunaga,khayyer-gotoh,truncation-aware,consistent

For every preset, at the same resolution and on the same machine:

* hydrostatic tank (0.5 m of water, l0 = 0.025 m, 1.0 s): over the settled window t >= 0.5 s,
  the L2 error (mps-notes 2.4) of the time-averaged pressure against rho g (H_eff - y), the
  mean of the instantaneous L2 errors, and the standard deviation of a bottom probe, all
  normalised; H_eff is the initial top row; and the mean fluid speed at 1.0 s (a tank at rest
  must stay at rest);
* elliptical drop (Monaghan 1994; the built-in case at l0 = R/20, to t = 0.0076 s): the larger
  of the two semi-axis errors and the area error against the ODE, from the second moments of
  the first and last frames (:mod:`mpsflow.studies.analytic`);
* the paper's Table-3 grid (dL = 0.012/0.010/0.008, re = 2.1/3.1/4.1 dL, dt = 0.0005 s,
  0.01 s): the share of fluid particles with raw P < 0 at the end (the study's metric);
* dam break (the paper's case, 0.3 s): the largest |Z - Z_MM| over every Martin & Moyce set at
  T = 1.0, 1.5, 2.0, 2.5, the pressure noise at a probe on the back wall, and the relative L2
  error of the fluid's raw pressure at t = 0.01 s (ten steps after the release, before the
  column moves) against the analytic potential-flow pressure of a released column
  (:mod:`mpsflow.studies.released_column`);
* cost: seconds per step and PPE iterations per step of the dam break.

Probe value: the kernel-weighted mean sum_j w_ij P_j / sum_j w_ij of the fluid particles
within 2.1 l0 of the probe point (w = re/r - 1), from frames written every 0.01 s
(hydrostatic) or 0.002 s (dam break).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np

from ..config import apply_overrides, load_case_data, validate_case
from ..experiments import front_errors
from ..particles import FLUID
from .negative_pressure import RADII, SPACINGS
from .tables import md_table as _md_table
from .sweep import SweepCase, run_sweep

DEFAULT_PRESETS = ["standard", "textbook", "tanaka-masunaga", "khayyer-gotoh",
                   "truncation-aware", "consistent"]
HYDRO_END, HYDRO_SETTLED = 1.0, 0.5
DAM_END = 0.3
DROP_END = 0.0076
RELEASE_TIME = 0.01  # the dam break's frame scored against the released column's pressure


def _case(builtin: str, preset: str, overrides: dict):
    data, _ = load_case_data(builtin)
    data["scheme"] = {"preset": preset}  # the preset alone decides the scheme
    data.pop("radii", None)
    apply_overrides(data, overrides)
    return validate_case(data, source=f"{builtin} ({preset})")


def plan_compare(presets: list[str], out: Path) -> dict[str, dict[str, list[SweepCase]]]:
    out = Path(out)
    plan = {}
    quiet = {"output.vtu": False, "output.figures": False}
    for preset in presets:
        root = out / preset
        hydro = _case("hydrostatic", preset, {**quiet, "time.end_time": HYDRO_END,
                                              "output.interval": 0.01})
        dam = _case("dam-break", preset, {**quiet, "time.end_time": DAM_END,
                                          "output.interval": 0.002,
                                          "output.figure_times": [0.02]})
        drop = _case("elliptical-drop", preset, {**quiet, "time.end_time": DROP_END,
                                                 "output.interval": DROP_END,
                                                 "output.figure_times": [DROP_END]})
        grid = []
        for dl in SPACINGS:
            for re in RADII:
                c = _case("dam-break", preset, {
                    **quiet, "time.end_time": 0.01, "time.dt": 0.0005, "output.interval": 0.01,
                    "output.figure_times": [0.01], "particles.spacing": dl,
                    "radii.number_density": re, "radii.gradient": re, "radii.laplacian": re})
                name = f"grid_dL={dl}_re={re}"
                grid.append(SweepCase(name=f"{preset}/{name}", point={"dL": dl, "re": re},
                                      case=c, directory=root / name))
        plan[preset] = {
            "hydrostatic": [SweepCase(f"{preset}/hydrostatic", {}, hydro, root / "hydrostatic")],
            "dam-break": [SweepCase(f"{preset}/dam-break", {}, dam, root / "dam-break")],
            "drop": [SweepCase(f"{preset}/elliptical-drop", {}, drop, root / "elliptical-drop")],
            "grid": grid,
        }
    return plan


def probe(pos: np.ndarray, pressure: np.ndarray, point, radius: float) -> float:
    r = np.linalg.norm(pos - np.asarray(point), axis=1)
    w = np.where((r > 0) & (r < radius), radius / np.maximum(r, 1e-300) - 1.0, 0.0)
    return float((w * pressure).sum() / w.sum()) if w.sum() > 0 else float("nan")


def hydrostatic_metrics(directory: Path) -> dict:
    from ..config import load_case

    case = load_case(directory / "case.toml")
    rho, g, l0 = case.physics.density, case.physics.gravity_magnitude, case.particles.spacing
    with h5py.File(directory / "frames.h5", "r") as f:
        t = f["time"][:]
        fluid = f["kind"][:] == FLUID
        pos = f["position"][:][:, fluid]
        pres = f["pressure_raw"][:][:, fluid]
        speed_end = float(np.linalg.norm(f["velocity"][-1][fluid], axis=1).mean())
    h_eff = pos[0, :, 1].max()
    window = t >= HYDRO_SETTLED - 1e-9
    exact = rho * g * (h_eff - pos[window, :, 1])
    snapshot = np.sqrt(((pres[window] - exact) ** 2).sum(axis=1) / (exact ** 2).sum(axis=1))
    mean_p = pres[window].mean(axis=0)
    mean_exact = exact.mean(axis=0)
    l2_mean = float(np.sqrt(((mean_p - mean_exact) ** 2).sum() / (mean_exact ** 2).sum()))
    width = case.column_width  # the water fills the tank's width
    point = (0.5 * (width + l0), l0)
    series = np.array([probe(pos[k], pres[k], point, 2.1 * l0) for k in np.flatnonzero(window)])
    scale = rho * g * h_eff
    return {"hydro_l2_time_mean": l2_mean, "hydro_l2_snapshots": float(snapshot.mean()),
            "hydro_probe_std": float(np.std(series) / scale),
            "hydro_probe_mean_error": float((series.mean() - rho * g * (h_eff - l0)) / scale),
            "tank_speed_end": speed_end}


def drop_metrics(directory: Path) -> dict:
    """Semi-axis and area errors of the drop at its last frame, against the ODE."""
    from ..config import load_case
    from .analytic import area_ratio, ellipse_axes, second_moments, solve_drop

    case = load_case(directory / "case.toml")
    body = case.geometry.bodies["drop"]
    R, A0 = float(body.radius), float(np.asarray(body.velocity_gradient, float)[1, 1])
    with h5py.File(directory / "frames.h5", "r") as f:
        t = f["time"][:]
        fluid = f["kind"][:] == FLUID
        first, last = f["position"][0][fluid], f["position"][-1][fluid]
    if t[0] > 0.0 or t[-1] < DROP_END - 1e-9:
        raise ValueError(f"{directory}: frames do not span t = 0 to {DROP_END} s")
    C0 = second_moments(first)
    a, b = ellipse_axes(last, C0, R)
    exact = solve_drop([t[-1]], A0, R)
    err_a, err_b = a / exact["a"][0] - 1.0, b / exact["b"][0] - 1.0
    return {"drop_axis_error": float(max(abs(err_a), abs(err_b))),
            "drop_a_error": float(err_a), "drop_b_error": float(err_b),
            "drop_area_error": float(area_ratio(last, C0) - 1.0)}


def dam_break_metrics(directory: Path) -> dict:
    from ..config import load_case
    from ..plotting import front_history  # matplotlib: only when a dam break is scored

    case = load_case(directory / "case.toml")
    g, rho = case.physics.gravity_magnitude, case.physics.density
    errors = list(front_errors(*front_history(directory, case)).values())
    l0 = case.particles.spacing
    with h5py.File(directory / "frames.h5", "r") as f:
        t = f["time"][:]
        fluid = f["kind"][:] == FLUID
        pos = f["position"][:][:, fluid]
        pres = f["pressure_raw"][:][:, fluid]
    from .released_column import release_error

    at = int(np.argmin(np.abs(t - RELEASE_TIME)))
    release = release_error(pos[at], pres[at], l0, rho, g)[0]
    keep = t >= 0.05
    series = np.array([probe(pos[k], pres[k], (l0, 2 * l0), 2.1 * l0)
                       for k in np.flatnonzero(keep)])
    series = np.nan_to_num(series)
    smooth = np.convolve(series, np.ones(11) / 11, mode="same")
    scale = rho * g * case.column_height
    summary = json.loads((directory / "summary.json").read_text())
    return {"front_max_abs_dZ": max(errors), "release_pressure_l2": release,
            "dam_probe_noise": float(np.std((series - smooth)[5:-5]) / scale),
            "seconds_per_step": summary["seconds_per_step"],
            "ppe_iterations": summary["ppe_iterations_mean"]}


def grid_metrics(directories: list[Path]) -> dict:
    from ..output import read_diagnostics

    shares = [float(read_diagnostics(d)["neg_frac"][-1]) for d in directories]
    return {"grid_neg_share_mean": float(np.mean(shares)),
            "grid_neg_share_max": float(np.max(shares)), "grid_shares": shares}


def run_compare(out: Path, presets: list[str] | None = None, workers: int = 2,
                scheduler: str | None = None, progress=None) -> dict:
    out = Path(out)
    presets = presets or DEFAULT_PRESETS
    plan = plan_compare(presets, out)
    every = [c for groups in plan.values() for cases in groups.values() for c in cases]
    results = run_sweep(every, out, workers=workers, scheduler=scheduler, progress=progress)
    status = {str(c.directory): r for c, r in zip(every, results)}
    table = {}
    for preset, groups in plan.items():
        row: dict = {"preset": preset}
        hydro = groups["hydrostatic"][0]
        r = status[str(hydro.directory)]
        row.update(hydrostatic_metrics(hydro.directory) if r.status != "failed"
                   else {"hydro_failed": r.message})
        dam = groups["dam-break"][0]
        r = status[str(dam.directory)]
        row.update(dam_break_metrics(dam.directory) if r.status != "failed"
                   else {"dam_failed": r.message})
        drop = groups["drop"][0]
        r = status[str(drop.directory)]
        row.update(drop_metrics(drop.directory) if r.status != "failed"
                   else {"drop_failed": r.message})
        grid_ok = [c.directory for c in groups["grid"] if status[str(c.directory)].status != "failed"]
        if len(grid_ok) == len(groups["grid"]):
            row.update(grid_metrics(grid_ok))
        else:
            row["grid_failed"] = f"{len(groups['grid']) - len(grid_ok)} grid cases failed"
        table[preset] = row
    if "standard" in table and "grid_neg_share_mean" in table["standard"]:
        base = table["standard"]["grid_neg_share_mean"]
        for row in table.values():
            if "grid_neg_share_mean" in row:
                share = row["grid_neg_share_mean"]
                # None: not a single negative-pressure particle in the whole grid.
                row["grid_reduction_vs_standard"] = base / share if share > 0 else None
    (out / "compare.json").write_text(json.dumps(table, indent=2) + "\n")
    write_compare_tables(out, table)
    plot_compare(out, plan, status)
    from .remedies_report import write_remedies_report
    write_remedies_report(out, table)
    return table


COLUMNS = [("preset", "preset", "{}"),
           ("hydro_l2_time_mean", "hydro L2 (time mean) [%]", "{:.1f}", 100),
           ("hydro_l2_snapshots", "hydro L2 (snapshots) [%]", "{:.1f}", 100),
           ("hydro_probe_std", "hydro probe std / rho g H [%]", "{:.2f}", 100),
           ("tank_speed_end", "tank speed at 1 s [mm/s]", "{:.1f}", 1000),
           ("drop_axis_error", "drop semi-axis error [%]", "{:.1f}", 100),
           ("drop_area_error", "drop area error [%]", "{:+.1f}", 100),
           ("grid_neg_share_mean", "Table-3 grid P<0 mean [%]", "{:.2f}", 100),
           ("grid_neg_share_max", "grid P<0 max [%]", "{:.1f}", 100),
           ("grid_reduction_vs_standard", "reduction vs standard", "{:.1f}x"),
           ("front_max_abs_dZ", "dam-break max abs dZ", "{:.3f}"),
           ("release_pressure_l2", "release pressure L2 at 10 ms [%]", "{:.1f}", 100),
           ("dam_probe_noise", "dam-break probe noise / rho g H [%]", "{:.2f}", 100),
           ("seconds_per_step", "ms/step", "{:.2f}", 1000),
           ("ppe_iterations", "PPE iterations/step", "{:.1f}")]


def _cell(row: dict, spec) -> str:
    key, fmt = spec[0], spec[2]
    scale = spec[3] if len(spec) > 3 else 1
    if key in row:
        value = row[key]
        if value is None:
            return "no P<0 left"
        return fmt.format(value * scale) if not isinstance(value, str) else value
    failed = [k for k in ("hydro_failed", "dam_failed", "grid_failed", "drop_failed")
              if k in row]
    group = {"hydro": "hydro", "tank": "hydro", "grid": "grid", "front": "dam", "dam": "dam",
             "seconds": "dam", "ppe": "dam", "drop": "drop",
             "release": "dam"}.get(key.split("_")[0], "")
    return "failed" if any(f.startswith(group) for f in failed) else "–"


def write_compare_tables(out: Path, table: dict) -> None:
    header = [c[1] for c in COLUMNS]
    rows = [[_cell(row, c) for c in COLUMNS] for row in table.values()]
    with open(out / "compare.csv", "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(header)
        w.writerows(rows)
    (out / "compare.md").write_text(_md_table(header, rows))


def plot_compare(out: Path, plan: dict, status: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plotting import draw_pressure

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    presets = list(plan)
    fig, axes = plt.subplots(1, len(presets), figsize=(3.2 * len(presets), 4.6), dpi=110,
                             squeeze=False)
    for ax, preset in zip(axes[0], presets):
        c = plan[preset]["dam-break"][0]
        path = c.directory / "frames.h5"
        if not path.is_file():
            ax.set_title(f"{preset}: no frames")
            continue
        with h5py.File(path, "r") as f:
            t = f["time"][:]
            k = int(np.argmin(np.abs(t - 0.02)))
            kind, pos, pres = f["kind"][:], f["position"][k], f["pressure_raw"][k]
        box = (pos[:, 0] < 0.32) & (pos[:, 1] < 0.56)
        sc = draw_pressure(ax, pos[box], kind[box], pres[box], c.case.particles.spacing,
                           vmax=5000.0, title=f"{preset}\nt = {t[k]:.2f} s")
    fig.colorbar(sc, ax=list(axes[0]), label="raw PPE pressure [Pa] (black: P < 0)",
                 shrink=0.8)
    fig.savefig(figs / "dam_break_pressure_t0.02.png", bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    for preset in presets:
        c = plan[preset]["hydrostatic"][0]
        if status[str(c.directory)].status == "failed":
            continue
        with h5py.File(c.directory / "frames.h5", "r") as f:
            t = f["time"][:]
            fluid = f["kind"][:] == FLUID
            window = t >= HYDRO_SETTLED - 1e-9
            pos = f["position"][:][window][:, fluid]
            pres = f["pressure_raw"][:][window][:, fluid]
        ax.plot(pres.mean(axis=0), pos.mean(axis=0)[:, 1], ".", ms=3, label=preset)
    h = 0.5
    ax.plot([0, 1000 * 9.8 * h], [h, 0], "k-", lw=1, label=r"$\rho g (H - y)$")
    ax.set_xlabel("time-averaged raw pressure, t >= 0.5 s [Pa]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(figs / "hydrostatic_pressure_vs_depth.png", bbox_inches="tight")
    plt.close(fig)
