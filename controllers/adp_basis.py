"""Critic bases Phi(a, b, c) of et_adp (the paper gives l_N = 23 but not the terms).

Every basis is a set of monomials a^p b^q c^r of the tracking error with p + q + r >= 2, so
Phi(0) = 0 and grad Phi(0) = 0 (V_hat = W'Phi has its minimum at e = 0 for any W >= 0 on the
squares). (a, b, c) is either the error rotated into the reference frame,
(a, b) = R(theta_d)' (p - p_d), c = e_theta ("frame" bases), or the world-frame error
(e_x, e_y, e_theta) ("world" bases).

  frame_poly, world_poly (23): all 16 monomials of degree 2 and 3, the 6 squares of the degree-2
      monomials (a^4, a^2 b^2, ...), and a b c^2;
  even_poly (23, frame): all 6 monomials of degree 2 and all 15 of degree 4, plus a^2 b^2 c^2 and
      c^6; every term has even degree, so Phi(-e) = Phi(e) (the value cannot prefer one side);
  quadratic (6, frame): the degree-2 monomials only, V_hat = e'Pe as in an LQR value.

The partial derivatives of a basis are spanned by a fixed list of monomials (``grad_exponents``);
d(W'Phi)/d(a, b, c) = (D W).reshape(3, -1) @ m(a, b, c) with D = ``gradient_matrix()``, so the
controller's per-step gradient is one small matrix product on precomputed coefficients.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np


def monomial_exponents(degree: int) -> list[tuple[int, int, int]]:
    """Exponents (p, q, r) of a^p b^q c^r with p + q + r = degree, in descending lexicographic order."""
    return [(p, q, degree - p - q) for p in range(degree, -1, -1) for q in range(degree - p, -1, -1)]


CUBIC_EXPONENTS: tuple[tuple[int, int, int], ...] = tuple(
    monomial_exponents(2) + monomial_exponents(3)
    + [(2 * p, 2 * q, 2 * r) for p, q, r in monomial_exponents(2)] + [(1, 1, 2)])
EVEN_EXPONENTS: tuple[tuple[int, int, int], ...] = tuple(
    monomial_exponents(2) + monomial_exponents(4) + [(2, 2, 2), (0, 0, 6)])
QUADRATIC_EXPONENTS: tuple[tuple[int, int, int], ...] = tuple(monomial_exponents(2))

_CUBIC_GRAD = tuple(monomial_exponents(1) + monomial_exponents(2) + monomial_exponents(3))


def _cubic_grad_monomials(a: float, b: float, c: float) -> tuple[float, ...]:
    """The 19 monomials of degree 1-3 (order of _CUBIC_GRAD), written out: the per-step hot path."""
    aa, ab, ac, bb, bc, cc = a * a, a * b, a * c, b * b, b * c, c * c
    return (a, b, c, aa, ab, ac, bb, bc, cc,
            aa * a, aa * b, aa * c, ab * b, ab * c, ac * c, bb * b, bb * c, bc * c, cc * c)


def _powers(x: float, n: int) -> list[float]:
    out = [1.0]
    for _ in range(n):
        out.append(out[-1] * x)
    return out


class Basis:
    """A monomial basis: ``values`` Phi(a, b, c), ``grad_monomials`` and ``gradient_matrix``."""

    def __init__(self, name: str, exponents, frame: bool):
        self.name, self.exponents, self.frame = name, tuple(exponents), frame
        self.size = len(self.exponents)
        lowered = {tuple(e - (i == j) for j, e in enumerate(exp)) for exp in self.exponents for i in range(3) if exp[i]}
        self.grad_exponents = tuple(sorted(lowered, key=lambda e: (sum(e), [-x for x in e])))
        self._deg = tuple(max(e[i] for e in self.exponents) for i in range(3))
        if self.grad_exponents == _CUBIC_GRAD:
            self.grad_monomials = _cubic_grad_monomials

    def values(self, a: float, b: float, c: float) -> list[float]:
        """Phi(a, b, c): one value per exponent."""
        pa, pb, pc = _powers(a, self._deg[0]), _powers(b, self._deg[1]), _powers(c, self._deg[2])
        return [pa[p] * pb[q] * pc[r] for p, q, r in self.exponents]

    def grad_monomials(self, a: float, b: float, c: float) -> list[float]:
        """The monomials of ``grad_exponents`` at (a, b, c)."""
        pa, pb, pc = _powers(a, self._deg[0]), _powers(b, self._deg[1]), _powers(c, self._deg[2])
        return [pa[p] * pb[q] * pc[r] for p, q, r in self.grad_exponents]

    @cached_property
    def D(self) -> np.ndarray:
        """(3 n, size), n = len(grad_exponents): row i n + m holds the coefficient of monomial m in dPhi_j/d(a, b, c)_i."""
        index = {e: m for m, e in enumerate(self.grad_exponents)}
        n = len(self.grad_exponents)
        D = np.zeros((3 * n, self.size))
        for j, exp in enumerate(self.exponents):
            for i in range(3):
                if exp[i]:
                    low = list(exp)
                    low[i] -= 1
                    D[i * n + index[tuple(low)], j] = exp[i]
        D.flags.writeable = False
        return D


BASES: dict[str, Basis] = {
    "frame_poly": Basis("frame_poly", CUBIC_EXPONENTS, frame=True),
    "world_poly": Basis("world_poly", CUBIC_EXPONENTS, frame=False),
    "even_poly": Basis("even_poly", EVEN_EXPONENTS, frame=True),
    "quadratic": Basis("quadratic", QUADRATIC_EXPONENTS, frame=True),
}
