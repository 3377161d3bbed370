"""A scenario: everything the closed loop shares across controllers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lanebench.plants.errors import ConfigError, check_number
from lanebench.plants.lane import Lane
from lanebench.plants.reference_registry import make_reference
from lanebench.plants.references import Reference
from lanebench.plants.unicycle import Limits, Unicycle


def _finite_vector(name: str, value, n: int) -> tuple[float, ...]:
    try:
        vec = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, value, f"must be a list of {n} numbers") from None
    if len(vec) != n or any(isinstance(v, bool) for v in value):
        raise ConfigError(name, value, f"must be a list of {n} numbers")
    if not all(math.isfinite(v) for v in vec):
        raise ConfigError(name, value, "must be finite (no NaN or Inf)")
    return vec


def _disturbance(value) -> tuple:
    """A constant (dv, dw), or a profile of K pairs (one knot becomes the constant)."""
    seq = (list, tuple, np.ndarray)
    if isinstance(value, seq) and len(value) and all(isinstance(v, seq) for v in value):
        knots = tuple(_finite_vector(f"disturbance[{j}]", v, 2) for j, v in enumerate(value))
        return knots[0] if len(knots) == 1 else knots
    return _finite_vector("disturbance", value, 2)


MAX_POSITION = 1e6  # [m] bound of |x0[0]|, |x0[1]|
MAX_HEADING = 1e3  # [rad] bound of |x0[2]|; beyond it a float heading loses the digits wrap() needs


def _latency(value):
    """``"none"``, ``"measured"`` or ``{"fixed_ms": x}`` with x >= 0 finite [ms] (0 ms is ``"none"``)."""
    if value in ("none", "measured"):
        return value
    if isinstance(value, dict) and set(value) == {"fixed_ms"}:
        check_number("latency.fixed_ms", value["fixed_ms"], "non-negative", "ms")
        return {"fixed_ms": float(value["fixed_ms"])} if value["fixed_ms"] > 0 else "none"
    raise ConfigError("latency", value, 'must be "none", "measured" or { fixed_ms = x }')


@dataclass(frozen=True)
class Scenario:
    """One closed-loop setting, validated on construction.

    reference: the trajectory zeta_d(t) and the lane's centreline.
    lane_half_width: r_hw [m].
    x0: initial state (x [m], y [m], theta [rad]).
    horizon: simulated time [s], a whole number of steps dt [s].
    limits: the actuator box (eq. 13) applied to every input before it reaches the plant.
    noise_std: std of zero-mean Gaussian measurement noise on (x, y, theta) [m, m, rad],
        drawn afresh at every step; the controller sees the noisy state, the metrics the true one.
    disturbance: additive input disturbance acting after the box: a constant (dv [m/s], dw [rad/s]),
        or a piecewise-constant profile of K knots ((dv_1, dw_1), ..., (dv_K, dw_K)), knot j acting on
        the steps k with floor(k K / N) = j (K equal parts of the horizon); one knot is stored as a constant.
    actuator_gain: model mismatch on the plant only: (k_v, k_w) multiply the boxed input the plant receives.
    input_delay: model mismatch on the plant only: the plant receives the boxed input of input_delay
        steps earlier (zero input before the first command arrives).
    latency: computation latency of every controller update: ``"none"`` (the input acts at the step it
        was requested), ``{"fixed_ms": x}`` (it acts ceil(x / dt) steps later) or ``"measured"`` (each
        update's own measured compute time, rounded up to whole steps; not bit-reproducible).
    allow_outside_start: accept an x0 outside the geometric lane.

    Plant input at step k: (k_v v_box[k - D], k_w w_box[k - D]) + d[k]; controllers keep the nominal model.
    """

    reference: Reference
    lane_half_width: float
    x0: tuple[float, float, float]
    limits: Limits
    horizon: float = 20.0
    dt: float = 1e-3
    noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    disturbance: tuple = (0.0, 0.0)
    actuator_gain: tuple[float, float] = (1.0, 1.0)
    input_delay: int = 0
    latency: str | dict = "none"
    allow_outside_start: bool = False
    model: Unicycle = field(default_factory=Unicycle, compare=False, repr=False)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("x0", _finite_vector("x0", self.x0, 3))
        if max(abs(self.x0[0]), abs(self.x0[1])) > MAX_POSITION or abs(self.x0[2]) > MAX_HEADING:
            raise ConfigError("x0", list(self.x0), f"is not physical: |x|, |y| must be at most {MAX_POSITION:g} m "
                              f"and |theta| at most {MAX_HEADING:g} rad")
        set_("noise_std", _finite_vector("noise_std", self.noise_std, 3))
        set_("disturbance", _disturbance(self.disturbance))
        set_("actuator_gain", _finite_vector("actuator_gain", self.actuator_gain, 2))
        if min(self.noise_std) < 0:
            raise ConfigError("noise_std", list(self.noise_std), "must be non-negative")
        if min(self.actuator_gain) <= 0:
            raise ConfigError("actuator_gain", list(self.actuator_gain), "must be positive (k_v, k_w)")
        for name in ("dt", "horizon"):
            check_number(name, getattr(self, name), "positive", "s")
        steps = self.horizon / self.dt
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise ConfigError("horizon", self.horizon, f"must be a whole multiple of dt = {self.dt}")
        delay = self.input_delay
        if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay < self.steps:
            raise ConfigError("input_delay", delay, f"must be a whole number of steps in [0, {self.steps - 1}]")
        if len(self.disturbance_knots) > self.steps:
            raise ConfigError("disturbance", [list(d) for d in self.disturbance],
                              f"has more knots than the run has steps ({self.steps})")
        set_("latency", _latency(self.latency))
        if not isinstance(self.allow_outside_start, bool):
            raise ConfigError("allow_outside_start", self.allow_outside_start, "must be true or false")
        set_("lane", Lane(self.reference, self.lane_half_width))
        if not self.allow_outside_start:
            d = self.lane.offset(self.x0[:2], 0.0, "geometric")
            if abs(d) > self.lane_half_width:
                raise ConfigError("x0", list(self.x0),
                                  f"starts outside the lane (|d| = {abs(d):.4g} m > r_hw = {self.lane_half_width} m); "
                                  "set allow_outside_start = true to allow it")

    @property
    def steps(self) -> int:
        """Number of integration steps N = horizon / dt."""
        return int(round(self.horizon / self.dt))

    @property
    def latency_steps(self) -> int | None:
        """Steps from a request to its input acting: 0 without latency, ceil(fixed_ms / dt) for a
        fixed latency (a 1e-9 relative tolerance absorbs decimal round-off), None when measured."""
        if self.latency == "none":
            return 0
        if self.latency == "measured":
            return None
        return math.ceil(self.latency["fixed_ms"] * 1e-3 / self.dt * (1 - 1e-9))

    @property
    def disturbance_knots(self) -> np.ndarray:
        """The disturbance profile as a (K, 2) array [m/s, rad/s] (K = 1 for a constant)."""
        return np.array(self.disturbance, dtype=float).reshape(-1, 2)

    def disturbance_steps(self) -> np.ndarray:
        """The disturbance at every step, (N, 2): knot floor(k K / N) at step k."""
        knots = self.disturbance_knots
        return knots[np.arange(self.steps) * len(knots) // self.steps]

    def mismatch_bound(self) -> np.ndarray:
        """ubar = (vbar, wbar) of eq. 14: the box's smaller half-range less the peak feedforward."""
        v_ss, w_ss = self.reference.peak_feedforward()
        lim = self.limits
        return np.array([min(-lim.v_min, lim.v_max) - v_ss, min(-lim.w_min, lim.w_max) - w_ss])

    @classmethod
    def from_spec(cls, spec: dict) -> "Scenario":
        """A Scenario from a plain spec (a suite's scenario row without ``id``, or ``to_spec()``'s output):
        ``reference`` and ``limits`` are tables; v_min / w_min default to -v_max / -w_max."""
        spec = dict(spec)
        ref = dict(spec.pop("reference"))
        lim = dict(spec.pop("limits"))
        for key in ("v_max", "w_max"):
            if key not in lim:
                raise ConfigError(f"limits.{key}", None, "is required")
            check_number(f"limits.{key}", lim[key])  # before -v_max becomes v_min's default
        limits = Limits(lim.get("v_min", -lim["v_max"]), lim["v_max"], lim.get("w_min", -lim["w_max"]), lim["w_max"])
        return cls(reference=make_reference(ref.pop("kind"), **ref), limits=limits, **spec)

    def to_spec(self) -> dict:
        """The resolved, JSON-friendly spec of this scenario, every default filled in (``from_spec`` inverts it).

        The model-mismatch and latency keys appear only when they differ from the nominal plant, so the specs,
        and hence the run ids, of scenarios without mismatch are what they were before those keys.
        """
        lim = self.limits
        knots = self.disturbance_knots
        spec = {"reference": self.reference.params(), "lane_half_width": self.lane_half_width, "x0": list(self.x0),
                "horizon": self.horizon, "dt": self.dt,
                "limits": {"v_min": lim.v_min, "v_max": lim.v_max, "w_min": lim.w_min, "w_max": lim.w_max},
                "noise_std": list(self.noise_std),
                "disturbance": knots.tolist() if len(knots) > 1 else list(self.disturbance),
                "allow_outside_start": self.allow_outside_start}
        if self.actuator_gain != (1.0, 1.0):
            spec["actuator_gain"] = list(self.actuator_gain)
        if self.input_delay:
            spec["input_delay"] = self.input_delay
        if self.latency != "none":
            spec["latency"] = self.latency
        return spec
