"""Test helpers: the lqr controller's law as a policy of the observation alone, and a scenario with every
source of randomness and mismatch on (noise, a disturbance profile, actuator gains, an input delay)."""

import numpy as np

from lanebench.controllers.lqr import riccati_schedule
from lanebench.plants import Ellipse, Limits, Scenario


def lqr_law(r1=1.3, r2=1.0, omega=0.8, knots=128):
    """u = u_ss - K(phase) e on the ellipse (r1, r2, omega): lqr's default law (Q = I3, R = I2, scheduled)."""
    gain, _ = riccati_schedule(Ellipse(r1=r1, r2=r2, omega=omega), np.eye(3), np.eye(2), knots)

    def policy(obs):
        e1, e2, e3 = obs[0], obs[1], obs[2]
        k = gain(obs[7])  # obs[7] = t mod period: the schedule reads the same phase as lqr's gain(t)
        return obs[5] - (k[0] * e1 + k[1] * e2 + k[2] * e3), obs[6] - (k[3] * e1 + k[4] * e2 + k[5] * e3)
    return policy


def scenario(**kw) -> Scenario:
    """1 s on the paper's ellipse and start, with noise, a 3-knot disturbance, gains (0.9, 1.1), 3 steps of delay."""
    spec = dict(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), limits=Limits.symmetric(6.04, 6.04),
                horizon=1.0, noise_std=(0.003, 0.003, 0.002), disturbance=((0.1, -0.2), (0.0, 0.3), (-0.1, 0.0)),
                actuator_gain=(0.9, 1.1), input_delay=3)
    return Scenario(**{**spec, **kw})
