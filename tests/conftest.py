"""Test-wide settings: one BLAS thread (set before numpy loads), as the runner's workers use.

On 2 cores a multi-threaded BLAS makes each small Riccati solve of the LQR gain schedule
tens of times slower, and it changes results in the last bits between serial and pooled runs.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
