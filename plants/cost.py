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


def barrier_penalty(h: np.ndarray, r_hw: float, k_p: float = K_P) -> np.ndarray:
    """B = k_p s(h) / h (Sec. IV-C) per sample of h (n,) [m]; inf where h <= 0 (outside the lane)."""
    hp = np.where(h > 0, h, 1.0)
    return np.where(h > 0, k_p * 0.5 * (1 + np.cos(np.pi * hp / r_hw)) / hp, np.inf)
