import sys
import textwrap
from dataclasses import dataclass

import pytest

from lanebench import controllers
from lanebench.controllers import Controller, PluginError, register
from lanebench.controllers.registry import _REGISTERED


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
        assert entry.source == "registered"
        ctrl = controllers.make("constant_test", v=2.5)
        assert ctrl.config.v == 2.5 and ctrl.resolved()["kind"] == "constant_test"
    finally:
        _REGISTERED.pop("constant_test")


def test_builtins_are_lazy():
    code = "import sys; from lanebench import controllers; controllers.available(); print('casadi' in sys.modules, 'osqp' in sys.modules)"
    import subprocess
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
