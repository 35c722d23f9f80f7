"""The negative-pressure study's Markdown report, generated from the run's own files."""

from __future__ import annotations

import os
from pathlib import Path

from .tables import md_table as _md_table


def preset_text(out: Path, section: dict) -> str:
    """The report's section on a preset's grid (the paper-fit setting)."""
    name, count = section["preset"], section["count"]
    yes = {True: "yes", False: "**no**"}
    rms = (f"rms difference to the paper over the nine cells: **{section['rms']:.1f}** points "
           f"(as written: {section['as_written_rms']:.1f})" if section["rms"] is not None
           else "")
    shallow_text = "\n" + "\n".join(
        f"* {k}: {100 * v['within_two']:.0f} % of the negatives; the share of negative particles "
        f"is highest at depth {v['peak_depth']} ({100 * v['peak_share']:.0f} % of the particles "
        f"there) against {100 * v['deep_share']:.0f} % at 7 layers and deeper"
        for k, v in section["shallow"].items())
    surface = section.get("figure3_surface_share") or {}
    surface_text = ("Share of the fluid particles flagged as free surface (n* < beta n0) in "
                    "these frames: " + ", ".join(f"{100 * v:.0f} % at {t} s"
                                                for t, v in sorted(surface.items()))
                    + " (a column that has broken up into spray is mostly surface)."
                    if surface else "")
    fig3 = section["figure3"]
    fig3_text = (f"![Figure 3 under {name}]({os.path.relpath(fig3, out)})" if fig3 else
                 "No frame reached 0.02 s.")
    if section["figure3_note"]:
        fig3_text += (f"\n\nThe run stopped before 0.8 s: {section['figure3_note']} The maps show "
                      "the frames it reached.")
    return f"""
## The `{name}` preset beside the paper and the as-written scheme

`mpsflow study negative-pressure --preset {name}` adds this section: the same grid under the
preset, counted as the preset says (radii that follow re: {count['radii']}; particles counted:
{count['population']}; statistic: {count['statistic']}; Table 3 read at t = {count['end_time']} s;
Figure 5 at 0.01 s). Share of negative-pressure particles in %:

{section['table']}
{rms}. Trends: share at re = 4.1 dL above 2.1 dL at every dL:
{yes[section['trends']['re_largest_exceeds_smallest_at_every_dL']]}; the Figure-5 share at the
smallest dt the largest: {yes[section['trends']['dt_smallest_is_largest']]}.

Figure 5 (dL = 0.008 m, re = 2.1 dL, 0.01 s):

{section['dt_table']}
Where the negative particles sit, all nine cells pooled, at the end time of each run (left:
how the negatives spread over the depths; right: the share of the particles at each depth
that are negative). Within two layers of the free surface, as the paper's section 4 places
them:
{shallow_text}

![depth histogram]({os.path.relpath(section['depth_figure'], out)})

The paper's Figure 3 (its Table-1 dam break: dL = 0.025 m, re = 2.1 dL, dt = 0.001 s) under
`{name}`, at 0.02, 0.4 and 0.8 s:

{fig3_text}

{surface_text}
"""


def start_up_table(diag: dict) -> str:
    """Per depth at each recorded step: particles, of them P < 0, and their median source b.
    (The sign of b deep inside is round-off: n* equals n0 there to about 1e-13.)"""
    header = ["depth [layers]"] + [f"step {k}: P<0 / particles, median b [Pa/m^2]"
                                   for k in diag["layers"]]
    rows = []
    for i in range(6):
        label = str(i + 1) if i < 5 else ">=6"
        rows.append([label] + [f"{v[1]} / {v[0]}, {v[2]:.3g}" for v in
                               (diag["layers"][k][i] for k in diag["layers"])])
    return _md_table(header, rows)


def start_up_text(startup: dict) -> str:
    """The section on why the negatives sit deep: the step-by-step share and, per depth, the
    negatives and the source term at the first steps and at 0.01 s."""
    diag = startup["as written"]
    series = [100 * v for v in diag["series"]]
    odd = sum(series[0::2]) / len(series[0::2])
    even = sum(series[1::2]) / len(series[1::2])
    first = ", ".join(f"{v:.0f}" for v in series[:10])
    return f"""
## Why the negatives sit deep at 0.01 s

The as-written case dL = 0.008 m, re = 2.1 dL, dt = 0.0005 s, step by step. The share of
negative-pressure fluid particles over the first ten steps, in %: {first}; over all 20
steps it averages {odd:.1f} % at the odd steps and {even:.1f} % at the even ones. Per depth
below the free surface, how many fluid particles have P < 0, and the median source term b:

{start_up_table(diag)}
What this shows:

* **At step 1 the negative pressure fills the column.** Only the layers just below the surface
  have a strongly negative source (depth 1 in the table: their n* is below n0 while above the
  surface threshold, the paper's mechanism). Deeper, n* equals n0 to round-off, since one
  explicit step moves the whole column down by the same g dt^2; the median b there is
  round-off. The pressure is
  negative at every depth all the same. The Poisson equation spreads the sub-surface source
  over the whole column: the only Dirichlet condition (P = 0) is at the surface, and the walls,
  solved in the PPE, do not pin the level below. A negative source under the surface therefore
  lowers the pressure of everything beneath it.
* **With gamma = 1 the pressure then changes sign every step.** The PPE asks for the whole
  density error to be undone in one step. The velocity correction that does so carries over
  into the next prediction and overshoots by about as much again, so the column alternates
  between tension and compression (the two-step oscillation of the as-written scheme). At
  t = 0.01 s, step 20 is an even step, a compression step: the few negatives left then sit
  mostly deep (the step-20 column of the table), and the diagnosis table above counts them.
  The count at the end time depends on the parity of the step count, which is why the fit
  (docs/paper-fit.md) also tries time means.
"""


def write_report(out: Path, dt_header, dt_rows, table_all: str, table_ppe: str,
                 diagnosis: str, trends: dict, figures: list[Path],
                 preset_section: dict | None = None, startup: dict | None = None) -> Path:
    out = Path(out)
    rel = [os.path.relpath(p, out) for p in figures]
    yes = {True: "yes", False: "**no**"}
    shares = [float(row[2]) for row in sorted(dt_rows, key=lambda r: -float(r[0]))]
    monotonic = all(b >= a for a, b in zip(shares, shares[1:]))
    re_text = ("reproduced" if trends["re_largest_exceeds_smallest_at_every_dL"]
               else "not reproduced at every dL")
    dt_text = ("grows monotonically as dt shrinks" if monotonic else
               "is not monotonic in dt: a large dt gives few steps (one at dt = 0.01 s) and the "
               "share depends on where the start-up pressure oscillation stands at t = 0.01 s")
    mechanism_text = (
        "* The diagnosis table shows where the negative pressure sits: compare the number of "
        "negative-pressure particles with those of them that have n* < n0 and b < 0, and their "
        "depth below the surface.\n"
        f"* The re trend of the paper is {re_text}. The share at the end time {dt_text}.")
    text = f"""# Negative pressure below the free surface: the paper's study, rerun

Generated by `mpsflow study negative-pressure` from the files of this run; every number below is
read from them (`dt_sweep.csv`, `table3_re-all.csv`, `table3_re-ppe.csv`, `diagnosis.csv`).

**Cases.** The paper's dam break (0.25 m x 0.5 m column, 1.0 m x 0.6 m tank) with its standard MPS
as written: eq. (6) gradient, eq. (9) with gamma = 1 and kappa = 0, free surface n* < 0.97 n0,
no clamping, no collision model, 0.01 s simulated (the paper's Table 2).

**Metric.** The share of fluid particles whose raw PPE pressure (before any clamping) is below
zero, at the end time (t = 0.01 s); also among inner (non-surface) fluid particles, and the mean
of the share over all steps of the run. The paper does not define its metric; its Table 3 most
likely counts all fluid particles at the end time.

## Delta-t sweep (paper Table 2, Figure 5): dL = 0.008 m, re = 2.1 dL

{_md_table(dt_header, dt_rows)}
Trend of the paper (more negative pressure at smaller dt), share at the smallest dt above the
share at the largest: {yes[trends['dt_smallest_exceeds_largest']]}.

""" + "\n".join(f"![{Path(r).stem}]({r})" for r in rel if "fig5" in r) + f"""

## re x dL grid (paper Table 3), dt = 0.0005 s: all three radii equal to re

Our share at the end time / the paper's value, in %:

{table_all}
Trend of the paper (more negative pressure at larger re), share at re = 4.1 dL above the share at
2.1 dL at every dL: {yes[trends['re_largest_exceeds_smallest_at_every_dL']]}.

## The same grid with re varied for the PPE (Laplacian) radius only

Number-density and gradient radii stay at 2.1 dL:

{table_ppe}
## Diagnosis per particle (all radii equal, end time)

For the negative-pressure fluid particles: how many have n* < n0, how many have a negative
source term b = rho gamma (n* - n0)/(dt^2 n0), the median n*/n0 and b, and their depth below the
free surface (distance to the nearest surface particle, in layers):

{diagnosis}
![pressure against n*/n0]({[r for r in rel if 'pressure_vs' in r][0]})

## How this compares with the paper

{mechanism_text}
* What the paper does not say, and that changes the numbers: which radius it varied (both
  variants are above), whether its counts include wall particles or only fluid, the exact
  geometry and wall layers at re = 4.1 dL (we use 2 + floor(re/l0) layers so that no wall particle
  is flagged as surface), and the time at which it counted. `mpsflow fit` measures what each
  of them changes and fits them all at once (docs/paper-fit.md; the `paper` preset below).
""" + (start_up_text(startup) if startup else "") + (
        preset_text(out, preset_section) if preset_section else "")
    path = out / "report.md"
    path.write_text(text)
    return path
