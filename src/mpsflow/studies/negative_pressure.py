"""The target paper's negative-pressure study (its section 5, Figure 5, Tables 2 and 3).

Cases: the paper's dam break with its standard MPS as written (eq. 6 gradient, eq. 9 with
gamma = 1 and kappa = 0, no clamping, no collision), 0.01 s simulated.

* Delta-t sweep (Table 2): dL = 0.008, re = 2.1 dL, dt = 0.01, 0.005, 0.001, 0.0005 s.
* re x dL grid (Table 3): dt = 0.0005 s, dL = 0.012, 0.010, 0.008, re = 2.1, 3.1, 4.1 dL, run
  twice: all three radii equal (``re-all``) and the Laplacian (PPE) radius alone (``re-ppe``).

Metric (mps-notes 4.3): the share of fluid particles whose raw PPE pressure (before any
clamping) is below zero, at the end time; also among inner (non-surface) fluid particles, and
the average over every step of the run. The per-particle diagnosis reads the final frame:
n*/n0, the source term b = rho gamma (n* - n0)/(dt^2 n0) and the depth below the free surface
(distance to the nearest surface fluid particle, in units of l0).
"""

from __future__ import annotations

import csv
import re
import json
from pathlib import Path

import h5py
import numpy as np

from ..config import load_case
from ..output import read_diagnostics
from ..particles import FLUID
from .sweep import plan_sweep, run_sweep, write_table

END_TIME = 0.01
DT_VALUES = [0.01, 0.005, 0.001, 0.0005]
SPACINGS = [0.012, 0.010, 0.008]
RADII = [2.1, 3.1, 4.1]

# The target paper's Table 3: percentage of negative-pressure particles at dt = 0.0005 s.
PAPER_TABLE3 = {
    (0.012, 2.1): 14.6, (0.012, 3.1): 37.8, (0.012, 4.1): 36.2,
    (0.010, 2.1): 12.2, (0.010, 3.1): 35.5, (0.010, 4.1): 43.2,
    (0.008, 2.1): 20.2, (0.008, 3.1): 27.6, (0.008, 4.1): 57.4,
}

PAPER_SCHEME = {
    "scheme.preset": "standard", "scheme.source_term": "standard", "scheme.relaxation": 1.0,
    "scheme.compressibility": 0.0, "scheme.gradient": "standard",
    "scheme.clamp_negative_pressure": False, "scheme.collision": False,
    "scheme.surface_threshold": 0.97,
    "time.end_time": END_TIME, "output.interval": END_TIME, "output.figure_times": [END_TIME],
}


def plan_study(out: Path, spacings=SPACINGS, radii=RADII, dts=DT_VALUES, dt_spacing=0.008):
    out = Path(out)
    groups = {
        "dt": plan_sweep("dam-break", {"time.dt": list(dts)}, out / "dt",
                         {**PAPER_SCHEME, "particles.spacing": dt_spacing,
                          "radii.number_density": 2.1, "radii.gradient": 2.1,
                          "radii.laplacian": 2.1}),
        "re-all": plan_sweep("dam-break", {"particles.spacing": list(spacings),
                                           "re": list(radii)}, out / "re-all",
                             {**PAPER_SCHEME, "time.dt": 0.0005}),
        "re-ppe": plan_sweep("dam-break", {"particles.spacing": list(spacings),
                                           "radii.laplacian": list(radii)}, out / "re-ppe",
                             {**PAPER_SCHEME, "time.dt": 0.0005, "radii.number_density": 2.1,
                              "radii.gradient": 2.1}),
    }
    return groups


def particle_diagnosis(case_dir: Path) -> dict[str, np.ndarray]:
    """Per fluid particle at the final frame: raw P, n*/n0, source b, surface flag, depth."""
    from scipy.spatial import cKDTree

    case = load_case(case_dir / "case.toml")
    d = case.derived()
    with h5py.File(case_dir / "frames.h5", "r") as f:
        kind = f["kind"][:]
        fluid = kind == FLUID
        pos = f["position"][-1][fluid]
        p_raw = f["pressure_raw"][-1][fluid]
        n = f["number_density"][-1][fluid]
        surface = f["surface"][-1][fluid]
    ratio = n / d.n0_number_density
    source = (case.physics.density * case.scheme.relaxation
              / (case.time.dt ** 2) * (ratio - 1.0))
    if surface.any():
        dist, _ = cKDTree(pos[surface == 1]).query(pos)
        depth = np.rint(dist / case.particles.spacing).astype(int)
    else:
        depth = np.full(pos.shape[0], -1)
    return {"pressure_raw": p_raw, "n_ratio": ratio, "source": source, "surface": surface,
            "depth": depth, "position": pos}


def case_metrics(case_dir: Path) -> dict:
    diag = read_diagnostics(case_dir)
    steps = diag["step"] > 0
    return {"neg_frac": float(diag["neg_frac"][-1]),
            "neg_frac_inner": float(diag["neg_frac_inner"][-1]),
            "neg_frac_time_mean": float(diag["neg_frac"][steps].mean()),
            "p_min": float(diag["p_min"][-1]), "steps": int(diag["step"][-1])}


def _md_table(header: list[str], rows: list[list]) -> str:
    def cell(value) -> str:  # a bare | in a cell (|H - H_lin|) would split it in two
        return re.sub(r"(?<!\\)\|", r"\\|", str(value))

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    with open(path, "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(header)
        w.writerows(rows)


def grid_tables(out: Path, group: str, cases, radius_key: str) -> tuple[list, dict]:
    """Rows of the re x dL table: ours (end, inner, time mean) next to the paper's value."""
    rows, values = [], {}
    for c in cases:
        dl = c.point["particles.spacing"]
        re = c.point[radius_key]
        m = case_metrics(c.directory)
        values[(dl, re)] = m
        rows.append([dl, re, f"{100 * m['neg_frac']:.1f}", f"{100 * m['neg_frac_inner']:.1f}",
                     f"{100 * m['neg_frac_time_mean']:.1f}",
                     PAPER_TABLE3.get((round(dl, 6), re), "")])
    header = ["dL [m]", "re [dL]", "ours: P<0 at end [%]", "ours: inner P<0 at end [%]",
              "ours: time mean [%]", "paper Table 3 [%]"]
    _write_csv(out / f"table3_{group}.csv", header, rows)
    (out / f"table3_{group}.md").write_text(_md_table(header, rows))
    return rows, values


def grid_matrix_md(values: dict, spacings, radii, key="neg_frac") -> str:
    header = ["dL \\ re"] + [f"{r} dL (ours / paper)" for r in radii]
    rows = []
    for dl in spacings:
        row = [dl]
        for r in radii:
            m = values.get((dl, r))
            ours = f"{100 * m[key]:.1f}" if m else "–"
            paper = PAPER_TABLE3.get((round(dl, 6), r), "–")
            row.append(f"{ours} / {paper}")
        rows.append(row)
    return _md_table(header, rows)


def diagnosis_table(out: Path, cases, radius_key: str) -> list[list]:
    header = ["dL [m]", "re [dL]", "negative particles", "of them n*<n0", "of them b<0",
              "median n*/n0 of negatives", "median b of negatives [Pa/m^2]",
              "depth 1 [layers]", "depth 2", "depth >=3"]
    rows = []
    for c in cases:
        dg = particle_diagnosis(c.directory)
        neg = dg["pressure_raw"] < 0.0
        k = int(neg.sum())
        depth = dg["depth"][neg]
        rows.append([c.point["particles.spacing"], c.point[radius_key], k,
                     int((dg["n_ratio"][neg] < 1.0).sum()), int((dg["source"][neg] < 0).sum()),
                     f"{np.median(dg['n_ratio'][neg]):.4f}" if k else "–",
                     f"{np.median(dg['source'][neg]):.3g}" if k else "–",
                     int((depth == 1).sum()), int((depth == 2).sum()), int((depth >= 3).sum())])
    _write_csv(out / "diagnosis.csv", header, rows)
    (out / "diagnosis.md").write_text(_md_table(header, rows))
    return rows


def number_density_figure(re_cases):
    """Raw pressure against n*/n0 of the inner fluid, one panel per radius at the finest
    spacing of the re x dL grid; returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    # The mechanism: raw pressure against n*/n0, per radius, finest spacing. Constrained
    # layout and one shared y label keep the panels' tick labels from running into their
    # neighbours; each panel keeps its own pressure scale (they differ five-fold).
    finest = min(c.point["particles.spacing"] for c in re_cases)
    chosen = [c for c in re_cases if c.point["particles.spacing"] == finest]
    fig, axes = plt.subplots(1, len(chosen), figsize=(4.6 * len(chosen), 4), dpi=120,
                             squeeze=False, layout="constrained")
    for ax, c in zip(axes[0], chosen):
        dg = particle_diagnosis(c.directory)
        inner = dg["surface"] == 0
        sc = ax.scatter(dg["n_ratio"][inner], dg["pressure_raw"][inner],
                        c=np.minimum(dg["depth"][inner], 6), cmap="viridis", s=6, vmin=0, vmax=6)
        ax.axhline(0, color="k", lw=0.8)
        ax.axvline(1, color="k", lw=0.8, ls="--")
        # n*/n0 spans a few 1e-3 around 1: at most four round ticks (1 among them), or
        # their labels touch.
        ax.xaxis.set_major_locator(MaxNLocator(nbins=4, steps=[1, 2, 2.5, 5, 10]))
        ax.yaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
        ax.set_xlabel("n*/n0")
        ax.set_title(f"re = {c.point['re']} dL, dL = {finest} m", fontsize=10)
    fig.supylabel("raw PPE pressure [Pa]", fontsize=10)
    # Depths are capped at 6 layers for the colour: the bar's arrow says "6 and deeper".
    fig.colorbar(sc, ax=list(axes[0]), label="depth below the free surface [layers]",
                 extend="max")
    fig.suptitle("inner fluid particles at t = 0.01 s", fontsize=10)
    return fig


def plot_study(out: Path, groups) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plotting import colorbar_beside, draw_pressure

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    written = []
    # Figure 5 a-d: one pressure map per dt, zoomed on the column.
    for c in groups["dt"]:
        with h5py.File(c.directory / "frames.h5", "r") as f:
            kind = f["kind"][:]
            pos = f["position"][-1]
            pres = f["pressure_raw"][-1]
        box = (pos[:, 0] < 0.32) & (pos[:, 1] < 0.56)
        fig, ax = plt.subplots(figsize=(4.5, 6), dpi=120)
        sc = draw_pressure(ax, pos[box], kind[box], pres[box], c.case.particles.spacing,
                           title=f"dt = {c.case.time.dt} s, t = {END_TIME} s")
        colorbar_beside(fig, [ax], sc, "raw PPE pressure [Pa] (black: P < 0)")
        path = figs / f"fig5_dt_{c.case.time.dt}.png"
        fig.savefig(path, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    fig = number_density_figure(groups["re-all"])
    path = figs / "pressure_vs_number_density.png"
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    return written


def run_study(out: Path, workers: int = 2, scheduler: str | None = None, progress=None,
              **plan) -> dict:
    """Run (or resume) the whole study and write its tables, figures and report."""
    out = Path(out)
    groups = plan_study(out, **plan)
    every = [c for cases in groups.values() for c in cases]
    results = run_sweep(every, out, workers=workers, scheduler=scheduler, progress=progress)
    by_name = {(str(c.directory)): r for c, r in zip(every, results)}
    for name, cases in groups.items():
        write_table(out / name, [by_name[str(c.directory)] for c in cases], list(cases[0].point))
    failed = [r for r in results if r.status == "failed"]
    if failed:
        return {"failed": [(r.name, r.message) for r in failed]}
    dt_rows = []
    for c in groups["dt"]:
        m = case_metrics(c.directory)
        dt_rows.append([c.case.time.dt, m["steps"], f"{100 * m['neg_frac']:.2f}",
                        f"{100 * m['neg_frac_inner']:.2f}", f"{100 * m['neg_frac_time_mean']:.2f}"])
    dt_header = ["dt [s]", "steps", "P<0 at end [%]", "inner P<0 at end [%]", "time mean [%]"]
    _write_csv(out / "dt_sweep.csv", dt_header, dt_rows)
    (out / "dt_sweep.md").write_text(_md_table(dt_header, dt_rows))
    all_rows, all_values = grid_tables(out, "re-all", groups["re-all"], "re")
    ppe_rows, ppe_values = grid_tables(out, "re-ppe", groups["re-ppe"], "radii.laplacian")
    diag_rows = diagnosis_table(out, groups["re-all"], "re")
    figures = plot_study(out, groups)
    spacings = sorted({c.point["particles.spacing"] for c in groups["re-all"]}, reverse=True)
    radii = sorted({c.point["re"] for c in groups["re-all"]})
    dts = {c.case.time.dt: case_metrics(c.directory)["neg_frac"] for c in groups["dt"]}
    trends = {
        "dt_smallest_exceeds_largest": (dts[min(dts)] > dts[max(dts)]),
        "re_largest_exceeds_smallest_at_every_dL": all(
            all_values[(dl, max(radii))]["neg_frac"] > all_values[(dl, min(radii))]["neg_frac"]
            for dl in spacings),
    }
    result = {"dt": {str(k): v for k, v in dts.items()},
              "re_all": {f"{dl}_{r}": m for (dl, r), m in all_values.items()},
              "re_ppe": {f"{dl}_{r}": m for (dl, r), m in ppe_values.items()},
              "trends": trends, "figures": [str(p.relative_to(out)) for p in figures]}
    (out / "study.json").write_text(json.dumps(result, indent=2) + "\n")
    from .report import write_report
    write_report(out, dt_header, dt_rows, grid_matrix_md(all_values, spacings, radii),
                 grid_matrix_md(ppe_values, spacings, radii),
                 (out / "diagnosis.md").read_text(), trends, figures)
    return result
