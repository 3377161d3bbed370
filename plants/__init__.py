"""The world every controller shares: unicycle, references, lane and scenarios.

Imports nothing else of lanebench.
"""

from plants.errors import ConfigError, LanebenchError, UnknownNameError
from plants.lane import Lane
from plants.references import REFERENCES, Circle, Ellipse, FigureEight, Reference, Sine, make_reference
from plants.scenario import Scenario
from plants.unicycle import Limits, Unicycle

__all__ = [
    "ConfigError", "LanebenchError", "UnknownNameError", "Lane", "REFERENCES", "Circle", "Ellipse",
    "FigureEight", "Reference", "Sine", "make_reference", "Scenario", "Limits", "Unicycle",
]
