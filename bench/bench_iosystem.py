"""Cost of a python-control controller through the iosystem adapter against the built-in LQR.

Run: python bench/bench_iosystem.py [--repeat 5] [--horizon 20]
One run of each row on the paper's ellipse at dt = 1 ms (the loop's time, the controller built once),
best of --repeat (the minimum is the least disturbed by other load; the load average is printed):
the built-in lqr (scheduled gains), the same law as a NonlinearIOSystem whose output reads the gain
schedule at t, the frozen gain as a static StateSpace, and the frozen LQR on a first-order filtered error
(a 3-state StateSpace integrated by RK4 at every step).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import control
import numpy as np

from lanebench import controllers
from lanebench.compare import simulate
from lanebench.controllers.iosystem import from_iosystem
from lanebench.controllers.lqr import riccati_schedule
from lanebench.plants import Ellipse, Limits, Scenario


def rows(reference) -> dict:
    """Controller factories by row name."""
    scheduled, _ = riccati_schedule(reference, np.eye(3), np.eye(2), 128)
    frozen, _ = riccati_schedule(reference, np.eye(3), np.eye(2), 128, frozen=True)
    K = np.reshape(frozen(0.0), (2, 3))
    law = control.nlsys(None, lambda t, x, u, p: -np.reshape(scheduled(t), (2, 3)) @ u, inputs=3, outputs=2)
    tau = 0.05
    return {"lqr (built-in)": lambda: controllers.make("lqr"),
            "NonlinearIOSystem, scheduled gain": lambda: from_iosystem(law),
            "StateSpace, static frozen gain": lambda: from_iosystem(control.ss([], [], [], -K)),
            "StateSpace, 3-state lag + frozen gain": lambda: from_iosystem(
                control.ss(-np.eye(3) / tau, np.eye(3) / tau, -K, np.zeros((2, 3))))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--horizon", type=float, default=20.0)
    args = parser.parse_args()
    scenario = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0),
                        limits=Limits.symmetric(6.04, 6.04), horizon=args.horizon, dt=1e-3)
    best = {}
    for name, make in rows(scenario.reference).items():
        times = []
        for _ in range(args.repeat):
            ctrl = make()
            t0 = time.perf_counter()
            simulate(ctrl, scenario)
            times.append(time.perf_counter() - t0)
        best[name] = min(times)
    base = best["lqr (built-in)"]
    print(f"{platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
          f"{args.horizon:g} s at dt = 1 ms, best of {args.repeat}")
    for name, seconds in best.items():
        print(f"  {name:40s} {seconds:6.3f} s  {seconds / base:5.2f}x")


if __name__ == "__main__":
    main()
