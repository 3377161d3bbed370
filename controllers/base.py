"""The Controller interface every controller, built-in or plugin, implements."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from lanebench.controllers.config import build_config, config_dict
from lanebench.controllers.triggers import EveryStep, Trigger, make_trigger
from lanebench.plants import Lane, Limits, Reference, Unicycle
from lanebench.plants.errors import ConfigError


@dataclass(frozen=True)
class Problem:
    """What a controller may know: the model, reference, lane, step and limits; never the simulator.

    dt: simulation step [s]; horizon: run length [s]; mismatch_bound: ubar of eq. 14; steps: N = horizon / dt.
    """

    model: Unicycle
    reference: Reference
    lane: Lane
    dt: float
    horizon: float
    limits: Limits
    mismatch_bound: tuple[float, float]
    steps: int

    @classmethod
    def from_scenario(cls, scenario) -> "Problem":
        return cls(scenario.model, scenario.reference, scenario.lane, scenario.dt, scenario.horizon,
                   scenario.limits, tuple(float(u) for u in scenario.mismatch_bound()), scenario.steps)


@dataclass(frozen=True)
class NoConfig:
    """Config of a controller without parameters."""


class _PathName:
    """``name`` of a class the registry has not named: its import path ``module:Class``."""

    def __get__(self, obj, cls) -> str:
        return f"{cls.__module__}:{cls.__qualname__}"


def own_name(cls: type) -> str | None:
    """The name a class sets itself (in its body or through the registry), or None."""
    name = vars(cls).get("name")
    return name if isinstance(name, str) else None


class Controller(abc.ABC):
    """One instance per run. The engine calls, in order:

    ``reset(problem, seed=...)`` once; then ``sample(t, x)`` at k = 0 and at every
    step where ``due(t, x, u_held)`` is true, and ``advance(t, x, u_applied, dt)``
    after every step. ``x`` is the measured state (x [m], y [m], theta [rad]) as a
    tuple of floats: cheaper than an array on the per-step path, and ``np.asarray``
    turns it into one where a controller wants that.

    Subclasses set ``Config`` (a frozen dataclass; required fields have no default) and
    implement ``update``. ``name`` (the registry key) is set by the registry; until then it is
    the class's ``module:Class`` path. ``check`` refuses a scenario the configuration cannot
    work on; ``default_trigger()`` gives the trigger spec used when none is configured (it may
    read the config).
    """

    name: ClassVar[str] = _PathName()  # type: ignore[assignment]  # a str on every class
    Config: ClassVar[type] = NoConfig

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in vars(cls):  # never inherit a registered parent's name
            cls.name = _PathName()

    def __init__(self, config=None, *, trigger: dict | Trigger | None = None, **params):
        if config is not None and params:
            raise ConfigError(next(iter(params)), params[next(iter(params))], "give either config or keys, not both")
        if config is None:
            config = build_config(self.Config, params, where=self.name)
        elif not isinstance(config, self.Config):
            raise ConfigError("config", config, f"must be a {self.Config.__name__}")
        self.config = config
        default = self.default_trigger()
        if default is None and trigger is not None:
            raise ConfigError("trigger", trigger, f"is not used: {self.name} decides its own updates with this config")
        self.trigger = make_trigger(trigger if trigger is not None else default if default is not None else EveryStep())

    def default_trigger(self) -> dict | None:
        """The trigger spec when none is configured (``self.config`` is set): every step by default.

        None: the controller's own ``due`` decides (a configured trigger is refused, ``resolved()`` has
        none, and ``self.trigger`` is an every-step placeholder that is told of samples, never asked)."""
        return {"kind": "every_step"}

    def resolved(self) -> dict:
        """Everything that defines this controller: name, config and trigger, as plain data."""
        out = {"kind": self.name, **config_dict(self.config)}
        if self.default_trigger() is not None:
            out["trigger"] = self.trigger.spec()
        return out

    def check(self, problem: Problem) -> None:
        """Raise ConfigError (field, value, reason) if this configuration cannot work on ``problem``.

        Called for every scenario of a suite when it is loaded, and by ``reset``.
        """

    def reset(self, problem: Problem, *, seed: int) -> None:
        """Prepare a run: check the problem, store it, build solvers, seed the RNG. Call super().reset()."""
        self.check(problem)
        self.trigger.check(problem)
        self.problem = problem
        self.rng = np.random.default_rng(seed)
        self.trigger.reset(problem)

    @abc.abstractmethod
    def update(self, t: float, x) -> tuple[float, float]:
        """One control update: the commanded input (v [m/s], w [rad/s]) at time t [s].

        Built-ins return a tuple of two floats; the engine accepts any length-2 sequence of numbers."""

    def sample(self, t: float, x) -> tuple[float, float]:
        """Run ``update`` and tell the trigger; what the engine calls at each sample."""
        u = self.update(t, x)
        self.trigger.sampled(t, x)
        return u

    def due(self, t: float, x, u_held) -> bool:
        """Whether a control update is due at time t [s]; the configured trigger decides."""
        return self.trigger.due(t, x, u_held)

    def advance(self, t: float, x, u_applied, dt: float) -> None:
        """Called after each step [t, t + dt] with the input the plant received (learning, integrals)."""

    def diagnostics(self) -> dict[str, float]:
        """Per-run extras (fallbacks, solver statuses, final weights...), numbers only."""
        return {}

    def code_classes(self) -> tuple[type, ...]:
        """The Controller classes whose code a run of this instance executes: its own, and a wrapper's
        wrapped controllers too (override then). Their modules make up the run's code fingerprint."""
        return (type(self),)

