"""Which unstated settings reproduce the target paper's Table 3 and Figure 5 (issue 14).

The paper gives dL, re, dt, beta and the geometry, and leaves open how its solver was set up
and how it counted. This module measures, for every such setting, the nine Table-3 shares
(dt = 0.0005 s, dL x re grid) and the four Figure-5 shares (dL = 0.008 m, re = 2.1 dL, dt =
0.01 ... 0.0005 s, 0.01 s simulated as its Table 2 says), and fits one setting to all of them.

Two kinds of setting:

* **run settings** (:data:`RUN_SPACE`) change the simulation: relaxation gamma, kappa, which
  radii follow re, wall and dummy layers, the initial pressure, the gradient model, clamping,
  collision, beta. One *evaluation* runs the 13 cases of one run setting in memory.
* **count settings** (:data:`COUNT_SPACE`) change only how the shares are read from a run: the
  particles counted (fluid, or fluid and wall), the statistic (at the end time, the mean over
  the run, the mean over its second half) and the end time of Table 3. An evaluation records
  the per-step negative counts up to the longest end time, so every count setting is read
  from it without another run.

The score of a full setting (run + count) is the rms difference of the nine Table-3 cells to
the paper, in percentage points; its trends are the paper's: the share at re = 4.1 dL above
the share at 2.1 dL at every dL, and the Figure-5 share at dt = 0.0005 s the largest of the
four and above the one at 0.01 s. The fit minimises the rms among the settings that keep both
trends (a violated trend adds :data:`TREND_PENALTY` points to the objective).

Evaluations are cached as JSON under ``OUT/evaluations`` (resumable: a rerun skips what is
there) and run in parallel on Dask workers. ``sensitivity`` varies one setting at a time
around a base; ``fit`` runs a coarse factorial grid of the strongest settings and then an
Optuna TPE search over the whole space, seeded with the grid's best.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time as _time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import MPSFlowError, RunInterrupted
# The paper's Table 3, its grid and its Figure-5 time steps: the study's own constants.
from .negative_pressure import (DT_VALUES, FIGURE3_TIMES, PAPER_TABLE3, RADII, SPACINGS,
                                depth_in_layers)

TABLE3_DT = 0.0005
FIGURE5_SPACING = 0.008
FIGURE5_END = 0.01  # "0.01sの計算を行い" (Table 2's runs)
TREND_PENALTY = 100.0

# Run settings; the first value of each is the paper's method as written (the study's
# "as-written" column): eq. (9) with gamma = 1, kappa = 0, all radii = re, the eq. (6)
# gradient, no clamping, no collision, beta = 0.97, layers from the largest radius.
RUN_SPACE: dict[str, tuple] = {
    "relaxation": (1.0, 0.5, 0.2, 0.05, 0.01),
    "compressibility": (0.0, 0.45e-9, 4.5e-9),
    "radii": ("all", "ppe", "ppe+gradient"),
    # (WALL layers, all layers or "auto" from the largest radius)
    "layers": ("2+auto", "2+4", "1+auto", "3+auto"),
    "initial_pressure": ("zero", "hydrostatic"),
    "gradient": ("standard", "minimum-pressure"),
    "clamp": (False, True),
    "collision": (False, True),
    "surface_threshold": (0.97, 0.95, 0.98, 0.99),
}
COUNT_SPACE: dict[str, tuple] = {
    # who is counted: fluid particles; fluid and WALL particles; the inner (non-surface) fluid
    # only; or fluid particles with P <= 0, the Dirichlet surface (P = 0) counted with the
    # negatives, as a colour map that draws P <= 0 alike would show them
    "population": ("fluid", "fluid+wall", "inner", "non-positive"),
    "statistic": ("at-end", "time-mean", "second-half-mean"),
    # Table 2's 0.01 s and longer; the standard scheme as written diverges near 0.06 s at
    # dt = 0.0005 s, so longer windows only score settings that stay stable.
    "end_time": (0.01, 0.02, 0.05, 0.1),
}
AS_WRITTEN_RUN = {k: v[0] for k, v in RUN_SPACE.items()}
AS_WRITTEN_COUNT = {k: v[0] for k, v in COUNT_SPACE.items()}


# ---------------------------------------------------------------------- one evaluation
# Ensemble members (a run setting with a "seed" > 0) move the fluid by up to this many l0.
PERTURBATION = 1e-6


def run_key(run: dict) -> str:
    """A stable name for a run setting (its cache file); an ensemble member's seed counts."""
    named = {k: run[k] for k in RUN_SPACE}
    if run.get("seed"):
        named["seed"] = int(run["seed"])
    text = json.dumps(named, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def case_overrides(run: dict, spacing: float, re: float, dt: float, end_time: float) -> dict:
    """The ``--set`` overrides of the dam-break case for one cell of one run setting."""
    wall, total = run["layers"].split("+")
    radii = {"all": (re, re, re), "ppe": (2.1, 2.1, re), "ppe+gradient": (2.1, re, re)}
    nd, grad, lap = radii[run["radii"]]
    out = {
        "scheme.preset": "standard", "scheme.source_term": "standard",
        "scheme.relaxation": float(run["relaxation"]),
        "scheme.compressibility": float(run["compressibility"]),
        "scheme.gradient": run["gradient"],
        "scheme.clamp_negative_pressure": bool(run["clamp"]),
        "scheme.collision": bool(run["collision"]),
        "scheme.surface_threshold": float(run["surface_threshold"]),
        "physics.initial_pressure": run["initial_pressure"],
        "particles.spacing": spacing, "particles.wall_layers": int(wall),
        "radii.number_density": nd, "radii.gradient": grad, "radii.laplacian": lap,
        "time.dt": dt, "time.end_time": end_time,
        # The first steps of the as-written scheme are violent; the fit wants their counts,
        # not a Courant stop a strict limit would give.
        "time.courant_limit": 2.0,
        "output.figures": False,
    }
    if total != "auto":
        out["particles.boundary_layers"] = int(total)
    if run.get("seed"):
        out["particles.perturbation"] = PERTURBATION
        out["particles.seed"] = int(run["seed"])
    return out


def cells_of(run: dict, longest_end: float) -> list[tuple[str, float, float, float, float]]:
    """(name, dL, re, dt, end time) of the 12 distinct runs of one setting; the Figure-5 run
    at dt = 0.0005 s is the Table-3 cell (0.008, 2.1) read at 0.01 s."""
    cells = [(f"t3-{dl}-{re}", dl, re, TABLE3_DT, longest_end)
             for dl in SPACINGS for re in RADII]
    cells += [(f"f5-{dt}", FIGURE5_SPACING, 2.1, dt, FIGURE5_END)
              for dt in DT_VALUES if dt != TABLE3_DT]
    return cells


def _depths(position, surface, fluid, negative, spacing) -> list[int]:
    """Histogram (0..9, 10 = deeper) of the negative fluid particles' depth below the free
    surface: the distance to the nearest surface fluid particle, in layers of l0."""
    chosen = fluid & negative
    top = fluid & (surface == 1)
    if not chosen.any() or not top.any():
        return [0] * 11
    depth = np.minimum(depth_in_layers(position[fluid], top[fluid], spacing)[chosen[fluid]], 10)
    return np.bincount(depth, minlength=11).tolist()


def run_cell(overrides: dict, read_times: tuple[float, ...] = ()) -> dict:
    """Run one dam-break case in memory; per step the negative fluid and wall counts (raw PPE
    pressure < 0), and at each of ``read_times`` the depth histogram of the negatives."""
    from ..config import load_case
    from ..particles import FLUID, WALL
    from ..simulation import Simulation

    case = load_case("dam-break", overrides)
    sim = Simulation(case, None, keep_history=False)
    kind = sim.particles.kind
    fluid, wall = kind == FLUID, kind == WALL
    dt = case.time.dt
    depth_steps = {int(round(t / dt)): t for t in read_times if t <= case.time.end_time + 1e-12}
    neg_fluid, neg_wall, surface_fluid, depths = [], [], [], {}

    def count(s, stats) -> None:
        negative = s.particles.pressure_raw < 0.0
        neg_fluid.append(int(np.count_nonzero(negative & fluid)))
        neg_wall.append(int(np.count_nonzero(negative & wall)))
        surface_fluid.append(int(np.count_nonzero(fluid & (s.particles.surface == 1))))
        if s.step_index in depth_steps:
            depths[str(depth_steps[s.step_index])] = _depths(
                s.particles.position, s.particles.surface, fluid, negative,
                case.particles.spacing)

    sim.callbacks.append(count)
    status, message = "done", ""
    try:
        sim.run()
    except MPSFlowError as err:  # a diverging setting: its counts stop where it stopped
        status, message = "stopped", str(err).splitlines()[0][:200]
    return {"dt": dt, "n_fluid": int(fluid.sum()), "n_wall": int(wall.sum()),
            "neg_fluid": neg_fluid, "neg_wall": neg_wall, "surface_fluid": surface_fluid,
            "depths": depths,
            "status": status, "message": message}


def evaluate(run: dict, longest_end: float | None = None) -> dict:
    """All cells of one run setting (the unit the sweep caches and distributes); each run
    picks its threads as any run does (MPSFLOW_THREADS, else 1 on these small cases)."""
    longest = longest_end or max(COUNT_SPACE["end_time"])
    start = _time.perf_counter()
    cells = {}
    for name, dl, re, dt, end in cells_of(run, longest):
        reads = tuple(COUNT_SPACE["end_time"]) if name.startswith("t3") else (end,)
        cells[name] = run_cell(case_overrides(run, dl, re, dt, end), reads)
    return {"run": run, "key": run_key(run), "cells": cells,
            "seconds": round(_time.perf_counter() - start, 2)}


# ---------------------------------------------------------------------- reading a count
def share(cell: dict, count: dict, end_time: float) -> float:
    """Share [%] of negative-pressure particles in one cell under one count setting; NaN when
    the run stopped before ``end_time``."""
    n_steps = int(round(end_time / cell["dt"]))
    if len(cell["neg_fluid"]) < n_steps:
        return math.nan
    neg = np.asarray(cell["neg_fluid"][:n_steps], float)
    total = np.full(n_steps, float(cell["n_fluid"]))
    surface = np.asarray(cell["surface_fluid"][:n_steps], float)
    if count["population"] == "fluid+wall":
        neg = neg + np.asarray(cell["neg_wall"][:n_steps], float)
        total += cell["n_wall"]
    elif count["population"] == "inner":  # surface particles hold P = 0: never negative
        total = total - surface
    elif count["population"] == "non-positive":
        neg = neg + surface
    share_per_step = neg / total
    if count["statistic"] == "at-end":
        value = share_per_step[-1]
    elif count["statistic"] == "time-mean":
        value = share_per_step.mean()
    else:  # second-half-mean
        value = share_per_step[n_steps // 2:].mean()
    return 100.0 * float(value)


def score(evaluation: dict, count: dict) -> dict:
    """Table-3 cells, Figure-5 shares, rms and trends of one full setting."""
    cells = evaluation["cells"]
    table = {(dl, re): share(cells[f"t3-{dl}-{re}"], count, count["end_time"])
             for dl in SPACINGS for re in RADII}
    figure5 = {}
    for dt in DT_VALUES:
        cell = (cells[f"t3-{FIGURE5_SPACING}-2.1"] if dt == TABLE3_DT else cells[f"f5-{dt}"])
        figure5[dt] = share(cell, count, FIGURE5_END)
    diffs = [table[k] - PAPER_TABLE3[k] for k in PAPER_TABLE3]
    rms = math.sqrt(sum(d * d for d in diffs) / len(diffs)) if all(
        math.isfinite(d) for d in diffs) else math.inf
    re_trend = bool(all(table[(dl, max(RADII))] > table[(dl, min(RADII))] for dl in SPACINGS))
    smallest = figure5[min(DT_VALUES)]
    dt_trend = bool(math.isfinite(smallest) and smallest > figure5[max(DT_VALUES)]
                    and all(smallest >= v for v in figure5.values() if math.isfinite(v)))
    objective = rms + TREND_PENALTY * ((not re_trend) + (not dt_trend))
    return {"rms": rms, "re_trend": re_trend, "dt_trend": dt_trend, "objective": objective,
            "table": table, "figure5": figure5}


def count_settings() -> list[dict]:
    return [dict(zip(COUNT_SPACE, combo)) for combo in itertools.product(*COUNT_SPACE.values())]


def best_count(evaluation: dict) -> tuple[dict, dict]:
    """The count setting with the lowest objective for one evaluation, and its score."""
    scored = [(c, score(evaluation, c)) for c in count_settings()]
    return min(scored, key=lambda cs: (cs[1]["objective"], cs[1]["rms"]))


# ---------------------------------------------------------------------- the cache, in parallel
class EvaluationStore:
    """Evaluations of run settings as JSON files ``OUT/evaluations/<key>.json``."""

    def __init__(self, out: Path):
        self.directory = Path(out) / "evaluations"
        self.directory.mkdir(parents=True, exist_ok=True)
        self._read: dict[str, dict] = {}  # file name -> evaluation: each file is read once

    def path(self, run: dict) -> Path:
        return self.directory / f"{run_key(run)}.json"

    def _load(self, path: Path) -> dict | None:
        if path.name not in self._read:
            try:
                self._read[path.name] = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError):
                return None
        return self._read[path.name]

    def get(self, run: dict) -> dict | None:
        path = self.path(run)
        return self._load(path) if path.is_file() else None

    def put(self, evaluation: dict) -> None:
        from ..output import write_json

        path = self.path(evaluation["run"])
        write_json(path, evaluation)
        self._read[path.name] = evaluation

    def all(self) -> list[dict]:
        found = (self._load(p) for p in sorted(self.directory.glob("*.json")))
        return [e for e in found if e is not None]


def _evaluate_task(run: dict, longest_end: float) -> dict:
    os.environ.setdefault("MPSFLOW_THREADS", "1")
    return evaluate(run, longest_end)


class Evaluator:
    """Evaluates batches of run settings: cached ones at once, the others on a local Dask
    cluster (``workers`` > 1), on a given scheduler, or in this process. SIGINT/SIGTERM stops
    after the evaluations in progress; what finished is cached, and a rerun resumes."""

    def __init__(self, out: Path, workers: int = 2, scheduler: str | None = None,
                 longest_end: float | None = None,
                 progress: Callable[[dict], None] | None = None):
        self.store = EvaluationStore(out)
        self.out = Path(out)
        self.workers, self.scheduler = workers, scheduler
        self.longest_end = longest_end or max(COUNT_SPACE["end_time"])
        self.progress = progress
        self.client = self.cluster = None
        self.done = 0

    def __enter__(self) -> "Evaluator":
        from .sweep import _SweepStop

        self._stop = _SweepStop(self.out / ".stop")
        self._stop.__enter__()
        if self.scheduler is not None or self.workers > 1:
            from distributed import Client

            from .sweep import _children_ignore_sigint, local_cluster

            if self.scheduler is None:
                with _children_ignore_sigint():
                    self.cluster = local_cluster(self.workers)
                self.client = Client(self.cluster)
            else:
                self.client = Client(self.scheduler)
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self._stop.__exit__(*exc)

    def _check_stop(self) -> None:
        if self._stop.signal is not None:
            from .sweep import _signal_name

            raise RunInterrupted(f"fit stopped by {_signal_name(self._stop.signal)}: "
                                 f"{len(self.store.all())} evaluations cached in "
                                 f"{self.store.directory}; rerun the same command to resume")

    def __call__(self, runs: list[dict]) -> list[dict]:
        results: dict[str, dict] = {}
        missing = []
        for run in runs:
            cached = self.store.get(run)
            if cached is not None:
                results[run_key(run)] = cached
            elif run_key(run) not in {run_key(m) for m in missing}:
                missing.append(run)
        if self.client is None:
            for run in missing:
                self._check_stop()
                self._finish(evaluate(run, self.longest_end), results)
        elif missing:
            futures = [self.client.submit(_evaluate_task, run, self.longest_end, pure=False)
                       for run in missing]
            from .sweep import drain

            pending = drain(futures, lambda f: self._finish(f.result(), results),
                            lambda: self._stop.signal is not None)
            if pending:
                self.client.cancel(pending)
        self._check_stop()
        return [results[run_key(r)] for r in runs]

    def _finish(self, evaluation: dict, results: dict) -> None:
        self.store.put(evaluation)
        results[evaluation["key"]] = evaluation
        self.done += 1
        if self.progress:
            self.progress({"done": self.done, "last": evaluation})


# ---------------------------------------------------------------------- sensitivity and fit
def one_at_a_time(base: dict) -> list[tuple[str, Any, dict]]:
    """(setting, value, run) for the base and every single change of one run setting."""
    out = [("base", None, dict(base))]
    for name, values in RUN_SPACE.items():
        for value in values:
            if value != base[name]:
                out.append((name, value, {**base, name: value}))
    return out


def sensitivity(evaluate_many: Callable[[list[dict]], list[dict]], base_run: dict,
                base_count: dict) -> dict:
    """Each setting's effect on the Table-3 rms and on the Figure-5 trend, one at a time
    around (base_run, base_count): run settings by new evaluations, count settings read from
    the base evaluation. Ranked by the largest rms change any value of the setting makes."""
    plan = one_at_a_time(base_run)
    evaluations = evaluate_many([run for _, _, run in plan])
    base_eval = evaluations[0]
    base = score(base_eval, base_count)
    rows = []
    for (name, value, _), ev in zip(plan[1:], evaluations[1:]):
        s = score(ev, base_count)
        rows.append(_sensitivity_row(name, value, s, base, "run"))
    for name, values in COUNT_SPACE.items():
        for value in values:
            if value != base_count[name]:
                s = score(base_eval, {**base_count, name: value})
                rows.append(_sensitivity_row(name, value, s, base, "count"))
    effect: dict[str, float] = {}
    for r in rows:
        delta = abs(r["rms"] - base["rms"]) if math.isfinite(r["rms"]) else math.inf
        effect[r["setting"]] = max(effect.get(r["setting"], 0.0), delta)
    ranking = sorted(effect.items(), key=lambda kv: -kv[1])
    dt_effect: dict[str, float] = {}
    for r in rows:
        delta = abs(r["delta_dt_contrast"]) if math.isfinite(r["delta_dt_contrast"]) else math.inf
        dt_effect[r["setting"]] = max(dt_effect.get(r["setting"], 0.0), delta)
    ranking_dt = sorted(dt_effect.items(), key=lambda kv: -kv[1])
    return {"base_run": base_run, "base_count": base_count, "base": _plain(base),
            "rows": rows, "ranking": ranking, "ranking_dt": ranking_dt}


def _dt_contrast(s: dict) -> float:
    f5 = s["figure5"]
    return f5[min(DT_VALUES)] - f5[max(DT_VALUES)]


def _sensitivity_row(name, value, s, base, kind) -> dict:
    return {"setting": name, "value": value, "kind": kind, "rms": s["rms"],
            "delta_rms": s["rms"] - base["rms"], "re_trend": s["re_trend"],
            "dt_trend": s["dt_trend"], "dt_contrast": _dt_contrast(s),
            "delta_dt_contrast": _dt_contrast(s) - _dt_contrast(base)}


def _plain(s: dict) -> dict:
    """A score with string keys (for JSON)."""
    return {**s, "table": {f"{dl}_{re}": v for (dl, re), v in s["table"].items()},
            "figure5": {str(k): v for k, v in s["figure5"].items()}}


def coarse_grid(ranking: list[tuple[str, float]], base_run: dict, top: int = 3) -> list[dict]:
    """Every combination of the ``top`` run settings with the largest effect (all their
    values), the others at the base."""
    names = [n for n, _ in ranking if n in RUN_SPACE][:top]
    runs = []
    for combo in itertools.product(*(RUN_SPACE[n] for n in names)):
        runs.append({**base_run, **dict(zip(names, combo))})
    return runs


def optuna_search(evaluate_many, trials: int, batch: int, seed: int, seeds: list[dict],
                  log: Callable[[str], None] | None = None) -> list[str]:
    """TPE over the run settings (categorical), batch by batch so that Dask runs a batch in
    parallel; each trial's value is the best objective over the count settings. ``seeds``
    (the planned evaluations before the search, in plan order) are told to the sampler first.

    Resuming: the evaluations are deterministic (bit for bit, checked) and so is a seeded
    TPE given the same history, so a rerun asks the same trials again and finds each in the
    cache. Returns the keys of the trials, in order."""
    try:
        import optuna
    except ImportError:
        raise MPSFlowError('the fit needs Optuna: pip install "mpsflow[fit]"') from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    distributions = {n: optuna.distributions.CategoricalDistribution(list(v))
                     for n, v in RUN_SPACE.items()}
    study = optuna.create_study(direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed, multivariate=True))
    seen = set()
    for ev in seeds:
        _, s = best_count(ev)
        study.add_trial(optuna.trial.create_trial(
            params={n: ev["run"][n] for n in RUN_SPACE}, distributions=distributions,
            value=min(s["objective"], 1e6)))
        seen.add(run_key(ev["run"]))
    keys: list[str] = []
    asked = 0
    while asked < trials:
        batch_trials, runs = [], []
        while len(runs) < min(batch, trials - asked):
            trial = study.ask(distributions)
            run = {n: trial.params[n] for n in RUN_SPACE}
            asked += 1
            batch_trials.append((trial, run))
            runs.append(run)
        evaluations = evaluate_many(runs)
        for (trial, run), ev in zip(batch_trials, evaluations):
            _, s = best_count(ev)
            study.tell(trial, min(s["objective"], 1e6))
            keys.append(run_key(run))
        if log:
            log(f"{asked} of {trials} trials; best objective {study.best_value:.2f}")
    return keys


def ranked_settings(evaluations: list[dict]) -> list[dict]:
    """Every full setting (evaluation x count) that keeps both trends, best rms first."""
    out = []
    for ev in evaluations:
        for c in count_settings():
            s = score(ev, c)
            if s["re_trend"] and s["dt_trend"] and math.isfinite(s["rms"]):
                out.append({"run": ev["run"], "count": c, "rms": s["rms"], "score": s})
    # Ties (a setting that changes nothing here, such as the initial pressure) go to the
    # setting closest to the paper as written.
    return sorted(out, key=lambda r: (round(r["rms"], 9), _distance(r["run"], r["count"])))


def _distance(run: dict, count: dict) -> int:
    """How many settings differ from the as-written ones."""
    return (sum(run[k] != v for k, v in AS_WRITTEN_RUN.items())
            + sum(count[k] != v for k, v in AS_WRITTEN_COUNT.items()))


# Populations that count strictly negative pressures, as the paper's Table 3 says it does
# ("non-positive" also counts the Dirichlet surface at P = 0).
NEGATIVE_ONLY = ("fluid", "fluid+wall", "inner")


def flatness(ranked: list[dict], within: float = 2.0) -> dict:
    """How many full settings fall within ``within`` points of the best rms, and which values
    each setting takes among them (a setting with one value there is pinned by the paper's
    numbers; one with all its values is left open)."""
    if not ranked:
        return {"count": 0, "values": {}}
    best = ranked[0]["rms"]
    near = [r for r in ranked if r["rms"] <= best + within]
    values = {}
    for name in RUN_SPACE:
        values[name] = sorted({r["run"][name] for r in near}, key=str)
    for name in COUNT_SPACE:
        values[name] = sorted({r["count"][name] for r in near}, key=str)
    return {"count": len(near), "of": len(ranked), "best": best, "values": values}


def distinct_next_best(ranked: list[dict], n: int = 5) -> list[dict]:
    """The best full setting of each of the next-best run settings with distinct results (a
    run setting that differs only in a setting without effect gives the same shares and is
    left out)."""
    out, seen, outcomes = [], set(), set()
    for r in ranked:
        key = run_key(r["run"])
        outcome = tuple(round(float(v), 9) for v in r["score"]["table"].values())
        if key in seen or outcome in outcomes:
            continue
        seen.add(key)
        outcomes.add(outcome)
        out.append(r)
        if len(out) >= n:
            break
    return out


def ensemble_scores(evaluate_many, run: dict, count: dict, members: int) -> dict:
    """The score of one full setting over ``members`` runs whose fluid starts moved by up to
    :data:`PERTURBATION` l0 (seeds 1..members): a result that holds on one run only is
    round-off luck. Mean, standard deviation and range of the rms; how many keep the trends."""
    evaluations = evaluate_many([{**run, "seed": k} for k in range(1, members + 1)])
    scores = [score(ev, count) for ev in evaluations]
    rms = np.array([s["rms"] for s in scores])
    first = evaluations[0]["cells"]
    differ = max((abs(a - b) for ev in evaluations[1:] for name, cell in ev["cells"].items()
                  for a, b in zip(cell["neg_fluid"], first[name]["neg_fluid"])), default=0)
    return {"members": members, "perturbation_l0": PERTURBATION,
            "largest_count_difference": int(differ),
            "rms": rms.tolist(), "rms_mean": float(rms.mean()),
            "rms_std": float(rms.std(ddof=1)) if members > 1 else 0.0,
            "rms_min": float(rms.min()), "rms_max": float(rms.max()),
            "re_trend": sum(s["re_trend"] for s in scores),
            "dt_trend": sum(s["dt_trend"] for s in scores),
            "table_mean": {f"{dl}_{re}": float(np.mean([s["table"][(dl, re)] for s in scores]))
                           for dl in SPACINGS for re in RADII},
            "table_std": {f"{dl}_{re}": float(np.std([s["table"][(dl, re)] for s in scores],
                                                     ddof=1)) if members > 1 else 0.0
                          for dl in SPACINGS for re in RADII}}


def figure3_reach(run: dict) -> float:
    """How far [s] the paper's Table-1 dam break (dL = 0.025 m, re = 2.1 dL, dt = 0.001 s)
    runs under a run setting, up to 0.8 s, with the case's usual Courant limit (0.5)."""
    overrides = {**case_overrides(run, 0.025, 2.1, 0.001, max(FIGURE3_TIMES)),
                 "time.courant_limit": 0.5}
    cell = run_cell(overrides)
    return round(len(cell["neg_fluid"]) * cell["dt"], 9)


# ---------------------------------------------------------------------- the whole fit
def run_fit(out: Path, workers: int = 2, scheduler: str | None = None, trials: int = 60,
            seed: int = 1, top: int = 3, members: int = 8,
            log: Callable[[str], None] | None = None) -> dict:
    """Sensitivity around the as-written setting, the coarse grid of its ``top`` settings,
    the Optuna search, a one-at-a-time refinement of its best, the choice among ties (the
    Figure-3 run), and the sensitivity around the chosen setting; writes ``OUT/fit.json``
    and ``OUT/fit.md`` and returns the result. Resumable (see :func:`optuna_search`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = log or (lambda text: None)
    started = _time.perf_counter()
    with Evaluator(out, workers, scheduler) as evaluate_many:
        say("sensitivity around the as-written setting")
        oat = [run for _, _, run in one_at_a_time(AS_WRITTEN_RUN)]
        around_paper = sensitivity(evaluate_many, AS_WRITTEN_RUN, AS_WRITTEN_COUNT)
        grid = coarse_grid(around_paper["ranking"], AS_WRITTEN_RUN, top)
        say(f"coarse grid: {len(grid)} run settings")
        seeds = evaluate_many(oat + grid)
        say(f"Optuna TPE: {trials} trials")
        trial_keys = optuna_search(evaluate_many, trials, max(1, workers), seed, seeds, say)
        planned = {run_key(r) for r in oat + grid} | set(trial_keys)

        def strict_ranking() -> list[dict]:
            ranked = ranked_settings([e for e in evaluate_many.store.all()
                                      if e["key"] in planned])
            return [r for r in ranked if r["count"]["population"] in NEGATIVE_ONLY]

        strict = strict_ranking()
        if not strict:
            raise MPSFlowError("no setting keeps both of the paper's trends")
        # Local refinement: one setting at a time around the best, moving to a better
        # neighbour until none is better (the TPE search samples the space, it does not
        # polish its best point).
        for _ in range(10):
            current = strict[0]
            say(f"one-at-a-time around the best so far (rms {current['rms']:.2f})")
            evaluate_many([run for _, _, run in one_at_a_time(current["run"])])
            planned |= {run_key(run) for _, _, run in one_at_a_time(current["run"])}
            strict = strict_ranking()
            if strict[0]["rms"] >= current["rms"] - 1e-9:
                break
        # Ties at the best rms differ only in settings without effect within 0.01 s (the
        # initial pressure, collision). Close the tied set towards the paper as written: for
        # each tied setting, the settings with one of its changes undone.
        closed: set[str] = set()
        while True:
            tied = [r for r in strict if r["rms"] <= strict[0]["rms"] + 1e-9]
            todo = [r for r in tied if run_key(r["run"]) not in closed]
            if not todo:
                break
            for r in todo:
                closed.add(run_key(r["run"]))
                back = [{**r["run"], k: AS_WRITTEN_RUN[k]} for k in RUN_SPACE
                        if r["run"][k] != AS_WRITTEN_RUN[k]]
                evaluate_many(back)
                planned |= {run_key(b) for b in back}
            strict = strict_ranking()
        # The paper ran its Table-1 dam break to 1.0 s (its Figure 3): of the tied settings,
        # closest to the paper as written first, the preset is the first that reaches 0.8 s
        # there.
        say(f"{len(tied)} settings tied at rms {strict[0]['rms']:.2f}: the Figure-3 run of each")
        for r in tied:
            r["figure3_reached_s"] = figure3_reach(r["run"])
        chosen = next((r for r in tied if r["figure3_reached_s"] >= max(FIGURE3_TIMES) - 1e-9),
                      tied[0])
        say(f"sensitivity around the chosen setting (rms {chosen['rms']:.2f})")
        around_best = sensitivity(evaluate_many, chosen["run"], chosen["count"])
        say(f"ensemble of {members} perturbed runs of the chosen setting")
        ensemble = ensemble_scores(evaluate_many, chosen["run"], chosen["count"], members)
    planned |= {run_key(r) for _, _, r in one_at_a_time(chosen["run"])}
    store = evaluate_many.store
    evaluations = [e for e in store.all() if e["key"] in planned]
    ranked = ranked_settings(evaluations)
    result = {
        "evaluations": len(evaluations),
        "optuna_distinct_new": len(set(trial_keys) - {run_key(r) for r in oat + grid}),
        "full_settings_scored": len(evaluations) * len(count_settings()),
        "seconds": round(_time.perf_counter() - started, 1),
        "compute_seconds": round(sum(e["seconds"] for e in evaluations), 1),
        "as_written": _plain(score(store.get(AS_WRITTEN_RUN), AS_WRITTEN_COUNT)),
        "sensitivity_as_written": around_paper,
        "sensitivity_best": around_best,
        "best": {**ranked[0], "score": _plain(ranked[0]["score"])},
        "paper_preset": {**chosen, "score": _plain(chosen["score"])},
        "tied": [{"run": r["run"], "count": r["count"], "changes": _changes(r["run"], r["count"]),
                  "figure3_reached_s": r["figure3_reached_s"]} for r in tied],
        "next_best": [{**r, "score": _plain(r["score"])}
                      for r in distinct_next_best(ranked, 6)[1:]],
        "flatness": flatness(ranked),
        "ensemble": ensemble,
        "trials": trials, "seed": seed, "grid": len(grid),
    }
    from ..output import write_json

    write_json(out / "fit.json", result)
    (out / "fit.md").write_text(fit_report(json.loads((out / "fit.json").read_text())))
    return result


# ---------------------------------------------------------------------- the report
def _changes(run: dict, count: dict) -> str:
    """What a full setting changes from the as-written one."""
    diff = [f"{k} = {v}" for k, v in run.items() if v != AS_WRITTEN_RUN[k]]
    diff += [f"{k} = {v}" for k, v in count.items() if v != AS_WRITTEN_COUNT[k]]
    return ", ".join(diff) or "(as written)"


def _fmt(value: float, digits: int = 1) -> str:
    return "–" if not math.isfinite(value) else f"{value:.{digits}f}"


def fit_report(result: dict) -> str:
    """The fit's Markdown report, from ``fit.json``."""
    from .tables import md_table as _md_table

    best, aw = result["best"], result["as_written"]
    strict, ens = result["paper_preset"], result["ensemble"]
    rows = []
    for dl in SPACINGS:
        row = [dl]
        for re in RADII:
            key = f"{dl}_{re}"
            row.append(f"{PAPER_TABLE3[(dl, re)]} / {_fmt(aw['table'][key])} / "
                       f"{_fmt(best['score']['table'][key])} / "
                       f"{_fmt(strict['score']['table'][key])}")
        rows.append(row)
    table3 = _md_table(["dL \\ re"] + [f"{r} dL (paper / as written / best / paper preset)"
                                         for r in RADII], rows)
    f5 = _md_table(["dt [s]", "as written [%]", "best [%]", "paper preset [%]"],
                   [[dt, _fmt(aw["figure5"][str(dt)], 2),
                     _fmt(best["score"]["figure5"][str(dt)], 2),
                     _fmt(strict["score"]["figure5"][str(dt)], 2)] for dt in DT_VALUES])
    nb_rows = [[i + 1, _fmt(r["rms"], 2), _changes(r["run"], r["count"])]
               for i, r in enumerate([best] + result["next_best"])]
    flat = result["flatness"]
    open_rows = [[name, ", ".join(str(v) for v in values),
                  "pinned" if len(values) == 1 else
                  ("open" if len(values) == len({**RUN_SPACE, **COUNT_SPACE}[name])
                   else "narrowed")]
                 for name, values in flat["values"].items()]

    def sens_table(sens: dict) -> str:
        ranked = dict(sens["ranking"])
        rows = sorted(sens["rows"], key=lambda r: (-ranked.get(r["setting"], 0.0), r["setting"]))
        return _md_table(
            ["setting", "kind", "value", "Table-3 rms", "change of rms", "re trend", "dt trend",
             "dt contrast [points]"],
            [[r["setting"], r["kind"], r["value"], _fmt(r["rms"], 2), _fmt(r["delta_rms"], 2),
              "yes" if r["re_trend"] else "no", "yes" if r["dt_trend"] else "no",
              _fmt(r["dt_contrast"], 2)] for r in rows])

    def ranking(sens: dict, key: str = "ranking") -> str:
        return ", ".join(f"{n} ({_fmt(v, 1)})" for n, v in sens[key])

    def without_effect(sens: dict) -> str:
        names = [n for n, v in sens["ranking"] if v == 0.0 and all(
            abs(r["delta_dt_contrast"]) < 1e-12 for r in sens["rows"] if r["setting"] == n)]
        return ", ".join(names) or "none"
    return f"""# Fitting the paper's unstated settings to its Table 3 and Figure 5

Generated by `mpsflow fit` ({result['evaluations']} run settings evaluated, each with
{len(count_settings())} count settings: {result['full_settings_scored']} full settings scored;
{result['grid']} of the run settings in the coarse grid, {result['trials']} Optuna TPE trials with
seed {result['seed']}, then one setting at a time around the best until no neighbour is
better; {result['compute_seconds']:.0f} s of evaluations, summed over the workers). Scores:
the rms difference of the nine Table-3 cells to the paper in percentage points; trends: the
share at re = 4.1 dL above 2.1 dL at every dL, and the Figure-5 share at dt = 0.0005 s the
largest of the four.

## The best setting, and the `paper` preset

The best full setting changes from the as-written one: {_changes(best['run'], best['count'])}.
Its Table-3 rms is **{best['rms']:.2f}** points (as written: {_fmt(aw['rms'], 2)}); re trend
{'yes' if best['score']['re_trend'] else 'no'}, dt trend {'yes' if best['score']['dt_trend'] else 'no'}.

The paper's Table 3 counts particles with negative pressure. The `paper` preset therefore
ships the best setting whose count keeps to that (population fluid, fluid and wall, or inner
fluid; not "non-positive", which also counts the Dirichlet surface at P = 0). Settings tied
at its rms differ only in settings that change nothing within 0.01 s; the paper ran its
Table-1 dam break to 1.0 s (Figure 3), so the preset is the first of them, closest to the
paper as written, that runs that case to 0.8 s:

{_md_table(['tied setting (changes from as written)', 'Table-1 dam break reaches [s]'],
           [[t['changes'], t['figure3_reached_s']] for t in result['tied']])}
The preset changes {_changes(strict['run'], strict['count'])}: Table-3 rms
**{strict['rms']:.2f}** points, re trend {'yes' if strict['score']['re_trend'] else 'no'}, dt
trend {'yes' if strict['score']['dt_trend'] else 'no'}.

**On an ensemble.** {ens['members']} runs of the preset's setting whose fluid starts moved by
up to {ens['perturbation_l0']:g} l0 (seeds 1 to {ens['members']}): Table-3 rms
{ens['rms_mean']:.3f} ± {ens['rms_std']:.2g} points (mean ± standard deviation; range
{ens['rms_min']:.3f} to {ens['rms_max']:.3f}); the re trend holds in {ens['re_trend']} and the dt
trend in {ens['dt_trend']} of the {ens['members']} members. Their per-step counts of negative
particles differ from member 1's by at most {ens.get('largest_count_difference', '–')} particles
in any cell.

Table 3, share of negative-pressure particles in % (best: the best setting above; paper
preset: the best that counts only P < 0):

{table3}
Figure 5 (dL = 0.008 m, re = 2.1 dL, 0.01 s):

{f5}
## The next-best distinct settings

Each row is the best count setting of a different run setting; the changes are against the
as-written setting:

{_md_table(['rank', 'Table-3 rms', 'changes from as written'], nb_rows)}
## How flat the optimum is

{flat['count']} of the {flat['of']} full settings that keep both trends lie within 2 points of
the best rms. The values each setting takes among them ("pinned": one value; "open": all of
them):

{_md_table(['setting', 'values within 2 points of the best', ''], open_rows)}
## Sensitivity around the as-written setting

One setting changed at a time from the as-written setting (count: fluid particles at the end
time 0.01 s). Ranked by the largest rms change of any value: {ranking(result['sensitivity_as_written'])}.
A "–" marks a setting one of whose values leaves a cell without a share (its run stops
before the end time read). "dt contrast": the Figure-5 share at dt = 0.0005 s minus the
share at 0.01 s (the paper's
Delta-t trend: positive). Ranked by the largest change of the dt contrast:
{ranking(result['sensitivity_as_written'], 'ranking_dt')}.

{sens_table(result['sensitivity_as_written'])}
Settings without any effect on the shares here: {without_effect(result['sensitivity_as_written'])}.

## Sensitivity around the best setting

Ranked by the rms change: {ranking(result['sensitivity_best'])}. By the change of the dt
contrast: {ranking(result['sensitivity_best'], 'ranking_dt')}. Settings without any effect on
the shares around the best: {without_effect(result['sensitivity_best'])}.

{sens_table(result['sensitivity_best'])}"""
