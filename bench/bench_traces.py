"""Trace storage: disk per 1,000 runs and write time per run at each trace level, on the robustness mix.

Run: python bench/bench_traces.py [--draws 2] [--repeat 3]
Runs the first ``--draws`` random draws of each reference of robustness.toml (20 s at dt = 1 ms) for the
robustness mix rows once each (run_one: the full in-memory trace), then stores every run with
``store.write_run`` at each level, uncompressed and with np.savez_compressed, into a temporary folder on
the same disk as the current folder (--dir): write time is the fastest of ``--repeat`` writes (CPU time of
this process and wall time, which includes the two fsyncs), disk is the bytes written (trace file and
record). Prints one table row per (level, compression) and per controller row, and quotable lines.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from lanebench.compare import store
from lanebench.compare.runner import run_one
from lanebench.compare.suite import load_suite

MIX = ("lqr", "lqr_20hz", "nmpc_lane", "et_adp_cbf", "lqr_cbf_qp")
VARIANTS = (("full", False), ("full", True), ("decimated", False), ("decimated", True), ("none", False))


def write_cost(out: Path, record: dict, trace, level: str, compressed: bool, repeat: int) -> tuple[float, float, int]:
    """(CPU [ms], wall [ms], bytes on disk) of storing one run at ``level``."""
    store.COMPRESSED = frozenset({level}) if compressed else frozenset()
    record = {**record, "traces": level}
    cpu = wall = float("inf")
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        store.write_run(out, record, trace)
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - t0)
    rid = record["run_id"]
    size = store.run_path(out, rid).stat().st_size
    if store.trace_path(out, rid).exists():
        size += store.trace_path(out, rid).stat().st_size
    store.forget(out, [rid])
    return 1e3 * cpu, 1e3 * wall, size


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=2, help="draws per reference (default 2: 4 runs per row)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--dir", type=Path, default=Path("."), help="folder whose disk is measured (default: .)")
    args = p.parse_args()
    specs = [s for s in load_suite("robustness").runs() if s.controller_id in MIX and s.case < args.draws]
    results = {}  # (controller, level, compressed) -> [(cpu, wall, bytes)]
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        out = Path(tmp)
        for spec in specs:
            record, trace = run_one(spec)
            for level, compressed in VARIANTS:
                results.setdefault((spec.controller_id, level, compressed), []).append(
                    write_cost(out, record, trace, level, compressed, args.repeat))
    store.COMPRESSED = frozenset()
    load = os.getloadavg()
    print(f"# bench_traces: {len(specs)} runs of 20 s at dt = 1 ms ({args.draws} draws x 2 references x "
          f"{len(MIX)} rows), {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, {os.cpu_count()} cores")
    print("| level | compressed | row | write CPU [ms/run] | write wall [ms/run] | disk [MB/run] | disk per 1,000 runs [GB] |")
    print("|---|---|---|---|---|---|---|")
    for level, compressed in VARIANTS:
        for row in (*MIX, "mix"):
            vals = np.array([v for (c, lv, cp), vs in results.items() for v in vs
                             if lv == level and cp == compressed and (row == "mix" or c == row)])
            cpu, wall, size = vals.mean(axis=0)
            print(f"| {level} | {'yes' if compressed else 'no'} | {row} | {cpu:.2f} | {wall:.2f} | {size / 1e6:.3f} | "
                  f"{size * 1000 / 1e9:.3g} |")
    for level, compressed in VARIANTS:
        vals = np.array([v for (c, lv, cp), vs in results.items() for v in vs if lv == level and cp == compressed])
        cpu, wall, size = vals.mean(axis=0)
        print(f"traces = {level}{' (compressed)' if compressed else ''}: {size * 1000 / 1e9:.3g} GB per 1,000 runs, "
              f"{cpu:.1f} ms CPU ({wall:.1f} ms wall) to write a run")


if __name__ == "__main__":
    main()
