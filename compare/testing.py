"""Conformance kit: the checks every controller, built-in or plugin, must pass.

``check_controller(cls)`` raises ``ConformanceError`` (an AssertionError) naming the failed
check; the test suite runs it over every registered controller, and plugin authors can
call it in their own tests. Its closed loop is the engine itself (``compare.simulate``), so a
controller is checked under exactly the rules it will run under; that is why the kit lives in
``compare`` and not in ``controllers`` (which may not import ``compare``).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from lanebench.compare.simulate import Trace, simulate
from lanebench.controllers.base import Controller
from lanebench.controllers.registry import is_path
from lanebench.plants import Ellipse, Limits, Scenario
from lanebench.plants.errors import ConfigError, LanebenchError


class ConformanceError(LanebenchError, AssertionError):
    """A controller broke the Controller contract."""


def kit_scenario() -> Scenario:
    """The kit's closed loop: 0.5 s on the paper's ellipse at dt = 1 ms, starting off the reference."""
    return Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.25, 0.05, 1.5), horizon=0.5, dt=1e-3,
                    limits=Limits.symmetric(6.04, 6.04))


def _closed_loop(ctrl: Controller, seed: int) -> Trace:
    """One run of the engine on ``kit_scenario()``; any status but ok is a ConformanceError."""
    trace = simulate(ctrl, kit_scenario(), seed=seed)
    if trace.status != "ok":
        last = trace.message.strip().splitlines()[-1] if trace.message.strip() else ""
        raise ConformanceError(f"{ctrl.name}: the closed loop ended with status {trace.status!r}: {last}")
    return trace


def check_controller(cls: type, params: dict | None = None) -> None:
    """Check ``cls`` (configured with ``params``) against the Controller contract.

    name is snake_case (or a module:Class path); Config is a frozen dataclass; unknown keys raise ConfigError; the
    config round-trips through ``resolved()``; a short closed loop of the engine on the paper's
    ellipse ends with status ok (inputs of shape (2,), finite, nothing raised); the same seed
    gives the same inputs; diagnostics() returns numbers.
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

    first = _closed_loop(ctrl, seed=3)
    second = _closed_loop(cls(**params), seed=3)
    if not np.array_equal(first.u_cmd, second.u_cmd):
        raise ConformanceError(f"{cls.name}: two runs with the same seed gave different inputs")
    diag = ctrl.diagnostics()
    if not isinstance(diag, dict) or not all(isinstance(v, (int, float)) for v in diag.values()):
        raise ConformanceError(f"{cls.name}: diagnostics() must return a dict of numbers, got {diag!r}")
