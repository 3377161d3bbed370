"""The policy controller: its observation against closed forms, and a policy wrapping the LQR law
reproducing the lqr rows (same inputs and states bit for bit, same metrics through a suite)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from lanebench import controllers
from lanebench.compare import load_suite, run_suite, simulate
from lanebench.compare.metrics import TIMING
from lanebench.controllers.policy import OBSERVATION, observe, to_input
from lanebench.plants import Circle, ConfigError, Limits, Scenario

from lqr_law import lqr_law, scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "compare"))
from suite_text import suite_toml  # noqa: E402

POLICY_ROWS = """
[[controllers]]
id = "policy"
kind = "policy"
policy = "lqr_law:lqr_law"
policy_params = {}
[[controllers]]
id = "policy_20hz"
kind = "policy"
policy = "lqr_law:lqr_law"
policy_params = { knots = 128 }
trigger = { kind = "periodic", rate_hz = 20 }
"""

def test_observation_on_a_circle_against_closed_forms():
    """Robot at radius R + 0.05 at angle phi = omega t + 0.1, heading tangent + 0.2: the geometric offset is
    -0.05 (outside = to the right of a counter-clockwise circle), the errors follow from rotating by theta_d."""
    R, omega, t = 2.0, 0.5, 1.3
    ref = Circle(radius=R, omega=omega)
    sc = Scenario(reference=ref, lane_half_width=0.3, x0=(R, 0.0, math.pi / 2), limits=Limits.symmetric(3, 3))
    problem = controllers.Problem.from_scenario(sc)
    phi = omega * t + 0.1
    x = ((R + 0.05) * math.cos(phi), (R + 0.05) * math.sin(phi), phi + math.pi / 2 + 0.2)
    obs = dict(zip(OBSERVATION, observe(problem, t, x)))
    # in the frame of the reference point at angle omega t: the robot is 0.1 rad ahead on a circle of R + 0.05
    assert obs["e_along"] == pytest.approx((R + 0.05) * math.sin(0.1), abs=1e-12)
    assert obs["e_cross"] == pytest.approx(R - (R + 0.05) * math.cos(0.1), abs=1e-12)
    assert obs["e_heading"] == pytest.approx(0.3, abs=1e-12)
    assert obs["lane_offset"] == pytest.approx(-0.05, abs=1e-9)
    assert obs["lane_margin"] == pytest.approx(0.25, abs=1e-9)
    assert (obs["v_d"], obs["w_d"]) == pytest.approx((R * omega, omega), abs=1e-12)
    assert obs["phase"] == pytest.approx(t % (2 * math.pi / omega), abs=1e-15)


def test_normalized_actions_map_the_cube_onto_the_box():
    box = Limits(-1.0, 3.0, -2.0, 2.0)
    assert to_input((-1, -1), box, True) == (-1.0, -2.0)
    assert to_input((1, 1), box, True) == (3.0, 2.0)
    assert to_input((0.0, 0.5), box, True) == (1.0, 1.0)
    assert to_input(np.array([0.7, -0.2]), box, False) == (0.7, -0.2)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        to_input(np.zeros((1, 2)), box, False)


def test_policy_wrapping_the_lqr_law_gives_lqr_bit_for_bit():
    sc = scenario()
    law = lqr_law()
    for trigger in ({"kind": "every_step"}, {"kind": "periodic", "rate_hz": 20}):
        a = simulate(controllers.make("lqr", trigger=trigger), sc, seed=4)
        b = simulate(controllers.make("policy", policy=law, trigger=trigger), sc, seed=4)
        assert a.status == b.status == "ok"
        for field in ("x", "u", "u_cmd", "updated"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_policy_rows_reproduce_the_lqr_rows_of_a_suite(tmp_path):
    scenarios = '[[scenarios]]\nid = "ellipse"\nreference = { kind = "ellipse" }\nx0 = [1.1, 0.2, 0.0]\n'
    defaults = "lane_half_width = 0.2\nnoise_std = [0.003, 0.003, 0.002]\ndisturbance = [0.1, -0.2]\n"
    (tmp_path / "s.toml").write_text(suite_toml("policy_vs_lqr", scenarios, seeds=2, horizon=1.0, defaults=defaults)
                                     + POLICY_ROWS)  # suite_toml's rows: lqr, lqr_20hz
    records = run_suite(load_suite(str(tmp_path / "s.toml")), tmp_path / "out", jobs=1)
    rows = {(r["controller_id"], r["seed"]): r for r in records}
    assert {r["status"] for r in records} == {"ok"}
    for lqr, policy in (("lqr", "policy"), ("lqr_20hz", "policy_20hz")):
        for seed in (0, 1):
            a, b = rows[lqr, seed]["metrics"], rows[policy, seed]["metrics"]
            same = {k: a[k] for k in a if k not in TIMING}
            assert same == {k: b[k] for k in same}, (lqr, seed)
    assert rows["policy_20hz", 0]["metrics"]["updates"] == 20
    classes = [c["class"] for c in rows["policy", 0]["fingerprint"]["controller"]]
    assert classes == ["lanebench.controllers.policy:Policy", "lqr_law:lqr_law"]


@pytest.mark.parametrize("params,field,reason", [
    ({"policy": "no_colon"}, "policy", "import path"),
    ({"policy": "no_such_module_xyz:f"}, "policy", "cannot be imported"),
    ({"policy": "lanebench.controllers.policy:OBSERVATION"}, "policy", "not callable"),
    ({"policy": "lanebench.controllers.policy:feedforward", "policy_params": {"a": 1}}, "policy_params", "raised"),
    ({}, "policy", "required"),
])
def test_bad_policies_are_refused_naming_the_field(params, field, reason):
    with pytest.raises(ConfigError, match=reason) as info:
        controllers.make("policy", **params)
    assert info.value.field == field


def test_a_policy_returning_a_batch_ends_the_run_with_a_clear_error():
    trace = simulate(controllers.make("policy", policy=lambda obs: np.zeros((1, 2))), scenario(horizon=0.01))
    assert trace.status == "error" and "expected two real numbers (v, w), shape (2,)" in trace.message
