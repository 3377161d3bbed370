"""The cost terms' scalar forms (controllers) against their array forms (metrics) and closed forms."""

import math

import numpy as np
import pytest

from lanebench.plants import cost
from lanebench.plants.cost import bounded_barrier, quadratic_schedule, repaired_barrier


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


@pytest.mark.parametrize("barrier,r", [
    (bounded_barrier, 0.2), (repaired_barrier, 0.2), (repaired_barrier, 0.15),
    (lambda h, r, k, c: repaired_barrier(h, r, k, c, quadratic_schedule), 0.15)])
def test_barrier_derivative_matches_finite_differences(barrier, r):
    for h in (-0.5, -0.1, -0.01, -1e-4, 1e-4, 0.03, 0.1, 0.14, r - 1e-4):
        _, _, d = barrier(h, r, 3.5, 1.0)
        fd = (barrier(h + 1e-7, r, 3.5, 1.0)[1] - barrier(h - 1e-7, r, 3.5, 1.0)[1]) / 2e-7
        assert d == pytest.approx(fd, rel=1e-6, abs=1e-6)
    # C^1 at the lane edge: value and slope continuous across h = 0
    lo, hi = barrier(-1e-12, r, 3.5, 1.0), barrier(0.0, r, 3.5, 1.0)
    assert lo[1] == pytest.approx(hi[1], rel=1e-9) and lo[2] == pytest.approx(hi[2], rel=1e-9)


def test_printed_barrier_reverses_outside_the_lane_and_is_weakest_at_the_edge():
    """The paper's B_bound (r_hw = 0.2, k_p = 3.5, c = 1): |dB/dh| = k_p / c^2 = 3.5 at h = 0, 26.4 at
    mid-lane, and dB/dh = 0 at h = -8.2 mm (root found by scipy), positive (pushing out) beyond."""
    from scipy.optimize import brentq
    d = lambda h: bounded_barrier(h, 0.2, 3.5, 1.0)[2]  # noqa: E731
    assert d(0.0) == pytest.approx(-3.5, rel=1e-12)
    assert d(0.1) == pytest.approx(-3.5 * (math.pi / 0.4 * 1.1 + 0.5) / 1.21, rel=1e-12)
    assert abs(d(0.1)) == pytest.approx(26.4, abs=0.05)
    root = brentq(d, -0.05, -1e-4)
    assert root == pytest.approx(-0.0082, abs=5e-5)
    assert d(root - 1e-3) > 0 and d(-0.1) > 0


def test_repaired_barriers_push_inwards_at_any_distance_outside_the_lane():
    r, hs = 0.15, np.linspace(-0.8, 0.15, 400)
    held = np.array([repaired_barrier(h, r, 3.5, 1.0)[2] for h in hs])
    quad = np.array([repaired_barrier(h, r, 3.5, 1.0, quadratic_schedule)[2] for h in hs])
    for d in (held, quad):
        assert np.all(d[:-1] < 0) and d[-1] == pytest.approx(0.0, abs=1e-12)   # decreasing up to the centre h = r
    np.testing.assert_allclose(held[hs < 0], -3.5, rtol=1e-12)            # s = 1, slope of the tangent line: -k_p / c^2
    inside = hs >= 0
    assert np.argmax(np.abs(quad[inside])) == 0                           # quadratic: steepest at the edge
    assert quad[inside][0] == pytest.approx(-3.5 * (2 / r + 1), rel=1e-2)
    np.testing.assert_allclose([repaired_barrier(h, r, 3.5, 1.0)[1] for h in hs[inside]],
                               [bounded_barrier(h, r, 3.5, 1.0)[1] for h in hs[inside]], rtol=1e-14)  # printed inside
