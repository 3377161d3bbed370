"""python-control controllers in the table: ``from_iosystem(sys)``, or a suite row ``kind = "iosystem"``.

The wrapped system C (a ``control.NonlinearIOSystem`` or ``StateSpace``; a ``TransferFunction`` is
realised as a StateSpace by ``realise``) has 2 outputs y and, by ``inputs``, the signals u_c(t):
  "error": e = (e_x [m], e_y [m], e_th [rad]) = (R(theta_d)' (p - p_d), wrap(theta - theta_d)), the
           reference-frame tracking error the built-in LQR feeds back (3 inputs);
  "state": (x [m], y [m], theta [rad], x_d [m], y_d [m], theta_d [rad], v_d [m/s], w_d [rad/s]), the
           measured state, the reference state and its feedforward u_ss (8 inputs).
Commanded input: u = u_ss(t) + y with ``feedforward`` (so y = -K e is the LQR law u_ss - K e), else u = y.
Time t [s] passed to C's update and output functions is the simulation time (a gain schedule may read it).

States x_c (initial ``x0``, zeros when empty) are C's own:
  continuous (C.dt = 0 or None): x_c' = f(t, x_c, u_c) is integrated in ``advance`` over each step
           [t, t + dt] by one RK4 step with u_c held at its value at t: the plant's RK4 with zero-order hold;
  discrete (C.dt = T > 0, a whole multiple of the scenario's dt): x_c[k+1] = f(t_k, x_c[k], u_c(t_k)) at
           t_k = k T, and the default trigger is periodic at 1/T, so each update reads y[k] = h(t_k, x_c[k], u_c(t_k)).
An update at time t returns y = h(t, x_c(t), u_c(t)); under a sparser trigger the states still evolve at
every step between updates (a continuous controller whose output is sampled and held).

In a suite, ``system = "module:name"`` names a system, or a function that returns one and is called with
the row's ``system_params`` table as keyword arguments; the module is imported like a ``kind = "module:Class"``
row's (sys.path, then the suite file's folder). That module's file enters each run's code fingerprint.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.registry import register
from lanebench.plants.errors import ConfigError
from lanebench.plants.frames import frame_error
from lanebench.plants.plugins import import_object, is_path

INPUTS = {"error": 3, "state": 8}  # number of C's inputs for each input convention


def load_system(system, params: dict):
    """C from a config: a python-control system as given, or the one ``"module:name"`` names (a system or a
    function called with ``params``). Raises ConfigError naming ``system`` (or ``system_params``) and the reason."""
    import control  # here: importing it costs ~1 s, and `lanebench list` loads this module

    if isinstance(system, str):
        if not is_path(system):
            raise ConfigError("system", system, 'must be "module:name" naming a python-control system or a '
                              "function returning one")
        try:
            target = import_object(system)
        except Exception as exc:
            raise ConfigError("system", system, f"cannot be loaded: {_first_line(exc)}") from None
        if isinstance(target, control.InputOutputSystem):
            if params:
                raise ConfigError("system_params", params, f"{system} is a system, not a function: it takes no "
                                  "parameters")
        elif callable(target):
            try:
                target = target(**params)
            except Exception as exc:
                raise ConfigError("system", system, f"raised {_first_line(exc)}") from None
        system = target
    elif params:
        raise ConfigError("system_params", params, "only a system named by a \"module:name\" function takes "
                          "parameters")
    if isinstance(system, control.TransferFunction):
        system = realise(system)
    if not isinstance(system, control.InputOutputSystem):
        raise ConfigError("system", _label(system), "is not a python-control system (NonlinearIOSystem, "
                          "StateSpace or TransferFunction)")
    return system


def realise(tf):
    """A state-space realisation of a (MIMO) ``control.TransferFunction`` without slycot: one SISO
    realisation per entry G_ij, fed input j and summed into output i (not minimal: sum of the entries' orders)."""
    import control

    blocks = control.append(*(control.ss(tf[i, j]) for i in range(tf.noutputs) for j in range(tf.ninputs)))
    n, m = tf.noutputs, tf.ninputs
    fan_in = np.kron(np.ones((n, 1)), np.eye(m))  # (n m) x m: input j to every entry (i, j)
    sum_out = np.kron(np.eye(n), np.ones((1, m)))  # n x (n m): entries (i, *) summed into output i
    return control.ss(blocks.A, blocks.B @ fan_in, sum_out @ blocks.C, sum_out @ blocks.D @ fan_in, tf.dt)


def _label(system) -> str:
    """The system as an error message shows it: its path, or its type (a system's repr has many lines)."""
    return system if isinstance(system, str) else type(system).__name__


def _first_line(exc: Exception) -> str:
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"


@register("iosystem")
class IOSystem(Controller):
    """u = u_ss(t) + y (or y) with y the output of a python-control system C fed back the tracking error."""

    @dataclass(frozen=True)
    class Config:
        """system: "module:name" of a system or of a function returning one (from Python, also the system
        itself); system_params: keyword arguments of that function; inputs: "error" (e, 3) or "state" (state,
        reference, feedforward: 8); feedforward: add u_ss(t) to C's output; x0: C's initial state (empty: zeros)."""

        system: object
        system_params: dict = field(default_factory=dict)
        inputs: Literal["error", "state"] = "error"
        feedforward: bool = True
        x0: tuple[float, ...] = ()

    def __init__(self, config=None, **params):
        super().__init__(config, **params)
        sys, cfg = self.sys, self.config
        if sys.ninputs != INPUTS[cfg.inputs] or sys.noutputs != 2:
            raise ConfigError("system", _label(cfg.system), f"has {sys.ninputs} inputs and {sys.noutputs} outputs; "
                              f'inputs = "{cfg.inputs}" needs {INPUTS[cfg.inputs]} inputs and 2 outputs (v, w)')
        if len(cfg.x0) not in (0, sys.nstates):
            raise ConfigError("x0", list(cfg.x0), f"must have one entry per state of the system ({sys.nstates}) or none")

    @functools.cached_property
    def sys(self):
        """C, loaded from the config on first use (the default trigger, in ``__init__``, reads its sample time)."""
        return load_system(self.config.system, self.config.system_params)

    @property
    def period(self) -> float:
        """C's sample time T [s]; 0 for a continuous-time (or static) system."""
        return float(self.sys.dt) if self.sys.isdtime(strict=True) and self.sys.dt is not True else 0.0

    def default_trigger(self) -> dict:
        """Every step, or periodic at 1/T for a discrete-time system."""
        return {"kind": "periodic", "rate_hz": 1.0 / self.period} if self.period else {"kind": "every_step"}

    def check(self, problem: Problem) -> None:
        if self.sys.dt is True:
            raise ConfigError("system", _label(self.config.system), "is discrete with an unspecified sample "
                              "time (dt=True); give it dt = T [s]")
        ratio = self.period / problem.dt
        if self.period and (round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio):
            raise ConfigError("system", _label(self.config.system), f"sample time {self.period} s is not a whole "
                              f"multiple of dt = {problem.dt} s")

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        self.x_c = np.array(self.config.x0 or [0.0] * self.sys.nstates, dtype=float)
        self._every = round(self.period / problem.dt) if self.period else 0  # steps per discrete update
        self._step = 0

    def signals(self, t: float, x) -> np.ndarray:
        """u_c(t): C's input at time t [s] for the measured state x."""
        ref = self.problem.reference
        if self.config.inputs == "error":
            return np.array(frame_error(x, ref.state(t)))
        return np.array((*x, *ref.state(t), *ref.feedforward(t)))

    def update(self, t, x):
        y = self.sys.output(t, self.x_c, self.signals(t, x))
        if self.config.feedforward:
            v_d, w_d = self.problem.reference.feedforward(t)
            return v_d + float(y[0]), w_d + float(y[1])
        return float(y[0]), float(y[1])

    def advance(self, t, x, u_applied, dt):
        if not self.sys.nstates:
            return
        f, xc = self.sys.dynamics, self.x_c
        if self._every:
            if self._step % self._every == 0:  # C's own update, every T: its input only then
                self.x_c = np.asarray(f(t, xc, self.signals(t, x)), dtype=float)
        else:
            u_c = self.signals(t, x)
            h = 0.5 * dt
            k1 = f(t, xc, u_c)
            k2 = f(t + h, xc + h * k1, u_c)
            k3 = f(t + h, xc + h * k2, u_c)
            k4 = f(t + dt, xc + dt * k3, u_c)
            self.x_c = xc + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self._step += 1

    def diagnostics(self) -> dict[str, float]:
        """final_state_norm: ||x_c|| at the end of the run (0 for a static system)."""
        x_c = getattr(self, "x_c", np.zeros(0))
        return {"final_state_norm": float(math.sqrt(float(x_c @ x_c)))}

    def code_classes(self) -> tuple[type, ...]:
        """This class and, for a ``"module:name"`` system, a stand-in whose module is that one: editing the
        file that defines the system makes finished runs stale, as editing a controller's class does."""
        if not isinstance(self.config.system, str):
            return (type(self),)
        module, _, name = self.config.system.partition(":")
        return (type(self), type(name.rpartition(".")[2], (), {"__module__": module, "__qualname__": name}))


def from_iosystem(sys, *, inputs: str = "error", feedforward: bool = True, x0=(), trigger=None) -> IOSystem:
    """A controller running the python-control system ``sys`` (see the module docstring for the inputs,
    outputs and state integration), for ``compare.simulate`` and the Python API; a suite names the system
    by its path instead (``kind = "iosystem"``, ``system = "module:name"``)."""
    return IOSystem(system=sys, inputs=inputs, feedforward=feedforward, x0=tuple(x0), trigger=trigger)
