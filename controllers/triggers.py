"""When a controller recomputes its input: triggers any controller can be given.

A trigger is told each sample (``sampled``) and asked at every later step whether
the next one is due (``due``). ``t`` is time [s], ``x`` the measured state, and
``u_held`` the input being held. Specs are plain dicts, e.g.
``{"kind": "periodic", "rate_hz": 20}``.
"""

from __future__ import annotations

import inspect
import math

from lanebench.plants.errors import ConfigError, UnknownNameError, check_keys, check_number
from lanebench.plants.frames import wrap


class Trigger:
    kind = ""

    def check(self, problem) -> None:
        """Raise ConfigError if this trigger cannot work on ``problem`` (checked at suite load and reset)."""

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

    def check(self, problem):
        """A rate above 1/dt cannot be met (the loop samples once per step): refused, never run every step."""
        if self.rate_hz * problem.dt > 1.0 + 1e-9:
            raise ConfigError("trigger.rate_hz", self.rate_hz, f"is above 1/dt = {1.0 / problem.dt:g} Hz "
                              f"(dt = {problem.dt} s); use trigger = {{ kind = \"every_step\" }} to update every step")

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


class SafetyEvent(StateError):
    """Safety-aware event rule of a CBF-QP filter (``cbf_qp``; e.g. row ``lqr_cbf_qp_et``), after the
    input-to-state-safe event triggering of Taylor, Ong, Cortes and Ames (2020).

    The filter solves its QP with the CBF row tightened by ``margin`` [m/s]: psi(t_k) >= margin when no
    slack is used, where psi(t) = L_g h(x(t)) u_held + eta(h(x(t))) + dh/dt is the CBF condition of the held
    input at the current state. An update is due when psi(t) <= 0 (the held input no longer certifies
    h' >= -eta(h)) or when the relative state error rule of StateError (sigma, eps) fires (performance).
    Between events psi >= 0, so the continuous-time guarantee of the every-step filter carries over. Minimum
    inter-event time: psi moves at most L_psi [m/s^2] per second along the closed loop (bounded by the box and
    the barrier's second derivatives), so the safety part waits at least margin / L_psi after an event solved
    without slack, and the state part at least eps / max ||x'||; ``eps > 0`` and ``margin > 0`` exclude Zeno
    behaviour (with slack at an event psi(t_k) may be < 0: then the next step is due).
    Only a filter can use it: it binds its CBF condition at reset (``bind``).
    """

    kind = "safety_event"

    def __init__(self, margin: float = 0.05, sigma: float = 0.1, eps: float = 0.02):
        super().__init__(sigma, eps)
        self.margin = check_number("trigger.margin", margin, "positive", "m/s")
        self._condition = None

    def bind(self, condition) -> None:
        """condition(t, x, u) -> psi [m/s]: the filter's CBF condition of input u at state x."""
        self._condition = condition

    def due(self, t, x, u_held) -> bool:
        if self._condition is None:
            raise ConfigError("trigger.kind", self.kind, "needs a cbf_qp filter (it binds the CBF condition)")
        return self._condition(t, x, u_held) <= 0.0 or super().due(t, x, u_held)

    def spec(self):
        return {**super().spec(), "kind": self.kind, "margin": self.margin}


TRIGGERS = {cls.kind: cls for cls in (EveryStep, Periodic, StateError, SafetyEvent)}


def make_trigger(spec) -> Trigger:
    """A Trigger from a Trigger (returned as is) or a spec dict with ``kind``."""
    if isinstance(spec, Trigger):
        return spec
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ConfigError("trigger", spec, "must be a table with a 'kind' (" + ", ".join(TRIGGERS) + ")")
    params = dict(spec)
    kind = params.pop("kind")
    if kind not in TRIGGERS:
        raise UnknownNameError("trigger kind", str(kind), list(TRIGGERS))
    cls = TRIGGERS[kind]
    accepted = inspect.signature(cls).parameters
    check_keys(params, accepted, "trigger.", kind)
    missing = [name for name, p in accepted.items() if p.default is inspect.Parameter.empty and name not in params]
    if missing:
        raise ConfigError(f"trigger.{missing[0]}", None, f"is required by a {kind} trigger")
    return cls(**params)
