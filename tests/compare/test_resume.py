"""Durability: a sweep killed with SIGKILL at a random point and resumed equals an uninterrupted one."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lanebench.compare.runner import run_suite
from lanebench.compare.metrics import TIMING
from lanebench.compare.store import finished_ids, load_trace
from lanebench.compare.suite import load_suite
from suite_text import suite_toml

SUITE = suite_toml("resume", """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = 8, offset = [-0.8, 0.8], heading = [-0.3, 0.3], noise_scale = [0, 1] }
""", seed=5, horizon=0.3, defaults="lane_half_width = 0.2\nnoise_std = [0.01, 0.01, 0.01]\n")


def comparable(record):
    """A record without what legitimately differs between two executions (timing, provenance)."""
    rec = {k: v for k, v in record.items() if k != "provenance"}
    rec["metrics"] = {k: v for k, v in rec["metrics"].items() if k not in TIMING}
    return rec


def folder_state(out):
    runs = sorted((out / "runs").iterdir())
    traces = sorted((out / "traces").iterdir())
    records = {p.stem: comparable(json.loads(p.read_text())) for p in runs}  # every file parses: none corrupt
    arrays = {p.stem: load_trace(out, p.stem) for p in traces}
    return [p.name for p in runs], [p.name for p in traces], records, arrays


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    (root / "resume.toml").write_text(SUITE)
    run_suite(load_suite(str(root / "resume.toml")), root / "ref", jobs=1)
    return root


def test_sigkill_then_resume_equals_uninterrupted(reference, tmp_path):
    suite_file = reference / "resume.toml"
    total = len(load_suite(str(suite_file)).runs())
    kill_after = int(np.random.default_rng(20261212).integers(1, total - 1))  # the random point, reproducible
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "lanebench", "run", str(suite_file), "--out", str(out),
                             "--jobs", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group: SIGKILL hits the pool workers too
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "runs").glob("*.json"))) >= kill_after:  # glob of a missing folder is empty
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = finished_ids(out)
    assert 1 <= len(done_at_kill) < total, "the kill must land mid-sweep"
    mtimes = {rid: (out / "runs" / f"{rid}.json").stat().st_mtime_ns for rid in done_at_kill}

    records = run_suite(load_suite(str(suite_file)), out, jobs=2)
    assert len(records) == total
    # finished runs were kept, not rerun
    assert all((out / "runs" / f"{rid}.json").stat().st_mtime_ns == m for rid, m in mtimes.items())
    runs, traces, recs, arrays = folder_state(out)
    ref_runs, ref_traces, ref_recs, ref_arrays = folder_state(reference / "ref")
    assert runs == ref_runs and traces == ref_traces  # 0 lost, 0 duplicated, no stray temporaries
    assert recs == ref_recs
    for rid, arr in arrays.items():
        for key in arr:
            np.testing.assert_array_equal(arr[key], ref_arrays[rid][key])
    summary = (out / "summary.csv").read_text().splitlines()
    assert len(summary) == total + 1 and len(set(summary)) == total + 1


def test_resume_reruns_errors_and_ignores_broken_files(reference, tmp_path):
    import shutil
    out = tmp_path / "damaged"
    shutil.copytree(reference / "ref", out)
    ids = sorted(p.stem for p in (out / "runs").glob("*.json"))
    errored, broken, missing = ids[0], ids[1], ids[2]
    rec = json.loads((out / "runs" / f"{errored}.json").read_text())
    rec.update(status="error", metrics={})
    (out / "runs" / f"{errored}.json").write_text(json.dumps(rec))
    (out / "runs" / f"{broken}.json").write_text('{"run_id": "' + broken + '", "sta')  # a torn file
    (out / "runs" / f"{missing}.json").unlink()
    (out / "runs" / f".{missing}.json.123.tmp").write_text("{")  # what a killed writer leaves
    with pytest.warns(UserWarning, match="unreadable"):
        done = finished_ids(out)
    assert done == set(ids) - {errored, broken, missing}
    with pytest.warns(UserWarning, match="unreadable"):
        run_suite(load_suite(str(reference / "resume.toml")), out, jobs=1)
    assert folder_state(out)[:3] == folder_state(reference / "ref")[:3]


def test_fresh_reruns_everything(reference, tmp_path):
    import shutil
    out = tmp_path / "fresh"
    shutil.copytree(reference / "ref", out)
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    run_suite(load_suite(str(reference / "resume.toml")), out, jobs=1, fresh=True)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    assert before.keys() == after.keys() and all(after[k] != before[k] for k in before)
    assert folder_state(out)[:3] == folder_state(reference / "ref")[:3]


def test_ctrl_c_stops_cleanly_and_keeps_finished_runs(reference, tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "lanebench", "run", str(reference / "resume.toml"), "--out",
                             str(out), "--jobs", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and len(list((out / "runs").glob("*.json"))) < 2:
        time.sleep(0.01)
    if proc.poll() is not None:
        pytest.skip("the sweep finished before the interrupt could land")
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "finished runs are kept" in err
    done = finished_ids(out)
    assert len(done) >= 2
    ref = {rid: comparable(json.loads((reference / "ref" / "runs" / f"{rid}.json").read_text())) for rid in done}
    assert {rid: comparable(json.loads((out / "runs" / f"{rid}.json").read_text())) for rid in done} == ref
