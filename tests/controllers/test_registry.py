import os
import subprocess
import sys
import textwrap
from pathlib import Path
from dataclasses import dataclass

import pytest

from lanebench import controllers
from lanebench.controllers import Controller, PluginError, register
from lanebench.controllers.base import own_name
from lanebench.controllers.registry import _OVERRIDES, _REGISTERED
from lanebench.plants import ConfigError


@dataclass(frozen=True)
class Speed:
    v: float = 1.0


class Constant(Controller):  # no name attribute, as the README's controllers
    Config = Speed

    def update(self, t, x):
        return (self.config.v, 0.0)


def test_unknown_name_suggests_the_closest():
    with pytest.raises(KeyError, match="did you mean 'lqr'"):
        controllers.make("lqrr")


def test_register_decorator_makes_a_class_available_without_core_edits():
    @register("constant_test")
    class Constant(Controller):
        @dataclass(frozen=True)
        class Config:
            v: float = 1.0

        def update(self, t, x):
            return (self.config.v, 0.0)

    try:
        entry = controllers.available()["constant_test"]
        assert entry.source == "registered:" + __name__
        ctrl = controllers.make("constant_test", v=2.5)
        assert ctrl.config.v == 2.5 and ctrl.resolved()["kind"] == "constant_test"
    finally:
        _REGISTERED.pop("constant_test")


def test_builtins_are_lazy():
    code = "import sys; from lanebench import controllers; controllers.available(); print('casadi' in sys.modules, 'osqp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_broken_plugin_is_listed_with_its_error(tmp_path, monkeypatch):
    dist = tmp_path / "broken_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(textwrap.dedent("""
        [lanebench.controllers]
        broken = no_such_module_xyz:Thing
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    entries = controllers.available(check=True)
    assert entries["broken"].source == "plugin:broken-plugin"
    assert entries["broken"].status.startswith("broken: ModuleNotFoundError")
    assert entries["lqr"].status == "ok"
    with pytest.raises(PluginError, match="no_such_module_xyz"):
        controllers.make("broken")


def test_a_class_without_a_name_is_named_by_the_registry_or_by_its_path():
    assert Constant.name == f"{__name__}:Constant"  # not registered yet: its import path
    path = f"{__name__}:Constant"
    assert controllers.get(path) is Constant and own_name(Constant) is None
    ctrl = controllers.make(path, v=0.5)
    assert ctrl.resolved() == {"kind": path, "v": 0.5, "trigger": {"kind": "every_step"}}
    with pytest.raises(PluginError, match="has no attribute 'Nope'"):
        controllers.get(f"{__name__}:Nope")
    try:
        register("constant_named")(Constant)
        assert Constant.name == "constant_named" and controllers.make("constant_named").resolved()["kind"] == "constant_named"
        assert controllers.get(path) is Constant and controllers.make(path).name == "constant_named"
    finally:
        _REGISTERED.pop("constant_named")
        del Constant.name


def test_a_registered_class_named_by_its_path_keeps_its_registry_name():
    from lanebench.controllers.lqr import LQR

    assert controllers.get("lanebench.controllers.lqr:LQR") is LQR
    assert controllers.make("lanebench.controllers.lqr:LQR").resolved()["kind"] == "lqr"
    kanayama = controllers.get("kanayama")  # an entry point's class
    assert controllers.get("lanebench_kanayama:Kanayama") is kanayama and kanayama.name == "kanayama"


def test_an_unregistered_subclass_of_a_builtin_does_not_inherit_its_name():
    from lanebench.controllers.lqr import LQR

    class Slower(LQR):
        pass

    assert LQR.name == "lqr" and Slower.name == f"{__name__}:{Slower.__qualname__}"
    assert Slower().resolved()["kind"] == Slower.name


def test_register_refuses_a_builtin_name_and_a_conflicting_name_attribute_unless_overridden():
    class Other(Constant):
        pass

    with pytest.raises(ConfigError, match="'lqr'.*taken by builtin.*override=True"):
        register("lqr")(Other)
    assert own_name(Other) is None and controllers.get("lqr").__name__ == "LQR"

    class Named(Constant):
        name = "named"

    with pytest.raises(ConfigError, match="'named'.*registered as 'other_name'"):
        register("other_name")(Named)
    with pytest.raises(ConfigError, match="snake_case"):
        register("Bad-Name")
    try:
        register("lqr", override=True)(Other)
        assert controllers.get("lqr") is Other
        assert controllers.available()["lqr"].source == f"registered:{__name__} (override)"
    finally:
        _REGISTERED.pop("lqr")
        _OVERRIDES.discard("lqr")
    assert controllers.get("lqr").__name__ == "LQR"


def test_broken_plugins_in_the_environment_do_not_fail_the_project_conformance_tests(tmp_path):
    dist = tmp_path / "bad_plugins-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-plugins\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lanebench.controllers]\nraises = boom_xyz:Thing\nmissing = no_such_xyz:X\n")
    (tmp_path / "boom_xyz.py").write_text("raise RuntimeError('plugin broken on import')\n")
    conformance = Path(__file__).with_name("test_conformance.py")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(conformance),
                           "-k", "lqr or kanayama or seed"],  # collection sees the broken plugins; cheap cases only
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert proc.returncode == 0 and " passed" in proc.stdout, proc.stdout
    listing = subprocess.run([sys.executable, "-m", "lanebench", "list"], capture_output=True, text=True,
                             cwd=tmp_path, env=env, timeout=300).stdout
    assert "raises" in listing and "broken: RuntimeError: plugin broken on import" in listing
    assert "missing" in listing and "broken: ModuleNotFoundError" in listing
