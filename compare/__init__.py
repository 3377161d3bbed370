"""Compare controllers: the closed loop, metrics, suites, runner, result store and tables.

Imports ``plants`` and ``controllers``; nothing imports it.
"""

import os
import sys

# Before numpy loads (the ``lanebench`` command imports this first): one BLAS thread. The loop solves
# 3x3 problems, where OpenBLAS threads only add latency, badly so on a loaded 2-core machine
# (a 1 s run took 1.8 s instead of 0.2 s); and the thread count changes results in the last bits,
# so serial runs match pool and Dask workers (always single-threaded) only with one thread here too.
# An explicit setting by the user wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
BLAS_SINGLE_THREADED = "numpy" not in sys.modules or os.environ["OPENBLAS_NUM_THREADS"] == "1"

from compare.metrics import metrics
from compare.runner import execute, run_suite
from compare.simulate import Trace, simulate
from compare.suite import RunSpec, Suite, SuiteError, load_suite

__all__ = ["metrics", "execute", "run_suite", "Trace", "simulate", "RunSpec", "Suite", "SuiteError", "load_suite"]
