"""Engine speed: the closed loop against a hand-written scalar RK4 loop, in the same process.

    python bench/bench_engine.py

Prints the median of several repeats of (a) a plain scalar-Python RK4 loop of the unicycle
with a constant input, (b) ``compare.simulate`` with a trivial constant controller, both
20,000 steps, and their ratio; then one 20 s ``lqr`` run at 1 kHz and the paper suite
through the CLI (wall time, fresh output folder).
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

from lanebench import controllers
from lanebench.compare import simulate
from lanebench.controllers import Controller
from lanebench.plants import Ellipse, Limits, Scenario

STEPS, DT = 20_000, 1e-3


def hand_rk4(x, y, th, v, w):
    """Textbook RK4 of x' = v cos th, y' = v sin th, th' = w: four stage evaluations per step."""
    def f(th_):
        return v * math.cos(th_), v * math.sin(th_), w
    states = [(x, y, th)]
    for _ in range(STEPS):
        k1 = f(th)
        k2 = f(th + 0.5 * DT * k1[2])
        k3 = f(th + 0.5 * DT * k2[2])
        k4 = f(th + DT * k3[2])
        x += DT / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y += DT / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        th += DT / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        states.append((x, y, th))
    return states


class Constant(Controller):
    name = "constant"

    @dataclass(frozen=True)
    class Config:
        pass

    def update(self, t, x):
        return (1.0, 0.8)


def best_of(fn, repeats=7):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    scenario = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), horizon=20.0, dt=DT,
                        limits=Limits.symmetric(6.04, 6.04))
    hand = best_of(lambda: hand_rk4(1.1, 0.2, 0.0, 1.0, 0.8))
    engine_every = best_of(lambda: simulate(Constant(), scenario))
    engine_once = best_of(lambda: simulate(Constant(trigger={"kind": "periodic", "rate_hz": 1e-3}), scenario))
    from lanebench.controllers.lqr import _riccati_schedule

    def lqr_cold():  # the gain schedule solved in the run, as the first run of a process does
        _riccati_schedule.cache_clear()
        simulate(controllers.make("lqr"), scenario)
    lqr_first = best_of(lqr_cold, repeats=5)
    lqr = best_of(lambda: simulate(controllers.make("lqr"), scenario), repeats=5)  # the schedule cached
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "lanebench", "run", "paper", "--out", tmp], check=True,
                       capture_output=True)
        suite = time.perf_counter() - t0
    print("| what (20,000 steps, dt = 1 ms) | wall [ms] | ratio to hand RK4 |")
    print("|---|---|---|")
    print(f"| hand-written scalar RK4 loop | {hand * 1e3:.1f} | 1.00 |")
    print(f"| simulate, constant controller, one update | {engine_once * 1e3:.1f} | {engine_once / hand:.2f} |")
    print(f"| simulate, constant controller, update every step | {engine_every * 1e3:.1f} | {engine_every / hand:.2f} |")
    print(f"| simulate, lqr at 1 kHz, gain schedule solved (a process's first run) | {lqr_first * 1e3:.1f} | "
          f"{lqr_first / hand:.2f} |")
    print(f"| simulate, lqr at 1 kHz, gain schedule cached (later runs) | {lqr * 1e3:.1f} | {lqr / hand:.2f} |")
    print(f"| `lanebench run paper` (CLI, fresh folder) | {suite * 1e3:.0f} | |")


if __name__ == "__main__":
    main()
