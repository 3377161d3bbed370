"""Trace levels (full | decimated | none): what is stored, that results do not depend on it, resume and
integrity at every level, and what plot and report do with each."""

import dataclasses
import json
import re

import numpy as np
import pytest

from lanebench.compare import plots
from lanebench.compare.cli import main
from lanebench.compare.metrics import TIMING
from lanebench.compare.runner import run_one, run_suite
from lanebench.compare.store import (TRACE_LEVELS, DamagedRunError, NoTraceError, decimate, finished_records,
                                     load_trace, sample_steps, trace_path, update_flags)
from lanebench.compare.suite import SuiteError, load_suite
from lanebench.compare.tables import load_results
from lanebench.plants import Scenario
from suite_text import PAPER_START, suite_toml

# The paper's start (1.1, 0.2, 0): lqr leaves the lane within 2 s, so the worst-margin
# and first-violation steps are exercised; lqr_20hz updates every 50th step.
SUITE = suite_toml("traces", PAPER_START, seeds=2, horizon=2.0, defaults="lane_half_width = 0.2\nnoise_std = [0.01, 0.01, 0.01]\n")


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """The suite run serially once per trace level: level -> (folder, records)."""
    root = tmp_path_factory.mktemp("traces")
    (root / "traces.toml").write_text(SUITE)
    return root / "traces.toml", {level: (root / level, run_suite(load_suite(str(root / "traces.toml"), traces=level),
                                                                  root / level, jobs=1))
                                  for level in TRACE_LEVELS}


def comparable(record):
    """What must not depend on the trace level: everything but provenance, timing and the trace fields."""
    rec = {k: v for k, v in record.items() if k not in ("provenance", "traces", "trace_bytes", "trace_sha256")}
    rec["metrics"] = {k: v for k, v in rec["metrics"].items() if k not in TIMING}
    return rec


def test_results_and_run_ids_do_not_depend_on_the_trace_level(folders):
    _, by_level = folders
    full = [comparable(r) for r in by_level["full"][1]]
    assert any(r["metrics"]["violated"] for r in full) and len(full) == 4
    for level in ("decimated", "none"):
        out, records = by_level[level]
        assert [comparable(r) for r in records] == full
        assert [r["traces"] for r in records] == [level] * 4
        summary, base = load_results(out), load_results(by_level["full"][0])
        keep = [c for c in summary.columns if c not in TIMING]
        assert len(summary) == 4 and summary[keep].equals(base[keep])
    assert not list((by_level["none"][0] / "traces").glob("*"))


def test_a_decimated_trace_is_the_full_one_at_its_steps(folders):
    """Against the full trace and margins computed here on every step: the kept steps are every 10th
    (dt = 1 ms), the last, the step of the smallest margin and the first step outside the lane."""
    _, by_level = folders
    (full_out, records), (dec_out, _) = by_level["full"], by_level["decimated"]
    for record in records:
        full, dec = load_trace(full_out, record["run_id"]), load_trace(dec_out, record["run_id"])
        margins = Scenario.from_spec(record["scenario"]).lane.margins(full["x"])
        expected = set(range(0, 2001, 10)) | {2000, int(np.argmin(margins))}
        if (margins < 0).any():
            expected.add(int(np.flatnonzero(margins < 0)[0]))
        assert list(dec["step"]) == sorted(expected)
        for name in ("t", "x", "x_ref"):
            np.testing.assert_array_equal(dec[name], full[name][dec["step"]])
        for name in ("u", "u_cmd"):
            np.testing.assert_array_equal(dec[name], full[name][dec["step"][:-1]])
        np.testing.assert_array_equal(update_flags(dec), full["updated"])
        np.testing.assert_array_equal(sample_steps(full), np.arange(2001))
        assert trace_path(dec_out, record["run_id"]).stat().st_size < trace_path(full_out, record["run_id"]).stat().st_size / 8


def test_the_worst_step_between_two_other_samples_is_found():
    """A hand-built run moving 1 cm per step (dt = 1 ms, regular samples every 10 steps). (a) A margin
    h = 0.5 + 0.01 |k - 73| m: the blocks from steps 70 and 80 are the only ones whose start margin minus
    their reach (0.53 - 0.09, 0.57 - 0.09) is not above the minimum 0.5, so margins are computed at the 11
    samples and their 20 steps only. (b) A one-step dip at 73 faster than the robot moves (not 1-Lipschitz): no block qualifies
    and every step is searched."""
    N = 100
    k = np.arange(N + 1)
    trace = type("T", (), {"t": k * 1e-3, "x": np.column_stack([0.01 * k, 0 * k, 0 * k]), "x_ref": np.zeros((N + 1, 3)),
                           "u": np.zeros((N, 2)), "u_cmd": np.zeros((N, 2)), "updated": np.zeros(N, bool)})()
    for h, calls in ((0.5 + 0.01 * np.abs(k - 73), [11, 20]), (np.where(k == 73, 0.3, 0.5 + 0.01 * np.abs(k - 40)),
                                                               [11, 0, 101])):
        sizes = []
        arrays = decimate(trace, 1e-3, lambda idx: sizes.append(len(idx)) or h[idx], h.min(), float("nan"))
        assert list(arrays["step"]) == sorted(set(range(0, 101, 10)) | {73}) and sizes == calls


def test_every_level_is_a_finished_run_and_a_damaged_decimated_trace_is_caught(folders, tmp_path):
    _, by_level = folders
    for level, (out, records) in by_level.items():
        assert set(finished_records(out)) == {r["run_id"] for r in records}
    out, records = by_level["none"]
    with pytest.raises(NoTraceError, match=f"--traces decimated --only {records[0]['run_id']}"):
        load_trace(out, records[0]["run_id"])
    src, records = by_level["decimated"]
    rid = records[0]["run_id"]
    record = json.loads((src / "runs" / f"{rid}.json").read_text())
    data = bytearray(trace_path(src, rid).read_bytes())
    data[-30] ^= 1  # same size, different bytes: only the SHA-256 can tell
    (tmp_path / "traces").mkdir()
    (tmp_path / "traces" / f"{rid}.npz").write_bytes(bytes(data))
    with pytest.raises(DamagedRunError, match="SHA-256"):
        load_trace(tmp_path, rid, record)


def test_a_run_with_less_trace_than_asked_for_is_rerun_and_one_with_more_is_kept(folders, tmp_path):
    suite_path, by_level = folders
    out = tmp_path / "out"
    lines = []
    first = run_suite(load_suite(str(suite_path), traces="none"), out, jobs=1)
    second = run_suite(load_suite(str(suite_path), traces="full"), out, jobs=1, notify=lines.append)
    assert lines == ["rerunning 4 finished runs stored with less trace than traces = 'full' asks for (none: 4); "
                     "their results do not change"]
    assert [comparable(r) for r in second] == [comparable(r) for r in first]
    assert [r["traces"] for r in second] == ["full"] * 4
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    kept = run_suite(load_suite(str(suite_path), traces="decimated"), out, jobs=1, notify=lines.append)
    assert len(lines) == 1 and {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == before
    assert [r["traces"] for r in kept] == ["full"] * 4


def test_the_stored_trace_level_does_not_change_run_one():
    """run_one returns the full trace whatever the level (metrics and the golden file read it)."""
    spec = load_suite("paper").runs()[0]
    spec = dataclasses.replace(spec, scenario={**spec.scenario, "horizon": 0.05}, traces="none")
    record, trace = run_one(spec)
    assert record["traces"] == "none" and len(trace.t) == 51


def test_bad_trace_levels_are_one_line_naming_file_field_and_value(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('traces = "some"\n' + SUITE)
    with pytest.raises(SuiteError, match=rf"{path}: field 'traces' = 'some': must be one of 'full', 'decimated'"):
        load_suite(str(path))
    assert main(["run", str(tmp_path / "bad.toml"), "--traces", "full", "--only", "nothing"]) == 2  # option wins
    assert "no controller, scenario or run id 'nothing'" in capsys.readouterr().err
    assert main(["run", str(path), "--traces", "partial", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == (f"lanebench: error: {path}: field '--traces' = 'partial': must be one of "
                                       "'full', 'decimated', 'none'\n")


def test_the_disk_bound_follows_the_level(folders):
    suite_path, by_level = folders
    bound = {level: load_suite(str(suite_path), traces=level).work.trace_bytes for level in TRACE_LEVELS}
    assert bound["none"] == 0 and bound["full"] == 4 * 2000 * 89
    stored = {level: sum(p.stat().st_size for p in (out / "traces").glob("*.npz")) for level, (out, _) in by_level.items()}
    assert stored["decimated"] <= bound["decimated"] + 4 * 2000  # + the NPZ headers (a few hundred bytes per array)
    assert stored["full"] <= bound["full"] + 4 * 2000


def test_plots_of_a_decimated_run_show_its_exact_worst_excursion(folders, tmp_path):
    _, by_level = folders
    out, records = by_level["decimated"]
    record = next(r for r in records if r["metrics"]["violated"])
    paths = plots.plot_run(out, record["run_id"], tmp_path, ("png",))
    assert sorted(p.stem for p in paths) == ["events", "inputs", "states", "trajectory"]
    rec, trace = plots.load_run(out, record["run_id"])
    labels = [t.get_text() for t in plots.trajectory_figure(rec, trace).legends[0].get_texts()]
    assert f"max excursion {record['metrics']['max_excursion'] * 100:.3g} cm" in " ".join(labels)
    events = plots.events_figure(rec, trace)
    assert events.axes[0].lines[0].get_ydata()[-1] == record["metrics"]["updates"]
    assert plots.animate_run(out, record["run_id"], tmp_path, frames=5).is_file()


def test_without_traces_plot_and_report_say_which_runs_and_how(folders, tmp_path, capsys):
    _, by_level = folders
    out, records = by_level["none"]
    rid = records[0]["run_id"]
    assert main(["plot", str(out), "--run", rid, "--dest", str(tmp_path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and f"run {rid} has no trace" in err[0] and "--traces decimated" in err[0]
    assert main(["plot", str(out), "--overlay", "ellipse", "--dest", str(tmp_path)]) == 2
    assert "have no stored trace (lqr, lqr_20hz)" in capsys.readouterr().err
    assert main(["plot", str(out), "--dest", str(tmp_path), "--format", "png"]) == 0  # the Pareto plot needs none
    captured = capsys.readouterr()
    assert captured.out.split() == [str(tmp_path / "pareto.png")]
    assert "margin figure not drawn: 4 runs" in captured.err and "--traces decimated" in captured.err
    assert main(["report", str(out)]) == 0
    assert "No margin figure" in (out / "report.md").read_text()


def test_the_report_reproduces_the_trace_option(tmp_path, capsys):
    (tmp_path / "traces.toml").write_text(SUITE)
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "traces.toml"), "--out", str(out), "--jobs", "1", "--only", "lqr",
                 "--traces", "none"]) == 0
    assert main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert f"lanebench run {tmp_path / 'traces.toml'} --out {out} --traces none --only lqr" in text
    assert re.search(rf"No margin figure.*--out {out} --traces decimated --only \w+ \w+ \(or --traces full", text)
