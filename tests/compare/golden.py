"""Stored reference results that every throughput change must reproduce (issue 14).

The first two random draws of each scenario of the shipped robustness suite, shortened to
``HORIZON`` seconds, for every controller row of that suite: per run, the status, every non-timing
metric, the update and applied steps (sha256 of the bool arrays) and the true states and held inputs
every ``STRIDE`` steps plus the last ones. ``python tests/compare/golden.py`` rewrites
``tests/data/golden.npz`` from the code as it is: do that only for an intended change of results,
and say so in the commit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
from pathlib import Path

import numpy as np

from lanebench.compare.metrics import TIMING
from lanebench.compare.runner import run_one
from lanebench.compare.suite import load_suite

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden.npz"
HORIZON = 5.0  # [s]
DRAWS = 3  # per scenario
STRIDE = 50  # states and inputs kept every STRIDE steps


def golden_runs():
    """The runs: (run key, RunSpec), in suite order."""
    suite = load_suite("robustness")
    return [(f"{spec.scenario_id}/{spec.controller_id}/{spec.case}",
             dataclasses.replace(spec, scenario={**spec.scenario, "horizon": HORIZON}))
            for spec in suite.runs() if spec.case < DRAWS]


def digest(spec) -> dict[str, np.ndarray]:
    """What the golden file keeps of one run, as arrays named by field."""
    record, trace = run_one(spec)
    names = sorted(k for k, v in record["metrics"].items() if k not in TIMING and v is not None)
    out = {"status": np.array(record["status"]), "metric_names": np.array(names),
           "metrics": np.array([float(record["metrics"][k]) for k in names]),
           "updated": np.array(hashlib.sha256(np.packbits(trace.updated).tobytes()).hexdigest()),
           "applied": np.array(hashlib.sha256(np.packbits(trace.applied).tobytes()).hexdigest()),
           "x": np.vstack([trace.x[::STRIDE], trace.x[-1:]]),
           "u": np.vstack([trace.u[::STRIDE], trace.u[-1:]])}
    return out


def write() -> None:
    arrays = {}
    for key, spec in golden_runs():
        for field, value in digest(spec).items():
            arrays[f"{key}:{field}"] = value
    np.savez(GOLDEN, **arrays)


if __name__ == "__main__":
    write()
    sys.stdout.write(f"wrote {GOLDEN}\n")
