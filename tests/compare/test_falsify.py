"""lanebench falsify: a planted violation, determinism, counterexample reproduction, resume, bad boxes."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lanebench.compare import falsify as fz
from lanebench.compare.cli import main
from lanebench.compare.report import write_report
from lanebench.compare.metrics import TIMING
from lanebench.compare.store import read_record
from lanebench.compare.suite import load_suite
from lanebench.controllers.base import Controller
from lanebench.controllers.registry import register
from suite_text import suite_toml

# The planted window: centre and widths of q = ((o - O)/SO)^2 + ((h - H)/SH)^2 in (offset [r_hw], heading [rad]).
O, H, SO, SH = 0.55, -0.12, 0.05, 0.02
BOX = {"offset": (-0.8, 0.8), "heading": (-0.3, 0.3)}
# The lane is left iff 0.2 / (1 + q) > 0.15, i.e. q < 1/3: an ellipse of area pi/3 SO SH,
# a fraction 0.11 % of the box. Uniform search hits it within 100 draws with probability 1 - (1 - p)^100 = 10 %.
WINDOW_FRACTION = math.pi / 3 * SO * SH / ((BOX["offset"][1] - BOX["offset"][0]) * (BOX["heading"][1] - BOX["heading"][0]))


@register("planted_window")
class PlantedWindow(Controller):
    """Turns to theta = pi/2 and drives to the lateral target y_t = r_hw (0.85 + 0.2 / (1 + q(o, h))) chosen at
    t = 0 from the initial offset o = y0 / r_hw and heading h = theta0 (a straight lane along x). y approaches
    y_t from below (v >= 0 once the robot points up), so min_margin = r_hw - y_t up to e^-(40 * 0.7):
    a smooth bowl in (o, h) that dips below zero only inside the window q < 1/3."""

    def reset(self, problem, *, seed):
        super().reset(problem, seed=seed)
        self.target = None

    def update(self, t, x):
        r_hw = self.problem.lane.half_width
        if self.target is None:
            q = ((x[1] / r_hw - O) / SO) ** 2 + ((x[2] - H) / SH) ** 2
            self.target = r_hw * (0.85 + 0.2 / (1.0 + q))
        v = 40.0 * (self.target - x[1]) if x[2] > 0 else 0.0
        return np.array([v, 20.0 * (math.pi / 2 - x[2])])


PLANTED = f"""name = "planted"
seed = 1
[[scenarios]]
id = "lane"
reference = {{ kind = "sine", speed = 0.5, amplitude = 0.0, wavelength = 4.0 }}
lane_half_width = 0.2
horizon = 1.0
dt = 0.01
limits = {{ v_max = 6.04, w_max = 6.04 }}
sweep = {{ mode = "random", draws = 1, offset = {list(BOX["offset"])}, heading = {list(BOX["heading"])} }}
[[controllers]]
id = "planted"
kind = "planted_window"
"""


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    root = tmp_path_factory.mktemp("planted")
    (root / "planted.toml").write_text(PLANTED)
    return load_suite(str(root / "planted.toml")), root


def q_of(draw):
    return ((draw["offset"] - O) / SO) ** 2 + ((draw["heading"] - H) / SH) ** 2


def test_cmaes_finds_the_planted_window_random_search_almost_never(planted):
    suite, root = planted
    found = {"cmaes": 0, "random": 0}
    for seed in range(3):
        for method in found:
            (search,) = fz.falsify(suite, root / f"{method}{seed}", budget=100, method=method, seed=seed, jobs=1,
                                   until_violation=True)
            found[method] += search.evals_to_violation is not None
            # every evaluation agrees with the margin computed by hand, r_hw (0.15 - 0.2 / (1 + q))
            np.testing.assert_allclose(search.margins, [0.2 * (0.15 - 0.2 / (1 + q_of(d))) for d in search.draws],
                                       atol=1e-6)
            assert [m < 0 for m in search.margins] == [q_of(d) < 1 / 3 for d in search.draws]
    assert WINDOW_FRACTION < 0.0012
    assert found == {"cmaes": 3, "random": 1}  # random: 0.3 hits expected (10 % per search)


def test_same_seed_same_search_and_counterexample_reproduces(planted, tmp_path):
    suite, root = planted
    a = fz.falsify(suite, tmp_path / "a", budget=40, seed=0, jobs=1)[0]
    b = fz.falsify(suite, tmp_path / "b", budget=40, seed=0, jobs=1)[0]  # (pool vs serial: the SIGKILL test)
    c = fz.falsify(suite, tmp_path / "c", budget=40, seed=1, jobs=1)[0]
    assert a.run_ids == b.run_ids and a.margins == b.margins
    assert a.run_ids != c.run_ids
    assert a.best_margin < 0
    fz.write_outputs(suite, [a], tmp_path / "a", "lanebench falsify planted.toml")
    toml = tmp_path / "a" / "worst-cases" / "lane__planted.toml"
    assert main(["run", str(toml), "--out", str(tmp_path / "rerun"), "--jobs", "1"]) == 0
    original = read_record(tmp_path / "a", a.run_ids[a.best])
    rerun = read_record(tmp_path / "rerun", a.run_ids[a.best])  # the same run id, so the same resolved config
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING}  # noqa: E731
    assert rerun["metrics"]["min_margin"] == a.best_margin < 0
    assert strip(rerun["metrics"]) == strip(original["metrics"])
    assert rerun["scenario"] == original["scenario"] and rerun["seed"] == original["seed"]
    info = json.loads((tmp_path / "a" / "falsify.json").read_text())
    assert info["results"][0]["violated"] and info["results"][0]["evals_to_violation"] == a.evals_to_violation
    assert (tmp_path / "a" / info["results"][0]["figure"]).is_file()
    for suffix in ("md", "csv", "tex"):
        assert "planted" in (tmp_path / "a" / f"falsify.{suffix}").read_text()
    report = write_report(tmp_path / "a").read_text()
    assert "## Falsification" in report and "worst-cases/lane__planted.toml" in report


RESUME = suite_toml("fresume", """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
disturbance = [0.1, 0.2]
sweep = { mode = "random", draws = 1, offset = [-0.8, 0.8], heading = [-0.3, 0.3], knots = 2, disturbance_w = [-0.5, 0.5] }
""", horizon=0.3)


def test_sigkill_then_resume_loses_nothing(tmp_path):
    suite_file = tmp_path / "fresume.toml"
    suite_file.write_text(RESUME)
    suite = load_suite(str(suite_file))
    ref = fz.falsify(suite, tmp_path / "ref", budget=24, controllers=["lqr_20hz"], jobs=1)[0]
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "lanebench", "falsify", str(suite_file), "--out", str(out), "--budget", "24",
           "--controllers", "lqr_20hz", "--jobs", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and len(list((out / "runs").glob("*.json"))) < 8:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert 1 <= len(kept) < 24, "the kill must land mid-search"
    assert not (out / "falsify.json").exists()
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert all((out / "runs" / name).stat().st_mtime_ns == m for name, m in kept.items())  # not rerun
    info = json.loads((out / "falsify.json").read_text())["results"][0]
    assert info["run_ids"] == ref.run_ids and info["margins"] == ref.margins
    assert sorted(p.stem for p in (out / "runs").glob("*.json")) == sorted(set(ref.run_ids))


@pytest.mark.parametrize("sweep, argv, message", [
    ('{ mode = "random", draws = 2, offset = [0.5, 0.2] }', [], "sweep.offset' = [0.5, 0.2]: in random mode must be a range"),
    ('{ mode = "random", draws = 2, ofset = [0.1, 0.2] }', [], "sweep.ofset' = [0.1, 0.2]: unknown key (did you mean 'offset'?)"),
    ('{ mode = "random", draws = 2, offset = [0.1, 0.2] }', ["--budget", "0"], "--budget: must be a positive number of runs, got 0"),
    ('{ mode = "random", draws = 2, offset = [0.1, 0.1] }', [], "every axis has a single value; nothing to search"),
    ('{ mode = "random", draws = 2, k_v = [0.0, 1.0] }', [], "is not a valid scenario: field 'actuator_gain' = [0.0, 1.0]: must be positive"),
    (None, [], "sweep: missing; falsify searches the ranges"),
    ('{ mode = "random", draws = 2, offset = [0.1, 0.2] }', ["--controllers", "lqr20"], "--controllers: no id 'lqr20'"),
])
def test_bad_boxes_are_one_line_errors(tmp_path, capsys, sweep, argv, message):
    row = f"sweep = {sweep}\n" if sweep else "x0 = [1.3, 0.0, 1.5708]\n"
    path = tmp_path / "bad.toml"
    path.write_text(suite_toml("bad", f'[[scenarios]]\nid = "e"\nreference = {{ kind = "ellipse" }}\n{row}'))
    assert main(["falsify", str(path), "--out", str(tmp_path / "o"), "--jobs", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    if not argv:
        assert str(path) in err


def test_search_box_coordinates(tmp_path):
    path = tmp_path / "box.toml"
    path.write_text(suite_toml("box", """
[[scenarios]]
id = "e"
reference = { kind = "ellipse" }
disturbance = [0.1, 0.2]
sweep = { mode = "random", draws = 1, knots = 3, disturbance_v = [-0.5, 0.5], input_delay = [2, 4], heading = [0.1, 0.1], reference = [{ kind = "ellipse", r1 = 1.2 }, { kind = "ellipse", r1 = 1.4 }] }
"""))
    box = fz.search_box(load_suite(str(path)), "e")
    assert [(c.axis, c.knot, c.param) for c in box.coords] == [
        ("disturbance_v", 0, None), ("disturbance_v", 1, None), ("disturbance_v", 2, None), ("input_delay", None, None),
        ("reference", None, "r1")]
    draw = box.draw([0.0, 0.25, 1.0, 0.5, 0.75])
    assert draw["disturbance_v"] == (-0.5, -0.25, 0.5) and draw["heading"] == 0.1  # a single value stays fixed
    assert draw["input_delay"] == 3  # [0, 1] split into three cells for 2, 3, 4
    assert [box.draw([0, 0, 0, z, 0])["input_delay"] for z in (0.0, 0.33, 0.34, 0.67, 1.0)] == [2, 2, 3, 4, 4]
    assert draw["reference"] == {"kind": "ellipse", "r1": 1.2 + 0.75 * (1.4 - 1.2), "r2": 1.0, "omega": 0.8}
    spec = box.spec([0.0, 0.25, 1.0, 0.5, 0.75])
    assert spec["disturbance"] == [[-0.5, 0.2], [-0.25, 0.2], [0.5, 0.2]] and spec["input_delay"] == 3
    path.write_text(path.read_text().replace('{ kind = "ellipse", r1 = 1.4 }', '{ kind = "circle" }'))
    with pytest.raises(ValueError, match="falsify searches the parameters of one reference kind"):
        fz.search_box(load_suite(str(path)), "e")
