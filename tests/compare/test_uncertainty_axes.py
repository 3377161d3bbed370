"""The disturbance profile and the plant-only model mismatch against plant inputs computed by hand."""

import numpy as np
import pytest

from lanebench.compare.simulate import simulate
from lanebench.compare.suite import load_suite
from lanebench.controllers.base import Controller
from lanebench.plants import ConfigError, Ellipse, Limits, Scenario, Unicycle
from suite_text import suite_toml


class Scripted(Controller):
    """u_k = (0.5 + 0.1 k, 0.3 - 0.2 k) at step k; v leaves the box |v| <= 1 from k = 6."""

    name = "scripted"

    def update(self, t, x):
        k = round(t / self.problem.dt)
        return np.array([0.5 + 0.1 * k, 0.3 - 0.2 * k])


def scenario(**kw):
    return Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.3, 0.0, 1.5708), limits=Limits.symmetric(1.0, 6.0),
                    horizon=0.01, dt=0.001, **kw)


def test_profile_gains_and_delay_reach_the_plant_as_computed_by_hand():
    knots = ((0.1, -0.2), (-0.3, 0.4), (0.05, 0.0))
    s = scenario(disturbance=knots, actuator_gain=(0.8, 1.25), input_delay=2)
    trace = simulate(Scripted(), s)
    # N = 10 steps, K = 3 knots: knot floor(3 k / 10) = 0 for k = 0..3, 1 for k = 4..6, 2 for k = 7..9
    knot_of_step = [0, 0, 0, 0, 1, 1, 1, 2, 2, 2]
    boxed = [(min(0.5 + 0.1 * k, 1.0), 0.3 - 0.2 * k) for k in range(10)]
    x = (1.3, 0.0, 1.5708)
    states = [x]
    for k in range(10):
        v, w = boxed[k - 2] if k >= 2 else (0.0, 0.0)  # nothing has reached the plant before step 2
        dv, dw = knots[knot_of_step[k]]
        x = Unicycle.step(*x, 0.8 * v + dv, 1.25 * w + dw, 0.001)
        states.append(x)
    np.testing.assert_array_equal(trace.x, np.array(states))
    np.testing.assert_allclose(trace.u, np.array(boxed), rtol=0, atol=1e-15)  # the record keeps the commanded box input
    np.testing.assert_array_equal(s.disturbance_steps(), np.array(knots)[knot_of_step])


def test_nominal_plant_is_bitwise_what_it_was():
    plain = simulate(Scripted(), scenario(disturbance=(0.1, -0.2)))
    x = (1.3, 0.0, 1.5708)
    states = [x]
    for k in range(10):
        x = Unicycle.step(*x, min(0.5 + 0.1 * k, 1.0) + 0.1, 0.3 - 0.2 * k - 0.2, 0.001)
        states.append(x)
    np.testing.assert_array_equal(plain.x, np.array(states))
    spec = scenario().to_spec()
    assert "actuator_gain" not in spec and "input_delay" not in spec  # old specs (and run ids) unchanged


@pytest.mark.parametrize("kw, field", [
    (dict(actuator_gain=(0.0, 1.0)), "actuator_gain"), (dict(actuator_gain=(1.0, float("nan"))), "actuator_gain"),
    (dict(input_delay=-1), "input_delay"), (dict(input_delay=10), "input_delay"), (dict(input_delay=1.5), "input_delay"),
    (dict(disturbance=[[0.0, 0.0]] * 11), "disturbance"), (dict(disturbance=[[0.0, 0.0], [0.1]]), "disturbance[1]"),
])
def test_bad_mismatch_is_named(kw, field):
    with pytest.raises(ConfigError) as err:
        scenario(**kw)
    assert err.value.field == field


def test_one_knot_is_the_constant_and_specs_round_trip():
    assert scenario(disturbance=[[0.1, 0.2]]).disturbance == (0.1, 0.2)
    s = scenario(disturbance=[[0.1, 0.2], [0.3, 0.4]], actuator_gain=[0.9, 1.1], input_delay=3)
    spec = s.to_spec()
    assert spec["disturbance"] == [[0.1, 0.2], [0.3, 0.4]] and spec["input_delay"] == 3
    assert Scenario.from_spec(spec) == s


def test_sweep_axes_build_the_profile_and_the_mismatch(tmp_path):
    path = tmp_path / "axes.toml"
    path.write_text(suite_toml("axes", """
[[scenarios]]
id = "e"
reference = { kind = "ellipse" }
disturbance = [0.1, 0.2]
sweep = { mode = "random", draws = 3, knots = 4, disturbance_v = [-0.5, 0.5], k_w = [0.5, 1.5], input_delay = [0, 7] }
""", seed=3))
    suite = load_suite(str(path))
    for case in suite.cases[0]:
        draw = dict(case.draw)
        assert len(draw["disturbance_v"]) == 4 and all(-0.5 <= v <= 0.5 for v in draw["disturbance_v"])
        assert case.spec["disturbance"] == [[v, 0.2] for v in draw["disturbance_v"]]  # w from the row
        assert case.spec["actuator_gain"] == [1.0, draw["k_w"]] and 0.5 <= draw["k_w"] <= 1.5
        assert case.spec.get("input_delay", 0) == draw["input_delay"] and draw["input_delay"] in range(8)
    runs = suite.runs()
    assert len({r.run_id for r in runs}) == len(runs)


def test_grid_sweeps_reject_knots(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(suite_toml("grid", """
[[scenarios]]
id = "e"
reference = { kind = "ellipse" }
sweep = { knots = 3, disturbance_v = [-0.5, 0.5] }
"""))
    with pytest.raises(ValueError, match="knots' = 3"):
        load_suite(str(path))
