"""Reference trajectories zeta_d(t) with analytic feedforward (eq. 5) and path geometry.

A reference is a planar curve c(t) = (x_d(t), y_d(t)) traversed in time; its path
parameter s is the time t itself, so ``position(s)`` is ``c(s)``. Derivatives are
analytic. The heading theta_d = atan2(y_d', x_d') is unwrapped: continuous in t, on
the branch that starts in (-pi, pi] at t = 0.

Scalar methods (``state``, ``feedforward``, ``position``, ``tangent``) take and
return Python floats (cheap enough for every 1 kHz step); ``states`` and
``feedforwards`` are their vectorised twins for metrics and plots.
"""

from __future__ import annotations

import abc
import functools
import math
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np
from scipy.spatial import cKDTree

from lanebench.plants.errors import ConfigError, check_keys, check_number
from lanebench.plants.frames import TAU, nearest_turn
from lanebench.plants.plugins import object_path

_SCALAR = math
_ARRAY = np
_TABLE_POINTS = 4096  # samples per period of the heading-branch table
_FOOT_ITERS = 6  # Newton steps of ``foot`` before it falls back to the global search
_FOOT_TOL = 1e-10  # [m] ``foot`` has converged when a Newton step moves the foot point less than this
_GRID_POINTS = 2048  # samples per period of the closest-point search grid (Newton refines within a cell)
_CACHED = 64  # references whose dense-grid properties are kept (every run of a sweep rebuilds its scenario)


class _PathKind:
    """``kind`` of a reference class that names none: its import path ``module:Class``."""

    def __get__(self, obj, cls) -> str:
        return object_path(cls)


@dataclass(frozen=True)
class Reference(abc.ABC):
    """A feasible unicycle reference (Assumption 1) with its path geometry.

    Subclasses are frozen dataclasses of their parameters and implement
    ``_curve(t, m) -> (x, y, x', y', x'', y'')`` once, with ``m`` the math
    namespace (scalar or numpy), and declare ``period`` [s]: the heading satisfies
    theta_d(t + period) = theta_d(t) + 2 pi turns (``periodic``; otherwise the
    heading and feedforward are constant outside [0, period]). Parameters that are not numbers (data) need
    their own ``_check_params`` and ``params``; ``from_params`` may accept other keys
    (e.g. a file) that it turns into fields. A subclass without a ``kind`` is known by its
    ``module:Class`` path.
    """

    kind: ClassVar[str] = _PathKind()  # type: ignore[assignment]  # a str on every class
    closed: ClassVar[bool] = True  # a closed path; an open one overrides _search_grid
    positive: ClassVar[tuple[str, ...]] = ()  # parameters that must be > 0
    nonzero: ClassVar[tuple[str, ...]] = ()  # parameters that must be != 0

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "kind" not in vars(cls):  # never inherit a parent's kind: the spec must name this class
            cls.kind = _PathKind()

    @property
    def periodic(self) -> bool:
        """Whether heading and feedforward repeat: theta_d(t + period) = theta_d(t) + 2 pi turns and
        u_ss(t + period) = u_ss(t) for all t; otherwise both are constant outside [0, period]."""
        return True

    @property
    def period(self) -> float:
        """Period [s] of the curve (closed) or of its heading (open); 2 pi / |omega| by default."""
        return TAU / abs(self.omega)

    @abc.abstractmethod
    def _curve(self, t, m):
        """(x, y, dx, dy, ddx, ddy) at time(s) t [m, m/s, m/s^2]."""

    def __post_init__(self):
        self._check_params()
        tau = np.linspace(0.0, self.period, _TABLE_POINTS + 1)
        x, y, dx, dy, _, _ = self._curve(tau, _ARRAY)
        speed = np.hypot(dx, dy)
        if speed.min() <= 1e-9:
            raise ConfigError(f"reference ({self.kind})", self.params(), "the reference stops: v_d = 0 somewhere")
        heading = np.unwrap(np.arctan2(dy, dx))
        object.__setattr__(self, "_heading_table", heading.tolist())
        object.__setattr__(self, "_heading_grid", (tau, heading))
        object.__setattr__(self, "_turns", round((heading[-1] - heading[0]) / TAU))
        grid_t = np.linspace(0.0, self.period, _GRID_POINTS + 1)[:-1]
        gx, gy, *_ = self._curve(grid_t, _ARRAY)
        object.__setattr__(self, "_grid_tree", cKDTree(np.column_stack([gx, gy])))
        object.__setattr__(self, "_grid_t", grid_t)

    def _check_params(self) -> None:
        """ConfigError naming the first bad parameter (numbers: finite, ``positive``, ``nonzero``)."""
        for f in fields(self):
            check_number(f"reference.{f.name}", getattr(self, f.name), "positive" if f.name in self.positive else "")
        for name in self.nonzero:
            if getattr(self, name) == 0:
                raise ConfigError(f"reference.{name}", getattr(self, name), "must be non-zero")

    @classmethod
    def from_params(cls, **params) -> "Reference":
        """The reference of a spec's parameters (its table without ``kind``), unknown keys refused by name."""
        check_keys(params, [f.name for f in fields(cls)], "reference.", cls.kind)
        return cls(**params)

    def params(self) -> dict:
        """The JSON-friendly parameters that rebuild this reference with ``make_reference``."""
        return {"kind": self.kind, **{f.name: getattr(self, f.name) for f in fields(self)}}

    # --- heading branch --------------------------------------------------------------
    def _branch(self, t: float, raw: float) -> float:
        """theta_d on the continuous branch: raw atan2 shifted by the 2 pi multiple that the
        dense unwrapped table (one period, linear interpolation) says it must have."""
        T = self.period
        n, phase = divmod(t, T) if self.periodic else (0, min(max(t, 0.0), T))
        pos = phase / T * _TABLE_POINTS
        i = min(int(pos), _TABLE_POINTS - 1)
        tab = self._heading_table
        guide = tab[i] + (pos - i) * (tab[i + 1] - tab[i]) + TAU * self._turns * n
        return raw + nearest_turn(raw, guide)

    # --- scalar evaluation ---------------------------------------------------------------
    def state(self, t: float) -> tuple[float, float, float]:
        """zeta_d(t) = (x_d [m], y_d [m], theta_d [rad])."""
        x, y, dx, dy, _, _ = self._curve(t, _SCALAR)
        return x, y, self._branch(t, math.atan2(dy, dx))

    def feedforward(self, t: float) -> tuple[float, float]:
        """u_ss(t) = (v_d [m/s], w_d [rad/s]) of eq. 5: speed and signed curvature rate."""
        _, _, dx, dy, ddx, ddy = self._curve(t, _SCALAR)
        sq = dx * dx + dy * dy
        return math.sqrt(sq), (dx * ddy - dy * ddx) / sq

    def position(self, s: float) -> tuple[float, float]:
        """Path point c(s) [m]."""
        x, y, _, _, _, _ = self._curve(s, _SCALAR)
        return x, y

    def tangent(self, s: float) -> tuple[float, float]:
        """Unit tangent of the path at s."""
        _, _, dx, dy, _, _ = self._curve(s, _SCALAR)
        n = math.hypot(dx, dy)
        return dx / n, dy / n

    # --- vectorised evaluation -----------------------------------------------------------
    def states(self, t) -> np.ndarray:
        """zeta_d at an array of times, shape (len(t), 3), heading on the continuous branch."""
        t = np.asarray(t, dtype=float)
        x, y, dx, dy, _, _ = self._curve(t, _ARRAY)
        raw = np.arctan2(dy, dx)
        if self.periodic:
            n, phase = np.divmod(t, self.period)
        else:
            n, phase = 0, np.clip(t, 0.0, self.period)
        guide = np.interp(phase, *self._heading_grid)
        guide = guide + TAU * self._turns * n
        return np.column_stack([x, y, raw + nearest_turn(raw, guide)])

    def feedforwards(self, t) -> np.ndarray:
        """u_ss at an array of times, shape (len(t), 2)."""
        _, _, dx, dy, ddx, ddy = self._curve(np.asarray(t, dtype=float), _ARRAY)
        sq = dx * dx + dy * dy
        return np.column_stack([np.sqrt(sq), (dx * ddy - dy * ddx) / sq])

    def path_frames(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Path points c(s) (n, 2) [m] and unit tangents (n, 2) at an array of parameters s."""
        x, y, dx, dy, _, _ = self._curve(np.asarray(s, dtype=float), _ARRAY)
        norm = np.hypot(dx, dy)
        return np.column_stack([x, y]), np.column_stack([dx / norm, dy / norm])

    @functools.lru_cache(maxsize=_CACHED)
    def peak_feedforward(self) -> tuple[float, float]:
        """(max |v_d|, max |w_d|) over one period, from a dense grid [m/s, rad/s]."""
        u = self.feedforwards(np.linspace(0.0, self.period, 20 * _TABLE_POINTS))
        return float(np.abs(u[:, 0]).max()), float(np.abs(u[:, 1]).max())

    @functools.lru_cache(maxsize=_CACHED)
    def min_radius(self) -> float:
        """Minimum radius of curvature of the path [m], from a dense grid (inf for a line)."""
        _, _, dx, dy, ddx, ddy = self._curve(np.linspace(0.0, self.period, 20 * _TABLE_POINTS), _ARRAY)
        kappa = np.abs(dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
        return float(1.0 / kappa.max()) if kappa.max() > 0 else math.inf

    def clearance(self) -> tuple[float, float, float]:
        """(g [m], s_a, s_b): half the smallest distance between two non-adjacent parts of the path,
        at c(s_a) and c(s_b); a lane of half-width >= g overlaps itself. (inf, nan, nan) when not
        checked: the built-in curves are simple or, like the figure-eight, cross on purpose."""
        return math.inf, math.nan, math.nan

    # --- closest point ---------------------------------------------------------------------
    def _search_grid(self, P: np.ndarray) -> np.ndarray:
        """Candidate path parameters for the closest points of P: one period, sampled densely."""
        return self._grid_t

    def foot(self, px: float, py: float, s_hint: float | None = None,
             max_distance: float = math.inf) -> tuple[float, float, float, float, float, bool]:
        """Closest path point to (px, py) for per-step use: (s*, c_x, c_y, t_x, t_y, local).

        Newton on t'(s) (c(s) - p) = 0 from ``s_hint`` (the previous step's s*, scalar math);
        the global ``closest`` when there is no hint, Newton stalls or fails, or the foot is
        farther than ``max_distance`` [m] (a local foot may then lie on the wrong branch).
        (t_x, t_y) is the unit tangent at s*; ``local`` says whether Newton sufficed.
        """
        if s_hint is not None and math.isfinite(s_hint):
            s = s_hint
            for _ in range(_FOOT_ITERS):
                cx, cy, dx, dy, ddx, ddy = self._curve(s, _SCALAR)
                rx, ry = cx - px, cy - py
                speed2 = dx * dx + dy * dy
                hess = speed2 + ddx * rx + ddy * ry
                if not hess > 0.0:
                    break
                step = (dx * rx + dy * ry) / hess
                if abs(step) * math.sqrt(speed2) < _FOOT_TOL:
                    if rx * rx + ry * ry > max_distance * max_distance:
                        break
                    speed = math.sqrt(speed2)
                    return s, cx, cy, dx / speed, dy / speed, True
                s -= step
        s = self.closest((px, py))
        cx, cy, dx, dy, _, _ = self._curve(s, _SCALAR)
        speed = math.hypot(dx, dy)
        return s, cx, cy, dx / speed, dy / speed, False

    def closest(self, p) -> np.ndarray:
        """Path parameter s* of the closest path point to each point p [m].

        p has shape (2,) or (n, 2); returns a float or shape (n,). A k-d tree over a dense
        sampling of the path finds the nearest sample; Newton on t'(s) (c(s) - p) = 0,
        kept inside the neighbouring grid cells, refines it.
        """
        P = np.atleast_2d(np.asarray(p, dtype=float))
        grid = self._search_grid(P)
        if grid is self._grid_t:
            tree = self._grid_tree
        else:
            gx, gy, *_ = self._curve(grid, _ARRAY)
            tree = cKDTree(np.column_stack([gx, gy]))
        s = grid[tree.query(P)[1]]
        step = grid[1] - grid[0]
        lo, hi = s - step, s + step
        for _ in range(6):
            x, y, dx, dy, ddx, ddy = self._curve(s, _ARRAY)
            rx, ry = x - P[:, 0], y - P[:, 1]
            grad = dx * rx + dy * ry
            hess = dx * dx + dy * dy + ddx * rx + ddy * ry
            s = np.clip(np.where(hess > 0, s - grad / np.where(hess > 0, hess, 1.0), s), lo, hi)
        return s if np.ndim(p) == 2 else float(s[0])


@dataclass(frozen=True)
class Ellipse(Reference):
    """x_d = r1 cos(omega t), y_d = r2 sin(omega t): the paper's reference (Sec. V)."""

    kind: ClassVar[str] = "ellipse"
    r1: float = 1.3
    r2: float = 1.0
    omega: float = 0.8
    positive: ClassVar[tuple[str, ...]] = ("r1", "r2", "omega")

    def _curve(self, t, m):
        w = self.omega
        c, s = m.cos(w * t), m.sin(w * t)
        return (self.r1 * c, self.r2 * s, -self.r1 * w * s, self.r2 * w * c,
                -self.r1 * w * w * c, -self.r2 * w * w * s)


@dataclass(frozen=True)
class Circle(Reference):
    """x_d = radius cos(omega t), y_d = radius sin(omega t)."""

    kind: ClassVar[str] = "circle"
    radius: float = 1.0
    omega: float = 0.8  # [rad/s]; negative runs clockwise
    positive: ClassVar[tuple[str, ...]] = ("radius",)
    nonzero: ClassVar[tuple[str, ...]] = ("omega",)

    def _curve(self, t, m):
        r, w = self.radius, self.omega
        c, s = m.cos(w * t), m.sin(w * t)
        return r * c, r * s, -r * w * s, r * w * c, -r * w * w * c, -r * w * w * s


@dataclass(frozen=True)
class FigureEight(Reference):
    """x_d = a sin(omega t), y_d = (a/2) sin(2 omega t) (a lemniscate of Gerono)."""

    kind: ClassVar[str] = "figure_eight"
    a: float = 1.5
    omega: float = 0.5
    positive: ClassVar[tuple[str, ...]] = ("a", "omega")

    def _curve(self, t, m):
        a, w = self.a, self.omega
        s1, c1 = m.sin(w * t), m.cos(w * t)
        s2, c2 = m.sin(2 * w * t), m.cos(2 * w * t)
        return (a * s1, 0.5 * a * s2, a * w * c1, a * w * c2,
                -a * w * w * s1, -2.0 * a * w * w * s2)


@dataclass(frozen=True)
class Sine(Reference):
    """x_d = speed t, y_d = amplitude sin(2 pi x_d / wavelength): an open, winding road."""

    kind: ClassVar[str] = "sine"
    closed: ClassVar[bool] = False
    speed: float = 0.5
    amplitude: float = 0.3
    wavelength: float = 4.0
    positive: ClassVar[tuple[str, ...]] = ("speed", "wavelength")

    @property
    def period(self) -> float:
        return self.wavelength / self.speed

    def _curve(self, t, m):
        k = TAU / self.wavelength
        A, V = self.amplitude, self.speed
        s, c = m.sin(k * V * t), m.cos(k * V * t)
        return V * t, A * s, V, A * k * V * c, 0.0 * t, -A * (k * V) ** 2 * s

    def _search_grid(self, P):
        # The path is a graph over x: a closest point lies within one wavelength of x = p_x.
        lo, hi = P[:, 0].min() / self.speed - self.period, P[:, 0].max() / self.speed + self.period
        return np.linspace(lo, hi, int(np.ceil((hi - lo) / self.period * _GRID_POINTS)) + 1)
