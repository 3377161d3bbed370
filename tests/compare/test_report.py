"""lanebench report: one Markdown file whose command reproduces the results."""

import json
import shlex

import pandas as pd
import pytest

from lanebench.compare import cli, provenance
from lanebench.compare.metrics import TIMING
from suite_text import suite_toml

SUITE = suite_toml("rep", """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse" }
sweep = { offset = [-0.5, 0.0, 0.5] }
""", seed=1, horizon=0.3)


def test_report_has_tables_figures_provenance_and_a_working_command(tmp_path, capsys):
    suite = tmp_path / "rep.toml"
    suite.write_text(SUITE)
    out = tmp_path / "out"
    assert cli.main(["run", str(suite), "--out", str(out), "--jobs", "1"]) == 0
    assert cli.main(["report", str(out), "--baseline", "lqr"]) == 0
    text = (out / "report.md").read_text()
    for heading in ("## Safety", "## Tracking, cost and resources", "## Paired comparison against `lqr`",
                    "## Figures", "## Provenance", "## Reproduce"):
        assert heading in text
    assert "| ellipse | lqr | 3 |" in text  # n = 3 runs summarised per cell
    for fig in ("figures/margin.png", "figures/pareto.png", "figures/margin.pdf"):
        assert fig in text and (out / fig).is_file()
    # paper style: 3.5 in at 300 dpi (bbox_inches="tight" trims or grows it a little), captions in the report
    width = int.from_bytes((out / "figures/margin.png").read_bytes()[16:20], "big")
    assert 900 < width < 1200, width
    assert "*Lateral margin r_hw - |d| on the geometric lane over time per controller" in text
    sha = json.loads((out / "invocation.json").read_text())["suite_sha256"]
    assert "## How to cite" in text and f"suite `rep.toml` (file SHA-256 `{sha}`)" in text
    assert "runs: 6 (ok: 6)" in text
    source = provenance.lanebench_fingerprint()["source_sha256"]
    assert f"- lanebench sources (SHA-256 in the code fingerprint) `{source}`: 6 runs" in text
    command = text.split("```sh\n")[1].splitlines()[0]
    argv = shlex.split(command)
    assert argv[:2] == ["lanebench", "run"]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    capsys.readouterr()
    assert cli.main(argv[1:]) == 0
    cols = lambda d: pd.read_csv(d / "summary.csv").drop(columns=sorted(TIMING))  # noqa: E731
    pd.testing.assert_frame_equal(cols(out), cols(tmp_path / "again"))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The SUITE run once into a results folder (for the table tests)."""
    root = tmp_path_factory.mktemp("rep")
    (root / "rep.toml").write_text(SUITE)
    assert cli.main(["run", str(root / "rep.toml"), "--out", str(root / "out"), "--jobs", "1"]) == 0
    return root / "out"


def test_table_stats_latex_marks_best(finished, capsys):
    out = finished
    capsys.readouterr()
    assert cli.main(["table", str(out), "--stats", "--format", "latex", "--metrics", "updates"]) == 0
    tex = capsys.readouterr().out
    # lqr_20hz updates 6 times in 0.3 s (at 0, 0.05, ..., 0.25 s), lqr every step (300): the fewer wins
    assert r"\textbf{6 [6, 6]}" in tex and r"300 [300, 300]" in tex


def test_every_invocation_is_recorded_and_the_commands_reproduce_every_row(tmp_path, capsys):
    suite = tmp_path / "rep.toml"
    suite.write_text(SUITE)
    out = tmp_path / "out"
    assert cli.main(["run", str(suite), "--out", str(out), "--jobs", "1", "--only", "lqr"]) == 0
    assert cli.main(["run", str(suite), "--out", str(out), "--jobs", "1", "--only", "lqr_20hz", "--seeds", "2"]) == 0
    assert cli.main(["report", str(out), "--baseline", "lqr"]) == 0
    text = (out / "report.md").read_text()
    commands = [line for line in text.split("## Reproduce")[1].splitlines() if line.startswith("lanebench run")]
    assert len(commands) == 2 and "--only lqr" in commands[0] and "--seeds 2 --only lqr_20hz" in commands[1]
    for command in commands:
        argv = shlex.split(command)
        argv[argv.index("--out") + 1] = str(tmp_path / "again")
        assert cli.main(argv[1:]) == 0
    capsys.readouterr()
    cols = lambda d: (pd.read_csv(d / "summary.csv").drop(columns=sorted(TIMING))  # noqa: E731
                      .sort_values("run_id").reset_index(drop=True))
    assert len(cols(out)) == 3 + 3 * 2  # lqr: 3 offsets x 1 seed; lqr_20hz: 3 offsets x 2 seeds
    pd.testing.assert_frame_equal(cols(out), cols(tmp_path / "again"))


def test_stats_csv_is_numbers_that_round_trip_through_pandas(finished, capsys):
    import io

    import numpy as np

    from lanebench.compare import stats
    from lanebench.compare.tables import COMPARISON_NOTE, load_summary
    out = finished
    capsys.readouterr()
    metrics = ["violated", "updates", "J_quad"]
    assert cli.main(["table", str(out), "--stats", "--format", "csv", "--metrics", *metrics]) == 0
    got = pd.read_csv(io.StringIO(capsys.readouterr().out))
    want = stats.describe(load_summary(out), metrics)
    for m in ("updates", "J_quad"):
        cols = [f"{m}_{s}" for s in ("mean", "ci_lo", "ci_hi", "median", "n")]
        assert all(np.issubdtype(got[c].dtype, np.number) for c in cols)
        np.testing.assert_allclose(got[cols].to_numpy(float), want[cols].to_numpy(float), rtol=1e-15)
    assert list(got.loc[got["controller"] == "lqr_20hz", "updates_median"]) == [6.0]  # 0.3 s at 20 Hz
    assert list(got["updates_n"]) == [3, 3]
    assert [c for c in got.columns if "violat" in c] == ["violations", "violation_rate", "violation_lo",
                                                          "violation_hi"]  # once
    assert cli.main(["table", str(out), "--stats", "--format", "csv", "--baseline", "lqr"]) == 0
    pairs = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert list(pairs["metric"])[0] == "violated" and pairs["test"].iloc[0] == "McNemar exact"
    assert np.issubdtype(pairs["p_bh"].dtype, np.number)
    assert cli.main(["table", str(out), "--stats", "--baseline", "lqr"]) == 0
    assert "Benjamini-Hochberg adjusted over the 9 tests" in capsys.readouterr().out  # violated + 8 defaults
    assert cli.main(["table", str(out)]) == 0
    assert capsys.readouterr().out.rstrip().endswith(COMPARISON_NOTE)
