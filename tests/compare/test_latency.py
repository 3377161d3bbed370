"""Computation latency (scenario key ``latency``): requests act L steps late, hand-computed sequences."""

import math
import time

import numpy as np
import pytest

from lanebench.compare import metrics, simulate
from lanebench.controllers import Controller, NoConfig
from lanebench.plants import Circle, ConfigError, Limits, Scenario


class StepIndex(Controller):
    """Requests v = 1 + k at step k (so every request is recognisable), w = 0; optionally sleeps."""

    Config = NoConfig
    pause_s = 0.0

    def update(self, t, x):
        if self.pause_s:
            time.sleep(self.pause_s)
        return (1.0 + round(t / self.problem.dt), 0.0)


def scenario(latency, steps=12):
    return Scenario(reference=Circle(radius=1.0, omega=1.0), lane_half_width=0.3, x0=(1.0, 0.0, math.pi / 2),
                    limits=Limits.symmetric(20.0, 3.0), horizon=steps * 1e-3, dt=1e-3, latency=latency)


def periodic_every(n):
    return StepIndex(trigger={"kind": "periodic", "rate_hz": 1000 / n})


def test_fixed_latency_shorter_than_the_period_delays_every_input():
    tr = simulate(periodic_every(3), scenario({"fixed_ms": 2}), seed=0)
    assert tr.status == "ok"
    assert np.flatnonzero(tr.updated).tolist() == [0, 3, 6, 9]  # requests
    assert np.flatnonzero(tr.applied).tolist() == [2, 5, 8, 11]  # each acts 2 steps later
    assert tr.u_cmd[:, 0].tolist() == [0, 0, 1, 1, 1, 4, 4, 4, 7, 7, 7, 10]  # zero before the first input
    assert tr.deadline_misses == 0


def test_latency_longer_than_the_period_counts_deadline_misses():
    # period 3 steps, latency 5: the trigger fires at steps 3 and 8 while a request is in flight (one miss
    # each); the controller is sampled again as soon as the input is ready (steps 5 and 10)
    tr = simulate(periodic_every(3), scenario({"fixed_ms": 5}), seed=0)
    assert np.flatnonzero(tr.updated).tolist() == [0, 5, 10]
    assert np.flatnonzero(tr.applied).tolist() == [5, 10]  # the request at 10 would act at 15 > N
    assert tr.u_cmd[:, 0].tolist() == [0] * 5 + [1] * 5 + [6] * 2
    assert tr.deadline_misses == 2
    assert metrics(tr, scenario({"fixed_ms": 5}))["deadline_misses"] == 2


def test_the_plant_receives_the_delayed_input():
    lat = simulate(periodic_every(3), scenario({"fixed_ms": 2}), seed=0)
    x, y, th = scenario("none").x0
    step = scenario("none").model.step
    for k in range(12):
        x, y, th = step(x, y, th, float(lat.u[k, 0]), float(lat.u[k, 1]), 1e-3)
        assert (x, y, th) == tuple(lat.x[k + 1])


def test_no_latency_and_zero_latency_are_the_engine_without_latency():
    a = simulate(periodic_every(3), scenario("none"), seed=0)
    b = simulate(periodic_every(3), scenario({"fixed_ms": 0}), seed=0)
    assert scenario({"fixed_ms": 0}).latency == "none"
    assert np.array_equal(a.u_cmd, b.u_cmd) and np.array_equal(a.x, b.x)
    assert np.array_equal(a.applied, a.updated) and a.deadline_misses == 0


def test_measured_latency_rounds_each_update_s_compute_time_up_to_steps():
    ctrl = periodic_every(10)
    ctrl.pause_s = 0.0025
    tr = simulate(ctrl, scenario("measured", steps=30), seed=0)
    requests, applied = np.flatnonzero(tr.updated), np.flatnonzero(tr.applied)
    lags = [math.ceil(dt / 1e-3) for dt in tr.update_time[:len(applied)]]
    assert min(lags) >= 3
    assert (applied - requests[:len(applied)]).tolist() == lags


@pytest.mark.parametrize("bad", [{"fixed_ms": -1}, {"fixed_ms": math.nan}, {"fixed": 5}, "sometimes", 5])
def test_bad_latency_names_the_field(bad):
    with pytest.raises(ConfigError, match="latency"):
        scenario(bad)


def test_latency_enters_the_spec_only_when_set():
    assert "latency" not in scenario("none").to_spec()
    spec = scenario({"fixed_ms": 5}).to_spec()
    assert spec["latency"] == {"fixed_ms": 5.0}
    assert Scenario.from_spec(spec) == scenario({"fixed_ms": 5})


def test_before_the_first_input_acts_the_plant_gets_the_boxed_zero_the_trace_records():
    """A box that excludes 0 (v >= 0.5): while the first request is in flight the plant moves at v_min,
    as the trace's boxed input says (straight ahead from x0 at 0.5 m/s, closed form)."""
    base = scenario({"fixed_ms": 4})
    boxed = Scenario(reference=base.reference, lane_half_width=0.3, x0=base.x0, limits=Limits(0.5, 20.0, -3.0, 3.0),
                     horizon=base.horizon, dt=base.dt, latency={"fixed_ms": 4})
    tr = simulate(periodic_every(3), boxed, seed=0)
    assert tr.u[:4].tolist() == [[0.5, 0.0]] * 4
    np.testing.assert_allclose(tr.x[4], [1.0, 0.5 * 4e-3, math.pi / 2], rtol=0, atol=1e-15)
