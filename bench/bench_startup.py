"""Startup cost of the command line: CPU time of `lanebench list`, and of `lanebench run`'s parent
process up to the moment its worker pool starts.

Run: python bench/bench_startup.py [--repeat 5] [--suite paper]
Each figure is the CPU time (user + system) of a fresh subprocess, best of --repeat (the minimum is
the least disturbed by other load; the load average is printed). `run` goes into a fresh folder
with --jobs 2: a probe replaces the runner's process pool by a function that reports the process's
CPU time so far (interpreter start, imports, suite load, run ids, the invocation record) and exits,
so no run is simulated.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

RUN_PROBE = """
import os, sys, time
import lanebench.compare.runner as runner
def probe(*args, **kwargs):
    print(f"cpu {time.process_time():.6f}", flush=True)
    os._exit(0)
runner._run_pool = probe
from lanebench.compare.cli import main
sys.exit(main(sys.argv[1:]))
"""


def child_cpu(argv: list[str]) -> tuple[float, str]:
    """(CPU time [s] of the finished subprocess ``argv``, its stdout)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(argv, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"{argv[1:3]} exited {res.returncode}: {res.stderr.strip()}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), res.stdout


def list_cpu() -> float:
    return child_cpu([sys.executable, "-m", "lanebench", "list"])[0]


def run_parent_cpu(suite: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        _, out = child_cpu([sys.executable, "-c", RUN_PROBE, "run", suite, "--out", tmp, "--jobs", "2"])
    lines = [line for line in out.splitlines() if line.startswith("cpu ")]
    if not lines:
        raise RuntimeError(f"the pool never started (nothing to run?): {out!r}")
    return float(lines[0].split()[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--suite", default="paper")
    args = ap.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for label, measure in (("lanebench list", list_cpu),
                           (f"lanebench run {args.suite}: parent until the pool starts",
                            lambda: run_parent_cpu(args.suite))):
        times = [measure() for _ in range(args.repeat)]
        print(f"{label:<52} best {min(times):.3f} s CPU  (all: {', '.join(f'{t:.2f}' for t in times)})")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
