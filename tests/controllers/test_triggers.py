import math

import pytest

from lanebench.controllers import Periodic, Problem, StateError, make_trigger
from lanebench.plants import Circle, ConfigError, Limits, Scenario


@pytest.fixture
def problem():
    return Problem.from_scenario(Scenario(reference=Circle(radius=1.0, omega=1.0), lane_half_width=0.2,
                                          x0=(1.0, 0.0, math.pi / 2), limits=Limits.symmetric(3, 3)))


def fired_steps(trigger, problem, states, steps):
    trigger.reset(problem)
    trigger.sampled(0.0, states(0))
    fired = []
    for k in range(1, steps):
        t = k * problem.dt
        if trigger.due(t, states(k), (0.0, 0.0)):
            trigger.sampled(t, states(k))
            fired.append(k)
    return fired


def test_periodic_fires_every_whole_number_of_steps(problem):
    assert fired_steps(Periodic(20), problem, lambda k: (0, 0, 0), 201) == [50, 100, 150, 200]
    assert fired_steps(Periodic(1000), problem, lambda k: (0, 0, 0), 4) == [1, 2, 3]


def test_state_error_fires_where_the_hand_computed_threshold_is_crossed(problem):
    # The robot sits on the reference (e = 0), drifting along x by 1 mm per step: the rule
    # ||x - x_k|| >= sigma ||e|| + eps with e = 0 fires every ceil(eps / 1 mm) steps.
    ref = problem.reference

    def states(k):
        xd, yd, thd = ref.state(k * problem.dt)
        return (xd, yd, thd)
    trig = StateError(sigma=0.5, eps=0.01)
    fired = fired_steps(trig, problem, states, 60)
    # along the unit circle at 1 rad/s, 1 ms moves 1 mm of arc and 1 mrad of heading:
    # the gap after n steps is sqrt((2 sin(n/2000))^2 + (n/1000)^2) ~ n sqrt(2) mm -> 8 steps
    assert fired[:3] == [8, 16, 24]


def test_make_trigger_rejects_bad_specs():
    with pytest.raises(KeyError, match="did you mean 'periodic'"):
        make_trigger({"kind": "periodc"})
    with pytest.raises(ConfigError, match="rate_hz"):
        make_trigger({"kind": "periodic", "rate_hz": 0})
    with pytest.raises(ConfigError, match="trigger"):
        make_trigger({"kind": "periodic", "hz": 5})


def test_safety_event_spec_round_trips_and_rejects_a_bad_margin():
    spec = {"kind": "safety_event", "margin": 0.03, "sigma": 0.2, "eps": 0.01}
    assert make_trigger(spec).spec() == spec
    assert make_trigger({"kind": "safety_event"}).spec() == {"kind": "safety_event", "margin": 0.05, "sigma": 0.1,
                                                             "eps": 0.02}
    for bad in (0.0, -1.0, math.nan, True):
        with pytest.raises(ConfigError, match="margin"):
            make_trigger({"kind": "safety_event", "margin": bad})


def test_default_trigger_hook_sets_refuses_and_resolves():
    from lanebench.controllers import Controller

    class Own(Controller):
        name = "own"

        def default_trigger(self):
            return None  # decides its own updates

        def update(self, t, x):
            return (0.0, 0.0)

    class Slow(Own):
        name = "slow"

        def default_trigger(self):
            return {"kind": "periodic", "rate_hz": 4.0}

    assert "trigger" not in Own().resolved()
    with pytest.raises(ConfigError, match="decides its own updates") as info:
        Own(trigger={"kind": "every_step"})
    assert info.value.field == "trigger"
    assert Slow().resolved()["trigger"] == {"kind": "periodic", "rate_hz": 4.0}
    assert Slow(trigger={"kind": "every_step"}).trigger.spec() == {"kind": "every_step"}
