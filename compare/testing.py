"""Conformance kit: the checks every controller and every reference, built-in or plugin, must pass.

``check_controller(cls)`` and ``check_reference(ref)`` raise ``ConformanceError`` (an AssertionError) naming the failed
check; the test suite runs it over every registered controller, and plugin authors can
call it in their own tests. Its closed loop is the engine itself (``compare.simulate``), so a
controller is checked under exactly the rules it will run under; that is why the kit lives in
``compare`` and not in ``controllers`` (which may not import ``compare``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
from scipy.spatial import cKDTree

from lanebench.compare.simulate import Trace, simulate
from lanebench.controllers.base import Controller
from lanebench.controllers.registry import is_path
from lanebench.plants import Ellipse, Lane, Limits, Reference, Scenario, make_reference
from lanebench.plants.errors import ConfigError, LanebenchError


class ConformanceError(LanebenchError, AssertionError):
    """A controller broke the Controller contract, or a reference the Reference contract."""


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


def check_reference(ref, params: dict | None = None, points: int = 200) -> None:
    """Check a reference (an instance, or a Reference subclass built from ``params``) against the contract.

    - its spec is JSON and rebuilds an equal, equally hashed reference through ``make_reference``
      (the kind names the class: a built-in, an entry point or its ``module:Class`` path);
    - feasibility (Assumption 1): the path's velocity points along theta_d (no sideslip), v_d > 0 and finite;
    - the feedforward (eq. 5) matches central finite differences of the state: v_d = |p'|, w_d = theta_d';
    - theta_d is continuous (steps no larger than the peak w_d allows), starts in (-pi, pi], and the
      scalar and vectorised evaluations agree;
    - a lane of half the admissible width (min_radius, clearance) builds, and ``closest`` finds, for
      ``points`` points near the path, a foot at least as close as the nearest of a dense sampling
      over three periods (brute force), where the offset is normal to the path.
    """
    if isinstance(ref, type):
        if not issubclass(ref, Reference):
            raise ConformanceError(f"{ref!r} is not a Reference subclass")
        ref = ref.from_params(**(params or {}))
    name = ref.kind
    spec = ref.params()
    try:
        again = make_reference(**json.loads(json.dumps(spec)))
    except (TypeError, ValueError, LanebenchError) as exc:
        raise ConformanceError(f"{name}: its spec does not rebuild it through make_reference: {exc}") from None
    if again != ref or hash(again) != hash(ref) or again.params() != spec:
        raise ConformanceError(f"{name}: make_reference(**params()) rebuilt a different reference: {spec}")

    T = ref.period
    t = np.linspace(0.05 * T, 2.05 * T, 801)
    h = 1e-6 * T
    ahead, behind, now = ref.states(t + h), ref.states(t - h), ref.states(t)
    vel = (ahead[:, :2] - behind[:, :2]) / (2 * h)
    u = ref.feedforwards(t)
    v_peak, w_peak = ref.peak_feedforward()
    if not (np.isfinite(u).all() and np.isfinite(now).all() and u[:, 0].min() > 0):
        raise ConformanceError(f"{name}: v_d must be positive and every value finite (Assumption 1)")
    c, s = np.cos(now[:, 2]), np.sin(now[:, 2])
    sideslip = np.abs(-s * vel[:, 0] + c * vel[:, 1]).max()
    if sideslip > 1e-5 * v_peak:
        raise ConformanceError(f"{name}: the velocity leaves the heading by {sideslip:.3g} m/s (Assumption 1)")
    errors = {"v_d": np.abs(c * vel[:, 0] + s * vel[:, 1] - u[:, 0]).max() / v_peak,
              "w_d": np.abs((ahead[:, 2] - behind[:, 2]) / (2 * h) - u[:, 1]).max() / max(w_peak, v_peak / T)}
    for what, err in errors.items():
        if err > 1e-4:
            raise ConformanceError(f"{name}: {what} differs from the finite difference of the state by {err:.3g} "
                                   "of its peak")

    dense = np.linspace(0.0, 3 * T, 30001)
    heading = ref.states(dense)[:, 2]
    jump = np.abs(np.diff(heading)).max()
    if jump > 1.5 * w_peak * (dense[1] - dense[0]) + 1e-9:
        raise ConformanceError(f"{name}: theta_d jumps (largest step {jump:.3g} rad)")
    if not -math.pi < heading[0] <= math.pi:
        raise ConformanceError(f"{name}: theta_d(0) = {heading[0]} is not in (-pi, pi]")
    scalar = np.array([ref.state(float(x)) for x in t])
    if np.abs(scalar - now).max() > 1e-9 * max(1.0, np.abs(now).max()):
        raise ConformanceError(f"{name}: state() and states() disagree")

    width = min(ref.min_radius(), ref.clearance()[0], 1.0)
    Lane(ref, 0.5 * width)
    rng = np.random.default_rng(0)
    foot, tangent = ref.path_frames(rng.uniform(0.0, T, points))
    offset = rng.uniform(-0.45, 0.45, points) * width
    P = foot + offset[:, None] * np.column_stack([-tangent[:, 1], tangent[:, 0]])
    got = ref.closest(P)
    c_got, t_got = ref.path_frames(got)
    d_got = np.hypot(*(P - c_got).T)
    samples = ref.path_frames(np.linspace(-T, 2 * T, 300_001))[0]
    d_brute = cKDTree(samples).query(P)[0]
    worst = (d_got - d_brute).max()
    normal = np.abs(((P - c_got) * t_got).sum(axis=1)).max()
    if worst > 1e-7 or normal > 1e-6:
        raise ConformanceError(f"{name}: closest() is {worst:.3g} m farther than brute force, or its foot is not "
                               f"normal (tangential residual {normal:.3g} m)")
