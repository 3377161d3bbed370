"""The conformance kit over the built-ins and the example plugin.

Only these: a third-party plugin installed in the environment, broken or not, is not the project's
to test (test_registry checks that broken ones are listed).
"""

import pytest

from lanebench import controllers
from lanebench.controllers.registry import _BUILTINS
from lanebench.controllers.testing import ConformanceError, check_controller

NAMES = sorted(_BUILTINS) + ["kanayama"]


@pytest.mark.parametrize("name", NAMES)
def test_every_registered_controller_conforms(name):
    check_controller(controllers.get(name))


def test_kit_catches_a_controller_that_ignores_its_seed():
    import numpy as np
    from dataclasses import dataclass

    class Noisy(controllers.Controller):
        name = "noisy"

        @dataclass(frozen=True)
        class Config:
            pass

        def update(self, t, x):
            return np.random.default_rng().normal(size=2)  # not self.rng: not reproducible

    with pytest.raises(ConformanceError, match="same seed"):
        check_controller(Noisy)


def test_example_plugin_is_installed_and_found_through_its_entry_point():
    entry = controllers.available().get("kanayama")
    assert entry is not None, "install the example plugin: pip install ./examples/kanayama_plugin (see README)"
    assert entry.source == "plugin:lanebench-kanayama"
