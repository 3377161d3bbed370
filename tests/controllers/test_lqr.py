import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from lanebench import controllers
from lanebench.controllers.lqr import error_model, riccati
from lanebench.plants import ConfigError


@pytest.mark.parametrize("v_d, w_d", [(0.8, 1.04), (1.04, 0.615), (0.5, -0.3)])
def test_gain_matches_scipy_care(v_d, w_d):
    Q, R = np.diag([1.0, 2.0, 0.5]), np.diag([1.0, 3.0])
    A, B = error_model(v_d, w_d)
    P = solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(riccati(v_d, w_d, Q, R)[0], np.linalg.solve(R, B.T @ P), rtol=1e-8, atol=1e-10)


def test_error_model_is_the_jacobian_of_the_nonlinear_error_dynamics():
    v_d, w_d = 0.9, 0.7

    def rhs(e, u):
        return np.array([w_d * e[1] + u[0] * np.cos(e[2]) - v_d, -w_d * e[0] + u[0] * np.sin(e[2]), u[1] - w_d])

    A, B = error_model(v_d, w_d)
    h, u0 = 1e-6, np.array([v_d, w_d])
    A_num = np.column_stack([(rhs(h * ei, u0) - rhs(-h * ei, u0)) / (2 * h) for ei in np.eye(3)])
    B_num = np.column_stack([(rhs(np.zeros(3), u0 + h * ei) - rhs(np.zeros(3), u0 - h * ei)) / (2 * h)
                             for ei in np.eye(2)])
    np.testing.assert_allclose(A, A_num, atol=1e-8)
    np.testing.assert_allclose(B, B_num, atol=1e-8)


def test_not_stabilisable_at_zero_speed_says_so():
    with pytest.raises(ConfigError, match="stabilisable"):
        riccati(0.0, 0.0, np.eye(3), np.eye(2))


@pytest.mark.parametrize("params, field", [
    (dict(Q=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), "Q"),
    (dict(R=[[1, 0], [0, 0]]), "R"),
    (dict(Q=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "Q"),
    (dict(R=[[1, 0, 0]]), "R"),
    (dict(schedule="sometimes"), "schedule"),
])
def test_bad_weights_are_rejected_by_name(params, field):
    with pytest.raises(ConfigError) as info:
        controllers.make("lqr", **params)
    assert info.value.field == field


def test_scheduled_gain_interpolates_between_knots_and_frozen_is_constant():
    from lanebench.plants import Ellipse, Limits, Scenario
    from lanebench.controllers import Problem
    problem = Problem.from_scenario(Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0),
                                             limits=Limits.symmetric(6.04, 6.04)))
    lqr = controllers.make("lqr", knots=64)
    lqr.reset(problem, seed=0)
    ref = problem.reference
    t = 0.3 * ref.period / 64 + 5 * ref.period / 64  # between knots 5 and 6
    v_d, w_d = ref.feedforward(t)
    exact = riccati(v_d, w_d, np.eye(3), np.eye(2))[0].ravel()
    np.testing.assert_allclose(lqr.gain(t), exact, atol=5e-3)
    frozen = controllers.make("lqr", schedule="frozen")
    frozen.reset(problem, seed=0)
    assert frozen.gain(0.1) == pytest.approx(frozen.gain(3.7))


def test_gain_schedules_are_cached_on_everything_that_defines_them():
    from lanebench.controllers.lqr import riccati_schedule
    from lanebench.plants import Ellipse
    I3, I2 = np.eye(3), np.eye(2)
    a = riccati_schedule(Ellipse(), I3, I2, 16)
    assert riccati_schedule(Ellipse(), I3.tolist(), I2, 16) is a  # equal inputs: the same schedule, no solve
    for other in (riccati_schedule(Ellipse(r1=1.4), I3, I2, 16), riccati_schedule(Ellipse(), 2 * I3, I2, 16),
                  riccati_schedule(Ellipse(), I3, I2, 16, frozen=True), riccati_schedule(Ellipse(), I3, I2, 8)):
        assert other is not a
    K2, _ = riccati_schedule(Ellipse(), 2 * I3, I2, 16)
    assert K2.rows != a[0].rows  # a different Q gives different gains, not a stale cached schedule


def test_the_gain_schedule_of_an_open_track_holds_its_end_gains_outside_the_track():
    from lanebench.controllers.lqr import riccati_schedule
    from lanebench.plants import Waypoints

    ref = Waypoints(points=[(0.0, 0.0), (1.0, 0.3), (2.0, 0.2), (3.0, -0.4), (4.0, 0.0)], closed=False, speed=0.5)
    gain, _ = riccati_schedule(ref, np.eye(3), np.eye(2), 16)
    for t in (ref.period + 5.0, -1.0):  # straight continuations: u_ss = (0.5, 0), not the other end's
        K, _ = riccati(*ref.feedforward(t), np.eye(3), np.eye(2))
        np.testing.assert_allclose(gain(t), K.ravel(), rtol=1e-6, atol=1e-9)
