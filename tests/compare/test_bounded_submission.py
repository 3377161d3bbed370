"""The pool and Dask paths keep at most IN_FLIGHT_PER_WORKER runs per worker submitted and not yet
collected, whatever the sweep's size (the parent's memory stays flat), and still run every spec once;
the LocalCluster's workers run without Dask's profiler (whose history grows in each worker)."""

import threading
from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace

import pytest

from lanebench.compare import runner

RUNS = 40


def specs():
    return [SimpleNamespace(run_id=f"r{i:03d}", controller_id="c", scenario_id="s") for i in range(RUNS)]


class Counter:
    """Counts submissions and collections; records the largest number in flight between them."""

    def __init__(self):
        self.submitted = self.collected = self.peak = 0
        self.lock = threading.Lock()

    def submitted_one(self):
        with self.lock:
            self.submitted += 1
            self.peak = max(self.peak, self.submitted - self.collected)

    def collected_one(self):
        self.collected += 1


def test_pool_keeps_a_bounded_window_and_runs_everything(monkeypatch):
    ran, count = [], Counter()
    monkeypatch.setattr(runner, "execute", lambda spec, out, code: ran.append(spec.run_id))
    with ThreadPoolExecutor(2) as threads:
        real_submit = threads.submit

        def submit(*args):
            count.submitted_one()
            return real_submit(*args)
        pool = SimpleNamespace(submit=submit)
        runner._run_pool(pool, specs(), None, count.collected_one, {("c", "s"): None}, limit=4)
    assert sorted(ran) == [s.run_id for s in specs()] and count.collected == RUNS
    assert count.peak == 4  # the window fills, never more


def test_dask_keeps_a_bounded_window_and_runs_everything(monkeypatch, tmp_path):
    distributed = pytest.importorskip("distributed")
    written, count = [], Counter()
    monkeypatch.setattr(runner, "encoded_run", lambda spec, code: ({"run_id": spec.run_id}, None))
    monkeypatch.setattr(runner, "store_encoded", lambda out, record, data: written.append(record["run_id"]))
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=":0") as client:
        real_submit = client.submit

        def submit(*args, **kwargs):
            count.submitted_one()
            return real_submit(*args, **kwargs)
        client.submit = submit
        runner._run_dask(client, specs(), tmp_path, count.collected_one, {("c", "s"): None})
    assert sorted(written) == [s.run_id for s in specs()] and count.collected == RUNS
    assert count.peak == runner.IN_FLIGHT_PER_WORKER * 2  # two worker threads


def test_local_cluster_workers_run_without_the_profiler():
    pytest.importorskip("distributed")
    import dask

    with runner._dask_client("local", 1) as client:
        flags = client.run(lambda: dask.config.get("distributed.worker.profile.enabled"))
    assert list(flags.values()) == [False]
    assert dask.config.get("distributed.worker.profile.enabled")  # this process's config is left as it was
