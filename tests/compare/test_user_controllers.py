"""A controller in the user's own file, from the README alone: kind = "module:Class", --import with
@register, an entry-point plugin without a name attribute; name conflicts; exit codes."""

import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()
BLOCKS = re.findall(r"^ *```(?:python|toml)\n(.*?)^ *```", README, re.S | re.M)
MY_CTRL = next(b for b in BLOCKS if b.startswith("# my_ctrl.py"))
MINIMAL = next(b for b in BLOCKS if b.startswith("# minimal.toml"))
ROW = next(b for b in BLOCKS if 'kind = "my_ctrl:MyTracker"' in b)
REGISTER = '@register("my_tracker")'
assert REGISTER in README and "--import my_ctrl" in README
SHORT = MINIMAL.replace("[[scenarios]]", "[scenario_defaults]\nhorizon = 1.0\n\n[[scenarios]]", 1)


def lanebench(*args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "lanebench", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ, **(env or {})})


@pytest.fixture
def project(tmp_path):
    """(folder with my_ctrl.py from the README, another folder to run from)."""
    (tmp_path / "proj").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "proj" / "my_ctrl.py").write_text(MY_CTRL)
    return tmp_path / "proj", tmp_path / "elsewhere"


def records(out):
    return {r["controller_id"]: r for r in (json.loads(p.read_text()) for p in (out / "runs").glob("*.json"))}


def test_readme_minimal_suite_and_module_class_row_run_as_written(project):
    proj, cwd = project
    (proj / "minimal.toml").write_text(MINIMAL + "\n" + ROW)
    proc = lanebench("run", proj / "minimal.toml", "--out", cwd / "out", "--jobs", "2", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert "| ellipse | lqr | 1 | 0 |" in proc.stdout and "| ellipse | mine | 1 | 0 |" in proc.stdout
    recs = records(cwd / "out")
    assert recs["mine"]["status"] == "ok" and recs["mine"]["controller"]["kind"] == "my_ctrl:MyTracker"
    assert recs["mine"]["controller"]["gain"] == 2.0 and recs["lqr"]["scenario"]["horizon"] == 20.0
    # the same class driven through the Python API in this process gives the same closed loop
    sys.path.insert(0, str(proj))
    try:
        from my_ctrl import MyTracker

        from lanebench.compare import metrics, simulate
        from lanebench.plants import Scenario
        scenario = Scenario.from_spec(recs["mine"]["scenario"])
        direct = metrics(simulate(MyTracker(gain=2.0), scenario, seed=0), scenario)
    finally:
        sys.path.remove(str(proj))
        sys.modules.pop("my_ctrl", None)
    assert direct["updates"] == recs["mine"]["metrics"]["updates"] == 20000
    assert math.isclose(direct["J_quad"], recs["mine"]["metrics"]["J_quad"], rel_tol=1e-12)
    assert math.isclose(direct["rms_pos"], recs["mine"]["metrics"]["rms_pos"], rel_tol=1e-12)


def test_register_and_the_import_option_reach_spawned_workers(project):
    proj, cwd = project
    code = MY_CTRL.replace("import Controller\n", "import Controller, register\n")
    (proj / "my_ctrl.py").write_text(code.replace("class MyTracker", REGISTER + "\nclass MyTracker"))
    (proj / "s.toml").write_text(SHORT + ROW.replace('"my_ctrl:MyTracker"', '"my_tracker"'))
    proc = lanebench("run", proj / "s.toml", "--out", cwd / "bad", cwd=cwd)
    assert proc.returncode == 2 and "unknown controller 'my_tracker'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (cwd / "bad").exists()
    proc = lanebench("run", proj / "s.toml", "--out", cwd / "out", "--jobs", "2", "--import", "my_ctrl", cwd=cwd,
                     env={"OPENBLAS_NUM_THREADS": "2"})  # several BLAS threads: the pool spawns its workers
    assert proc.returncode == 0, proc.stderr
    rec = records(cwd / "out")["mine"]
    assert rec["status"] == "ok" and rec["controller"]["kind"] == "my_tracker" and rec["metrics"]["updates"] == 1000
    from lanebench.compare.report import reproduce_commands
    assert json.loads((cwd / "out" / "invocation.json").read_text())["imports"] == ["my_ctrl"]
    assert "--import my_ctrl" in reproduce_commands(cwd / "out", "s")[-1]
    proc = lanebench("run", proj / "s.toml", "--import", "no_such_module_xyz", cwd=cwd)
    assert proc.returncode == 2 and "no_such_module_xyz" in proc.stderr and "Traceback" not in proc.stderr


def _dist(site: Path, entry_points: str) -> None:
    dist = site / "user_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lanebench.controllers]\n" + entry_points)


def test_entry_point_plugin_written_from_the_readme_has_no_name_and_runs(project):
    proj, cwd = project
    _dist(proj, "my_tracker = my_ctrl:MyTracker\n")  # an installed distribution, emulated on PYTHONPATH
    env = {"PYTHONPATH": str(proj)}
    listing = lanebench("list", cwd=cwd, env=env)
    assert re.search(r"my_tracker +plugin:user-plugin +ok", listing.stdout), listing.stdout
    (proj / "s.toml").write_text(SHORT + ROW.replace('"my_ctrl:MyTracker"', '"my_tracker"'))
    proc = lanebench("run", proj / "s.toml", "--out", cwd / "out", "--jobs", "1", cwd=cwd, env=env)
    assert proc.returncode == 0, proc.stderr
    rec = records(cwd / "out")["mine"]
    assert rec["status"] == "ok" and rec["controller"]["kind"] == "my_tracker"


def test_conflicting_names_are_errors_at_list_and_at_suite_load(project):
    proj, cwd = project
    (proj / "named.py").write_text(MY_CTRL.replace("class MyTracker(Controller):",
                                                   "class MyTracker(Controller):\n    name = 'tracker'"))
    _dist(proj, "lqr = my_ctrl:MyTracker\nmy_tracker = named:MyTracker\n")
    env = {"PYTHONPATH": str(proj)}
    listing = lanebench("list", cwd=cwd, env=env)
    assert listing.returncode == 0
    lines = {line.split()[0]: line for line in listing.stdout.splitlines() if line.startswith("  ")}
    assert "broken: name claimed by 2 classes: builtin" in lines["lqr"] and "plugin:user-plugin" in lines["lqr"]
    assert "broken: MyTracker.name = 'tracker' differs from its registry name 'my_tracker'" in lines["my_tracker"]
    assert lines["nmpc"].endswith(" ok")
    for kind in ("lqr", "my_tracker"):
        (proj / "s.toml").write_text(SHORT.replace('kind = "lqr"', f'kind = "{kind}"'))
        proc = lanebench("run", proj / "s.toml", "--out", cwd / "out", cwd=cwd, env=env)
        assert proc.returncode == 2, proc.stderr
        line, = proc.stderr.strip().splitlines()
        assert str(proj / "s.toml") in line and "kind" in line and repr(kind) in line
    assert not (cwd / "out").exists()


def test_a_run_that_ends_in_error_exits_1_after_writing_everything(project):
    proj, cwd = project
    (proj / "explodes.py").write_text(
        "from lanebench.controllers import Controller\n"
        "class Explodes(Controller):\n"
        "    def update(self, t, x):\n"
        "        if t > 0.1:\n"
        "            raise RuntimeError('kaboom')\n"
        "        return (1.0, 1.0)\n")
    (proj / "s.toml").write_text(SHORT + '\n[[controllers]]\nid = "explodes"\nkind = "explodes:Explodes"\n')
    proc = lanebench("run", proj / "s.toml", "--out", cwd / "out", "--jobs", "1", cwd=cwd)
    assert proc.returncode == 1, proc.stderr
    assert "| ellipse | lqr | 1 | 0 |" in proc.stdout and "| ellipse | explodes | 1 | 1 |" in proc.stdout
    assert "kaboom" in proc.stderr
    rows = {r["controller"]: r["status"] for r in csv.DictReader(open(cwd / "out" / "summary.csv"))}
    assert rows == {"lqr": "ok", "explodes": "error"}
