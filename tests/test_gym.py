"""The Gymnasium environment: check_env, the engine's trace reproduced bit for bit by an episode driven by
a controller's law, the return against the metrics' J_quad, termination, truncation and seeding.

Skipped only where gymnasium is not installed (the ``gym`` extra); under CI (the CI variable set, as
.ci/run's environment has it) a missing gymnasium is a failure, never a skip."""

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI"):
    import gymnasium  # the extra is part of CI's install: fail loudly, never skip there
else:
    gymnasium = pytest.importorskip("gymnasium", reason='the gym extra is not installed: pip install -e ".[gym]"')

from gymnasium.utils.env_checker import check_env  # noqa: E402

from lanebench import controllers  # noqa: E402
from lanebench.compare import metrics, simulate  # noqa: E402
from lanebench.compare.metrics import TIMING  # noqa: E402
from lanebench.controllers.policy import OBSERVATION, feedforward  # noqa: E402
from lanebench.gym import ENV_ID, LaneEnv  # noqa: E402
from lanebench.plants import ConfigError  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "controllers"))
from lqr_law import lqr_law, scenario  # noqa: E402


def episode(env, policy, seed, **reset):
    """Run one episode; return the rewards, the last (terminated, truncated) and the observations."""
    obs, info = env.reset(seed=seed, **reset)
    rewards, observations = [], [obs]
    while True:
        obs, reward, terminated, truncated, info = env.step(np.asarray(policy(obs)))
        rewards.append(reward)
        observations.append(obs)
        if terminated or truncated:
            return rewards, (terminated, truncated), observations, info


def non_timing(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in TIMING}


def same_metrics(a: dict, b: dict) -> bool:
    return all(a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) for k in a)


@pytest.mark.parametrize("frame_skip,trigger,latency", [
    (1, {"kind": "every_step"}, "none"),
    (50, {"kind": "periodic", "rate_hz": 20}, "none"),
    (50, {"kind": "periodic", "rate_hz": 20}, {"fixed_ms": 5}),
    (7, {"kind": "periodic", "rate_hz": 1000 / 7}, {"fixed_ms": 7}),
])
def test_an_episode_driven_by_the_lqr_law_reproduces_simulate_bit_for_bit(frame_skip, trigger, latency):
    """Noise, a disturbance profile, actuator gains and input delay on; the same seed. States, inputs, updates
    and every non-timing metric identical; the return is -J_quad to rounding (summation order)."""
    sc = scenario(latency=latency)
    env = LaneEnv(sc, frame_skip=frame_skip, terminate_on_exit=False)
    rewards, (terminated, truncated), _, info = episode(env, lqr_law(), seed=11)
    assert (terminated, truncated) == (False, True) and info["t"] == pytest.approx(sc.horizon)
    assert len(rewards) == math.ceil(sc.steps / frame_skip)
    mine = env.trace()
    ref = simulate(controllers.make("lqr", trigger=trigger), sc, seed=11)
    assert ref.status == "ok"
    for field in ("t", "x", "x_ref", "u", "u_cmd", "updated", "applied"):
        assert np.array_equal(getattr(mine, field), getattr(ref, field)), field
    m_env, m_ref = non_timing(metrics(mine, sc)), non_timing(metrics(ref, sc))
    assert same_metrics(m_env, m_ref), (m_env, m_ref)
    assert sum(rewards) == pytest.approx(-m_ref["J_quad"], rel=1e-12)


def test_leaving_the_lane_terminates_at_the_metrics_first_violation():
    """The feedforward alone from the paper's start leaves the lane; the episode ends at that state, whose
    time is the engine's first_violation for the same inputs, and the step pays the exit penalty."""
    sc = scenario(noise_std=(0, 0, 0), disturbance=(0, 0), actuator_gain=(1, 1), input_delay=0)
    env = LaneEnv(sc, frame_skip=10, exit_penalty=100.0)
    rewards, (terminated, truncated), _, info = episode(env, feedforward, seed=0)
    ref = metrics(simulate(controllers.make("policy", policy=feedforward), sc), sc)
    assert ref["violated"] and (terminated, truncated) == (True, False)
    assert info["t"] == ref["first_violation"] and info["lane_margin"] < 0
    trace = env.trace()
    assert trace.steps == round(ref["first_violation"] / sc.dt)
    m = metrics(trace, sc)
    assert m["time_outside"] == 0 and m["first_violation"] == ref["first_violation"]
    assert sum(rewards) == pytest.approx(-m["J_quad"] - 100.0, rel=1e-12)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2))


def test_without_termination_the_penalty_counts_the_metrics_time_outside():
    sc = scenario(noise_std=(0, 0, 0), disturbance=(0, 0), actuator_gain=(1, 1), input_delay=0)
    env = LaneEnv(sc, frame_skip=10, terminate_on_exit=False, outside_penalty=3.0)
    rewards, done, _, _ = episode(env, feedforward, seed=0)
    m = metrics(env.trace(), sc)
    assert done == (False, True) and m["time_outside"] > 0.1
    assert sum(rewards) == pytest.approx(-m["J_quad"] - 3.0 * m["time_outside"], rel=1e-12)
    paper = LaneEnv(sc, frame_skip=10, terminate_on_exit=False, cost="J_paper")
    assert sum(episode(paper, feedforward, seed=0)[0]) == -math.inf == -m["J_paper"]


def test_seeding_gives_simulates_noise_and_reproducible_unseeded_episodes():
    sc = scenario(input_delay=0)
    env = LaneEnv(sc, frame_skip=25, terminate_on_exit=False)
    law = lqr_law()
    first = episode(env, law, seed=5)[2]
    again = episode(env, law, seed=5)[2]
    other = episode(env, law, seed=6)[2]
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not np.array_equal(first[0], other[0])  # the noise on the first measurement differs
    env.reset(seed=5)
    unseeded = [episode(env, law, seed=None)[3]["seed"] for _ in range(2)]
    env.reset(seed=5)
    assert [episode(env, law, seed=None)[3]["seed"] for _ in range(2)] == unseeded
    # an unseeded episode is simulate's run with the seed it reports
    rewards, _, _, info = episode(env, law, seed=None)
    ref = simulate(controllers.make("lqr", trigger={"kind": "periodic", "rate_hz": 40}), sc, seed=info["seed"])
    assert np.array_equal(env.trace().x, ref.x)


def test_observation_space_holds_the_observations_and_actions_can_be_normalized():
    env = LaneEnv(scenario(), frame_skip=50, normalize_actions=True, terminate_on_exit=False)
    assert env.observation_space.shape == (len(OBSERVATION),) and env.action_space.low.tolist() == [-1, -1]
    _, _, observations, _ = episode(env, lambda obs: np.array([0.2, -0.1]), seed=0)
    assert all(obs in env.observation_space for obs in observations)
    u = env.trace().u_cmd[0]  # 0.2 and -0.1 of the way from the centre of [-6.04, 6.04] to its edges
    assert u == pytest.approx([0.2 * 6.04, -0.1 * 6.04], abs=1e-12)


@pytest.mark.parametrize("normalize", [False, True])
def test_check_env_passes(normalize):
    env = gymnasium.make(ENV_ID, scenario=scenario().to_spec(), frame_skip=50, normalize_actions=normalize)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    advice = ("infinity", "symmetric and normalized")  # unbounded observation entries; the physical box
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in advice)]
    assert unexpected == []
    assert normalize == all("symmetric and normalized" not in str(w.message) for w in caught)


def test_the_registered_default_is_the_papers_scenario():
    env = gymnasium.make(ENV_ID)
    obs, info = env.reset(seed=0)
    assert env.unwrapped.scenario.x0 == (1.1, 0.2, 0.0) and env.unwrapped.scenario.horizon == 20.0
    assert obs[3] == pytest.approx(0.1664, abs=1e-4)  # the paper's start: 0.166 m from the ellipse


@pytest.mark.parametrize("kwargs,field", [
    ({"frame_skip": 0}, "frame_skip"),
    ({"cost": "J_nope"}, "cost"),
    ({"exit_penalty": -1.0}, "exit_penalty"),
    ({"scenario": "paper", "scenario_id": "nope"}, "scenario_id"),
    ({"render_mode": "human"}, "render_mode"),
    ({"scenario": scenario(latency={"fixed_ms": 5}).to_spec(), "frame_skip": 2}, "latency"),
    ({"scenario": scenario(latency="measured").to_spec()}, "latency"),
])
def test_bad_arguments_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        LaneEnv(**kwargs)
    assert info.value.field == field


def test_rgb_array_render_draws_the_path_so_far():
    env = LaneEnv(scenario(), frame_skip=50, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert LaneEnv(scenario(), frame_skip=50).render() is None
    env.step(obs[5:7])
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3 and image.std() > 0


def test_reset_x0_option_is_validated_like_a_scenario():
    env = LaneEnv(scenario(), frame_skip=50)
    obs, info = env.reset(seed=0, options={"x0": (1.3, 0.0, math.pi / 2)})
    assert info["state"].tolist() == [1.3, 0.0, math.pi / 2]
    with pytest.raises(ConfigError, match="outside the lane"):
        env.reset(options={"x0": (3.0, 0.0, 0.0)})
    with pytest.raises(ConfigError, match="did you mean 'x0'"):
        env.reset(options={"x_0": (1.3, 0.0, 0.0)})


def test_importing_lanebench_never_imports_gymnasium():
    code = ("import sys, lanebench, lanebench.compare, lanebench.controllers; "
            "lanebench.controllers.get('policy'); print('gymnasium' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False"]


def test_readme_usage_example_runs_and_prints_what_the_readme_says(tmp_path):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Gymnasium environment and policies", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    printed = section.split("and prints\n`", 1)[1].split("`", 1)[0]
    assert len(code.strip().splitlines()) <= 20
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == printed
