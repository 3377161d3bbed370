"""Angles and the reference frame: the one wrap convention and the one frame rotation.

``wrap`` maps an angle difference [rad] to [-pi, pi] by the IEEE remainder (exact, no rounding);
``nearest_turn`` moves an angle onto the 2 pi branch of another (unwrapped headings); ``to_frame`` rotates a world-frame offset into a frame of heading theta. Both take the
namespace's numbers as they are: Python floats, numpy arrays or CasADi expressions.
"""

from __future__ import annotations

import math

import numpy as np

TAU = 2.0 * math.pi


def wrap(angle: float) -> float:
    """An angle [rad] wrapped to [-pi, pi] (math.remainder by 2 pi; pi and -pi both stay)."""
    return math.remainder(angle, TAU)


def wrap_array(angles) -> np.ndarray:
    """``wrap`` elementwise on an array of finite angles [rad] (the same exact remainder, bit for bit).

    fmod is exact; where |fmod| > pi one turn off it is exact too (Sterbenz: pi <= |r| < 2 pi), and
    that is the IEEE remainder; the ties |fmod| = pi, whose answer depends on the quotient's parity,
    go through ``math.remainder`` itself."""
    a = np.asarray(angles, dtype=float)
    r = np.fmod(a, TAU)
    out = np.where(np.abs(r) > math.pi, r - np.copysign(TAU, r), r)
    tie = np.abs(r) == math.pi
    if tie.any():
        out[tie] = [math.remainder(x, TAU) for x in a[tie].tolist()]
    return out


def nearest_turn(angle, near):
    """2 pi k [rad], k the whole number of turns that puts ``angle + 2 pi k`` within pi of ``near``: the
    branch convention of unwrapped headings; floats or numpy arrays (half-to-even rounding on both)."""
    k = (near - angle) / TAU
    return TAU * (np.round(k) if isinstance(k, np.ndarray) else round(k))


def to_frame(dx, dy, c, s):
    """(along, cross) = R(theta)' (dx, dy) [m] with c = cos theta, s = sin theta; cross > 0 to the left."""
    return c * dx + s * dy, -s * dx + c * dy


def frame_error(x, ref) -> tuple[float, float, float]:
    """e = (along-track [m], cross-track [m], wrapped heading [rad]) of the state x = (x, y, theta)
    against the reference state ref = (x_d, y_d, theta_d): the reference-frame error of eq. 4's tracker."""
    along, cross = to_frame(x[0] - ref[0], x[1] - ref[1], math.cos(ref[2]), math.sin(ref[2]))
    return along, cross, wrap(x[2] - ref[2])
