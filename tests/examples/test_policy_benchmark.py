"""examples/policy_benchmark.py runs end to end (tiny: 2 rollouts, 0.5 s runs) and its fitted policy tracks
like the lqr it was fitted on."""

import os
import sys
from pathlib import Path

import pytest

if os.environ.get("CI"):
    import gymnasium  # noqa: F401  (the extra is part of CI's install: fail loudly, never skip there)
else:
    pytest.importorskip("gymnasium", reason='the gym extra is not installed: pip install -e ".[gym]"')
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
sys.path.insert(0, str(EXAMPLES))

import policy_benchmark  # noqa: E402

from lanebench.compare.tables import load_summary  # noqa: E402


def test_example_fits_and_benchmarks_the_policy(tmp_path, capsys):
    assert policy_benchmark.main(["--out", str(tmp_path), "--jobs", "1", "--episodes", "2", "--horizon", "0.5"]) == 0
    summary = load_summary(tmp_path).set_index(["scenario", "controller"])
    assert set(summary["status"]) == {"ok"} and len(summary) == 5 * (1 + 6)  # 5 rows: paper once, 6 random starts
    for row in ("lqr", "lqr_20hz"):  # the fit is close to lqr's law: the same cost to 1 %
        fitted = "fitted" + row[3:]
        lqr_cost = summary.loc[("paper", row), "J_quad"]
        assert summary.loc[("paper", fitted), "J_quad"] == pytest.approx(lqr_cost, rel=1e-2)
    assert "| paper | fitted_20hz |" in capsys.readouterr().out
