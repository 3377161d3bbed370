"""Suites: TOML files of scenarios x controllers x seeds, validated and expanded into runs.

A malformed file raises SuiteError naming the file, the field and the bad value.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import sys
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from lanebench import controllers
from lanebench.compare.store import DEFAULT_TRACES, TRACE_LEVELS, decimated_bytes
from lanebench.controllers import PluginError, Problem
from lanebench.controllers.registry import is_path
from lanebench.plants import Scenario, make_reference
from lanebench.plants.errors import ConfigError, LanebenchError, UnknownNameError, check_keys, did_you_mean

RESULT_FORMAT = 1  # bump when the meaning of a run's files changes: it is part of every run id
SUITE_KEYS = ("name", "description", "seed", "seeds", "traces", "scenario_defaults", "scenarios", "controllers")
SCENARIO_KEYS = ("id", "reference", "lane_half_width", "x0", "horizon", "dt", "limits", "noise_std",
                 "disturbance", "actuator_gain", "input_delay", "latency", "allow_outside_start", "sweep")
# Sweep axes, in the fixed order in which grids are expanded and random draws are made.
#   offset [r_hw]   initial lateral offset along the reference normal at t = 0, a fraction of r_hw in (-1, 1)
#   heading [rad]   initial heading relative to theta_d(0)
#   lane_half_width [m]
#   noise_scale     multiplies the row's noise_std
#   disturbance_scale  multiplies the row's disturbance
#   reference       a list of reference tables (kind and parameters)
#   disturbance_v [m/s], disturbance_w [rad/s]  the input disturbance's components; in random mode
#                   `knots` = K independent values each, a piecewise-constant profile (Scenario)
#   k_v, k_w        actuator gains of the plant (model mismatch)
#   input_delay     the plant's input delay [whole steps]
# New axes go at the end: random draws of the earlier axes stay as they were.
SWEEP_AXES = ("reference", "lane_half_width", "offset", "heading", "noise_scale", "disturbance_scale",
              "disturbance_v", "disturbance_w", "k_v", "k_w", "input_delay")
SWEEP_KEYS = ("mode", "draws", "knots") + SWEEP_AXES
PROFILE_AXES = ("disturbance_v", "disturbance_w")
SWEEP_STREAM = 104729  # SeedSequence word of the sweep-draw stream
RUN_SEED_STREAM = 1299709  # SeedSequence word of the per-run seeds
LIMIT_KEYS = ("v_min", "v_max", "w_min", "w_max")
PROBLEM_KEYS = ("reference", "lane_half_width", "horizon", "dt", "limits")  # what a Problem is built from
# Work-size limits checked at load (``WorkSize``); ``allow_large`` (--allow-large) lifts them.
MAX_RUNS = 100_000
MAX_STEPS = 1_000_000  # per run: 1000 s at dt = 1 ms, about 90 MB of arrays in memory
MAX_TOTAL_STEPS = 1_000_000_000
TRACE_BYTES_PER_STEP = 89  # full traces: t, x, x_ref, u, u_cmd as float64 and updated as bool, uncompressed


class SuiteError(LanebenchError, ValueError):
    """A suite file that cannot be run; the message names file, location, field and value."""


@dataclass(frozen=True)
class RunSpec:
    """One run: a scenario, a controller and a seed, all as plain resolved data."""

    suite: str
    scenario_id: str
    scenario: dict
    controller_id: str
    controller: dict
    seed: int
    case: int = 0  # draw index within the scenario's sweep (0 without a sweep)
    replicate: int = 0  # entry of the suite's seeds this run repeats the draw with
    draw: tuple = ()  # (axis, value) pairs of the sweep draw; empty without a sweep
    imports: tuple[str, ...] = ()  # modules to import before building the controller (not in the run id)
    traces: str = DEFAULT_TRACES  # what the store keeps of its trace (store.TRACE_LEVELS; not in the run id)

    @property
    def run_id(self) -> str:
        """Hash of the canonical resolved config and the result format."""
        blob = json.dumps({"format": RESULT_FORMAT, "scenario_id": self.scenario_id, "scenario": self.scenario,
                           "controller_id": self.controller_id, "controller": self.controller,
                           "seed": self.seed}, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Case:
    """One paired sample of a scenario: a resolved scenario spec and the seed every controller runs it with."""

    index: int
    replicate: int
    seed: int
    spec: dict
    draw: tuple = ()


@dataclass(frozen=True)
class WorkSize:
    """The size of a suite's work, computed from the file before anything is expanded."""

    runs: int
    max_steps: int  # of the longest run
    total_steps: int
    traces: str = DEFAULT_TRACES  # the suite's trace level
    decimated_bytes: int = 0  # upper bound of every run's decimated trace [B] (store.decimated_bytes)

    @property
    def trace_bytes(self) -> int:
        """Upper bound of the traces' size on disk at the suite's trace level [B]."""
        return {"full": self.total_steps * TRACE_BYTES_PER_STEP, "decimated": self.decimated_bytes,
                "none": 0}[self.traces]

    def __str__(self) -> str:
        return (f"{self.runs} runs, up to {self.max_steps} steps per run, {self.total_steps} steps in all, "
                f"up to {self.trace_bytes / 1e9:.3g} GB of traces ({self.traces})")


@dataclass(frozen=True)
class Suite:
    name: str
    path: str
    seeds: tuple[int, ...]
    scenarios: tuple[tuple[str, dict], ...]  # (id, resolved scenario spec of the row, before any sweep)
    controllers: tuple[tuple[str, dict], ...]  # (id, resolved controller spec)
    cases: tuple[tuple[Case, ...], ...]  # per scenario: its samples (the row once per seed, or sweep draws x seeds)
    seed: int = 0
    imports: tuple[str, ...] = ()  # user modules the controllers need (--import, kind = "module:Class")
    traces: str = DEFAULT_TRACES  # what the store keeps of each run's trace (store.TRACE_LEVELS)
    sweeps: tuple = ()  # per scenario: its sweep table as written (None without one)
    work: WorkSize | None = None  # the number of runs and steps (``WorkSize``)

    def runs(self) -> list[RunSpec]:
        """Every run, scenario-major, then controller, then case: a deterministic order.

        Paired design: every controller of a scenario runs the same cases (same spec, same seed).
        """
        return [RunSpec(self.name, sid, case.spec, cid, cspec, case.seed, case.index, case.replicate, case.draw,
                        self.imports, self.traces)
                for (sid, _), scases in zip(self.scenarios, self.cases) for cid, cspec in self.controllers
                for case in scases]


def shipped_suites() -> dict[str, Path]:
    """Suites shipped as ``lanebench.suites`` package data (``bench/suites`` in the source tree), by name."""
    folder = resources.files("lanebench.suites")
    return {p.name[:-5]: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def resolve_path(name_or_path: str) -> Path:
    """A shipped suite's name (``paper``) or a path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise SuiteError(f"{name_or_path}: no such suite file")
        return path
    shipped = shipped_suites()
    if name_or_path not in shipped:
        raise SuiteError(f"unknown suite {name_or_path!r}{did_you_mean(name_or_path, list(shipped))}; "
                         f"shipped: {', '.join(sorted(shipped))}, or give a path to a .toml file")
    return shipped[name_or_path]


def load_suite(name_or_path: str, seeds: int | None = None, imports: tuple[str, ...] = (),
               allow_large: bool = False, traces: str | None = None) -> Suite:
    """Parse, validate and resolve a suite; ``seeds`` overrides its seeds with 0..seeds-1, ``traces``
    its trace level (``traces`` key, default ``store.DEFAULT_TRACES``).

    A suite above the work-size limits (MAX_RUNS runs, MAX_STEPS steps per run, MAX_TOTAL_STEPS steps)
    is refused before it is expanded unless ``allow_large``.

    imports: modules to import first (e.g. ones that ``@register`` controllers). These and the
    modules of ``kind = "module:Class"`` rows are looked up on sys.path, to which the suite file's
    folder is appended; each run imports them again before building its controller.
    """
    path = resolve_path(name_or_path)
    if path not in shipped_suites().values() and str(path.resolve().parent) not in sys.path:
        sys.path.append(str(path.resolve().parent))
    for module in imports:
        try:
            importlib.import_module(module)
        except Exception as exc:
            raise SuiteError(f"import {module!r} (before loading {path}): {type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SuiteError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                         "save the suite file as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise SuiteError(f"{path}: not valid TOML: {exc}") from None
    try:
        suite = _resolve(data, path, seeds, allow_large, traces)
    except (ConfigError, UnknownNameError) as exc:
        raise SuiteError(f"{path}: {exc}") from None
    paths = [row["kind"].partition(":")[0] for row in data["controllers"] if is_path(row["kind"])]
    return replace(suite, imports=tuple(dict.fromkeys([*imports, *paths])))


def _fail(where: str, field: str, value, reason: str):
    raise ConfigError(f"{where}{field}", value, reason)


def _check_finite(where: str, value) -> None:
    """Reject NaN and Inf anywhere in the file (TOML allows nan and inf literals)."""
    if isinstance(value, float) and not math.isfinite(value):
        _fail(where, "", value, "must be finite (no NaN or Inf)")
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        _check_finite(f"{where}.{key}" if where else str(key), item)


def _count(value) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else None


def _positive(value, default: float) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
    return float(value) if ok else default


def _work_size(data: dict, defaults: dict, seeds_override: int | None, allow_large: bool, traces: str) -> WorkSize:
    """The suite's runs and steps from the raw file (ill-typed values are left to the full validation,
    counted as 1), or ConfigError naming the field that makes the work exceed a limit."""
    seeds_field = "--seeds" if seeds_override is not None else "seeds"
    seeds = seeds_override if seeds_override is not None else data.get("seeds", 1)
    n_seeds = len(seeds) if isinstance(seeds, list) else _count(seeds) or 1
    n_ctrl = sum(math.prod(len(v) for v in r["sweep"].values() if isinstance(v, list))
                 if isinstance(r, dict) and isinstance(r.get("sweep"), dict) else 1
                 for r in data["controllers"]) if isinstance(data.get("controllers"), list) else 1
    rows = [r for r in data.get("scenarios", []) if isinstance(r, dict)] if isinstance(data.get("scenarios"), list) else []
    runs = max_steps = total = decimated = 0
    biggest = (0, "", None, 0)  # (cases, field, value, steps) of the row with the most cases
    longest = (0, "", None)  # (steps, field, value) of the longest run
    for i, raw in enumerate(rows):
        row = {**defaults, **raw}
        where = f'scenarios[{i}] (id "{raw.get("id")}").'
        sweep = row.get("sweep") if isinstance(row.get("sweep"), dict) else None
        draws, field, value = 1, "", None
        if sweep is not None and sweep.get("mode", "grid") == "random":
            draws, field, value = _count(sweep.get("draws")) or 1, where + "sweep.draws", sweep.get("draws")
        elif sweep is not None:
            for axis in SWEEP_AXES:
                if isinstance(sweep.get(axis), list):
                    draws *= max(1, len(sweep[axis]))
            field, value = where + "sweep", "grid"
        horizon, dt = _positive(row.get("horizon"), 20.0), _positive(row.get("dt"), 1e-3)
        steps = int(min(round(horizon / dt), 10**18))
        cases = draws * n_seeds
        runs += cases * n_ctrl
        total += cases * n_ctrl * steps
        decimated += cases * n_ctrl * decimated_bytes(steps, dt)
        if steps > longest[0]:
            longest = (steps, where + "horizon", row.get("horizon", horizon))
        if draws > biggest[0]:
            biggest = (draws, field, value, steps)
        max_steps = max(max_steps, steps)
    work = WorkSize(runs, max_steps, total, traces, decimated)
    if allow_large:
        return work
    override = "; pass --allow-large to run it anyway"
    if max_steps > MAX_STEPS:
        _fail("", longest[1], longest[2], f"is {max_steps} steps of dt per run, above the limit of {MAX_STEPS} "
              f"(work: {work}){override}")
    if runs > MAX_RUNS or total > MAX_TOTAL_STEPS:
        limit = f"above the limit of {MAX_RUNS} runs" if runs > MAX_RUNS else f"above the limit of {MAX_TOTAL_STEPS} steps"
        field, value = (seeds_field, seeds if not isinstance(seeds, list) else len(seeds))
        if biggest[0] > n_seeds:
            field, value = biggest[1], biggest[2]
        _fail("", field, value, f"makes the work {work}: {limit}{override}")
    return work


def _anchored(ref, folder: Path):
    """A reference table whose relative ``file`` is made absolute against the suite file's folder."""
    if isinstance(ref, dict) and isinstance(ref.get("file"), str) and ref["file"]:
        return {**ref, "file": str(folder / Path(ref["file"]).expanduser())}
    return ref


def _anchor_files(data: dict, folder: Path) -> dict:
    """``data`` with every reference file (rows, defaults, sweep lists) resolved against ``folder``."""
    def row(r):
        if not isinstance(r, dict):
            return r
        r = {**r, "reference": _anchored(r["reference"], folder)} if "reference" in r else dict(r)
        sweep = r.get("sweep")
        if isinstance(sweep, dict) and isinstance(sweep.get("reference"), list):
            r["sweep"] = {**sweep, "reference": [_anchored(ref, folder) for ref in sweep["reference"]]}
        return r

    data = dict(data)
    if "scenario_defaults" in data:
        data["scenario_defaults"] = row(data["scenario_defaults"])
    if isinstance(data.get("scenarios"), list):
        data["scenarios"] = [row(r) for r in data["scenarios"]]
    return data


def _resolve(data: dict, path: Path, seeds_override: int | None, allow_large: bool = False,
             traces_override: str | None = None) -> Suite:
    _check_finite("", data)
    data = _anchor_files(data, path.resolve().parent)
    check_keys(data, SUITE_KEYS)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        _fail("", "name", name, "must be a non-empty string")
    if any(c in name for c in "/\\") or name.startswith(".") or not name.isprintable():
        _fail("", "name", name, "must be one folder name (the default results folder): no '/', '\\', "
              "leading '.' or control characters")
    defaults = data.get("scenario_defaults", {})
    if not isinstance(defaults, dict):
        _fail("", "scenario_defaults", defaults, "must be a table")
    traces = data.get("traces", DEFAULT_TRACES) if traces_override is None else traces_override
    if traces not in TRACE_LEVELS:
        _fail("", "traces" if traces_override is None else "--traces", traces,
              f"must be one of {', '.join(map(repr, TRACE_LEVELS))}")
    work = _work_size(data, defaults, seeds_override, allow_large, traces)
    seeds = _seeds(data.get("seeds", 1) if seeds_override is None else seeds_override)
    suite_seed = data.get("seed", 0)
    if isinstance(suite_seed, bool) or not isinstance(suite_seed, int) or suite_seed < 0:
        _fail("", "seed", suite_seed, "must be a non-negative integer")
    check_keys(defaults, [k for k in SCENARIO_KEYS if k != "id"], "scenario_defaults.")
    resolved = _unique_rows(data, "scenarios",
                            lambda where, row: _scenario_cases({**defaults, **row}, where, suite_seed, seeds))
    rows = _unique_rows(data, "controllers", _controller, expand=_controller_sweep)
    _check_pairs(resolved, rows)
    sweeps = tuple({**defaults, **row}.get("sweep") for row in data["scenarios"])
    return Suite(name, str(path), seeds, tuple((sid, spec) for sid, (spec, _) in resolved), tuple(rows),
                 tuple(cases for _, (_, cases) in resolved), suite_seed, traces=traces, sweeps=sweeps, work=work)


def _scenario_cases(row: dict, where: str, suite_seed: int, seeds: tuple[int, ...]) -> tuple[dict, tuple]:
    """The row's resolved spec and its cases: the row itself once per seed, or its sweep draws x seeds."""
    sweep = row.get("sweep")
    base = {k: v for k, v in row.items() if k != "sweep"}
    if sweep is None:
        spec = _scenario(base, where)
        return spec, tuple(Case(0, s, s, spec) for s in seeds)
    if not isinstance(sweep, dict):
        _fail(where, "sweep", sweep, "must be a table")
    check_keys(sweep, SWEEP_KEYS, where + "sweep.")
    if "x0" not in base and isinstance(base.get("reference"), dict) and "kind" in base["reference"]:
        base["x0"] = _apply_draw(base, {"offset": 0.0})["x0"]  # on the centreline at t = 0
    spec = _scenario(base, where)
    base["reference"] = spec["reference"]  # resolved (a track's points): draws never re-read a reference file
    draws = _sweep_draws(sweep, where + "sweep.", suite_seed, row["id"])
    cases = []
    for j, draw in enumerate(draws):
        try:
            case_spec = draw_spec(base, dict(draw))
        except ConfigError as exc:
            raise ConfigError(f"{where}sweep draw {j} {dict(draw)}: {exc.field}", exc.value, exc.reason) from None
        for s in seeds:
            cases.append(Case(j, s, run_seed(suite_seed, row["id"], j, s), case_spec, draw))
    return spec, tuple(cases)


def _word(text: str) -> int:
    """A stable 32-bit word from a string (scenario ids enter seeds through it)."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def run_seed(suite_seed: int, scenario_id: str, case: int, replicate: int) -> int:
    """The seed of every controller's run of one case: a function of the suite seed, the scenario id,
    the draw index and the replicate only (never of time, controller or execution order)."""
    words = np.random.SeedSequence([suite_seed, _word(scenario_id), case, replicate, RUN_SEED_STREAM])
    hi, lo = (int(w) for w in words.generate_state(2, np.uint32))
    return ((hi << 32) | lo) >> 2  # 62 bits: an exact integer in JSON, CSV and pandas


def _sweep_draws(sweep: dict, where: str, suite_seed: int, scenario_id: str) -> list[tuple]:
    """The sweep's draws as tuples of (axis, value) in SWEEP_AXES order.

    grid: the Cartesian product of the listed values of each axis.
    random: ``draws`` samples; a numeric axis [lo, hi] is uniform on it, ``reference`` a uniform
    choice from its list. Draw j comes from its own generator seeded by (suite seed, scenario id, j),
    so adding draws never changes the earlier ones.
    """
    mode = sweep.get("mode", "grid")
    if mode not in ("grid", "random"):
        _fail(where, "mode", mode, "must be 'grid' or 'random'")
    axes = [a for a in SWEEP_AXES if a in sweep]
    if not axes:
        _fail(where.rstrip("."), "", sweep, f"names no axis; axes: {', '.join(SWEEP_AXES)}")
    knots = sweep.get("knots", 1)
    if isinstance(knots, bool) or not isinstance(knots, int) or knots < 1 or (mode == "grid" and knots != 1):
        _fail(where, "knots", knots, "must be a positive integer (random mode; a grid's values are constants)")
    for axis in axes:
        values = sweep[axis]
        if not isinstance(values, list) or not values:
            _fail(where, axis, values, "must be a non-empty list")
        if axis == "reference":
            if not all(isinstance(v, dict) and "kind" in v for v in values):
                _fail(where, axis, values, "must be a list of reference tables with a 'kind'")
        elif not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            _fail(where, axis, values, "must be a list of numbers")
        elif mode == "random" and (len(values) != 2 or values[0] > values[1]):
            _fail(where, axis, values, "in random mode must be a range [lo, hi] with lo <= hi")
        if axis == "offset" and any(abs(v) >= 1 for v in values):
            _fail(where, axis, values, "is a fraction of the lane half-width: each value must lie in (-1, 1)")
        if axis == "input_delay" and not all(isinstance(v, int) and v >= 0 for v in values):
            _fail(where, axis, values, "must be whole numbers of steps >= 0")
    if mode == "grid":
        if "draws" in sweep:
            _fail(where, "draws", sweep["draws"], "only applies to mode = 'random'")
        grid = [()]
        for axis in axes:
            grid = [g + ((axis, v),) for g in grid for v in sweep[axis]]
        return grid
    n = sweep.get("draws")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        _fail(where, "draws", n, "random mode needs a positive integer number of draws")
    out = []
    for j in range(n):
        rng = np.random.default_rng([suite_seed, _word(scenario_id), j, SWEEP_STREAM])
        draw = []
        for axis in axes:
            values = sweep[axis]
            if axis == "reference":
                draw.append((axis, values[int(rng.integers(len(values)))]))
            elif axis == "input_delay":
                draw.append((axis, int(rng.integers(values[0], values[1] + 1))))
            elif axis in PROFILE_AXES and knots > 1:
                draw.append((axis, tuple(float(v) for v in rng.uniform(values[0], values[1], knots))))
            else:
                draw.append((axis, float(rng.uniform(values[0], values[1]))))
        out.append(tuple(draw))
    return out


def draw_spec(base: dict, draw: dict) -> dict:
    """The resolved scenario spec of one draw of a scenario row ``base`` (raw or resolved, with its id)."""
    return _scenario({**_apply_draw(base, draw), "id": base["id"]}, "")


def _profile(base, dv, dw) -> list:
    """The disturbance knots with their v or w components replaced by a draw's (scalars or K values)."""
    knots = np.array(base, dtype=float).reshape(-1, 2)
    k = max(np.size(v) for v in (dv, dw) if v is not None)
    if len(knots) not in (1, k):
        raise ConfigError("disturbance", base, f"has {len(knots)} knots but the sweep draws {k}")
    knots = np.repeat(knots, k // len(knots), axis=0)
    for col, value in ((0, dv), (1, dw)):
        if value is not None:
            knots[:, col] = value
    return knots.tolist()


def _apply_draw(base: dict, draw: dict) -> dict:
    """The raw scenario spec of one draw (see SWEEP_AXES for the meaning of each axis)."""
    spec = dict(base)
    if "reference" in draw:
        spec["reference"] = draw["reference"]
    if "lane_half_width" in draw:
        spec["lane_half_width"] = draw["lane_half_width"]
    if "noise_scale" in draw:
        spec["noise_std"] = [draw["noise_scale"] * s for s in base.get("noise_std", (0.0, 0.0, 0.0))]
    if "disturbance_v" in draw or "disturbance_w" in draw:
        spec["disturbance"] = _profile(base.get("disturbance", (0.0, 0.0)), draw.get("disturbance_v"),
                                       draw.get("disturbance_w"))
    if "disturbance_scale" in draw:
        spec["disturbance"] = (draw["disturbance_scale"] * np.asarray(spec.get("disturbance", (0.0, 0.0)),
                                                                      dtype=float)).tolist()
    if "k_v" in draw or "k_w" in draw:
        gain = base.get("actuator_gain", (1.0, 1.0))
        spec["actuator_gain"] = [draw.get("k_v", gain[0]), draw.get("k_w", gain[1])]
    if "input_delay" in draw:
        spec["input_delay"] = draw["input_delay"]
    if "offset" in draw or "heading" in draw:
        ref_spec = dict(spec["reference"])
        ref = make_reference(ref_spec.pop("kind"), **ref_spec)
        xd, yd, thd = ref.state(0.0)
        d = draw.get("offset", 0.0) * spec["lane_half_width"]
        spec["x0"] = [xd - d * math.sin(thd), yd + d * math.cos(thd), thd + draw.get("heading", 0.0)]
    return spec


def _seeds(value) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            _fail("", "seeds", value, "a count must be at least 1")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
        if len(set(value)) != len(value):
            _fail("", "seeds", value, "has repeated seeds")
        return tuple(value)
    _fail("", "seeds", value, "must be a count n (seeds 0..n-1) or a non-empty list of non-negative integers")


def _unique_rows(data: dict, key: str, resolve, expand=None) -> list[tuple[str, dict]]:
    """(id, resolved spec) per row, in file order; ``expand(where, row)`` turns one row into several."""
    rows = data.get(key)
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        _fail("", key, rows, f"needs at least one [[{key}]] table")
    out, seen = [], set()
    for i, row in enumerate(rows):
        rid = row.get("id")
        where = f"{key}[{i}]."
        if not isinstance(rid, str) or not rid:
            _fail(where, "id", rid, "must be a non-empty string")
        for sub in (expand(f'{key}[{i}] (id "{rid}").', row) if expand else [row]):
            if sub["id"] in seen:
                _fail(where, "id", sub["id"], "is used twice")
            seen.add(sub["id"])
            out.append((sub["id"], resolve(f'{key}[{i}] (id "{sub["id"]}").', sub)))
    return out


def _label(value) -> str:
    """A swept value as it appears in a row id: repr of numbers, true/false, strings as is, JSON otherwise."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return value if isinstance(value, str) else repr(value)
    return json.dumps(value, separators=(",", ":"))


def _controller_sweep(where: str, row: dict) -> list[dict]:
    """A ``[[controllers]]`` row with ``sweep = { field = [values], ... }``: one row per point of the grid
    (Cartesian product, fields in the order written), id ``ID[field=value,field=value]``, the row's other
    fields shared. A row without ``sweep`` is itself."""
    if "sweep" not in row:
        return [row]
    sweep = row["sweep"]
    if not isinstance(sweep, dict) or not sweep:
        _fail(where, "sweep", sweep, "must be a non-empty table of config fields, each a list of values")
    for field, values in sweep.items():
        if field in ("id", "kind", "sweep"):
            _fail(where + "sweep.", field, values, "cannot be swept (sweep config fields)")
        if field in row:
            _fail(where + "sweep.", field, values, "is also set on the row: set it in one place")
        if not isinstance(values, list) or not values:
            _fail(where + "sweep.", field, values, "must be a non-empty list of values")
        labels = [_label(v) for v in values]
        if len(set(labels)) != len(labels):
            _fail(where + "sweep.", field, values, "has repeated values")
    base = {k: v for k, v in row.items() if k != "sweep"}
    grid = [()]
    for field, values in sweep.items():
        grid = [g + ((field, v),) for g in grid for v in values]
    return [{**base, **dict(point), "id": f"{row['id']}[{','.join(f'{f}={_label(v)}' for f, v in point)}]"}
            for point in grid]


def _scenario(row: dict, where: str) -> dict:
    """Validate a scenario row by building it; return its resolved spec (all defaults filled in)."""
    check_keys(row, SCENARIO_KEYS, where)
    for key in ("reference", "lane_half_width", "x0", "limits"):
        if key not in row:
            _fail(where, key, None, "is required")
    ref = row["reference"]
    if not isinstance(ref, dict) or not isinstance(ref.get("kind"), str):
        _fail(where, "reference", ref, "must be a table with a 'kind' (a reference name, see `lanebench list`)")
    limits = row["limits"]
    if not isinstance(limits, dict):
        _fail(where, "limits", limits, "must be a table with v_max and w_max (and optionally v_min, w_min)")
    check_keys(limits, LIMIT_KEYS, where + "limits.")
    try:
        scenario = Scenario.from_spec({k: v for k, v in row.items() if k != "id"})
    except ConfigError as exc:
        raise ConfigError(where + exc.field, exc.value, exc.reason) from None
    except UnknownNameError as exc:  # the reference kind
        raise ConfigError(where + "reference.kind", exc.name, str(exc)) from None
    return scenario.to_spec()


def build_controller(spec: dict):
    """The controller of a resolved controller spec (``kind`` and its config keys)."""
    return controllers.make(spec["kind"], **{k: v for k, v in spec.items() if k != "kind"})


def _check_pairs(scenarios: list, rows: list[tuple[str, dict]]) -> None:
    """Refuse a controller row that cannot work on a scenario case (``Controller.check``).

    Checked once per distinct Problem (x0, noise and disturbance are not part of it).
    """
    built = [build_controller(spec) for _, spec in rows]
    for sid, (_, cases) in scenarios:
        distinct = {json.dumps([case.spec[k] for k in PROBLEM_KEYS], sort_keys=True): case for case in cases}
        for case in distinct.values():
            problem = Problem.from_scenario(Scenario.from_spec(case.spec))
            for i, ((cid, _), ctrl) in enumerate(zip(rows, built)):
                try:
                    ctrl.check(problem)
                    ctrl.trigger.check(problem)
                except ConfigError as exc:
                    draw = f", sweep draw {case.index} {dict(case.draw)}" if case.draw else ""
                    raise ConfigError(f'controllers[{i}] (id "{cid}").{exc.field}', exc.value,
                                      f'{exc.reason} (scenario "{sid}"{draw})') from None


def _controller(where: str, row: dict) -> dict:
    params = {k: v for k, v in row.items() if k not in ("id", "kind")}
    kind = row.get("kind")
    if not isinstance(kind, str):
        _fail(where, "kind", kind, 'must name a registered controller (see `lanebench list`) or a "module:Class"')
    try:
        return controllers.make(kind, **params).resolved()
    except ConfigError as exc:
        raise ConfigError(where + exc.field, exc.value, exc.reason) from None
    except UnknownNameError as exc:
        field, value = ("trigger.kind", exc.name) if exc.what == "trigger kind" else ("kind", kind)
        raise ConfigError(where + field, value, str(exc)) from None
    except PluginError as exc:
        raise ConfigError(where + "kind", kind, str(exc).splitlines()[0]) from None

