"""Unicycle kinematics (paper eq. 1-2) and the actuator box (eq. 13)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lanebench.plants.errors import ConfigError, check_number


@dataclass(frozen=True)
class Limits:
    """Actuator box U_c of eq. 13: v in [v_min, v_max] [m/s], w in [w_min, w_max] [rad/s]."""

    v_min: float
    v_max: float
    w_min: float
    w_max: float

    def __post_init__(self):
        for name in ("v_min", "v_max", "w_min", "w_max"):
            check_number(f"limits.{name}", getattr(self, name))
        if not self.v_min < self.v_max:
            raise ConfigError("limits.v_min", self.v_min, f"must be below v_max = {self.v_max}")
        if not self.w_min < self.w_max:
            raise ConfigError("limits.w_min", self.w_min, f"must be below w_max = {self.w_max}")

    @classmethod
    def symmetric(cls, v_max: float, w_max: float) -> "Limits":
        """|v| <= v_max [m/s], |w| <= w_max [rad/s]."""
        return cls(-v_max, v_max, -w_max, w_max)

    def clip(self, v: float, w: float) -> tuple[float, float]:
        """Project (v, w) onto the box; scalar code, cheap enough for every step."""
        v = self.v_min if v < self.v_min else self.v_max if v > self.v_max else v
        w = self.w_min if w < self.w_min else self.w_max if w > self.w_max else w
        return v, w

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.v_min, self.w_min])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.v_max, self.w_max])


class Unicycle:
    """zeta' = f(zeta) + g(zeta) u with zeta = (x [m], y [m], theta [rad]), u = (v [m/s], w [rad/s])."""

    n_states = 3
    n_inputs = 2

    @staticmethod
    def f(x) -> np.ndarray:
        """Drift of eq. 2: zero."""
        return np.zeros(3)

    @staticmethod
    def g(x) -> np.ndarray:
        """Input matrix of eq. 2, 3x2; g'g = I2."""
        c, s = math.cos(x[2]), math.sin(x[2])
        return np.array([[c, 0.0], [s, 0.0], [0.0, 1.0]])

    @staticmethod
    def dynamics(t, x, u, params=None) -> np.ndarray:
        """Right-hand side in python-control's ``updfcn(t, x, u, params)`` signature."""
        return np.array([u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[1]])

    @classmethod
    def iosystem(cls, name: str = "unicycle"):
        """The plant as a ``control.NonlinearIOSystem``: inputs (v [m/s], w [rad/s]), states and outputs
        (x [m], y [m], theta [rad]), updfcn ``dynamics``. python-control is imported here, not with the plant."""
        import control

        labels = ("x", "y", "theta")
        return control.nlsys(cls.dynamics, None, inputs=("v", "w"), states=labels, outputs=labels, name=name)

    @staticmethod
    def step(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
        """One RK4 step of length dt [s] with (v, w) held (zero-order hold); scalar floats in and out."""
        h2 = 0.5 * dt
        th2 = th + h2 * w  # theta is linear in time under a held w, so RK4's stages need only two angles
        th4 = th + dt * w
        c1, s1 = math.cos(th), math.sin(th)
        c2, s2 = math.cos(th2), math.sin(th2)
        c4, s4 = math.cos(th4), math.sin(th4)
        k = dt * v / 6.0
        return x + k * (c1 + 4.0 * c2 + c4), y + k * (s1 + 4.0 * s2 + s4), th4
