"""The lane: a tube of half-width r_hw around the reference path (paper Sec. IV-C, Fig. 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lanebench.plants.errors import ConfigError, check_number
from lanebench.plants.frames import to_frame
from lanebench.plants.references import Reference

MODES = ("paper", "geometric")


@dataclass(frozen=True)
class Lane:
    """Signed lateral offset of a point from the centreline, positive to the left.

    Modes:
      ``paper``: e_lat = n(theta_d(t))' (p - p_d(t)), the normal at the *current*
        reference point (the paper's d_proj); depends on time.
      ``geometric``: n(s*)' (p - c(s*)) with s* the true closest path point; the
        distance that says whether the robot is in the lane. Metrics always use it.
    """

    reference: Reference
    half_width: float

    def __post_init__(self):
        r = self.half_width
        check_number("lane_half_width", r, "positive", "m")
        rmin = self.reference.min_radius()
        if r >= rmin:
            raise ConfigError("lane_half_width", r,
                              f"must be below the path's minimum radius of curvature {rmin:.4g} m, "
                              "or the lane's edges fold over")
        gap, sa, sb = self.reference.clearance()
        if r >= gap:
            (ax, ay), (bx, by) = self.reference.position(sa), self.reference.position(sb)
            raise ConfigError("lane_half_width", r,
                              f"must be below half the distance {2 * gap:.4g} m between two non-adjacent parts of "
                              f"the path, at ({ax:.4g}, {ay:.4g}) and ({bx:.4g}, {by:.4g}) m, or the lane overlaps itself")

    def offset(self, p, t: float, mode: str = "geometric") -> float:
        """Signed offset [m] of the point p = (x, y) at time t [s] (t is used in paper mode)."""
        return float(self.offsets(np.asarray(p, dtype=float)[None, :2], np.array([t]), mode)[0])

    def margins(self, P: np.ndarray) -> np.ndarray:
        """Lateral margins h = r_hw - |d| [m] of points P (n, >=2) on the geometric lane; negative outside."""
        return self.half_width - np.abs(self.offsets(P, np.zeros(len(P)), "geometric"))

    def offsets(self, P: np.ndarray, t: np.ndarray, mode: str = "geometric") -> np.ndarray:
        """Signed offsets [m] of points P (n, >=2) at times t (n,)."""
        P = np.asarray(P, dtype=float)[:, :2]
        if mode == "paper":
            ref = self.reference.states(t)
            return to_frame(P[:, 0] - ref[:, 0], P[:, 1] - ref[:, 1], np.cos(ref[:, 2]), np.sin(ref[:, 2]))[1]
        if mode != "geometric":
            raise ConfigError("lane mode", mode, f"must be one of {MODES}")
        c, tan = self.reference.path_frames(self.reference.closest(P))
        return to_frame(P[:, 0] - c[:, 0], P[:, 1] - c[:, 1], tan[:, 0], tan[:, 1])[1]
