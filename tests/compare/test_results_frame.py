"""lanebench.compare.load_results: a results folder as one DataFrame."""

import pandas as pd

from lanebench.compare import load_results, load_suite, run_suite
from suite_text import suite_toml

SWEEP = """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { offset = [-0.5, 0.5] }
"""


def test_load_results_is_the_summary_plus_case_replicate_and_draw(tmp_path):
    (tmp_path / "s.toml").write_text(suite_toml("s", SWEEP, horizon=0.1))
    records = run_suite(load_suite(str(tmp_path / "s.toml")), tmp_path / "out", jobs=1)
    df = load_results(tmp_path / "out")
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    pd.testing.assert_frame_equal(df[summary.columns], summary)
    assert df["run_id"].tolist() == [r["run_id"] for r in records]
    assert df["draw.offset"].tolist() == [r["draw"]["offset"] for r in records] == [-0.5, 0.5, -0.5, 0.5]
    assert df["case"].tolist() == [0, 1, 0, 1] and set(df["replicate"]) == {0}
