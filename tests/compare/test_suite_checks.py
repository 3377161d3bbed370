"""Controller.check: a controller/scenario pair that cannot work is refused when the suite loads."""

import pytest

from lanebench.compare import simulate
from lanebench.compare.suite import SuiteError, load_suite
from lanebench.controllers import make
from lanebench.plants import Ellipse, Limits, Scenario
from suite_text import suite_toml

SCENARIO = """
[[scenarios]]
id = "ell"
reference = { kind = "ellipse" }
x0 = [1.1, 0.2, 0.0]
"""
SWEEP = """
[[scenarios]]
id = "narrow"
reference = { kind = "ellipse" }
sweep = { lane_half_width = [0.2, 0.05, 0.04] }
"""


def load(tmp_path, scenarios, row):
    path = tmp_path / "s.toml"
    path.write_text(suite_toml("checks", scenarios) + f'[[controllers]]\nid = "x"\n{row}\n')
    return path, lambda: load_suite(str(path))


@pytest.mark.parametrize("row, field, value", [
    ('kind = "cbf_qp"\nlookahead = 0.2', "lookahead", "0.2"),  # l must be below r_hw = 0.2
    ('kind = "nmpc"\nlane = "soft"\nlane_margin = 0.25', "lane_margin", "0.25"),
    ('kind = "cbf_qp"\nnominal = "nmpc"\nnominal_params = { lane = "hard", lane_margin = 0.2 }',
     "nominal_params.lane_margin", "0.2"),  # the filter delegates to its nominal
])
def test_an_impossible_pair_is_refused_with_file_row_field_value_and_scenario(tmp_path, row, field, value):
    path, go = load(tmp_path, SCENARIO, row)
    with pytest.raises(SuiteError) as err:
        go()
    msg = str(err.value)
    assert msg.startswith(f"{path}: field 'controllers[2] (id \"x\").{field}' = {value}:"), msg
    assert "r_hw = 0.2 m" in msg and 'scenario "ell"' in msg and "\n" not in msg


def test_each_sweep_draw_is_checked_and_the_failing_one_named(tmp_path):
    _, go = load(tmp_path, SWEEP, 'kind = "cbf_qp"\nlookahead = 0.045')
    with pytest.raises(SuiteError, match=r"lookahead' = 0.045: must be below .* r_hw = 0.04 m "
                                         r"\(scenario \"narrow\", sweep draw 2 \{'lane_half_width': 0.04\}\)"):
        go()
    _, go = load(tmp_path, SWEEP, 'kind = "cbf_qp"\nlookahead = 0.035')
    assert len(go().runs()) == 3 * 3  # two LQR rows and the filter, three draws
    _, go = load(tmp_path, SWEEP, 'kind = "nmpc"\nlane = "off"\nlane_margin = 0.1')
    assert len(go().runs()) == 9  # without a lane constraint the margin is unused


def test_reset_checks_too_and_the_engine_records_the_refusal_as_an_error():
    scenario = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), horizon=0.1,
                        limits=Limits.symmetric(6.04, 6.04))
    trace = simulate(make("cbf_qp", lookahead=0.3), scenario)
    assert trace.status == "error" and "lookahead" in trace.message and "r_hw = 0.2 m" in trace.message
    assert simulate(make("cbf_qp", lookahead=0.15), scenario).status == "ok"
