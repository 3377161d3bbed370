"""The one wrap convention, the heading branch and the frame rotation, against closed forms."""

import math

import numpy as np
import pytest

from lanebench.plants.frames import TAU, frame_error, nearest_turn, to_frame, wrap, wrap_array


def test_wrap_lands_in_minus_pi_pi_and_removes_whole_turns():
    rng = np.random.default_rng(0)
    d = rng.uniform(-math.pi, math.pi, 200)
    k = rng.integers(-5, 6, 200)
    a = d + k * TAU
    w = wrap_array(a)
    assert np.all(np.abs(w) <= math.pi)
    np.testing.assert_allclose(w, d, atol=1e-13)
    assert w.tolist() == [wrap(x) for x in a.tolist()]  # the array form is the scalar one, bit for bit
    assert wrap_array(np.zeros((2, 3))).shape == (2, 3)


def test_wrap_array_is_math_remainder_bit_for_bit_on_ties_signed_zeros_and_large_angles():
    rng = np.random.default_rng(3)
    ties = rng.integers(-60, 60, 500) * math.pi  # |fmod| = pi for odd multiples: the parity cases
    edges = [0.0, -0.0, math.pi, -math.pi, TAU, -TAU, 3 * math.pi, -5 * math.pi, np.nextafter(math.pi, 4.0),
             np.nextafter(-math.pi, -4.0), 1e300, -1e300, 123456.789, 1e-300]
    a = np.concatenate([rng.uniform(-1e3, 1e3, 5000), rng.normal(0.0, 1e-3, 500), ties, edges]).reshape(-1, 2)
    w = wrap_array(a)
    expected = np.array([math.remainder(x, TAU) for x in a.ravel().tolist()]).reshape(a.shape)
    assert w.shape == a.shape
    assert w.tobytes() == expected.tobytes()  # same bits, signs of zero included


def test_nearest_turn_puts_an_angle_within_pi_of_another_for_floats_and_arrays():
    for angle, near in ((0.1, 4 * math.pi), (3.0, -3.0), (-7.0, 0.0)):
        moved = angle + nearest_turn(angle, near)
        assert abs(moved - near) <= math.pi and (moved - angle) / TAU == pytest.approx(round((moved - angle) / TAU))
    arr = np.array([0.1, 3.0, -7.0])
    np.testing.assert_array_equal(nearest_turn(arr, np.array([4 * math.pi, -3.0, 0.0])),
                                  [nearest_turn(0.1, 4 * math.pi), nearest_turn(3.0, -3.0), nearest_turn(-7.0, 0.0)])


def test_frame_error_is_the_rotation_into_the_reference_frame():
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    offset = np.array([0.3, -0.2])
    p = np.array([1.0, 2.0]) + R @ offset  # 0.3 ahead of the reference, 0.2 to its right
    e = frame_error((p[0], p[1], th + TAU + 0.1), (1.0, 2.0, th))
    np.testing.assert_allclose(e, (0.3, -0.2, 0.1), atol=1e-12)
    assert to_frame(1.0, 0.0, 0.0, 1.0) == (0.0, -1.0)  # frame facing +y: a step in +x is to its right
