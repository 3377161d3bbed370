"""Results stay what they were: the golden runs (tests/compare/golden.py) against tests/data/golden.npz.

Status, metric set and the steps of every update and applied input must match exactly; metrics,
sampled states and inputs to 1e-9 (absolute, and relative for metrics). A change that only reorders
floating-point work (e.g. a QP skipped where its answer is known exactly) moves the last bits; any
change of behaviour moves far more than that.
"""

import numpy as np
import pytest

from golden import GOLDEN, digest, golden_runs

TOL = 1e-9
STORED = np.load(GOLDEN)
RUNS = golden_runs()


def test_golden_file_covers_every_run():
    keys = {k.rsplit(":", 1)[0] for k in STORED.files}
    assert keys == {key for key, _ in RUNS}


@pytest.mark.parametrize("key,spec", RUNS, ids=[key for key, _ in RUNS])
def test_run_matches_golden(key, spec):
    now = digest(spec)
    for field in ("status", "metric_names", "updated", "applied"):
        assert (now[field] == STORED[f"{key}:{field}"]).all(), field
    np.testing.assert_allclose(now["metrics"], STORED[f"{key}:metrics"], rtol=TOL, atol=TOL, equal_nan=True)
    for field in ("x", "u"):
        np.testing.assert_allclose(now[field], STORED[f"{key}:{field}"], rtol=0, atol=TOL, err_msg=field)
