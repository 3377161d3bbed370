"""Fit a tiny policy on LQR rollouts in the Gymnasium environment and benchmark it against the built-ins.

    python examples/policy_benchmark.py [--out DIR] [--jobs N] [--episodes N] [--horizon S]

Needs the ``gym`` extra (``pip install -e ".[gym]"``). Nothing heavy is trained:
1. Rollouts: the built-in ``lqr`` drives ``LaneEnv`` (20 Hz, frame_skip = 50) on one period of the paper's
   ellipse from random starts in the lane; each agent step records (observation, lqr's input).
2. Fit: least squares of u - u_ss on the tracking error and its products with the feedforward,
   u = u_ss + W phi(obs), phi = (e, v_d e, w_d e) (9 features, W is 2 x 9): a gain schedule in (v_d, w_d)
   instead of lqr's schedule in the reference phase.
3. Benchmark: a suite (written next to the results) with the fitted policy as ``kind = "policy"`` rows
   (``policy = "policy_benchmark:linear_policy"``, W inline as ``policy_params``, so the run ids hash the
   weights), at every step and at 20 Hz, the open-loop ``feedforward`` policy, lqr and lqr_20hz, on the
   paper's scenario and on random starts with measurement noise; prints the comparison table.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

FEATURES = 9


def features(obs) -> np.ndarray:
    """phi(obs) = (e, v_d e, w_d e) with e = (e_along, e_cross, e_heading) and (v_d, w_d) = obs[5:7]."""
    e = np.asarray(obs[:3], dtype=float)
    return np.concatenate([e, obs[5] * e, obs[6] * e])


def linear_policy(W):
    """The fitted policy: u = u_ss + W phi(obs) (W: 2 x 9 nested lists, from policy_params)."""
    W = np.array(W, dtype=float)
    if W.shape != (2, FEATURES):
        raise ValueError(f"W must be 2 x {FEATURES}, got shape {W.shape}")

    def policy(obs):
        return np.array([obs[5], obs[6]]) + W @ features(obs)
    return policy


def rollouts(episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(observations, lqr inputs) from ``episodes`` runs of lqr in the env, one reference period each."""
    from lanebench import controllers
    from lanebench.controllers.base import Problem
    from lanebench.gym import LaneEnv, suite_scenario

    sc = dataclasses.replace(suite_scenario("paper"), horizon=8.0)  # about one period (2 pi / 0.8 s) of the ellipse
    env = LaneEnv(sc, frame_skip=50, terminate_on_exit=False)
    rng = np.random.default_rng(seed)
    X, U = [], []
    x_d, y_d, th_d = sc.reference.state(0.0)
    for episode in range(episodes):
        lateral, heading = rng.uniform(-0.7, 0.7) * sc.lane_half_width, rng.uniform(-0.3, 0.3)
        x0 = (x_d - lateral * np.sin(th_d), y_d + lateral * np.cos(th_d), th_d + heading)
        teacher = controllers.make("lqr")
        teacher.reset(Problem.from_scenario(sc), seed=episode)
        obs, info = env.reset(seed=episode, options={"x0": x0})
        while True:
            u = teacher.sample(info["t"], tuple(info["state"]))  # noise-free: the measured state is the true one
            X.append(obs)
            U.append(u)
            obs, _, terminated, truncated, info = env.step(np.array(u))
            if terminated or truncated:
                break
    return np.array(X), np.array(U)


def fit(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """W (2 x 9) of the least-squares fit of u - u_ss = W phi(obs); prints the fit's residual."""
    Phi = np.array([features(obs) for obs in X])
    target = U - X[:, 5:7]
    W, *_ = np.linalg.lstsq(Phi, target, rcond=None)
    rms = np.sqrt(np.mean((Phi @ W - target) ** 2, axis=0))
    print(f"fit: {len(X)} samples, RMS residual of u - u_ss: v {rms[0]:.3g} m/s, w {rms[1]:.3g} rad/s")
    return W.T


SUITE = """\
name = "policy_benchmark"
seeds = 1

[scenario_defaults]
horizon = {horizon}
dt = 0.001
limits = {{ v_max = 6.04, w_max = 6.04 }}
reference = {{ kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }}
lane_half_width = 0.2

[[scenarios]]
id = "paper"
x0 = [1.1, 0.2, 0.0]

[[scenarios]]
id = "random_starts"
noise_std = [0.002, 0.002, 0.002]
sweep = {{ mode = "random", draws = 6, offset = [-0.6, 0.6], heading = [-0.3, 0.3] }}

[[controllers]]
id = "lqr"
kind = "lqr"

[[controllers]]
id = "lqr_20hz"
kind = "lqr"
trigger = {{ kind = "periodic", rate_hz = 20 }}

[[controllers]]
id = "fitted"
kind = "policy"
policy = "policy_benchmark:linear_policy"
policy_params = {{ W = {W} }}

[[controllers]]
id = "fitted_20hz"
kind = "policy"
policy = "policy_benchmark:linear_policy"
policy_params = {{ W = {W} }}
trigger = {{ kind = "periodic", rate_hz = 20 }}

[[controllers]]
id = "feedforward"
kind = "policy"
policy = "lanebench.controllers.policy:feedforward"
"""

METRICS = ["violated", "time_outside", "min_margin", "rms_pos", "J_quad", "updates", "compute_p50_ms"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("lanebench-results/policy_benchmark"))
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--episodes", type=int, default=20, help="lqr rollouts to fit on (default 20)")
    parser.add_argument("--horizon", type=float, default=20.0, help="benchmark run length [s] (default 20)")
    args = parser.parse_args(argv)

    from lanebench.compare import load_suite, run_suite
    from lanebench.compare.tables import comparison, load_summary, render

    W = fit(*rollouts(args.episodes, seed=0))
    print("W =", np.array2string(W, precision=3, suppress_small=True).replace("\n", "\n    "))
    args.out.mkdir(parents=True, exist_ok=True)
    suite_file = args.out / "policy_benchmark.toml"
    suite_file.write_text(SUITE.format(W=[[float(w) for w in row] for row in W], horizon=args.horizon))
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # "policy_benchmark:linear_policy" for any cwd
    run_suite(load_suite(str(suite_file)), args.out, jobs=args.jobs)
    print(render(comparison(load_summary(args.out), METRICS)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
