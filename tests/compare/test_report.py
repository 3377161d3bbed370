"""lanebench report: one Markdown file whose command reproduces the results."""

import shlex

import pandas as pd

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


def test_table_stats_latex_marks_best(tmp_path, capsys):
    suite = tmp_path / "rep.toml"
    suite.write_text(SUITE)
    out = tmp_path / "out"
    assert cli.main(["run", str(suite), "--out", str(out), "--jobs", "1"]) == 0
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
