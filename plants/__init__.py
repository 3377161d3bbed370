"""The world every controller shares: unicycle, references, lane and scenarios.

Imports nothing else of lanebench.
"""

from lanebench.plants.errors import ConfigError, LanebenchError, UnknownNameError
from lanebench.plants.lane import Lane
from lanebench.plants.reference_registry import REFERENCES, make_reference, reference_class, reference_kinds
from lanebench.plants.references import Circle, Ellipse, FigureEight, Reference, Sine
from lanebench.plants.scenario import Scenario
from lanebench.plants.unicycle import Limits, Unicycle
from lanebench.plants.waypoints import Waypoints

__all__ = [
    "ConfigError", "LanebenchError", "UnknownNameError", "Lane", "REFERENCES", "Circle", "Ellipse",
    "FigureEight", "Reference", "Sine", "Waypoints", "make_reference", "reference_class", "reference_kinds",
    "Scenario", "Limits", "Unicycle",
]
