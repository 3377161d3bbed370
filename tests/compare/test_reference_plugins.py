"""The reference conformance kit over the built-ins, the kit catching broken references, and reference
plugins: an entry point of the group lanebench.references (emulated on PYTHONPATH), a module:Class kind."""

import json
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from lanebench.compare.testing import ConformanceError, check_reference
from lanebench.plants import REFERENCES, Circle, ConfigError, make_reference, reference_class, reference_kinds

TRACK = Path(__file__).resolve().parents[2] / "bench" / "suites" / "track.csv"
BUILTINS = [cls() for kind, cls in REFERENCES.items() if kind != "waypoints"] + [
    make_reference("waypoints", file=str(TRACK), speed=0.8),
    make_reference("waypoints", points=[[0, 0], [1, 0.2], [2, 0.5], [3, 0.4], [4, -0.3], [5, 0]], closed=False),
]


@pytest.mark.parametrize("ref", BUILTINS, ids=lambda r: f"{r.kind}{'' if r.closed else '_open'}")
def test_every_builtin_reference_passes_the_conformance_kit(ref):
    check_reference(ref)
    assert reference_kinds(check=True)[ref.kind].status == "ok"


@dataclass(frozen=True)
class WrongTurnRate(Circle):  # w_d 0.1 % off the state's heading rate
    def feedforwards(self, t):
        u = super().feedforwards(t)
        u[:, 1] *= 1.001
        return u


@dataclass(frozen=True)
class Sideslip(Circle):  # theta_d 0.01 rad off the direction of motion
    def states(self, t):
        z = super().states(t)
        z[:, 2] += 0.01
        return z

    def state(self, t):
        x, y, th = super().state(t)
        return x, y, th + 0.01


@dataclass(frozen=True)
class NearlyClosest(Circle):  # a foot 1e-4 s of path off the closest point
    def closest(self, p):
        return super().closest(p) + 1e-4


@dataclass(frozen=True)
class Forgetful(Circle):  # a kind that does not name it: its spec rebuilds a plain circle
    kind: ClassVar[str] = "circle"


@pytest.mark.parametrize("cls,match", [(WrongTurnRate, "w_d differs from the finite difference"),
                                       (Sideslip, "leaves the heading"), (NearlyClosest, "closest"),
                                       (Forgetful, "rebuilt a different reference")])
def test_the_kit_catches_a_broken_reference(cls, match):
    assert cls is Forgetful or cls.kind.endswith(":" + cls.__qualname__)  # named by its module:Class path
    with pytest.raises(ConformanceError, match=match):
        check_reference(cls)


EGG = textwrap.dedent('''
    """A user's reference: an egg, x = a cos(w t), y = b sin(w t) + (b k / 2) sin(2 w t)."""
    import math
    from dataclasses import dataclass

    from lanebench.plants import Reference


    @dataclass(frozen=True)
    class Egg(Reference):
        a: float = 1.0
        b: float = 0.7
        k: float = 0.3
        omega: float = 0.5
        positive = ("a", "b", "omega")

        def _curve(self, t, m):
            a, b, k, w = self.a, self.b, self.k, self.omega
            c1, s1, c2, s2 = m.cos(w * t), m.sin(w * t), m.cos(2 * w * t), m.sin(2 * w * t)
            return (a * c1, b * s1 + 0.5 * b * k * s2, -a * w * s1, b * w * c1 + b * k * w * c2,
                    -a * w * w * c1, -b * w * w * s1 - 2 * b * k * w * w * s2)


    @dataclass(frozen=True)
    class Named(Egg):
        kind = "named"
''')


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """A module my_refs.py and a distribution user-refs whose entry points name its classes, on sys.path."""
    (tmp_path / "my_refs.py").write_text(EGG)
    dist = tmp_path / "user_refs-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-refs\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lanebench.references]\negg = my_refs:Egg\nother = my_refs:Named\n"
                                           "gone = no_such_module_xyz:Thing\nellipse = my_refs:Egg\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_refs", None)


def lanebench(*args, cwd, env):
    return subprocess.run([sys.executable, "-m", "lanebench", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ, **env})


def test_an_entry_point_reference_is_listed_validated_and_runs_in_a_suite(plugin):
    kinds = reference_kinds(check=True)
    assert kinds["egg"].source == "plugin:user-refs" and kinds["egg"].status == "ok"
    egg = reference_class("egg")
    assert egg.kind == "egg" and make_reference("egg", k=0.2).params() == {"kind": "egg", "a": 1.0, "b": 0.7,
                                                                           "k": 0.2, "omega": 0.5}
    check_reference(egg)
    # a class whose own kind differs from its entry point's name, a module that is not there, a built-in's kind
    assert "Named.kind = 'named' differs from the name it is loaded by, 'other'" in kinds["other"].status
    assert kinds["gone"].status.startswith("broken: ModuleNotFoundError")
    assert "kind claimed by builtin" in kinds["ellipse"].status and "plugin:user-refs" in kinds["ellipse"].status
    with pytest.raises(ConfigError, match="field 'reference.kind' = 'gone'.*no_such_module_xyz"):
        make_reference("gone")

    listing = lanebench("list", cwd=plugin, env={"PYTHONPATH": str(plugin)}).stdout
    assert re.search(r"  egg +plugin:user-refs +ok  a=1.0, b=0.7, k=0.3, omega=0.5\n", listing), listing
    assert re.search(r"  gone +plugin:user-refs +broken: ModuleNotFoundError", listing)
    (plugin / "s.toml").write_text(textwrap.dedent('''
        [[scenarios]]
        id = "egg"
        reference = { kind = "egg", k = 0.2 }
        lane_half_width = 0.2
        x0 = [1.0, 0.0, 1.5707963]
        limits = { v_max = 6.04, w_max = 6.04 }
        horizon = 0.5
        [[controllers]]
        id = "lqr"
        kind = "lqr"
    '''))
    proc = lanebench("run", plugin / "s.toml", "--out", plugin / "out", "--jobs", "1", cwd=plugin,
                     env={"PYTHONPATH": str(plugin)})
    assert proc.returncode == 0, proc.stderr
    rec = json.loads(next((plugin / "out" / "runs").glob("*.json")).read_text())
    assert rec["status"] == "ok" and rec["scenario"]["reference"]["kind"] == "egg"
    # using a plugin whose kind is claimed twice is an error naming the suite, the field and the value
    (plugin / "s.toml").write_text((plugin / "s.toml").read_text().replace('kind = "egg", k = 0.2', 'kind = "ellipse"'))
    proc = lanebench("run", plugin / "s.toml", "--out", plugin / "bad", cwd=plugin, env={"PYTHONPATH": str(plugin)})
    line, = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and str(plugin / "s.toml") in line and "reference.kind' = 'ellipse'" in line


def test_a_module_class_kind_names_a_reference_without_registration(tmp_path, monkeypatch):
    (tmp_path / "my_refs.py").write_text(EGG)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        ref = make_reference("my_refs:Egg", a=1.2)
        assert ref.kind == "my_refs:Egg" and ref.params()["kind"] == "my_refs:Egg"  # the spec names the path
        check_reference(ref)
        with pytest.raises(ConfigError, match="Named.kind = 'named' differs"):
            make_reference("my_refs:Named")
        with pytest.raises(ConfigError, match="has no attribute 'Nope'"):
            make_reference("my_refs:Nope")
        with pytest.raises(ConfigError, match="is not a Reference subclass"):
            make_reference("my_refs:math")
        with pytest.raises(KeyError, match="unknown reference kind 'eg'"):
            make_reference("eg")
    finally:
        sys.modules.pop("my_refs", None)
    u = ref.feedforwards(np.array([0.0]))  # the egg's own closed form at t = 0: v = w (b + b k), w = a w / (b + b k)
    assert u[0] == pytest.approx([0.5 * 0.7 * 1.3, 1.2 * 0.5 / (0.7 * 1.3)])


def test_editing_a_reference_plugin_reruns_its_runs_and_says_why(tmp_path, monkeypatch):
    """The plugin's module enters the runs' code fingerprint (a built-in reference adds nothing to it)."""
    from lanebench.compare.runner import run_suite
    from lanebench.compare.suite import load_suite

    (tmp_path / "my_refs.py").write_text(EGG)
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "s.toml").write_text(textwrap.dedent('''
        [scenario_defaults]
        lane_half_width = 0.2
        limits = { v_max = 6.04, w_max = 6.04 }
        horizon = 0.05
        [[scenarios]]
        id = "egg"
        reference = { kind = "my_refs:Egg" }
        x0 = [1.0, 0.0, 1.5707963]
        [[scenarios]]
        id = "circle"
        reference = { kind = "circle" }
        x0 = [1.0, 0.0, 1.5707963]
        [[controllers]]
        id = "lqr"
        kind = "lqr"
    '''))
    try:
        records = run_suite(load_suite(str(tmp_path / "s.toml")), tmp_path / "out", jobs=1)
        by_scenario = {r["scenario_id"]: r["fingerprint"] for r in records}
        assert by_scenario["egg"]["reference"][0]["class"] == "my_refs:Egg"
        assert "reference" not in by_scenario["circle"]
        (tmp_path / "my_refs.py").write_text(EGG + "\n# edited\n")
        said = []
        run_suite(load_suite(str(tmp_path / "s.toml")), tmp_path / "out", jobs=1, notify=said.append)
        assert said == ["rerunning 1 finished run whose code fingerprint does not match the current code: "
                        "reference plugin changed (1)"]
    finally:
        sys.modules.pop("my_refs", None)
