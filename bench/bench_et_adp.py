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

from lanebench import controllers  # noqa: E402
from lanebench.compare.simulate import simulate  # noqa: E402
from lanebench.compare.suite import load_suite  # noqa: E402
from lanebench.plants import Scenario  # noqa: E402

ROWS = ("et_adp", "et_adp_cbf", "adp_periodic", "lqr")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    suite = load_suite("paper")
    scenario = Scenario.from_spec(suite.scenarios[0][1])
    specs = dict(suite.controllers)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, load {os.getloadavg()[0]:.2f}, "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC")
    wall = {row: [] for row in ROWS}
    cpu = {row: [] for row in ROWS}
    split = {}
    for i in range(args.repeats + 1):  # rows interleaved, so a load change hits every row alike
        for row in ROWS:
            spec = dict(specs[row])
            kind = spec.pop("kind")
            ctrl = controllers.make(kind, **spec)
            t0, c0 = time.perf_counter(), time.process_time()
            trace = simulate(ctrl, scenario, seed=0)
            if i:
                wall[row].append(time.perf_counter() - t0)
                cpu[row].append(time.process_time() - c0)
            split[row] = (float(trace.update_time.sum()), trace.due_time, trace.steps, int(trace.updated.sum()))
    print(f"{'row':<14} {'wall best':>9} {'wall med':>9} {'cpu med':>8} {'us/step':>8} {'update [s]':>10} "
          f"{'due [s]':>8} {'updates':>8}")
    for row in ROWS:
        med = statistics.median(wall[row])
        upd, due, steps, n = split[row]
        print(f"{row:<14} {min(wall[row]):9.3f} {med:9.3f} {statistics.median(cpu[row]):8.3f} "
              f"{1e6 * med / steps:8.2f} {upd:10.3f} {due:8.3f} {n:8d}")


if __name__ == "__main__":
    main()
