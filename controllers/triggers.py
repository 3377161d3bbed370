"""When a controller recomputes its input: triggers any controller can be given.

A trigger is told each sample (``sampled``) and asked at every later step whether
the next one is due (``due``). ``t`` is time [s], ``x`` the measured state, and
``u_held`` the input being held. Specs are plain dicts, e.g.
``{"kind": "periodic", "rate_hz": 20}``.
"""

from __future__ import annotations

import math

from lanebench.plants.errors import ConfigError, UnknownNameError, check_number
from lanebench.plants.frames import wrap


class Trigger:
    kind = ""

    def reset(self, problem) -> None:
        """Start of a run on ``problem`` (a controllers.Problem)."""

    def sampled(self, t: float, x) -> None:
        """A control update happened at time t [s] on the measured state x."""

    def due(self, t: float, x, u_held) -> bool:
        raise NotImplementedError

    def spec(self) -> dict:
        return {"kind": self.kind}


class EveryStep(Trigger):
    """Update at every simulation step: continuous feedback at 1/dt."""

    kind = "every_step"

    def due(self, t, x, u_held) -> bool:
        return True


class Periodic(Trigger):
    """Update every 1/rate_hz seconds, rounded to whole simulation steps."""

    kind = "periodic"

    def __init__(self, rate_hz: float):
        self.rate_hz = check_number("trigger.rate_hz", rate_hz, "positive", "Hz")

    def reset(self, problem):
        self._every = max(1, round(1.0 / (self.rate_hz * problem.dt)))
        self._count = 0

    def sampled(self, t, x):
        self._count = 0

    def due(self, t, x, u_held) -> bool:
        self._count += 1
        return self._count >= self._every

    def spec(self):
        return {"kind": self.kind, "rate_hz": self.rate_hz}


class StateError(Trigger):
    """Relative error rule: update when ||x - x_k|| >= sigma ||e(t)|| + eps.

    x_k is the state at the last sample and e = x - zeta_d(t) the tracking error
    (heading wrapped to (-pi, pi]); the classical relative-threshold rule in tracking
    coordinates, with eps [m, rad] excluding Zeno behaviour.
    """

    kind = "state_error"

    def __init__(self, sigma: float = 0.05, eps: float = 0.01):
        for name, value in (("sigma", sigma), ("eps", eps)):
            check_number(f"trigger.{name}", value, "non-negative")
        if sigma == 0 and eps == 0:
            raise ConfigError("trigger.eps", eps, "sigma and eps cannot both be zero (Zeno)")
        self.sigma, self.eps = float(sigma), float(eps)

    def reset(self, problem):
        self._reference = problem.reference

    def sampled(self, t, x):
        self._xk = (x[0], x[1], x[2])

    def due(self, t, x, u_held) -> bool:
        a, b, c = self._xk
        gap = math.sqrt((x[0] - a) ** 2 + (x[1] - b) ** 2 + (x[2] - c) ** 2)
        xd, yd, thd = self._reference.state(t)
        eth = wrap(x[2] - thd)
        err = math.sqrt((x[0] - xd) ** 2 + (x[1] - yd) ** 2 + eth * eth)
        return gap >= self.sigma * err + self.eps

    def spec(self):
        return {"kind": self.kind, "sigma": self.sigma, "eps": self.eps}


TRIGGERS = {cls.kind: cls for cls in (EveryStep, Periodic, StateError)}


def make_trigger(spec) -> Trigger:
    """A Trigger from a Trigger (returned as is) or a spec dict with ``kind``."""
    if isinstance(spec, Trigger):
        return spec
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ConfigError("trigger", spec, "must be a table with a 'kind' (every_step, periodic, state_error)")
    params = dict(spec)
    kind = params.pop("kind")
    if kind not in TRIGGERS:
        raise UnknownNameError("trigger kind", kind, list(TRIGGERS))
    try:
        return TRIGGERS[kind](**params)
    except TypeError as exc:
        raise ConfigError("trigger", spec, f"bad parameters for {kind}: {exc}") from None
