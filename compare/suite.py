"""Suites: TOML files of scenarios x controllers x seeds, validated and expanded into runs.

A malformed file raises SuiteError naming the file, the field and the bad value.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import controllers
from plants import Limits, Scenario, make_reference
from plants.errors import ConfigError, LanebenchError, UnknownNameError, did_you_mean

RESULT_FORMAT = 1  # bump when the meaning of a run's files changes: it is part of every run id
SUITE_KEYS = ("name", "description", "seeds", "scenario_defaults", "scenarios", "controllers")
SCENARIO_KEYS = ("id", "reference", "lane_half_width", "x0", "horizon", "dt", "limits", "noise_std",
                 "disturbance", "allow_outside_start")
LIMIT_KEYS = ("v_min", "v_max", "w_min", "w_max")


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

    @property
    def run_id(self) -> str:
        """Hash of the canonical resolved config and the result format."""
        blob = json.dumps({"format": RESULT_FORMAT, "scenario_id": self.scenario_id, "scenario": self.scenario,
                           "controller_id": self.controller_id, "controller": self.controller,
                           "seed": self.seed}, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Suite:
    name: str
    path: str
    seeds: tuple[int, ...]
    scenarios: tuple[tuple[str, dict], ...]  # (id, resolved scenario spec)
    controllers: tuple[tuple[str, dict], ...]  # (id, resolved controller spec)

    def runs(self) -> list[RunSpec]:
        """Every run, scenario-major then controller then seed: a deterministic order."""
        return [RunSpec(self.name, sid, sspec, cid, cspec, seed)
                for sid, sspec in self.scenarios for cid, cspec in self.controllers for seed in self.seeds]


def shipped_suites() -> dict[str, Path]:
    """Suites shipped in ``bench/suites`` by name."""
    folder = resources.files("bench") / "suites"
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


def load_suite(name_or_path: str, seeds: int | None = None) -> Suite:
    """Parse, validate and resolve a suite; ``seeds`` overrides its seeds with 0..seeds-1."""
    path = resolve_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SuiteError(f"{path}: not valid TOML: {exc}") from None
    try:
        return _resolve(data, path, seeds)
    except (ConfigError, UnknownNameError) as exc:
        raise SuiteError(f"{path}: {exc}") from None


def _fail(where: str, field: str, value, reason: str):
    raise ConfigError(f"{where}{field}", value, reason)


def _check_keys(where: str, table: dict, known) -> None:
    for key in table:
        if key not in known:
            _fail(where, key, table[key], f"unknown key{did_you_mean(key, list(known))}; known: {', '.join(known)}")


def _check_finite(where: str, value) -> None:
    """Reject NaN and Inf anywhere in the file (TOML allows nan and inf literals)."""
    if isinstance(value, float) and not math.isfinite(value):
        _fail(where, "", value, "must be finite (no NaN or Inf)")
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        _check_finite(f"{where}.{key}" if where else str(key), item)


def _resolve(data: dict, path: Path, seeds_override: int | None) -> Suite:
    _check_finite("", data)
    _check_keys("", data, SUITE_KEYS)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        _fail("", "name", name, "must be a non-empty string")
    seeds = _seeds(data.get("seeds", 1) if seeds_override is None else seeds_override)
    defaults = data.get("scenario_defaults", {})
    if not isinstance(defaults, dict):
        _fail("", "scenario_defaults", defaults, "must be a table")
    _check_keys("scenario_defaults.", defaults, [k for k in SCENARIO_KEYS if k != "id"])
    scenarios = _unique_rows(data, "scenarios", lambda where, row: _scenario({**defaults, **row}, where))
    rows = _unique_rows(data, "controllers", _controller)
    return Suite(name, str(path), seeds, tuple(scenarios), tuple(rows))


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


def _unique_rows(data: dict, key: str, resolve) -> list[tuple[str, dict]]:
    rows = data.get(key)
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        _fail("", key, rows, f"needs at least one [[{key}]] table")
    out, seen = [], set()
    for i, row in enumerate(rows):
        rid = row.get("id")
        where = f"{key}[{i}]."
        if not isinstance(rid, str) or not rid:
            _fail(where, "id", rid, "must be a non-empty string")
        if rid in seen:
            _fail(where, "id", rid, "is used twice")
        seen.add(rid)
        out.append((rid, resolve(f'{key}[{i}] (id "{rid}").', row)))
    return out


def _scenario(row: dict, where: str) -> dict:
    """Validate a scenario row by building it; return its resolved spec (all defaults filled in)."""
    _check_keys(where, row, SCENARIO_KEYS)
    for key in ("reference", "lane_half_width", "x0", "limits"):
        if key not in row:
            _fail(where, key, None, "is required")
    ref = row["reference"]
    if not isinstance(ref, dict) or "kind" not in ref:
        _fail(where, "reference", ref, "must be a table with a 'kind'")
    limits = row["limits"]
    if not isinstance(limits, dict):
        _fail(where, "limits", limits, "must be a table with v_max and w_max (and optionally v_min, w_min)")
    _check_keys(where + "limits.", limits, LIMIT_KEYS)
    try:
        scenario = build_scenario({k: v for k, v in row.items() if k != "id"})
    except ConfigError as exc:
        raise ConfigError(where + exc.field, exc.value, exc.reason) from None
    return scenario_spec(scenario)


def build_scenario(spec: dict) -> Scenario:
    """A Scenario from a (resolved or raw) scenario spec without ``id``."""
    spec = dict(spec)
    ref = dict(spec.pop("reference"))
    lim = dict(spec.pop("limits"))
    for key in ("v_max", "w_max"):
        if key not in lim:
            raise ConfigError(f"limits.{key}", None, "is required")
    neg = lambda v: -v if isinstance(v, (int, float)) and not isinstance(v, bool) else v  # noqa: E731
    limits = Limits(lim.get("v_min", neg(lim["v_max"])), lim["v_max"], lim.get("w_min", neg(lim["w_max"])), lim["w_max"])
    return Scenario(reference=make_reference(ref.pop("kind"), **ref), limits=limits, **spec)


def scenario_spec(s: Scenario) -> dict:
    """The resolved, JSON-friendly spec of a scenario (``build_scenario`` inverts it)."""
    lim = s.limits
    return {"reference": s.reference.params(), "lane_half_width": s.lane_half_width, "x0": list(s.x0),
            "horizon": s.horizon, "dt": s.dt,
            "limits": {"v_min": lim.v_min, "v_max": lim.v_max, "w_min": lim.w_min, "w_max": lim.w_max},
            "noise_std": list(s.noise_std), "disturbance": list(s.disturbance),
            "allow_outside_start": s.allow_outside_start}


def _controller(where: str, row: dict) -> dict:
    params = {k: v for k, v in row.items() if k not in ("id", "kind")}
    kind = row.get("kind")
    if not isinstance(kind, str):
        _fail(where, "kind", kind, "must name a registered controller (see `lanebench list`)")
    try:
        return controllers.make(kind, **params).resolved()
    except ConfigError as exc:
        raise ConfigError(where + exc.field, exc.value, exc.reason) from None
    except UnknownNameError as exc:
        raise ConfigError(where + "kind", kind, str(exc)) from None

