"""Results stay current: each run records the code fingerprint of its controller and of lanebench,
and a finished run whose code changed is rerun; provenance names plugin versions and lanebench's commit."""

import hashlib
import importlib
import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from lanebench import controllers
from lanebench.compare import cli, provenance
from lanebench.compare.runner import run_suite
from lanebench.compare.suite import load_suite
from lanebench.controllers.registry import _REGISTERED
from suite_text import suite_toml

TOY_NAME, TOY_MODULE = "toy_fingerprint", "toy_fingerprint_mod"
TOY_SOURCE = '''
import numpy as np
from lanebench.controllers import Controller, register


@register("toy_fingerprint")
class Toy(Controller):
    """Constant input (SPEED [m/s], 0)."""

    def update(self, t, x):
        return np.array([SPEED, 0.0])


SPEED = {speed}
'''

SCENARIO = """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
x0 = [1.3, 0.0, 1.5707963]
"""


def suite_file(tmp_path, kind: str | None = None) -> Path:
    """A 0.2 s suite: the two LQR rows of suite_text, after a row ``kind`` (id = kind) if given."""
    extra = f'[[controllers]]\nid = "{kind}"\nkind = "{kind}"\n' if kind else ""
    path = tmp_path / "fingerprint.toml"
    path.write_text(suite_toml("fingerprint", SCENARIO + extra, horizon=0.2))
    return path


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def toy(tmp_path, monkeypatch):
    """A @register'd controller in a module file of its own; ``toy(speed)`` (re)writes and (re)loads it."""
    path = tmp_path / "mods" / f"{TOY_MODULE}.py"
    path.parent.mkdir()
    monkeypatch.syspath_prepend(str(path.parent))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)

    def load(speed: float) -> Path:
        path.write_text(TOY_SOURCE.format(speed=speed))
        _REGISTERED.pop(TOY_NAME, None)
        if TOY_MODULE in sys.modules:
            importlib.reload(sys.modules[TOY_MODULE])
        else:
            importlib.import_module(TOY_MODULE)
        return path

    yield load
    _REGISTERED.pop(TOY_NAME, None)
    sys.modules.pop(TOY_MODULE, None)


def records(out: Path) -> dict[str, dict]:
    return {r["controller_id"]: r for r in map(json.loads, map(Path.read_text, (out / "runs").glob("*.json")))}


def test_a_changed_controller_module_is_rerun_and_the_cli_says_why(toy, tmp_path, capsys):
    module = toy(0.5)
    out = tmp_path / "out"
    argv = ["run", str(suite_file(tmp_path, TOY_NAME)), "--out", str(out), "--jobs", "1"]
    assert cli.main(argv) == 0
    assert "rerunning" not in capsys.readouterr().err
    first = records(out)
    toy_code = first[TOY_NAME]["fingerprint"]["controller"]
    assert toy_code == [{"class": f"{TOY_MODULE}:Toy", "distribution": None, "version": None,
                         "source_sha256": sha256(module)}]
    assert first[TOY_NAME]["metrics"]["max_abs_v"] == 0.5

    assert cli.main(argv) == 0  # nothing changed: nothing rerun
    assert "rerunning" not in capsys.readouterr().err
    assert records(out) == first

    toy(0.25)  # a new module source (and new behaviour)
    assert cli.main(argv) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if "rerunning" in line]
    assert lines == [f"lanebench: rerunning 1 finished run whose code fingerprint does not match the current code: "
                     f"source of {TOY_MODULE} changed (1)"]
    second = records(out)
    assert second[TOY_NAME]["metrics"]["max_abs_v"] == 0.25  # rerun with the new code
    assert second[TOY_NAME]["fingerprint"]["controller"][0]["source_sha256"] == sha256(module)
    assert second["lqr"] == first["lqr"]  # the unchanged controller's run is kept as it was


def test_a_record_without_fingerprint_is_rerun(tmp_path):
    out = tmp_path / "out"
    suite = load_suite(str(suite_file(tmp_path)))
    run_suite(suite, out, jobs=1)
    path = out / "runs" / f"{records(out)['lqr']['run_id']}.json"
    record = json.loads(path.read_text())
    current = record.pop("fingerprint")
    path.write_text(json.dumps(record))
    messages = []
    run_suite(suite, out, jobs=1, notify=messages.append)
    assert messages == ["rerunning 1 finished run whose code fingerprint does not match the current code: "
                        "recorded without a code fingerprint (1)"]
    assert json.loads(path.read_text())["fingerprint"] == current


def test_plugin_fingerprint_names_its_distribution_and_a_new_version_reruns(tmp_path):
    suite, out = load_suite(str(suite_file(tmp_path, "kanayama"))), tmp_path / "out"
    run_suite(suite, out, jobs=1)
    path = out / "runs" / f"{records(out)['kanayama']['run_id']}.json"
    record = json.loads(path.read_text())
    plugin = importlib.import_module("lanebench_kanayama")
    assert record["fingerprint"]["controller"] == [
        {"class": "lanebench_kanayama:Kanayama", "distribution": "lanebench-kanayama",
         "version": metadata.version("lanebench-kanayama"), "source_sha256": sha256(Path(plugin.__file__))}]
    assert record["provenance"]["versions"]["lanebench-kanayama"] == metadata.version("lanebench-kanayama")
    record["fingerprint"]["controller"][0]["version"] = "0.0.1"  # as if run with an older release
    path.write_text(json.dumps(record))
    messages = []
    run_suite(suite, out, jobs=1, notify=messages.append)
    assert messages == ["rerunning 1 finished run whose code fingerprint does not match the current code: "
                        f"lanebench-kanayama 0.0.1 -> {metadata.version('lanebench-kanayama')} (1)"]


def test_a_wrapper_fingerprints_its_nominal_too():
    from lanebench.controllers.cbf_qp import CBFQP
    kanayama = controllers.get("kanayama")
    assert controllers.make("cbf_qp", nominal="kanayama").code_classes() == (CBFQP, kanayama)
    code = provenance.fingerprint(controllers.make("cbf_qp", nominal="kanayama"))
    assert [c["class"] for c in code["controller"]] == ["lanebench.controllers.cbf_qp:CBFQP",
                                                        "lanebench_kanayama:Kanayama"]


def test_lanebench_sources_are_the_result_determining_modules():
    sources = provenance.lanebench_sources()
    root = Path(controllers.__file__).parents[1]
    for name, rel in (("lanebench.compare.simulate", "compare/simulate.py"), ("lanebench.compare.metrics",
                      "compare/metrics.py"), ("lanebench.plants.unicycle", "plants/unicycle.py"),
                      ("lanebench.controllers.lqr", "controllers/lqr.py"), ("lanebench", "lanebench/__init__.py")):
        assert sources[name].resolve() == (root / rel).resolve()
    assert not {"lanebench.compare.cli", "lanebench.compare.plots", "lanebench.compare.report"} & set(sources)


class FakeDistribution:
    def __init__(self, direct_url: dict | None):
        self.text = None if direct_url is None else json.dumps(direct_url)

    def read_text(self, name):
        return self.text if name == "direct_url.json" else None


def git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True, check=True).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    """A git repository with one commit and a subfolder."""
    root = tmp_path / "repo"
    (root / "sub").mkdir(parents=True)
    git(root, "init", "-q")
    (root / "sub" / "f.txt").write_text("x")
    git(root, "add", ".")
    git(root, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    return root


@pytest.mark.parametrize("case", ["vcs", "editable_top", "editable_sub", "plain_dir", "none"])
def test_own_commit_comes_from_the_install_record_only(case, repo, monkeypatch):
    head = git(repo, "rev-parse", "HEAD")
    direct_url, expected = {
        "vcs": ({"url": "https://example.org/lanebench.git", "vcs_info": {"vcs": "git", "commit_id": "abc123"}},
                "abc123"),
        "editable_top": ({"url": repo.as_uri(), "dir_info": {"editable": True}}, head),
        "editable_sub": ({"url": (repo / "sub").as_uri(), "dir_info": {"editable": True}}, None),  # not its own tree
        "plain_dir": ({"url": repo.as_uri(), "dir_info": {}}, None),  # pip install . records no commit
        "none": (None, None),
    }[case]
    monkeypatch.setattr(provenance.metadata, "distribution", lambda name: FakeDistribution(direct_url))
    monkeypatch.chdir(repo)  # the working directory's repository is never the answer
    assert provenance._own_commit() == expected


def test_provenance_commit_is_lanebench_s_own_never_the_working_directory_s(repo, monkeypatch):
    monkeypatch.chdir(repo)
    prov = provenance.provenance.__wrapped__()
    assert prov["git_commit"] != git(repo, "rev-parse", "HEAD")
    info = json.loads(metadata.distribution("lanebench").read_text("direct_url.json") or "{}")
    if info.get("dir_info", {}).get("editable"):  # this checkout (the test install is editable)
        assert prov["git_commit"] == git(Path(controllers.__file__).parents[1], "rev-parse", "HEAD")


def test_a_class_from_a_script_read_from_stdin_runs_with_no_source_hash(tmp_path):
    """A class whose module file is not on disk (``python - < script``: ``__file__`` is '<stdin>')."""
    script = ("from dataclasses import dataclass\n"
              "from lanebench.compare.provenance import class_fingerprint\n"
              "from lanebench.controllers import Controller\n"
              "class Still(Controller):\n"
              "    @dataclass(frozen=True)\n"
              "    class Config:\n"
              "        pass\n"
              "    def update(self, t, x):\n"
              "        return (0.0, 0.0)\n"
              "print(class_fingerprint(Still)['source_sha256'])\n")
    done = subprocess.run([sys.executable, "-c", "import sys; sys.modules['__main__'].__file__ = '<stdin>'\n" + script],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "None"
