"""Running a suite: every run of a suite, serially or in a local process pool.

Each run is executed and stored by the worker that ran it (``execute``), so a crash or a
kill loses only the runs in flight; rerunning skips the finished ones.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable, Iterable

import controllers
from compare.metrics import metrics
from compare.simulate import simulate
from compare.store import finished_ids, provenance, read_runs, write_run, write_summary
from compare.suite import RunSpec, Suite, SuiteError, build_scenario


def execute(spec: RunSpec, out: Path | None = None) -> dict:
    """Run one spec; store it under ``out`` if given; return its record.

    A controller that fails to build or to run is a status in the record, never an exception.
    """
    record = {"run_id": spec.run_id, "suite": spec.suite, "scenario_id": spec.scenario_id,
              "controller_id": spec.controller_id, "seed": spec.seed, "scenario": spec.scenario,
              "controller": spec.controller, "provenance": provenance()}
    scenario = build_scenario(spec.scenario)
    params = {k: v for k, v in spec.controller.items() if k != "kind"}
    trace = None
    try:
        controller = controllers.make(spec.controller["kind"], **params)
    except Exception:  # e.g. a plugin that broke since the suite was loaded
        record.update(status="error", message=traceback.format_exc(), metrics={}, diagnostics={})
    else:
        trace = simulate(controller, scenario, seed=spec.seed)
        record.update(status=trace.status, message=trace.message, metrics=metrics(trace, scenario),
                      diagnostics=trace.diagnostics)
    if out is not None:
        write_run(Path(out), record, trace)
    return record


def _worker_init() -> None:
    # One BLAS thread per worker: with more, tiny Riccati solves stall on 2 cores.
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"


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


def run_suite(suite: Suite, out: Path, *, jobs: int | None = None, only: Iterable[str] | None = None,
              fresh: bool = False, progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Run every (selected) run of ``suite`` into ``out``; return the records in suite order.

    jobs: worker processes (default: all cores, at most one per run; 1 runs in this process).
    fresh: rerun everything instead of skipping finished runs.
    progress: called as progress(done, total) after each run.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = select(suite.runs(), only)
    done = set() if fresh else finished_ids(out)
    todo = [r for r in runs if r.run_id not in done]
    total, count = len(runs), len(runs) - len(todo)
    if progress:
        progress(count, total)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    if jobs == 1:
        for spec in todo:
            execute(spec, out)
            count += 1
            if progress:
                progress(count, total)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init) as pool:
            pending = {pool.submit(execute, spec, out) for spec in todo}
            try:
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        fut.result()
                        count += 1
                        if progress:
                            progress(count, total)
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    by_id = {r["run_id"]: r for r in read_runs(out)}
    records = [by_id[r.run_id] for r in runs if r.run_id in by_id]
    ours = {r["run_id"] for r in records}
    write_summary(out, records + [r for r in by_id.values() if r["run_id"] not in ours])
    return records
