import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lanebench.plants import ConfigError, Limits, Unicycle


def test_step_matches_solve_ivp_at_tight_tolerance():
    x0, u, dt = (0.3, -0.2, 0.7), (1.3, -2.1), 1e-2
    state = x0
    for _ in range(100):
        state = Unicycle.step(*state, *u, dt)
    ref = solve_ivp(lambda t, x: Unicycle.dynamics(t, x, u), (0, 1.0), x0, rtol=1e-12, atol=1e-12).y[:, -1]
    np.testing.assert_allclose(state, ref, atol=1e-9)


def test_f_g_form_and_g_orthonormal():
    x = np.array([1.0, 2.0, 0.4])
    g = Unicycle.g(x)
    np.testing.assert_allclose(g.T @ g, np.eye(2))
    u = np.array([0.5, -0.3])
    np.testing.assert_allclose(Unicycle.f(x) + g @ u, Unicycle.dynamics(0.0, x, u))


def test_limits_clip_and_validation():
    lim = Limits.symmetric(2.0, 1.0)
    assert lim.clip(3.0, -5.0) == (2.0, -1.0)
    assert lim.clip(0.5, 0.2) == (0.5, 0.2)
    with pytest.raises(ConfigError, match="v_min"):
        Limits(1.0, 0.5, -1.0, 1.0)
    with pytest.raises(ConfigError, match="w_max"):
        Limits(-1.0, 1.0, -1.0, math.nan)
