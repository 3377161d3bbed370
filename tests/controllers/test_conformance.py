"""The conformance kit over the built-ins and the example plugin.

Only these: a third-party plugin installed in the environment, broken or not, is not the project's
to test (test_registry checks that broken ones are listed).
"""

import pytest

from lanebench import controllers
from lanebench.compare.testing import ConformanceError, check_controller
from lanebench.controllers.registry import _BUILTINS

NAMES = sorted(_BUILTINS) + ["kanayama"]
PARAMS = {"iosystem": {"system": "pc_systems:lagged_lqr", "system_params": {"tau": 0.05}},  # tests/controllers/pc_systems.py
          "policy": {"policy": "lanebench.controllers.policy:feedforward"}}  # their required fields


@pytest.mark.parametrize("name", NAMES)
def test_every_registered_controller_conforms(name):
    check_controller(controllers.get(name), PARAMS.get(name))


def _controller(name: str, update) -> type:
    """A parameterless Controller subclass whose update is ``update(self, t, x)``."""
    return type(name.title(), (controllers.Controller,), {"name": name, "update": update})


def test_kit_catches_a_controller_that_ignores_its_seed():
    import numpy as np

    noisy = _controller("noisy", lambda self, t, x: np.random.default_rng().normal(size=2))  # not self.rng
    with pytest.raises(ConformanceError, match="same seed"):
        check_controller(noisy)


def test_example_plugin_is_installed_and_found_through_its_entry_point():
    entry = controllers.available().get("kanayama")
    assert entry is not None, "install the example plugin: pip install ./examples/kanayama_plugin (see README)"
    assert entry.source == "plugin:lanebench-kanayama"


def test_kit_rejects_an_input_of_the_wrong_shape_through_the_engine():
    with pytest.raises(ConformanceError, match="status 'error'.*expected two real numbers \\(v, w\\)"):
        check_controller(_controller("three", lambda self, t, x: (1.0, 0.0, 0.0)))
