"""Sweep expansion: deterministic, paired, seeds from (suite seed, scenario, draw index, replicate)."""

import itertools

import numpy as np
import pytest

from lanebench.compare.suite import SuiteError, load_suite, run_seed
from lanebench.plants import Scenario
from suite_text import suite_toml

DEFAULTS = "lane_half_width = 0.2\nnoise_std = [0.01, 0.02, 0.03]\ndisturbance = [0.1, 0.2]\n"

RANDOM = """
[[scenarios]]
id = "rand"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = DRAWS, offset = [-0.8, 0.8], heading = [-0.3, 0.3], noise_scale = [0, 1], disturbance_scale = [-1, 1] }
"""
GRID = """
[[scenarios]]
id = "grid"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { offset = [-0.5, 0.0, 0.5], lane_half_width = [0.15, 0.2], reference = [{ kind = "ellipse" }, { kind = "figure_eight" }] }
"""


def write(tmp_path, scenarios, seed=3, seeds=2, name="s.toml"):
    path = tmp_path / name
    path.write_text(suite_toml("sw", scenarios, seed=seed, seeds=seeds, defaults=DEFAULTS))
    return load_suite(str(path))


def by_case(runs):
    out = {}
    for r in runs:
        out.setdefault(r.controller_id, []).append((r.scenario_id, r.case, r.replicate, r.seed, r.scenario))
    return out


def test_expansion_is_deterministic_and_paired(tmp_path):
    a = write(tmp_path, RANDOM.replace("DRAWS", "5") + GRID, name="a.toml").runs()
    b = write(tmp_path, RANDOM.replace("DRAWS", "5") + GRID, name="b.toml").runs()
    assert [(r.run_id, r.seed) for r in a] == [(r.run_id, r.seed) for r in b]
    cases = by_case(a)
    assert cases["lqr"] == cases["lqr_20hz"]  # paired: same specs and seeds for every controller
    assert len(cases["lqr"]) == 5 * 2 + 3 * 2 * 2 * 2  # draws x seeds + grid product x seeds
    seeds = [c[3] for c in cases["lqr"]]
    assert len(set(seeds)) == len(seeds)  # each (scenario, draw, replicate) has its own seed
    assert len({r.run_id for r in a}) == len(a)
    for r in a:
        assert r.seed == run_seed(3, r.scenario_id, r.case, r.replicate)


def test_draws_do_not_depend_on_count_order_or_other_rows(tmp_path):
    few = [r for r in write(tmp_path, RANDOM.replace("DRAWS", "3"), name="few.toml").runs() if r.controller_id == "lqr"]
    many = [r for r in write(tmp_path, GRID + RANDOM.replace("DRAWS", "6"), name="many.toml").runs()
            if r.controller_id == "lqr" and r.scenario_id == "rand"]
    assert [(r.run_id, r.seed, r.draw) for r in few] == [(r.run_id, r.seed, r.draw) for r in many[:len(few)]]
    other = write(tmp_path, RANDOM.replace("DRAWS", "3"), seed=4, name="other.toml").runs()
    assert {r.seed for r in other}.isdisjoint({r.seed for r in few})
    assert [r.draw for r in other] != [r.draw for r in write(tmp_path, RANDOM.replace("DRAWS", "3"),
                                                             name="again.toml").runs()]


def test_random_draws_lie_in_their_ranges_and_set_the_scenario(tmp_path):
    runs = [r for r in write(tmp_path, RANDOM.replace("DRAWS", "40")).runs() if r.controller_id == "lqr"]
    draws = np.array([[v for _, v in r.draw] for r in runs])
    assert [k for k, _ in runs[0].draw] == ["offset", "heading", "noise_scale", "disturbance_scale"]
    assert (np.abs(draws[:, 0]) <= 0.8).all() and (np.abs(draws[:, 1]) <= 0.3).all()
    assert draws[:, 0].std() > 0.2  # really spread over the range, not one value
    for r in runs[:6]:
        d = dict(r.draw)
        sc = Scenario.from_spec(r.scenario)
        # independent check of the placement: the geometric lane offset of x0 is offset x r_hw
        assert sc.lane.offset(sc.x0[:2], 0.0) == pytest.approx(d["offset"] * 0.2, abs=1e-9)
        assert sc.x0[2] == pytest.approx(sc.reference.state(0.0)[2] + d["heading"], abs=1e-12)
        np.testing.assert_allclose(sc.noise_std, np.array([0.01, 0.02, 0.03]) * d["noise_scale"])
        np.testing.assert_allclose(sc.disturbance, np.array([0.1, 0.2]) * d["disturbance_scale"])


def test_grid_is_the_cartesian_product(tmp_path):
    runs = [r for r in write(tmp_path, GRID, seeds=1).runs() if r.controller_id == "lqr"]
    got = [(r.draw[0][1]["kind"], r.draw[1][1], r.draw[2][1]) for r in runs]
    assert got == list(itertools.product(["ellipse", "figure_eight"], [0.15, 0.2], [-0.5, 0.0, 0.5]))
    assert [r.scenario["lane_half_width"] for r in runs] == [w for _, w, _ in got]
    assert [r.scenario["reference"]["kind"] for r in runs] == [k for k, _, _ in got]


def test_plain_suite_keeps_its_listed_seeds():
    suite = load_suite("paper", seeds=3)
    assert [r.seed for r in suite.runs()] == [0, 1, 2] * len(suite.controllers)
    assert all(r.case == 0 and r.draw == () for r in suite.runs())


@pytest.mark.parametrize("sweep, field", [
    ('{ offset = [-1.0, 0.5] }', "offset"),
    ('{ mode = "random", draws = 3, heading = [0.3, -0.3] }', "heading"),
    ('{ mode = "random", offset = [0, 0.5] }', "draws"),
    ('{ mode = "latin" , offset = [0.1] }', "mode"),
    ('{ ofset = [0.1] }', "ofset"),
    ('{ lane_half_width = [0.9] }', "lane_half_width"),
])
def test_bad_sweeps_name_the_field(tmp_path, sweep, field):
    row = f'[[scenarios]]\nid = "x"\nreference = {{ kind = "ellipse" }}\nsweep = {sweep}\n'
    with pytest.raises(SuiteError, match=field):
        write(tmp_path, row)


def test_robustness_suite_shape():
    suite = load_suite("robustness")
    runs = suite.runs()
    per = {}
    for r in runs:
        per.setdefault(r.controller_id, []).append(r)
    assert all(len(v) >= 200 for v in per.values())
    assert {r.scenario["reference"]["kind"] for r in runs} == {"ellipse", "figure_eight"}
    assert any(max(r.scenario["noise_std"]) > 0 for r in runs) and any(max(map(abs, r.scenario["disturbance"])) > 0
                                                                       for r in runs)
