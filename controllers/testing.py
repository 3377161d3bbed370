"""Conformance kit: the checks every controller, built-in or plugin, must pass.

``check_controller(cls)`` raises ``ConformanceError`` (an AssertionError) naming the failed
check; the test suite runs it over every registered controller, and plugin authors can
call it in their own tests.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.registry import is_path
from lanebench.plants import Ellipse, Limits, Scenario
from lanebench.plants.errors import ConfigError, LanebenchError


class ConformanceError(LanebenchError, AssertionError):
    """A controller broke the Controller contract."""


def _problem() -> tuple[Problem, tuple[float, float, float]]:
    scenario = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.25, 0.05, 1.5), horizon=0.5, dt=1e-3,
                        limits=Limits.symmetric(6.04, 6.04))
    return Problem.from_scenario(scenario), scenario.x0


def _closed_loop(ctrl: Controller, problem: Problem, x0, seed: int, steps: int = 500) -> np.ndarray:
    """A bare closed loop (no compare engine): the commanded inputs at every step."""
    ctrl.reset(problem, seed=seed)
    x, u = tuple(x0), None
    out = []
    for k in range(steps):
        t = k * problem.dt
        if k == 0 or ctrl.due(t, x, u):
            u = ctrl.sample(t, x)
            if np.shape(u) != (2,):
                raise ConformanceError(f"{ctrl.name}: update() returned shape {np.shape(u)}, expected (2,)")
            u = (float(u[0]), float(u[1]))
            if not all(math.isfinite(c) for c in u):
                raise ConformanceError(f"{ctrl.name}: update() returned a non-finite input {u} at t = {t}")
        v, w = problem.limits.clip(*u)
        x = problem.model.step(*x, v, w, problem.dt)
        ctrl.advance(t, x, (v, w), problem.dt)
        out.append(u)
    return np.array(out)


def check_controller(cls: type, params: dict | None = None) -> None:
    """Check ``cls`` (configured with ``params``) against the Controller contract.

    name is snake_case (or a module:Class path); Config is a frozen dataclass; unknown keys raise ConfigError; the
    config round-trips through ``resolved()``; inputs have shape (2,) and are finite over a
    short closed loop on the paper's ellipse; the same seed gives the same inputs;
    diagnostics() returns numbers.
    """
    params = dict(params or {})
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ConformanceError(f"{cls!r} is not a Controller subclass")
    if not (re.match(r"^[a-z][a-z0-9_]*$", cls.name) or is_path(cls.name)):
        raise ConformanceError(f"{cls.__name__}.name = {cls.name!r} is neither snake_case nor a module:Class path")
    if not (dataclasses.is_dataclass(cls.Config) and cls.Config.__dataclass_params__.frozen):
        raise ConformanceError(f"{cls.name}: Config must be a frozen dataclass")
    try:
        cls(**params, no_such_key_xyz=1)
    except ConfigError:
        pass
    else:
        raise ConformanceError(f"{cls.name}: an unknown config key was accepted")

    ctrl = cls(**params)
    spec = ctrl.resolved()
    again = cls(**{k: v for k, v in spec.items() if k != "kind"})
    if again.config != ctrl.config or again.resolved() != spec:
        raise ConformanceError(f"{cls.name}: config does not round-trip through resolved(): {spec}")

    problem, x0 = _problem()
    first = _closed_loop(ctrl, problem, x0, seed=3)
    second = _closed_loop(cls(**params), problem, x0, seed=3)
    if not np.array_equal(first, second):
        raise ConformanceError(f"{cls.name}: two runs with the same seed gave different inputs")
    diag = ctrl.diagnostics()
    if not isinstance(diag, dict) or not all(isinstance(v, (int, float)) for v in diag.values()):
        raise ConformanceError(f"{cls.name}: diagnostics() must return a dict of numbers, got {diag!r}")
