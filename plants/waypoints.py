"""Waypoint references: a smooth curve through measured points, traversed at constant speed.

The curve (``_fit``, cached per waypoint list):
1. A cubic spline P(u) through the waypoints, u the cumulative chord length: periodic for a closed
   track (C2 all round), natural for an open one (zero curvature at both ends).
2. Its arc length by 8-point Gauss-Legendre quadrature of |P'(u)| on ``_SUB`` equal pieces of every
   segment (P' is a polynomial there, so this is exact to rounding).
3. A cubic spline Q(s) of the same kind through those ``_SUB`` points per segment at their arc lengths s:
   the curve parametrised by arc length. It passes through every waypoint exactly; its speed |Q'(s)|
   is 1 to within ``speed_error()`` (about 1e-6 on the shipped track).
The reference is c(t) = Q(speed t): heading, curvature and feedforward (eq. 5) are Q's analytic
derivatives by the chain rule, hence exactly those of the state the controllers track.

An open track continues past both ends along its end tangent, straight at the same speed (the
natural ends have zero curvature, so c stays C2 and w_d = 0 there); the continuation is not checked
against the rest of the track. A closed track repeats with period length / speed.
"""

from __future__ import annotations

import bisect
import csv
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy.spatial import cKDTree

from lanebench.plants.errors import ConfigError, check_keys, check_number
from lanebench.plants.references import _CACHED, _GRID_POINTS, Reference

_SUB = 16  # arc-length knots of Q per waypoint segment
_GAUSS = np.polynomial.legendre.leggauss(8)
_SAME = 1e-9  # [m] consecutive waypoints closer than this are duplicates
_CLEARANCE_SAMPLES = 4096  # path samples of the non-adjacent-parts search (then refined locally)


class _PointError(ConfigError):
    """A bad waypoint: ``index`` into the list (None for the list as a whole)."""

    def __init__(self, index, value, reason: str):
        self.index = index
        super().__init__("reference.points" + (f"[{index}]" if index is not None else ""), value, reason)


def _check_points(raw, closed: bool) -> tuple[tuple[float, float], ...]:
    """The waypoints as a tuple of (x, y) floats [m], or _PointError: each a pair of finite numbers,
    no two consecutive ones equal, at least 3 (closed; a last point equal to the first is dropped) or 2."""
    if isinstance(raw, (str, bytes, dict)) or not hasattr(raw, "__len__"):
        raise _PointError(None, raw, "must be a list of [x, y] pairs [m]")
    pts = []
    for i, p in enumerate(raw):
        ok = isinstance(p, (list, tuple, np.ndarray)) and len(p) == 2 and all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) for v in p)
        if not ok:
            raise _PointError(i, p, "must be a pair [x, y] of numbers [m]")
        if not all(math.isfinite(v) for v in p):
            raise _PointError(i, [float(v) for v in p], "must be finite (no NaN or Inf)")
        pts.append((float(p[0]), float(p[1])))
    if closed and len(pts) > 1 and pts[-1] == pts[0]:
        pts.pop()  # a closed track written with its first point repeated at the end
    need = 3 if closed else 2
    if len(pts) < need:
        raise _PointError(None, len(pts), f"a{' closed' if closed else 'n open'} track needs at least {need} "
                          "distinct waypoints")
    pairs = zip(range(len(pts)), pts, pts[1:] + (pts[:1] if closed else []))
    for i, a, b in pairs:
        if math.hypot(b[0] - a[0], b[1] - a[1]) <= _SAME:
            j = (i + 1) % len(pts)
            raise _PointError(j, list(b), f"repeats waypoint {i} (consecutive waypoints must differ)")
    return tuple(pts)


def read_track(path: str) -> tuple[list[tuple[float, float]], list[int]]:
    """Waypoints [m] from a CSV file with a header row naming columns x and y (others are ignored),
    and the line number of each; blank lines are skipped. ConfigError on ``reference.file`` otherwise."""
    def fail(reason):
        raise ConfigError("reference.file", str(path), reason)

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        fail("no such file")
    except UnicodeDecodeError:
        fail("is not UTF-8 text")
    except OSError as exc:
        fail(f"cannot be read: {exc.strerror or exc}")
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), 1) if any(c.strip() for c in row)]
    if not rows:
        fail("is empty: it needs a header row x,y and one waypoint per line")
    line, header = rows[0]
    names = [c.strip() for c in header]
    if "x" not in names or "y" not in names:
        fail(f"line {line}: the header {','.join(names)!r} must name the columns x and y [m]")
    cols = names.index("x"), names.index("y")
    points, lines = [], []
    for n, row in rows[1:]:
        if len(row) != len(names):
            fail(f"line {n}: {len(row)} fields, the header has {len(names)}")
        point = []
        for name, col in zip("xy", cols):
            try:
                point.append(float(row[col]))
            except ValueError:
                fail(f"line {n}, column {name} = {row[col].strip()!r}: not a number")
        points.append(tuple(point))
        lines.append(n)
    return points, lines


@functools.lru_cache(maxsize=_CACHED)
def _fit(points: tuple, closed: bool) -> tuple[np.ndarray, np.ndarray, list, list]:
    """Knots s [m] and coefficients (4, pieces, 2) of the arc-length spline Q (steps 1-3 of the module doc),
    and the same as Python floats for the scalar path: the knots, and per piece (x3, x2, x1, x0, y3, y2, y1, y0)."""
    from scipy.interpolate import CubicSpline  # ~0.4 s of imports: only for a waypoint track, not at startup

    P = np.array(points + points[:1] if closed else points, dtype=float)
    u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P, axis=0).T))])
    bc = "periodic" if closed else "natural"
    chord = CubicSpline(u, P, bc_type=bc)
    uf = np.append((u[:-1, None] + np.diff(u)[:, None] * np.arange(_SUB) / _SUB).ravel(), u[-1])
    nodes, weights = _GAUSS
    half = np.diff(uf) / 2
    speed = np.linalg.norm(chord((uf[:-1] + half)[:, None] + half[:, None] * nodes, 1), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(half * (speed @ weights))])
    Y = chord(uf)
    Y[::_SUB] = P  # the waypoints exactly (and the periodic end equal to the start)
    arc = CubicSpline(s, Y, bc_type=bc)
    pieces = [tuple(arc.c[:, i, 0].tolist() + arc.c[:, i, 1].tolist()) for i in range(arc.c.shape[1])]
    return arc.x, arc.c, arc.x.tolist(), pieces


@dataclass(frozen=True, kw_only=True)  # keywords only: ``closed`` overrides the base's class constant
class Waypoints(Reference):
    """A track through waypoints [m] at a constant speed [m/s]; closed (periodic) or open.

    The suite gives ``points = [[x, y], ...]`` or ``file = "track.csv"`` (``read_track``; relative paths
    are the suite's business). The spec stores the points themselves, so a run is reproducible
    without the file and its id changes exactly when the points do.
    """

    kind: ClassVar[str] = "waypoints"
    points: tuple  # ((x, y), ...) [m]
    closed: bool = True
    speed: float = 0.5  # [m/s]

    @classmethod
    def from_params(cls, **params) -> "Waypoints":
        check_keys(params, ("file", "points", "closed", "speed"), "reference.", cls.kind)
        if ("file" in params) == ("points" in params):
            raise ConfigError("reference.points", params.get("points"), "needs exactly one of points and file")
        if "file" in params:
            file = params.pop("file")
            if not isinstance(file, str) or not file:
                raise ConfigError("reference.file", file, "must be a file name (a CSV with columns x, y)")
            points, lines = read_track(file)
            try:
                params["points"] = _check_points(points, params.get("closed", True) is True)
            except _PointError as exc:
                where = f"line {lines[exc.index]}: waypoint {exc.value}" if exc.index is not None else f"{exc.value} waypoints:"
                raise ConfigError("reference.file", file, f"{where} {exc.reason}") from None
        return cls(**params)

    def _check_params(self) -> None:
        if not isinstance(self.closed, bool):
            raise ConfigError("reference.closed", self.closed, "must be true or false")
        check_number("reference.speed", self.speed, "positive", "m/s")
        pts = _check_points(self.points, self.closed)
        set_ = functools.partial(object.__setattr__, self)
        set_("points", pts)
        set_("speed", float(self.speed))
        for name, value in zip(("_knots", "_coef", "_knot_list", "_pieces"), _fit(pts, self.closed)):
            set_(name, value)
        set_("_length", self._knot_list[-1])

    def params(self) -> dict:
        return {"kind": self.kind, "points": [list(p) for p in self.points], "closed": self.closed,
                "speed": self.speed}

    @property
    def length(self) -> float:
        """Length of the track through the waypoints [m] (one lap when closed)."""
        return self._length

    @property
    def period(self) -> float:
        """Time of one lap (closed) or from the first waypoint to the last (open) [s]."""
        return self._length / self.speed

    @property
    def periodic(self) -> bool:
        return self.closed

    def _curve(self, t, m):
        if m is not math:
            return self._curves(t)
        v, L = self.speed, self._length
        s = v * t
        if self.closed:
            s %= L
        at = min(max(s, 0.0), L)
        i = min(max(bisect.bisect_right(self._knot_list, at) - 1, 0), len(self._pieces) - 1)
        h = at - self._knot_list[i]
        a3, a2, a1, a0, b3, b2, b1, b0 = self._pieces[i]
        dx, dy = (3 * a3 * h + 2 * a2) * h + a1, (3 * b3 * h + 2 * b2) * h + b1
        x, y = ((a3 * h + a2) * h + a1) * h + a0 + (s - at) * dx, ((b3 * h + b2) * h + b1) * h + b0 + (s - at) * dy
        ddx, ddy = (6 * a3 * h + 2 * a2, 6 * b3 * h + 2 * b2) if s == at else (0.0, 0.0)
        return x, y, v * dx, v * dy, v * v * ddx, v * v * ddy

    def _curves(self, t):
        """``_curve`` at an array of times: the same pieces, evaluated with numpy."""
        v, L = self.speed, self._length
        s = v * np.asarray(t, dtype=float)
        if self.closed:
            s = np.mod(s, L)
        at = np.clip(s, 0.0, L)
        i = np.clip(np.searchsorted(self._knots, at, side="right") - 1, 0, self._coef.shape[1] - 1)
        h = (at - self._knots[i])[..., None]
        a3, a2, a1, a0 = self._coef[:, i]
        d = (3 * a3 * h + 2 * a2) * h + a1
        p = ((a3 * h + a2) * h + a1) * h + a0 + (s - at)[..., None] * d
        dd = np.where((s == at)[..., None], 6 * a3 * h + 2 * a2, 0.0)
        return p[..., 0], p[..., 1], v * d[..., 0], v * d[..., 1], v * v * dd[..., 0], v * v * dd[..., 1]

    @functools.lru_cache(maxsize=_CACHED)
    def speed_error(self) -> float:
        """max | |Q'(s)| - 1 | over a dense grid: how far from constant the speed is (relative)."""
        _, _, dx, dy, _, _ = self._curves(np.linspace(0.0, self.period, 20 * _GRID_POINTS))
        return float(np.abs(np.hypot(dx, dy) / self.speed - 1.0).max())

    def __post_init__(self):
        super().__post_init__()
        if not self.closed:  # the search grid (and its k-d tree) of points that project inside [0, T], once
            object.__setattr__(self, "_ends", (self._curve(0.0, math), self._curve(self.period, math)))
            grid = self._open_grid(0.0, self.period)
            gx, gy, *_ = self._curves(grid)
            object.__setattr__(self, "_grid_t", grid)
            object.__setattr__(self, "_grid_tree", cKDTree(np.column_stack([gx, gy])))

    def _open_grid(self, lo: float, hi: float) -> np.ndarray:
        """Search grid over [lo, hi] [s] of an open track, _GRID_POINTS cells per period and one cell beyond."""
        pad = self.period / _GRID_POINTS
        return np.linspace(lo - pad, hi + pad, int(np.ceil((hi - lo) / self.period * _GRID_POINTS)) + 3)

    def _search_grid(self, P):
        if self.closed:
            return self._grid_t
        # an open track continues along its end tangents: cover the projections of P onto both rays
        T = self.period
        (x0, y0, dx0, dy0, _, _), (x1, y1, dx1, dy1, _, _) = self._ends
        before = ((P[:, 0] - x0) * dx0 + (P[:, 1] - y0) * dy0).min() / (dx0 * dx0 + dy0 * dy0)
        after = ((P[:, 0] - x1) * dx1 + (P[:, 1] - y1) * dy1).max() / (dx1 * dx1 + dy1 * dy1)
        lo, hi = min(0.0, before), T + max(0.0, after)
        return self._grid_t if lo == 0.0 and hi == T else self._open_grid(lo, hi)

    @functools.lru_cache(maxsize=_CACHED)
    def clearance(self) -> tuple[float, float, float]:
        """Half the smallest distance between points of the track at least pi R_min apart along it
        (R_min = ``min_radius()``), if below R_min; else (inf, nan, nan), the curvature limiting the lane first.

        With that window, min(R_min, this) is the reach of the path: points closer along it than pi R_min
        are never closer in the plane than 2 R_min sin(arc / 2 R_min) (Schur's comparison with a circle),
        and a double normal turns the tangent by at least pi, so it spans at least pi R_min. Pairs come from
        ``_CLEARANCE_SAMPLES`` samples (a k-d tree, pairs closer than 2 R_min) and the best is refined locally.
        """
        L, r_min = self._length, self.min_radius()
        window = math.pi * r_min
        none = math.inf, math.nan, math.nan
        if window >= (L / 2 if self.closed else L):
            return none
        s = np.linspace(0.0, L, _CLEARANCE_SAMPLES, endpoint=not self.closed)
        X = np.column_stack(self._curves(s / self.speed)[:2])
        step = s[1] - s[0]
        pairs = cKDTree(X).query_pairs(2 * r_min + 2 * step, output_type="ndarray")
        sep = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
        if self.closed:
            sep = np.minimum(sep, L - sep)
        pairs = pairs[sep >= window]
        if not len(pairs):
            return none
        d = np.hypot(*(X[pairs[:, 0]] - X[pairs[:, 1]]).T)
        i, j = pairs[np.argmin(d)]
        a, b = (np.clip(np.linspace(s[k] - 2 * step, s[k] + 2 * step, 201), 0.0, L) for k in (i, j))
        A, B = (np.column_stack(self._curves(q / self.speed)[:2]) for q in (a, b))
        d, sa, sb = self._nearest_apart(A, a, B, b, window)
        if d >= 2 * r_min:
            return none
        return d / 2, sa / self.speed, sb / self.speed

    def _nearest_apart(self, A, sa, B, sb, window) -> tuple[float, float, float]:
        """(distance [m], s_a, s_b [m]) of the closest pair of samples of A and B at least ``window`` apart along the track."""
        D = np.hypot(A[:, None, 0] - B[None, :, 0], A[:, None, 1] - B[None, :, 1])
        sep = np.abs(sa[:, None] - sb[None, :])
        if self.closed:
            sep = np.minimum(sep, self._length - sep)
        D[sep < window] = np.inf
        i, j = np.unravel_index(np.argmin(D), D.shape)
        return float(D[i, j]), float(sa[i]), float(sb[j])
