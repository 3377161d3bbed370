"""lanebench: safe lane-following controllers for a unicycle robot, compared on one shared plant.

Subpackages (one-way data flow): ``lanebench.plants`` (the world) <- ``lanebench.controllers``
<- ``lanebench.compare`` (closed loop, metrics, suites, runner, store, tables, CLI).
"""

import os
from importlib import metadata

# Before numpy loads (every subpackage imports this module first): one BLAS thread. The loop solves
# 3x3 problems, where OpenBLAS threads only add latency, badly so on a loaded 2-core machine
# (a 1 s run took 1.8 s instead of 0.2 s); and the thread count changes results in the last bits,
# so serial runs match pool and Dask workers (always single-threaded) only with one thread here too.
# An explicit setting by the user wins here; the runner's workers always get these values.
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
for _key, _value in SINGLE_THREAD_ENV.items():
    os.environ.setdefault(_key, _value)
import sys  # noqa: E402

BLAS_SINGLE_THREADED = "numpy" not in sys.modules or os.environ["OPENBLAS_NUM_THREADS"] == "1"

try:
    __version__ = metadata.version("lanebench")
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__", "BLAS_SINGLE_THREADED", "SINGLE_THREAD_ENV"]
