"""Running a suite: every run of a suite, serially, in a local process pool or on Dask.

Each run is stored as soon as it finishes (serial and pool: by the process that ran it,
``execute``; Dask: by the client, from what the worker returns), so a crash or a kill loses
only the runs in flight; rerunning skips the finished ones. Results do not depend on the mode.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import importlib.util
import multiprocessing
import os
import signal
import sys
import threading
import traceback
import warnings
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable, Iterable, Iterator

import lanebench
from lanebench.compare.metrics import metrics
from lanebench.compare.provenance import fingerprint, provenance, stale_reason
from lanebench.compare.simulate import simulate
from lanebench.compare.store import (encode_run, finished_records, folder_lock, forget, less_trace, read_runs,
                                     remove_stale_temporaries, store_encoded, stored_level, write_run,
                                     write_summary)
from lanebench.compare.suite import RunSpec, Suite, SuiteError, build_controller
from lanebench.plants import Scenario, reference_class
from lanebench.plants.errors import LanebenchError


def run_one(spec: RunSpec, code: dict | None = None) -> tuple[dict, object]:
    """Run one spec; return its record and trace (None if the controller could not be built).

    code: the run's code fingerprint (``provenance.fingerprint``) as ``run_suite`` computed it before the
        workers started (default: computed here). Spawned and Dask workers import the code again, so a
        file edited meanwhile leaves a fingerprint older than the code that ran: the run is redone next
        time, never kept as current.
    A controller that fails to build or to run is a status in the record, never an exception. The trace is
    the full one (metrics are computed from it); the record's ``traces`` asks ``store.write_run`` for the
    level ``spec.traces`` of it.
    """
    record = {"run_id": spec.run_id, "suite": spec.suite, "scenario_id": spec.scenario_id,
              "controller_id": spec.controller_id, "seed": spec.seed, "case": spec.case,
              "replicate": spec.replicate, "draw": dict(spec.draw), "scenario": spec.scenario,
              "controller": spec.controller, "traces": spec.traces, "provenance": provenance()}
    scenario = Scenario.from_spec(spec.scenario)
    record["mismatch"] = {"actuator_gain": list(scenario.actuator_gain), "input_delay": scenario.input_delay}
    trace = None
    try:
        for module in spec.imports:  # user modules (--import, kind = "module:Class"): a fresh worker needs them
            importlib.import_module(module)
        controller = build_controller(spec.controller)
        record["fingerprint"] = code if code is not None else fingerprint(controller, type(scenario.reference))
    except Exception:  # e.g. a plugin that broke since the suite was loaded
        record.update(status="error", message=traceback.format_exc(), metrics={}, diagnostics={})
    else:
        trace = simulate(controller, scenario, seed=spec.seed)
        record.update(status=trace.status, message=trace.message, metrics=metrics(trace, scenario),
                      diagnostics=trace.diagnostics)
    return record, trace


def encoded_run(spec: RunSpec, code: dict | None = None) -> tuple[dict, bytes | None]:
    """Run one spec and encode it for storage (``store.encode_run``): what a Dask worker sends back."""
    return encode_run(*run_one(spec, code))


def execute(spec: RunSpec, out: Path | None = None, code: dict | None = None) -> dict:
    """Run one spec; store it under ``out`` if given (trace, then record); return its record."""
    record, trace = run_one(spec, code)
    if out is not None:
        write_run(Path(out), record, trace)
    return record


DASK_CONNECT_TIMEOUT = "10s"  # to reach a remote scheduler
DASK_INSTALL_HINT = 'dask is not installed: pip install "lanebench[dask]" (or pip install "dask[distributed]")'


class DaskMissingError(LanebenchError, ImportError):
    """``--dask`` without dask.distributed installed."""


@contextlib.contextmanager
def _single_threaded_children():
    """One BLAS thread in every process started inside (with more, tiny Riccati solves stall on 2 cores).

    Set in this process's environment while workers start, since BLAS reads it at import.
    """
    saved = {k: os.environ.get(k) for k in lanebench.SINGLE_THREAD_ENV}
    os.environ.update(lanebench.SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


PR_SET_PDEATHSIG = 1  # prctl(2) option: the signal a process gets when the thread that forked it dies


def _worker_init(parent: int) -> None:
    """Ctrl-C reaches the whole process group: the parent handles it, workers finish their run.

    A worker must not outlive the sweep's process (a SIGKILL of the parent alone would leave it
    writing): on Linux the kernel sends it SIGKILL when its parent dies (prctl PR_SET_PDEATHSIG; the
    pool starts its workers from the thread that submits); if the parent is already gone, it exits.
    Elsewhere an orphaned worker finishes its run and exits when it finds the pool's queue closed."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # it died before prctl took effect
        os._exit(1)


def select(runs: list[RunSpec], only: Iterable[str] | None) -> list[RunSpec]:
    """Runs whose controller id, scenario id or run id is in ``only`` (all when None)."""
    if not only:
        return runs
    wanted = set(only)
    known = {r.controller_id for r in runs} | {r.scenario_id for r in runs} | {r.run_id for r in runs}
    unknown = sorted(wanted - known)
    if unknown:
        raise SuiteError(f"--only: no controller, scenario or run id {unknown[0]!r} in this suite")
    return [r for r in runs if {r.controller_id, r.scenario_id, r.run_id} & wanted]


def current_code(runs: list[RunSpec]) -> dict[tuple[str, str], dict | None]:
    """The code fingerprint of each (controller row, scenario row) as the code stands now (None: the
    controller or the scenario's reference class cannot be built or found)."""
    code, built = {}, {}
    for r in runs:
        if (r.controller_id, r.scenario_id) in code:
            continue
        try:
            if r.controller_id not in built:
                built[r.controller_id] = build_controller(r.controller)
            code[r.controller_id, r.scenario_id] = fingerprint(built[r.controller_id],
                                                                reference_class(r.scenario["reference"]["kind"]))
        except Exception:  # the run will record the failure as its status
            code[r.controller_id, r.scenario_id] = None
    return code


def stale_because(stored: dict | None, current: dict | None) -> str | None:
    """Why a stored run with fingerprint ``stored`` must be rerun under the ``current`` code (None: it is current)."""
    return "the controller cannot be built now" if current is None else stale_reason(stored, current)


def _stale_message(stale: dict[str, str]) -> str:
    reasons = Counter(stale.values())
    n = len(stale)
    return (f"rerunning {n} finished run{'s' * (n != 1)} whose code fingerprint does not match the current code: "
            + "; ".join(f"{reason} ({count})" for reason, count in reasons.most_common()))


def _thin_message(thin: dict[str, str], wanted: str) -> str:
    levels = Counter(thin.values())
    n = len(thin)
    return (f"rerunning {n} finished run{'s' * (n != 1)} stored with less trace than traces = {wanted!r} asks for ("
            + ", ".join(f"{level}: {count}" for level, count in levels.most_common())
            + "); their results do not change")


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


def run_suite(suite: Suite, out: Path, *, jobs: int | None = None, only: Iterable[str] | None = None,
              fresh: bool = False, progress: Callable[[int, int], None] | None = None,
              dask: str | None = None, notify: Callable[[str], None] | None = None, mix: bool = False) -> list[dict]:
    """Run every (selected) run of ``suite`` into ``out``; return the records in suite order.

    jobs: worker processes (default: all cores, at most one per run; 1 runs serially in this process);
        with ``dask = "local"`` the number of LocalCluster workers.
    dask: None, ``"local"`` (start a LocalCluster) or a scheduler address ``tcp://HOST:PORT``; Dask
        workers send record and trace back and this process writes them, so no shared disk is needed.
    fresh: delete the selected runs' earlier results first and rerun them.
    progress: called as progress(done, total) at the start and after each run.
    notify: called with one line saying how many finished runs are rerun because their code fingerprint
        (``provenance``) differs from the current code, and why, and with one saying how many are rerun
        because they were stored with less trace than the suite's ``traces`` level asks for (default:
        ``warnings.warn``). A run stored with more trace than asked for is kept as it is.
    mix: allow ``out`` to hold runs of a suite with another name (refused by default: SuiteError).
    Traces are stored at each run's ``traces`` level (the suite's ``traces`` key or ``load_suite(traces=...)``;
    ``store.write_run``); results do not depend on it.
    Each run is stored as it finishes; a kill loses only the runs in flight and a rerun skips the
    finished ones (errored and damaged runs are rerun). KeyboardInterrupt cancels the queued runs and
    propagates; in a process pool the runs in flight finish and are stored first, on Dask they are cancelled.
    The folder is locked for the call (``store.folder_lock``): a second writer is refused.
    """
    out = Path(out)
    with folder_lock(out, f"run {suite.name}"):
        return _run_locked(suite, out, jobs, only, fresh, progress, dask, notify, mix)


def check_mixing(out: Path, name: str) -> None:
    """SuiteError when ``out`` holds runs of a suite not named ``name``."""
    others = Counter(r.get("suite") for r in read_runs(out) if r.get("suite") != name)
    if others:
        other, n = others.most_common(1)[0]
        raise SuiteError(f"{out}: holds {n} run{'s' * (n != 1)} of suite {other!r}, not {name!r}; give another "
                         "--out, or --mix to add this suite's runs to them")


def _run_locked(suite, out, jobs, only, fresh, progress, dask, notify, mix) -> list[dict]:
    if not mix:
        check_mixing(out, suite.name)
    remove_stale_temporaries(out)
    runs = select(suite.runs(), only)
    if fresh:
        forget(out, (r.run_id for r in runs))
    code = current_code(runs)
    done = finished_records(out)
    stale = {r.run_id: reason for r in runs if r.run_id in done
             and (reason := stale_because(done[r.run_id].get("fingerprint"),
                                          code[r.controller_id, r.scenario_id])) is not None}
    if stale:
        (notify or _warn)(_stale_message(stale))
    thin = {r.run_id: level for r in runs if r.run_id in done and r.run_id not in stale
            and less_trace(level := stored_level(done[r.run_id]), r.traces)}
    if thin:
        (notify or _warn)(_thin_message(thin, runs[0].traces))
    todo = [r for r in runs if r.run_id not in done or r.run_id in stale or r.run_id in thin]
    finished = Progress(progress, len(runs), len(runs) - len(todo))
    if todo:
        with executor(jobs, dask, len(todo)) as run:
            run(todo, out, finished, code)
    by_id = {r["run_id"]: r for r in read_runs(out)}
    records = [by_id[r.run_id] for r in runs if r.run_id in by_id]
    ours = {r["run_id"] for r in records}
    write_summary(out, records + [r for r in by_id.values() if r["run_id"] not in ours])
    return records


class Progress:
    """``finished()`` for a batch: reports progress(count, total) now and after each call (count + 1);
    ``set(count)`` reports a count jumped to (falsify: a search that stopped early)."""

    def __init__(self, progress: Callable[[int, int], None] | None, total: int, count: int = 0):
        self.progress, self.total = progress, total
        self.set(count)

    def set(self, count: int) -> None:
        self.count = count
        if self.progress:
            self.progress(count, self.total)

    def __call__(self) -> None:
        self.set(self.count + 1)


Batch = Callable[[list[RunSpec], Path, Callable[[], None], dict], None]


@contextlib.contextmanager
def executor(jobs: int | None = None, dask: str | None = None, size: int | None = None) -> Iterator[Batch]:
    """A way to run batches of runs, open until the block ends: ``run(todo, out, finished, code)`` runs
    and stores every spec of ``todo`` (``code``: the fingerprint of each controller id, ``current_code``)
    and calls ``finished()`` after each. Serial, a process pool of min(jobs or all cores, size) workers,
    or Dask (see ``run_suite``); the pool or cluster is started once and serves every batch
    (falsification sends one batch per generation)."""
    workers = max(1, min(jobs or os.cpu_count() or 1, size or os.cpu_count() or 1))
    if dask is not None:
        with _dask_client(dask, jobs) as client:
            yield lambda todo, out, finished, code: _run_dask(client, todo, out, finished, code)
    elif workers == 1:
        if not lanebench.BLAS_SINGLE_THREADED:
            warnings.warn("numpy was imported before lanebench with multi-threaded BLAS: serial results may differ "
                          "in the last bits from process-pool and Dask results (set OPENBLAS_NUM_THREADS=1)",
                          stacklevel=3)

        def serial(todo, out, finished, code):
            for spec in todo:
                execute(spec, out, code[spec.controller_id, spec.scenario_id])
                finished()
        yield serial
    else:
        with _pool(workers) as pool:
            yield lambda todo, out, finished, code: _run_pool(pool, todo, out, finished, code,
                                                              IN_FLIGHT_PER_WORKER * workers)


def _pool_context():
    """Forked workers where the platform has fork and this process runs no other thread: they start
    with the controller modules the suite load imported, casadi and osqp included (spawned ones
    re-import them; python-control, imported by the first Riccati solve, is imported by each worker
    either way). Spawned otherwise: forking a threaded process can deadlock, and spawned workers
    get one BLAS thread from the environment."""
    if ("fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
            and lanebench.BLAS_SINGLE_THREADED):  # forked workers inherit the parent's BLAS threads
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


@contextlib.contextmanager
def _pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """The local process pool (one BLAS thread per worker, SIGINT left to the parent)."""
    ctx = _pool_context()
    with _single_threaded_children():  # for the whole pool: it starts workers as runs are submitted
        pool = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),))
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


IN_FLIGHT_PER_WORKER = 2  # runs submitted ahead per worker: none idles, and the parent holds O(workers) futures


def _refill(in_flight, specs: Iterator[RunSpec], limit: int, submit: Callable) -> list:
    """Submit the next runs of ``specs`` until ``limit`` are in flight; return the new futures.

    Submitting a sweep's runs a few at a time keeps the parent's memory flat however many runs there are
    (no queue of pending work items, no finished futures held)."""
    new = []
    while len(in_flight) + len(new) < limit and (spec := next(specs, None)) is not None:
        new.append(submit(spec))
    return new


def _run_pool(pool: ProcessPoolExecutor, todo: list[RunSpec], out: Path, finished: Callable[[], None],
              code: dict, limit: int) -> None:
    """Run ``todo`` on ``pool`` with at most ``limit`` runs submitted and not yet collected."""
    specs = iter(todo)

    def submit(spec):
        return pool.submit(execute, spec, out, code[spec.controller_id, spec.scenario_id])
    pending = set(_refill((), specs, limit, submit))
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                fut.result()
                finished()
            pending.update(_refill(pending, specs, limit, submit))
    finally:
        for fut in pending:
            fut.cancel()


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while child processes start (an ignored signal stays ignored in children)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


@contextlib.contextmanager
def _dask_client(address: str, jobs: int | None):
    """Dask: ``address`` is ``"local"`` (a LocalCluster of ``jobs`` single-threaded worker processes)
    or a scheduler address.

    The LocalCluster's workers run without Dask's statistical profiler: it keeps up to 1000 per-second
    profiles in each worker (their memory grows through a sweep's first 1000 s), and without a
    dashboard nobody reads them."""
    if not dask_available():
        raise DaskMissingError(DASK_INSTALL_HINT)
    import dask
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if address == "local":
            stack.enter_context(_single_threaded_children())
            with _sigint_ignored(), dask.config.set({"distributed.worker.profile.enabled": False}):
                # SIGINT ignored is inherited by the nanny and worker processes: Ctrl-C is ours to handle
                cluster = LocalCluster(n_workers=jobs or os.cpu_count() or 1, threads_per_worker=1,
                                       processes=True, dashboard_address=None)
            stack.enter_context(cluster)
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(address, timeout=DASK_CONNECT_TIMEOUT))
            except (OSError, TimeoutError, ValueError) as exc:
                raise LanebenchError(f"--dask: cannot reach a Dask scheduler at {address!r}: {exc}") from None
        yield client


def _run_dask(client, todo: list[RunSpec], out: Path, finished: Callable[[], None], code: dict) -> None:
    """Workers return each run encoded for storage (``store.encode_run``: the record and the trace file's
    bytes at the run's trace level, not the full trace); this process stores each as it arrives and keeps
    IN_FLIGHT_PER_WORKER runs per worker thread submitted (counted again as runs finish: workers may join
    a remote scheduler), so the client's and the scheduler's memory stay flat however many runs there are."""
    from distributed import as_completed

    specs, in_flight, arrived = iter(todo), set(), as_completed()

    def submit(spec):
        fut = client.submit(encoded_run, spec, code[spec.controller_id, spec.scenario_id],
                            key=f"lanebench-{spec.run_id}", pure=False)
        arrived.add(fut)
        return fut

    def refill():
        limit = IN_FLIGHT_PER_WORKER * max(1, sum(client.nthreads().values()))
        in_flight.update(_refill(in_flight, specs, limit, submit))
    refill()
    try:
        for fut in arrived:
            record, data = fut.result()
            in_flight.discard(fut)
            store_encoded(out, record, data)
            fut.release()
            finished()
            refill()
    finally:
        client.cancel(list(in_flight))
