"""Speed of LaneEnv on the paper's scenario: wall time of one 20 s episode driven by lqr's frozen law from the
observation, at frame_skip 1 and 50, against simulate() of the same law as a policy row (same trigger).

    python bench/bench_gym.py [--repeat N]

Prints one line per setting: episode wall [s] (best of N), per agent step [us], and the ratio to simulate.
"""

import argparse
import os
import time

import numpy as np

from lanebench import controllers
from lanebench.compare import simulate
from lanebench.gym import LaneEnv

K = np.array([[1.1, -0.2, -0.3], [-0.3, 0.8, 1.55]])  # lqr's gain at the ellipse's mean (v_d, w_d), rounded


def law(obs):
    return obs[5:7] - K @ obs[:3]


def episode(env) -> int:
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        obs, _, terminated, truncated, _ = env.step(law(obs))
        steps += 1
        if terminated or truncated:
            return steps


def best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}")
    for frame_skip in (1, 50):
        env = LaneEnv("paper", frame_skip=frame_skip, terminate_on_exit=False)
        wall, steps = best(lambda: episode(env), args.repeat)
        rate = 1 / (frame_skip * env.scenario.dt)
        trigger = {"kind": "every_step"} if frame_skip == 1 else {"kind": "periodic", "rate_hz": rate}
        row = lambda: simulate(controllers.make("policy", policy=law, trigger=trigger), env.scenario)  # noqa: E731
        ref, _ = best(row, args.repeat)
        print(f"frame_skip {frame_skip:>2}: episode {wall:.2f} s ({steps} agent steps, {1e6 * wall / steps:.0f} us "
              f"each); simulate of the same policy row {ref:.2f} s; ratio {wall / ref:.2f}")


if __name__ == "__main__":
    main()
