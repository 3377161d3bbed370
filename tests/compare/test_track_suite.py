"""Waypoint files in suites: paths relative to the suite file, self-contained run specs, one-line errors
(exit 2), and the shipped circuit."""

import os
import shutil
import subprocess
import sys
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from lanebench.compare import metrics, simulate
from lanebench.compare.suite import SuiteError, load_suite, shipped_suites
from lanebench.controllers import make
from lanebench.plants import Scenario

ROOT = Path(__file__).resolve().parents[2]
SUITE = '''
[[scenarios]]
id = "t"
reference = {{ kind = "waypoints", file = "{file}", speed = 0.5 }}
lane_half_width = 0.2
x0 = [0.0, 0.0, 0.0]
limits = {{ v_max = 6.04, w_max = 6.04 }}
horizon = 0.5
{sweep}
[[controllers]]
id = "lqr"
kind = "lqr"
'''
SQUARE = "x,y\n0,0\n2,0\n3,1\n3,3\n2,4\n0,4\n-1,3\n-1,1\n"


def write(folder: Path, csv_text: str = SQUARE, file: str = "data/t.csv", sweep: str = "") -> Path:
    (folder / Path(file).parent).mkdir(parents=True, exist_ok=True)
    (folder / file).write_text(csv_text)
    (folder / "s.toml").write_text(SUITE.format(file=file, sweep=sweep))
    return folder / "s.toml"


def test_a_relative_file_is_read_from_the_suite_folder_and_the_spec_stores_the_points(tmp_path, monkeypatch):
    suite_a = write(tmp_path / "a")
    monkeypatch.chdir(tmp_path)  # not the suite's folder
    spec = load_suite(str(suite_a)).runs()[0]
    ref = spec.scenario["reference"]
    assert ref == {"kind": "waypoints", "points": np.loadtxt(tmp_path / "a/data/t.csv", delimiter=",", skiprows=1).tolist(),
                   "closed": True, "speed": 0.5}
    # the same points elsewhere give the same run id; a moved waypoint gives another
    assert load_suite(str(write(tmp_path / "b"))).runs()[0].run_id == spec.run_id
    moved = write(tmp_path / "c", SQUARE.replace("3,3", "3,3.01"))
    assert load_suite(str(moved)).runs()[0].run_id != spec.run_id
    # the spec alone rebuilds the scenario, with the file gone
    shutil.rmtree(tmp_path / "a")
    assert Scenario.from_spec(spec.scenario).reference.points[3] == (3.0, 3.0)


def test_sweep_reference_lists_resolve_their_files_too(tmp_path):
    (tmp_path / "u.csv").write_text(SQUARE.replace("3,3", "3.2,3"))
    suite = write(tmp_path, sweep='sweep = { reference = [{ kind = "waypoints", file = "u.csv" }, '
                                  '{ kind = "waypoints", file = "data/t.csv" }] }')
    runs = load_suite(str(suite)).runs()
    assert [r.scenario["reference"]["points"][3] for r in runs] == [[3.2, 3.0], [3.0, 3.0]]


BAD = [("missing.csv", None, "reference.file' = '{folder}/missing.csv': no such file"),
       ("data/t.csv", SQUARE.replace("3,1", "3,one"), "reference.file' = '{folder}/data/t.csv': line 4, column y = 'one': not a number"),
       ("data/t.csv", SQUARE.replace("3,1", "2,0"), "reference.file' = '{folder}/data/t.csv': line 4: waypoint [2.0, 0.0] repeats waypoint 1"),
       ("data/t.csv", "x,y\n0,0\n1,0\n2,1\n0,1\n0.5,-0.2\n", "lane_half_width' = 0.2: must be below")]


@pytest.mark.parametrize("file,text,message", BAD, ids=["missing", "not-a-number", "duplicate", "lane"])
def test_a_bad_track_file_is_one_line_naming_the_suite_the_field_and_the_value_exit_2(tmp_path, file, text, message):
    suite = write(tmp_path, file=file, csv_text=text or SQUARE)
    if text is None:
        (tmp_path / file).unlink()
    with pytest.raises(SuiteError) as err:
        load_suite(str(suite))
    assert str(err.value).startswith(f"{suite}: field 'scenarios[0] (id \"t\").")
    assert message.format(folder=tmp_path) in str(err.value)
    proc = subprocess.run([sys.executable, "-m", "lanebench", "run", str(suite), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120, env=dict(os.environ))
    line, = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and message.format(folder=tmp_path) in line and not (tmp_path / "out").exists()


def test_the_shipped_circuit_is_package_data_and_its_suite_runs_every_builtin_controller():
    assert (resources.files("lanebench.suites") / "track.csv").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "*.csv" in data["tool"]["setuptools"]["package-data"]["lanebench.suites"]  # installed with the suites
    suite = load_suite("track")
    assert suite.path == str(shipped_suites()["track"])
    kinds = {spec["kind"] for _, spec in suite.controllers}
    assert kinds == {"lqr", "nmpc", "et_adp", "cbf_qp"}
    (sid, spec), = suite.scenarios
    ref = Scenario.from_spec(spec).reference
    assert len(ref.points) == 40 and ref.closed and 20 < ref.length < 25 and ref.min_radius() > 0.2
    assert spec["horizon"] >= ref.period  # one lap


def test_lqr_follows_the_first_seconds_of_the_circuit_inside_the_lane():
    (_, spec), = load_suite("track").scenarios
    scenario = Scenario.from_spec({**spec, "horizon": 3.0})
    m = metrics(simulate(make("lqr"), scenario, seed=0), scenario)
    assert not m["violated"] and m["min_margin"] > 0.09
