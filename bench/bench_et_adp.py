"""Speed of one 20 s et_adp run at 1 kHz (target: et_adp_cbf <= 0.3 s wall on a 2-core machine).

Run: python bench/bench_et_adp.py [--repeats N]. Prints wall time per run (best and median of N,
after one warm-up) for the paper's rows and the per-step cost, plus the LQR row of the same
suite as a yardstick measured in the same process.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from datetime import datetime, timezone

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import controllers  # noqa: E402
from compare.simulate import simulate  # noqa: E402
from compare.suite import build_scenario, load_suite  # noqa: E402

ROWS = ("et_adp", "et_adp_cbf", "adp_periodic", "lqr")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    suite = load_suite("paper")
    scenario = build_scenario(suite.scenarios[0][1])
    specs = dict(suite.controllers)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC")
    print(f"{'row':<14} {'best [s]':>9} {'median [s]':>11} {'us/step':>8} {'updates':>8}")
    for row in ROWS:
        spec = dict(specs[row])
        kind = spec.pop("kind")
        times = []
        for i in range(args.repeats + 1):
            ctrl = controllers.make(kind, **spec)
            t0 = time.perf_counter()
            trace = simulate(ctrl, scenario, seed=0)
            if i:
                times.append(time.perf_counter() - t0)
        best, med = min(times), statistics.median(times)
        print(f"{row:<14} {best:9.3f} {med:11.3f} {1e6 * med / trace.steps:8.2f} {int(trace.updated.sum()):8d}")


if __name__ == "__main__":
    main()
