"""Kanayama et al. (1990) kinematic tracking law as a lanebench plugin.

With the error in the robot frame e = R(theta)' (p_d - p), e_th = theta_d - theta:
  v = v_d cos e_th + k_x e_x,   w = w_d + v_d (k_y e_y + k_th sin e_th).
"""

import math
from dataclasses import dataclass

from lanebench.controllers import Controller
from lanebench.plants.errors import check_number
from lanebench.plants.frames import to_frame, wrap


class Kanayama(Controller):  # no name attribute: the registry names it after its entry point
    @dataclass(frozen=True)
    class Config:
        """k_x [1/s], k_y [1/m^2], k_th [1/m]: positive gains."""

        k_x: float = 2.0
        k_y: float = 8.0
        k_th: float = 4.0

        def __post_init__(self):
            for field in ("k_x", "k_y", "k_th"):
                check_number(field, getattr(self, field), "positive")

    def update(self, t, x):
        xd, yd, thd = self.problem.reference.state(t)
        v_d, w_d = self.problem.reference.feedforward(t)
        c, s = math.cos(x[2]), math.sin(x[2])
        ex, ey = to_frame(xd - x[0], yd - x[1], c, s)
        eth = wrap(thd - x[2])
        k = self.config
        return (v_d * math.cos(eth) + k.k_x * ex, w_d + v_d * (k.k_y * ey + k.k_th * math.sin(eth)))
