"""Controllers: the interface, triggers, the registry and one file per built-in.

Imports ``lanebench.plants`` only; built-in controllers are imported on first use.
"""

from lanebench.controllers.base import Controller, NoConfig, Problem
from lanebench.controllers.registry import ENTRY_POINT_GROUP, PluginError, available, get, make, register
from lanebench.controllers.triggers import EveryStep, Periodic, SafetyEvent, StateError, Trigger, make_trigger

__all__ = [
    "Controller", "NoConfig", "Problem", "ENTRY_POINT_GROUP", "PluginError", "available", "get", "make",
    "register", "EveryStep", "Periodic", "SafetyEvent", "StateError", "Trigger", "make_trigger",
]
