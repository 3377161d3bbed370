"""A Gymnasium environment of one lanebench scenario (optional extra ``gym``: ``pip install "lanebench[gym]"``).

``LaneEnv(scenario)`` is the closed loop of ``compare.simulate`` with the agent in the controller's
place, under the same rules: the agent sees the measured state (true state plus the scenario's noise,
the same stream ``simulate`` draws for the same seed) through ``controllers.policy.observe``; its
action is clipped to the actuator box, the scenario's model mismatch (actuator gains, input delay),
input disturbance and fixed latency act on it, and the plant takes RK4 steps of dt. Driven by a
controller's actions it reproduces ``simulate``'s trace bit for bit (tests/test_gym.py).

Spaces: observation Box(8,) float64, ``controllers.policy.OBSERVATION`` (tracking error in the
reference frame, signed geometric lane offset and margin, feedforward (v_d, w_d), reference phase);
action Box(2,) float64, (v [m/s], w [rad/s]) within the box, or [-1, 1]^2 with ``normalize_actions``.
One agent step holds the action for ``frame_skip`` plant steps (the last one of the horizon for what
is left), the same as a ``Policy`` row with a periodic trigger at 1 / (frame_skip dt).

Reward of an agent step: minus the integral over its plant steps of the ``cost`` metric's integrand
(``compare.metrics.cost_rates``: J_quad by default, or J_paper), minus ``outside_penalty`` times the
time spent outside the lane [s], minus ``exit_penalty`` on the step that terminates. So the return of
an episode that stays in the lane is -J_quad of the tables' row for that run.
``terminated``: a plant step ended outside the geometric lane (``terminate_on_exit``; the episode ends
at that state, mid-frame); ``truncated``: the horizon is reached.
``reset(seed=s)`` runs the episode that ``simulate(controller, scenario, seed=s)`` runs (the same noise);
``reset()`` without a seed draws the episode's seed from the env's generator (seeded by the last
``reset(seed=...)``); ``info["seed"]`` is the episode's seed. ``options={"x0": (x, y, theta)}``
starts the episode elsewhere (validated as a scenario's x0). ``render_mode="rgb_array"``: the path so far
in the lane as an image.
"""

from __future__ import annotations

import dataclasses
import math
from bisect import bisect_left

import gymnasium
import numpy as np

from lanebench.compare.metrics import cost_rates, tracking_error
from lanebench.compare.simulate import Trace, noise_table, tuple_rows
from lanebench.compare.suite import load_suite
from lanebench.controllers.base import Problem
from lanebench.controllers.policy import OBSERVATION, observe, to_input
from lanebench.plants import Scenario
from lanebench.plants.errors import ConfigError, check_keys, check_number

ENV_ID = "lanebench/LaneFollowing-v0"
COSTS = ("J_quad", "J_paper")


def suite_scenario(name_or_path: str, scenario_id: str | None = None) -> Scenario:
    """A suite's scenario row (its resolved spec before any sweep): ``scenario_id``, or the first row."""
    rows = dict(load_suite(name_or_path).scenarios)
    if scenario_id is None:
        return Scenario.from_spec(next(iter(rows.values())))
    if scenario_id not in rows:
        raise ConfigError("scenario_id", scenario_id, f"is not a scenario of {name_or_path}: {', '.join(rows)}")
    return Scenario.from_spec(rows[scenario_id])


class LaneEnv(gymnasium.Env):
    """One scenario as a Gymnasium environment (module docstring: spaces, reward, termination, seeding).

    scenario: a Scenario, a scenario spec (``Scenario.from_spec``), or a shipped suite's name or a suite
        file (its row ``scenario_id``, default the first); default the paper's (``paper``).
    frame_skip: plant steps per agent step (positive integer).
    cost: ``J_quad`` or ``J_paper`` (inf outside the lane or where |u_mm| reaches ubar: for evaluation).
    outside_penalty: reward per second spent outside the lane [1/s] (matters without terminate_on_exit).
    exit_penalty: subtracted once when the episode terminates (leaving must never pay).
    terminate_on_exit: end the episode at the first state outside the lane.
    normalize_actions: actions in [-1, 1]^2, mapped affinely onto the actuator box.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, scenario: Scenario | dict | str | None = None, *, scenario_id: str | None = None,
                 frame_skip: int = 1, cost: str = "J_quad", outside_penalty: float = 0.0,
                 exit_penalty: float = 100.0, terminate_on_exit: bool = True, normalize_actions: bool = False,
                 render_mode: str | None = None):
        if isinstance(scenario, Scenario):
            self.scenario = scenario
        elif isinstance(scenario, dict):
            self.scenario = Scenario.from_spec(scenario)
        else:
            self.scenario = suite_scenario("paper" if scenario is None else scenario, scenario_id)
        sc = self.scenario
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, int) or frame_skip < 1:
            raise ConfigError("frame_skip", frame_skip, "must be a positive whole number of plant steps")
        if cost not in COSTS:
            raise ConfigError("cost", cost, f"must be one of {', '.join(COSTS)}")
        check_number("outside_penalty", outside_penalty, "non-negative")
        check_number("exit_penalty", exit_penalty, "non-negative")
        for name, flag in (("terminate_on_exit", terminate_on_exit), ("normalize_actions", normalize_actions)):
            if not isinstance(flag, bool):
                raise ConfigError(name, flag, "must be true or false")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError("render_mode", render_mode, 'must be None or "rgb_array"')
        latency = sc.latency_steps
        if latency is None:
            raise ConfigError("latency", sc.latency, 'has no compute time to measure here: use "none" or fixed_ms')
        if latency > frame_skip:
            raise ConfigError("latency", sc.latency, f"is {latency} steps, above frame_skip = {frame_skip}: an "
                              "action would still be in flight when the next one comes")
        self.frame_skip, self.cost, self.latency = frame_skip, cost, latency
        self.outside_penalty, self.exit_penalty = float(outside_penalty), float(exit_penalty)
        self.terminate_on_exit, self.normalize_actions = terminate_on_exit, normalize_actions
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / (frame_skip * sc.dt)}  # agent steps per second
        self.problem = Problem.from_scenario(sc)
        self._disturbance = sc.disturbance_steps().tolist()

        inf, r_hw, period = np.inf, sc.lane_half_width, sc.reference.period
        low = {"e_heading": -math.pi, "phase": 0.0}
        high = {"e_heading": math.pi, "lane_margin": r_hw, "phase": period}
        self.observation_space = gymnasium.spaces.Box(
            np.array([low.get(name, -inf) for name in OBSERVATION]),
            np.array([high.get(name, inf) for name in OBSERVATION]), dtype=np.float64)
        lim = sc.limits
        box = (-np.ones(2), np.ones(2)) if normalize_actions else (lim.lower, lim.upper)
        self.action_space = gymnasium.spaces.Box(*box, dtype=np.float64)
        self._k = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sc = self.scenario
        self.episode_seed = seed if seed is not None else int(self.np_random.integers(2 ** 32))
        options = options or {}
        check_keys(options, ["x0"], "options.", "LaneEnv.reset")
        x0 = dataclasses.replace(sc, x0=options["x0"]).x0 if "x0" in options else sc.x0  # checked like x0 is
        self._noise = noise_table(sc, self.episode_seed)
        self._k = 0
        self._states = [tuple(x0)]
        self._margins = [float(sc.lane.margins(np.array([x0]))[0])]
        self._cmd = []  # the held command of every step (zero before the first arrives)
        self._boxed = []  # the boxed input of every step, for the plant's input delay
        self._requested, self._applied = [], []
        self._held = (0.0, 0.0)
        self._vc, self._wc = self.scenario.limits.clip(*self._held)
        self._pending = None  # (ready step, input) of the action in flight
        self._ended = False
        return self._observation(), self._info(0)

    def step(self, action):
        if self._k is None or self._ended:
            raise RuntimeError("LaneEnv.step() before reset() or after the episode ended: call reset()")
        v, w = to_input(action, self.scenario.limits, self.normalize_actions)
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"non-finite action {action!r}")
        sc = self.scenario
        k0 = self._k
        k1 = min(k0 + self.frame_skip, sc.steps)
        self._requested.append(k0)
        if self.latency:
            self._arrive(k0)  # the previous action, if it lands now, acts first
            self._pending = (k0 + self.latency, (v, w))
        else:
            self._apply(k0, (v, w))
        self._run(k0, k1)
        margins = sc.lane.margins(np.array(self._states[k0 + 1:k1 + 1]))
        outside = np.flatnonzero(margins < 0)
        terminated = self.terminate_on_exit and len(outside) > 0
        if terminated:
            k1 = k0 + 1 + int(outside[0])
            del self._states[k1 + 1:], self._cmd[k1:]
            margins = margins[:k1 - k0]
        self._margins.extend(margins.tolist())
        self._k = k1
        truncated = k1 == sc.steps and not terminated
        self._ended = terminated or truncated
        return self._observation(), self._reward(k0, k1, terminated), terminated, truncated, self._info(k1 - k0)

    def _apply(self, k: int, u: tuple[float, float]) -> None:
        self._held = u
        self._applied.append(k)
        self._vc, self._wc = self.scenario.limits.clip(*u)

    def _arrive(self, k: int) -> None:
        if self._pending is not None and k >= self._pending[0]:
            self._apply(k, self._pending[1])
            self._pending = None

    def _run(self, k0: int, k1: int) -> None:
        """Plant steps k0 .. k1 - 1 under the held input (``compare.simulate``'s rules, line for line)."""
        sc = self.scenario
        gv, gw = sc.actuator_gain
        delay, step = sc.input_delay, sc.model.step
        x, y, th = self._states[-1]
        for k in range(k0, k1):
            if self._pending is not None:
                self._arrive(k)
            self._cmd.append(self._held)
            dv, dw = self._disturbance[k]
            if delay:
                self._boxed.append((self._vc, self._wc))
                pv, pw = self._boxed[k - delay] if k >= delay else (0.0, 0.0)
            else:
                pv, pw = self._vc, self._wc
            x, y, th = step(x, y, th, gv * pv + dv, gw * pw + dw, sc.dt)
            self._states.append((x, y, th))

    def _reward(self, k0: int, k1: int, terminated: bool) -> float:
        """Minus the cost of plant steps k0 .. k1 - 1 (state at each step's start, boxed held input)."""
        sc = self.scenario
        t = np.arange(k0, k1) * sc.dt
        lim = sc.limits
        u = np.clip(tuple_rows(self._cmd[k0:k1], 2), lim.lower, lim.upper)
        h = np.array(self._margins[k0:k1])
        rates = cost_rates(sc, t, tracking_error(tuple_rows(self._states[k0:k1], 3), sc.reference.states(t)), u, h)
        rate = rates[COSTS.index(self.cost)]
        cost = rate.sum() * sc.dt + self.outside_penalty * (h < 0).sum() * sc.dt
        return float(-cost - (self.exit_penalty if terminated else 0.0))

    def _observation(self) -> np.ndarray:
        k = self._k
        x = self._states[k]
        if self._noise is not None:
            n = self._noise[k]
            x = (x[0] + n[0], x[1] + n[1], x[2] + n[2])
        return observe(self.problem, k * self.scenario.dt, x)

    def _info(self, steps: int) -> dict:
        """t [s], the episode's seed, the true state, its geometric lane margin [m] and the plant steps taken."""
        k = self._k
        return {"t": k * self.scenario.dt, "seed": self.episode_seed, "state": np.array(self._states[k]),
                "lane_margin": self._margins[k], "plant_steps": steps}

    def render(self):
        """With render_mode ``rgb_array``: the path so far in the lane (``lanebench plot``'s Fig. 2) as an
        (H, W, 3) uint8 image; about 0.25 s a frame (matplotlib, imported here only); None without a mode."""
        if self.render_mode is None:
            return None
        from lanebench.compare import plots

        trace = self.trace()
        record = {"scenario": self.scenario.to_spec(), "scenario_id": "LaneEnv", "controller_id": "agent",
                  "seed": self.episode_seed}
        with plots.Look().context():
            fig = plots.trajectory_figure(record, {"t": trace.t, "x": trace.x})
            fig.canvas.draw()
            image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plots.plt.close(fig)
        return image

    def trace(self) -> Trace:
        """The episode so far as an engine Trace (``compare.metrics`` gives its table row; no timings)."""
        sc, k = self.scenario, self._k
        t = np.arange(k + 1) * sc.dt
        u_cmd = tuple_rows(self._cmd[:k], 2)
        updated, applied = np.zeros(k, dtype=bool), np.zeros(k, dtype=bool)
        updated[self._requested[:bisect_left(self._requested, k)]] = True  # steps in increasing order
        applied[self._applied[:bisect_left(self._applied, k)]] = True
        return Trace(t=t, x=tuple_rows(self._states[:k + 1], 3), x_ref=sc.reference.states(t),
                     u=np.clip(u_cmd, sc.limits.lower, sc.limits.upper), u_cmd=u_cmd, updated=updated,
                     update_time=np.zeros(0), due_time=0.0, due_calls=0, applied=applied)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="lanebench.gym:LaneEnv")
