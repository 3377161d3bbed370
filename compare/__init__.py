"""Compare controllers: the closed loop, metrics, suites, runner, result store and tables.

Imports ``lanebench.plants`` and ``lanebench.controllers``; nothing of lanebench imports it.
"""

from lanebench.compare.metrics import metrics
from lanebench.compare.runner import execute, run_suite
from lanebench.compare.simulate import Trace, simulate
from lanebench.compare.suite import RunSpec, Suite, SuiteError, load_suite

__all__ = ["metrics", "execute", "run_suite", "Trace", "simulate", "RunSpec", "Suite", "SuiteError", "load_suite",
           "load_results"]


def __getattr__(name: str):
    # load_results needs pandas: imported on first use, so that importing lanebench.compare stays light.
    if name == "load_results":
        from lanebench.compare.tables import load_results
        return load_results
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
