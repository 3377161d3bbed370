import math
from dataclasses import dataclass

import numpy as np
import pytest

from lanebench.compare import simulate
from lanebench.controllers import Controller
from lanebench.plants import Circle, Limits, Scenario


class Constant(Controller):
    """Holds a constant input; optionally fails or returns NaN at a given update."""

    name = "constant"

    @dataclass(frozen=True)
    class Config:
        v: float = 1.0
        w: float = 0.5
        fail_at: int = -1
        nan_at: int = -1

    def reset(self, problem, *, seed):
        super().reset(problem, seed=seed)
        self.calls = 0
        self.seen = []

    def update(self, t, x):
        self.calls += 1
        self.seen.append(x)
        if self.calls - 1 == self.config.fail_at:
            raise RuntimeError("boom")
        if self.calls - 1 == self.config.nan_at:
            return (math.nan, 0.0)
        return (self.config.v, self.config.w)


def scenario(**kw):
    args = dict(reference=Circle(radius=1.0, omega=1.0), lane_half_width=0.3, x0=(1.0, 0.0, math.pi / 2),
                limits=Limits.symmetric(3.0, 3.0), horizon=2.0, dt=1e-3)
    args.update(kw)
    return Scenario(**args)


def test_constant_input_gives_the_closed_form_arc():
    v, w = 1.2, 0.7
    tr = simulate(Constant(v=v, w=w), scenario(), seed=0)
    t = tr.t
    th0 = math.pi / 2
    x = 1.0 + v / w * (np.sin(th0 + w * t) - math.sin(th0))
    y = 0.0 - v / w * (np.cos(th0 + w * t) - math.cos(th0))
    assert tr.status == "ok" and tr.steps == 2000
    np.testing.assert_allclose(tr.x[:, 0], x, atol=1e-10)
    np.testing.assert_allclose(tr.x[:, 1], y, atol=1e-10)
    np.testing.assert_allclose(tr.x[:, 2], th0 + w * t, atol=1e-12)
    assert tr.updated.sum() == 2000  # default trigger: every step


def test_held_input_is_clipped_before_the_plant_and_the_disturbance_adds_after():
    tr = simulate(Constant(v=5.0, w=-4.0), scenario(disturbance=(0.1, 0.0)), seed=0)
    assert np.all(tr.u_cmd == [5.0, -4.0])
    assert np.all(tr.u == [3.0, -3.0])
    speed = np.hypot(*np.diff(tr.x[:, :2], axis=0).T) / 1e-3
    np.testing.assert_allclose(speed, 3.1, rtol=1e-6)


def test_periodic_trigger_samples_at_k0_and_every_period():
    tr = simulate(Constant(trigger={"kind": "periodic", "rate_hz": 10}), scenario(), seed=0)
    assert np.flatnonzero(tr.updated).tolist() == list(range(0, 2000, 100))
    assert len(tr.update_time) == 20 and tr.due_calls == 1999


def test_a_raising_controller_is_an_error_status_with_its_traceback():
    tr = simulate(Constant(fail_at=5), scenario(), seed=0)
    assert tr.status == "error" and "RuntimeError: boom" in tr.message
    assert tr.steps == 5 and len(tr.x) == 6


def test_a_non_finite_input_ends_the_run_as_diverged_at_that_step():
    tr = simulate(Constant(nan_at=7), scenario(), seed=0)
    assert tr.status == "diverged" and "step 7" in tr.message
    assert tr.steps == 7 and np.isfinite(tr.x).all()


def test_measurement_noise_reaches_the_controller_not_the_metrics_and_is_seeded():
    s = scenario(noise_std=(0.01, 0.02, 0.0))
    a, b = Constant(), Constant()
    ta, tb = simulate(a, s, seed=4), simulate(b, s, seed=4)
    np.testing.assert_array_equal(ta.x, tb.x)
    assert a.seen == b.seen
    seen = np.array(a.seen)
    err = seen - ta.x[:-1]
    assert err[:, 0].std() == pytest.approx(0.01, rel=0.1) and err[:, 1].std() == pytest.approx(0.02, rel=0.1)
    assert np.all(err[:, 2] == 0)
    noiseless = simulate(Constant(), scenario(), seed=4)
    np.testing.assert_allclose(ta.x, noiseless.x)  # constant input: noise cannot change the true path


class Recorder(Controller):
    """Logs every hook call the engine makes, with its arguments; periodic every 3 steps."""

    name = "recorder"

    @dataclass(frozen=True)
    class Config:
        v: float = 4.0  # above the box's 3.0: the clipped value must reach advance()
        w: float = 0.5

    def default_trigger(self):
        return {"kind": "periodic", "rate_hz": 1.0 / (3 * 0.01)}

    def reset(self, problem, *, seed):
        super().reset(problem, seed=seed)
        self.calls = [("reset", seed)]

    def due(self, t, x, u_held):
        self.calls.append(("due", t, x, tuple(u_held)))
        return super().due(t, x, u_held)

    def update(self, t, x):
        self.calls.append(("update", t, x))
        return (self.config.v, self.config.w)

    def advance(self, t, x, u_applied, dt):
        self.calls.append(("advance", t, x, tuple(u_applied), dt))


def test_engine_hook_calls_match_a_hand_built_loop_and_the_conformance_kit():
    from lanebench.compare import testing

    sc = scenario(horizon=0.1, dt=0.01)
    engine = Recorder()
    simulate(engine, sc, seed=5)
    # the rules written out by hand: update at k = 0, due() from k = 1, advance with the pre-step state
    expected, x, held = [("reset", 5)], sc.x0, None
    for k in range(sc.steps):
        t = k * sc.dt
        if k:
            expected.append(("due", t, x, held))
        if k % 3 == 0:
            expected.append(("update", t, x))
            held = (4.0, 0.5)
        expected.append(("advance", t, x, (3.0, 0.5), sc.dt))
        x = sc.model.step(*x, 3.0, 0.5, sc.dt)
    assert engine.calls == expected

    kit = Recorder()
    testing.check_controller(Recorder)  # the kit's loop accepts it
    testing._closed_loop(kit, seed=3)
    direct = Recorder()
    simulate(direct, testing.kit_scenario(), seed=3)
    assert kit.calls == direct.calls and len(kit.calls) > 500


@pytest.mark.parametrize("u", [np.array([1.0, 0.5, 0.0]), (1.0, 0.5, 0.0), [1.0], "ab", ("1", "2"), (1j, 0.0),
                               (True, 0.0), np.array(["1", "2"]), np.array([1 + 0j, 0]), None, 1.0,
                               np.array([[1.0, 0.5]])])
def test_anything_but_two_real_numbers_is_an_error_status_naming_the_controller(u):
    class Bad(Constant):
        def update(self, t, x):
            return u

    tr = simulate(Bad(), scenario(horizon=0.01), seed=0)
    assert tr.status == "error" and tr.steps == 0 and tr.message.startswith(f"controller {Bad.name}: update() returned ")
    assert repr(u) in tr.message and "expected two real numbers (v, w)" in tr.message


@pytest.mark.parametrize("u", [(1, 0), [1.0, 0.5], np.array([1, 0]), (np.float32(1.0), np.int64(0))])
def test_two_real_numbers_of_any_numeric_type_are_accepted(u):
    class Fine(Constant):
        def update(self, t, x):
            return u

    tr = simulate(Fine(), scenario(horizon=0.01), seed=0)
    assert tr.status == "ok" and tr.steps == 10 and np.allclose(tr.u_cmd, np.array(u, dtype=float))


def test_overridden_sample_and_a_triggers_own_sampled_are_called_at_every_update():
    """The engine calls the innermost hook that does the same work (simulate._entry_points); an overridden
    sample() or a trigger that keeps state in sampled() must still be called, once per update."""
    from lanebench.controllers.triggers import EveryStep

    class Counting(EveryStep):
        def reset(self, problem):
            self.samples = 0

        def sampled(self, t, x):
            self.samples += 1

    class Wrapped(Constant):
        def reset(self, problem, *, seed):
            super().reset(problem, seed=seed)
            self.wrapped = 0

        def sample(self, t, x):
            self.wrapped += 1
            return super().sample(t, x)

    sc = scenario(horizon=0.05)
    plain = Constant(trigger=Counting())
    simulate(plain, sc)
    assert plain.calls == plain.trigger.samples == sc.steps
    wrapped = Wrapped(trigger=Counting())
    simulate(wrapped, sc)
    assert wrapped.wrapped == wrapped.calls == wrapped.trigger.samples == sc.steps
