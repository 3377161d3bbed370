"""A controller that wraps any callable policy, observation -> action (a trained RL policy, a fitted law).

The observation is ``observe(problem, t, x)``, the same function the Gymnasium environment
(``lanebench.gym.LaneEnv``) returns, so a policy trained there is benchmarked here with the same
suites, triggers and tables as every other controller. Eight float64 numbers, ``OBSERVATION``:

  0-2  e_along [m], e_cross [m], e_heading [rad]: the tracking error in the reference frame
       (``frames.frame_error`` of the measured state against zeta_d(t); e_heading in [-pi, pi])
  3    lane_offset [m]: signed distance of the measured position to the path (geometric lane, + left)
  4    lane_margin [m]: r_hw - |lane_offset| (negative outside the lane)
  5-6  v_d [m/s], w_d [rad/s]: the reference feedforward u_ss(t) (eq. 5)
  7    phase [s]: t mod the reference's period, in [0, period)

The action is (v [m/s], w [rad/s]) (``action = "physical"``), or a point of [-1, 1]^2 mapped affinely
onto the actuator box (``"normalized"``); either way the engine clips the input to the box.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.registry import register
from lanebench.plants import Limits
from lanebench.plants.errors import ConfigError
from lanebench.plants.frames import frame_error
from lanebench.plants.plugins import import_object, is_path

OBSERVATION = ("e_along", "e_cross", "e_heading", "lane_offset", "lane_margin", "v_d", "w_d", "phase")
"""Names of the observation's entries, in order."""


def observe(problem: Problem, t: float, x) -> np.ndarray:
    """The observation (``OBSERVATION``, shape (8,), float64) of the measured state x = (x, y, theta) at t [s]."""
    ref = problem.reference
    e_along, e_cross, e_heading = frame_error(x, ref.state(t))
    d = problem.lane.offset(x, t, "geometric")
    v_d, w_d = ref.feedforward(t)
    return np.array([e_along, e_cross, e_heading, d, problem.lane.half_width - abs(d), v_d, w_d, t % ref.period])


def to_input(action, limits: Limits, normalized: bool) -> tuple[float, float]:
    """The input (v [m/s], w [rad/s]) of an action: two numbers, physical or normalised onto the box.

    Raises ValueError for anything but two real numbers (a batch of one, (1, 2), is refused too)."""
    a = np.asarray(action)
    if a.shape != (2,) or a.dtype.kind not in "fiu":
        raise ValueError(f"the policy returned {action!r}; expected two real numbers (v, w), shape (2,)")
    v, w = float(a[0]), float(a[1])
    if normalized:
        v = limits.v_min + 0.5 * (v + 1.0) * (limits.v_max - limits.v_min)
        w = limits.w_min + 0.5 * (w + 1.0) * (limits.w_max - limits.w_min)
    return v, w


def feedforward(obs) -> tuple[float, float]:
    """The open-loop policy u = u_ss(t) = (v_d, w_d): a baseline, and the smallest example of a policy."""
    return obs[5], obs[6]


def load_policy(policy, params: dict | None):
    """The callable of a ``Policy`` config: ``policy`` itself or the object at its import path, or, with
    ``params``, what that factory returns for ``**params``. Raises ConfigError naming the field."""
    target = policy
    if isinstance(policy, str):
        if not is_path(policy):
            raise ConfigError("policy", policy, 'must be an import path "package.module:function" or a callable')
        try:
            target = import_object(policy)
        except Exception as exc:
            raise ConfigError("policy", policy, f"cannot be imported: {type(exc).__name__}: {exc}") from None
    if not callable(target):
        raise ConfigError("policy", policy, "is not callable")
    if params is None:
        return target
    try:
        built = target(**params)
    except Exception as exc:
        raise ConfigError("policy_params", params, f"{policy!r}(**policy_params) raised "
                          f"{type(exc).__name__}: {exc}") from None
    if not callable(built):
        raise ConfigError("policy_params", params, f"{policy!r}(**policy_params) returned {built!r}, not a callable")
    return built


@register("policy")
class Policy(Controller):
    """u = policy(observe(problem, t, x)): any callable observation -> action as a controller."""

    @dataclass(frozen=True)
    class Config:
        """policy: an import path ``"package.module:function"`` (suite files) or, in code, any callable;
        policy_params: when given (a table, possibly empty), ``policy`` names a factory, called once per
        run as ``factory(**policy_params)``, that returns the callable (e.g. one that loads weights);
        action: ``physical`` (v [m/s], w [rad/s]) or ``normalized`` ([-1, 1]^2 onto the box)."""

        policy: str | Callable
        policy_params: dict | None = None
        action: Literal["physical", "normalized"] = "physical"

        def __post_init__(self):
            load_policy(self.policy, self.policy_params)  # a bad path or factory is refused when the suite loads

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        self._policy = load_policy(cfg.policy, cfg.policy_params)
        self._normalized = cfg.action == "normalized"

    def update(self, t, x):
        return to_input(self._policy(observe(self.problem, t, x)), self.problem.limits, self._normalized)

    def code_classes(self) -> tuple[type, ...]:
        """This class and the policy's own code (its function or class), so that editing it reruns the runs."""
        target = self.config.policy
        if isinstance(target, str):
            target = import_object(target)
        if not isinstance(target, (type, types.FunctionType)):
            target = type(target)  # a callable instance: its class's module is its code
        return (type(self), target)
