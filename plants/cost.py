"""The paper's cost terms (Sec. IV-C, eqs. 16-17, 28): R_u, s(h), B, B_bound and k_p.

Each term has a scalar form (Python floats, for the controllers' per-step code) and, where the
metrics need it, an array form over many samples; tests check the two against each other and
against quadrature / finite differences.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import xlogy

K_P = 3.5  # barrier gain k_p of B = k_p s / h (Table I / Sec. V)
C = 1.0  # offset c of B_bound = k_p s / (h + c) (eq. 28)


def actuator_cost(u: float, ubar: float, r: float) -> float:
    """One term of R_u (eq. 17) in closed form: r ubar^2 [(1 + z) ln(1 + z) + (1 - z) ln(1 - z)], z = u / ubar.

    Equal to 2 r ubar [u atanh(z) + (ubar / 2) ln(1 - z^2)] and finite (2 ln 2 r ubar^2) at |z| = 1,
    which a saturated tanh reaches in floating point; inf for |z| > 1.
    """
    z = u / ubar
    if not -1.0 <= z <= 1.0:
        return math.inf
    hi = (1.0 + z) * math.log1p(z) if z > -1.0 else 0.0
    lo = (1.0 - z) * math.log1p(-z) if z < 1.0 else 0.0
    return r * ubar * ubar * (hi + lo)


def actuator_penalty(u_mm: np.ndarray, ubar, r=(1.0, 1.0)) -> np.ndarray:
    """R_u(u_mm) of eq. 17 per row of u_mm (n, 2): the array form of ``actuator_cost`` summed over
    both inputs; inf where |u_i| > ubar_i."""
    ubar = np.asarray(ubar, dtype=float)
    z = u_mm / ubar
    inside = np.abs(z) <= 1
    zc = np.where(inside, z, 0.0)
    terms = np.asarray(r) * ubar ** 2 * (xlogy(1 + zc, 1 + zc) + xlogy(1 - zc, 1 - zc))
    return np.where(inside, terms, np.inf).sum(axis=1)


def schedule(h: float, r_hw: float) -> tuple[float, float]:
    """s(h) = (1 + cos(pi h / r_hw)) / 2 of Sec. IV-C and ds/dh [1/m]; h, r_hw [m]."""
    k = math.pi / r_hw
    return 0.5 + 0.5 * math.cos(k * h), -0.5 * k * math.sin(k * h)


def bounded_barrier(h: float, r_hw: float, k_p: float = K_P, c: float = C) -> tuple[float, float, float]:
    """(s(h), B_bound = k_p s(h) / (h + c) (eq. 28), dB_bound/dh [1/m])."""
    s, ds = schedule(h, r_hw)
    den = h + c
    return s, k_p * s / den, k_p * (ds * den - s) / (den * den)


def held_schedule(h: float, r_hw: float) -> tuple[float, float]:
    """The printed s(h) inside the lane (h >= 0), held at s(0) = 1 outside it, and ds/dh [1/m] (C^1 at h = 0)."""
    return schedule(h, r_hw) if h >= 0.0 else (1.0, 0.0)


def quadratic_schedule(h: float, r: float) -> tuple[float, float]:
    """s(h) = (1 - h/r)^2 for h <= r (0 above) and ds/dh [1/m]: 1 at the lane edge, 0 at the centre (h = r)."""
    if h >= r:
        return 0.0, 0.0
    q = 1.0 - h / r
    return q * q, -2.0 * q / r


SCHEDULES = {"cosine": schedule, "held": held_schedule, "quadratic": quadratic_schedule}
"""s(h) by et_adp's ``schedule`` name: the printed one and the two repaired ones."""


def repaired_barrier(h: float, r: float, k_p: float = K_P, c: float = C,
                     s_of_h=held_schedule) -> tuple[float, float, float]:
    """(s(h), B_bound, dB_bound/dh [1/m]) with B_bound = k_p s(h) / (h + c) for h >= 0 and
    k_p s(h) (1 - h/c) / c for h < 0 (the tangent line of 1/(h + c) at 0): C^1, and decreasing in h
    everywhere for a non-increasing s (``held_schedule``, ``quadratic_schedule``). The printed
    ``bounded_barrier`` instead turns outwards 8.2 mm outside the lane (r = 0.2 m, k_p = 3.5, c = 1)."""
    s, ds = s_of_h(h, r)
    if h >= 0.0:
        inv, dinv = 1.0 / (h + c), -1.0 / ((h + c) * (h + c))
    else:
        inv, dinv = (1.0 - h / c) / c, -1.0 / (c * c)
    return s, k_p * s * inv, k_p * (ds * inv + s * dinv)


def barrier_penalty(h: np.ndarray, r_hw: float, k_p: float = K_P) -> np.ndarray:
    """B = k_p s(h) / h (Sec. IV-C) per sample of h (n,) [m]; inf where h <= 0 (outside the lane)."""
    hp = np.where(h > 0, h, 1.0)
    return np.where(h > 0, k_p * 0.5 * (1 + np.cos(np.pi * hp / r_hw)) / hp, np.inf)
