"""Engine speed: the closed loop against a hand-written scalar RK4 loop, in the same process, CPU time.

    python bench/bench_engine.py [--rounds 9]

Every row is 20,000 steps (20 s at dt = 1 ms) of the paper's ellipse scenario. The reference is a
textbook scalar-Python RK4 loop of the unicycle (four stage evaluations per step) with a constant input
that stores every state; its same-scheme twin evaluates the two angles the plant's own RK4 step needs
(theta is linear under a held w), the cheapest scalar loop there is. The engine rows: ``simulate`` with
a trivial constant controller sampled once or at every step, and a whole run as a sweep pays it
(``Scenario.from_spec`` + ``simulate`` at every step + ``metrics``); then ``lqr`` at 1 kHz. The rows
run interleaved, one of each per round, and each figure is the median over rounds of its CPU time
(``time.process_time``) and of its ratio to the reference in the same round, so load that comes and
goes hits every row alike. The load average is printed with the table: quote it with the figures.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from dataclasses import dataclass

from lanebench import controllers
from lanebench.compare import metrics, simulate
from lanebench.controllers import Controller
from lanebench.controllers.lqr import _riccati_schedule
from lanebench.plants import Scenario

STEPS, DT = 20_000, 1e-3
SPEC = {"reference": {"kind": "ellipse"}, "lane_half_width": 0.2, "x0": [1.1, 0.2, 0.0], "horizon": STEPS * DT,
        "dt": DT, "limits": {"v_max": 6.04, "w_max": 6.04}}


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


def hand_two_angles(x, y, th, v, w):
    """The same RK4 step as ``Unicycle.step``, written inline: three angles, six trig calls per step."""
    states = [(x, y, th)]
    k = DT * v / 6.0
    for _ in range(STEPS):
        th2, th4 = th + 0.5 * DT * w, th + DT * w
        x += k * (math.cos(th) + 4.0 * math.cos(th2) + math.cos(th4))
        y += k * (math.sin(th) + 4.0 * math.sin(th2) + math.sin(th4))
        th = th4
        states.append((x, y, th))
    return states


class Constant(Controller):
    name = "constant"

    @dataclass(frozen=True)
    class Config:
        pass

    def update(self, t, x):
        return (1.0, 0.8)


def cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def whole_run():
    scenario = Scenario.from_spec(SPEC)
    return metrics(simulate(Constant(), scenario), scenario)


def lqr_cold():  # the gain schedule solved in the run, as the first run of a process does
    _riccati_schedule.cache_clear()
    simulate(controllers.make("lqr"), Scenario.from_spec(SPEC))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=9, help="interleaved rounds (default 9)")
    rounds = parser.parse_args().rounds
    scenario = Scenario.from_spec(SPEC)
    rows = {
        "hand-written textbook RK4 loop, states stored (reference)": lambda: hand_rk4(1.1, 0.2, 0.0, 1.0, 0.8),
        "hand-written loop, the plant's two-angle RK4 step inline": lambda: hand_two_angles(1.1, 0.2, 0.0, 1.0, 0.8),
        "simulate, constant controller, one update": lambda: simulate(
            Constant(trigger={"kind": "periodic", "rate_hz": 1e-3}), scenario),
        "simulate, constant controller, update every step": lambda: simulate(Constant(), scenario),
        "a whole run: from_spec + simulate (every step) + metrics": whole_run,
        "simulate, lqr at 1 kHz, gain schedule solved (a process's first run)": lqr_cold,
        "simulate, lqr at 1 kHz, gain schedule cached (later runs)":
            lambda: simulate(controllers.make("lqr"), scenario),
    }
    for fn in rows.values():  # warm-up: imports, caches
        fn()
    load0 = os.getloadavg()
    times = {name: [] for name in rows}
    ratios = {name: [] for name in rows}
    for _ in range(rounds):
        ref = None
        for name, fn in rows.items():
            t = cpu(fn)
            ref = t if ref is None else ref
            times[name].append(t)
            ratios[name].append(t / ref)
    load1 = os.getloadavg()
    print(f"bench_engine: {rounds} interleaved rounds, CPU time; load average {load0[0]:.2f} at the start, "
          f"{load1[0]:.2f} at the end ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    print("| what (20,000 steps, dt = 1 ms) | CPU [ms] | ratio to the textbook loop |")
    print("|---|---|---|")
    for name in rows:
        print(f"| {name} | {statistics.median(times[name]) * 1e3:.1f} | {statistics.median(ratios[name]):.2f} |")


if __name__ == "__main__":
    main()
