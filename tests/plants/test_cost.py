"""The cost terms' scalar forms (controllers) against their array forms (metrics) and closed forms."""

import math

import numpy as np
import pytest

from lanebench.plants import cost


def test_scalar_and_array_actuator_penalty_agree_inside_at_and_beyond_the_bound():
    ubar, r = (5.0, 2.0), (1.0, 0.5)
    rng = np.random.default_rng(1)
    U = np.vstack([rng.uniform(-5, 5, (50, 2)), [[5.0, -2.0], [-5.0, 2.0], [5.0001, 0.0], [0.0, -2.1]]])
    array = cost.actuator_penalty(U, ubar, r)
    scalar = [cost.actuator_cost(u, ubar[0], r[0]) + cost.actuator_cost(w, ubar[1], r[1]) for u, w in U]
    np.testing.assert_allclose(array, scalar, rtol=1e-13, atol=1e-15)
    assert array[-2] == array[-1] == math.inf
    assert array[-4] == pytest.approx(2 * math.log(2) * (1.0 * 25 + 0.5 * 4))  # both inputs at the bound


def test_barrier_penalty_is_k_p_s_over_h_of_the_scalar_schedule():
    r_hw = 0.2
    h = np.array([1e-4, 0.01, 0.05, 0.1, 0.15, 0.2, 0.0, -0.05])
    got = cost.barrier_penalty(h, r_hw)
    want = [cost.K_P * cost.schedule(x, r_hw)[0] / x if x > 0 else math.inf for x in h]
    np.testing.assert_allclose(got, want, rtol=1e-14)
    assert cost.schedule(0.0, r_hw)[0] == 1.0 and cost.schedule(r_hw, r_hw)[0] == pytest.approx(0.0, abs=1e-15)


def test_bounded_barrier_is_finite_at_h_zero_and_matches_its_definition():
    s, Bb, _ = cost.bounded_barrier(0.0, 0.2)
    assert (s, Bb) == (1.0, cost.K_P / cost.C)
    s, Bb, _ = cost.bounded_barrier(0.07, 0.2, k_p=2.0, c=0.5)
    assert Bb == pytest.approx(2.0 * 0.5 * (1 + math.cos(math.pi * 0.07 / 0.2)) / 0.57, rel=1e-14)
