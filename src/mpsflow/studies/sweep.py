"""Parameter sweeps: every combination of a grid runs as its own case directory.

    mpsflow sweep dam-break --grid time.dt=0.001,0.0005 --grid re=2.1,3.1 --out runs/sweep

* A grid key is a case key (``time.dt``), several keys set together joined by ``+``
  (``radii.gradient+radii.laplacian``), or ``re`` for all three radii at once.
* Each case writes the normal run outputs into ``OUT/<case>/``; the sweep collects one table,
  ``OUT/sweep.csv`` and ``OUT/sweep.md``, of each case's summary and final diagnostics.
* Resumable: a case whose ``summary.json`` exists for the same resolved case is not rerun.
* A failing case is reported in the table (status ``failed`` and its message); the rest go on.
* Cases run in parallel on a local ``dask.distributed`` cluster (``workers``), on an existing
  Dask scheduler (``scheduler``), or one after another in this process (``workers=1``).
"""

from __future__ import annotations

import csv
import itertools
import json
import re
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..config import CaseConfig, load_case, parse_assignment
from ..errors import CaseError, MPSFlowError

RADIUS_KEYS = ("radii.number_density", "radii.gradient", "radii.laplacian")

# Final-step diagnostics copied into the sweep table.
COLLECTED = ("neg_frac", "neg_frac_inner", "p_min", "p_max", "front_x", "ppe_iterations")


def _keys(name: str) -> tuple[str, ...]:
    if name == "re":
        return RADIUS_KEYS
    return tuple(k.strip() for k in name.split("+") if k.strip())


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["time.dt=0.001,0.0005", "re=2.1,3.1"]`` -> ordered dict of value lists."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise CaseError(f"--grid {item}: expected key=v1,v2,...")
        name, raw = item.split("=", 1)
        name = name.strip()
        values = [parse_assignment(f"x={v.strip()}")[1] for v in raw.split(",") if v.strip()]
        if not name or not values:
            raise CaseError(f"--grid {item}: expected key=v1,v2,...")
        if name in grid:
            raise CaseError(f"--grid {name}: given twice")
        grid[name] = values
    return grid


def expand_grid(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """Every combination, in the order the grid lists its keys and values."""
    names = list(grid)
    points = []
    for combo in itertools.product(*(grid[n] for n in names)):
        points.append(dict(zip(names, combo)))
    return points


def overrides_of(point: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in point.items():
        for key in _keys(name):
            out[key] = value
    return out


def case_dirname(point: dict[str, Any]) -> str:
    parts = []
    for name, value in point.items():
        short = name.split(".")[-1] if "+" not in name else name.replace("+", "_")
        parts.append(f"{short}={value}")
    text = "__".join(parts) or "base"
    return re.sub(r"[^A-Za-z0-9_.=+-]", "_", text)


@dataclass
class SweepCase:
    name: str
    point: dict[str, Any]
    case: CaseConfig
    directory: Path


@dataclass
class CaseResult:
    name: str
    point: dict[str, Any]
    status: str  # done, cached, failed
    message: str = ""
    summary: dict = field(default_factory=dict)
    final: dict = field(default_factory=dict)


def plan_sweep(case_spec: str, grid: dict[str, list[Any]], out: Path,
               base_overrides: dict[str, Any] | None = None) -> list[SweepCase]:
    """Validate every combination before anything runs (bad input writes nothing)."""
    cases = []
    for point in expand_grid(grid):
        overrides = dict(base_overrides or {})
        overrides.update(overrides_of(point))
        case = load_case(case_spec, overrides)
        name = case_dirname(point)
        cases.append(SweepCase(name=name, point=point, case=case, directory=Path(out) / name))
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        raise CaseError("--grid: two combinations map to the same case directory")
    return cases


def _final_diagnostics(directory: Path) -> dict:
    path = directory / "diagnostics.csv"
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    last = rows[-1]
    return {k: float(last[k]) for k in COLLECTED if k in last}


def is_finished(directory: Path, case: CaseConfig) -> bool:
    summary, resolved = directory / "summary.json", directory / "case.toml"
    if not (summary.is_file() and resolved.is_file()):
        return False
    return resolved.read_text() == case.to_toml()


def run_sweep_case(case_toml: str, directory: str, name: str, point: dict) -> CaseResult:
    """Run one case (in a worker process); never raises for a failed simulation."""
    from ..config import validate_case
    from ..simulation import run_case
    import tomllib

    directory_path = Path(directory)
    case = validate_case(tomllib.loads(case_toml), source=name)
    if is_finished(directory_path, case):
        summary = json.loads((directory_path / "summary.json").read_text())
        return CaseResult(name, point, "cached", summary=summary,
                          final=_final_diagnostics(directory_path))
    try:
        summary = run_case(case, output_dir=directory_path, progress=False, force=True)
    except MPSFlowError as err:
        (directory_path / "failure.txt").write_text(str(err) + "\n")
        return CaseResult(name, point, "failed", message=str(err))
    except Exception as err:  # a bug must not take the other cases down
        (directory_path / "failure.txt").write_text(f"{type(err).__name__}: {err}\n")
        return CaseResult(name, point, "failed", message=f"{type(err).__name__}: {err}")
    return CaseResult(name, point, "done", summary=summary,
                      final=_final_diagnostics(directory_path))


def write_table(out: Path, results: list[CaseResult], grid_names: list[str]) -> tuple[Path, Path]:
    header = ["case", *grid_names, "status", "n_fluid", "steps", "wall_time_s",
              "neg_frac_mean", *[f"final_{k}" for k in COLLECTED], "message"]
    rows = []
    for r in results:
        s, f = r.summary, r.final
        rows.append([r.name, *[r.point.get(n, "") for n in grid_names], r.status,
                     s.get("n_fluid", ""), s.get("steps", ""),
                     f"{s['wall_time_s']:.3f}" if "wall_time_s" in s else "",
                     f"{s['neg_frac_mean']:.6f}" if "neg_frac_mean" in s else "",
                     *[f"{f[k]:.6g}" if k in f else "" for k in COLLECTED], r.message])
    csv_path = Path(out) / "sweep.csv"
    with open(csv_path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    md_path = Path(out) / "sweep.md"
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        lines.append("| " + " | ".join(str(v).replace("|", "/") for v in row) + " |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def run_sweep(cases: list[SweepCase], out: Path, workers: int = 2, scheduler: str | None = None,
              progress: Callable[[dict], None] | None = None) -> list[CaseResult]:
    """Run planned cases; returns results in plan order and writes the sweep table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid_names = list(cases[0].point) if cases else []
    state = {"total": len(cases), "done": 0, "failed": 0, "running": 0, "start": _time.time()}
    results: dict[str, CaseResult] = {}

    def report(result: CaseResult) -> None:
        results[result.name] = result
        state["done"] += 1
        state["failed"] += result.status == "failed"
        if progress:
            progress(dict(state, last=result))

    args = [(c.case.to_toml(), str(c.directory), c.name, c.point) for c in cases]
    if scheduler is None and workers <= 1:
        for a in args:
            state["running"] = 1
            report(run_sweep_case(*a))
        state["running"] = 0
    else:
        from distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler)
        try:
            futures = [client.submit(run_sweep_case, *a, key=f"mpsflow-{a[2]}-{i}", pure=False)
                       for i, a in enumerate(args)]
            state["running"] = min(len(futures), workers if scheduler is None else len(futures))
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as err:  # worker died
                    idx = futures.index(future)
                    result = CaseResult(args[idx][2], args[idx][3], "failed",
                                        message=f"worker error: {err}")
                report(result)
                state["running"] = min(state["running"], state["total"] - state["done"])
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    ordered = [results[c.name] for c in cases]
    write_table(out, ordered, grid_names)
    return ordered
