import pytest

from lanebench.plants import ConfigError, Ellipse, Limits, Scenario

BOX = Limits.symmetric(6.04, 6.04)


def make(**kw):
    args = dict(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), limits=BOX)
    args.update(kw)
    return Scenario(**args)


def test_paper_scenario_is_valid_and_has_the_papers_mismatch_bound():
    s = make()
    assert s.steps == 20000
    assert s.mismatch_bound() == pytest.approx([5.0, 5.0], abs=1e-6)


@pytest.mark.parametrize("kw, field", [
    (dict(dt=0.0), "dt"), (dict(dt=-1e-3), "dt"), (dict(horizon=1.0005), "horizon"),
    (dict(x0=(1.0, 0.0)), "x0"), (dict(x0=(1.0, float("nan"), 0.0)), "x0"),
    (dict(lane_half_width=0.0), "lane_half_width"), (dict(noise_std=(0.1, -0.1, 0.0)), "noise_std"),
    (dict(x0=(1.6, 0.0, 0.0)), "x0"), (dict(disturbance=(float("inf"), 0.0)), "disturbance"),
])
def test_bad_scenarios_name_the_field(kw, field):
    with pytest.raises(ConfigError) as info:
        make(**kw)
    assert info.value.field == field


def test_outside_start_needs_explicit_permission():
    s = make(x0=(1.6, 0.0, 0.0), allow_outside_start=True)
    assert s.lane.offset(s.x0[:2], 0.0) == pytest.approx(-0.3)


def test_spec_round_trip_fills_defaults_and_rebuilds_an_equal_scenario():
    spec = {"reference": {"kind": "circle", "radius": 1.5}, "lane_half_width": 0.25, "x0": [1.5, 0.0, 1.6],
            "limits": {"v_max": 2.0, "w_max": 3.0}, "horizon": 1.0}
    s = Scenario.from_spec(spec)
    full = s.to_spec()
    assert full["limits"] == {"v_min": -2.0, "v_max": 2.0, "w_min": -3.0, "w_max": 3.0}
    assert full["reference"] == {"kind": "circle", "radius": 1.5, "omega": 0.8} and full["dt"] == 1e-3
    assert Scenario.from_spec(full) == s and Scenario.from_spec(full).to_spec() == full
    with pytest.raises(ConfigError) as info:
        Scenario.from_spec({**spec, "limits": {"v_max": 2.0}})
    assert info.value.field == "limits.w_max"
