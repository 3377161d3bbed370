"""The world every controller shares: unicycle, references, lane and scenarios.

Imports nothing else of lanebench.
"""

from lanebench.plants.errors import ConfigError, LanebenchError, UnknownNameError
from lanebench.plants.lane import Lane
from lanebench.plants.references import REFERENCES, Circle, Ellipse, FigureEight, Reference, Sine, make_reference
from lanebench.plants.scenario import Scenario
from lanebench.plants.unicycle import Limits, Unicycle

__all__ = [
    "ConfigError", "LanebenchError", "UnknownNameError", "Lane", "REFERENCES", "Circle", "Ellipse",
    "FigureEight", "Reference", "Sine", "make_reference", "Scenario", "Limits", "Unicycle",
]
