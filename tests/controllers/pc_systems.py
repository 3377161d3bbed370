"""python-control controllers for the iosystem adapter's tests, named in suite rows as "pc_systems:NAME"."""

import control
import numpy as np

from lanebench.controllers.lqr import riccati_schedule
from lanebench.plants import make_reference
from lanebench.plants.frames import frame_error

ELLIPSE = {"kind": "ellipse"}


def lqr_gains(reference=ELLIPSE, frozen=False):
    """The built-in LQR's gain schedule K(t) (flattened 2x3) for Q = I3, R = I2 and 128 knots."""
    K, _ = riccati_schedule(make_reference(**reference), np.eye(3), np.eye(2), 128, frozen=frozen)
    return K


def frozen_lqr(reference=ELLIPSE):
    """y = -K e with the frozen gain: a static StateSpace (D matrix only)."""
    return control.ss([], [], [], -np.reshape(lqr_gains(reference, frozen=True)(0.0), (2, 3)))


def scheduled_lqr(reference=ELLIPSE):
    """y = -K(t) e with the phase-scheduled gain: a static NonlinearIOSystem whose output reads t."""
    K = lqr_gains(reference)
    return control.nlsys(None, lambda t, x, u, params: -np.reshape(K(t), (2, 3)) @ u, inputs=3, outputs=2,
                         name="scheduled_lqr")


def state_lqr(reference=ELLIPSE):
    """u = u_ss - K(t) e computed from the raw state, reference and feedforward (inputs = "state")."""
    K = lqr_gains(reference)

    def out(t, x, u, params):
        e = np.array(frame_error(u[0:3], u[3:6]))
        return u[6:8] - np.reshape(K(t), (2, 3)) @ e

    return control.nlsys(None, out, inputs=8, outputs=2, name="state_lqr")


def lagged_lqr(tau, reference=ELLIPSE):
    """y = -K x_c with x_c' = (e - x_c) / tau: the frozen LQR on a first-order filtered error (3 states)."""
    K = np.reshape(lqr_gains(reference, frozen=True)(0.0), (2, 3))
    return control.ss(-np.eye(3) / tau, np.eye(3) / tau, -K, np.zeros((2, 3)))


def raises():
    raise RuntimeError("no controller today")


TWO_INPUTS = control.ss([], [], [], np.zeros((2, 2)))
