"""Durability: a sweep killed with SIGKILL at a random point and resumed equals an uninterrupted one."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lanebench.compare.runner import run_suite
from lanebench.compare.metrics import TIMING
from lanebench.compare.store import FolderBusyError, finished_ids, folder_lock, load_trace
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


def _wait_until_unlocked(out: Path, timeout: float = 30.0) -> None:
    """Until the folder's lock is free: SIGKILLed pool workers hold it until the kernel has ended them."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with folder_lock(out):
                return
        except FolderBusyError:
            time.sleep(0.01)
    raise AssertionError(f"{out} still locked {timeout} s after SIGKILL")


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
    _wait_until_unlocked(out)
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


@pytest.mark.parametrize("damage", ["latin1", "json_list", "json_string", "no_run_id"])
def test_a_damaged_record_is_rerun(damage, reference, tmp_path):
    import shutil
    out = tmp_path / "rec"
    shutil.copytree(reference / "ref", out)
    victim = sorted((out / "runs").glob("*.json"))[0]
    victim.write_bytes({"latin1": '{"run_id": "caf\xe9"}'.encode("latin-1"), "json_list": b"[1, 2]",
                        "json_string": b'"ok"', "no_run_id": b'{"status": "ok"}'}[damage])
    with pytest.warns(UserWarning, match=f"{victim.name}: unreadable run record skipped"):
        assert victim.stem not in finished_ids(out)
        run_suite(load_suite(str(reference / "resume.toml")), out, jobs=1)
    assert folder_state(out)[:3] == folder_state(reference / "ref")[:3]


@pytest.mark.parametrize("damage", ["truncated", "garbage_same_size", "deleted"])
def test_a_damaged_trace_is_detected(damage, reference, tmp_path):
    import shutil
    from lanebench.compare.store import DamagedRunError, trace_path
    out = tmp_path / "tr"
    shutil.copytree(reference / "ref", out)
    rid = sorted(p.stem for p in (out / "runs").glob("*.json"))[0]
    path = trace_path(out, rid)
    data = path.read_bytes()
    record = json.loads((out / "runs" / f"{rid}.json").read_text())
    assert record["trace_bytes"] == len(data)  # the checksum stored with the record is the file's
    import hashlib
    assert record["trace_sha256"] == hashlib.sha256(data).hexdigest()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage_same_size":
        path.write_bytes(bytes(len(data)))
    else:
        path.unlink()
    with pytest.raises(DamagedRunError, match=f"run {rid}: damaged trace"):
        load_trace(out, rid)
    if damage != "garbage_same_size":  # size differs: a resume reruns it (same size: found when read)
        assert rid not in finished_ids(out)
        run_suite(load_suite(str(reference / "resume.toml")), out, jobs=1)
        assert folder_state(out)[:3] == folder_state(reference / "ref")[:3]


def test_plot_and_report_name_and_skip_a_damaged_trace(reference, tmp_path, capsys):
    import shutil
    from lanebench.compare.cli import main
    from lanebench.compare.store import trace_path
    out = tmp_path / "pl"
    shutil.copytree(reference / "ref", out)
    rid = sorted(p.stem for p in (out / "runs").glob("*.json"))[0]
    trace_path(out, rid).write_bytes(b"garbage")
    assert main(["plot", str(out), "--format", "png"]) == 0
    err = capsys.readouterr().err
    assert f"lanebench: warning: run {rid}: damaged trace" in err
    assert main(["report", str(out)]) == 0
    assert f"run {rid}: damaged trace" in capsys.readouterr().err
    assert main(["plot", str(out), "--run", rid]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"lanebench: error: run {rid}: damaged trace {trace_path(out, rid)} (its SHA-256 differs from the "
        "record's trace_sha256); "
        "rerun the suite into this folder to redo it"]


def test_a_second_writer_is_refused_while_the_lock_is_held_and_admitted_after_a_kill(reference, tmp_path, capsys):
    import shutil
    from lanebench.compare.cli import main
    out = tmp_path / "locked"
    shutil.copytree(reference / "ref", out)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\n"
                               "from lanebench.compare.store import folder_lock\n"
                               f"with folder_lock({str(out)!r}, 'test holder'):\n"
                               "    print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for argv in (["run", str(reference / "resume.toml"), "--out", str(out), "--jobs", "1"],
                     ["falsify", str(reference / "resume.toml"), "--out", str(out)]):
            before = sorted(p.name for p in out.iterdir())
            assert main(argv) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"{out}: results folder in use by pid {holder.pid} (test holder)" in err[0], err
            assert sorted(p.name for p in out.iterdir()) == before  # nothing written, invocation.json included
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert main(["run", str(reference / "resume.toml"), "--out", str(out), "--jobs", "1"]) == 0  # lock freed by the kill


def test_another_suites_results_are_not_mixed_in_without_mix(reference, tmp_path, capsys):
    import shutil
    from lanebench.compare.cli import main
    out = tmp_path / "mixed"
    shutil.copytree(reference / "ref", out)
    other = tmp_path / "other.toml"
    other.write_text((reference / "resume.toml").read_text().replace('name = "resume"', 'name = "other"'))
    n = len(list((out / "runs").glob("*.json")))
    assert main(["run", str(other), "--out", str(out), "--jobs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lanebench: error: {out}: holds {n} runs of suite 'resume', not 'other'; give another --out, "
                   "or --mix to add this suite's runs to them"]
    assert main(["run", str(other), "--out", str(out), "--jobs", "1", "--mix"]) == 0
    assert len(list((out / "runs").glob("*.json"))) == n  # run ids do not hash the suite's name: the same runs


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as fh:
        return [int(c) for c in fh.read().split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal: Linux")
def test_pool_workers_exit_when_their_parent_is_killed_alone(tmp_path):
    slow = tmp_path / "slow.toml"
    slow.write_text(suite_toml("slow", '\n[[scenarios]]\nid = "e"\n'
                               'reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }\n'
                               'x0 = [1.1, 0.2, 0.0]\n', seeds=40, horizon=5.0))
    proc = subprocess.Popen([sys.executable, "-m", "lanebench", "run", str(slow), "--out", str(tmp_path / "o"),
                             "--jobs", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(_children(proc.pid)) < 2:  # the pool's workers have started
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert len(workers) >= 2 and proc.poll() is None
    proc.send_signal(signal.SIGKILL)  # the parent alone: its workers are not signalled
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(map(_alive, workers)):
        time.sleep(0.05)
    assert not any(map(_alive, workers)), "orphaned pool workers still running 10 s after the parent's death"
