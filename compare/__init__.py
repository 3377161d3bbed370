"""Compare controllers: the closed loop, metrics, suites, runner, result store and tables.

Imports ``plants`` and ``controllers``; nothing imports it.
"""

from compare.metrics import metrics
from compare.runner import execute, run_suite
from compare.simulate import Trace, simulate
from compare.suite import RunSpec, Suite, SuiteError, load_suite

__all__ = ["metrics", "execute", "run_suite", "Trace", "simulate", "RunSpec", "Suite", "SuiteError", "load_suite"]
