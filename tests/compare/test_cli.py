"""The command line through subprocess: run, list, table and every bad input of the suite format."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from suite_text import CONTROLLERS

from lanebench.compare.cli import main

SUITE = """
name = "tiny"
seeds = [0, 1]

[scenario_defaults]
horizon = 0.5
dt = 0.001
limits = { v_max = 6.04, w_max = 6.04 }

[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
lane_half_width = 0.2
x0 = [1.1, 0.2, 0.0]

""" + CONTROLLERS


def lanebench(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "lanebench", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    suite = folder / "tiny.toml"
    suite.write_text(SUITE)
    out = folder / "res"
    proc = lanebench("run", suite, "--out", out, "--jobs", "2")
    return proc, out, suite


def test_run_prints_the_table_and_writes_the_result_contract(finished):
    proc, out, _ = finished
    assert proc.returncode == 0, proc.stderr
    assert "| ellipse | lqr | 2 | 0 |" in proc.stdout and "| ellipse | lqr_20hz | 2 | 0 |" in proc.stdout
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    for col in ("run_id", "suite", "scenario", "controller", "seed", "violated", "time_outside", "max_excursion",
                "min_margin", "rms_pos", "final_pos", "J_quad", "J_paper", "updates", "reduction_pct",
                "min_interevent", "compute_p50_ms", "compute_p95_ms", "compute_total_s", "saturated_frac"):
        assert col in rows[0]
    periodic = [r for r in rows if r["controller"] == "lqr_20hz"]
    assert [int(r["updates"]) for r in periodic] == [10, 10]  # 0.5 s at 20 Hz, first sample at k = 0
    rec = json.loads((out / "runs" / f"{rows[0]['run_id']}.json").read_text())
    assert rec["status"] == "ok" and rec["controller"]["kind"] == "lqr" and rec["scenario"]["dt"] == 0.001
    assert rec["provenance"]["versions"]["numpy"] == np.__version__
    assert rec["traces"] == "decimated"  # the default: every 10th step at dt = 1 ms, plus the worst-margin step
    with np.load(out / "traces" / f"{rows[0]['run_id']}.npz") as tr:
        n = len(tr["step"])
        assert set(range(0, 501, 10)) <= set(tr["step"]) and n <= 52 and tr["step"][-1] == 500
        assert tr["t"].shape == (n,) and tr["x"].shape == (n, 3) and tr["x_ref"].shape == (n, 3)
        assert tr["u"].shape == (n - 1, 2) and tr["u_cmd"].shape == (n - 1, 2)
        assert np.unpackbits(tr["updated_bits"], count=500).sum() == int(rows[0]["updates"])


def test_rerun_skips_finished_runs_and_same_seed_is_bitwise_reproducible(finished, tmp_path):
    proc, out, suite = finished
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    again = lanebench("run", suite, "--out", out)
    assert again.returncode == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == before
    serial = lanebench("run", suite, "--out", tmp_path / "serial", "--jobs", "1", "--only", "lqr")
    assert serial.returncode == 0, serial.stderr
    rows = {r["run_id"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    for r in csv.DictReader(open(tmp_path / "serial" / "summary.csv")):
        assert r["J_quad"] == rows[r["run_id"]]["J_quad"] and r["min_margin"] == rows[r["run_id"]]["min_margin"]


@pytest.mark.parametrize("fmt, marker", [("md", "| scenario |"), ("csv", "scenario,controller"),
                                         ("latex", r"\toprule")])
def test_table_formats(finished, fmt, marker):
    _, out, _ = finished
    proc = lanebench("table", out, "--format", fmt, "--metrics", "updates", "J_quad")
    assert proc.returncode == 0 and marker in proc.stdout
    assert "J" in proc.stdout and "updates" in proc.stdout


def test_options_are_checked_before_anything_is_printed_or_written(finished, tmp_path, capsys):
    _, out, suite = finished
    for args, says in ((["table", out, "--stats", "--baseline", "nope"], "'nope'"),
                       (["table", out, "--baseline", "lqr"], "needs --stats"),
                       (["table", out, "--metrics", "nope"], "'nope'"),
                       (["table", out, "--stats", "--metrics", "nope"], "'nope'"),
                       (["report", out, "--baseline", "nope", "--dest", tmp_path / "r.md"], "'nope'"),
                       (["run", suite, "--out", tmp_path / "o", "--only", "nope"], "'nope'")):
        assert main([str(a) for a in args]) == 2
        printed = capsys.readouterr()
        assert printed.out == "" and len(printed.err.strip().splitlines()) == 1 and says in printed.err, printed
    assert not (tmp_path / "r.md").exists() and not (tmp_path / "o").exists()


def test_list_shows_controllers_references_and_suites():
    proc = lanebench("list")
    assert proc.returncode == 0
    assert "lqr" in proc.stdout and "builtin" in proc.stdout and "ok" in proc.stdout
    assert "figure_eight" in proc.stdout and "paper" in proc.stdout


BAD = [
    ('lane_half_width = 0.2', 'lane_half_widht = 0.2', "lane_half_widht"),
    ('lane_half_width = 0.2', 'lane_half_width = "wide"', "lane_half_width"),
    ('lane_half_width = 0.2', 'lane_half_width = -0.2', "lane_half_width"),
    ('lane_half_width = 0.2', 'lane_half_width = 0.0', "lane_half_width"),
    ('dt = 0.001', 'dt = 0.0', "dt"),
    ('horizon = 0.5', 'horizon = 0.5005', "horizon"),
    ('x0 = [1.1, 0.2, 0.0]', 'x0 = [1.1, 0.2]', "x0"),
    ('x0 = [1.1, 0.2, 0.0]', 'x0 = [1.6, 0.2, 0.0]', "x0"),
    ('kind = "lqr"\n[', 'kind = "lqrr"\n[', "kind"),
    ('kind = "ellipse"', 'kind = "elipse"', "reference"),
    ('r1 = 1.3', 'r1 = nan', "r1"),
    ('x0 = [1.1, 0.2, 0.0]', 'x0 = [1.1, inf, 0.0]', "x0"),
    ('kind = "lqr"\n[', 'kind = "lqr"\nQ = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]\n[', "Q"),
    ('kind = "lqr"\n[', 'kind = "lqr"\nR = [[1, 0], [0, 0]]\n[', "R"),
    ('seeds = [0, 1]', 'seeds = "many"', "seeds"),
    ('kind = "lqr"\n[', 'kind = "cbf_qp"\nlookahead = 0.2\n[', "lookahead"),  # not below r_hw = 0.2
]


@pytest.mark.parametrize("old, new, field", BAD, ids=[b[2] + str(i) for i, b in enumerate(BAD)])
def test_bad_suite_exits_2_with_one_line_naming_file_field_and_value(tmp_path, old, new, field):
    assert old in SUITE
    path = tmp_path / "bad.toml"
    path.write_text(SUITE.replace(old, new, 1))
    proc = lanebench("run", path, "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert str(path) in lines[0] and field in lines[0]
    assert not (tmp_path / "out").exists()


def test_unknown_suite_name_and_missing_folder_exit_2(tmp_path):
    proc = lanebench("run", "papr")
    assert proc.returncode == 2 and "did you mean 'paper'" in proc.stderr
    proc = lanebench("table", tmp_path / "nothing")
    assert proc.returncode == 2 and "summary.csv" in proc.stderr
