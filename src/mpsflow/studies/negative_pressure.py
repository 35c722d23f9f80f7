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

import json
from pathlib import Path

import h5py
import numpy as np

from ..config import load_case
from ..errors import MPSFlowError
from ..output import read_diagnostics
from ..particles import FLUID
from .sweep import plan_sweep, run_sweep, write_table
from .tables import md_table as _md_table, write_csv as _write_csv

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


# Which radii follow re in a preset's Table-3 grid (a preset's ``study.radii``), as sweep keys.
RADIUS_MODE_KEYS = {"all": "re", "ppe": "radii.laplacian",
                    "ppe+gradient": "radii.gradient+radii.laplacian"}
# How the as-written study counts; a preset's ``study`` table may say otherwise (the paper
# preset says how the fit counted, see studies/paper_fit.py).
DEFAULT_COUNT = {"radii": "all", "population": "fluid", "statistic": "at-end",
                 "end_time": END_TIME}
FIGURE3_TIMES = [0.02, 0.4, 0.8]  # the paper's Figure 3 (Table 1 case)


def preset_count(preset: str) -> dict:
    """How the study counts under ``preset``: its radius mode, population, statistic and the
    end time of Table 3."""
    from ..config import PRESETS

    return {**DEFAULT_COUNT, **PRESETS[preset].get("study", {})}


def plan_preset_groups(out: Path, preset: str, spacings, radii, dts, dt_spacing) -> dict:
    """The Table-3 grid, the Figure-5 sweep and the Figure-3 dam break under ``preset``."""
    count = preset_count(preset)
    end = float(count["end_time"])
    timing = {"output.interval": END_TIME, "output.figures": False}
    return {
        "preset-dt": plan_sweep("dam-break", {"time.dt": list(dts)}, out / f"{preset}-dt",
                                {**timing, "particles.spacing": dt_spacing, "re": 2.1,
                                 "time.end_time": END_TIME, "output.figure_times": [END_TIME]},
                                preset=preset),
        "preset-re": plan_sweep("dam-break", {"particles.spacing": list(spacings),
                                              RADIUS_MODE_KEYS[count["radii"]]: list(radii)},
                                out / f"{preset}-re",
                                {**timing, "time.dt": 0.0005, "time.end_time": end,
                                 "output.figure_times": [end],
                                 **_re_overrides(count["radii"], 2.1)}, preset=preset),
        "preset-fig3": plan_sweep("dam-break", {"time.end_time": [max(FIGURE3_TIMES)]},
                                  out / f"{preset}-figure3",
                                  {"output.figure_times": FIGURE3_TIMES, "re": 2.1},
                                  preset=preset),
    }


def _re_overrides(mode: str, base: float) -> dict:
    """The radii that stay at ``base`` in a radius mode (the others follow the grid)."""
    keys = {"all": (), "ppe": ("radii.number_density", "radii.gradient"),
            "ppe+gradient": ("radii.number_density",)}[mode]
    return {k: base for k in keys}


def _re_of(point: dict) -> float:
    return next(v for k, v in point.items() if k != "particles.spacing")


def counted_share(case_dir: Path, count: dict, end_time: float) -> float:
    """The share of negative-pressure particles of one run under a count setting (the
    population: fluid, fluid and wall, or inner fluid; and the statistic: at the end, the mean
    over the run, or over its second half), from its diagnostics up to ``end_time``."""
    columns = {"fluid": "neg_frac", "fluid+wall": "neg_frac_with_walls",
               "inner": "neg_frac_inner"}
    if count["population"] not in columns:
        raise MPSFlowError(f"study.population = {count['population']!r}: the study counts "
                           f"one of {', '.join(columns)}")
    diag = read_diagnostics(case_dir)
    column = columns[count["population"]]
    steps = (diag["step"] > 0) & (diag["time"] <= end_time + 1e-9)
    values = diag[column][steps]
    if count["statistic"] == "at-end":
        return float(values[-1])
    if count["statistic"] == "time-mean":
        return float(values.mean())
    return float(values[len(values) // 2:].mean())


def plan_study(out: Path, spacings=SPACINGS, radii=RADII, dts=DT_VALUES, dt_spacing=0.008,
               preset: str | None = None):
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
    if preset is not None:
        groups.update(plan_preset_groups(out, preset, spacings, radii, dts, dt_spacing))
    return groups


def depth_in_layers(position: np.ndarray, top: np.ndarray, spacing: float) -> np.ndarray:
    """Depth below the free surface of each particle: the distance to the nearest particle of
    ``top`` (the surface fluid particles), in layers of l0; -1 everywhere without a surface."""
    from scipy.spatial import cKDTree

    if not top.any():
        return np.full(position.shape[0], -1)
    dist, _ = cKDTree(position[top]).query(position)
    return np.rint(dist / spacing).astype(int)


def standard_source(case, n_ratio: np.ndarray) -> np.ndarray:
    """b = rho gamma (n* - n0) / (dt^2 n0), the density part of eq. (9)'s source."""
    return case.physics.density * case.scheme.relaxation / case.time.dt ** 2 * (n_ratio - 1.0)


def particle_diagnosis(case_dir: Path) -> dict[str, np.ndarray]:
    """Per fluid particle at the final frame: raw P, n*/n0, source b, surface flag, depth."""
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
    source = standard_source(case, ratio)
    depth = depth_in_layers(pos, surface == 1, case.particles.spacing)
    return {"pressure_raw": p_raw, "n_ratio": ratio, "source": source, "surface": surface,
            "depth": depth, "position": pos}


def case_metrics(case_dir: Path) -> dict:
    diag = read_diagnostics(case_dir)
    steps = diag["step"] > 0
    return {"neg_frac": float(diag["neg_frac"][-1]),
            "neg_frac_inner": float(diag["neg_frac_inner"][-1]),
            "neg_frac_time_mean": float(diag["neg_frac"][steps].mean()),
            "p_min": float(diag["p_min"][-1]), "steps": int(diag["step"][-1])}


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
        # Zoom on the water: its initial box and the walls' first layers around it (at
        # 0.01 s it has not moved), whatever the axes of the case.
        lo, hi = c.case.fluid_extent()
        margin = 3 * c.case.particles.spacing
        box = np.all((pos >= np.asarray(lo) - margin) & (pos <= np.asarray(hi) + margin), axis=1)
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
              preset: str | None = None, **plan) -> dict:
    """Run (or resume) the whole study and write its tables, figures and report; ``preset``
    adds its Table-3 grid, Figure-5 sweep and Figure-3 run beside the as-written ones."""
    out = Path(out)
    groups = plan_study(out, preset=preset, **plan)
    every = [c for cases in groups.values() for c in cases]
    results = run_sweep(every, out, workers=workers, scheduler=scheduler, progress=progress)
    by_name = {(str(c.directory)): r for c, r in zip(every, results)}
    for name, cases in groups.items():
        write_table(cases[0].directory.parent, [by_name[str(c.directory)] for c in cases],
                    list(cases[0].point))
    figure3 = {str(c.directory) for c in groups.get("preset-fig3", [])}
    failed = [r for c, r in zip(every, results)
              if r.status == "failed" and str(c.directory) not in figure3]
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
    diagnosis_table(out, groups["re-all"], "re")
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
    startup = {"as written": start_up_diagnosis(
        {**{k: v for k, v in PAPER_SCHEME.items()
            if not k.startswith("output.") and k != "time.end_time"},
         "particles.spacing": 0.008, "time.dt": 0.0005, "re": 2.1}, 20, (1, 2, 19, 20))}
    result["start_up_series"] = startup["as written"]["series"]
    preset_section = None
    if preset is not None:
        fig3_result = next(r for c, r in zip(every, results) if str(c.directory) in figure3)
        preset_section = preset_results(out, groups, preset, all_values, dts, fig3_result)
        result["preset"] = preset_section["result"]
    (out / "study.json").write_text(json.dumps(result, indent=2) + "\n")
    from .report import write_report
    write_report(out, dt_header, dt_rows, grid_matrix_md(all_values, spacings, radii),
                 grid_matrix_md(ppe_values, spacings, radii),
                 (out / "diagnosis.md").read_text(), trends, figures, preset_section,
                 startup)
    return result


def table3_rms(values: dict) -> float:
    """rms difference [percentage points] of a Table-3 grid {(dL, re): share} to the paper."""
    diffs = [100 * values[k] - PAPER_TABLE3[k] for k in PAPER_TABLE3]
    return float(np.sqrt(np.mean(np.square(diffs))))


def preset_results(out: Path, groups, preset: str, as_written: dict, as_written_dt: dict,
                   fig3_result) -> dict:
    """Tables, trends, depth histogram and Figure-3 maps of the preset's groups."""
    count = preset_count(preset)
    end = float(count["end_time"])
    values = {(c.point["particles.spacing"], _re_of(c.point)):
              counted_share(c.directory, count, end) for c in groups["preset-re"]}
    dts = {c.case.time.dt: counted_share(c.directory, count, END_TIME)
           for c in groups["preset-dt"]}
    spacings = sorted({k[0] for k in values}, reverse=True)
    radii = sorted({k[1] for k in values})
    header = ["dL \\ re"] + [f"{r} dL (paper / as written / {preset})" for r in radii]
    rows = [[dl] + [f"{PAPER_TABLE3.get((round(dl, 6), r), '–')} / "
                    f"{100 * as_written[(dl, r)]['neg_frac']:.1f} / {100 * values[(dl, r)]:.1f}"
                    for r in radii] for dl in spacings]
    table = _md_table(header, rows)
    (out / f"table3_{preset}.md").write_text(table)
    dt_rows = [[dt, f"{100 * as_written_dt[dt]:.2f}", f"{100 * dts[dt]:.2f}"]
               for dt in sorted(dts, reverse=True)]
    dt_table = _md_table(["dt [s]", "as written [%]", f"{preset} [%]"], dt_rows)
    smallest = dts[min(dts)]
    trends = {
        "re_largest_exceeds_smallest_at_every_dL": all(
            values[(dl, max(radii))] > values[(dl, min(radii))] for dl in spacings),
        "dt_smallest_is_largest": smallest > dts[max(dts)] and smallest >= max(dts.values()),
    }
    full = set(PAPER_TABLE3) <= {(round(k[0], 6), k[1]) for k in values}
    rms = table3_rms({(round(k[0], 6), k[1]): v for k, v in values.items()}) if full else None
    aw_rms = table3_rms({(round(k[0], 6), k[1]): m["neg_frac"]
                         for k, m in as_written.items()}) if full else None
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    depth_path = figures / f"depth_histogram_{preset}.png"
    fig, shallow = depth_figure(groups["re-all"], groups["preset-re"], preset, end)
    fig.savefig(depth_path, bbox_inches="tight")
    fig3 = groups["preset-fig3"][0]
    fig3_paths = []
    stopped = fig3_result.status == "failed"
    try:
        from ..plotting import plot_pressure_maps, read_frames

        frames = read_frames(fig3.directory)
        times = [t for t in FIGURE3_TIMES if frames.times.size and t <= frames.times[-1] + 1e-9]
        if times:
            fig3_paths = plot_pressure_maps(fig3.directory, times, frames)
    except MPSFlowError:
        pass
    surface_share = {}
    try:
        with h5py.File(fig3.directory / "frames.h5", "r") as f:
            fluid = f["kind"][:] == FLUID
            for k, t in enumerate(f["time"][:]):
                if any(abs(t - want) < 1e-9 for want in FIGURE3_TIMES):
                    surface_share[float(round(t, 6))] = float(f["surface"][k][fluid].mean())
    except (OSError, KeyError):
        pass
    maps = []
    for path in fig3_paths:
        if path.name == "pressure_maps.png":  # into figures/, which the docs copy
            import shutil

            maps.append(Path(shutil.copyfile(path, figures / f"figure3_{preset}.png")))
    return {"preset": preset, "count": count, "table": table, "dt_table": dt_table,
            "trends": trends, "rms": rms, "as_written_rms": aw_rms, "depth_figure": depth_path,
            "shallow": shallow, "figure3_surface_share": surface_share,
            "figure3": maps[0] if maps else None,
            "figure3_note": fig3_result.message if stopped else "",
            "result": {"count": count, "rms": rms, "as_written_rms": aw_rms, "trends": trends,
                       "table3": {f"{dl}_{r}": v for (dl, r), v in values.items()},
                       "dt": {str(k): v for k, v in dts.items()}}}


def depth_figure(as_written_cases, preset_cases, preset: str, end: float):
    """Depth below the free surface of the negative-pressure fluid particles, all nine Table-3
    cells pooled, as written (at 0.01 s) against the preset (at its end time): how the
    negatives spread over the depths, and the share of the particles at each depth that are
    negative. Returns the figure and, per label, the share of the negatives within two
    layers of the surface."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_share) = plt.subplots(1, 2, figsize=(11, 3.8), dpi=120, layout="constrained")
    edges = np.arange(0.5, 8.5)
    shallow = {}
    for cases, label, offset in ((as_written_cases, f"as written, t = {END_TIME} s", -0.2),
                                 (preset_cases, f"{preset}, t = {end} s", 0.2)):
        diags = [particle_diagnosis(c.directory) for c in cases]
        depth = np.concatenate([np.clip(d["depth"], 0, 7) for d in diags])
        negative = np.concatenate([d["pressure_raw"] < 0 for d in diags])
        counts = np.histogram(depth[negative], bins=edges)[0]
        every = np.histogram(depth, bins=edges)[0]
        ax.bar(np.arange(1, 8) + offset, 100 * counts / max(counts.sum(), 1), width=0.4,
               label=f"{label} ({counts.sum()} negative)")
        ax_share.bar(np.arange(1, 8) + offset, 100 * counts / np.maximum(every, 1), width=0.4,
                     label=label)
        share = counts / np.maximum(every, 1)
        shallow[label] = {"within_two": float(counts[:2].sum() / max(counts.sum(), 1)),
                          "peak_depth": int(np.argmax(share)) + 1,
                          "peak_share": float(share.max()), "deep_share": float(share[-1])}
    for a in (ax, ax_share):
        a.set_xticks(range(1, 8), ["1", "2", "3", "4", "5", "6", ">=7"])
        a.set_xlabel("depth below the free surface [layers of dL]")
    ax.set_ylabel("share of the negative particles [%]")
    ax_share.set_ylabel("P < 0 at that depth [%]")
    ax.legend(fontsize=8)
    fig.suptitle("negative-pressure fluid particles, nine Table-3 cells pooled", fontsize=10)
    return fig, shallow


def start_up_diagnosis(overrides: dict, steps: int = 20, depth_steps=(1, 2)) -> dict:
    """Why negatives sit deep: run one case in memory and record, per step, the share of
    negative-pressure fluid particles; and at ``depth_steps``, per depth below the free
    surface, how many fluid particles have a negative source b and a negative pressure.

    b = rho gamma (n* - n0) / (dt^2 n0) is eq. (9)'s source for every source term that has
    that part; depth is the distance to the nearest surface fluid particle in layers of l0."""
    from ..simulation import Simulation

    case = load_case("dam-break", {**overrides, "time.end_time": steps * overrides["time.dt"],
                                   "output.figures": False})
    d = case.derived()
    sim = Simulation(case, None, keep_history=False)
    fluid = sim.particles.kind == FLUID
    series, layers = [], {}

    def record(s, stats) -> None:
        p = s.particles
        negative = fluid & (p.pressure_raw < 0.0)
        series.append(float(negative.sum() / fluid.sum()))
        if s.step_index in depth_steps:
            depth = np.minimum(depth_in_layers(p.position[fluid], p.surface[fluid] == 1,
                                               d.spacing), 6)
            source = standard_source(case, p.number_density[fluid] / d.n0_number_density)
            rows = []
            for k in range(1, 7):
                at = depth == k
                rows.append([int(at.sum()), int((at & (p.pressure_raw[fluid] < 0)).sum()),
                             float(np.median(source[at])) if at.any() else 0.0])
            layers[s.step_index] = rows

    sim.callbacks.append(record)
    sim.run()
    return {"series": series, "layers": layers}
