"""The closed loop: one controller on one scenario, fixed step, RK4, zero-order hold.

Rules (the same for every controller, and the conformance kit's closed loop): the
controller sees the measured state (true state plus the scenario's noise) and is sampled at
k = 0 and at every step where ``due()`` is true; an input must be two numbers (v, w); the
held input is clipped to the actuator box, the scenario's model mismatch (actuator gains,
input delay) and input disturbance act on it (Scenario docstring), the plant takes one RK4
step of dt, and ``advance(t, measured state at t, clipped input, dt)`` is called with the
state the step started from. With a scenario ``latency`` of L steps, an input requested at step k
is held from step k + L on (the previous one acts until then); while a request is in flight the
controller is not sampled, and a trigger that fires meanwhile counts one deadline miss for that
request.
``update()`` (inside ``sample``) and ``due()`` are timed separately with perf_counter (one clock
read ends the ``due()`` span and starts the ``update()`` span of the same step).
A controller that raises ends the run with status ``error``, one that returns a
non-finite input with ``diverged``; both keep the trace up to that step and the
traceback. The loop is scalar Python on purpose: a dozen small numpy calls per step
would cost more than the plant itself.
"""

from __future__ import annotations

import math
import numbers
import traceback
from bisect import bisect_left
from dataclasses import dataclass, field
from itertools import chain
from time import perf_counter

import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.triggers import Trigger
from lanebench.plants import Scenario

NOISE_STREAM = 7919  # second SeedSequence word of the measurement-noise stream: shared by all controllers


@dataclass
class Trace:
    """What happened in one run. N is the number of steps completed.

    t (N+1,) [s]; x (N+1, 3) true state; x_ref (N+1, 3) reference; u (N, 2) input after the box
    (before the disturbance); u_cmd (N, 2) as the controller requested it; updated (N,) bool;
    update_time (updates,) [s] per update; due_time [s] total spent in due() over due_calls calls;
    applied (N,) bool: steps at which a new input started to act (``updated`` without latency);
    deadline_misses: requests during which the trigger fired again before their input was ready.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    u: np.ndarray
    u_cmd: np.ndarray
    updated: np.ndarray
    update_time: np.ndarray
    due_time: float
    due_calls: int
    applied: np.ndarray = None
    deadline_misses: int = 0
    status: str = "ok"
    message: str = ""
    diagnostics: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.u)


def simulate(controller: Controller, scenario: Scenario, seed: int = 0) -> Trace:
    """Run ``controller`` on ``scenario``; the seed drives the controller's RNG and the noise."""
    dt, N = scenario.dt, scenario.steps
    lim = scenario.limits
    v_lo, v_hi, w_lo, w_hi = lim.v_min, lim.v_max, lim.w_min, lim.w_max
    disturbance = scenario.disturbance_steps().tolist() if len(scenario.disturbance_knots) > 1 else None
    dv, dw = scenario.disturbance_knots[0].tolist()
    gv, gw = scenario.actuator_gain
    delay = scenario.input_delay
    boxed = []  # the boxed input of every step, for the plant's input delay
    noise = noise_table(scenario, seed)
    noisy = noise is not None
    step = scenario.model.step

    x, y, th = state = scenario.x0  # a tuple of floats (Scenario), as the plant's step returns
    states = [state]
    upd_k, upd_u, upd_dt = [], [], []
    latency = scenario.latency_steps  # None: measured per update
    app_k, app_u = (upd_k, upd_u) if latency == 0 else ([], [])  # when each input starts to act
    pending, missed, misses = None, False, 0  # (ready step, input) of the request in flight
    due_time, due_calls = 0.0, 0
    status, message = "ok", ""
    held = (0.0, 0.0)  # before the first input acts; through the box like every held input
    vc, wc = lim.clip(*held)
    k = 0
    try:
        controller.reset(Problem.from_scenario(scenario), seed=seed)
        due, sample, advance = _entry_points(controller)
        for k in range(N):
            t = k * dt
            if noisy:
                n = noise[k]
                meas = (x + n[0], y + n[1], th + n[2])
            else:
                meas = state
            if pending is not None and k >= pending[0]:
                held = v, w = pending[1]
                app_k.append(k)
                app_u.append(held)
                vc = v_lo if v < v_lo else v_hi if v > v_hi else v
                wc = w_lo if w < w_lo else w_hi if w > w_hi else w
                pending = None
            if k:
                t0 = perf_counter()
                fire = due(t, meas, held)
                t1 = perf_counter()
                due_time += t1 - t0
                due_calls += 1
                if fire and pending is not None:  # the processor is still computing the last request
                    misses += not missed
                    missed, fire = True, False
            else:
                fire = True
                t1 = perf_counter()
            if fire:
                u = sample(t, meas)
                upd_dt.append(perf_counter() - t1)
                if type(u) is tuple and len(u) == 2 and type(u[0]) is float and type(u[1]) is float:
                    v, w = u  # the built-ins' return type: no conversion or check needed
                elif _two_reals(u):
                    u = v, w = float(u[0]), float(u[1])
                else:
                    status, message = "error", (f"controller {getattr(controller, 'name', '') or type(controller).__name__}"
                                                f": update() returned {u!r} at t = {t:.6g} s (step {k}); "
                                                "expected two real numbers (v, w)")
                    break
                if not (math.isfinite(v) and math.isfinite(w)):
                    status, message = "diverged", f"non-finite input u = ({v}, {w}) at t = {t:.6g} s (step {k})"
                    break
                upd_k.append(k)
                upd_u.append(u)  # u is now the tuple (v, w) of floats
                lag = latency if latency is not None else math.ceil(upd_dt[-1] / dt)
                if lag:
                    pending, missed = (k + lag, u), False
                else:
                    if app_k is not upd_k:  # without latency they are the same lists
                        app_k.append(k)
                        app_u.append(u)
                    held = u
                    vc = v_lo if v < v_lo else v_hi if v > v_hi else v
                    wc = w_lo if w < w_lo else w_hi if w > w_hi else w
            if disturbance is not None:
                dv, dw = disturbance[k]
            if delay:
                boxed.append((vc, wc))
                pv, pw = boxed[k - delay] if k >= delay else (0.0, 0.0)
            else:
                pv, pw = vc, wc
            x, y, th = state = step(x, y, th, gv * pv + dv, gw * pw + dw, dt)
            states.append(state)
            if advance is not None:
                advance(t, meas, (vc, wc), dt)
        else:
            k = N
    except Exception:
        status, message = "error", traceback.format_exc()
    return _trace(scenario, states, k, upd_k, app_k, app_u, upd_dt, due_time, due_calls, misses, status, message,
                  controller)


def noise_table(scenario: Scenario, seed: int) -> list | None:
    """The measurement noise of a run with ``seed``: one (x, y, theta) triple per step 0..N (None when the
    scenario has none); the stream every controller, and the Gymnasium environment, sees."""
    if not any(s > 0 for s in scenario.noise_std):
        return None
    return (np.random.default_rng([seed, NOISE_STREAM]).standard_normal((scenario.steps + 1, 3))
            * np.array(scenario.noise_std)).tolist()


def _entry_points(controller: Controller):
    """(due, sample, advance) of a reset controller, each the innermost call that does the same work:
    the trigger's ``due`` for the base class's ``due``; ``update`` for the base class's ``sample`` when
    the trigger's ``sampled`` is the base no-op; None for the base class's no-op ``advance``."""
    def base(method, cls, name):
        return getattr(method, "__func__", None) is getattr(cls, name)
    due, sample, advance = controller.due, controller.sample, controller.advance
    trigger = controller.trigger
    if base(due, Controller, "due"):
        due = trigger.due
    if base(sample, Controller, "sample") and base(trigger.sampled, Trigger, "sampled"):
        sample = controller.update
    return due, sample, None if base(advance, Controller, "advance") else advance


def _two_reals(u) -> bool:
    """Whether u is a length-2 tuple, list or array of real numbers (bools, strings and complex are not)."""
    if type(u) is np.ndarray:
        return u.shape == (2,) and u.dtype.kind in "fiu"
    if not isinstance(u, (tuple, list)) or len(u) != 2:
        return False
    return all(type(e) is float or isinstance(e, numbers.Real) and not isinstance(e, (bool, np.bool_)) for e in u)


def tuple_rows(tuples: list, width: int) -> np.ndarray:
    """A list of equal-length tuples of floats as a (len, width) array (faster than np.array on a list)."""
    return np.fromiter(chain.from_iterable(tuples), float, width * len(tuples)).reshape(-1, width)


def _trace(scenario, states, k, upd_k, app_k, app_u, upd_dt, due_time, due_calls, misses, status, message,
           controller):
    """Assemble the arrays of a run that completed k steps (held inputs forward-filled from the steps
    app_k at which they started to act; zero before the first)."""
    X = tuple_rows(states[:k + 1], 3)
    bad = ~np.isfinite(X).all(axis=1)
    if bad.any() and status == "ok":
        k = int(np.argmax(bad)) - 1
        status, message = "diverged", f"non-finite plant state at t = {(k + 1) * scenario.dt:.6g} s (step {k + 1})"
        X = X[:k + 1]
    updated = np.zeros(k, dtype=bool)
    updated[np.fromiter(upd_k, np.intp, len(upd_k))[:bisect_left(upd_k, k)]] = True  # steps in increasing order
    n_app = bisect_left(app_k, k)
    applied = np.zeros(k, dtype=bool)
    applied[np.fromiter(app_k, np.intp, len(app_k))[:n_app]] = True
    held = np.vstack([np.zeros((1, 2)), tuple_rows(app_u[:n_app], 2)])
    u_cmd = held[np.cumsum(applied)]
    lim = scenario.limits
    u = np.clip(u_cmd, lim.lower, lim.upper)
    t = np.arange(k + 1) * scenario.dt
    try:
        diagnostics = {key: float(v) for key, v in controller.diagnostics().items()}
    except Exception:
        diagnostics = {}
        if status == "ok":
            status, message = "error", "diagnostics() failed:\n" + traceback.format_exc()
    return Trace(t=t, x=X, x_ref=scenario.reference.states(t), u=u, u_cmd=u_cmd, updated=updated,
                 update_time=np.fromiter(upd_dt, float, len(upd_dt)), due_time=due_time, due_calls=due_calls,
                 applied=applied, deadline_misses=misses, status=status, message=message, diagnostics=diagnostics)
