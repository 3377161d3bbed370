"""A real Dask cluster: a scheduler and two workers as separate processes on 127.0.0.1.

Killing one worker (SIGKILL) mid-sweep, or the client itself, loses, duplicates and changes
nothing: the sweep (rerun, for the client) ends with exactly the results of a serial run.
"""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lanebench.compare.metrics import TIMING
from lanebench.compare.runner import run_suite
from lanebench.compare.store import load_trace
from lanebench.compare.suite import load_suite
from suite_text import suite_toml

pytest.importorskip("distributed")

SUITE = suite_toml("cluster", """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = 20, offset = [-0.8, 0.8], heading = [-0.3, 0.3], noise_scale = [0, 1] }
""", seed=5, horizon=1.0, defaults="lane_half_width = 0.2\nnoise_std = [0.01, 0.01, 0.01]\n")
RUNS = 40
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(address, worker processes); everything is killed at the end, whatever happened."""
    from distributed import Client
    logs = tmp_path_factory.mktemp("dask-logs")
    dask = str(Path(sys.executable).with_name("dask"))
    address = f"tcp://127.0.0.1:{_free_port()}"

    def start(name, *args):
        return subprocess.Popen([dask, *args], stdout=subprocess.DEVNULL, stderr=open(logs / f"{name}.log", "w"),
                                env=ENV, start_new_session=True)

    procs = [start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                   "--no-dashboard")]
    try:
        procs += [start(f"w{i}", "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                        "--name", f"w{i}") for i in range(2)]
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, procs[1:]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.fixture(scope="module")
def suite_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cluster") / "cluster.toml"
    path.write_text(SUITE)
    return path


@pytest.fixture(scope="module")
def serial(suite_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    records = run_suite(load_suite(str(suite_file)), out, jobs=1)
    assert len(records) == RUNS and all(r["status"] == "ok" for r in records)
    return out


def _start_run(suite_file, out, address):
    return subprocess.Popen([sys.executable, "-m", "lanebench", "run", str(suite_file), "--out", str(out),
                             "--dask", address], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=ENV)


def _wait_for_records(out, n, proc, timeout=120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = len(list((out / "runs").glob("*.json"))) if (out / "runs").is_dir() else 0
        if done >= n:
            return done
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.02)
    raise AssertionError(f"fewer than {n} runs stored after {timeout} s")


def _assert_same_as_serial(out, serial):
    a = pd.read_csv(serial / "summary.csv").drop(columns=sorted(TIMING)).sort_values("run_id").reset_index(drop=True)
    b = pd.read_csv(out / "summary.csv").drop(columns=sorted(TIMING)).sort_values("run_id").reset_index(drop=True)
    assert len(b) == RUNS and b["run_id"].is_unique  # nothing lost, nothing duplicated
    pd.testing.assert_frame_equal(a, b)
    assert sorted(p.stem for p in (out / "traces").glob("*.npz")) == sorted(a["run_id"])
    for rid in a["run_id"]:
        t1, t2 = load_trace(serial, rid), load_trace(out, rid)
        assert t1.keys() == t2.keys()
        for key in t1:
            np.testing.assert_array_equal(t1[key], t2[key])


def test_client_killed_mid_sweep_then_rerun_resumes(cluster, suite_file, serial, tmp_path):
    address, _ = cluster
    out = tmp_path / "out"
    proc = _start_run(suite_file, out, address)
    at_kill = _wait_for_records(out, 4, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert at_kill < RUNS
    rerun = _start_run(suite_file, out, address)
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err
    _assert_same_as_serial(out, serial)


def test_a_worker_killed_mid_sweep_leaves_the_sweep_to_the_other(cluster, suite_file, serial, tmp_path):
    address, workers = cluster
    out = tmp_path / "out"
    proc = _start_run(suite_file, out, address)
    at_kill = _wait_for_records(out, 4, proc)
    workers[0].send_signal(signal.SIGKILL)
    workers[0].wait()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert at_kill < RUNS
    _assert_same_as_serial(out, serial)
