"""Falsification: search each controller's worst case over a scenario's uncertainty box.

The objective is a run's ``min_margin`` (r_hw - |d| on the geometric lane, metrics.py): a negative
value is a lane violation, so falsifying "the controller keeps the lane" means minimising it.
The box is what the scenario's ``sweep`` declares (suite.py, SWEEP_AXES): a random-mode range
[lo, hi], or the span [min, max] of a grid's values; a disturbance axis with ``knots = K`` is K
coordinates (one per knot); ``input_delay`` is an integer coordinate; a ``reference`` list of one
kind spans each parameter that varies across its tables. Axes with lo = hi stay fixed.

Methods, both on the box normalised to [0, 1]^n and with the same budget of runs:
  cmaes   CMA-ES (Hansen's ``cma`` package) bounded to the box, started at its centre with
          step size SIGMA0; when it stops it restarts from a uniform random point with a doubled
          population (IPOP-CMA-ES, Auger and Hansen 2005) until the budget is spent.
  random  uniform draws, in batches as large as CMA-ES's first population.
Every evaluation is an ordinary run (RunSpec, content-hashed id, result store): a population is
one batch on the pool or Dask, a rerun after a kill replays the deterministic search and skips
the stored runs. All randomness comes from one generator seeded by the falsifier seed, and every
run of a scenario uses the seed of its first sweep case (the noise realisation is fixed, so the
objective is a deterministic function of the box point).
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from lanebench.compare import plots
from lanebench.compare.runner import Batch, Progress, current_code, executor, stale_because
from lanebench.compare.store import atomic_write, folder_lock, json_bytes, read_record, read_runs, write_summary
from lanebench.compare.suite import PROFILE_AXES, RunSpec, Suite, SuiteError, draw_spec, load_suite
from lanebench.compare.tables import render
from lanebench.plants import make_reference
from lanebench.plants.errors import ConfigError, LanebenchError, did_you_mean

METHODS = ("cmaes", "random")
FALSIFY_STREAM = 15485863  # SeedSequence word of the falsifier's generator
SIGMA0 = 0.3  # initial CMA-ES step size, a fraction of every axis's range
IPOP_FACTOR = 2  # population growth per CMA-ES restart
FAILED = 1e9  # objective of a run without a margin (status error), finite for CMA-ES's ranking
RESULTS = "falsify.json"
TABLE_COLUMNS = ("scenario", "controller", "method", "evaluations", "best_margin", "violated",
                 "evals_to_violation", "errors", "worst_run")
TABLE_LABELS = {"best_margin": "best margin [m]", "violated": "violation", "evals_to_violation": "evals to violation",
                "worst_run": "worst run"}
TABLE_NOTE = ("Worst case per (scenario, controller) over the sweep box (lowest min_margin; negative: the lane "
              "was left); evals to violation: runs up to the first violation.")


@dataclass(frozen=True)
class Coordinate:
    """One search coordinate: a sweep axis (with its knot, or its reference parameter) on [lo, hi]."""

    axis: str
    lo: float
    hi: float
    knot: int | None = None  # profile axes with K > 1 knots
    param: str | None = None  # reference parameter
    integer: bool = False

    def value(self, z: float):
        """The axis value at z in [0, 1]; integers split [0, 1] into hi - lo + 1 equal cells."""
        if self.integer:
            return int(min(self.hi, self.lo + math.floor(z * (self.hi - self.lo + 1))))
        return float(self.lo + z * (self.hi - self.lo))


@dataclass(frozen=True)
class SearchBox:
    """The uncertainty box of one scenario: free coordinates plus the axes held fixed."""

    scenario_id: str
    base: dict  # the scenario's resolved spec (before any draw) with its id
    coords: tuple[Coordinate, ...]
    fixed: dict  # axis -> value of the axes with a single value
    knots: int = 1
    reference: dict | None = None  # the reference table the reference parameters are written into

    @property
    def dim(self) -> int:
        return len(self.coords)

    def draw(self, z) -> dict:
        """The sweep draw (axis -> value) at the normalised point z in [0, 1]^dim."""
        draw = dict(self.fixed)
        profile: dict[str, list] = {}
        for c, zi in zip(self.coords, z):
            if c.param is not None:
                draw["reference"] = {**draw.get("reference", self.reference), c.param: c.value(zi)}
            elif c.knot is not None:
                profile.setdefault(c.axis, [None] * self.knots)[c.knot] = c.value(zi)
            else:
                draw[c.axis] = c.value(zi)
        draw.update({axis: tuple(v) for axis, v in profile.items()})
        return draw

    def spec(self, z) -> dict:
        return draw_spec(self.base, self.draw(z))


def search_box(suite: Suite, scenario_id: str) -> SearchBox:
    """The box the scenario's sweep declares; SuiteError naming file, scenario and axis otherwise."""
    ids = [sid for sid, _ in suite.scenarios]
    i = ids.index(scenario_id)
    where = f'{suite.path}: scenarios[{i}] (id "{scenario_id}").sweep'
    sweep = suite.sweeps[i] if suite.sweeps else None
    if not sweep:
        raise SuiteError(f"{where}: missing; falsify searches the ranges a scenario's sweep declares")
    random_mode = sweep.get("mode", "grid") == "random"
    knots = sweep.get("knots", 1)
    coords, fixed, reference = [], {}, None
    for axis, values in sweep.items():
        if axis in ("mode", "draws", "knots"):
            continue
        if axis == "reference":
            reference, ref_coords = _reference_coords(values, where)
            coords += ref_coords
            if not ref_coords:
                fixed["reference"] = reference
            continue
        lo, hi = (values[0], values[1]) if random_mode else (min(values), max(values))
        if lo == hi:
            fixed[axis] = tuple([lo] * knots) if axis in PROFILE_AXES and knots > 1 else lo
        elif axis in PROFILE_AXES and knots > 1:
            coords += [Coordinate(axis, lo, hi, knot=j) for j in range(knots)]
        else:
            coords.append(Coordinate(axis, lo, hi, integer=axis == "input_delay"))
    if not coords:
        raise SuiteError(f"{where} = {sweep!r}: every axis has a single value; nothing to search")
    box = SearchBox(scenario_id, {**dict(suite.scenarios[i][1]), "id": scenario_id}, tuple(coords), fixed, knots,
                    reference)
    for corner in (0.0, 1.0):  # the box's corners must be valid scenarios (gains > 0, lane width, delay)
        z = np.full(box.dim, corner)
        try:
            box.spec(z)
        except ConfigError as exc:
            raise SuiteError(f"{where}: the box corner {box.draw(z)} is not a valid scenario: {exc}") from None
    return box


def _reference_coords(tables: list, where: str) -> tuple[dict, list[Coordinate]]:
    """A reference list of one kind: its first table and a coordinate per parameter that varies."""
    kinds = {t["kind"] for t in tables}
    if len(kinds) > 1:
        raise SuiteError(f"{where}.reference: kinds {sorted(kinds)}: falsify searches the parameters of one "
                         "reference kind; give each kind its own scenario")
    kind = kinds.pop()
    try:
        params = [make_reference(kind, **{k: v for k, v in t.items() if k != "kind"}).params() for t in tables]
    except (ConfigError, LanebenchError) as exc:
        raise SuiteError(f"{where}.reference: {exc}") from None
    coords = []
    for key in params[0]:
        values = [p[key] for p in params]
        if key != "kind" and min(values) < max(values):
            coords.append(Coordinate("reference", min(values), max(values), param=key))
    return params[0], coords


@dataclass
class Search:
    """The log of one (scenario, controller) search, in evaluation order."""

    scenario_id: str
    controller_id: str
    method: str
    seed: int
    budget: int
    run_ids: list = field(default_factory=list)
    margins: list = field(default_factory=list)  # min_margin per evaluation (inf without one)
    draws: list = field(default_factory=list)
    restarts: int = 0

    @property
    def evaluations(self) -> int:
        return len(self.margins)

    @property
    def best(self) -> int:
        return int(np.argmin(self.margins))

    @property
    def best_margin(self) -> float:
        return float(self.margins[self.best])

    @property
    def evals_to_violation(self) -> int | None:
        hits = np.flatnonzero(np.asarray(self.margins) < 0)
        return int(hits[0]) + 1 if len(hits) else None

    def curve(self) -> np.ndarray:
        """Best margin found after each evaluation."""
        return np.minimum.accumulate(np.asarray(self.margins, dtype=float))


def _margin(record: dict) -> float:
    value = float(record.get("metrics", {}).get("min_margin", math.inf))
    return math.inf if record.get("status") == "error" or math.isnan(value) else value


def _evaluator(suite: Suite, box: SearchBox, controller_id: str, controller: dict, seed: int, out: Path,
               run: Batch, finished: Callable[[], None], search: Search) -> Callable[[np.ndarray], np.ndarray]:
    """evaluate(Z): run the points Z (m, dim) as one batch (stored runs are read back, not rerun,
    unless errored or stale: see ``run_suite``) and log them in ``search``; returns their objectives."""
    code: dict = {}

    def evaluate(Z: np.ndarray) -> np.ndarray:
        specs = []
        for z in Z:
            draw = box.draw(z)
            specs.append(RunSpec(suite.name, box.scenario_id, draw_spec(box.base, draw), controller_id, controller,
                                 seed, case=search.evaluations + len(specs), draw=tuple(draw.items()),
                                 imports=suite.imports))
        if not code:  # the controller's code fingerprint, computed once
            code.update(current_code(specs[:1]))
        todo = {}
        for spec in specs:
            record = read_record(out, spec.run_id)
            if (record is None or record.get("status") == "error"
                    or stale_because(record.get("fingerprint"), code[controller_id, box.scenario_id]) is not None):
                todo.setdefault(spec.run_id, spec)
            else:
                finished()
        run(list(todo.values()), out, finished, code)
        margins = []
        for spec in specs:
            record = read_record(out, spec.run_id) or {"status": "error"}
            margins.append(_margin(record))
            search.run_ids.append(spec.run_id)
            search.draws.append(dict(spec.draw))
        search.margins += margins
        return np.asarray(margins)

    return evaluate


def _cmaes(dim: int, budget: int, rng: np.random.Generator, evaluate, until_violation: bool, search: Search) -> None:
    """Bounded CMA-ES with IPOP restarts until ``budget`` evaluations are spent."""
    import cma

    popsize, restart = batch_size(dim), 0
    while search.evaluations < budget:
        x0 = np.full(dim, 0.5) if restart == 0 else rng.uniform(0.0, 1.0, dim)
        es = cma.CMAEvolutionStrategy(x0, SIGMA0, {
            "bounds": [0.0, 1.0], "popsize": popsize * IPOP_FACTOR ** restart, "verbose": -9, "seed": math.nan,
            "randn": lambda *shape: rng.standard_normal(shape)})
        while not es.stop() and search.evaluations < budget:
            X = np.clip(np.asarray(es.ask()), 0.0, 1.0)
            X = X[:budget - search.evaluations]
            f = evaluate(X)
            if (until_violation and (f < 0).any()) or len(X) < es.popsize:
                return
            es.tell(list(X), np.where(np.isfinite(f), f, FAILED).tolist())
        restart += 1
        search.restarts = restart


def _random(dim: int, budget: int, rng: np.random.Generator, evaluate, until_violation: bool, batch: int,
            search: Search) -> None:
    while search.evaluations < budget:
        f = evaluate(rng.uniform(0.0, 1.0, (min(batch, budget - search.evaluations), dim)))
        if until_violation and (f < 0).any():
            return


def batch_size(dim: int) -> int:
    """CMA-ES's default population 4 + floor(3 ln n): the batch of both methods."""
    return 4 + int(3 * math.log(dim))


def falsify(suite: Suite, out: Path, *, controllers=None, scenarios=None, budget: int = 200, method: str = "cmaes",
            seed: int = 0, jobs: int | None = None, dask: str | None = None, until_violation: bool = False,
            progress: Callable[[int, int], None] | None = None) -> list[Search]:
    """Search every selected (scenario, controller) pair of ``suite``; store the runs in ``out``.

    budget: runs per pair; method: ``cmaes`` or ``random``; seed: the falsifier's seed (the same
    seed gives the same search); until_violation: stop a pair's search at its first violation.
    jobs, dask: as for ``run_suite``. Returns one Search per pair (scenario-major).
    """
    sids, cids, boxes = check_options(suite, controllers, scenarios, budget, method, seed)
    out = Path(out)
    with folder_lock(out, f"falsify {suite.name}"):
        return _falsify_locked(suite, out, sids, cids, boxes, budget, method, seed, jobs, dask, until_violation,
                               progress)


def check_options(suite: Suite, controllers, scenarios, budget: int, method: str, seed: int):
    """LanebenchError naming the first bad option of ``falsify``; else the scenario ids, controller ids and
    search boxes it selects."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise LanebenchError(f"--budget: must be a positive number of runs, got {budget!r}")
    if method not in METHODS:
        raise LanebenchError(f"--method: {method!r} is not one of {', '.join(METHODS)}{did_you_mean(method, METHODS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise LanebenchError(f"--seed: must be a non-negative integer, got {seed!r}")
    sids = _pick("--scenarios", scenarios, [sid for sid, _ in suite.scenarios])
    cids = _pick("--controllers", controllers, [cid for cid, _ in suite.controllers])
    return sids, cids, {sid: search_box(suite, sid) for sid in sids}


def _falsify_locked(suite, out, sids, cids, boxes, budget, method, seed, jobs, dask, until_violation, progress):
    finished = Progress(progress, budget * len(sids) * len(cids))
    searches = []
    with executor(jobs, dask, batch_size(max(box.dim for box in boxes.values()))) as run:
        for sid in sids:
            box = boxes[sid]
            run_seed = suite.cases[[s for s, _ in suite.scenarios].index(sid)][0].seed
            for cid in cids:
                search = Search(sid, cid, method, seed, budget)
                evaluate = _evaluator(suite, box, cid, dict(suite.controllers)[cid], run_seed, out, run, finished,
                                      search)
                rng = np.random.default_rng([seed, FALSIFY_STREAM])  # the same for every pair: paired draws
                if method == "cmaes":
                    _cmaes(box.dim, budget, rng, evaluate, until_violation, search)
                else:
                    _random(box.dim, budget, rng, evaluate, until_violation, batch_size(box.dim), search)
                finished.set(budget * (len(searches) + 1))  # a search that stopped early counts as done
                searches.append(search)
    write_summary(out, read_runs(out))
    return searches


def _pick(option: str, wanted, known: list[str]) -> list[str]:
    if not wanted:
        return known
    for name in wanted:
        if name not in known:
            raise LanebenchError(f"{option}: no id {name!r} in this suite{did_you_mean(name, known)}; "
                                 f"known: {', '.join(known)}")
    return [k for k in known if k in wanted]


# --- outputs ----------------------------------------------------------------------------------

def _toml(value) -> str:
    """A TOML value (inline tables for dicts; keys with None values are left out)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # round-trips exactly through tomllib
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_toml(v)}" for k, v in value.items() if v is not None) + " }"
    raise LanebenchError(f"cannot write {value!r} ({type(value).__name__}) to a suite file")


def _key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def worst_case_suite(suite: Suite, search: Search, out: Path) -> str:
    """The text of a standalone suite that reruns the search's worst run (same run id, bit for bit)."""
    record = read_record(out, search.run_ids[search.best])
    verdict = "a lane violation" if search.best_margin < 0 else "no violation"
    lines = [f"# Worst case found by `lanebench falsify {suite.path}` (method {search.method}, seed {search.seed}): "
             f"evaluation {search.best + 1} of {search.evaluations},",
             f"# min_margin = {search.best_margin!r} m ({verdict}). Reproduce: lanebench run THIS_FILE"
             + "".join(f" --import {m}" for m in suite.imports) + ",",
             f"# (run id {record['run_id']}; the draw: {json.dumps(record['draw'])})",
             f"name = {_toml(f'{suite.name}-{search.scenario_id}-{search.controller_id}-worst')}",
             f"seeds = [{record['seed']}]", "", "[[scenarios]]", f"id = {_toml(search.scenario_id)}"]
    lines += [f"{_key(k)} = {_toml(v)}" for k, v in record["scenario"].items()]
    lines += ["", "[[controllers]]", f"id = {_toml(search.controller_id)}"]
    lines += [f"{_key(k)} = {_toml(v)}" for k, v in record["controller"].items() if v is not None]
    return "\n".join(lines) + "\n"


def _stem(search: Search) -> str:
    return f"{search.scenario_id}__{search.controller_id}"


def convergence_figure(search: Search):
    """Best min_margin so far against evaluations, with each evaluation's margin and the lane edge."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    n = np.arange(1, search.evaluations + 1)
    margins = np.asarray(search.margins, dtype=float)
    ax.plot(n, np.where(np.isfinite(margins), margins, np.nan), ".", ms=3, color="0.6", label="evaluation")
    ax.step(n, search.curve(), where="post", color="C0", label="best so far")
    ax.axhline(0.0, color="C3", lw=0.8, ls="--", label="lane edge")
    if search.evals_to_violation:
        ax.axvline(search.evals_to_violation, color="C3", lw=0.8, ls=":")
    ax.set(xlabel="evaluations (runs)", ylabel="min margin [m]",
           title=f"{search.scenario_id} / {search.controller_id} ({search.method}, seed {search.seed})")
    ax.legend(fontsize=7)
    return fig


def summary_table(searches: list[Search]):
    """One row per (scenario, controller) search."""
    return pd.DataFrame([{"scenario": s.scenario_id, "controller": s.controller_id, "method": s.method,
                          "evaluations": s.evaluations, "best_margin": s.best_margin, "violated": s.best_margin < 0,
                          "evals_to_violation": s.evals_to_violation if s.evals_to_violation else math.nan,
                          "errors": int(np.isinf(s.margins).sum()), "worst_run": s.run_ids[s.best]}
                         for s in searches], columns=TABLE_COLUMNS)


def render_table(table, fmt: str = "md") -> str:
    shown = table.assign(violated=table["violated"].map({True: "yes", False: "no"})) if fmt != "csv" else table
    return render(shown.rename(columns=TABLE_LABELS) if fmt != "csv" else shown, fmt, note=TABLE_NOTE,
                  label="tab:falsify")


def write_outputs(suite: Suite, searches: list[Search], out: Path, command: str) -> list[Path]:
    """Per search a worst-case suite (checked to reproduce the run id) and a convergence figure;
    the summary table as falsify.{md,csv,tex}; everything with the logs in falsify.json."""
    out = Path(out)
    written, entries = [], []
    for search in searches:
        path = out / "worst-cases" / f"{_stem(search)}.toml"
        atomic_write(path, worst_case_suite(suite, search, out).encode())
        rerun = load_suite(str(path), imports=suite.imports).runs()[0].run_id
        if rerun != search.run_ids[search.best]:
            raise LanebenchError(f"{path}: reruns as run {rerun}, not the worst run {search.run_ids[search.best]}")
        with plots.Look().context():
            figures = plots.save(convergence_figure(search), out / "figures" / f"falsify_{_stem(search)}")
        written += [path, *figures]
        entries.append({"scenario": search.scenario_id, "controller": search.controller_id, "method": search.method,
                        "seed": search.seed, "budget": search.budget, "evaluations": search.evaluations,
                        "restarts": search.restarts, "best_margin": search.best_margin,
                        "violated": search.best_margin < 0, "evals_to_violation": search.evals_to_violation,
                        "worst_run": search.run_ids[search.best], "worst_draw": search.draws[search.best],
                        "worst_case_suite": path.relative_to(out).as_posix(),
                        "figure": figures[0].relative_to(out).as_posix(),
                        "run_ids": search.run_ids, "margins": search.margins})
    table = summary_table(searches)
    for fmt, suffix in (("md", "md"), ("csv", "csv"), ("latex", "tex")):
        path = out / f"falsify.{suffix}"
        atomic_write(path, render_table(table, fmt).encode())
        written.append(path)
    info = {"suite": suite.path, "command": command, "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "results": entries}
    atomic_write(out / RESULTS, json_bytes(info))
    return written + [out / RESULTS]


def command_line(suite_path: str, out: Path, imports=(), **options) -> str:
    """The ``lanebench falsify`` command of these options (for falsify.json and the report)."""
    cmd = ["lanebench", "falsify", suite_path, "--out", str(out)]
    for name, value in options.items():
        if value is not None and value is not False and value != []:  # seed 0 is written
            flag = "--" + name.replace("_", "-")
            cmd += [flag] if value is True else [flag, *map(str, value if isinstance(value, list) else [value])]
    for module in imports:
        cmd += ["--import", module]
    return " ".join(shlex.quote(c) for c in cmd)


def report_lines(folder: Path, dest_dir: Path) -> list[str]:
    """The Falsification section of ``lanebench report`` when ``folder`` holds falsify.json, else []."""
    path = Path(folder) / RESULTS
    if not path.is_file():
        return []
    info = json.loads(path.read_text())
    rows = [{k: e[k] for k in TABLE_COLUMNS if k in e} for e in info["results"]]
    table = pd.DataFrame(rows, columns=TABLE_COLUMNS).assign(
        errors=[int(sum(m == "inf" for m in e["margins"])) for e in info["results"]])
    rel = lambda p: Path(os.path.relpath((Path(folder) / p).resolve(), Path(dest_dir).resolve())).as_posix()  # noqa: E731
    lines = ["## Falsification", "",
             "Worst case of each controller over the scenario's sweep box (objective: the run's min_margin, "
             "negative = lane violation); `evals to violation` counts runs up to the first violation. "
             f"Command: `{info['command']}`.", "", render_table(table, "md")]
    for e in info["results"]:
        lines += [f"![{e['scenario']} / {e['controller']}]({rel(e['figure'])})",
                  f"(worst case as a suite: [`{e['worst_case_suite']}`]({rel(e['worst_case_suite'])}))", ""]
    return lines
