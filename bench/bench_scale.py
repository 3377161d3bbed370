"""Benchmark at scale: robustness.toml wall time, parallel efficiency (2 workers vs 1), memory vs runs.

Run: python bench/bench_scale.py [--full-only | --skip-full] [--jobs 2]
Prints a small table. Efficiency = T(serial) / (2 T(2 workers)) on the same subset of runs (fastest of --repeat, after a
warm-up pool),
measured in the same process; the CPU-time ratio (pool / serial) shows the pool's own overhead
independently of other load on the machine (the load average is printed); RSS is the peak resident set (ru_maxrss) of a fresh process that
runs n runs serially, so it counts every trace that process ever held.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lanebench.compare.runner import run_suite
from lanebench.compare.suite import load_suite, resolve_path

ROBUSTNESS = resolve_path("robustness")


def variant(tmp: Path, draws: int, horizon: float | None = None) -> Path:
    """robustness.toml with ``draws`` draws per reference (and optionally a shorter horizon)."""
    text = re.sub(r"draws = \d+", f"draws = {draws}", ROBUSTNESS.read_text())
    if horizon is not None:
        text = re.sub(r"horizon = [\d.]+", f"horizon = {horizon}", text)
    path = tmp / f"robustness_{draws}_{horizon}.toml"
    path.write_text(text)
    return path


def timed(suite_path: Path, out: Path, jobs: int) -> tuple[float, float, int]:
    """(wall [s], CPU [s] of this process and its reaped children, runs)."""
    suite = load_suite(str(suite_path))
    def cpu():
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    c0, t0 = cpu(), time.perf_counter()
    records = run_suite(suite, out, jobs=jobs, fresh=True)
    return time.perf_counter() - t0, cpu() - c0, len(records)


RSS_CHILD = """
import resource, sys
from lanebench.compare.runner import run_suite
from lanebench.compare.suite import load_suite
run_suite(load_suite(sys.argv[1]), sys.argv[2], jobs=1, fresh=True)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_rss_mb(suite_path: Path, out: Path) -> float:
    res = subprocess.run([sys.executable, "-c", RSS_CHILD, str(suite_path), str(out)], capture_output=True,
                         text=True, check=True)
    return int(res.stdout.split()[-1]) / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--skip-full", action="store_true", help="skip the full robustness.toml run")
    ap.add_argument("--full-only", action="store_true")
    ap.add_argument("--keep", type=Path, help="results folder of the full run (default: a temporary one)")
    ap.add_argument("--draws", type=int, default=8, help="draws per reference of the efficiency subset")
    ap.add_argument("--repeat", type=int, default=2, help="repetitions of each timing (the fastest is kept)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if not args.skip_full:
            wall, _, n = timed(ROBUSTNESS, args.keep or tmp / "full", args.jobs)
            rows.append((f"robustness.toml, {args.jobs} workers", f"{n} runs", f"{wall:.1f} s",
                         f"{wall / n * args.jobs:.2f} s/run/worker"))
        if not args.full_only:
            timed(variant(tmp, 1), tmp / "warmup", 2)  # a cold first pool pays for disk reads of every import
            sub = variant(tmp, args.draws)  # 2 references x draws x controllers runs of 20 s
            t1, c1, n = min(timed(sub, tmp / "serial", 1) for _ in range(args.repeat))
            t2, c2, _ = min(timed(sub, tmp / "pool", 2) for _ in range(args.repeat))
            rows.append(("serial (in-process)", f"{n} runs", f"{t1:.1f} s", f"CPU {c1:.1f} s"))
            rows.append(("2 workers (process pool)", f"{n} runs", f"{t2:.1f} s",
                         f"efficiency {t1 / (2 * t2):.0%} of ideal; CPU {c2:.1f} s ({c2 / c1:.2f}x serial)"))
            for draws in (5, 20, 80):
                path = variant(tmp, draws, horizon=5.0)
                rss = peak_rss_mb(path, tmp / f"rss{draws}")
                n = len(load_suite(str(path)).runs())
                rows.append(("peak RSS, serial, 5 s horizon", f"{n} runs", f"{rss:.0f} MB", ""))
    load = os.getloadavg()
    print(f"bench_scale: {os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    width = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, width)))


if __name__ == "__main__":
    main()
