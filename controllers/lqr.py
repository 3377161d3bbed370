"""Linearised LQR tracker on the reference-frame error model (python-control's ``lqr``).

Error in the reference frame: e = (R(theta_d)' (p - p_d), wrap(theta - theta_d)), with
  e_x' = w_d e_y + v cos e_th - v_d,  e_y' = -w_d e_x + v sin e_th,  e_th' = w - w_d.
At e = 0, u = u_ss: A = [[0, w_d, 0], [-w_d, 0, v_d], [0, 0, 0]], B = [[1, 0], [0, 0], [0, 1]],
and u = u_ss - K e. Gains are computed once per run at ``knots`` points of one reference
period and interpolated linearly in the reference phase ("scheduled"), or computed once
at the period's mean (v_d, w_d) ("frozen"): never a Riccati solve in the loop.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.registry import register
from lanebench.plants.errors import ConfigError
from lanebench.plants.frames import frame_error

IDENTITY3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
IDENTITY2 = ((1.0, 0.0), (0.0, 1.0))


def error_model(v_d: float, w_d: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the error dynamics linearised at e = 0, u = (v_d, w_d)."""
    A = np.array([[0.0, w_d, 0.0], [-w_d, 0.0, v_d], [0.0, 0.0, 0.0]])
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return A, B


def check_weights(Q: np.ndarray, R: np.ndarray, n: int = 3, m: int = 2) -> None:
    """Raise ConfigError unless Q (n x n) is symmetric positive semidefinite and R (m x m) positive definite."""
    for name, M, size in (("Q", Q, n), ("R", R, m)):
        if M.shape != (size, size):
            raise ConfigError(name, M.tolist(), f"must be {size}x{size}")
        if not np.allclose(M, M.T):
            raise ConfigError(name, M.tolist(), "must be symmetric")
    if np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ConfigError("Q", Q.tolist(), "must be positive semidefinite")
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ConfigError("R", R.tolist(), "must be positive definite")


def riccati(v_d: float, w_d: float, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K (2x3), P (3x3)) of ``control.lqr`` on the error model at (v_d [m/s], w_d [rad/s]).

    Raises ConfigError when the model is not stabilisable there (its eigenvalues 0, +-i w_d
    all lie on the imaginary axis, so stabilisable means controllable; it fails at v_d = w_d = 0).
    """
    import control  # here, not at the top: importing it costs ~1 s (it loads matplotlib.pyplot, scipy.signal)

    A, B = error_model(v_d, w_d)
    if np.linalg.matrix_rank(control.ctrb(A, B)) < 3:
        raise ConfigError("reference", {"v_d": v_d, "w_d": w_d},
                          "linearised error model not stabilisable here (e_y is unreachable)")
    K, P, _ = control.lqr(A, B, Q, R)
    return np.asarray(K), np.asarray(P)


class PhaseSchedule:
    """Rows of numbers at knots + 1 evenly spaced points of one reference period [s], read back by
    linear interpolation in the phase t mod period (scalar code: cheap enough for every step), or,
    for a reference that is not ``periodic`` (an open waypoint track), at t clipped to [0, period]."""

    def __init__(self, period: float, rows, periodic: bool = True):
        self.period = period
        self.rows = [tuple(float(v) for v in row) for row in rows]
        self.knots = len(self.rows) - 1
        self.periodic = periodic

    def __call__(self, t: float) -> tuple[float, ...]:
        phase = t % self.period if self.periodic else min(max(t, 0.0), self.period)
        pos = phase / self.period * self.knots
        i = min(int(pos), self.knots - 1)
        a, b, f = self.rows[i], self.rows[i + 1], pos - i
        return tuple(ai + f * (bi - ai) for ai, bi in zip(a, b))


def riccati_schedule(reference, Q: np.ndarray, R: np.ndarray, knots: int,
                     frozen: bool = False) -> tuple[PhaseSchedule, PhaseSchedule]:
    """K (2x3) and P (3x3), flattened row-major, at ``knots`` + 1 points of one reference period, or
    everywhere at the period's mean (v_d, w_d) when ``frozen``: never a Riccati solve in the loop.

    Cached per process on everything that defines it (the frozen reference, Q, R, knots, frozen), so a
    sweep solves each schedule once per worker, not once per run (129 CARE solves, about 0.1 s)."""
    as_key = lambda M: tuple(tuple(float(v) for v in row) for row in np.asarray(M, dtype=float))  # noqa: E731
    return _riccati_schedule(reference, as_key(Q), as_key(R), int(knots), bool(frozen))


@functools.lru_cache(maxsize=32)  # bounded: a falsifier varying the reference makes new keys without end
def _riccati_schedule(reference, Q: tuple, R: tuple, knots: int, frozen: bool) -> tuple[PhaseSchedule, PhaseSchedule]:
    uss = reference.feedforwards(np.linspace(0.0, reference.period, knots + 1))
    if frozen:
        uss[:] = uss[:-1].mean(axis=0)
    solutions = [riccati(v_d, w_d, np.array(Q), np.array(R)) for v_d, w_d in uss]
    return (PhaseSchedule(reference.period, [K.ravel() for K, _ in solutions], reference.periodic),
            PhaseSchedule(reference.period, [P.ravel() for _, P in solutions], reference.periodic))


@register("lqr")
class LQR(Controller):
    """u = u_ss(t) - K(t) e with K from ``control.lqr`` on the linearised error model."""

    @dataclass(frozen=True)
    class Config:
        """Q: state weight (3x3, PSD); R: input weight (2x2, PD); schedule: scheduled or frozen gains;
        knots: gain-schedule points per reference period."""

        Q: tuple[tuple[float, ...], ...] = IDENTITY3
        R: tuple[tuple[float, ...], ...] = IDENTITY2
        schedule: Literal["scheduled", "frozen"] = "scheduled"
        knots: int = 128

        def __post_init__(self):
            try:
                Q, R = np.array(self.Q, dtype=float), np.array(self.R, dtype=float)
            except ValueError:
                raise ConfigError("Q", self.Q, "Q and R must be square matrices (lists of rows)") from None
            check_weights(Q, R)
            if self.knots < 2:
                raise ConfigError("knots", self.knots, "must be at least 2")

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        self.gain, _ = riccati_schedule(problem.reference, np.array(cfg.Q), np.array(cfg.R), cfg.knots,
                                        frozen=cfg.schedule == "frozen")  # gain(t): K(t) flattened (2x3)

    def update(self, t, x):
        ref = self.problem.reference
        v_d, w_d = ref.feedforward(t)
        e1, e2, e3 = frame_error(x, ref.state(t))
        k = self.gain(t)
        return v_d - (k[0] * e1 + k[1] * e2 + k[2] * e3), w_d - (k[3] * e1 + k[4] * e2 + k[5] * e3)
